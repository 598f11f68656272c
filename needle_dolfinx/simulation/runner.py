"""A scene run into its results folder, with every stop recorded (``run``, :class:`Runner`).

Interrupts, divergence and errors writing the folder end the run with the folder kept and
run.json saying how it ended; under MPI the ranks agree on every stop. The stop watcher
of :mod:`needle_dolfinx.signals` asks the active runner to record a stop that the main
thread cannot reach in time (:meth:`Runner.record_stop`).
"""
from __future__ import annotations

import os
import sys
import time
import traceback
from pathlib import Path

from needle_dolfinx import signals
from needle_dolfinx.logs import log
from needle_dolfinx.output import OutputError, ResultsFolder, RunInfo, agreed, now, versions

__all__ = ["AGREE_TIMEOUT", "Runner", "run"]

#: Seconds the ranks wait for each other to agree that they all stopped (an interrupt,
#: an error) before a rank that is alone gives up on the others (and aborts the job).
AGREE_TIMEOUT = {"interrupted": 0.3, "failed": 5.0}


def _all_stopped(err_comm, timeout: float) -> bool:
    """Whether every rank reaches this point within ``timeout`` s (a non-blocking barrier
    on the run's own duplicate communicator, used for nothing else)."""
    if err_comm is None or err_comm.size == 1:
        return True
    req = err_comm.Ibarrier()
    t0 = time.monotonic()
    while not req.Test():
        if time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.002)
    return True


def _progress_bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5, leave=False)


class Runner:
    """One run of a scene into a results folder (arguments as for :func:`run`).

    Attributes:
        info: what run.json says (updated as the run goes).
        folder: the :class:`~needle_dolfinx.output.ResultsFolder`, once claimed.
    """

    def __init__(self, scene, out: str | Path, *, sim=None, comm=None, progress: bool = False,
                 scene_file: str | None = None, command: list | None = None, figures: bool | None = None,
                 overwrite: bool = True, strict: bool = False) -> None:
        from mpi4py import MPI
        self.scene, self.out, self.sim = scene, out, sim
        self.comm = comm or (sim.comm if sim is not None else MPI.COMM_WORLD)
        self.progress, self.scene_file, self.figures = progress, scene_file, figures
        self.overwrite, self.strict = overwrite, strict
        self.t_start = time.perf_counter()
        self.info = RunInfo(scene=scene.scene.name, scene_file=scene_file, command=command or sys.argv,
                            started=now(), t_end=scene.time.t_end, mpi_size=self.comm.size,
                            versions=versions())
        self.folder: ResultsFolder | None = None
        self._bar = None
        self._reraise: BaseException | None = None  # an unexpected error: recorded, logged, raised
        self._alone = False  # this rank stopped and the others did not follow

    # -- the run -----------------------------------------------------------------------
    def run(self) -> RunInfo:
        """Claim the folder, run, record how it ended, draw the figures; returns run.json's content.

        Raises:
            OutputError: on every rank, if the folder is refused or cannot be created or
                written before the run starts (nothing was run).
        """
        from needle_dolfinx import compat
        compat.silence_hdf5()  # a failed write raises; its HDF5 error stack would flood stderr
        folder = self.folder = ResultsFolder(self.out, self.scene, self.comm, overwrite=self.overwrite,
                                             strict=self.strict)
        err_comm = self.comm.Dup() if self.comm.size > 1 else None
        try:
            with agreed(self.comm):
                folder.write_scene(self.scene_file)
                folder.write_info(self.info)
        except OutputError:
            folder.release()
            raise
        with signals.recording(self.record_stop), signals.watchdog(folder.path / "run.json", self.comm):
            try:
                self._steps(err_comm)
            except KeyboardInterrupt:  # a second Ctrl-C while closing: keep what is written
                self.info.status = "interrupted"
                self._write_info()
        self._report()
        self._draw()
        folder.release()
        if err_comm is not None:
            err_comm.Free()
        self.comm.Barrier()
        if self._reraise is not None:
            raise self._reraise
        return self.info

    def _steps(self, err_comm) -> None:
        """Build (unless given), step to t_end with the folder recording, and classify the end."""
        from needle_dolfinx.simulation import DivergenceError
        info = self.info
        try:
            self._simulate()
            info.status = "completed"
        except KeyboardInterrupt as e:
            self._interrupted(e, err_comm)
        except DivergenceError as e:
            info.status = "diverged"
            info.error = str(e)
            self._alone = not _all_stopped(err_comm, AGREE_TIMEOUT["failed"])
        except OutputError as e:
            info.status = "failed"
            info.error = str(e)
        except Exception as e:
            stop = signals.stop_inside(e)
            if stop is not None:  # a stop raised inside compiled code, wrapped on its way out
                self._interrupted(stop, err_comm)
            else:
                info.status = "failed"
                info.error = f"{type(e).__name__}: {e}"
                info.traceback = traceback.format_exc()
                self._alone = not _all_stopped(err_comm, AGREE_TIMEOUT["failed"])
                self._reraise = e
        finally:
            self._close()

    def _interrupted(self, e: BaseException, err_comm) -> None:
        self.record_stop("interrupted", f"interrupted by {signals.signal_name(e)}", any_rank=False)
        self.info.status = "interrupted"
        self.info.error = f"interrupted by {signals.signal_name(e)}"
        self._alone = not _all_stopped(err_comm, AGREE_TIMEOUT["interrupted"])

    def _simulate(self) -> None:
        from needle_dolfinx import logs
        from needle_dolfinx.plotting import snapshot_times
        from needle_dolfinx.simulation import Simulation
        scene, info = self.scene, self.info
        assert self.folder is not None  # claimed by run()
        folder: ResultsFolder = self.folder
        if self.sim is None:
            log.info("building the tissue mesh and the operators")
            signals.hold_compilations()
            self.sim = Simulation.from_scene(scene, self.comm)
        sim = self.sim
        logs.silence_jit()  # Simulation mutes every INFO message; unmute ours
        info.setup_time = time.perf_counter() - self.t_start
        info.dofs = sim.dofs
        dt, interval = scene.time.dt, scene.output.interval
        log.info(f"scene '{info.scene}': {sim.dofs} dofs, {sim.n_steps} steps of {dt:g} s "
                 f"to t = {scene.time.t_end:g} s, friction law '{scene.friction.law}'")
        folder.start(sim, info, [(label, int(round(t / dt))) for label, t in snapshot_times(scene)],
                     every=max(1, int(round(interval / dt))) if interval > 0 else 0)
        self._bar = bar = _progress_bar(sim.n_steps, info.scene, self.progress and self.comm.rank == 0)

        def on_step(row: dict) -> None:
            signals.checkpoint()
            folder.record(sim, row)
            if bar is not None:
                bar.update(1)
                if folder.steps % 100 == 0:
                    bar.set_postfix_str(f"t={row['t']:.3f} s l_c={1e3 * row['contact_length']:.1f} mm",
                                        refresh=False)

        sim.run(on_step=on_step)
        folder.finish(sim)

    # -- the end -----------------------------------------------------------------------
    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        assert self.folder is not None
        self.folder.close()
        self._fill()
        if self.info.status == "interrupted" and self._failed_on_disk():
            if self._alone:  # a rank died first and the launcher's stop followed: its record stays
                os._exit(130)
            self.info.status = "failed"
            return
        self._write_info(any_rank=self._alone)
        if self._alone:
            self._abandon()

    def _failed_on_disk(self) -> bool:
        """Whether run.json already says ``failed`` (a watchdog's record of a rank that died)."""
        import json
        assert self.folder is not None
        try:
            return json.loads((self.folder.path / "run.json").read_text()).get("status") == "failed"
        except (OSError, ValueError, AttributeError):
            return False

    def _write_info(self, any_rank: bool = False) -> None:
        assert self.folder is not None
        try:
            self.folder.write_info(self.info, any_rank=any_rank)
        except OutputError as e:
            log.error(f"run.json cannot be written: {e}")

    def _fill(self) -> None:
        info, sim = self.info, self.sim
        info.finished = now()
        info.wall_time = time.perf_counter() - self.t_start
        if sim is None:
            return
        info.dofs = sim.dofs
        info.solved_steps = int(sim.dyn.steps)
        info.skipped_steps = int(sim.skipped)
        info.steps = info.solved_steps + info.skipped_steps
        info.t_reached = float(sim.dyn.t)
        info.factorizations = int(sim.dyn.factorizations)
        info.smoothed_steps = [float(f"{t:.9g}") for t in sim.smoothed_steps]
        # solves with the existing factors for the columns A^{-1} e_t of the local system
        info.greens_solves = int(sim.lcm.columns.solves)
        info.timings = {"setup": info.setup_time, "lcm": sim.times.lcm, "solve": sim.times.solve,
                        "output": sim.times.output}
        if sim.lcm.flexible:
            loc = sim.lcm.local
            info.coupling = {"iterations_total": int(loc.iterations_total),
                             "iterations_max": int(loc.iterations_max), "steps": int(loc.steps),
                             "iterations_mean": loc.iterations_total / max(loc.steps, 1)}

    def _abandon(self) -> None:
        """This rank stopped and the others did not follow within :data:`AGREE_TIMEOUT`: say
        why on stderr (no other rank can) and end the whole job."""
        info, comm = self.info, self.comm
        if info.status == "interrupted":  # the others had the signal too: their watchers end them
            os._exit(130)
        signals.say(f"needle-dolfinx: error: rank {comm.rank}: {info.status}: {info.error}", any_rank=True)
        if comm.size > 1:
            comm.Abort(1)  # the others wait in a collective call and had no signal
        os._exit(1)

    def _report(self) -> None:
        info, path = self.info, self.out
        if self.comm.rank != 0:
            return
        if info.smoothed_steps:
            ts, k = info.smoothed_steps, len(info.smoothed_steps)
            log.warning(f"{k} step{'s' * (k != 1)} stalled with friction.law = 'sign' (a region switching between "
                        f"stick and slip at every iteration) and {'were' if k != 1 else 'was'} solved with the tanh "
                        f"law (friction.v_s = {self.scene.friction.v_s:g} m/s): t = "
                        f"{', '.join(f'{t:g}' for t in ts[:5])}{', ...' if k > 5 else ''} s (run.json: smoothed_steps)")
        if info.status == "completed":
            log.info(f"completed in {info.wall_time:.1f} s ({info.solved_steps} steps solved, "
                     f"{info.skipped_steps} at rest); results in {path}/")
        elif info.status == "interrupted":
            log.warning(f"interrupted at t = {info.t_reached:.4g} s; what was computed is in {path}/ "
                        f"(redraw with: needle-dolfinx plot {path})")
        else:
            log.error(f"{info.status}: {info.error}" + (" (traceback in run.json)" if info.traceback else ""))

    def _draw(self) -> None:
        draw = self.scene.output.figures if self.figures is None else self.figures
        if not (draw and self.info.status in ("completed", "diverged") and self.comm.rank == 0):
            return
        from needle_dolfinx import plotting
        try:
            made = plotting.plot_folder(Path(self.out))
            log.info("figures: " + ", ".join(str(p) for p in made))
        except KeyboardInterrupt:
            log.warning("figures skipped (interrupted)")
        except (plotting.PlotError, OSError) as e:
            log.warning(f"figures skipped: {e}")

    # -- for the stop watcher ----------------------------------------------------------
    def record_stop(self, status: str, error: str, any_rank: bool = True) -> bool:
        """Record in run.json that the run stopped, from any thread of any rank.

        For the stops that no ``except`` clause can see in time: a signal while the main
        thread is inside a long call of C (meshing), or a rank left alone in a collective
        call by another rank's failure; and by the main thread as it takes a stop, before
        it closes the folder (a close longer than ``signals.STOP_GRACE`` ends with the
        watcher's exit, which then finds the stop recorded). Leaves a run.json that
        already says how the run ended alone.

        Args:
            status: ``interrupted`` or ``failed``.
            error: the one-line reason.
            any_rank: write from this rank even if it is not rank 0.

        Returns:
            Whether run.json was written.
        """
        import json
        folder, info = self.folder, self.info
        if folder is None or info.status != "running":
            return False
        try:
            on_disk = json.loads((folder.path / "run.json").read_text()).get("status")
        except (OSError, ValueError):
            on_disk = "running"
        if on_disk != "running":
            return False
        self._fill()
        info.status, info.error = status, error
        try:
            folder.write_info(info, any_rank=any_rank)
        except OutputError:
            return False
        return True


def run(scene, out: str | Path, *, sim=None, comm=None, progress: bool = False,
        scene_file: str | None = None, command: list | None = None, figures: bool | None = None,
        overwrite: bool = True, strict: bool = False) -> RunInfo:
    """Run a scene into the results folder ``out``; returns what run.json says.

    Interrupts (KeyboardInterrupt, i.e. Ctrl-C, or the stop signals turned into one by the
    CLI), divergence and errors writing the folder (:class:`OutputError`: a full disk) end
    the run with the folder kept: the CSV rows so far and a run.json with the status.
    Other exceptions are recorded as ``failed`` (with the traceback) and re-raised.

    Under MPI the ranks agree on every stop: a failure of rank 0's files stops every rank
    at the same step; an exception that only some ranks see is waited for by the others
    for :data:`AGREE_TIMEOUT` s, then the failing rank records it and aborts the job.

    Args:
        scene: a validated scene.
        out: the results folder (see :func:`~needle_dolfinx.output.check_out_dir`).
        sim: a :class:`~needle_dolfinx.simulation.Simulation` of ``scene`` already built
            (default: built here, its set-up time counted in the wall time).
        comm: MPI communicator (default: the simulation's, or COMM_WORLD).
        progress: show a tqdm progress bar (rank 0 only).
        scene_file: where the scene came from, for run.json.
        command: the command line, for run.json.
        figures: draw the figures at the end (default: the scene's ``output.figures``).
        overwrite: replace an earlier run's results in ``out``.
        strict: refuse any non-empty folder that is not a results folder.

    Returns:
        The run's record (:class:`~needle_dolfinx.output.RunInfo`).

    Raises:
        OutputError: on every rank, if the folder is refused or cannot be created or
            written before the run starts (nothing was run).
    """
    return Runner(scene, out, sim=sim, comm=comm, progress=progress, scene_file=scene_file, command=command,
                  figures=figures, overwrite=overwrite, strict=strict).run()

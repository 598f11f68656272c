"""The results folder of a run, written as the run goes.

A results folder holds:

- ``scene.toml``: the scene as run, every default resolved and commented;
- ``timeseries.csv``: one row per time step (and one at t = 0), the columns of
  :data:`needle_dolfinx.simulation.COLUMNS` in SI units, flushed row by row;
- ``fields.xdmf`` + ``fields.h5``: displacement ``u`` and velocity ``v`` at the scene's
  ``output.interval``, for ParaView (written by all ranks together);
- ``snapshots.npz``: the deformed mesh at the six moments of the paper's Fig. 9, so that
  the figures can be redrawn from the folder alone (``needle-dolfinx plot DIR``);
- ``fig9_snapshots.png`` and ``fig10.png`` (:mod:`needle_dolfinx.plotting`);
- ``run.json``: versions, wall time, steps, skipped steps, dofs, factorizations and the
  status: ``running`` while it runs, then ``completed``, ``interrupted`` (Ctrl-C or
  SIGTERM), ``diverged`` (:class:`~needle_dolfinx.simulation.DivergenceError`) or
  ``failed`` (any other error). What was computed up to then stays in the folder.

Rank 0 writes every file except the XDMF pair.
"""
from __future__ import annotations

import datetime as _dt
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from needle_dolfinx import __version__
from needle_dolfinx.logs import log

#: The files a run writes; a folder holding a ``run.json`` is a results folder and these
#: are removed from it before a new run writes into it.
FILES = ("run.json", "scene.toml", "timeseries.csv", "fields.xdmf", "fields.h5", "snapshots.npz",
         "fig9_snapshots.png", "fig10.png", "fig11.png")


class OutputError(ValueError):
    """A results folder that cannot be used; one line, naming the folder."""


def check_out_dir(path: str | Path) -> Path:
    """Check that ``path`` can take a results folder, without creating anything.

    It may not exist yet, or be an earlier results folder (it holds a run.json), or be
    an empty directory; anything else is refused, so no user file is overwritten.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"--out {str(path)!r}: exists and is not a directory")
    if p.is_dir() and any(p.iterdir()) and not (p / "run.json").is_file():
        raise OutputError(f"--out {str(path)!r}: exists and is not a results folder (no run.json); "
                          f"choose a new or empty folder")
    for parent in p.resolve().parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"--out {str(path)!r}: {str(parent)!r} is not a directory")
            break
    return p


def versions() -> dict:
    """Versions of this package and of the stack under it."""
    import dolfinx
    import petsc4py
    from mpi4py import MPI
    return {"needle_dolfinx": __version__, "dolfinx": dolfinx.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "mpi": MPI.Get_library_version().replace("\x00", "").splitlines()[0].strip().rstrip(",")}


def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.10g}"


@dataclass
class RunInfo:
    """What run.json records."""

    status: str = "running"
    scene: str = ""
    scene_file: str | None = None
    command: list = field(default_factory=list)
    started: str = ""
    finished: str | None = None
    wall_time: float = 0.0
    setup_time: float = 0.0
    t_reached: float = 0.0
    t_end: float = 0.0
    steps: int = 0
    solved_steps: int = 0
    skipped_steps: int = 0
    dofs: int = 0
    factorizations: int = 0
    greens_solves: int = 0
    mpi_size: int = 1
    timings: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    error: str | None = None


class ResultsFolder:
    """Writes one run's results folder (see the module docstring).

    Args:
        path: the folder; created (with its parents) by rank 0. Earlier results in it
            are removed first; :func:`check_out_dir` should have accepted it.
        scene: the validated scene.
        comm: the simulation's communicator.
    """

    def __init__(self, path: str | Path, scene, comm) -> None:
        self.path, self.scene, self.comm = Path(path), scene, comm
        self.rank0 = comm.rank == 0
        self._csv = self._xdmf = None
        self._snap = None
        if self.rank0:
            self.path.mkdir(parents=True, exist_ok=True)
            for name in FILES:
                (self.path / name).unlink(missing_ok=True)
        comm.Barrier()

    # -- files ------------------------------------------------------------------------
    def write_scene(self, source: str | None = None) -> None:
        from needle_dolfinx import scene as sc
        if self.rank0:
            header = (f"Scene as run by needle-dolfinx {__version__}, every default resolved"
                      + (f"\nfrom: {source}" if source else "") + "\nUnits: SI (m, s, kg, N, Pa).")
            (self.path / "scene.toml").write_text(sc.dumps(self.scene, comments=True, header=header))

    def write_info(self, info: RunInfo) -> None:
        if self.rank0:
            tmp = self.path / "run.json.tmp"
            tmp.write_text(json.dumps(info.__dict__, indent=2) + "\n")
            tmp.replace(self.path / "run.json")  # never a half-written run.json

    def open_timeseries(self, columns) -> None:
        self.columns = list(columns)
        if self.rank0:
            self._csv = open(self.path / "timeseries.csv", "w", newline="")
            self._csv.write(",".join(self.columns) + "\n")
            self._csv.flush()

    def write_row(self, row: dict) -> None:
        if self._csv is not None:
            # One write call per row: an interrupt lands between rows, never inside one.
            self._csv.write(",".join(_fmt(row[c]) for c in self.columns) + "\n")
            self._csv.flush()

    def open_fields(self, sim) -> None:
        """XDMF time series of u and v (collective)."""
        from dolfinx import io
        self._xdmf = io.XDMFFile(self.comm, str(self.path / "fields.xdmf"), "w")
        self._xdmf.write_mesh(sim.V.mesh)

    def write_fields(self, sim) -> None:
        if self._xdmf is not None:
            self._xdmf.write_function(sim.dyn.u, sim.dyn.t)
            self._xdmf.write_function(sim.dyn.v, sim.dyn.t)

    # -- snapshots for Fig. 9 ------------------------------------------------------------
    def open_snapshots(self, sim) -> None:
        """Gather the reference mesh on rank 0 (global numbering of the P1 blocks)."""
        V = sim.V
        imap = V.dofmap.index_map
        n_own = imap.size_local
        from needle_dolfinx import compat
        n_cells = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
        cells = compat.dofmap_array(V)[:n_cells]
        tri = imap.local_to_global(cells.ravel().astype(np.int32)).reshape(-1, 3)
        gid = np.arange(*imap.local_range)
        X_own = V.tabulate_dof_coordinates()[:n_own, :2].copy()  # sim.X is the needle band's
        parts = self.comm.gather((gid, X_own, tri), root=0)
        self._own = n_own
        if self.rank0:
            N = imap.size_global
            X = np.zeros((N, 2))
            for g, x, _ in parts:
                X[g] = x
            self._snap = {"X": X, "triangles": np.concatenate([p[2] for p in parts]),
                          "U": [], "times": [], "labels": [], "tips": [], "lc": []}
        self._snap_gid = gid

    def write_snapshot(self, sim, label: str, l_c: float) -> None:
        u = sim.dyn.u.x.array.reshape(-1, 2)[:self._own].copy()
        parts = self.comm.gather((self._snap_gid, u), root=0)
        if not self.rank0:
            return
        U = np.zeros_like(self._snap["X"])
        for g, ug in parts:
            U[g] = ug
        s = self._snap
        s["U"].append(U)
        s["times"].append(sim.dyn.t)
        s["labels"].append(label)
        s["tips"].append(sim.needle.tip(sim.dyn.t))
        s["lc"].append(l_c)
        nd, ms = sim.needle, self.scene["mesh"]
        tmp = self.path / "snapshots.tmp.npz"
        np.savez_compressed(tmp, X=s["X"], triangles=s["triangles"], U=np.array(s["U"]),
                            times=np.array(s["times"]), labels=np.array(s["labels"]),
                            tips=np.array(s["tips"]), contact_length=np.array(s["lc"]),
                            origin=nd.origin, n=nd.n, radius=nd.radius,
                            block=np.array([ms["width"], ms["height"]]))
        tmp.replace(self.path / "snapshots.npz")

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self._xdmf is not None:
            self._xdmf.close()
            self._xdmf = None


def _progress_bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5, leave=False)


def run(scene, out: str | Path, *, sim=None, comm=None, progress: bool = False,
        scene_file: str | None = None, command: list | None = None, figures: bool | None = None) -> RunInfo:
    """Run a scene into the results folder ``out``; returns what run.json says.

    Interrupts (KeyboardInterrupt, i.e. Ctrl-C, or SIGTERM turned into one by the CLI)
    and divergence end the run with the folder kept: the CSV rows so far and a run.json
    with the status. Other exceptions are recorded as ``failed`` and re-raised.

    Args:
        scene: a validated scene.
        out: the results folder (see :func:`check_out_dir`).
        sim: a :class:`~needle_dolfinx.simulation.Simulation` of ``scene`` already built
            (default: built here, its set-up time counted in the wall time).
        comm: MPI communicator (default: the simulation's, or COMM_WORLD).
        progress: show a tqdm progress bar (rank 0 only).
        scene_file: where the scene came from, for run.json.
        command: the command line, for run.json.
        figures: draw the figures at the end (default: the scene's ``output.figures``).
    """
    from mpi4py import MPI
    from needle_dolfinx import logs
    from needle_dolfinx.simulation import COLUMNS, DivergenceError, Simulation

    comm = comm or (sim.comm if sim is not None else MPI.COMM_WORLD)
    t_start = time.perf_counter()
    info = RunInfo(scene=scene["scene"]["name"], scene_file=scene_file, command=command or sys.argv,
                   started=_now(), t_end=scene["time"]["t_end"], mpi_size=comm.size, versions=versions())
    folder = ResultsFolder(out, scene, comm)
    folder.write_scene(scene_file)
    folder.write_info(info)
    bar = None
    try:
        try:
            if sim is None:
                log.info("building the tissue mesh and the operators")
                sim = Simulation.from_scene(scene, comm)
            logs.silence_jit()  # Simulation mutes every INFO message; unmute ours
            info.setup_time = time.perf_counter() - t_start
            info.dofs = sim.dofs
            dt = scene["time"]["dt"]
            log.info(f"scene '{info.scene}': {sim.dofs} dofs, {sim.n_steps} steps of {dt:g} s "
                     f"to t = {scene['time']['t_end']:g} s, friction law '{scene['friction']['law']}'")
            folder.open_timeseries(COLUMNS)
            folder.write_row(sim.observables(False))
            interval = scene["output"]["interval"]
            every = max(1, int(round(interval / dt))) if interval > 0 else 0
            if every:
                folder.open_fields(sim)
                folder.write_fields(sim)
            from needle_dolfinx.plotting import snapshot_times
            targets = [(label, int(round(t / dt))) for label, t in snapshot_times(scene)]
            folder.open_snapshots(sim)
            pending = sorted(targets, key=lambda lt: lt[1])
            while pending and pending[0][1] <= 0:
                folder.write_snapshot(sim, pending.pop(0)[0], 0.0)
            bar = _progress_bar(sim.n_steps, info.scene, progress and comm.rank == 0)
            state = {"k": 0}

            def on_step(row: dict) -> None:
                state["k"] += 1
                k = state["k"]
                folder.write_row(row)
                if every and k % every == 0:
                    folder.write_fields(sim)
                while pending and _due(*pending[0], k, row, comm):
                    folder.write_snapshot(sim, pending.pop(0)[0], row["contact_length"])
                info.t_reached = row["t"]
                if bar is not None:
                    bar.update(1)
                    if k % 100 == 0:
                        bar.set_postfix_str(f"t={row['t']:.3f} s l_c={1e3 * row['contact_length']:.1f} mm",
                                            refresh=False)

            sim.run(on_step=on_step)
            for label, _ in pending:  # the tissue never let go of the needle
                folder.write_snapshot(sim, f"end, not separated" if label == SEPARATION else label,
                                      sim.observables(False)["contact_length"])
            info.status = "completed"
        except KeyboardInterrupt:
            info.status = "interrupted"
            info.error = "interrupted by the user (SIGINT/SIGTERM)"
        except DivergenceError as e:
            info.status = "diverged"
            info.error = str(e)
        except BaseException as e:
            info.status = "failed"
            info.error = f"{type(e).__name__}: {e}"
            raise
        finally:
            if bar is not None:
                bar.close()
            folder.close()
            _fill(info, sim, t_start)
            folder.write_info(info)
    except KeyboardInterrupt:  # a second Ctrl-C while closing: keep what is written
        info.status = "interrupted"
        folder.write_info(info)
    if info.status == "completed":
        log.info(f"completed in {info.wall_time:.1f} s ({info.solved_steps} steps solved, "
                 f"{info.skipped_steps} at rest); results in {folder.path}/")
    elif info.status == "interrupted":
        log.warning(f"interrupted at t = {info.t_reached:.4g} s; what was computed is in {folder.path}/ "
                    f"(redraw with: needle-dolfinx plot {folder.path})")
    else:
        log.error(f"{info.status}: {info.error}")
    draw = scene["output"]["figures"] if figures is None else figures
    if draw and info.status in ("completed", "diverged") and comm.rank == 0:
        try:
            from needle_dolfinx import plotting
            made = plotting.plot_folder(folder.path)
            log.info("figures: " + ", ".join(str(p) for p in made))
        except KeyboardInterrupt:
            log.warning("figures skipped (interrupted)")
    comm.Barrier()
    return info


SEPARATION = "after separation"


def _due(label: str, k_target: int, k: int, row: dict, comm) -> bool:
    """Whether the snapshot ``label`` is due at step k: its step is reached and, for the
    one after separation, the needle has left the tissue (a dragged-up tissue can hold
    on to the needle after its tip is back at the reference surface). The same answer
    on every rank (the snapshot is gathered)."""
    if k < k_target:
        return False
    if label != SEPARATION:
        return True
    from mpi4py import MPI
    n = row["n_regions"]
    return (comm.allreduce(n, op=MPI.MAX) if comm.size > 1 else n) == 0


def _fill(info: RunInfo, sim, t_start: float) -> None:
    info.finished = _now()
    info.wall_time = time.perf_counter() - t_start
    if sim is None:
        return
    info.dofs = sim.dofs
    info.solved_steps = int(sim.dyn.steps)
    info.skipped_steps = int(sim.skipped)
    info.steps = info.solved_steps + info.skipped_steps
    info.t_reached = float(sim.dyn.t)
    info.factorizations = int(sim.dyn.factorizations)
    # solves with the existing factors for the columns A^{-1} e_t of the local system
    info.greens_solves = int(sim.lcm.columns.solves)
    info.timings = {"setup": info.setup_time, "lcm": sim.times.lcm, "solve": sim.times.solve,
                    "output": sim.times.output}

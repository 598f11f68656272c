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
  SIGTERM/SIGHUP), ``diverged`` (:class:`~needle_dolfinx.simulation.DivergenceError`) or
  ``failed`` (any other error, its traceback in ``traceback``). What was computed up to
  then stays in the folder. While running, run.json is rewritten (atomically, by rename)
  every :data:`INFO_INTERVAL` seconds with ``t_reached`` and ``steps``, so even a run
  killed with SIGKILL tells how far it got;
- ``run.lock``: held (``flock``) by the run writing the folder, so that a second run into
  the same folder stops at once.

A folder is *ours* if its run.json was written by needle-dolfinx; only the files of
:data:`FILES` are ever removed from it (``overwrite``), and a folder that is not ours and
not empty is never written into. The field file is closed after every output time, so
``fields.h5`` is readable up to the last output written before any stop (a SIGKILL in the
few milliseconds of a write excepted), and every dataset that ``fields.xdmf`` names exists.

Rank 0 writes every file except the XDMF pair. Every failure is agreed on by all ranks
before the next collective call (:func:`agree`), so under MPI one failure stops every rank
with the same status.
"""
from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import platform
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from needle_dolfinx import __version__
from needle_dolfinx.logs import log
from needle_dolfinx.stops import checkpoint, critical

#: The files a run writes; ``overwrite`` removes these (and only these) from a folder of ours.
FILES = ("run.json", "scene.toml", "timeseries.csv", "fields.xdmf", "fields.h5", "snapshots.npz",
         "fig9_snapshots.png", "fig10.png", "fig11.png")
#: DOLFINx's own XDMF pair while a run writes it (see :meth:`ResultsFolder.open_fields`).
FIELDS_WORK = (".fields.xdmf", ".fields.h5")
#: The lock file held for the life of a run (kept afterwards: removing it would let two
#: later runs each lock a different file).
LOCK = "run.lock"
#: Seconds between two rewrites of run.json during a run.
INFO_INTERVAL = 2.0


class OutputError(ValueError):
    """A results folder that cannot be used or written; one line, naming the folder."""


def _is_ours(p: Path) -> bool:
    """Whether ``p`` is a results folder: it holds a run.json written by needle-dolfinx, or
    the lock file that every :class:`ResultsFolder` makes (a folder written through the
    Python API without run.json)."""
    if (p / LOCK).is_file():
        return True
    try:
        info = json.loads((p / "run.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and "status" in info and "needle_dolfinx" in (info.get("versions") or {})


def free_name(path: str | Path) -> Path:
    """The first of ``path-2``, ``path-3``, ... that does not exist."""
    p = Path(path)
    k = 2
    while p.with_name(f"{p.name}-{k}").exists():
        k += 1
    return p.with_name(f"{p.name}-{k}")


def check_out_dir(path: str | Path, overwrite: bool = False, strict: bool = True) -> Path:
    """Check that ``path`` can take a results folder, without creating anything.

    Args:
        path: the folder.
        overwrite: accept a results folder of an earlier run (its files of :data:`FILES`
            are then replaced).
        strict: refuse every non-empty folder that is not a results folder (the command
            line); else (the Python API) only one that holds a file of :data:`FILES`,
            since nothing else in it is ever touched (a demo's own figure, say).

    Returns:
        ``path`` as a Path.

    Raises:
        OutputError: ``path`` is a file; a non-empty folder that is not a results folder
            (refused even with ``overwrite``: nothing in it was written by us); an earlier
            results folder without ``overwrite``; or its parent cannot be written.
    """
    p = Path(path)
    if "\x00" in str(path):
        raise OutputError(f"--out {str(path)!r}: a path cannot hold a NUL byte")
    if p.exists() and not p.is_dir():
        raise OutputError(f"--out {str(path)!r}: exists and is not a directory")
    if p.is_dir():
        try:
            entries = [e for e in p.iterdir() if e.name != LOCK]
        except OSError as e:
            raise OutputError(f"--out {str(path)!r}: cannot be read ({e.strerror})") from None
        clash = entries if strict else [e for e in entries if e.name in FILES + FIELDS_WORK]
        if clash and not _is_ours(p):
            raise OutputError(f"--out {str(path)!r}: exists, is not empty and is not a results folder "
                              f"(no run.json or run.lock of needle-dolfinx), so it is never written into, even with "
                              f"--overwrite; choose a new or empty folder, e.g. --out {str(free_name(p))!r}")
        if entries and not overwrite:
            raise OutputError(f"--out {str(path)!r}: holds the results of an earlier run; pass --overwrite "
                              f"to replace them, or choose a free name, e.g. --out {str(free_name(p))!r}")
    for parent in [p.absolute()] + list(p.absolute().parents):
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"--out {str(path)!r}: {str(parent)!r} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"--out {str(path)!r}: {str(parent)!r} is not writable")
            break
    return p


def agree(comm, error: str | None) -> str | None:
    """The first rank's error if any rank has one, on every rank (collective).

    Args:
        comm: the run's communicator.
        error: this rank's error line, or None.

    Returns:
        None if no rank failed, else the error line of the lowest failing rank.
    """
    if comm.size == 1:
        return error
    from mpi4py import MPI
    with critical():
        first = comm.allreduce(comm.rank if error is not None else comm.size, op=MPI.MIN)
        if first == comm.size:
            return None
        return comm.bcast(error, root=first)


def _os_error(path: Path, e: OSError) -> str:
    return f"results folder {str(path)!r}: {e.strerror or e} (errno {errno.errorcode.get(e.errno, e.errno)})"


#: The run whose folder is being written, for :func:`record_stop` (one per process).
_ACTIVE: dict = {}


def versions() -> dict:
    """Versions of this package and of the stack under it."""
    import dolfinx
    import petsc4py
    from mpi4py import MPI
    return {"needle_dolfinx": __version__, "dolfinx": dolfinx.__version__,
            "petsc4py": petsc4py.__version__, "numpy": np.__version__,
            "python": platform.python_version(),
            "mpi": MPI.Get_library_version().replace("\x00", "").splitlines()[0].strip().rstrip(",")}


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
    traceback: str | None = None


class ResultsFolder:
    """Writes one run's results folder (see the module docstring).

    Args:
        path: the folder; created (with its parents) by rank 0, which locks it
            (:data:`LOCK`) for the life of this object and checks it again under the lock
            (:func:`check_out_dir`).
        scene: the validated scene.
        comm: the simulation's communicator.
        overwrite: replace the files of an earlier run (the command line's --overwrite;
            the Python API's default, since its callers name their folders in code).
        strict: see :func:`check_out_dir` (the command line's rule; the API's default
            only refuses a foreign folder that holds a file of :data:`FILES`).

    Raises:
        OutputError: on every rank, if the folder is refused, locked by another run, or
            cannot be created.
    """

    def __init__(self, path: str | Path, scene, comm, overwrite: bool = True, strict: bool = False) -> None:
        self.path, self.scene, self.comm = Path(path), scene, comm
        self.rank0 = comm.rank == 0
        self._csv: TextIO | None = None
        self._xdmf = None
        #: rank 0's snapshot data (mesh, then one entry a snapshot), from open_snapshots
        self._snap: dict[str, Any] | None = None
        self._lock = None
        self._fields_open = False
        error = None
        if self.rank0:
            try:
                check_out_dir(self.path, overwrite, strict)
                self.path.mkdir(parents=True, exist_ok=True)
                self._lock = open(self.path / LOCK, "a")
                try:
                    fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    self._lock.close()
                    self._lock = None
                    raise OutputError(f"--out {str(path)!r}: another run is writing into this folder "
                                      f"(it holds {LOCK}); choose another folder") from None
                check_out_dir(self.path, overwrite, strict)  # again, now that no one else can write
                for name in FILES + FIELDS_WORK + ("fields.xdmf.tmp", "snapshots.tmp.npz"):
                    (self.path / name).unlink(missing_ok=True)
                for tmp in self.path.glob("run.json.*.tmp"):  # a kill -9 inside a rewrite
                    tmp.unlink(missing_ok=True)
            except OutputError as e:
                error = str(e)
            except OSError as e:
                error = f"--out {str(path)!r}: cannot be created ({e.strerror or e})"
        error = agree(comm, error)
        if error is not None:
            self.release()
            raise OutputError(error)

    def release(self) -> None:
        """Let go of the folder's lock."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    # -- files ------------------------------------------------------------------------
    def write_scene(self, source: str | None = None) -> None:
        from needle_dolfinx import scene as sc
        if self.rank0:
            header = (f"Scene as run by needle-dolfinx {__version__}, every default resolved"
                      + (f"\nfrom: {source}" if source else "") + "\nUnits: SI (m, s, kg, N, Pa).")
            try:
                (self.path / "scene.toml").write_text(sc.dumps(self.scene, comments=True, header=header))
            except OSError as e:
                raise OutputError(_os_error(self.path, e)) from None

    def write_info(self, info: RunInfo, any_rank: bool = False) -> None:
        """Write run.json atomically: a temporary file of this thread, renamed.

        Args:
            info: what to write.
            any_rank: write from this rank even if it is not rank 0 (a rank that stopped
                alone, see :func:`run`).

        Raises:
            OutputError: the file cannot be written (a full disk...); no temporary is left.
        """
        if not (self.rank0 or any_rank):
            return
        tmp = self.path / f"run.json.{os.getpid()}.{threading.get_ident()}.tmp"
        text = json.dumps(info.__dict__, indent=2) + "\n"
        try:
            with open(tmp, "w") as f:
                f.write(text)
            os.replace(tmp, self.path / "run.json")  # never a half-written run.json
        except OSError as e:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            if not self._rewrite_in_place(info, text):
                raise OutputError(_os_error(self.path, e)) from None

    def _rewrite_in_place(self, info: RunInfo, text: str) -> bool:
        """On a full disk: overwrite run.json in the blocks it already has (no new space
        needed), without the traceback if that is what does not fit. Returns success."""
        path = self.path / "run.json"
        try:
            room = os.stat(path).st_blocks * 512
            if len(text.encode()) > room and info.traceback:
                text = json.dumps({**info.__dict__, "traceback": None}, indent=2) + "\n"
            if len(text.encode()) > room:
                return False
            with open(path, "r+") as f:
                f.write(text)
                f.truncate()
            return True
        except OSError:
            return False

    def open_timeseries(self, columns) -> None:
        self.columns = list(columns)
        if self.rank0:
            try:
                self._csv = open(self.path / "timeseries.csv", "w", newline="")
                self._csv.write(",".join(self.columns) + "\n")
                self._csv.flush()
            except OSError as e:
                raise OutputError(_os_error(self.path, e)) from None

    def write_row(self, row: dict) -> None:
        """Append one row (rank 0), flushed.

        Raises:
            OutputError: the row cannot be written (on rank 0 only: see :func:`agree`).
        """
        if self._csv is not None:
            try:
                # One write call per row: an interrupt lands between rows, never inside one.
                self._csv.write(",".join(_fmt(row[c]) for c in self.columns) + "\n")
                self._csv.flush()
            except OSError as e:
                raise OutputError(_os_error(self.path, e)) from None

    def open_fields(self, sim) -> None:
        """XDMF time series of u and v (collective): the mesh now, closed after each write.

        DOLFINx writes its pair under the hidden names ``.fields.xdmf`` / ``.fields.h5``,
        and rewrites its XML in place before the data is closed; ``fields.h5`` is a second
        name (hard link) of the same file, and ``fields.xdmf`` is replaced by rename with
        DOLFINx's XML only once the data it names is closed. The hidden names go at
        :meth:`close`.
        """
        from dolfinx import io
        with critical(), io.XDMFFile(self.comm, str(self.path / FIELDS_WORK[0]), "w") as f:
            f.write_mesh(sim.V.mesh)
        self._fields_open = True
        self._linked = False
        if self.rank0:
            try:
                (self.path / "fields.h5").unlink(missing_ok=True)
                os.link(self.path / FIELDS_WORK[1], self.path / "fields.h5")
                self._linked = True
            except OSError:  # no hard links here: fields.xdmf then names .fields.h5
                pass
        self._publish_fields()

    def _publish_fields(self) -> None:
        """Replace fields.xdmf by DOLFINx's XML (rank 0; after a collective close)."""
        if not self.rank0:
            return
        try:
            text = (self.path / FIELDS_WORK[0]).read_text()
            if self._linked:
                text = text.replace(f"{FIELDS_WORK[1]}:", "fields.h5:")
            tmp = self.path / "fields.xdmf.tmp"
            tmp.write_text(text)
            os.replace(tmp, self.path / "fields.xdmf")
        except OSError as e:
            (self.path / "fields.xdmf.tmp").unlink(missing_ok=True)
            raise OutputError(_os_error(self.path, e)) from None

    def write_fields(self, sim) -> None:
        """Append u and v at the current time (collective; see :meth:`open_fields`).

        Raises:
            OutputError: on rank 0, if fields.xdmf cannot be replaced (see :func:`agree`).
        """
        if self._fields_open:
            from dolfinx import io
            with critical(), io.XDMFFile(self.comm, str(self.path / FIELDS_WORK[0]), "a") as f:
                f.write_function(sim.dyn.u, sim.dyn.t)
                f.write_function(sim.dyn.v, sim.dyn.t)
            self._publish_fields()

    # -- snapshots for Fig. 9 ------------------------------------------------------------
    def open_snapshots(self, sim) -> None:
        """Gather the reference mesh on rank 0 (global numbering of the P1 blocks)."""
        V = sim.V
        imap = V.dofmap.index_map
        n_own = imap.size_local
        from needle_dolfinx import compat
        n_cells = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
        dim = self._dim = V.mesh.topology.dim
        cells = compat.dofmap_array(V)[:n_cells, :dim + 1]  # the vertices (P1, P2)
        tri = imap.local_to_global(cells.ravel().astype(np.int32)).reshape(-1, dim + 1)
        gid = np.arange(*imap.local_range)
        X_own = V.tabulate_dof_coordinates()[:n_own, :dim].copy()  # sim.X is the needle band's
        parts = self.comm.gather((gid, X_own, tri), root=0)
        self._own = n_own
        if self.rank0:
            N = imap.size_global
            X = np.zeros((N, dim))
            for g, x, _ in parts:
                X[g] = x
            # 2D: the triangles; 3D: the tetrahedra, sliced through the axis plane by the plot
            self._snap = {"X": X, "cells": np.concatenate([p[2] for p in parts]),
                          "U": [], "times": [], "labels": [], "tips": [], "lc": []}
        self._snap_gid = gid

    def write_snapshot(self, sim, label: str, l_c: float) -> None:
        u = sim.dyn.u.x.array.reshape(-1, self._dim)[:self._own].copy()
        parts = self.comm.gather((self._snap_gid, u), root=0)
        if not self.rank0:
            return
        s = self._snap
        assert s is not None  # open_snapshots made it on rank 0
        U = np.zeros_like(s["X"])
        for g, ug in parts:
            U[g] = ug
        s["U"].append(U)
        s["times"].append(sim.dyn.t)
        s["labels"].append(label)
        s["tips"].append(sim.needle.tip(sim.dyn.t))
        s["lc"].append(l_c)
        nd, ms = sim.needle, self.scene["mesh"]
        tmp = self.path / "snapshots.tmp.npz"
        mesh_cells = {"triangles" if self._dim == 2 else "tetrahedra": s["cells"]}
        block = ([ms["width"], ms["height"]] if self._dim == 2
                 else [ms["width"], ms["depth"], ms["height"]])
        try:
            np.savez_compressed(tmp, X=s["X"], U=np.array(s["U"]),
                                times=np.array(s["times"]), labels=np.array(s["labels"]),
                                tips=np.array(s["tips"]), contact_length=np.array(s["lc"]),
                                origin=nd.origin, n=nd.n, radius=nd.radius,
                                block=np.array(block), **mesh_cells)
            tmp.replace(self.path / "snapshots.npz")
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise OutputError(_os_error(self.path, e)) from None

    def close(self) -> None:
        """Close the CSV (errors ignored: the run's status records the first one) and
        drop the field files' hidden names (fields.h5 is the same file)."""
        if self._csv is not None:
            try:
                self._csv.close()
            except OSError:
                pass
            self._csv = None
        if self._fields_open and self.rank0 and self._linked:
            for name in FIELDS_WORK:
                try:
                    (self.path / name).unlink(missing_ok=True)
                except OSError:
                    pass
        self._fields_open = False


def _progress_bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5, leave=False)


def record_stop(status: str, error: str) -> bool:
    """Record in run.json that the active run stopped, from any thread of any rank.

    For the stops that no ``except`` clause can see in time: a signal while the main thread
    is inside a long call of C (meshing), or a rank left alone in a collective call by
    another rank's failure. Leaves a run.json that already says how the run ended alone.

    Args:
        status: ``interrupted`` or ``failed``.
        error: the one-line reason.

    Returns:
        Whether run.json was written.
    """
    folder, info = _ACTIVE.get("folder"), _ACTIVE.get("info")
    if folder is None or info is None or info.status != "running":
        return False
    try:
        on_disk = json.loads((folder.path / "run.json").read_text()).get("status")
    except (OSError, ValueError):
        on_disk = "running"
    if on_disk != "running":
        return False
    info.status, info.error = status, error
    info.finished = _now()
    info.wall_time = time.perf_counter() - _ACTIVE.get("t_start", time.perf_counter())
    try:
        folder.write_info(info, any_rank=True)
    except OutputError:
        return False
    return True


def stop_inside(err: BaseException) -> KeyboardInterrupt | None:
    """The stop (a KeyboardInterrupt: SIGINT or the handlers' signals) that ``err`` wraps, if any.

    A signal handler's exception raised while numba's compiled code runs comes out as a
    SystemError ("returned a result with an exception set") whose context is the stop; the
    run is then interrupted, not failed.
    """
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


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


def run(scene, out: str | Path, *, sim=None, comm=None, progress: bool = False,
        scene_file: str | None = None, command: list | None = None, figures: bool | None = None,
        overwrite: bool = True, strict: bool = False) -> RunInfo:
    """Run a scene into the results folder ``out``; returns what run.json says.

    Interrupts (KeyboardInterrupt, i.e. Ctrl-C, or SIGTERM/SIGHUP turned into one by the
    CLI), divergence and errors writing the folder (:class:`OutputError`: a full disk) end
    the run with the folder kept: the CSV rows so far and a run.json with the status.
    Other exceptions are recorded as ``failed`` (with the traceback) and re-raised.

    Under MPI the ranks agree on every stop: a failure of rank 0's files stops every rank
    at the same step; an exception that only some ranks see is waited for by the others
    for :data:`AGREE_TIMEOUT` s, then the failing rank records it and aborts the job.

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
        overwrite: replace an earlier run's results in ``out`` (see :class:`ResultsFolder`).
        strict: refuse any non-empty folder that is not a results folder (see
            :func:`check_out_dir`).

    Raises:
        OutputError: on every rank, if the folder is refused or cannot be created or
            written before the run starts (nothing was run).
    """
    from mpi4py import MPI
    from needle_dolfinx import logs
    from needle_dolfinx.simulation import DivergenceError, Simulation

    comm = comm or (sim.comm if sim is not None else MPI.COMM_WORLD)
    t_start = time.perf_counter()
    info = RunInfo(scene=scene["scene"]["name"], scene_file=scene_file, command=command or sys.argv,
                   started=_now(), t_end=scene["time"]["t_end"], mpi_size=comm.size, versions=versions())
    from needle_dolfinx import compat
    compat.silence_hdf5()  # a failed write raises; its HDF5 error stack would flood stderr
    folder = ResultsFolder(out, scene, comm, overwrite=overwrite, strict=strict)
    err_comm = comm.Dup() if comm.size > 1 else None
    error = None
    try:
        folder.write_scene(scene_file)
        folder.write_info(info)
    except OutputError as e:
        error = str(e)
    error = agree(comm, error)
    if error is not None:
        folder.release()
        raise OutputError(error)
    _ACTIVE.update(folder=folder, info=info, t_start=t_start)
    bar = None
    reraise = None  # an unexpected error: recorded, logged, then raised again
    alone = False  # this rank stopped and the others did not follow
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
            from needle_dolfinx.plotting import snapshot_times
            targets = [(label, int(round(t / dt))) for label, t in snapshot_times(scene)]
            interval = scene["output"]["interval"]
            every = max(1, int(round(interval / dt))) if interval > 0 else 0
            error = None
            try:
                folder.open_timeseries(sim.columns)
                folder.write_row(sim.observables(False))
            except OutputError as e:
                error = str(e)
            error = agree(comm, error)
            if error is not None:
                raise OutputError(error)
            if every:
                folder.open_fields(sim)
                folder.write_fields(sim)
            folder.open_snapshots(sim)
            pending = sorted(targets, key=lambda lt: lt[1])
            error = None
            try:
                while pending and pending[0][1] <= 0:
                    folder.write_snapshot(sim, pending.pop(0)[0], 0.0)
            except OutputError as e:
                error = str(e)
            error = agree(comm, error)
            if error is not None:
                raise OutputError(error)
            bar = _progress_bar(sim.n_steps, info.scene, progress and comm.rank == 0)
            k_done, written = 0, time.monotonic()  # steps done; when run.json was last written

            def on_step(row: dict) -> None:
                nonlocal k_done, written
                checkpoint()
                k_done += 1
                k = k_done
                info.t_reached, info.steps = float(row["t"]), k
                error = None
                try:
                    if every and k % every == 0:
                        folder.write_fields(sim)  # rank 0 may fail replacing fields.xdmf: agreed below
                    folder.write_row(row)
                    while pending and _due(*pending[0], k, row, comm):
                        folder.write_snapshot(sim, pending.pop(0)[0], row["contact_length"])
                    if k == 1 or time.monotonic() - written >= INFO_INTERVAL:
                        info.solved_steps, info.skipped_steps = int(sim.dyn.steps), int(sim.skipped)
                        folder.write_info(info)
                        written = time.monotonic()
                except OutputError as e:
                    error = str(e)
                error = agree(comm, error)  # before the next step's collective calls
                if error is not None:
                    raise OutputError(error)
                if bar is not None:
                    bar.update(1)
                    if k % 100 == 0:
                        bar.set_postfix_str(f"t={row['t']:.3f} s l_c={1e3 * row['contact_length']:.1f} mm",
                                            refresh=False)

            sim.run(on_step=on_step)
            error = None
            try:
                for label, _ in pending:  # the tissue never let go of the needle
                    folder.write_snapshot(sim, "end, not separated" if label == SEPARATION else label,
                                          sim.observables(False)["contact_length"])
            except OutputError as e:
                error = str(e)
            error = agree(comm, error)
            if error is not None:
                raise OutputError(error)
            info.status = "completed"
        except KeyboardInterrupt as e:
            info.status = "interrupted"
            info.error = f"interrupted by {getattr(e, 'signal_name', None) or 'the user (SIGINT)'}"
            alone = not _all_stopped(err_comm, AGREE_TIMEOUT["interrupted"])
        except DivergenceError as e:
            info.status = "diverged"
            info.error = str(e)
            alone = not _all_stopped(err_comm, AGREE_TIMEOUT["failed"])
        except OutputError as e:
            info.status = "failed"
            info.error = str(e)
        except Exception as e:
            stop = stop_inside(e)
            if stop is not None:  # a stop raised inside compiled code, wrapped on its way out
                info.status = "interrupted"
                info.error = f"interrupted by {getattr(stop, 'signal_name', None) or 'the user (SIGINT)'}"
                alone = not _all_stopped(err_comm, AGREE_TIMEOUT["interrupted"])
            else:
                info.status = "failed"
                info.error = f"{type(e).__name__}: {e}"
                info.traceback = traceback.format_exc()
                alone = not _all_stopped(err_comm, AGREE_TIMEOUT["failed"])
                reraise = e
        finally:
            if bar is not None:
                bar.close()
            folder.close()
            _fill(info, sim, t_start)
            try:
                folder.write_info(info, any_rank=alone)
            except OutputError as e:
                log.error(f"run.json cannot be written: {e}")
            if alone:
                _abandon(comm, info)
    except KeyboardInterrupt:  # a second Ctrl-C while closing: keep what is written
        info.status = "interrupted"
        try:
            folder.write_info(info)
        except OutputError:
            pass
    finally:
        _ACTIVE.clear()
    if comm.rank != 0:
        pass
    elif info.status == "completed":
        log.info(f"completed in {info.wall_time:.1f} s ({info.solved_steps} steps solved, "
                 f"{info.skipped_steps} at rest); results in {folder.path}/")
    elif info.status == "interrupted":
        log.warning(f"interrupted at t = {info.t_reached:.4g} s; what was computed is in {folder.path}/ "
                    f"(redraw with: needle-dolfinx plot {folder.path})")
    else:
        log.error(f"{info.status}: {info.error}" + (" (traceback in run.json)" if info.traceback else ""))
    draw = scene["output"]["figures"] if figures is None else figures
    if draw and info.status in ("completed", "diverged") and comm.rank == 0:
        try:
            from needle_dolfinx import plotting
            made = plotting.plot_folder(folder.path)
            log.info("figures: " + ", ".join(str(p) for p in made))
        except KeyboardInterrupt:
            log.warning("figures skipped (interrupted)")
        except (plotting.PlotError, OSError) as e:
            log.warning(f"figures skipped: {e}")
    folder.release()
    if err_comm is not None:
        err_comm.Free()
    comm.Barrier()
    if reraise is not None:
        raise reraise
    return info


def _abandon(comm, info: RunInfo) -> None:
    """This rank stopped and the others did not follow within :data:`AGREE_TIMEOUT`: say
    why on stderr (no other rank can) and end the whole job."""
    if info.status == "interrupted":  # the others had the signal too: their watchers end them
        os._exit(130)
    try:
        sys.stderr.write(f"needle-dolfinx: error: rank {comm.rank}: {info.status}: {info.error}\n")
        sys.stderr.flush()
    except OSError:
        pass
    if comm.size > 1:
        comm.Abort(1)  # the others wait in a collective call and had no signal
    os._exit(1)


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

"""Where a fit's forward runs go: this process, spawned worker processes, or an MPI pool.

More in docs/design.md, "Fit speed: build once, run many".
"""
from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Mapping, Sequence

import numpy as np

__all__ = ["KINDS", "Pool", "WorkersLost", "mpi_pool_workers", "petsc_on_self", "checked_run"]

#: The pool kinds: ``serial`` (this process), ``processes`` (spawned workers on this
#: machine), ``mpi`` (the workers of an mpi4py.futures pool, one MPI rank each).
KINDS = ("serial", "processes", "mpi")


class WorkersLost(RuntimeError):
    """A forward-run process died (killed, out of memory): the fit ends with its best point."""


def mpi_pool_workers() -> int:
    """The workers of the mpi4py.futures pool this process manages, 0 if none.

    Under ``mpirun -n N python -m mpi4py.futures -m needle_dolfinx fit ...`` rank 0 runs
    the command and ranks 1 .. N-1 wait for its tasks (mpi4py 3.1's shared pool:
    ``mpi4py.futures._lib.SharedPool`` is set on the manager).
    """
    if "mpi4py.futures" not in sys.modules:  # not started through mpi4py.futures
        return 0
    from mpi4py.futures import _lib
    if getattr(_lib, "SharedPool", None) is None:
        return 0
    from mpi4py import MPI
    return MPI.COMM_WORLD.Get_size() - 1


def petsc_on_self() -> None:
    """PETSc's world made this process alone (before PETSc is first imported): a rank of
    an mpi4py.futures pool runs its own serial simulations, and PETSc's initialization on
    MPI_COMM_WORLD, collective, would wait for ranks busy elsewhere."""
    if "petsc4py.PETSc" in sys.modules:
        return
    import petsc4py
    from mpi4py import MPI
    petsc4py.init(comm=MPI.COMM_SELF)


def checked_run(model, params: Mapping[str, float], n: int):
    """(force, None, seconds) of a run, or (None, one-line reason, seconds) when it failed."""
    t0 = time.perf_counter()
    try:
        f = np.asarray(model.simulate(params), dtype=float)
    except Exception as e:  # any failure of a forward run is counted, not raised
        msg = str(e).splitlines()[0] if str(e) else ""
        return None, f"{type(e).__name__}: {msg}", time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    if f.shape != (n,):
        return None, f"simulate returned shape {f.shape}, expected ({n},)", seconds
    if not np.all(np.isfinite(f)):
        return None, "simulate returned a non-finite force", seconds
    return f, None, seconds


_WORKER_MODELS: dict = {}


def _init_worker(models) -> None:
    # The models are sent once per worker, not with every run.
    global _WORKER_MODELS
    _WORKER_MODELS = dict(models)
    from needle_dolfinx.signals import worker_init
    worker_init()  # stops are the fit's; a worker dies with it


def _worker_run(task):
    name, params, n = task
    return checked_run(_WORKER_MODELS[name], params, n)


#: An MPI worker's models: the pool's token -> its models (the latest pool's only).
_MPI_MODELS: dict = {}


def _mpi_run(task):
    # An mpi4py.futures shared pool runs the initializer of its first executor only: the
    # models come with every task (pickled once by the pool) and are unpickled once a
    # worker, so that their engines last as long as the pool.
    token, blob, name, params, n = task
    if token not in _MPI_MODELS:
        import pickle  # the signals are mpirun's: it forwards them to every rank
        petsc_on_self()
        _MPI_MODELS.clear()
        _MPI_MODELS[token] = pickle.loads(blob)
    return checked_run(_MPI_MODELS[token][name], params, n)


class Pool:
    """The runs of a fit's forward models, in this process or in a pool of workers.

    Use as a context manager: leaving it on an error (Ctrl-C, a stop) ends the workers
    without waiting for their runs. Each worker holds every model (sent once, when it
    starts), so that a run names its model and ships only its parameters; a model keeps
    its simulation's structures between runs in each worker (its engine).

    Args:
        models: name -> forward model (picklable for a pool of workers).
        jobs: runs at once: 1 runs them in this process; None: the core count, or the MPI
            pool's workers.
        context: the multiprocessing start method of a pool of processes (``spawn``:
            clean interpreters, what a parent holding MPI or PETSc state needs).
        kind: one of :data:`KINDS`; None: ``mpi`` when this process manages an
            mpi4py.futures pool (:func:`mpi_pool_workers`) and ``jobs`` != 1, else
            ``serial`` for one job and ``processes`` for more.

    Attributes:
        kind, size: the pool's kind and its number of workers (1 for ``serial``).

    Raises:
        ValueError: ``jobs`` < 1, or an MPI pool asked for without one.
    """

    def __init__(self, models: Mapping[str, object], jobs: int | None = None, context: str = "spawn",
                 kind: str | None = None) -> None:
        self.models = dict(models)
        mpi = mpi_pool_workers()
        if jobs is not None and int(jobs) < 1:
            raise ValueError(f"jobs = {jobs!r}: must be >= 1")
        if kind is None:
            kind = "serial" if jobs == 1 or (jobs is None and not mpi and _cores() == 1) else (
                "mpi" if mpi else "processes")
        if kind not in KINDS:
            raise ValueError(f"pool kind {kind!r}: must be one of {', '.join(KINDS)}")
        if kind == "mpi" and not mpi:
            raise ValueError("an MPI pool needs `mpirun -n N python -m mpi4py.futures -m needle_dolfinx ...`")
        self.kind = kind
        if kind == "serial":
            self.size = 1
        elif kind == "mpi":
            self.size = mpi if jobs is None else min(int(jobs), mpi)
        else:
            self.size = _cores() if jobs is None else int(jobs)
        self.context = context
        self._executor: Executor | None = None
        #: the wall time of every run made, s (each in the process that made it)
        self.run_times: list[float] = []

    def __enter__(self) -> "Pool":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(kill=exc_type is not None)

    def close(self, kill: bool = False) -> None:
        """Shut the workers down (if started); ``kill``: without waiting for their runs
        (processes are terminated; an MPI pool's ranks end with the command, which
        aborts the MPI job when it exits with an error)."""
        ex, self._executor = self._executor, None
        if ex is None:
            return
        if kill and isinstance(ex, ProcessPoolExecutor):
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
        ex.shutdown(wait=not kill, cancel_futures=True)

    def _start(self) -> Executor:
        if self._executor is None:
            if self.kind == "mpi":
                import pickle
                import uuid
                from mpi4py.futures import MPIPoolExecutor
                self._blob = pickle.dumps(self.models)
                self._token = uuid.uuid4().hex
                self._executor = MPIPoolExecutor()
            else:
                # workers share the cores: threaded BLAS/OpenMP inside each would
                # oversubscribe them (spawned workers read these when they start; a
                # user's own setting is kept)
                for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                    os.environ.setdefault(var, "1")
                ctx = multiprocessing.get_context(self.context)
                self._executor = ProcessPoolExecutor(max_workers=self.size, mp_context=ctx,
                                                     initializer=_init_worker, initargs=(self.models,))
        return self._executor

    def run(self, name: str, points: Sequence[Mapping[str, float]], n: int) -> list:
        """Run model ``name`` at each point: one (force or None, failure or None,
        seconds) each, in order.

        Raises:
            WorkersLost: a worker process died.
        """
        out = self._run(name, points, n)
        self.run_times += [seconds for _, _, seconds in out]
        return out

    def _run(self, name: str, points: Sequence[Mapping[str, float]], n: int) -> list:
        if self.kind == "serial":
            model = self.models[name]
            return [checked_run(model, p, n) for p in points]
        ex = self._start()
        try:
            if self.kind == "mpi":
                tasks = [(self._token, self._blob, name, dict(p), n) for p in points]
                step = self.size if self.size < mpi_pool_workers() else len(tasks)  # at most `size` at once
                out: list = []
                for i in range(0, len(tasks), max(step, 1)):
                    out += list(ex.map(_mpi_run, tasks[i:i + step]))
                return out
            return list(ex.map(_worker_run, [(name, dict(p), n) for p in points]))
        except BrokenProcessPool:
            self.close()
            raise WorkersLost("a forward-run process died (killed, out of memory, or a script "
                              "without `if __name__ == '__main__':` run with jobs > 1)") from None

    def info(self, wall_s: float | None = None) -> dict:
        """fit.json's ``timing``: the pool's kind and size, the runs' wall time (median,
        max, s) and, given the fit's wall time, the runs a minute."""
        times = np.asarray(self.run_times, float)
        out: dict = {"pool": {"kind": self.kind, "size": self.size}, "n_runs": int(times.size),
                     "run_wall_s": {"median": float(np.median(times)) if times.size else None,
                                    "max": float(times.max()) if times.size else None}}
        if wall_s is not None:
            out["runs_per_minute"] = float(60.0 * times.size / wall_s) if wall_s > 0 else None
        return out


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)

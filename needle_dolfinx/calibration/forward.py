"""The forward model a fit calls, and the runs of it in parallel processes.

A forward model maps parameter values to the simulated force at the recording's sample
times. The fit never looks inside it: the simulator-backed model (a scene driven by the
recording's motion table) and the cheap analytic models of the tests are alike to it.
"""
from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["ForwardModel", "ForwardRuns", "WorkersLost", "default_jobs", "capped_jobs"]


class WorkersLost(RuntimeError):
    """A forward-run process died (killed, out of memory): the fit ends with its best point."""


@runtime_checkable
class ForwardModel(Protocol):
    """What a fit needs of a model.

    It must be picklable (its forward runs go to other processes): hold the scene and the
    recording's times as plain data, build the expensive objects inside ``simulate``.

    Attributes:
        resolution: a JSON-ready description of the discretization used (e.g. the mesh
            size and time step), written to fit.json.

    Methods:
        simulate(params): the simulated force, N, at the recording's sample times: an array
            of the recording's length. Any exception, or a non-finite value, is a failed run.

    A model may also have ``series(params) -> (t, depth, force)``, the whole simulated time
    series (times in s from the recording's first sample, displacement in m, force in N),
    drawn in fit.png instead of the values at the sample times; and ``memory_bytes``, the
    memory one of its runs takes in a worker process, which caps the workers
    (:func:`capped_jobs`).
    """

    resolution: Mapping

    def simulate(self, params: Mapping[str, float]) -> np.ndarray:
        ...


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def capped_jobs(jobs: int | None, model) -> tuple[int, str | None]:
    """The worker count of a fit: ``jobs`` (None: :func:`default_jobs`) capped so that the
    workers' memory (``jobs`` times the model's ``memory_bytes``, if it says) fits the free
    memory, and the line that says so when it is capped.

    Returns:
        (workers, None) or (the capped count, one line naming ``--jobs``).
    """
    from needle_dolfinx.resources import free_memory
    n = default_jobs() if jobs is None else int(jobs)
    each = getattr(model, "memory_bytes", None)
    free = free_memory()
    if not each or not math.isfinite(free) or n * each <= free:
        return n, None
    fits = max(1, int(free // each))
    return fits, (f"--jobs {n}: {fits} worker(s) instead, as many as the free memory holds "
                  f"({free / 2 ** 30:.3g} GiB at about {each / 2 ** 20:.0f} MiB a run)")


_WORKER_MODEL = None


def _init_worker(model) -> None:
    # The model is sent once per worker, not with every run.
    global _WORKER_MODEL
    _WORKER_MODEL = model
    from needle_dolfinx.signals import worker_init
    worker_init()  # stops are the fit's; a worker dies with it


def _checked(model, params: Mapping[str, float], n: int):
    """(force, None) of a run, or (None, one-line reason) when it failed."""
    try:
        f = np.asarray(model.simulate(params), dtype=float)
    except Exception as e:  # any failure of a forward run is counted, not raised
        msg = str(e).splitlines()[0] if str(e) else ""
        return None, f"{type(e).__name__}: {msg}"
    if f.shape != (n,):
        return None, f"simulate returned shape {f.shape}, expected ({n},)"
    if not np.all(np.isfinite(f)):
        return None, "simulate returned a non-finite force"
    return f, None


def _worker_run(args):
    params, n = args
    return _checked(_WORKER_MODEL, params, n)


class ForwardRuns:
    """Forward runs of one model, serial (``jobs=1``) or in a pool of ``jobs`` processes.

    Use as a context manager (the pool is shut down on exit). Every run is counted, and
    the failed ones with their reason; ``n_rounds`` counts the batches of at most ``jobs``
    runs, so that with equal runs the wall time is ``n_rounds`` × one run.

    Args:
        model: the forward model (picklable when ``jobs > 1``).
        n: the number of samples it returns.
        jobs: processes; None: the core count. 1 runs in this process.
        context: the multiprocessing start method for the pool. ``spawn`` (default) starts
            clean interpreters, which is what a process holding MPI or PETSc state needs.
    """

    def __init__(self, model: ForwardModel, n: int, jobs: int | None = None,
                 context: str = "spawn"):
        self.model = model
        self.n = int(n)
        self.jobs = default_jobs() if jobs is None else int(jobs)
        if self.jobs < 1:
            raise ValueError(f"jobs = {jobs!r}: must be >= 1")
        self.context = context
        self.n_runs = 0
        self.n_rounds = 0  # batches of at most `jobs` concurrent runs: the wall time in runs
        self.n_failed = 0
        self.failures: list[str] = []
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> "ForwardRuns":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        # leaving on an error (Ctrl-C, a timeout) must not wait for runs still going
        self.close(kill=exc_type is not None)

    def close(self, kill: bool = False) -> None:
        """Shut the pool down (if one was started); ``kill``: terminate its processes first."""
        if self._pool is not None:
            if kill:
                for proc in list(getattr(self._pool, "_processes", {}).values()):
                    proc.terminate()
            self._pool.shutdown(wait=not kill, cancel_futures=True)
            self._pool = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # jobs processes share the cores: threaded BLAS/OpenMP inside each would
            # oversubscribe them (spawned workers read these when they start; a user's
            # own setting is kept)
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            ctx = multiprocessing.get_context(self.context)
            self._pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=ctx,
                                             initializer=_init_worker, initargs=(self.model,))
        return self._pool

    def run(self, points: Sequence[Mapping[str, float]]) -> list[np.ndarray | None]:
        """Run the model at each point; a failed run gives None.

        Args:
            points: parameter dicts (dotted key -> value).

        Returns:
            One force array (or None) per point, in order.
        """
        points = [dict(p) for p in points]
        if self.jobs == 1:
            out = [_checked(self.model, p, self.n) for p in points]
        else:
            try:
                out = list(self._get_pool().map(_worker_run, [(p, self.n) for p in points]))
            except BrokenProcessPool:
                self.close()
                raise WorkersLost("a forward-run process died (killed, out of memory, or a script "
                                  "without `if __name__ == '__main__':` run with jobs > 1)") from None
        self.n_runs += len(points)
        self.n_rounds += -(-len(points) // self.jobs)
        result = []
        for f, why in out:
            if f is None:
                self.n_failed += 1
                if len(self.failures) < 20:
                    self.failures.append(why)
            result.append(f)
        return result

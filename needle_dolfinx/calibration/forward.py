"""The forward model a fit calls, and the runs of it in parallel processes.

A forward model maps parameter values to the simulated force at the recording's sample
times. The fit never looks inside it: the simulator-backed model (a scene driven by the
recording's motion table) and the cheap analytic models of the tests are alike to it.
"""
from __future__ import annotations

import math
import os
from typing import Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from needle_dolfinx.calibration.pools import Pool, WorkersLost

__all__ = ["ForwardModel", "ForwardRuns", "WorkersLost", "default_jobs", "capped_jobs"]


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


class ForwardRuns:
    """Forward runs of one model, counted, on a :class:`~needle_dolfinx.calibration.pools.Pool`.

    Use as a context manager when it owns its pool (the pool is shut down on exit). Every
    run is counted, and the failed ones with their reason, and timed (``run_times``, s,
    each as long as the run took in its process); ``n_rounds`` counts the batches of at
    most the pool's size, so that with equal runs the wall time is ``n_rounds`` × one run.

    Args:
        model: the forward model (picklable for a pool of workers).
        n: the number of samples it returns.
        jobs: processes of its own pool; None: the core count. 1 runs in this process.
        context: the multiprocessing start method of its own pool (``spawn``).
        pool: a pool shared with other models (``model`` is its model ``name``); None: a
            pool of its own, started at the first run.
        name: the model's name in ``pool``.
    """

    def __init__(self, model: ForwardModel, n: int, jobs: int | None = None,
                 context: str = "spawn", *, pool: Pool | None = None, name: str = "model"):
        self.model = model
        self.n = int(n)
        self._own = pool is None
        self.pool = Pool({name: model}, jobs, context) if pool is None else pool
        self.name = name
        self.jobs = self.pool.size
        self.n_runs = 0
        self.n_rounds = 0  # batches of at most `jobs` concurrent runs: the wall time in runs
        self.n_failed = 0
        self.failures: list[str] = []
        self.run_times: list[float] = []

    def __enter__(self) -> "ForwardRuns":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        # leaving on an error (Ctrl-C, a timeout) must not wait for runs still going
        if self._own:
            self.pool.close(kill=exc_type is not None)

    def close(self, kill: bool = False) -> None:
        """Shut its own pool down (a shared pool is its owner's); ``kill``: terminate first."""
        if self._own:
            self.pool.close(kill=kill)

    def run(self, points: Sequence[Mapping[str, float]]) -> list[np.ndarray | None]:
        """Run the model at each point; a failed run gives None.

        Args:
            points: parameter dicts (dotted key -> value).

        Returns:
            One force array (or None) per point, in order.

        Raises:
            WorkersLost: a worker process died.
        """
        points = [dict(p) for p in points]
        out = self.pool.run(self.name, points, self.n)
        self.n_runs += len(points)
        self.n_rounds += -(-len(points) // self.jobs)
        result = []
        for f, why, seconds in out:
            self.run_times.append(float(seconds))
            if f is None:
                self.n_failed += 1
                if len(self.failures) < 20:
                    self.failures.append(why)
            result.append(f)
        return result

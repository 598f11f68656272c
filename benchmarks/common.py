"""Shared pieces of the benchmarks: scenes, timed runs, sampled fields."""
from __future__ import annotations

import os
import time

import numpy as np

from needle_dolfinx import compat
from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def mpi_env(oversubscribed: bool = False) -> dict:
    """The environment for a nested ``mpirun``: this process may be an MPI singleton
    already, and its OMPI_/PMIX_ variables would make the child fail. ``oversubscribed``
    (more processes than cores): the children yield instead of spinning."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "OPAL_"))}
    if oversubscribed:
        env["OMPI_MCA_mpi_yield_when_idle"] = "1"
    return env


def paper_scene(**overrides):
    """The paper's scene (field output off) with ``{"section": {"key": value}}`` overrides."""
    data = {"output": {"interval": 0.0, "figures": False}}
    for sec, vals in overrides.items():
        data.setdefault(sec, {}).update(vals)
    return from_dict(data)


def small_scene(**overrides):
    """A 40 x 40 mm block with a quick insertion, for the stress tests."""
    data = {
        "mesh": {"width": 0.04, "height": 0.04, "x_contact": 0.02, "h": 4e-3},
        "motion": {"speed": 0.02, "t_insert": 0.5, "t_hold": 0.3, "t_retract": 0.5, "t_rest": 0.5},
        "time": {"dt": 5e-3, "t_end": 1.8},
        "output": {"interval": 0.0, "figures": False},
    }
    for sec, vals in overrides.items():
        data.setdefault(sec, {}).update(vals)
    return from_dict(data)


def timed_run(sim: Simulation, keep_rows: bool = True, sample_at: float | None = None,
              points: np.ndarray | None = None, bare_every: int = 0):
    """Run a simulation, timing every step and its parts.

    Args:
        bare_every: if > 0, time one bare solve with the same factors after every
            ``bare_every``-th solved step, so that step and solve are measured under the
            same machine conditions (this machine's timings drift by 50 % within minutes).

    Returns:
        dict with ``rows`` (time series), ``step_s`` (wall time per step), ``parts``
        (per-step seconds of lcm, rhs, solve, local, update, output), ``wall_s``,
        ``u_sample`` (displacement at ``points`` at time ``sample_at``) and ``bare_s``
        (the interleaved bare solves).
    """
    d = sim.dyn
    names = ("rhs", "solve", "local", "update")
    step_s, parts, rows = [], {k: [] for k in ("lcm",) + names + ("output",)}, []
    u_sample = None
    bare_s = []
    if bare_every:
        b = d.A.createVecRight()
        b.array[:] = np.random.default_rng(0).standard_normal(b.array.size)
        x = b.duplicate()
    t_start = time.perf_counter()
    for _ in range(sim.n_steps):
        before = dict(d.timings)
        lcm0 = sim.times.lcm
        t0 = time.perf_counter()
        solved = sim.step()
        t1 = time.perf_counter()
        row = sim.observables(solved)
        if keep_rows:
            rows.append(row)
        t2 = time.perf_counter()
        if solved:
            step_s.append(t2 - t0)
            parts["lcm"].append(sim.times.lcm - lcm0 + d.timings["local"] - before["local"])
            for k in names:
                parts[k].append(d.timings[k] - before[k])
            parts["output"].append(t2 - t1)
            if bare_every and len(step_s) % bare_every == 0:
                t3 = time.perf_counter()
                d.ksp.solve(b, x)
                bare_s.append(time.perf_counter() - t3)
        if sample_at is not None and u_sample is None and d.t >= sample_at - 1e-12:
            u_sample = sample(sim, points)
    wall = time.perf_counter() - t_start - sum(bare_s)
    return {"rows": rows, "step_s": np.array(step_s), "parts": {k: np.array(v) for k, v in parts.items()},
            "wall_s": wall, "u_sample": u_sample, "bare_s": np.array(bare_s)}


def sample(sim: Simulation, points: np.ndarray) -> np.ndarray:
    """Displacement (n, 2) at reference points (n, 2), by P1 interpolation."""
    msh = sim.V.mesh
    pts = np.zeros((len(points), 3))
    pts[:, :2] = points
    tree = compat.bb_tree(msh, msh.topology.dim)
    hits = compat.colliding_cells(msh, tree, pts)
    cells = np.array([hits.links(i)[0] for i in range(len(pts))], dtype=np.int32)
    return sim.dyn.u.eval(pts, cells)[:, :2]


def grid_points(width: float, height: float, n: int = 60) -> np.ndarray:
    """An n x n grid of points strictly inside the block."""
    xs = np.linspace(0.0, width, n + 2)[1:-1]
    ys = np.linspace(0.0, height, n + 2)[1:-1]
    X, Y = np.meshgrid(xs, ys)
    return np.column_stack([X.ravel(), Y.ravel()])

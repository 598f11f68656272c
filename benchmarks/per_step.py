"""Per-step cost against the solver limit, and the paper scene's rate.

A step is split into the LCM (tip location, region chain, constraints and implicit
friction), the right-hand side, the factorized solve, the state update and the output of
a time-series row; beside it, measured in the same process, one bare solve with the same
factorized matrix, timed after every 5th solved step so that both medians see the same
machine conditions.
"""
from __future__ import annotations

import numpy as np

from benchmarks.common import paper_scene, timed_run
from needle_dolfinx.simulation import Simulation


def per_step(h: float, dt: float = 1e-3, t_end: float | None = None) -> dict:
    """Median per-step times (s) on the paper scene at element size h."""
    sc = paper_scene(mesh={"h": h}, time={"dt": dt, **({"t_end": t_end} if t_end else {})})
    sim = Simulation.from_scene(sc)
    res = timed_run(sim, keep_rows=False, bare_every=5)
    bare = float(np.median(res["bare_s"]))
    med = {k: float(np.median(v)) if v.size else 0.0 for k, v in res["parts"].items()}
    step = float(np.median(res["step_s"]))
    return {"h": h, "dt": dt, "dofs": sim.dofs, "median_step_s": step, "median_parts_s": med,
            "bare_solve_s": bare, "ratio_step_to_bare_solve": step / bare,
            "steps": sim.n_steps, "solved_steps": int(res["step_s"].size), "skipped_steps": sim.skipped,
            "factorizations": sim.dyn.factorizations, "greens_columns": sim.lcm.columns.solves,
            "wall_s": res["wall_s"]}


def paper_rate(h: float = 2e-3, dt: float = 1e-3, t_end: float | None = None) -> dict:
    """Wall time and steps per second of the paper scene, field output off."""
    sc = paper_scene(mesh={"h": h}, time={"dt": dt, **({"t_end": t_end} if t_end else {})})
    sim = Simulation.from_scene(sc)
    res = timed_run(sim, keep_rows=True)
    return {"h": h, "dt": dt, "dofs": sim.dofs, "steps": sim.n_steps, "wall_s": res["wall_s"],
            "steps_per_second": sim.n_steps / res["wall_s"], "skipped_steps": sim.skipped,
            "factorizations": sim.dyn.factorizations,
            "simulated_s": sim.n_steps * dt}

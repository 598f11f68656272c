"""The 3D scene's rate and per-step cost (bench part ``3d``).

``paper3d.toml`` (the target mesh, >= 13 000 tetrahedra) and a coarse variant (>= 5 000)
run with field output off; in the same process and run, one bare solve with the same
factorized matrix is timed after every 5th solved step, so that the ratio of a step to a
bare solve sees the same machine conditions (:func:`benchmarks.common.timed_run`).
"""
from __future__ import annotations

import numpy as np

from benchmarks.common import timed_run
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation

__all__ = ["COARSE", "TARGETS", "case", "bench3d"]

#: The coarse 3D scene: paper3d.toml with 8 mm cells, 2 mm along the path.
COARSE = ["mesh.h=0.008", "mesh.h_path=0.002"]

#: The targets (issue text): (tetrahedra at least, steps per second at least).
TARGETS = {"paper3d": (13000, 100.0), "coarse": (5000, 500.0)}


def case(sets: list[str], t_end: float | None = None) -> dict:
    """Rate and per-step cost of paper3d.toml with the overrides ``sets``.

    Returns:
        steps_per_second (steps of the run over its wall time, at-rest steps included),
        tetrahedra, dofs, ratio_step_to_bare_solve (median solved step over median bare
        solve), factorizations, and the median parts of a step, s.
    """
    sets = sets + ["output.interval=0", "output.figures=false"]
    if t_end is not None:
        sets.append(f"time.t_end={t_end}")
    sim = Simulation.from_scene(load("paper3d.toml", sets))
    res = timed_run(sim, keep_rows=False, bare_every=5)
    bare = float(np.median(res["bare_s"]))
    step = float(np.median(res["step_s"]))
    return {"sets": sets, "tetrahedra": int(sim.V.mesh.topology.index_map(3).size_global),
            "dofs": sim.dofs, "steps": sim.n_steps, "solved_steps": int(res["step_s"].size),
            "wall_s": res["wall_s"], "steps_per_second": sim.n_steps / res["wall_s"],
            "median_step_s": step, "bare_solve_s": bare, "ratio_step_to_bare_solve": step / bare,
            "median_parts_s": {k: float(np.median(v)) if v.size else 0.0 for k, v in res["parts"].items()},
            "factorizations": sim.dyn.factorizations, "greens_columns": sim.lcm.columns.solves,
            "max_regions": len(sim.chain) if sim.n_steps else 0}


def bench3d(quick: bool = False) -> dict:
    """bench.json["3d"]: the paper3d.toml figures at its top level, the coarse scene under
    "coarse", and whether each target was met in this run. ``quick`` runs to t = 2.5 s
    (insertion and the start of the hold)."""
    t_end = 2.5 if quick else None
    fine = case([], t_end)
    coarse = case(list(COARSE), t_end)
    met = {}
    for name, res in (("paper3d", fine), ("coarse", coarse)):
        tets, rate = TARGETS[name]
        met[name] = {"tetrahedra_at_least": tets, "steps_per_second_at_least": rate,
                     "met": bool(res["tetrahedra"] >= tets and res["steps_per_second"] >= rate)}
    met["paper3d"]["ratio_step_to_bare_solve_at_most"] = 1.5
    met["paper3d"]["met"] = bool(met["paper3d"]["met"] and fine["ratio_step_to_bare_solve"] <= 1.5
                                 and fine["factorizations"] == 1)
    return {**fine, "coarse": coarse, "targets": met}

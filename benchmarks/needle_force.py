"""The cost of the needle force, and the steps skipped in air.

- ``per_step_cost``: the paper scene at h = 1 mm with a blunt tip (puncture.force) and a
  cutting force against the same scene with a sharp needle and no cutting, run
  alternately in one process (pairs), CPU time per solved step over the insertion; the
  ratio's median over the pairs. Measured side by side so that the machine's drift cancels.
- ``skipped_in_air``: a 31 s measured-like motion of which 15 s in air (puncture.toml):
  the steps skipped (nothing solved: the tip in air and the tissue at rest).

    .venv/bin/python -m benchmarks.needle_force
"""
from __future__ import annotations

import time

import numpy as np

from needle_dolfinx import Simulation
from needle_dolfinx import scene as sc

__all__ = ["per_step_cost", "skipped_in_air"]


def _cpu_per_solved_step(scene) -> float:
    sim = Simulation.from_scene(scene)
    solved = 0
    t0 = time.process_time()
    for _ in range(sim.n_steps):
        solved += sim.step()
        sim.observables(True)
    return (time.process_time() - t0) / max(solved, 1)


def per_step_cost(h: float = 1e-3, t_end: float = 1.2, pairs: int = 3) -> dict:
    """Median ratio (with / without the new forces) of the CPU time per solved step."""
    common = ["output.interval=0", f"mesh.h={h}", f"time.t_end={t_end}"]
    base = sc.load("paper.toml", common)
    new = sc.load("paper.toml", common + ["puncture.force=0.05", "cutting.force=0.05"])
    ratios, a, b = [], [], []
    for _ in range(pairs):
        ta, tb = _cpu_per_solved_step(base), _cpu_per_solved_step(new)
        a.append(ta)
        b.append(tb)
        ratios.append(tb / ta)
    return {"h": h, "t_end": t_end, "pairs": pairs, "ms_per_step_without": 1e3 * float(np.median(a)),
            "ms_per_step_with": 1e3 * float(np.median(b)), "ratio_median": float(np.median(ratios)),
            "ratios": [float(r) for r in ratios]}


def skipped_in_air() -> dict:
    """puncture.toml (31 s, the tip in air for its first 5 s and after it leaves): steps
    skipped, and the steps with the tip in air."""
    scene = sc.load("puncture.toml", ["output.interval=0"])
    sim = Simulation.from_scene(scene)
    air = 0
    for _ in range(sim.n_steps):
        sim.step()
        air += sim.needle.depth(sim.dyn.t) < 0 and len(sim.chain) == 0
    return {"steps": sim.n_steps, "skipped": sim.skipped, "tip_in_air": int(air)}


if __name__ == "__main__":
    print(skipped_in_air())
    print(per_step_cost())

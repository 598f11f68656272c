"""The cost of the needle force, and the steps skipped in air.

- ``per_step_cost``: the paper scene at h = 1 mm with a blunt tip (puncture.force) and a
  cutting force against the same scene with a sharp needle and no cutting, stepped
  alternately in one process, CPU time per step while both tips are in the tissue.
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


def per_step_cost(h: float = 1e-3, t_end: float = 1.5) -> dict:
    """CPU time of a step with the new forces against one without, stepped alternately.

    Two simulations of the paper scene are built side by side, one with a blunt tip
    (puncture.force, punctures early) and a cutting force, one sharp without; they are
    stepped in turn, each step (and its output row) timed with the process clock, so that
    both see the same machine. Compared: the medians over the steps where both have the
    tip in the tissue.
    """
    common = ["output.interval=0", f"mesh.h={h}", f"time.t_end={t_end}"]
    sims = [Simulation.from_scene(sc.load("paper.toml", common)),
            Simulation.from_scene(sc.load("paper.toml", common + ["puncture.force=0.05",
                                                                  "cutting.force=0.05"]))]
    times = [[], []]
    for _ in range(sims[0].n_steps):
        step_t = []
        for sim in sims:
            t0 = time.process_time()
            solved = sim.step()
            sim.observables(solved)
            step_t.append(time.process_time() - t0)
        if all(len(sim.chain) for sim in sims):
            for i in range(2):
                times[i].append(step_t[i])
    a, b = np.median(times[0]), np.median(times[1])
    return {"h": h, "t_end": t_end, "steps_compared": len(times[0]), "dofs": sims[0].dofs,
            "ms_per_step_without": 1e3 * float(a), "ms_per_step_with": 1e3 * float(b),
            "ratio": float(b / a), "ratio_of_means": float(np.mean(times[1]) / np.mean(times[0]))}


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

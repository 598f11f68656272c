"""The flexible needle's step against the rigid one's (a benchmark, not a test):
``python -m benchmarks.flexible_step [--scene paper] [--t-end 2.0] [--rounds 3] [--set KEY=VALUE ...]``.

The same scene run with needle.model = 'rigid' and with 'beam' (the scene's own beam keys,
or a 0.5 mm nitinol wire of 40 elements where the scene has none), alternately in one
process so that their ratio is measured under the same machine conditions: CPU time per
step over the run after its first step (the JIT's), medians over the rounds; the load is
printed with them. ``--set`` overrides a key in both runs (e.g. ``cutting.force=0.05``: a
cutting scene).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from needle_dolfinx import scene as sc
from needle_dolfinx.scene.schema import SCENES_DIR
from needle_dolfinx.simulation import Simulation

#: The beam's keys for a scene that has none: the nitinol wire, long enough for its reach.
BEAM = ["needle.model='beam'", "needle.youngs_modulus=6e10", "needle.outer_diameter=5e-4",
        "needle.length=0.06", "needle.elements=40"]


def step_cost(scene, model: str) -> tuple[float, float]:
    """(CPU s a step after the first, the steps) of one run of ``scene`` with ``model``."""
    sim = Simulation.from_scene(scene)
    sim.step()
    c0 = time.process_time()
    for _ in range(sim.n_steps - 1):
        sim.step()
    return (time.process_time() - c0) / (sim.n_steps - 1), sim.n_steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="paper")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scene override for both runs (repeatable)")
    a = ap.parse_args()
    path = SCENES_DIR / f"{a.scene}.toml"
    base = [f"time.t_end={a.t_end}", "output.interval=0", *a.set]
    own = sc.load(path).needle.model == "beam"
    scenes = {"rigid": sc.load(path, overrides=base + ["needle.model='rigid'"]),
              "beam": sc.load(path, overrides=base + ([] if own else BEAM))}
    times: dict[str, list[float]] = {"rigid": [], "beam": []}
    for _ in range(a.rounds):
        for model, scene in scenes.items():
            t, n = step_cost(scene, model)
            times[model].append(t)
    r, b = np.median(times["rigid"]), np.median(times["beam"])
    extra = f" ({', '.join(a.set)})" if a.set else ""
    print(f"scene {a.scene}{extra}, {n} steps, load {os.getloadavg()[0]:.1f}: rigid {1e6 * r:.0f} µs/step "
          f"({1 / r:.0f} steps/s), beam {1e6 * b:.0f} µs/step ({1 / b:.0f} steps/s), ratio {b / r:.2f} "
          f"(rounds: rigid {[round(1e6 * x) for x in times['rigid']]}, beam {[round(1e6 * x) for x in times['beam']]})")


if __name__ == "__main__":
    main()

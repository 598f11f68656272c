"""The two strategies of TissueDynamics give the same run: the fused fast path and the
reference step that reads as the formulas (rhs, solve, correct, scheme.update), on the
paper scene, every column of every row to round-off.

The reference step builds everything from the matrices afresh each step; the fused path
carries products from step to step and takes one of them from the solve, so the two agree
to round-off only if both are right.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx.scene import load
from needle_dolfinx.simulation import COLUMNS, Simulation

from conftest import FULL


def run(fused: bool, t_end: float) -> np.ndarray:
    sim = Simulation.from_scene(load("paper.toml", [f"time.t_end={t_end}", "output.interval=0"]))
    sim.dyn.fused = fused
    rows = []
    for _ in range(sim.n_steps):
        solved = sim.step()
        rows.append([sim.observables(solved)[k] for k in COLUMNS])
    return np.array(rows, dtype=float)


@pytest.mark.slow
def test_reference_step_equals_the_fused_step():
    t_end = 8.0 if FULL else 1.2  # contact from 0.15 s: a thousand steps with friction
    fused, ref = run(True, t_end), run(False, t_end)
    assert ref[:, COLUMNS.index("n_regions")].max() >= 5  # the needle is in, the LCM works
    for j, key in enumerate(COLUMNS):
        scale = np.abs(fused[:, j]).max()
        err = np.abs(ref[:, j] - fused[:, j]).max()
        if key == "constraint_residual":
            assert err <= 1e-14, (key, err)
        else:
            assert err <= 1e-9 * scale, (key, err / scale if scale else err)

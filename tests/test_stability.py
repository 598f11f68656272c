"""Numerical stability stress tests (benchmarks/stability.py), in a reduced form by default.

Set NEEDLE_FULL=1 for the full sweep (Δt 1-50 ms, ρ∞ 0-1, ν to 0.49, E 1 kPa-1 MPa,
needle speed 1-200 mm/s, θ_pos 30-90°, K over four decades, each for every friction law).
"""

import numpy as np
import pytest

from benchmarks.common import small_scene
from benchmarks.stability import LAWS, cases, run_case
from needle_dolfinx.simulation import DivergenceError, Simulation
from conftest import FULL



@pytest.mark.slow
@pytest.mark.parametrize("label, overrides", cases(reduced=not FULL), ids=[c[0] for c in cases(not FULL)])
@pytest.mark.parametrize("law", LAWS)
def test_stress_case(label, overrides, law):
    r = run_case(overrides, law)
    assert r["status"] == "ok" and r["finite"], r
    # the tissue's energy never exceeds the work done on it (dissipation is >= 0)
    assert r["energy_excess_rel"] <= 1e-9, r
    # no chatter where the tissue sticks: at most a smooth change of the holding force
    big_dt = overrides.get("time", {}).get("dt", 5e-3) > 20e-3
    assert r["chatter"] <= (0.3 if big_dt else 0.05), r


@pytest.mark.slow
@pytest.mark.parametrize("law", LAWS)
def test_explicit_friction_chatters_implicit_does_not(law):
    exp = run_case({}, law, implicit=False)
    imp = run_case({}, law, implicit=True)
    assert exp["finite"] and imp["finite"]
    assert exp["chatter"] > 1.0  # the paper's explicit evaluation flips sign while sticking
    assert imp["chatter"] < 0.01


def test_divergence_stops_at_once_naming_the_step():
    sim = Simulation.from_scene(small_scene())
    steps = []

    def poison(t, f):
        if len(steps) == 30:
            f[0] = np.inf
        steps.append(t)

    sim.dyn.loads.append(poison)
    with pytest.raises(DivergenceError, match=r"step 31 \(t = "):
        for _ in range(sim.n_steps):
            sim.step()
    assert sim.dyn.steps == 31  # stopped at the step that blew up, not later

"""The needle's motion as an object: phases, a piecewise-linear table, a user's object.

Expected depths and speeds are written out from the definitions (d = d_0 + v t within a
phase; linear interpolation between table rows); a simulation driven by a user object
that replays a table, step by step, equals the run with the shipped phases.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx.simulation.builder import simulation_parts
from needle_dolfinx.geometry.needle import Motion, MotionPhase, PhasedMotion, TableMotion
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import COLUMNS, Simulation


def test_phased_motion_by_hand():
    m = PhasedMotion([MotionPhase(0.013, 2.0), MotionPhase(0.0, 1.0), MotionPhase(-0.01, 1.0)], depth0=-0.002)
    for t, d, v in [(-1.0, -0.002, 0.0), (0.0, -0.002, 0.013), (1.5, -0.002 + 0.0195, 0.013),
                    (2.5, 0.024, 0.0), (3.5, 0.024 - 0.005, -0.01), (9.0, 0.014, 0.0)]:
        assert m.depth(t) == pytest.approx(d, abs=1e-15), t
        assert m.speed(t) == v, t
    assert m.max_depth == pytest.approx(0.024, abs=1e-15)
    assert isinstance(m, Motion)


def test_table_motion_by_hand():
    m = TableMotion([0.0, 1.0, 3.0], [0.0, 0.01, 0.004])
    assert m.depth(0.5) == pytest.approx(0.005, abs=1e-15)
    assert m.depth(2.0) == pytest.approx(0.007, abs=1e-15)
    assert m.depth(5.0) == pytest.approx(0.004, abs=1e-15) and m.depth(-1.0) == 0.0
    assert m.speed(0.5) == pytest.approx(0.01) and m.speed(2.0) == pytest.approx(-0.003)
    assert m.speed(3.0) == 0.0 and m.speed(-0.1) == 0.0
    assert m.max_depth == 0.01
    with pytest.raises(ValueError):
        TableMotion([0.0, 0.0], [0.0, 1.0])


class Replay:
    """A user's motion: a device that reports each depth as the simulation asks for it."""

    def __init__(self, times, depths, max_depth):
        self._t, self._d = np.asarray(times), np.asarray(depths)
        self.max_depth = max_depth
        self.asked = 0

    def depth(self, t):
        self.asked += 1
        return float(np.interp(t, self._t, self._d))

    def speed(self, t):
        k = np.searchsorted(self._t, t, side="right") - 1
        if k < 0 or k >= len(self._t) - 1:
            return 0.0
        return float((self._d[k + 1] - self._d[k]) / (self._t[k + 1] - self._t[k]))


def test_the_simulation_asks_the_motion():
    """A motion unlike the scene's phases (20 mm/s, then back at 5 mm/s): the tip depth
    and, before contact (tissue at rest), the relative velocity -speed(t) are the motion's."""
    scene = load("paper.toml", ["time.t_end=0.3", "mesh.h=0.004"])
    parts = simulation_parts(scene)
    user = Replay([0.0, 0.2, 1.0], [-0.004, 0.0, -0.004], 0.01)
    parts["needle"].motion = user
    rows = []
    sim = Simulation(**parts)
    for _ in range(sim.n_steps):
        rows.append(sim.observables(sim.step()))
    for r in rows:
        assert r["tip_depth"] == pytest.approx(user.depth(r["t"]), abs=1e-15)
        if r["t"] < 0.19:  # out of the tissue, at rest
            assert r["rel_velocity_probe"] == pytest.approx(-0.02, rel=1e-12)
    assert rows[-1]["rel_velocity_probe"] != pytest.approx(-0.02)  # retracting now


def _rows(sim):
    out = []
    for _ in range(sim.n_steps):
        row = sim.observables(sim.step())
        out.append([row[k] for k in COLUMNS])
    return np.array(out)


@pytest.mark.slow
def test_a_user_motion_drives_the_simulation():
    scene = load("paper.toml", ["time.t_end=0.6", "mesh.h=0.004"])
    ref = Simulation.from_scene(scene)
    parts = simulation_parts(scene)
    # the paper's phases as a table replayed live (insertion from 2 mm above, then hold)
    user = Replay([0.0, 2.0, 4.0], [-0.002, -0.002 + 0.026, 0.024], ref.needle.max_depth)
    parts["needle"].motion = user  # the needle the LCM and the friction hold
    sim = Simulation(**parts)
    a, b = _rows(ref), _rows(sim)
    assert user.asked > sim.n_steps and a[:, COLUMNS.index("n_regions")].max() >= 2
    scale = np.abs(a).max(axis=0)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * scale.max())
    for j, key in enumerate(COLUMNS):
        if key != "constraint_residual":
            assert np.abs(b[:, j] - a[:, j]).max() <= 1e-9 * max(scale[j], 1e-300), key

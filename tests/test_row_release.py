"""The shaft rows the retracting tip passes: their last forces faded over its travel.

:class:`~needle_dolfinx.lcm.row_release.RowRelease` against its closed form (a stand-in
needle retracting at a constant speed, the factor exp(-(d_e - t_tip)/ℓ) written out), and
the phantom scene's needle force continuous in E where the tip lets go of the tissue.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.lcm.row_release import FADED, RowRelease


class Retracting:
    """A needle whose tip is at depth D0 - v t."""

    def __init__(self, d0: float, v: float) -> None:
        self.d0, self.v = d0, v

    def depth(self, t: float) -> float:
        return self.d0 - self.v * t


def add(f, dofs, values):
    np.add.at(f, dofs, values)


D0, V, ELL = 0.012, 0.002, 0.001  # 12 mm deep, out at 2 mm/s, ℓ = 1 mm


def test_a_release_fades_as_exp_of_the_tips_travel_over_the_length():
    rel = RowRelease(Retracting(D0, V), add, ELL)
    # two rows of near points on one edge (dofs 2, 3 shared): large opposite multipliers
    dofs = np.array([[0, 1, 2, 3], [2, 3, 4, 5]])
    force = np.array([[0.1, 0.0, -2.5, 0.0], [2.52, 0.0, 0.13, 0.0]])
    d_e = D0 - V * 0.013  # the tip's depth at the release, 13 ms after t = 0
    rel.leave(dofs, force, d_e)
    summed = np.array([0.1, 0.0, 0.02, 0.0, 0.13, 0.0])  # a dof's rows summed
    for t in (0.0, 0.013, 0.05, 0.2, 0.71):
        f = np.zeros(6)
        rel(t, f)
        phi = min(1.0, math.exp(-(d_e - (D0 - V * t)) / ELL))
        np.testing.assert_allclose(f, phi * summed, rtol=1e-14, atol=1e-17)
    assert len(rel) == 1


def test_a_row_that_took_over_a_released_force_fades_with_it():
    # the second row held against the first one's faded load (its force -φ1(t2) F1 on the
    # same dofs) and left 0.1 s later: the two loads cancel at every later time, to rounding
    rel = RowRelease(Retracting(D0, V), add, ELL)
    dofs = np.array([[4, 5, 6, 7]])
    F1 = np.array([[2.5, -0.3, -1.1, 0.4]])
    t1, t2 = 0.02, 0.12
    rel.leave(dofs, F1, D0 - V * t1)
    phi1 = math.exp(-(V * (t2 - t1)) / ELL)
    rel.leave(dofs, -phi1 * F1, D0 - V * t2)
    for t in (t2, 0.3, 0.9):
        f = np.zeros(8)
        rel(t, f)
        assert np.abs(f).max() < 1e-15 * np.abs(F1).max(), (t, f)
    # moved by a step Δt later, a release's load at a later time changes by exp(-v Δt / ℓ)
    dt = 0.02
    a, b = RowRelease(Retracting(D0, V), add, ELL), RowRelease(Retracting(D0, V), add, ELL)
    a.leave(dofs, F1, D0 - V * t1)
    b.leave(dofs, F1, D0 - V * (t1 + dt))
    fa, fb = np.zeros(8), np.zeros(8)
    a(0.5, fa)
    b(0.5, fb)
    np.testing.assert_allclose(fa, math.exp(-V * dt / ELL) * fb, rtol=1e-14)


def test_a_faded_release_is_forgotten_and_a_bad_length_refused():
    rel = RowRelease(Retracting(D0, V), add, ELL)
    rel.leave(np.array([[0, 1]]), np.array([[1.0, 1.0]]), D0)
    t_gone = ELL * math.log(1.0 / FADED) / V * 1.01  # the tip 20.7 ℓ further out
    f = np.zeros(2)
    rel(t_gone, f)
    assert len(rel) == 0 and not f.any()
    rel.leave(np.zeros((0, 2), dtype=int), np.zeros((0, 2)), D0)  # no rows: nothing
    assert len(rel) == 0
    for bad in (0.0, -1e-3):
        with pytest.raises(ValueError, match="length"):
            RowRelease(Retracting(D0, V), add, bad)


def test_release_length_needs_the_rigid_needles_line_shaft():
    with pytest.raises(sc.SceneError, match=r"^lcm\.release_length = 0\.001: needs the shaft rows"):
        sc.load("phantom_axisym.toml", ["lcm.shaft_constraint=false"])
    with pytest.raises(sc.SceneError, match=r"lcm\.release_length = -0\.001"):
        sc.load("phantom_axisym.toml", ["lcm.release_length=-0.001"])
    assert sc.load("phantom_axisym.toml", ["lcm.release_length=0"]).lcm.release_length == 0.0


@pytest.mark.slow
def test_the_phantoms_force_is_continuous_in_E_where_the_tissue_lets_go():
    # the phantom's 30 s at a point where, released at once, the shaft rows the tip passes
    # at t = 28.46 s leave a step later for E (1 + 1e-3) (the polished 7-key fit's point):
    # the force jumps by 70 mN there and the difference quotient of E in 28.3-28.8 s is
    # 65 N at a step of 1e-3 and half of that at 2e-3. Faded over 1 mm, the two forward
    # quotients agree within 2 % and the window's stays below 1 N (the smooth part)
    from benchmarks.fit_phantom import motion
    from needle_dolfinx.calibration import simulator
    truth = sc.load("phantom_axisym.toml")
    t, d = motion(truth, np.random.default_rng(30))
    model = simulator.SceneModel(truth, t, d)
    point = {"tissue.E": 96260.0, "tissue.E1": 64212.0, "tissue.tau": 1.051, "friction.K": 50.155,
             "puncture.force": 0.9885, "cutting.force": 0.09582, "needle.depth0": -0.0019964}
    y0 = model.simulate(point)
    cols = []
    for h in (1e-3, 2e-3):
        y = model.simulate({**point, "tissue.E": point["tissue.E"] * (1 + h)})
        cols.append((y - y0) / h)
    w = (t > 28.3) & (t < 28.8)
    c1, c2 = cols[0][w], cols[1][w]
    assert np.linalg.norm(c1) < 1.0, np.linalg.norm(c1)
    assert np.linalg.norm(c2 - c1) < 0.02 * np.linalg.norm(c1), (np.linalg.norm(c1), np.linalg.norm(c2 - c1))

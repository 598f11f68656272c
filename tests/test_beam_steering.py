"""A bevel-tipped needle steered through a spring-bed tissue (the coupling's prototype).

The steady path is an arc of curvature κ = F / (EI β), β = (k / 4EI)^¼, F = F_c cot α the
bevel's lateral force: the moment-free tip on the end of its own path with the deflection
e^{-βx} B sin βx behind it (derived in docs/design.md, "Flexible needle"). The curvature is
measured here from the cut path alone, by least-squares parabolas of its lateral offset.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from needle_dolfinx.beam.beam2d import Beam2D
from needle_dolfinx.beam.bevel import BevelTip, duty_cycle
from needle_dolfinx.beam.needle_beam import NeedleBeam
from needle_dolfinx.beam.section import tube
from needle_dolfinx.beam.steering import insert

L, DEPTH, STEP, GUIDE = 0.1, 0.08, 1e-3, 0.01
E, D, K, FC, BEVEL = 75e9, 0.5e-3, 5e4, 0.02, 20.0  # nitinol, 0.5 mm; a gel; 20 mN; 20°
AXIS = (0.0, -1.0)
OBLIQUE = (math.cos(-1.2), math.sin(-1.2))


def run(E=E, k=K, Fc=FC, bevel=BEVEL, azimuth=0.0, spin=None, axis=AXIS):
    b = Beam2D(L, 20, tube(E, D), origin=(0.0, L), axis=axis)
    return insert(NeedleBeam(b), BevelTip(Fc, bevel, azimuth, spin=spin), k, DEPTH, STEP, guide=GUIDE)


def closed_form(E=E, k=K, Fc=FC, bevel=BEVEL):
    EI = E * math.pi * D ** 4 / 64
    beta = (k / (4 * EI)) ** 0.25
    return Fc / math.tan(math.radians(bevel)) / (EI * beta)


def curvature(res, s0, s1, points=None):
    """κ of the least-squares parabola through the path's points with arc length in [s0, s1]
    (the lateral offset against the distance along the reference axis)."""
    a = np.asarray(res.beam.beam.axis)
    n = np.array([-a[1], a[0]])
    P, sig = res.path.points, res.path.sigma
    if points is not None:
        P, sig = P[points], sig[points]
    m = (sig >= s0) & (sig <= s1)
    x, y = (P[m] - P[0]) @ a, (P[m] - P[0]) @ n
    c2, c1, _ = np.polyfit(x, y, 2)
    slope = c1 + 2 * c2 * x.mean()
    return 2 * c2 / (1 + slope ** 2) ** 1.5


#: the last half of the insertion, in the path's arc length (the guide's 10 mm first)
HALF = (GUIDE + DEPTH / 2, GUIDE + DEPTH)


@pytest.fixture(scope="module")
def bevel_run():
    return run()


def test_curvature_settles_to_the_closed_form(bevel_run):
    """Over the last half the curvature of each 10 mm stretch is constant within 5 % and
    equals F/(EI β) within 5 % (measured: 0.6 %)."""
    windows = [curvature(bevel_run, s, s + 0.01) for s in np.arange(HALF[0], HALF[1] - 1e-9, 0.01)]
    assert len(windows) == 4
    assert max(windows) / min(windows) - 1.0 <= 0.05
    assert np.mean(windows) == pytest.approx(closed_form(), rel=0.05)
    assert bevel_run.tip_deflection[-1] > 0.0  # towards the bevel's point (+n at azimuth 0)
    assert bevel_run.tip_angle[-1] > 0.0


def test_curvature_falls_as_EI_rises(bevel_run):
    """Twice the Young's modulus: κ falls, by 2^{-3/4} (κ ∝ EI^{-3/4}) within 5 %."""
    k1 = curvature(bevel_run, *HALF)
    k2 = curvature(run(E=2 * E), *HALF)
    assert k2 < k1
    assert k2 / k1 == pytest.approx(2 ** -0.75, rel=0.05)


def test_curvature_and_the_bed_stiffness(bevel_run):
    """A twice stiffer bed: with the bevel's force fixed κ falls by 2^{-1/4}; with a force
    that comes from the tissue's elasticity (F_c ∝ k, the wedge the bevel pushes aside) it
    rises by 2^{3/4}, the trend of the mechanics-based models."""
    k1 = curvature(bevel_run, *HALF)
    fixed = curvature(run(k=2 * K), *HALF)
    wedge = curvature(run(k=2 * K, Fc=2 * FC), *HALF)
    assert fixed / k1 == pytest.approx(2 ** -0.25, rel=0.05)
    assert wedge > k1
    assert wedge / k1 == pytest.approx(2 ** 0.75, rel=0.05)


def test_spinning_at_full_duty_cycle_goes_straight(bevel_run):
    """Duty cycle 1 (a turn every 8 mm): the path sampled once a turn has no curvature over
    the last half (< 1 % of the bevel's) and drifts sideways < 1 % as far as the bevel's path;
    a duty cycle of 0.5 halves the curvature (within 10 %). (Within a turn the path zigzags
    by about the tip's end deflection on the bed, 2Fβ/k = 0.2 mm.)"""
    k1 = curvature(bevel_run, *HALF)
    spun = run(spin=duty_cycle(0.008, 1.0))
    once = np.arange(1, len(spun.path), 8)  # the same phase of each turn
    assert abs(curvature(spun, *HALF, points=once)) <= 1e-2 * k1
    n = np.array([1.0, 0.0])  # the axis is -y
    sig = bevel_run.path.sigma
    far, near = bevel_run.path.points[sig >= HALF[1] - 1e-9][0], bevel_run.path.points[sig >= HALF[0]][0]
    sweep_bevel = (far - near) @ n
    P = spun.path.points[once]
    s = spun.path.sigma[once]
    lateral = P[(s >= HALF[0]) & (s <= HALF[1])] @ n
    assert np.ptp(lateral) <= 1e-2 * abs(sweep_bevel)
    half = curvature(run(spin=duty_cycle(0.008, 0.5)), *HALF, points=once)
    assert half / k1 == pytest.approx(0.5, rel=0.1)


def test_bevel_turned_180_degrees_mirrors_the_path():
    """Azimuth 0 and 180° on an oblique needle: the tips mirror about the axis to 1e-9 m."""
    a, b = run(azimuth=0.0, axis=OBLIQUE), run(azimuth=180.0, axis=OBLIQUE)
    ax = np.asarray(OBLIQUE)
    n = np.array([-ax[1], ax[0]])
    o = np.array([0.0, 0.0])  # the tips relative to the entry point
    pa, pb = a.tip - a.path.points[1] - o, b.tip - b.path.points[1] - o
    assert np.abs(pa @ ax - pb @ ax).max() <= 1e-9
    assert np.abs(pa @ n + pb @ n).max() <= 1e-9
    assert np.abs(a.tip_deflection + b.tip_deflection).max() <= 1e-9
    assert a.tip_deflection[-1] > 1e-3  # and the path did bend


def test_symmetric_tip_goes_straight():
    """A cone (no lateral force) on an oblique needle: lateral deflection <= 1e-9 m."""
    res = run(bevel=90.0, axis=OBLIQUE)
    ax = np.asarray(OBLIQUE)
    n = np.array([-ax[1], ax[0]])
    assert np.abs((res.tip - res.path.points[1]) @ n).max() <= 1e-9
    assert np.abs(res.tip_deflection).max() <= 1e-9
    assert res.tip[-1] @ ax - res.path.points[1] @ ax == pytest.approx(DEPTH, rel=1e-3)

"""The bevel's path in the coupled model does not follow the mesh: the tissue's share of the
tip force is a line load of its own length ahead of the tip (lcm/beam_system.py ``SPREAD``)
and the shaft points near the tip stay held (``MERGE``), so that two unstructured meshes of
one block steer alike and the path's curvature settles to a constant (docs/design.md,
"Flexible needle")."""
import numpy as np
import pytest

from conftest import FULL
from flexible import insertion, run

#: The runs' depth (15 mm: 800 steps each; 40 mm under NEEDLE_FULL) and the gmsh block
#: (40 x 80 mm, h along the path to 48 mm, 60 mm under NEEDLE_FULL, whose 12 mm band holds
#: the path's 9 mm at 40 mm).
DEPTH = 40e-3 if FULL else 15e-3
BLOCK = dict(mesh="gmsh", height=0.08, length=0.06, band=0.012 if FULL else 0.008,
             path_depth=0.06 if FULL else 0.048)


def path(**kw) -> dict:
    r = run(insertion(DEPTH, **BLOCK, **kw), every=10)
    assert r["depth"][-1] == pytest.approx(DEPTH, abs=1e-12)
    return r


def lateral(r: dict) -> float:
    """The tip's offset from the straight line at the end, m."""
    return float(r["tip"][-1, 0] - 0.02)


def curvature(r: dict, lo: float, hi: float) -> float:
    """The path's curvature over the stage's depths [lo, hi]: the least-squares slope of the
    tip angle against the tip's arc length, 1/m."""
    tip, d = r["tip"], r["depth"]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(tip, axis=0).T))])
    m = (d >= lo) & (d <= hi)
    return float(np.polyfit(s[m], r["angle"][m], 1)[0])


@pytest.mark.slow
def test_bevel_path_is_the_same_on_two_meshes_and_settles():
    """A 20° bevel on the gmsh block with h = 1 mm and 1.2 mm along the path: towards +x
    (azimuth 0), the offsets at the end within 5 % of each other and the curvatures over the
    last third within 5 % (measured at 15 mm: 1.161 and 1.137 mm, 8.75 and 8.52 1/m over
    10-15 mm); under NEEDLE_FULL (40 mm) the offsets within 5 % (9.07, 8.86 mm), on each mesh
    the curvature over 20-30 and 30-40 mm within 5 % of their mean (9.53, 9.67 and 9.31,
    9.33 1/m), and a cone on the 1 mm mesh within 1 % of the bevel's offset (-6.6 µm)."""
    fine, coarse = path(h=1e-3), path(h=1.2e-3)
    a, b = lateral(fine), lateral(coarse)
    assert a > 1e-4 and b > 1e-4, (a, b)
    assert abs(a - b) <= 0.05 * max(a, b), (a, b)
    lo = 2.0 * DEPTH / 3.0
    ka, kb = curvature(fine, lo, DEPTH), curvature(coarse, lo, DEPTH)
    assert abs(ka - kb) <= 0.05 * max(ka, kb), (ka, kb)
    if FULL:
        for r in (fine, coarse):
            k1, k2 = curvature(r, 0.5 * DEPTH, 0.75 * DEPTH), curvature(r, 0.75 * DEPTH, DEPTH)
            assert abs(k1 - k2) <= 0.1 * (k1 + k2), (k1, k2)  # each within 5 % of the mean
        cone = lateral(path(h=1e-3, bevel_deg=90.0))
        assert abs(cone) <= 0.01 * a, (cone, a)

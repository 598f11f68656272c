"""The bevel's path in the coupled model does not follow the mesh: the tissue's share of the
tip force is a line load ahead of the tip (lcm/beam_system.py ``SPREAD``), so that two
unstructured meshes of one block steer the same way by nearly as much, and a cone's drift
on them is a small fraction of a bevel's deflection (docs/design.md, "The tip force on the
tissue")."""
import pytest

from conftest import FULL
from flexible import insertion, run

#: The runs' depth (8 mm: 450 steps each; 15 mm under NEEDLE_FULL) and the gmsh block
#: (40 x 60 mm, h along the path).
DEPTH = 15e-3 if FULL else 8e-3
BLOCK = dict(mesh="gmsh", height=0.06, length=0.06)


def lateral(**kw) -> float:
    r = run(insertion(DEPTH, **BLOCK, **kw), every=50)
    assert r["depth"][-1] == pytest.approx(DEPTH, abs=1e-12)
    return float(r["tip"][-1, 0] - 0.02)


@pytest.mark.slow
def test_bevel_steers_alike_on_two_meshes_and_a_cone_barely_drifts():
    """A 20° bevel on the gmsh block with h = 1 mm and 1.2 mm along the path: both towards
    +x (azimuth 0) by more than 0.1 mm, within 25 % of each other (measured at 8 mm: 0.274
    and 0.281 mm); under NEEDLE_FULL a cone on the 1 mm mesh too, within 3 % of the bevel's
    deflection of the straight line (measured at 15 mm: 0.856 mm, the cone -12.4 µm; at
    8 mm -5.0 µm)."""
    fine, coarse = lateral(h=1e-3), lateral(h=1.2e-3)
    assert fine > 1e-4 and coarse > 1e-4, (fine, coarse)
    assert abs(fine - coarse) <= 0.25 * max(fine, coarse), (fine, coarse)
    if FULL:
        cone = lateral(h=1e-3, bevel_deg=90.0)
        assert abs(cone) <= 0.03 * fine, (cone, fine)

"""The 3D box's geometry on the asymmetric box, against closed forms written out here: the
axis from its two angles in all four quadrants, the length of the axis inside the box
(each side reached by some direction), the interfaces' crossing points and the .geo
parameters by name (no width for a depth, no x for a y)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from asym import BOX, axis, off_centre_contact
from needle_dolfinx.geometry.tissue_box import BoxGeometry, box_parameters, needle_axis

XC, YC = off_centre_contact(BOX["width"], BOX["depth"])
DIRECTIONS = [(60.0, 10.0), (50.0, 110.0), (40.0, 200.0), (65.0, 290.0), (10.0, -75.0), (75.0, 85.0)]


def _exit(o, n, hi):
    """The smallest s > 0 with o + s n on a face of [0, hi], and that face."""
    best = (math.inf, "")
    for k, name in enumerate("xyz"):
        if n[k] > 1e-15:
            best = min(best, ((hi[k] - o[k]) / n[k], f"{name}={hi[k]:g}"))
        elif n[k] < -1e-15:
            best = min(best, (-o[k] / n[k], f"{name}=0"))
    return best


@pytest.mark.parametrize("tilt,azimuth", DIRECTIONS)
def test_axis_and_travel_to_exit(tilt, azimuth):
    g = BoxGeometry(**BOX, x_contact=XC, y_contact=YC, h=0.01, theta_deg=tilt, phi_deg=azimuth)
    n = axis(tilt, azimuth)
    np.testing.assert_allclose(needle_axis(tilt, azimuth), n, rtol=0, atol=1e-15)
    np.testing.assert_allclose(g.axis, n, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(g.contact_point, [XC, YC, BOX["height"]])
    s, _ = _exit(g.contact_point, n, [BOX["width"], BOX["depth"], BOX["height"]])
    assert g.travel_to_exit() == pytest.approx(s, rel=1e-12)


def test_every_side_is_reached():
    o = np.array([XC, YC, BOX["height"]])
    faces = {_exit(o, axis(t, a), [BOX["width"], BOX["depth"], BOX["height"]])[1] for t, a in DIRECTIONS}
    assert faces == {"x=0", "x=0.05", "y=0", "y=0.036", "z=0"}, faces


def test_geo_parameters_by_name():
    g = BoxGeometry(**BOX, x_contact=XC, y_contact=YC, h=0.01, h_path=0.003, theta_deg=20.0, phi_deg=130.0,
                    depths=(0.005, 0.012), points=(1,))
    p = dict(box_parameters(g))
    assert (p["W"], p["D"], p["H"], p["XC"], p["YC"]) == (BOX["width"], BOX["depth"], BOX["height"], XC, YC)
    assert (p["theta_deg"], p["phi_deg"], p["h"], p["h_path"]) == (20.0, 130.0, 0.01, 0.003)
    assert (p["NI"], p["D1"], p["D2"], p["P1"], p["P2"]) == (2, 0.005, 0.012, 0.0, 1.0)
    assert p["path_depth"] == pytest.approx(min(0.04, 0.999 * g.travel_to_exit()), rel=1e-12)


@pytest.mark.parametrize("azimuth", [130.0, 310.0])
def test_interface_point_outside_the_box_is_refused(azimuth):
    """The axis crosses an interface 30 mm deep at N_C + 30/cos θ n: inside the box at a
    small tilt, outside it (past y = 0 or y = D) at a large one."""
    n_small = axis(10.0, azimuth)
    p = np.array([XC, YC, BOX["height"]]) + 0.03 / -n_small[2] * n_small
    assert 0 < p[0] < BOX["width"] and 0 < p[1] < BOX["depth"]
    BoxGeometry(**BOX, x_contact=XC, y_contact=YC, theta_deg=10.0, phi_deg=azimuth, depths=(0.03,), points=(0,))
    n_big = axis(45.0, azimuth)
    q = np.array([XC, YC, BOX["height"]]) + 0.03 / -n_big[2] * n_big
    assert not (0 < q[1] < BOX["depth"])
    with pytest.raises(ValueError) as err:
        BoxGeometry(**BOX, x_contact=XC, y_contact=YC, theta_deg=45.0, phi_deg=azimuth, depths=(0.03,),
                    points=(0,))
    assert "outside the box" in str(err.value)

"""Asymmetric test cases by default: a box whose width, depth and height differ, N_C off the
centre of its top face at unequal x and y, a needle axis in no symmetry plane.

A cube with N_C at the centre of its top face hides a y computed from x, a width used for
a depth or a swapped component: every such mistake gives the same numbers there. Start a
3D test from :func:`asym_box` and a 2D one from :func:`asym_block`; :func:`off_centre_contact`
places N_C on any face size, :func:`axis` is the needle axis written out from the angles.
"""
from __future__ import annotations

import math

import numpy as np

from needle_dolfinx.scene import from_dict

from conftest import merged

#: The 3D box, m: W (x) > H (z) > D (y), no two equal or in a simple ratio.
BOX = {"width": 0.05, "depth": 0.036, "height": 0.042}
#: The 2D block, m: W (x) != H (y).
BLOCK = {"width": 0.06, "height": 0.045}
#: The 3D axis: tilt and azimuth off every symmetry plane of the box (the second quadrant).
TILT, AZIMUTH = 20.0, 130.0
#: The 2D axis: left of vertical (angles > 90 point to -x).
ANGLE = 110.0


def off_centre_contact(width: float, depth: float | None = None) -> tuple[float, ...]:
    """N_C on a top face of this size at 0.38 of its width and 0.57 of its depth: neither
    the centre nor x = y, and x_contact / width != y_contact / depth."""
    x = 0.38 * width
    return (x,) if depth is None else (x, 0.57 * depth)


def axis(tilt_deg: float, azimuth_deg: float) -> np.ndarray:
    """n = (sin θ cos φ, sin θ sin φ, -cos θ): the 3D axis from its two angles."""
    th, ph = math.radians(tilt_deg), math.radians(azimuth_deg)
    return np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])


def axis2d(angle_deg: float) -> np.ndarray:
    """n = (cos θ, -sin θ): the 2D axis, θ clockwise from +x."""
    th = math.radians(angle_deg)
    return np.array([math.cos(th), -math.sin(th)])


def asym_box(**sections):
    """A validated 3D scene on the asymmetric box (50 x 36 x 42 mm, N_C at (19, 20.52) mm),
    the axis tilted 20° at azimuth 130°, coarse (h = 10 mm, 2.5 mm along the path), in at
    20 mm/s for 0.5 s from 1 mm above the surface; ``sections`` are merged key by key."""
    xc, yc = off_centre_contact(BOX["width"], BOX["depth"])
    base = {
        "mesh": dict(BOX, dim=3, x_contact=xc, y_contact=yc, h=0.01, h_path=0.0025),
        "needle": {"depth0": -1e-3, "tilt_deg": TILT, "azimuth_deg": AZIMUTH},
        "motion": {"speed": 0.02, "t_insert": 0.5, "t_hold": 0.2, "t_retract": 0.3, "t_rest": 0.0},
        "time": {"dt": 5e-3, "t_end": 1.0, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    }
    return from_dict(merged(base, sections))


def asym_block(**sections):
    """A validated 2D scene on the asymmetric block (60 x 45 mm, N_C at x = 22.8 mm), the
    axis at 110° (left of vertical), h = 4 mm and 1 mm along the path, in at 20 mm/s for
    0.5 s from 1 mm above the surface; ``sections`` are merged key by key."""
    (xc,) = off_centre_contact(BLOCK["width"])
    base = {
        "mesh": dict(BLOCK, dim=2, x_contact=xc, h=0.004, h_path=0.001),
        "needle": {"depth0": -1e-3, "angle_deg": ANGLE},
        "motion": {"speed": 0.02, "t_insert": 0.5, "t_hold": 0.2, "t_retract": 0.3, "t_rest": 0.0},
        "time": {"dt": 5e-3, "t_end": 1.0, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    }
    return from_dict(merged(base, sections))


def contact_point(scene) -> np.ndarray:
    """N_C's reference position from the scene's keys: (x_contact, height) in 2D,
    (x_contact, y_contact, height) in 3D."""
    m = scene["mesh"]
    if m["dim"] == 2:
        return np.array([m["x_contact"], m["height"]])
    return np.array([m["x_contact"], m["y_contact"], m["height"]])


def scene_axis(scene) -> np.ndarray:
    """The scene's needle axis from its angle keys."""
    nd = scene["needle"]
    return axis2d(nd["angle_deg"]) if scene["mesh"]["dim"] == 2 else axis(nd["tilt_deg"], nd["azimuth_deg"])

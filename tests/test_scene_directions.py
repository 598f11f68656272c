"""The scene's path checks in every direction, against the geometry written out here.

The tip at its deepest, N_C + d n, must stay at least mesh.h from every side of the block
but the top (2D: left, right, bottom; 3D: the four sides and the bottom of the box). For
each direction the deepest accepted depth d_max is computed here from the block and the
axis; a scene 0.1 % short of it is accepted, 0.1 % past it refused with one line naming
a key, for the phases and for a motion table. 2D: angles on both sides of 90° on a 60 x
45 mm block with N_C at 22.8 mm; 3D: azimuths in all four quadrants and tilts from 10° to
60° on a 50 x 36 x 42 mm box with N_C at (19, 20.5) mm; each side of the block is the
binding one for some direction. The probe's band check (3D on the tilted axis) and the
box's extents (mesh.h and N_C against width, depth and height) likewise.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from asym import BLOCK, BOX, axis, axis2d, off_centre_contact
from conftest import merged
from needle_dolfinx.scene import SceneError, from_dict

H2D, H3D = 0.004, 0.006  # mesh.h: the margin


def _deepest(o, n, hi, margin) -> tuple[float, str]:
    """The depth at which o + d n comes within ``margin`` of a side of [0, hi] (the top,
    the last coordinate's upper side, excluded), and that side's name."""
    names = ["x", "y", "z"][:len(o)]
    best = (math.inf, "")
    for k in range(len(o)):
        if n[k] > 1e-12 and k < len(o) - 1:
            best = min(best, ((hi[k] - margin - o[k]) / n[k], f"{names[k]}={hi[k]:g}"))
        elif n[k] < -1e-12:
            best = min(best, ((margin - o[k]) / n[k], f"{names[k]}=0"))
    return best


#: N_C as fractions of the face: left of the centre (asym.off_centre_contact), and right
#: of it and nearer the front (so that the farther wall is the other one)
CONTACTS = {"left": None, "right": (0.66, 0.3)}


def _contact(where: str, dim: int) -> np.ndarray:
    if CONTACTS[where] is None:
        xy = off_centre_contact(BLOCK["width"]) if dim == 2 else off_centre_contact(BOX["width"], BOX["depth"])
    else:
        fx, fy = CONTACTS[where]
        xy = (fx * BLOCK["width"],) if dim == 2 else (fx * BOX["width"], fy * BOX["depth"])
    return np.array(xy + ((BLOCK if dim == 2 else BOX)["height"],))


def _scene2d(angle, depth, table=None, where="left"):
    xc = float(_contact(where, 2)[0])
    speed = 0.02
    s = {"mesh": dict(BLOCK, dim=2, x_contact=xc, h=H2D, h_path=0.001),
         "needle": {"angle_deg": angle, "depth0": -1e-3},
         "motion": {"speed": speed, "t_insert": (depth + 1e-3) / speed, "t_hold": 0.0, "t_retract": 0.0,
                    "t_rest": 0.0},
         "time": {"dt": 0.005, "t_end": 0.1}, "output": {"interval": 0.0, "figures": False}}
    if table is not None:
        s["motion"].update({"table": str(table), "table_columns": "t=t,depth=d"})
    return s


def _scene3d(tilt, azimuth, depth, where="left", **sections):
    xc, yc = (float(c) for c in _contact(where, 3)[:2])
    speed = 0.02
    s = {"mesh": dict(BOX, dim=3, x_contact=xc, y_contact=yc, h=H3D, h_path=0.002),
         "needle": {"tilt_deg": tilt, "azimuth_deg": azimuth, "depth0": -1e-3},
         "motion": {"speed": speed, "t_insert": (depth + 1e-3) / speed, "t_hold": 0.0, "t_retract": 0.0,
                    "t_rest": 0.0},
         "time": {"dt": 0.005, "t_end": 0.1}, "output": {"interval": 0.0, "figures": False}}
    return merged(s, sections)


def _accepted(data, why: list | None = None) -> bool:
    try:
        from_dict(data)
    except SceneError as e:
        msg = str(e)
        assert "\n" not in msg and "=" in msg, msg
        if why is not None:
            why.append(msg)
        return False
    return True


ANGLES = [20.0, 55.0, 80.0, 89.0, 91.0, 100.0, 125.0, 160.0]


@pytest.mark.parametrize("where", CONTACTS)
@pytest.mark.parametrize("angle", ANGLES)
def test_2d_path_at_every_angle(angle, where):
    o = _contact(where, 2)
    d_max, _ = _deepest(o, axis2d(angle), [BLOCK["width"], BLOCK["height"]], H2D)
    assert _accepted(_scene2d(angle, d_max * (1 - 1e-3), where=where))
    assert not _accepted(_scene2d(angle, d_max * (1 + 1e-3), where=where))


@pytest.mark.parametrize("where", CONTACTS)
@pytest.mark.parametrize("angle", [55.0, 100.0, 160.0])
def test_2d_table_path_at_angles_on_both_sides(angle, where, tmp_path):
    o = _contact(where, 2)
    d_max, _ = _deepest(o, axis2d(angle), [BLOCK["width"], BLOCK["height"]], H2D)
    for f, ok in ((1 - 1e-3, True), (1 + 1e-3, False)):
        path = tmp_path / f"stage{f}.csv"
        path.write_text(f"t,d\n0,0\n2,{(d_max * f + 1e-3) / 2}\n4,{d_max * f + 1e-3}\n")
        why: list = []
        assert _accepted(_scene2d(angle, 0.0, table=path, where=where), why) is ok, (angle, f, why)
        assert ok or "motion.table" in why[0], why


def test_2d_each_side_binds_for_some_angle():
    o = _contact("left", 2)
    walls = {_deepest(o, axis2d(a), [BLOCK["width"], BLOCK["height"]], H2D)[1] for a in ANGLES}
    assert walls == {"x=0", "x=0.06", "y=0"}, walls


DIRECTIONS = [(10.0, 30.0), (60.0, 5.0), (60.0, 30.0), (60.0, 120.0), (45.0, 200.0), (60.0, 300.0),
              (35.0, -60.0), (25.0, 95.0), (50.0, 175.0)]


@pytest.mark.parametrize("where", CONTACTS)
@pytest.mark.parametrize("tilt,azimuth", DIRECTIONS)
def test_3d_path_in_every_quadrant(tilt, azimuth, where):
    o = _contact(where, 3)
    d_max, _ = _deepest(o, axis(tilt, azimuth), [BOX["width"], BOX["depth"], BOX["height"]], H3D)
    assert _accepted(_scene3d(tilt, azimuth, d_max * (1 - 1e-3), where=where))
    assert not _accepted(_scene3d(tilt, azimuth, d_max * (1 + 1e-3), where=where))


def test_3d_each_side_binds_for_some_direction():
    o = _contact("left", 3)
    walls = {_deepest(o, axis(t, a), [BOX["width"], BOX["depth"], BOX["height"]], H3D)[1]
             for t, a in DIRECTIONS}
    assert walls == {"x=0", "x=0.05", "y=0", "y=0.036", "z=0"}, walls


@pytest.mark.parametrize("tilt,azimuth", [(30.0, 40.0), (40.0, 130.0), (30.0, 250.0), (45.0, 320.0)])
def test_3d_probe_in_the_band_on_the_tilted_axis(tilt, azimuth):
    """The probe must lie within band_width + h of the axis (band_width = 4 h): a point
    at a lateral distance 2 % short of it is accepted, 2 % past it refused, along an
    axis-normal direction computed here, 3 mm down the axis."""
    o = _contact("left", 3)
    n = axis(tilt, azimuth)
    side = np.cross(n, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    reach = 5 * H3D * 0.3  # 4 h + h for h = 1.8 mm (mesh.h scaled down below)
    ok, bad = 0, 0
    for sign in (1.0, -1.0):
        for f, expect in ((0.98, True), (1.02, False)):
            p = o + 0.003 * n + sign * f * reach * side
            if not (0 < p[0] < BOX["width"] and 0 < p[1] < BOX["depth"] and 0 < p[2] < BOX["height"]):
                continue
            s = _scene3d(tilt, azimuth, 0.01, lcm={"probe": p.tolist()})
            s["mesh"].update(h=0.3 * H3D, h_path=0.0015)
            assert _accepted(s) is expect, (tilt, azimuth, sign, f)
            ok, bad = ok + expect, bad + (not expect)
    assert ok >= 1 and bad >= 1


def test_box_extents_each_in_its_own_direction():
    """D < H < W: mesh.h between D and H is refused (the depth binds), N_C's x between D
    and W is accepted, its y there refused."""
    s = _scene3d(10.0, 30.0, 0.01)
    s["mesh"]["h"] = 0.5 * (BOX["depth"] + BOX["height"])
    s["mesh"]["h_path"] = 0.002
    why: list = []
    assert not _accepted(s, why) and why[0].startswith("mesh.h =") and "depth" in why[0], why
    s = _scene3d(10.0, 30.0, 0.005)
    s["mesh"]["x_contact"] = 0.04  # in (D, W): inside the top face
    assert _accepted(s)
    s = _scene3d(10.0, 30.0, 0.005)
    s["mesh"]["y_contact"] = 0.04  # past D
    why = []
    assert not _accepted(s, why) and why[0].startswith("mesh.y_contact ="), why

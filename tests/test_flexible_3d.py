"""The flexible needle in 3D (needle.model = 'beam', mesh.dim = 3): the scene's columns and
files, the bevel's azimuth (mirror symmetry, the apex's side), the rigid limit, the needle's
momentum each step and duty-cycled spinning."""
import math

import numpy as np
import pytest

from flexible import insertion3d, momentum_misfit, run
from test_rigid_limit import STIFF, assert_beam_matches_rigid, series

from conftest import FULL

from needle_dolfinx import scene as sc
from needle_dolfinx.scene.schema import SCENES_DIR as SCENES

#: The box of the hand-built runs (tests/flexible.py, ``insertion3d``): W x D x H, m.
BOX = (0.02, 0.016, 0.024)

#: flexible3d.toml reduced: 6 mm in at 20 mm/s on a coarse box, Δt = 4 ms (~90 steps).
REDUCED = ["mesh.width=0.02", "mesh.depth=0.016", "mesh.height=0.024", "mesh.x_contact=0.011",
           "mesh.y_contact=0.007", "mesh.h=0.006", "mesh.h_path=0.002", "needle.length=0.03",
           "needle.elements=12", "needle.guide_length=0.005", "motion.speed=0.02",
           "motion.t_insert=0.352", "motion.t_hold=0.02", "time.dt=0.004", "time.t_end=0.372",
           "lcm.band_width=0.004", "output.interval=0.12", "output.figures=false"]


@pytest.fixture(scope="module")
def folder3d(tmp_path_factory):
    """flexible3d.toml (apex at azimuth 30°), reduced, run into a results folder."""
    from needle_dolfinx.simulation import runner
    s = sc.load(SCENES / "flexible3d.toml", overrides=REDUCED)
    out = tmp_path_factory.mktemp("flexible3d")
    info = runner.run(s, out)
    assert info.status == "completed", info.error
    return out, s


@pytest.mark.slow
def test_3d_beam_columns_against_the_centerline_and_the_apex_direction(folder3d):
    """tip_x, tip_y, tip_z the centerline's last node; the base on the stage's vertical line
    through N_C, L above the tip's depth; tip_deflection the tip's offset from that line
    along the apex's direction (cos 30°, sin 30°, 0) (the scene's azimuth from +x towards +y,
    written out here), positive: the bevel pushes the tip to its apex's side, the lateral
    offset within 10° of the apex's azimuth (measured ~1.5°; with the tissue's share of the
    tip force at LR_T's tip weights instead of the line load ahead, it failed); tip_z the top
    less the stage's depth d(t) = depth0 + v min(t, t_insert) (axial shortening ~µm); needle.xdmf one
    polyline a snapshot, in 3D."""
    import csv
    import json
    import xml.etree.ElementTree as ET
    out, s = folder3d
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    assert list(rows[0])[-5:] == ["tip_x", "tip_y", "tip_z", "tip_deflection", "tip_angle"]
    snap = np.load(out / "snapshots.npz")
    lines, times = snap["needle"], snap["times"]
    assert lines.shape[1:] == (s.needle.elements + 1, 3)
    o = np.array([s.mesh.x_contact, s.mesh.y_contact, s.mesh.height])
    e_b = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0)), 0.0])
    by_t = {round(float(r["t"]), 9): r for r in rows}
    checked = 0
    for t, line in zip(times, lines):
        r = by_t[round(float(t), 9)]
        tip = np.array([float(r["tip_x"]), float(r["tip_y"]), float(r["tip_z"])])
        assert tip == pytest.approx(line[-1], abs=1e-11)
        d = s.needle.depth0 + s.motion.speed * min(float(t), s.motion.t_insert)
        assert line[0] == pytest.approx(o + np.array([0, 0, s.needle.length - d]), abs=1e-11)
        assert float(r["tip_deflection"]) == pytest.approx((tip - o) @ e_b, abs=1e-11)
        assert abs(tip[2] - (o[2] - d)) < 1e-5
        checked += 1
    assert checked >= 3
    last = np.array([float(rows[-1][k]) for k in ("tip_x", "tip_y", "tip_z")]) - o
    assert float(rows[-1]["tip_deflection"]) > 2e-6  # to the apex's side
    lateral = last[:2]
    cos = lateral @ e_b[:2] / np.linalg.norm(lateral)
    assert cos > math.cos(math.radians(10.0)), (lateral, cos)  # along the apex's azimuth
    grids = ET.parse(out / "needle.xdmf").getroot().find("Domain/Grid")
    pts = np.array(grids[-1].find("Geometry/DataItem").text.split(), float).reshape(-1, 3)
    assert np.abs(pts - lines[-1]).max() <= 1e-15
    c = json.loads((out / "run.json").read_text())["coupling"]
    assert 1 <= c["iterations_max"] <= 30 and c["iterations_total"] >= c["steps"]


@pytest.fixture(scope="module")
def mirrored_runs():
    """A 20° bevel at azimuth 0 on the structured box, the same bevel at 180° on the box's
    mirror image x -> W - x, and the bevel at 0 on the mirror image (5 mm in at 20 mm/s)."""
    kw = dict(size=BOX, speed=0.02)
    return {"bevel": run(insertion3d(5e-3, azimuth_deg=0.0, **kw), every=10),
            "turned": run(insertion3d(5e-3, azimuth_deg=180.0, mirror=True, **kw), every=10),
            "unturned": run(insertion3d(5e-3, azimuth_deg=0.0, mirror=True, **kw), every=10)}


@pytest.mark.slow
def test_bevel_turned_180_degrees_on_the_mirrored_box_mirrors_the_path(mirrored_runs):
    """The mirror x -> W - x maps the box, its needle axis and the apex at azimuth 0 (+x)
    to themselves with the apex at 180° (-x): the tip's path mirrors, x - W/2 to minus itself,
    y and z equal, within 1e-9 m (measured 1e-17); the deflections are equal (each along its
    own apex); the apex at +x pushes the tip towards +x. Unturned on the mirrored mesh the
    path differs by tens of µm (the mesh's own asymmetry), so the check can fail."""
    a, b, c = mirrored_runs["bevel"], mirrored_runs["turned"], mirrored_runs["unturned"]
    W = BOX[0]
    assert np.abs((b["tip"][:, 0] - W / 2) + (a["tip"][:, 0] - W / 2)).max() <= 1e-9
    assert np.abs(b["tip"][:, 1:] - a["tip"][:, 1:]).max() <= 1e-9
    assert np.abs(b["deflection"] - a["deflection"]).max() <= 1e-9
    assert a["deflection"][-1] > 5e-6 and a["tip"][-1, 0] - W / 2 > 5e-6
    assert np.abs((c["tip"][:, 0] - W / 2) + (a["tip"][:, 0] - W / 2)).max() > 5e-6


#: oblique3d.toml (tilted 20°, azimuth 30°) on a coarse mesh, 0.4 s in; with NEEDLE_FULL
#: also paper3d.toml's vertical needle, 0.6 s.
CASES_3D = {"oblique3d": ("oblique3d", ["mesh.h=0.012", "mesh.h_path=0.002", "time.t_end=0.4"])}
if FULL:
    CASES_3D["paper3d"] = ("paper3d", ["mesh.h=0.012", "mesh.h_path=0.002", "time.t_end=0.6"])


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES_3D))
def test_stiff_beam_reproduces_the_rigid_needle_in_3d(case):
    """Every column of the 3D rigid needle's series against the stiff beam's, step by step,
    within 1e-6 of the column's largest magnitude (measured 2e-10: bottom_force_y), with
    several regions in the chain and a lateral force to compare."""
    name, ov = CASES_3D[case]
    rigid, beam = series(name, ov), series(name, ov + STIFF)
    assert rigid["n_regions"].max() >= 2
    assert_beam_matches_rigid(rigid, beam)


@pytest.mark.slow
def test_momentum_balance_of_the_3d_needle_each_step():
    """tests/test_flexible_needle.py's balance in 3D, each step of a 20° bevel at azimuth 0,
    3 mm in: the tissue's force on the needle (minus the loads the LCM put on the tissue) +
    the stage's (base and guide) = Σ M a_α, per component, within 1e-8 of the largest of
    these forces."""
    worst, scale, checked = momentum_misfit(insertion3d(3e-3, size=BOX))
    assert checked > 60 and scale > 0.05
    assert worst <= 1e-8 * scale, (worst, scale)


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: two 7 mm runs (the 2D spin test is in make test)")
def test_spinning_all_the_time_goes_straighter_in_3d():
    """Duty cycle 1 (a full turn every 0.2 s, 2 mm of travel; the spin turns the bevel's
    azimuth, the needle torsionally rigid): sampled once a turn, the tip's lateral offset
    stays below a fifth of the unspun bevel's at the end (7 mm; measured ~0.15 at the end,
    the helix within a turn ~0.45). A turn per 1 mm, about the path's element size, is not
    resolved by one crossing point a cell: the path then wanders as far as unspun."""
    kw = dict(size=BOX)
    still = run(insertion3d(6e-3, **kw), every=100)
    spun = run(insertion3d(6e-3, duty=1.0, period=0.2, **kw), every=100)
    W, D = BOX[0], BOX[1]
    off = lambda r: np.hypot(r["tip"][:, 0] - W / 2, r["tip"][:, 1] - D / 2)  # noqa: E731
    assert off(still)[-1] > 1e-5
    turns = off(spun)[:-1]  # steps 100, 200, 300: t = 0.2, 0.4, 0.6 s
    assert len(turns) == 3 and turns.max() < 0.2 * off(still)[-1], (turns, off(still)[-1])


def test_beam_refused_in_the_axisymmetric_model():
    """needle.model = 'beam' with mesh.dim = 'axisymmetric': one line naming the key."""
    with pytest.raises(sc.SceneError, match=r"needle\.model = 'beam': not axisymmetric"):
        sc.load("paper_axisym.toml", overrides=["needle.model='beam'", "needle.length=0.1"])

"""The flexible needle in the tissue through the LCM: symmetry, the rigid limit, the scene's
columns (needle.model = 'beam')."""
from pathlib import Path

import numpy as np
import pytest

from flexible import insertion, momentum_misfit, run

from needle_dolfinx.scene.schema import SCENES_DIR as SCENES

#: The symmetry runs' depth, m (6 mm on the crossed block: 350 steps each).
DEPTH = 6e-3


@pytest.fixture(scope="module")
def symmetric_runs():
    """A cone, a 20° bevel and the same bevel turned by 180°, straight down the midline of
    the mirror-symmetric crossed block."""
    out = {}
    for key, kw in (("cone", dict(bevel_deg=90.0)), ("bevel", dict(azimuth_deg=0.0)),
                    ("turned", dict(azimuth_deg=180.0))):
        sim = insertion(DEPTH, **kw)
        out[key] = run(sim, every=10)
        out[key]["width"] = 0.04
    return out


@pytest.mark.slow
def test_cone_goes_straight_in(symmetric_runs):
    """A symmetric tip on the block's axis of symmetry: no lateral deflection (<= 1e-9 m)."""
    r = symmetric_runs["cone"]
    assert np.abs(r["deflection"]).max() <= 1e-9
    assert np.abs(r["tip"][:, 0] - r["width"] / 2).max() <= 1e-9
    assert np.abs(r["angle"]).max() <= 1e-9
    # the tip went in: the stage's depth and the tip's
    assert r["depth"][-1] == pytest.approx(DEPTH, abs=1e-12)


@pytest.mark.slow
def test_bevel_turned_180_degrees_mirrors_the_path(symmetric_runs):
    """Azimuth 180° is the mirror image x -> W - x of azimuth 0 on the symmetric block
    (to 1e-9 m), and the bevel does deflect the tip (a path that is not its own mirror)."""
    a, b = symmetric_runs["bevel"], symmetric_runs["turned"]
    W = a["width"]
    assert np.abs(a["tip"][:, 0] - (W - b["tip"][:, 0])).max() <= 1e-9
    assert np.abs(a["tip"][:, 1] - b["tip"][:, 1]).max() <= 1e-9
    assert np.abs(a["deflection"] + b["deflection"]).max() <= 1e-9
    # the angles to the coupled Newton's tolerance (1e-10 of a step's increment): measured
    # 1.5e-7 rad against 2e-3 rad
    assert np.abs(a["angle"] + b["angle"]).max() <= 1e-3 * np.abs(a["angle"]).max()
    assert np.abs(a["deflection"]).max() > 1e-6  # a path that is not its own mirror
    # the deflection is the tip's offset along +x (n turned by +90°) from the midline (in
    # space and in the stage's frame, the base's frame to the coupled Newton's tolerance:
    # measured 1.3e-11 m apart at 136 µm)
    assert np.abs(a["tip"][:, 0] - W / 2 - a["deflection"]).max() <= 1e-6 * np.abs(a["deflection"]).max()


@pytest.fixture(scope="module")
def flexible_folder(tmp_path_factory):
    """scenes/flexible.toml shortened to 4 mm of insertion on a coarser mesh, run into a
    results folder."""
    from needle_dolfinx import scene as sc
    from needle_dolfinx.simulation import runner
    s = sc.load(SCENES / "flexible.toml", overrides=["motion.t_insert=0.5", "motion.t_hold=0.1",
                                                     "time.t_end=0.6", "mesh.h=0.006", "output.interval=0.2",
                                                     "output.figures=false"])
    out = tmp_path_factory.mktemp("flexible")
    info = runner.run(s, out)
    assert info.status == "completed", info.error
    return out, s


@pytest.mark.slow
def test_flexible_scene_columns_and_needle_file(flexible_folder):
    """The beam's columns against the centerline written beside them: tip_x, tip_y the last
    node, tip_deflection its offset from the stage's straight line along +x (the vertical
    needle's n turned by +90°), tip_angle the last segment's angle; needle.xdmf one polyline
    per snapshot time; the coupled Newton's iterations in run.json."""
    import csv
    import json
    import xml.etree.ElementTree as ET
    out, s = flexible_folder
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    assert list(rows[0])[-4:] == ["tip_x", "tip_y", "tip_deflection", "tip_angle"]
    snap = np.load(out / "snapshots.npz")
    lines, times = snap["needle"], snap["times"]
    assert lines.shape[1:] == (s.needle.elements + 1, 2)
    by_t = {round(float(r["t"]), 9): r for r in rows}
    x_c, top = s.mesh.x_contact, s.mesh.height
    checked = 0
    for t, line in zip(times, lines):
        r = by_t[round(float(t), 9)]
        tip = line[-1]
        assert float(r["tip_x"]) == pytest.approx(tip[0], abs=1e-11)  # 10 digits in the CSV
        assert float(r["tip_y"]) == pytest.approx(tip[1], abs=1e-11)
        assert float(r["tip_deflection"]) == pytest.approx(tip[0] - x_c, abs=1e-11)
        # the base on the stage's line: x = x_c, y = top - depth + L
        assert line[0] == pytest.approx([x_c, top - float(r["tip_depth"]) + s.needle.length], abs=1e-11)
        # the chord of the last element, off the tangent by O(κ h): less than the turn
        # from the element before's chord to it
        seg, prev = line[-1] - line[-2], line[-2] - line[-3]
        chord, turn = np.arctan2(seg[0], -seg[1]), abs(np.arctan2(seg[0], -seg[1]) - np.arctan2(prev[0], -prev[1]))
        assert float(r["tip_angle"]) == pytest.approx(chord, abs=2e-4 + turn)
        checked += 1
    assert checked >= 3
    assert float(rows[-1]["tip_deflection"]) > 0.0  # bevel_azimuth_deg = 0: towards +x
    grids = ET.parse(out / "needle.xdmf").getroot().find("Domain/Grid")
    got = [float(g.find("Time").get("Value")) for g in grids]
    assert got == sorted(set(float(t) for t in times))
    pts = np.array(grids[-1].find("Geometry/DataItem").text.split(), float).reshape(-1, 3)
    assert np.abs(pts[:, :2] - lines[-1]).max() <= 1e-15 and not pts[:, 2].any()
    info = json.loads((out / "run.json").read_text())
    c = info["coupling"]
    assert c["steps"] == info["steps"]  # one coupled solve a step (the beam alone while the tissue rests)
    assert 1 <= c["iterations_max"] <= 30 and c["iterations_total"] >= c["steps"]


def test_rigid_scene_has_no_beam_columns_and_no_coupling_record(tmp_path):
    """needle.model = 'rigid' (the default): the paper's columns only, run.json without
    'coupling' (the reference CSVs of tests/test_reference_results.py are its bytes)."""
    import json

    from mpi4py import MPI

    from needle_dolfinx import scene as sc
    from needle_dolfinx.output.folder import ResultsFolder, RunInfo
    from needle_dolfinx.simulation.observables import COLUMNS, COLUMNS_3D, columns
    assert columns(2) == COLUMNS and columns(3) == COLUMNS_3D
    assert columns(2, True) == COLUMNS + ("tip_x", "tip_y", "tip_deflection", "tip_angle")
    assert columns(3, True) == COLUMNS_3D + ("tip_x", "tip_y", "tip_z", "tip_deflection", "tip_angle")
    folder = ResultsFolder(tmp_path / "r", sc.defaults(), MPI.COMM_WORLD)
    folder.write_info(RunInfo(scene="paper"))
    assert "coupling" not in json.loads((tmp_path / "r" / "run.json").read_text())
    folder.write_info(RunInfo(scene="flexible", coupling={"iterations_total": 7}))
    assert json.loads((tmp_path / "r" / "run.json").read_text())["coupling"] == {"iterations_total": 7}
    folder.release()


#: The trend runs' depth, m (10 mm on the crossed block: 550 steps each).
TREND_DEPTH = 10e-3


@pytest.fixture(scope="module")
def trend_runs():
    """The 20° bevel's tip deflection at 10 mm: the nitinol wire, its EI x 4, and the tissue
    twice as stiff with a cutting force twice as large (a tip force from the tissue's
    elasticity: the wedge the bevel pushes aside takes a force ∝ E)."""
    cases = {"base": {}, "stiff needle": dict(EI_scale=4.0), "stiff tissue": dict(E=4e4, c=4e3, cutting=0.1)}
    return {k: run(insertion(TREND_DEPTH, **kw), every=50) for k, kw in cases.items()}


@pytest.mark.slow
def test_bevel_deflection_falls_as_EI_rises_and_rises_as_the_tissue_stiffens(trend_runs):
    """The trends of the mechanics-based models (docs/design.md, "Flexible needle": the
    steady arc κ = F/(EI β), β = (k/4EI)^{1/4}, so κ ∝ EI^{-3/4} at a fixed force and
    ∝ k^{3/4} with F ∝ k): EI x 4 deflects the tip to less than half, the stiffer tissue
    with its larger cutting force by more than 1.4 times; measured 0.280 and 1.782 of the
    base's 479 µm (the closed form of the steady arc: 0.354 and 1.682)."""
    base = trend_runs["base"]["deflection"][-1]
    assert base > 1e-4
    assert trend_runs["stiff needle"]["deflection"][-1] < 0.5 * base
    assert trend_runs["stiff tissue"]["deflection"][-1] > 1.4 * base


@pytest.mark.slow
def test_momentum_balance_of_the_needle_each_step():
    """The needle's momentum at the α level, each step of a 20° bevel's insertion (4 mm):
    the tissue's force on it (minus the sum of the loads the LCM put on the tissue, per
    component) + the stage's (the base's reaction, ``stage_force``, and the guide sleeve's,
    the external loads less the bevel's) = Σ M a_α (the beam's consistent mass times the
    α-level accelerations), within 1e-8 of the largest of these forces over the run
    (measured 1.7e-11 N of 0.06 N)."""
    worst, scale, checked = momentum_misfit(insertion(4e-3))
    assert checked > 100 and scale > 0.05  # the cutting force's 50 mN at least
    assert worst <= 1e-8 * scale, (worst, scale)


@pytest.mark.slow
def test_a_path_bent_out_of_a_narrow_band_is_named_as_such():
    """A bevel that bends its path out of a band 2 elements wide (h = 2 mm, half-width 4 mm)
    stops with one line that names the band and the tip's offset, not the tissue's
    stiffness: the offset it gives is the centerline's last point's distance from the
    vertical line through N_C, taken here, and over half the band's half-width."""
    from needle_dolfinx.simulation.loop import DivergenceError

    sim = insertion(0.03, h=2e-3, band=4e-3, cutting=0.1, dt=4e-3)
    with pytest.raises(DivergenceError) as info:
        sim.run()
    tip = sim.needle.centerline()[-1]
    off = abs(tip[0] - 0.02)  # the block is 40 mm wide: the line is x = 20 mm
    assert off > 2e-3
    msg = str(info.value)
    assert "lcm.band_width" in msg and "friction.K" not in msg and "cutting.force" not in msg, msg
    assert f"tip is {off * 1e3:.3g} mm off the straight line" in msg, (msg, off)
    assert "half-width 4 mm" in msg, msg


@pytest.mark.slow
def test_plot_draws_the_needle_and_its_tip_path(flexible_folder, tmp_path, monkeypatch):
    """``plot`` on a beam's results folder draws needle.png: (b) each snapshot's centerline as
    its offset along +x (the vertical needle's n turned by +90°) against the depth below N_C,
    (c) tip_deflection against tip_depth, both in mm, from the files (checked against the CSV
    and snapshots.npz read here)."""
    import csv

    from needle_dolfinx import plotting
    out, s = flexible_folder
    drawn = {}
    real_save = plotting._save

    def keep(fig, path, title):
        drawn[Path(path).name] = [[line.get_data() for line in ax.lines] for ax in fig.axes]
        return real_save(fig, path, title)

    monkeypatch.setattr(plotting, "_save", keep)
    made = plotting.plot_folder(out, out=tmp_path / "figs")
    assert tmp_path / "figs" / "needle.png" in made
    axes = drawn["needle.png"]
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    depth = np.array([float(r["tip_depth"]) for r in rows])
    defl = np.array([float(r["tip_deflection"]) for r in rows])
    x, y = axes[2][0]
    assert np.allclose(x, 1e3 * depth[depth > 0]) and np.allclose(y, 1e3 * defl[depth > 0])
    snap = np.load(out / "snapshots.npz")
    top = s.mesh.height
    shapes = [ln for ln in axes[1] if len(ln[0]) == s.needle.elements + 1]
    assert len(shapes) == len(snap["times"])
    for (off, along), line in zip(shapes, snap["needle"]):
        assert np.allclose(off, 1e3 * (line[:, 0] - s.mesh.x_contact), atol=1e-9)
        assert np.allclose(along, 1e3 * (top - line[:, 1]), atol=1e-9)

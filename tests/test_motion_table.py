"""A measured motion: ``[motion] table`` with ``table_columns``, and the ``motion=`` override.

A table that encodes the paper's phases (its corners, in other units and scales) must give
the same time series as the phases, every column to 1e-10 of its largest |value|; a Motion
object handed to ``Simulation.from_scene`` must replace the scene's motion; bad tables are
refused by the scene's validation with one line, before any work (the CLI exits with 2 and
writes nothing).
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from needle_dolfinx import scene as sc

#: The shortened fast scene: contact, insertion, the hold and the start of the retraction.
SHORT = ["time.t_end=4.6", "output.interval=0", "output.figures=false"]


def write_phase_table(path, speed=0.013, t=(2.0, 2.0, 2.0, 2.0)):
    """The phases' corners, time in µs, the stage's position in m counted upwards (the
    displacement is its negative), one extra column the spec ignores. The corners are exact
    in binary (µs x 1e-6 and the sign flip), so the table's slopes are the phases' speeds."""
    ends = np.cumsum([0.0, *t])
    disp = np.cumsum([0.0, speed * t[0], 0.0, -speed * t[2], 0.0])
    with open(path, "w") as f:
        f.write("time_us,pz,other\n")
        for a, b in zip(ends, disp):
            f.write(f"{a * 1e6!r},{-b!r},x\n")
    return path


def rows_of(sim) -> dict:
    out = []
    sim.run(on_step=out.append)
    return {k: np.array([r[k] for r in out], dtype=float) for k in out[0]}


def assert_same_columns(a: dict, b: dict, rel: float) -> None:
    for k in a:
        scale = max(np.abs(a[k]).max(), 1e-300)
        err = np.abs(a[k] - b[k]).max()
        assert err <= rel * scale, f"{k}: {err:.3e} > {rel:g} x {scale:.3e}"


@pytest.mark.slow
def test_table_equals_phases(tmp_path):
    from needle_dolfinx import Simulation
    table = write_phase_table(tmp_path / "stage.csv")
    scene_file = tmp_path / "s.toml"
    scene_file.write_text('[motion]\ntable = "stage.csv"\n'
                          'table_columns = "t=time_us*1e-6, depth=-pz"\n')
    phased = sc.load("fast.toml", SHORT)
    tabled = sc.load(scene_file, [f"{k}" for k in SHORT] + ["mesh.h=0.004", "time.dt=0.004"])
    assert tabled["motion"]["table"] == str(table.resolve())  # relative to the scene file
    a, b = rows_of(Simulation.from_scene(phased)), rows_of(Simulation.from_scene(tabled))
    assert a["n_regions"].max() > 3 and a["friction_total"].max() > 0.1  # the needle went in
    assert_same_columns(a, b, 1e-10)


@pytest.mark.slow
def test_motion_override_replaces_the_scene_motion():
    from needle_dolfinx import Simulation, TableMotion
    base = sc.load("fast.toml", ["time.t_end=1.6", "output.interval=0"])
    # the fast scene's phases as a table given in Python, then a slower one
    same = TableMotion([0.0, 2.0, 4.0], [0.0, 0.026, 0.026], offset=-2e-3)
    slow = TableMotion([0.0, 4.0], [0.0, 0.026], offset=-2e-3)
    a = rows_of(Simulation.from_scene(base))
    b = rows_of(Simulation.from_scene(base, motion=same))
    c = rows_of(Simulation.from_scene(base, motion=slow))
    assert_same_columns(a, b, 1e-10)
    np.testing.assert_allclose(c["tip_depth"], -2e-3 + 0.0065 * c["t"], rtol=0, atol=1e-15)
    assert c["tip_depth"][-1] < a["tip_depth"][-1] - 0.009


@pytest.mark.parametrize("body, spec, words", [
    ("t,d\n0,0\n1,2\n0.5,3\n", "t=t,depth=d*1e-3", ["motion.table", "line 4", "strictly increasing"]),
    ("t,d\n0,0\n1,nan\n2,3\n", "t=t,depth=d*1e-3", ["motion.table", "line 3", "NaN"]),
    ("t,d\n0,0\n1,2\n", "t=t,depth=z*1e-3", ["motion.table", "'z'", "not in the header"]),
    ("t,d\n0,0\n1,2\n", "t=t,depth=d*abc", ["motion.table_columns", "scale", "not a number"]),
    ("t,d\n0,0\n1,2\n", "t=t,depth=d*0", ["motion.table_columns", "finite non-zero"]),
    ("t,d\n0,0\n1,2\n", "t=t", ["motion.table_columns", "missing key 'depth'"]),
    ("t,d\n0,0\n1,90\n", "t=t,depth=d*1e-3", ["motion.table", "leaves the tissue"]),
    ("t,d\n0,0\n1,1\n", "t=t,depth=d*1e-3", ["motion.table", "never reaches the tissue"]),
])
def test_bad_tables_are_refused_in_one_line(tmp_path, body, spec, words):
    (tmp_path / "m.csv").write_text(body)
    (tmp_path / "s.toml").write_text(f'[motion]\ntable = "m.csv"\ntable_columns = "{spec}"\n')
    with pytest.raises(sc.SceneError) as err:
        sc.load(tmp_path / "s.toml")
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_missing_table_in_the_cli(tmp_path):
    (tmp_path / "s.toml").write_text('[motion]\ntable = "nowhere.csv"\n')
    res = subprocess.run([sys.executable, "-m", "needle_dolfinx.cli", "run", "s.toml", "--out", "r"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "motion.table" in lines[0] and "not found" in lines[0], res.stderr
    assert not (tmp_path / "r").exists()


# -- the scene's checks and the figures' moments from the table's motion ------------------
def table_scene(tmp_path, rows, overrides=(), name="m.csv"):
    """A scene on fast.toml's block whose motion is the table ``rows`` of (t s, depth mm)."""
    (tmp_path / name).write_text("t,d\n" + "".join(f"{t!r},{d!r}\n" for t, d in rows))
    (tmp_path / "s.toml").write_text(f'[mesh]\nh = 0.004\n[motion]\ntable = "{name}"\n'
                                     'table_columns = "t=t,depth=d*1e-3"\n')
    return sc.load(tmp_path / "s.toml", list(overrides))


def test_step_limit_uses_the_table_speed(tmp_path):
    # the phase keys say 13 mm/s; the table moves at 50 mm/s: 0.1 s steps move 5 mm > h = 4 mm
    rows = [(0.0, 0.0), (0.4, 20.0), (1.0, 20.0)]
    with pytest.raises(sc.SceneError, match=r"table's largest \|speed\| \* time.dt = 0.005 m a step"):
        table_scene(tmp_path, rows, ["time.dt=0.1"])
    # a table at 5 mm/s with motion.speed = 1 m/s (the phase keys would move 0.1 m a step)
    s = table_scene(tmp_path, [(0.0, 0.0), (4.0, 20.0), (5.0, 20.0)], ["time.dt=0.1", "motion.speed=1.0"])
    assert s["time"]["dt"] == 0.1


def test_probe_band_reaches_the_table_depth(tmp_path):
    # the table goes 40 mm deep; the phase keys 1.3 mm (the band would end near 25 mm)
    rows = [(0.0, 0.0), (1.0, 40.0), (2.0, 40.0)]
    probe = ["lcm.probe=[0.04, 0.045]", "motion.t_insert=0.1"]  # 35 mm below N_C
    assert table_scene(tmp_path, rows, probe)["lcm"]["probe"] == [0.04, 0.045]
    with pytest.raises(sc.SceneError, match="lcm.probe"):
        table_scene(tmp_path, [(0.0, 0.0), (1.0, 5.0), (2.0, 5.0)], probe)


def test_cell_estimate_follows_the_table_depth(tmp_path):
    # h_path refines 1.2 x the deepest depth: the table's 28 mm (30 mm from depth0 = -2 mm),
    # as the phases' travel of 13 mm/s x 28/13 s
    over = ["mesh.h_path=0.001", "motion.t_insert=0.3"]
    tab = table_scene(tmp_path, [(0.0, 0.0), (1.0, 30.0), (2.0, 30.0)], over)
    same = sc.load("fast.toml", ["mesh.h_path=0.001", f"motion.t_insert={0.028 / 0.013!r}"])
    keys = sc.load("fast.toml", over + ["motion.t_retract=0.3"])
    assert sc.estimate_cells(tab)[0] == pytest.approx(sc.estimate_cells(same)[0], rel=1e-12)
    assert sc.estimate_cells(tab)[0] > 1.5 * sc.estimate_cells(keys)[0]


def test_snapshot_times_from_the_table_phases(tmp_path):
    from needle_dolfinx.plotting import snapshot_times
    # air 0-1 s from 5 mm above, at the surface at 1.5 s, in to 15 mm at 3.5 s, hold to 5 s,
    # out to 2 mm above at 7.5 s (back at the surface at 7 s), rest to 9 s; phase keys: defaults
    rows = [(0.0, 0.0), (1.0, 0.0), (3.5, 20.0), (5.0, 20.0), (7.5, 3.0), (9.0, 3.0)]
    s = table_scene(tmp_path, rows, ["needle.depth0=-0.005"])
    assert s["time"]["t_end"] == 9.0
    got = dict(snapshot_times(s))
    want = {"before contact": 0.0, "at contact": 1.625, "insertion": 1.625 + 0.9 * 1.875,
            "hold": 3.5 + 0.75 * 1.5, "retraction": 5.0 + 0.5 * (5.0 + 15.0 / 17.0 * 2.5 - 5.0),
            "after separation": 0.0}
    out = 5.0 + 15.0 / 17.0 * 2.5
    want["after separation"] = out + 0.5 * (9.0 - out)
    for k, v in want.items():
        assert got[k] == pytest.approx(v, abs=1e-12), (k, got[k], v)


def test_path_phase_times_of_the_phases_are_phase_times():
    from needle_dolfinx.geometry.needle import PhasedMotion, paper_motion
    from needle_dolfinx.scene.motion_table import path_phase_times
    from needle_dolfinx.plotting import phase_times
    for depth0, t in ((0.0, (2.0, 2.0, 2.0, 2.0)), (-0.01, (12.0, 5.0, 12.0, 2.0)), (-0.002, (2.0, 0.0, 1.0, 0.0))):
        keys = dict(speed=0.013, t_insert=t[0], t_hold=t[1], t_retract=t[2], t_rest=t[3])
        m = PhasedMotion(paper_motion(*keys.values()), depth0)
        got, want = path_phase_times(m._t, m._d), phase_times(keys, depth0)
        for k, v in want.items():
            assert got[k] == pytest.approx(v, abs=1e-12), (depth0, k, got[k], v)


def test_t_end_defaults_to_the_table_end(tmp_path, caplog):
    import logging
    rows = [(0.0, 0.0), (2.0, 20.0), (7.9995, 20.0)]
    with caplog.at_level(logging.INFO, logger="needle_dolfinx"):
        s = table_scene(tmp_path, rows, ["time.dt=0.004"])
    assert s["time"]["t_end"] == pytest.approx(7.996, abs=1e-12)  # 1999 steps, rounded down
    assert any("rounded down" in r.getMessage() and "1999" in r.getMessage() for r in caplog.records)
    assert table_scene(tmp_path, rows, ["time.dt=0.004", "time.t_end=4.0"])["time"]["t_end"] == 4.0


@pytest.mark.slow
def test_t_end_from_the_table_in_the_cli(tmp_path):
    (tmp_path / "m.csv").write_text("t,d\n0,0\n0.0499,2.5\n")
    (tmp_path / "s.toml").write_text('[mesh]\nh = 0.004\n[time]\ndt = 0.004\n[output]\ninterval = 0.0\n'
                                     'figures = false\n[motion]\ntable = "m.csv"\n'
                                     'table_columns = "t=t,depth=d*1e-3"\n')
    res = subprocess.run([sys.executable, "-m", "needle_dolfinx.cli", "run", "s.toml", "--out", "r"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "time.t_end = 0.048 s" in res.stderr and "rounded down" in res.stderr, res.stderr
    t = np.genfromtxt(tmp_path / "r" / "timeseries.csv", delimiter=",", names=True)["t"]
    assert t[-1] == pytest.approx(0.048, abs=1e-12) and len(t) == 13

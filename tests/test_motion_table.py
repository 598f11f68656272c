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

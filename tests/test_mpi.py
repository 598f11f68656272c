"""The same simulation under mpirun: serial vs 2 and 3 processes, every column."""
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import FULL

HERE = Path(__file__).resolve().parent
SCRIPT = HERE / "mpi" / "run_scene.py"
MPIRUN = shutil.which("mpirun")

pytestmark = [pytest.mark.slow, pytest.mark.mpi, pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")]


def launch(script: Path, out: Path, ranks: int, *args) -> dict:
    """Run a script of tests/mpi on ``ranks`` processes; return the JSON it wrote."""
    cmd = [sys.executable, str(script), str(out), *map(str, args)]
    if ranks > 1:
        cmd = [MPIRUN, "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1")
    # a run takes ~10 s; an exception on one rank leaves the others waiting in a collective
    # (MPI_Abort does not end them here), so the timeout is what fails that case
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(out.read_text())


def assert_columns_match(a: list[dict], b: list[dict]) -> None:
    """Every column of the rows ``b`` equals that of ``a`` to 1e-8 of its largest value."""
    for key in a[0]:
        x = np.array([r[key] for r in a], float)
        y = np.array([r[key] for r in b], float)
        scale = np.abs(x).max()
        if key == "constraint_residual" or scale == 0.0:
            assert np.abs(y).max() <= 1e-14, key  # a column that is zero (to round-off)
            continue
        rel = np.abs(x - y).max() / scale
        assert rel <= 1e-8, (key, rel)


#: (ranks, angle) of the 2D parity runs: each count and each angle once in ``make test``,
#: every pair with NEEDLE_FULL=1.
CASES_2D = [(2, 90.0), (3, 60.0)] + ([(3, 90.0), (2, 60.0)] if FULL else [])


@pytest.mark.parametrize("ranks, angle", CASES_2D)
def test_parallel_matches_serial(tmp_path, angle, ranks):
    par = launch(SCRIPT, tmp_path / "p.json", ranks, angle)
    # the needle path must cross a partition boundary, or the test proves nothing
    assert len(par["owners_of_region_nodes"]) > 1, par["owners_of_region_nodes"]
    ser = launch(SCRIPT, tmp_path / "s.json", 1, angle, par["x_contact"])  # the same scene
    a, b = ser["rows"], par["rows"]
    assert len(a) == len(b)
    assert_columns_match(a, b)


#: (ranks, tilt, tip) of the 3D parity runs: each count, each axis and the bevel once in
#: ``make test``, every pair with NEEDLE_FULL=1.
CASES_3D = [(2, 0.0, "flat"), (3, 30.0, "flat"), (2, 30.0, "bevel")] + (
    [(2, 30.0, "flat"), (3, 0.0, "flat"), (3, 0.0, "bevel")] if FULL else [])


@pytest.mark.parametrize("ranks, tilt, tip", CASES_3D)
def test_parallel_matches_serial_3d(tmp_path, tilt, ranks, tip):
    """paper3d.toml (coarse, shortened): 2 and 3 processes equal serial on every column;
    with a bevel tip the footprint's face contact and its lateral force too."""
    par = launch(HERE / "mpi" / "run_scene3d.py", tmp_path / "p.json", ranks, tilt, tip)
    assert len(par["owners_of_region_nodes"]) > 1, par["owners_of_region_nodes"]
    assert par["max_regions"] >= 5
    ser = launch(HERE / "mpi" / "run_scene3d.py", tmp_path / "s.json", 1, tilt, tip, par["x_contact"], par["y_contact"])
    a, b = ser["rows"], par["rows"]
    assert len(a) == len(b) and "bottom_force_z" in a[0]
    if tip == "bevel":  # before the puncture the 60° face pushes the needle sideways: F_lat = cot β F
        pre = max((r for r in a if not r["punctured"]), key=lambda r: r["needle_force"])
        assert pre["needle_force"] > 0.3, pre
        assert abs(pre["needle_force_lateral"] / pre["needle_force"] - 1 / math.tan(math.radians(60.0))) < 1e-6
    assert_columns_match(a, b)


def _loads(out: Path, ranks: int, where: dict | None = None) -> dict:
    args = () if where is None else (where["x_contact"], where["angle"])
    return launch(HERE / "mpi" / "point_loads.py", out, ranks, *args)


def test_point_loads_entry_by_entry_across_ranks(tmp_path):
    """N_C, the tip element and a probe node on three different processes: every nodal
    friction force equals the serial one (matched by the vertex's coordinates), each
    added once."""
    par = _loads(tmp_path / "p.json", 3)
    w = par["where"]
    ser = _loads(tmp_path / "s.json", 1, where=w)  # the same scene in serial
    assert len({w["N_C"], w["tip_element"], w.get("probe", -1)} - {-1}) == 3, w
    key = lambda X: [tuple(np.round(x, 12)) for x in X]  # noqa: E731
    S = dict(zip(key(ser["X"]), map(np.array, ser["F"])))
    P = dict(zip(key(par["X"]), map(np.array, par["F"])))
    assert len(P) == len(par["X"]), "a vertex received loads on two processes"
    assert S.keys() == P.keys()
    scale = max(np.abs(f).max() for f in S.values())
    worst = max(np.abs(S[k] - P[k]).max() for k in S) / scale
    assert worst <= 1e-8, worst
    assert np.allclose(par["total"], ser["total"], rtol=1e-8, atol=0)

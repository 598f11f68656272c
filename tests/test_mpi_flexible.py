"""The flexible needle under mpirun: 2 processes equal serial on every column, on a path that
crosses from one process's nodes to the other's (tests/mpi/run_flexible.py)."""
import numpy as np
import pytest

from test_mpi import HERE, MPIRUN, launch

pytestmark = [pytest.mark.slow, pytest.mark.mpi, pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")]


def test_flexible_parallel_matches_serial(tmp_path):
    """A 20° bevel with friction and a cutting force, 16 mm in: every column of 2 processes
    within 1e-8 of its largest value from serial's (measured 2.3e-10: bottom_force_x), the
    shaft rows' residual (the coupled Newton's, ~1e-8 m) within 1e-12 m; the regions' nodes
    owned by both processes, and a bevel that deflects the tip."""
    script = HERE / "mpi" / "run_flexible.py"
    par = launch(script, tmp_path / "p.json", 2)
    assert par["owners_of_region_nodes"] == [0, 1], par["owners_of_region_nodes"]
    ser = launch(script, tmp_path / "s.json", 1, par["x_contact"])
    a, b = ser["rows"], par["rows"]
    assert len(a) == len(b) > 300 and "tip_deflection" in a[0]
    assert abs(a[-1]["tip_deflection"]) > 1e-6
    for key in a[0]:
        x = np.array([r[key] for r in a], float)
        y = np.array([r[key] for r in b], float)
        if key == "constraint_residual":
            assert np.abs(x - y).max() <= 1e-12, key
            continue
        scale = np.abs(x).max()
        assert np.abs(x - y).max() <= 1e-8 * scale, (key, np.abs(x - y).max(), scale)


def test_flexible_3d_parallel_matches_serial(tmp_path):
    """The flexible needle in 3D (tests/mpi/run_scene3d.py, TIP = beam: a 20° bevel at -120°
    with friction and a cutting force, in, held, out): every column of 2 processes within
    1e-8 of its largest value from serial's (measured 7.6e-12: friction_nc), on a path
    whose regions' nodes both processes own, the tip deflected."""
    from test_mpi import assert_columns_match
    script = HERE / "mpi" / "run_scene3d.py"
    par = launch(script, tmp_path / "p.json", 2, 0.0, "beam")
    assert par["owners_of_region_nodes"] == [0, 1], par["owners_of_region_nodes"]
    ser = launch(script, tmp_path / "s.json", 1, 0.0, "beam", par["x_contact"], par["y_contact"])
    a, b = ser["rows"], par["rows"]
    assert len(a) == len(b) > 70 and "tip_z" in a[0]
    assert abs(a[-1]["tip_deflection"]) > 1e-5
    res = [dict(r, constraint_residual=0.0) for r in a], [dict(r, constraint_residual=0.0) for r in b]
    assert_columns_match(*res)
    x = np.array([r["constraint_residual"] for r in a])
    y = np.array([r["constraint_residual"] for r in b])
    assert np.abs(x - y).max() <= 1e-12

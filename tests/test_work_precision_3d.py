"""The 3D work-precision bench part, in a tiny form, for its output only.

The run at the reference's own h_path and Δt must have zero error (the runs are
deterministic and the errors compare like with like); a coarser Δt a positive one.
"""
import pytest
import numpy as np

from benchmarks import work_precision_3d as wp3

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow


def test_work_precision_3d_schema_and_self_error(tmp_path):
    h, dt = 0.005, 0.01
    res = wp3.work_precision_3d((h,), (dt, 2 * dt), h, dt, t_end=0.3, t_sample=0.25)
    assert res["reference"]["h_path"] == h and res["reference"]["tetrahedra"] > 0
    rows = {r["dt"]: r for r in res["table"]}
    assert set(rows) == {dt, 2 * dt}
    keys = [f"err_{k}" for k in wp3.KEYS] + [f"err_{k}_smooth" for k in wp3.KEYS] + ["err_u"]
    for k in keys:
        assert rows[dt][k] == 0.0, k  # the reference itself
        assert np.isfinite(rows[2 * dt][k]) and rows[2 * dt][k] > 0.0, k
        assert set(res["observed_rates"][k]) == {"in_h_path_at_smallest_dt", "in_dt_at_smallest_h_path"}
    assert res["probe_points"] == 36
    assert 0.0 < rows[dt]["cpu_s"] and 0.0 < rows[dt]["wall_s"]
    wp3.plot(res, tmp_path / "wp3.png")
    assert (tmp_path / "wp3.png").stat().st_size > 10_000

"""The parity check of the bench (benchmarks/parity.py) flags what its bar forbids."""
import pytest
import numpy as np

from benchmarks.parity import differences

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow


def test_differences_apply_the_bars():
    t = np.linspace(0.0, 1.0, 11)
    ser = {"t": t, "friction_total": np.sin(t), "constraint_residual": np.zeros(11), "solved": np.ones(11)}
    ok = differences(ser, {"t": t, "friction_total": np.sin(t) * (1 + 5e-9),
                           "constraint_residual": np.full(11, 1e-15), "solved": np.ones(11)})
    assert all(v["ok"] for v in ok.values()), ok
    bad = differences(ser, {"t": t, "friction_total": np.sin(t) + 2e-8,
                            "constraint_residual": np.full(11, 1e-13), "solved": np.ones(11)})
    assert not bad["friction_total"]["ok"] and not bad["constraint_residual"]["ok"]
    assert bad["t"]["ok"] and bad["solved"]["ok"]
    short = differences(ser, {k: v[:-1] for k, v in ser.items()})
    assert not any(v["ok"] for v in short.values())  # a run that stopped early fails every column

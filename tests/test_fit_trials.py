"""``fit A.csv B.csv C.csv``: several recordings, shared parameters, each trial's goodness.

Three synthetic trials of the analytic needle curve (tests/needle_curve.py), each in its
own motion, noise level and offset: the fit of them all finds the truth, each trial's RMSE
is its own noise level (the independent value: the noise the test added), and every
trial is tared alone.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import needle_curve
from needle_curve import TRUTH, write_recording
from needle_dolfinx.calibration import fit_recording
from needle_dolfinx.calibration.trials import Trials, end_to_end

COLUMNS = "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3"
KEYS = ["contact.k", "puncture.force", "cutting.force", "friction.K"]
NOISE = [0.01, 0.04, 0.02]
OFFSET = [0.15, -0.2, 0.05]


def test_trials_end_to_end_keep_each_trial_in_order():
    t, offsets = end_to_end([np.array([0.0, 1.0, 3.0]), np.array([0.0, 0.5]), np.array([0.0, 2.0, 4.0])])
    # each trial one of its own sample spacings after the last one's end: 3 + 0.5, 4 + 2
    np.testing.assert_array_equal(t, [0, 1, 3, 3.5, 4.0, 6.0, 8.0, 10.0])
    assert offsets == [0.0, 3.5, 6.0]

    class Constant:
        def __init__(self, n, c):
            self.n, self.c = n, c

        def simulate(self, p):
            return np.full(self.n, self.c * p["a"])
    both = Trials([Constant(2, 1.0), Constant(3, -2.0)], [2, 3])
    np.testing.assert_array_equal(both.simulate({"a": 1.5}), [1.5, 1.5, -3, -3, -3])
    with pytest.raises(ValueError):
        Trials([Constant(2, 1.0)], [2, 3])


@pytest.mark.slow
def test_three_recordings_with_shared_parameters(tmp_path):
    paths = []
    for i, (noise, offset) in enumerate(zip(NOISE, OFFSET)):
        paths.append(tmp_path / f"trial{i + 1}.csv")
        write_recording(paths[-1], np.random.default_rng(40 + i), noise=noise, offset=offset)
    scene = {sec: dict(v) for sec, v in needle_curve.SCENE.items()}
    scene["contact"]["k"], scene["puncture"]["force"], scene["friction"]["K"] = 250.0, 0.8, 30.0
    res, folder = fit_recording(paths, COLUMNS, scene, ",".join(KEYS), needle_curve.factory,
                                out=tmp_path / "fit", jobs=1)
    assert res.status == "converged", res.message
    for k in KEYS:
        assert abs(res.params[k] / TRUTH[k] - 1) < 0.03, (k, res.params[k])
        assert abs(res.params[k] - TRUTH[k]) < 3 * res.std_errors[k], (k, res.params[k], res.std_errors[k])
    data = json.loads((folder / "fit.json").read_text())
    trials = data["recording"]["trials"]
    assert [tr["file"] for tr in trials] == ["trial1.csv", "trial2.csv", "trial3.csv"]
    for tr, offset in zip(trials, OFFSET):
        assert tr["tare"]["offset_N"] == pytest.approx(offset, abs=0.01)
    spread = data["recording"]["spread"]
    rmse = [row["rmse_N"] for row in spread["trials"]]
    np.testing.assert_allclose(rmse, NOISE, rtol=0.1)  # each trial's own noise
    assert spread["rmse_N"]["sd"] == pytest.approx(np.std(rmse, ddof=1))
    assert sum(row["n_samples"] for row in spread["trials"]) == res.n_samples == data["n_samples"]
    assert data["resolution"]["final"]["trials"] == 3
    assert (folder / "fit.png").is_file() and (folder / "fitted.toml").is_file()

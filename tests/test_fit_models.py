"""``fit --models``: each tissue form fitted, AIC/BIC and the phases' NRMSE, the figure.

The machinery runs on the analytic needle curve (tests/needle_curve.py), whose "models"
are the curve without and with its relaxation in the hold (the relaxing one made the
recording); the phases are checked against the motion's own knots and the puncture depth
F_p / k of the curve's closed form.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import needle_curve
from needle_curve import DEPTH0, TRUTH, NeedleCurve, motion, write_recording
from needle_dolfinx.calibration import ParamsError, fit_recording
from needle_dolfinx.calibration import models as mm

COLUMNS = "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3"


def test_parse_models_names_aliases_and_errors():
    assert mm.parse_models("kv, zener,ogden-prony") == [("kv", "kelvin-voigt", False), ("zener", "zener", False),
                                                        ("ogden-prony", "ogden", True)]
    for bad, word in [("kv,maxwell", "'maxwell'"), ("zener-prony", "'zener-prony'"), ("kv,kv", "twice"),
                      ("", "''")]:
        with pytest.raises(ParamsError) as e:
            mm.parse_models(bad)
        assert word in str(e.value) and "\n" not in str(e.value), (bad, str(e.value))


def test_phases_of_the_motion_and_the_closed_form_puncture():
    rng = np.random.default_rng(3)
    t, d = motion(rng, rate=50.0)  # rest 1 s, in 10 s at 2 mm/s, hold 3 s, out 9 s, rest 2 s
    f = NeedleCurve(t, d).simulate(TRUTH)
    ph = mm.phases(t, d, f)
    # the puncture: the tip at F_p / k below the surface, 2 mm/s from DEPTH0 after 1 s
    t_p = 1.0 + (TRUTH["puncture.force"] / TRUTH["contact.k"] - DEPTH0) / 2e-3
    assert abs(t[ph["before_puncture"]].max() - t_p) < 0.05 and ph["before_puncture"][0]
    # the speeds are central differences: a kink within two samples (spacing <= 0.026 s)
    hold, out, s = t[ph["hold"]], t[ph["retraction"]], 0.06
    assert 11.0 - s <= hold.min() < 11.0 + s and 14.0 - s < hold.max() <= 14.0 + s
    assert 14.0 - s <= out.min() < 14.0 + s and 23.0 - s < out.max() <= 23.0 + s
    assert not np.any(ph["hold"] & ph["retraction"]) and not np.any(ph["hold"] & ph["before_puncture"])
    # two trials: each its own phases
    both = mm.phases(np.concatenate([t, t + 30.0]), np.concatenate([d, d]), np.concatenate([f, f]), [t.size] * 2)
    for k in mm.PHASES:
        np.testing.assert_array_equal(both[k], np.concatenate([ph[k], ph[k]]))


@pytest.mark.slow
def test_the_relaxing_model_wins_on_its_own_recording(tmp_path, monkeypatch):
    path = tmp_path / "trial.csv"
    write_recording(path, np.random.default_rng(31), noise=0.02)
    # the analytic curve's "forms": without its hold relaxation, and with it (hold.relax)
    monkeypatch.setattr(mm, "MODEL_KEYS", {"kelvin-voigt": ("contact.k",), "zener": ("hold.relax",)})

    def factory(scene, times, displacement, *, coarse=False):
        model = needle_curve.factory(scene, times, displacement, coarse=coarse)
        model.relax = scene["tissue"]["model"] == "zener"
        return model
    scene = {sec: dict(v) for sec, v in needle_curve.SCENE.items()}
    scene["tissue"] = {"model": "kelvin-voigt"}
    scene["hold"]["relax"] = 0.3

    def fit_one(paths, columns, s, spec, out):
        return fit_recording(paths, columns, s, spec, factory, out=out, jobs=1)
    rows, folder = mm.fit_models(path, COLUMNS, scene, "friction.K", "kv,zener", fit_one, out=tmp_path / "cmp")
    by = {r["model"]: r for r in rows}
    assert [r["model"] for r in rows] == ["zener", "kv"] and by["zener"]["delta_aic"] == 0
    assert by["kv"]["k"] == 2 and by["zener"]["k"] == 2
    assert by["zener"]["params"]["hold.relax"] == pytest.approx(TRUTH["hold.relax"], rel=0.05)
    assert 0.015 < by["zener"]["rmse_N"] < 0.025  # the noise, 0.02 N
    # the relaxation is in the hold: there the model without it misses, elsewhere both fit
    assert by["kv"]["nrmse_phase"]["hold"] > 3 * by["zener"]["nrmse_phase"]["hold"]
    assert by["kv"]["aic"] - by["zener"]["aic"] == pytest.approx(by["kv"]["delta_aic"])
    data = json.loads((folder / "models.json").read_text())
    assert [r["model"] for r in data["models"]] == ["zener", "kv"]
    for name in ("kv", "zener"):
        assert (folder / name / "fit.json").is_file()
    assert (folder / "models.png").stat().st_size > 1000

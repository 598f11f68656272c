"""A fit that leaves keys untouched says so, and restarts them once from where they act.

The analytic needle curve (tests/needle_curve.py) punctures when the indentation reaches
F_p / k: with a start F_p above the largest contact force k x_max the model never
punctures, and the puncture force, the cutting force and the friction have no effect at
all (zero Jacobian columns). Its subclass here says so as the simulator does (``inactive``:
the peak contact force in closed form, k x_max); the truth it must reach is TRUTH.
The simulator's own case (a puncture force above its peak) is the slow test at the end.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import FULL
from needle_curve import SCENE, TRUTH, NeedleCurve, motion
from needle_dolfinx.calibration import fit, parse_params

KEYS = "contact.k,puncture.force,cutting.force,friction.K"


class EventCurve(NeedleCurve):
    """The analytic curve with the simulator's ``inactive``: the peak contact force k x_max."""

    def inactive(self, params):
        p = {**self.fixed, **params}
        peak = p["contact.k"] * float(self.x.max())
        if p["puncture.force"] < peak:
            return {}
        out = {"puncture.force": (f"above the model's peak contact force {peak:.4g} N", 0.8 * peak)}
        if "cutting.force" in params:
            out["cutting.force"] = ("no puncture in the model", None)
        return out


def data():
    rng = np.random.default_rng(5)
    t, d = motion(rng, rate=40.0)
    clean = NeedleCurve(t, d).simulate(TRUTH)
    return t, d, clean + 0.02 * np.abs(clean).max() * rng.standard_normal(t.size)


def start_scene(fp):
    s = {sec: dict(v) for sec, v in SCENE.items()}
    s["contact"]["k"], s["puncture"]["force"], s["cutting"]["force"], s["friction"]["K"] = 230.0, fp, 0.4, 33.0
    return s


def test_a_puncture_force_above_the_peak_is_named_and_restarted_below_it():
    t, d, f = data()
    model = EventCurve(t, d)
    peak = 230.0 * model.x.max()  # the start's contact.k times the deepest indentation
    res = fit(model, t, f, parse_params(KEYS, start_scene(3.0 * peak)), jobs=1)
    assert res.restart["kept"] == "restart", res.restart
    first = res.restart["first_params"]
    assert first["puncture.force"] == pytest.approx(3.0 * peak, rel=1e-12)  # never moved
    assert first["friction.K"] == pytest.approx(33.0, rel=1e-12)
    assert res.restart["starts"]["puncture.force"] == pytest.approx(0.8 * first["contact.k"] * model.x.max())
    line = next(w for w in res.warnings if "restarted puncture.force" in w)
    assert "peak contact force" in line and "cutting.force" in line
    assert res.status == "converged" and res.untouched == {}
    for k in KEYS.split(","):
        assert abs(res.params[k] / TRUTH[k] - 1) < 0.03, (k, res.params[k])
        assert abs(res.params[k] - TRUTH[k]) < 3 * res.std_errors[k], (k, res.params[k], res.std_errors[k])
    assert res.as_dict()["restart"]["kept"] == "restart"


def test_zero_sensitivity_without_an_event_check_is_named_and_kept():
    t, d, f = data()
    model = NeedleCurve(t, d)  # no inactive: nothing to restart from
    res = fit(model, t, f, parse_params(KEYS, start_scene(10.0)), jobs=1)
    assert res.restart == {}
    assert set(res.untouched) == {"puncture.force", "cutting.force", "friction.K"}, res.untouched
    assert all("zero" in res.untouched[k] for k in res.untouched)
    for k in res.untouched:
        assert any(w.startswith(f"{k}: untouched by the fit") for w in res.warnings), res.warnings
    assert "contact.k" not in res.untouched


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: two fits of the puncture scene (the analytic case in make test)")
def test_the_simulator_names_a_puncture_force_above_its_peak_and_restarts_it(tmp_path):
    from test_fitting import COLUMNS, PUNCTURE_COARSE, puncture_recording
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import fit_recording, simulator
    near = PUNCTURE_COARSE + ["needle.depth0=-0.002"]
    truth, f = puncture_recording(tmp_path / "p.csv", near, np.random.default_rng(8), 12.0)
    start = sc.load("puncture.toml", near + ["puncture.force=3.0", f"tissue.E={truth.get_value('tissue.E') * 1.3!r}"])
    res, _ = fit_recording(tmp_path / "p.csv", COLUMNS, start, "tissue.E,puncture.force", simulator.scene_factory(),
                           out=tmp_path / "fit", jobs=2, figure=False)
    line = next(w for w in res.warnings if "restarted puncture.force" in w)
    assert "above the model's peak contact force" in line
    peak = float(line.split("peak contact force ")[1].split(" N")[0])
    assert peak < 3.0 and res.restart["starts"]["puncture.force"] == pytest.approx(0.8 * peak, rel=1e-3)
    assert res.restart["kept"] == "restart" and res.untouched == {}
    for k in ("tissue.E", "puncture.force"):
        v = truth.get_value(k)
        assert abs(res.params[k] / v - 1) < 0.03 and abs(res.params[k] - v) < 3 * res.std_errors[k], (k, res.params[k])

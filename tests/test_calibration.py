"""Calibration: --params, scaling, the least-squares fit, its statistics, its files.

The forward models are analytic (tests/needle_curve.py: a needle-force curve with a
stiffness ramp, a puncture drop, cutting, friction, a relaxing hold and a retraction; and
a model linear in its parameters, whose least-squares solution and standard errors have a
closed form computed here with numpy independently of the code under test).
"""
from __future__ import annotations

import itertools
import json
import math
import signal
from contextlib import contextmanager

import numpy as np
import pytest

import needle_curve
from needle_curve import SCENE, TRUTH, CoarseCurve, NeedleCurve, StoppingCurve, UnitsCurve, write_recording
from needle_dolfinx.calibration import (ParamsError, ResultsError, apply_params, compare_curves,
                                        compare_recording, detect_puncture, fit, fit_recording,
                                        parse_params, write_compare, write_fit)
from needle_dolfinx.calibration.fit import box_average
from needle_dolfinx.inputs.recording import RecordingError, SpecError, motion_samples, read_recording, tare

KEYS4 = ["contact.k", "puncture.force", "cutting.force", "friction.K"]


@contextmanager
def time_limit(seconds: int):
    """Fail instead of hanging when a test's worker processes hang."""
    def handler(*_):
        raise TimeoutError(f"took more than {seconds} s")
    old = signal.signal(signal.SIGALRM, handler)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def scene_with(**factors) -> dict:
    """The test scene with TRUTH's values times the given factors (dotted key, '.' as '__')."""
    s = {sec: dict(v) for sec, v in SCENE.items()}
    for dotted, v in TRUTH.items():
        sec, key = dotted.split(".")
        s[sec][key] = v * factors.get(dotted.replace(".", "__"), 1.0)
    return s


# -- --params ---------------------------------------------------------------------------------
def test_params_starts_bounds_and_scaling():
    ps = parse_params(" contact.k , puncture.force=0.1:5, hold.relax=0:1, hold.offset=-1:1, "
                      "friction.K=1:", SCENE)
    by = {p.key: p for p in ps}
    assert [p.key for p in ps] == ["contact.k", "puncture.force", "hold.relax", "hold.offset",
                                   "friction.K"]
    assert by["contact.k"].start == 200.0 and by["contact.k"].scaling == "log"
    assert math.isinf(by["contact.k"].lower) and math.isinf(by["contact.k"].upper)
    assert (by["puncture.force"].lower, by["puncture.force"].upper) == (0.1, 5.0)
    assert by["puncture.force"].scaling == "log"          # positive lower bound
    assert by["friction.K"].scaling == "log" and math.isinf(by["friction.K"].upper)
    assert by["hold.relax"].scaling == "linear" and by["hold.relax"].scale == 1.0  # bound at 0
    assert by["hold.offset"].scaling == "linear" and by["hold.offset"].scale == 2.0  # negative bound
    p = by["puncture.force"]
    assert p.from_z(p.to_z(0.7)) == pytest.approx(0.7, rel=1e-15)
    assert p.z_bounds() == (math.log(0.1), math.log(5.0))
    assert by["hold.relax"].z_bounds() == (0.0, 1.0)


@pytest.mark.parametrize("text, words", [
    ("contact.x", ["contact.x", "unknown key"]),
    ("tissue.E", ["tissue.E", "unknown section"]),
    ("contact.law", ["contact.law", "not a number"]),
    ("contact.steps", ["contact.steps", "integer"]),
    ("contact.k=500:100", ["contact.k", "lower bound must be below"]),
    ("contact.k=300:400", ["contact.k", "start 200", "outside its bounds"]),
    ("contact.k=a:400", ["contact.k", "lower bound 'a'"]),
    ("contact.k=1", ["contact.k", "LO:HI"]),
    ("contact.k,contact.k", ["contact.k given twice"]),
    ("k", ["'k'", "section.key"]),
    ("contact.k,,friction.K", ["empty item"]),
    ("", ["empty"]),
])
def test_params_errors_one_line_naming_the_key(text, words):
    with pytest.raises(ParamsError) as e:
        parse_params(text, SCENE)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_apply_params_copies():
    new = apply_params(SCENE, {"contact.k": 3.0})
    assert new["contact"]["k"] == 3.0 and SCENE["contact"]["k"] == 200.0


# -- recovery ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The synthetic recording in µs, mm and mN with the sign flipped, 2 % noise, 0.15 N offset,
    read, tared and turned into a motion table as the fit command does."""
    path = tmp_path_factory.mktemp("rec") / "trial.csv"
    t, d, clean = write_recording(path, np.random.default_rng(11), noise=0.02, offset=0.15)
    rec = read_recording(path, "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3")
    ta = tare(rec.t, rec.force)
    times, disp = motion_samples(rec)
    return {"t": times, "disp": disp, "force": rec.force - ta.offset, "tare": ta, "clean": clean,
            "rec": rec}


# starts 30-50 % off: three mixed ones, then every corner of -40 % / +45 % (the puncture
# depth F_p / k of the starts ranges from 0.4 to 2.4 times the truth's)
STARTS = [dict(contact__k=1.4, puncture__force=0.6, cutting__force=1.5, friction__K=0.65),
          dict(contact__k=0.65, puncture__force=1.45, cutting__force=0.7, friction__K=1.3),
          dict(contact__k=1.3, puncture__force=1.35, cutting__force=0.5, friction__K=0.55)]
STARTS += [dict(zip(["contact__k", "puncture__force", "cutting__force", "friction__K"], c))
           for c in itertools.product([0.6, 1.45], repeat=4)]


@pytest.mark.parametrize("start", STARTS)
def test_recovery_within_3_percent_and_3_standard_errors(recording, start):
    r = recording
    assert abs(r["tare"].offset - 0.15) < 5e-3 and r["tare"].method == "force"
    assert abs(r["t"].size - 2500) < 100 and np.ptp(np.diff(r["t"])) > 0.005  # irregular ~100 Hz
    model = NeedleCurve(r["t"], r["disp"])
    res = fit(model, r["t"], r["force"], parse_params(",".join(KEYS4), scene_with(**start)), jobs=1)
    assert res.status == "converged", res.message
    for k in KEYS4:
        assert res.start[k] == pytest.approx(TRUTH[k] * start[k.replace(".", "__")])
        assert abs(res.params[k] / TRUTH[k] - 1) < 0.03, (k, res.params[k])
        assert abs(res.params[k] - TRUTH[k]) < 3 * res.std_errors[k], (k, res.params[k], res.std_errors[k])
    # the residual is the noise: RMSE at 2 % of the 1 N peak
    assert 0.018 < res.rmse_N < 0.022 and res.r2 > 0.99
    assert res.nrmse == pytest.approx(res.rmse_N / np.max(np.abs(r["force"])))
    assert res.n_simulations > 10 and res.n_failed == 0 and res.rank == 4
    assert abs(res.lag1) < 0.1  # white residuals: the errors' assumption holds


def test_without_continuation_a_far_puncture_is_a_local_minimum(recording):
    """The reason for the smoothing stages: from a start whose puncture is far too shallow
    (k 45 % high, F_p 40 % low) the plain least squares ends in a wrong minimum."""
    r = recording
    model = NeedleCurve(r["t"], r["disp"])
    start = scene_with(contact__k=1.45, puncture__force=0.6, cutting__force=0.6, friction__K=0.6)
    res = fit(model, r["t"], r["force"], parse_params(",".join(KEYS4), start), jobs=1, smoothing=())
    assert abs(res.params["puncture.force"] / TRUTH["puncture.force"] - 1) > 0.2


@pytest.mark.parametrize("units", [{"puncture.force": 1e-6}, {"puncture.force": 1e6, "contact.k": 1e-3}])
def test_the_search_does_not_depend_on_the_parameters_units(recording, units):
    """The same fit with forces in µN or MN and stiffness in mN/m takes the same steps:
    a change of units shifts a log-scaled z by a constant, and the trust region must not
    follow the size of z (docs/design.md, "Calibration": the first trust region)."""
    r = recording
    keys = "puncture.force,contact.k"
    start = scene_with(puncture__force=0.3)
    si = fit(NeedleCurve(r["t"], r["disp"]), r["t"], r["force"], parse_params(keys, start), jobs=1,
             check_jacobian=False)
    other = {sec: dict(v) for sec, v in start.items()}
    for dotted, u in units.items():
        sec, key = dotted.split(".")
        other[sec][key] /= u
    res = fit(UnitsCurve(r["t"], r["disp"], units), r["t"], r["force"], parse_params(keys, other), jobs=1,
              check_jacobian=False)
    assert si.status == res.status == "converged"
    assert res.n_simulations == si.n_simulations
    assert [s["nfev"] for s in res.optimizer["stages"]] == [s["nfev"] for s in si.optimizer["stages"]]
    for key in keys.split(","):
        assert res.params[key] * units.get(key, 1.0) == pytest.approx(si.params[key], rel=1e-9)
        assert abs(si.params[key] / TRUTH[key] - 1) < 0.03


def test_progress_reports_every_round_and_a_stop_keeps_the_best_point(recording):
    r = recording
    pars = parse_params(",".join(KEYS4), scene_with(contact__k=1.4, puncture__force=0.6))
    seen: list[dict] = []
    done = fit(NeedleCurve(r["t"], r["disp"]), r["t"], r["force"], pars, jobs=1, progress=seen.append)
    counts = [i["n_simulations"] for i in seen]
    assert counts == sorted(set(counts)) and counts[-1] == done.n_simulations
    stages = [i["stage"] for i in seen]
    assert stages[0] == "start" and stages[1].startswith("stage 1/3 (±"), stages[:2]
    assert "stage 3/3" in stages and stages[-1] == "Jacobian check"
    # stopped at its 50th run: the best of the runs of the rounds completed before (a
    # round, a Jacobian's 2k = 8 runs at most, counts when it ends), judged on the
    # measured curve itself
    model = StoppingCurve(r["t"], r["disp"], stop_at=50)
    res = fit(model, r["t"], r["force"], pars, jobs=1)
    n = res.n_simulations
    assert res.status == "interrupted" and f"interrupted by SIGINT after {n} simulations" in res.message
    assert 49 - 8 <= n <= 49 == len(model.runs) < done.n_simulations, n
    ssr = [float(np.sum((f - r["force"]) ** 2)) for _, f in model.runs[:n]]
    best_params, best_f = model.runs[int(np.argmin(ssr))]
    assert res.params == best_params and np.array_equal(res.simulated, best_f)
    assert best_params != model.runs[n - 1][0]  # (the last run counted is not the best one)
    assert res.rmse_N == pytest.approx(math.sqrt(min(ssr) / r["t"].size))
    assert all(math.isnan(v) for v in res.std_errors.values())
    assert res.rmse_N > done.rmse_N  # not the converged fit: the best so far


# -- statistics -------------------------------------------------------------------------------
def test_model_selection_by_aic(recording):
    """Data with a relaxing hold: the model with the relaxation term has the lower AIC and BIC;
    data without it: the extra term does not buy a lower AIC by more than chance."""
    r = recording
    relaxing = NeedleCurve(r["t"], r["disp"], relax=True)
    plain = NeedleCurve(r["t"], r["disp"], relax=False)
    start = scene_with(contact__k=1.2, cutting__force=0.8, friction__K=1.2, hold__relax=0.5)
    f5 = fit(relaxing, r["t"], r["force"], parse_params(",".join(KEYS4) + ",hold.relax=0:1", start), jobs=1)
    f4 = fit(plain, r["t"], r["force"], parse_params(",".join(KEYS4), start), jobs=1)
    assert f5.aic < f4.aic - 10 and f5.bic < f4.bic - 10, (f5.aic, f4.aic)
    assert f4.lag1 > 0.3 > abs(f5.lag1)  # the missing term shows as correlated residuals
    e = f4.simulated - f4.measured
    assert f4.lag1 == pytest.approx(np.sum(e[1:] * e[:-1]) / np.sum(e * e), rel=1e-9)
    assert abs(f5.params["hold.relax"] - 0.4) < 3 * f5.std_errors["hold.relax"]
    # the same fits on data made without relaxation
    rng = np.random.default_rng(5)
    m0 = plain.simulate(TRUTH) + 0.02 * rng.standard_normal(r["t"].size)
    g5 = fit(relaxing, r["t"], m0, parse_params(",".join(KEYS4) + ",hold.relax=0:1", start), jobs=1)
    g4 = fit(plain, r["t"], m0, parse_params(",".join(KEYS4), start), jobs=1)
    assert g5.aic > g4.aic - 6, (g5.aic, g4.aic)
    # AIC and BIC as defined: -2 ln L + 2k and -2 ln L + k ln N, ln L Gaussian at SSR/N
    n, ssr = r["t"].size, f5.rmse_N ** 2 * r["t"].size
    m2lnl = n * np.log(2 * np.pi * ssr / n) + n
    assert f5.aic == pytest.approx(m2lnl + 10) and f5.bic == pytest.approx(m2lnl + 5 * np.log(n))


class LinearCurve:
    """F = a g1(t) + b g2(t): least squares and its errors in closed form."""

    resolution = {"model": "linear"}

    def __init__(self, t):
        self.X = np.column_stack([np.sin(t), t / t[-1]])

    def simulate(self, p):
        return self.X @ np.array([p["lin.a"], p["lin.b"]])


@pytest.mark.parametrize("bounds", ["lin.a=-10:10,lin.b=-10:10", "lin.a,lin.b"])
def test_std_errors_equal_the_linear_closed_form(bounds):
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0, 10, 400))
    model = LinearCurve(t)
    y = model.X @ [1.5, 0.8] + 0.1 * rng.standard_normal(t.size)
    pars = parse_params(bounds, {"lin": {"a": 1.0, "b": 1.0}})
    assert {p.scaling for p in pars} == ({"linear"} if "=" in bounds else {"log"})
    res = fit(model, t, y, pars, jobs=1, smoothing=())
    X = model.X
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    s2 = np.sum((y - X @ beta) ** 2) / (t.size - 2)
    cov = s2 * np.linalg.inv(X.T @ X)
    se = np.sqrt(np.diag(cov))
    # log scaling: forward differences of e^z are off by the step / 2 = 5e-4
    tol = 1e-6 if "=" in bounds else 2e-3
    np.testing.assert_allclose([res.params["lin.a"], res.params["lin.b"]], beta, rtol=1e-6)
    np.testing.assert_allclose([res.std_errors["lin.a"], res.std_errors["lin.b"]], se, rtol=tol)
    assert res.correlation[0, 1] == pytest.approx(cov[0, 1] / (se[0] * se[1]), rel=tol)


@pytest.mark.slow
def test_std_errors_match_a_monte_carlo_spread(recording):
    """60 noise realizations of the nonlinear model: the spread of the estimates is the
    reported standard error, within ±35 % (the 3-sigma sampling error of a 60-sample SD is
    27 %; with 200 realizations the spread of contact.k and puncture.force is 10 % above
    their linearized errors, the others within 6 %)."""
    r = recording
    model = NeedleCurve(r["t"], r["disp"])
    clean = model.simulate(TRUTH)
    rng = np.random.default_rng(7)
    pars = parse_params(",".join(KEYS4), scene_with(contact__k=1.05, friction__K=0.95))
    est, ses = [], []
    for _ in range(60):
        res = fit(model, r["t"], clean + 0.02 * rng.standard_normal(clean.size), pars, jobs=1,
                  smoothing=())
        est.append([res.params[k] for k in KEYS4])
        ses.append([res.std_errors[k] for k in KEYS4])
    sd = np.std(est, axis=0, ddof=1)
    se = np.mean(ses, axis=0)
    np.testing.assert_allclose(sd, se, rtol=0.35)


@pytest.mark.slow
def test_jobs_2_equals_jobs_1(recording):
    r = recording
    model = NeedleCurve(r["t"], r["disp"])
    pars = parse_params(",".join(KEYS4), scene_with(**STARTS[1]))
    one = fit(model, r["t"], r["force"], pars, jobs=1)
    with time_limit(120):
        two = fit(model, r["t"], r["force"], pars, jobs=2)
    assert two.params == one.params and two.std_errors == one.std_errors
    assert two.n_simulations == one.n_simulations and two.status == one.status == "converged"
    # the k = 4 runs of a Jacobian go 2 at a time: fewer rounds than runs
    assert one.optimizer["rounds"] == one.n_simulations
    assert two.optimizer["rounds"] < 0.8 * two.n_simulations


# -- failed runs, quick ---------------------------------------------------------------------------
def test_failed_runs_are_counted_and_avoided(recording):
    r = recording
    model = NeedleCurve(r["t"], r["disp"], fail_fraction=0.2)  # one run in 5 fails
    pars = parse_params(",".join(KEYS4), scene_with(**STARTS[2]))
    res = fit(model, r["t"], r["force"], pars, jobs=1)
    assert res.n_failed > 0.1 * res.n_simulations and res.failures[0].startswith("RuntimeError: ")
    assert res.status == "converged", (res.message, res.optimizer)
    for k in KEYS4:
        assert abs(res.params[k] / TRUTH[k] - 1) < 0.03, (k, res.params[k])
    # a start where the model fails: status failed, one line, one simulation
    model = NeedleCurve(r["t"], r["disp"], fail_above=205.0)
    bad = fit(model, r["t"], r["force"], parse_params("contact.k", scene_with(contact__k=1.1)), jobs=1)
    assert bad.status == "failed" and bad.n_simulations == 1 and "\n" not in bad.message
    assert "diverged" in bad.message


def test_quick_without_mapping_searches_coarse_and_finishes_with_one_fine_run(recording):
    r = recording
    fine = NeedleCurve(r["t"], r["disp"])
    coarse = CoarseCurve(r["t"], r["disp"])  # its solution differs from the fine one's
    pars = parse_params(",".join(KEYS4), scene_with(**STARTS[2]))
    q = fit(fine, r["t"], r["force"], pars, jobs=1, coarse=coarse, mapping=0)
    # the search is the coarse model's
    c = fit(coarse, r["t"], r["force"], pars, jobs=1)
    assert q.params == c.params
    assert q.n_simulations == c.n_simulations + 1    # plus one fine run
    np.testing.assert_array_equal(q.simulated, fine.simulate(q.params))
    assert {k: q.resolution[k] for k in ("search", "final", "quick")} == {
        "search": coarse.resolution, "final": fine.resolution, "quick": True}
    assert q.rmse_N != c.rmse_N


def quick_against_fine(r, coarse_model, first: dict, second: dict):
    """(the fine model, its own fit, the --quick fits with the options ``first`` and
    ``second``), the coarse model ``coarse_model``'s class."""
    fine = NeedleCurve(r["t"], r["disp"])
    coarse = coarse_model(r["t"], r["disp"])
    pars = parse_params(",".join(KEYS4), scene_with(**STARTS[2]))
    ref = fit(fine, r["t"], r["force"], pars, jobs=1)
    q0 = fit(fine, r["t"], r["force"], pars, jobs=1, coarse=coarse, **first)
    return fine, ref, q0, fit(fine, r["t"], r["force"], pars, jobs=1, coarse=coarse, **second)


def test_quick_maps_the_coarse_solution_to_the_fine_one(recording):
    # the coarse model's k acts 6 % high and its F_p 7 % low: its own solution is off by
    # that much; the space mapping lands on the fine model's own fit (a fit without the
    # coarse model) with a few fine runs
    from needle_curve import BiasedCurve
    fine, ref, q0, q = quick_against_fine(recording, BiasedCurve, {"mapping": 0}, {})
    assert abs(q0.params["contact.k"] / ref.params["contact.k"] - 1 / 1.06) < 0.01
    assert abs(q0.params["puncture.force"] / ref.params["puncture.force"] - 1 / 0.93) < 0.01
    for k in KEYS4:
        assert q.params[k] == pytest.approx(ref.params[k], rel=2e-3), k
    assert q.rmse_N == pytest.approx(ref.rmse_N, rel=1e-3)
    m = q.resolution["mapping"]
    assert 1 <= m["iterations"] <= 2 and m["fine_runs"] == m["iterations"] + 1
    assert m["history"][-1]["ssr"] < m["history"][0]["ssr"]
    np.testing.assert_array_equal(q.simulated, fine.simulate(q.params))


def test_quick_polish_gives_the_fine_models_point_and_errors(recording):
    # the coarse model draws the drop 6 times as wide: away from it the curves agree, at it
    # their Jacobians differ, so the search's Jacobian gives other errors and a mapped point
    # off the fine solution; the polish's Gauss-Newton steps with the fine Jacobian land on
    # the fine model's own fit (a fit without the coarse model), errors and all
    from needle_curve import WideDropCurve
    fine, ref, q0, q = quick_against_fine(recording, WideDropCurve, {}, {"polish": 3})
    assert ref.status == q0.status == q.status == "converged"
    # without the polish: F_p 4.5 standard errors off the fine solution, the errors 9-27 % off
    dev0 = max(abs(q0.params[k] - ref.params[k]) / ref.std_errors[k] for k in KEYS4)
    off0 = max(abs(q0.std_errors[k] / ref.std_errors[k] - 1) for k in KEYS4)
    assert dev0 > 3 and off0 > 0.2, (dev0, off0)
    for k in KEYS4:
        assert abs(q.params[k] - ref.params[k]) < 0.1 * ref.std_errors[k], (k, q.params[k], ref.params[k])
        assert q.std_errors[k] == pytest.approx(ref.std_errors[k], rel=0.01), k
    assert q.resolution["errors"] == "final" and q0.resolution["errors"] == "search"
    pol = q.resolution["polish"]
    assert pol["settled"] and 2 <= pol["jacobians"] <= 3 and not any("settled" in w for w in q.warnings)
    # its runs are counted: 2k a Jacobian, a trial point each step, 2k for the check
    assert pol["fine_runs"] >= 2 * len(KEYS4) * (pol["jacobians"] + 1)
    assert q.n_simulations - q0.n_simulations == pol["fine_runs"] - 2 * len(KEYS4)  # q0 checks the coarse
    assert set(q.jacobian_check) == set(KEYS4)
    np.testing.assert_array_equal(q.simulated, fine.simulate(q.params))


# -- curves -----------------------------------------------------------------------------------------
def test_box_average_is_the_window_mean_on_irregular_times():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 10, 300))
    f = np.sin(t)
    w = 0.7
    got = box_average(t, f, w)
    fine = np.linspace(t[0], t[-1], 400_001)
    lin = np.interp(fine, t, f)  # the piecewise-linear interpolant, densely
    for i in range(0, t.size, 7):
        a, b = max(t[i] - w, t[0]), min(t[i] + w, t[-1])
        sel = (fine >= a) & (fine <= b)
        assert got[i] == pytest.approx(lin[sel].mean(), abs=2e-4)
    np.testing.assert_array_equal(box_average(t, f, 0.0), f)


def test_puncture_detection_and_compare_on_the_truth(recording):
    r = recording
    model = NeedleCurve(r["t"], r["disp"])
    clean = model.simulate(TRUTH)
    # the tip reaches x_p = F_p / k = 5 mm at 1 s + (5 + 5) mm / (2 mm/s) = 6 s
    pk = detect_puncture(r["t"], clean, r["disp"])
    assert pk is not None and abs(pk.t - 6.0) < 0.02 and pk.force == pytest.approx(1.0, abs=0.01)
    pm = detect_puncture(r["t"], r["force"], r["disp"])
    assert pm is not None and abs(pm.t - 6.0) < 0.05
    # no puncture (a threshold so small that the tip enters at once): the retraction's reversal is not one
    assert detect_puncture(r["t"], model.simulate({"puncture.force": 1e-4}),
                           r["disp"]) is None
    m = compare_curves(r["t"], r["force"], clean, r["disp"])
    assert abs(m["nrmse"] - 0.02 / np.max(np.abs(r["force"]))) < 0.002 and m["r2"] > 0.99
    assert abs(m["puncture_time_error_s"]) < 0.05 and abs(m["peak_force_error_N"]) < 0.1
    late = compare_curves(r["t"], r["force"], model.simulate({"puncture.force": 1.2}), r["disp"])
    assert late["puncture_time_error_s"] == pytest.approx(0.5, abs=0.05)  # 1 mm at 2 mm/s


# -- files ------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_fit_and_compare_files_and_the_folder_guard(recording, tmp_path):
    r = recording
    model = NeedleCurve(r["t"], r["disp"])
    scene = scene_with(**STARTS[2])
    res = fit(model, r["t"], r["force"], parse_params(",".join(KEYS4), scene), jobs=1)
    out = tmp_path / "fit-trial"
    write_fit(out, res, r["t"], r["disp"], recording={"tare": r["tare"].as_dict()}, scene=scene)
    data = json.loads((out / "fit.json").read_text())
    for key in ("params", "start", "bounds", "rmse_N", "nrmse", "r2", "std_errors", "correlation",
                "aic", "bic", "n_simulations", "wall_s", "status", "resolution"):
        assert key in data, key
    assert data["params"] == pytest.approx(res.params) and data["status"] == "converged"
    assert data["recording"]["tare"]["offset_N"] == pytest.approx(r["tare"].offset)
    ts = np.loadtxt(out / "fit_timeseries.csv", delimiter=",", skiprows=1)
    assert (out / "fit_timeseries.csv").read_text().splitlines()[0] == \
        "t,depth,force_measured,force_simulated,residual"
    np.testing.assert_allclose(ts[:, 4], ts[:, 3] - ts[:, 2], atol=1e-9)
    np.testing.assert_allclose(ts[:, 3], res.simulated, rtol=1e-9, atol=1e-12)
    import tomllib
    fitted = tomllib.loads((out / "fitted.toml").read_text())
    assert fitted["contact"]["k"] == pytest.approx(res.params["contact.k"])
    assert fitted["contact"]["law"] == "linear"
    assert (out / "fit.png").stat().st_size > 20_000
    # never into a non-empty folder without overwrite; a file is never a folder
    with pytest.raises(ResultsError, match="earlier run.*--overwrite"):
        write_fit(out, res, r["t"], r["disp"])
    write_fit(out, res, r["t"], r["disp"], overwrite=True, figure=False)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ResultsError, match="not a directory"):
        write_fit(tmp_path / "afile", res, r["t"], r["disp"], overwrite=True)
    m = write_compare(tmp_path / "cmp", r["t"], r["disp"], r["force"], res.simulated,
                      info={"scene": "fitted.toml"})
    data = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    for key in ("rmse_N", "nrmse", "r2", "peak_force_error_N", "puncture_time_error_s"):
        assert data[key] == pytest.approx(m[key]), key
    assert data["scene"] == "fitted.toml" and (tmp_path / "cmp" / "compare.png").stat().st_size > 20_000


class FailingLinear(LinearCurve):
    """LinearCurve that fails above ``a_max`` in lin.a (as a simulator refuses a value), and
    remembers every lin.a it was asked for (in this process)."""

    def __init__(self, t, a_max):
        super().__init__(t)
        self.a_max = a_max
        self.asked = []

    def simulate(self, p):
        self.asked.append(p["lin.a"])
        if p["lin.a"] > self.a_max:
            raise ValueError(f"lin.a = {p['lin.a']} is out of range")
        return super().simulate(p)


def _linear_data():
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0, 10, 400))
    X = LinearCurve(t).X
    y = X @ [1.5, 0.8] + 0.1 * rng.standard_normal(t.size)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    s2 = np.sum((y - X @ beta) ** 2) / (t.size - 2)
    return t, y, beta, np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X)))


def test_a_failed_jacobian_step_is_taken_backwards():
    """The model fails just beyond the solution (closer than the difference step): the
    forward steps of lin.a fail, the backward ones give the errors of the closed form."""
    t, y, beta, se = _linear_data()
    model = FailingLinear(t, a_max=beta[0] * (1 + 5e-4))  # half the 1e-3 step
    res = fit(model, t, y, parse_params("lin.a=-10:10,lin.b=-10:10", {"lin": {"a": 1.0, "b": 1.0}}),
              jobs=1, smoothing=())
    assert res.n_failed > 0 and res.status == "converged" and res.rank == 2
    np.testing.assert_allclose([res.params["lin.a"], res.params["lin.b"]], beta, rtol=1e-6)
    np.testing.assert_allclose([res.std_errors["lin.a"], res.std_errors["lin.b"]], se, rtol=1e-6)


def test_no_run_outside_the_bounds():
    """The solution on the upper bound (the data's a is above it): the Jacobian steps go
    backwards, no run is asked for a value beyond the bound, the key is reported at its bound."""
    t, y, beta, se = _linear_data()
    model = FailingLinear(t, a_max=np.inf)
    res = fit(model, t, y, parse_params("lin.a=-10:1.2,lin.b=-10:10", {"lin": {"a": 1.0, "b": 1.0}}),
              jobs=1, smoothing=())
    assert res.params["lin.a"] == pytest.approx(1.2, abs=1e-9) and res.at_bounds == ["lin.a"]
    assert max(model.asked) <= 1.2 and res.n_failed == 0


# -- the commands' workflow -------------------------------------------------------------------------
COLUMNS = "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3"


def test_a_full_disk_at_the_end_keeps_the_values_in_the_one_line(tmp_path, monkeypatch):
    import needle_dolfinx.calibration.workflow as wf
    path = tmp_path / "trial1.csv"
    write_recording(path, np.random.default_rng(21), noise=0.02, offset=-0.3)

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(wf, "write_fit_files", full)
    monkeypatch.setattr(wf, "write_running_fit", full)  # the running fit.json too: the fit goes on
    with pytest.raises(ResultsError) as e:
        fit_recording(path, COLUMNS, scene_with(**STARTS[0]), "contact.k,friction.K", needle_curve.factory,
                      out=tmp_path / "fit", jobs=1)
    line = str(e.value)
    assert "\n" not in line and "No space left on device" in line and "converged" in line, line
    k = float(line.split("contact.k = ")[1].split(",")[0])
    assert abs(k / TRUTH["contact.k"] - 1) < 0.03, line


@pytest.mark.slow
def test_fit_recording_end_to_end(tmp_path):
    path = tmp_path / "trial1.csv"
    write_recording(path, np.random.default_rng(21), noise=0.02, offset=-0.3)
    scene = scene_with(**STARTS[0])
    res, folder = fit_recording(path, COLUMNS, scene, ",".join(KEYS4), needle_curve.factory,
                                out=tmp_path / "fit-trial1", jobs=1, quick=True)
    assert res.status == "converged"
    for k in KEYS4:
        # the quick search is the 1 %-high coarse model's: within 3 % all the same
        assert abs(res.params[k] / TRUTH[k] - 1) < 0.03, (k, res.params[k])
    data = json.loads((folder / "fit.json").read_text())
    assert data["resolution"]["quick"] is True and "coarse" in data["resolution"]["search"]["model"]
    assert data["recording"]["file"] == "trial1.csv" and data["recording"]["n_samples"] == res.n_samples
    assert data["recording"]["tare"]["offset_N"] == pytest.approx(-0.3, abs=5e-3)
    assert "tared" in data["recording"]["tare"]["message"]
    for name in ("fit.json", "fit_timeseries.csv", "fit.png", "fitted.toml"):
        assert (folder / name).is_file(), name
    # the fitted scene, compared on a second trial it was not fitted to: the noise level
    second = tmp_path / "trial2.csv"
    write_recording(second, np.random.default_rng(22), noise=0.02, offset=0.1)
    import tomllib
    fitted = tomllib.loads((folder / "fitted.toml").read_text())
    m, cfolder = compare_recording(fitted, second, COLUMNS, needle_curve.factory,
                                   out=tmp_path / "cmp")
    assert abs(m["rmse_N"] - 0.02) < 0.002 and m["r2"] > 0.99, m
    assert abs(m["puncture_time_error_s"]) < 0.05
    assert json.loads((cfolder / "compare.json").read_text())["nrmse"] == pytest.approx(m["nrmse"])


def forbidden(*args, **kwargs):
    raise AssertionError("a forward model was built before the inputs were checked")


@pytest.mark.parametrize("case, exc, words", [
    ("params", ParamsError, ["contact.x", "unknown key"]),
    ("bounds", ParamsError, ["contact.k", "outside its bounds"]),
    ("column", RecordingError, ["column 'fx'", "not in the header"]),
    ("spec", SpecError, ["scale 'mm'"]),
    ("nan", RecordingError, ["line 10", "NaN"]),
    ("time", RecordingError, ["line 12", "strictly increasing"]),
    ("out", ResultsError, ["not a results folder", "even with --overwrite"]),
])
def test_bad_inputs_refused_before_any_simulation(tmp_path, case, exc, words):
    path = tmp_path / "rec.csv"
    write_recording(path, np.random.default_rng(1))
    lines = path.read_text().splitlines()
    if case == "nan":
        lines[9] = "8,80000.0,0.0,nan"
    if case == "time":
        lines[11] = lines[11].split(",")[0] + ",1.0," + ",".join(lines[11].split(",")[2:])
    path.write_text("\n".join(lines) + "\n")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    params = {"params": "contact.x", "bounds": "contact.k=300:400"}.get(case, "contact.k")
    columns = {"column": "t=time*1e-6,depth=pz*1e-3,force=fx",
               "spec": "t=time*1e-6,depth=pz*mm,force=fz"}.get(case, COLUMNS)
    out = tmp_path / ("full" if case == "out" else "new")
    with pytest.raises(exc) as e:
        fit_recording(path, columns, SCENE, params, forbidden, out=out, jobs=1)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    assert not (tmp_path / "new").exists() and (tmp_path / "full" / "keep.txt").read_text() == "mine"


def test_sandwich_covariance_of_a_fit_on_smoothed_curves():
    # a straight line fitted on box-averaged curves (white noise on the samples): the spread
    # of 2000 refits is the sandwich's, while s² (J_Aᵀ J_A)⁻¹ alone takes the smoothed
    # residuals for independent ones
    from needle_dolfinx.calibration.fit import box_matrix
    from needle_dolfinx.calibration.statistics import covariance
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0.0, 3.0, 400))
    A = box_matrix(t, 5 * 3.0 / 400)
    # an offset, a slope and a drop lasting about one sample (the puncture's)
    J = np.column_stack([np.ones_like(t), t, np.clip((t - 1.5) / 0.008, 0.0, 1.0)])
    JA = A @ J
    sigma = 0.1
    est = np.array([np.linalg.lstsq(JA, A @ (sigma * rng.standard_normal(t.size)), rcond=None)[0]
                    for _ in range(2000)])
    spread = est.std(axis=0)
    ssr = sigma ** 2 * (t.size - 3)
    _, se, _, _ = covariance(JA, np.ones(3), ssr, smoother=A)
    _, naive, _, _ = covariance(JA, np.ones(3), ssr)
    np.testing.assert_allclose(se, spread, rtol=0.06)
    assert np.all(naive < 0.93 * spread), (naive, spread)  # measured: 0.88 of the spread


def test_the_tare_error_in_the_standard_errors():
    # a curve that is 0 for 60 samples (the needle in air), then a slope and a decaying
    # term; every replicate is tared by the mean of its first 150 samples, then fitted by
    # linear least squares: the spread of 4000 refits is the one with the tare's variance,
    # s² (JᵀJ)⁻¹ alone leaves out the error the tare shares among all samples
    from needle_dolfinx.calibration.statistics import covariance
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 4.0, 500))
    n0 = 60
    on = np.arange(t.size) >= n0
    s = np.where(on, t - t[n0], 0.0)
    J = np.column_stack([s, np.where(on, 1.0 - np.exp(-s / 0.7), 0.0)])
    sigma = 0.05
    est = []
    for _ in range(4000):
        y = sigma * rng.standard_normal(t.size)
        est.append(np.linalg.lstsq(J, y - y[:n0].mean(), rcond=None)[0])
    spread = np.std(est, axis=0)
    ssr = sigma ** 2 * (t.size - 2)
    _, se, _, _ = covariance(J, np.ones(2), ssr, offset_samples=n0)
    _, plain, _, _ = covariance(J, np.ones(2), ssr)
    np.testing.assert_allclose(se, spread, rtol=0.05)
    # the amplitude of the decaying term, which an offset resembles most: measured 0.65
    assert plain[1] < 0.75 * spread[1], (plain, spread)


def test_the_jacobian_check_names_a_parameter_the_model_is_rough_in(recording):
    # smooth model: every column the same at steps 1e-3 and 2e-3 (O(h²) apart); a ripple in
    # contact.k at the step's scale: that column alone differs, with one line saying so
    from needle_curve import RoughCurve
    r = recording
    pars = parse_params(",".join(KEYS4), scene_with())
    smooth = fit(NeedleCurve(r["t"], r["disp"]), r["t"], r["force"], pars, jobs=1, smoothing=())
    assert max(smooth.jacobian_check.values()) < 0.05, smooth.jacobian_check
    assert not any("Jacobian column" in w for w in smooth.warnings), smooth.warnings
    rough = fit(RoughCurve(r["t"], r["disp"]), r["t"], r["force"], pars, jobs=1, smoothing=(), max_nfev=5)
    assert rough.jacobian_check["contact.k"] > 0.2, rough.jacobian_check
    assert all(rough.jacobian_check[k] < 0.05 for k in KEYS4 if k != "contact.k"), rough.jacobian_check
    lines = [w for w in rough.warnings if "Jacobian column" in w]
    assert len(lines) == 1 and lines[0].startswith("contact.k:") and "\n" not in lines[0], rough.warnings
    data = rough.as_dict()
    assert data["warnings"] == rough.warnings and set(data["jacobian_check"]) == set(KEYS4)


class SleepingLinear(LinearCurve):
    """The linear model, each run taking at least ``pause`` s."""

    def __init__(self, t, pause):
        super().__init__(t)
        self.pause = pause

    def simulate(self, p):
        import time
        time.sleep(self.pause)
        return super().simulate(p)


@pytest.mark.slow
def test_timing_counts_every_run_and_its_wall_time():
    t, y = _linear_data()[:2]
    pause = 0.02
    res = fit(SleepingLinear(t, pause), t, y, parse_params("lin.a,lin.b", {"lin": {"a": 1.0, "b": 1.0}}),
              jobs=1, smoothing=())
    tm = res.as_dict()["timing"]
    assert tm["pool"] == {"kind": "serial", "size": 1}
    assert tm["n_runs"] == res.n_simulations > 5
    assert pause <= tm["run_wall_s"]["median"] <= tm["run_wall_s"]["max"]
    assert tm["runs_per_minute"] == pytest.approx(60 * res.n_simulations / res.wall_s)
    assert tm["runs_per_minute"] <= 60 / pause  # no more runs a minute than the pause allows

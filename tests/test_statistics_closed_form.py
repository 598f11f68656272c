"""Every statistic of fit.json and compare.json against its closed form on a linear model.

F = a g_1 + b g_2 (g_1 the displacement, g_2 1 + a slow sine; no intercept) fitted to a
recording with noise and a mean far from zero, so that the centred R² (0.80) and the
uncentred one (0.99) differ. Written out here with numpy: the least squares β = (XᵀX)⁻¹Xᵀy,
SSR, RMSE = sqrt(SSR/N), NRMSE = RMSE / max|y|, R² = 1 - SSR / Σ(y - ȳ)², the residuals'
lag-1 autocorrelation, -2 ln L = N ln(2π SSR/N) + N, AIC = -2 ln L + 2k,
BIC = -2 ln L + k ln N, Cov = SSR/(N - k) (XᵀX)⁻¹ (plus s² g gᵀ / n for a tare of n
samples, g = (XᵀX)⁻¹ Xᵀ 1), the standard errors and the correlation. Checked through
calibration's public functions (goodness, information_criteria, covariance,
compare_curves) and through fit_recording / compare_recording writing fit.json and
compare.json.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from needle_dolfinx.calibration import (compare_curves, compare_recording, covariance, fit_recording,
                                        goodness, information_criteria)

TRUE = (1.5e2, 0.8)  # a (N/m), b (N)


def _design(t, disp):
    return np.column_stack([disp, 1.0 + 0.3 * np.sin(2 * np.pi * t / t[-1] * 1.5)])


def _data(n=300, seed=4):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 6.0, n))
    t[0] = 0.0
    disp = 2e-3 * t  # 2 mm/s from the first row
    y = _design(t, disp) @ TRUE + 0.22 * rng.standard_normal(n)
    return t, disp, y


def _closed_form(X, y, simulated=None, tare_n=0):
    """Every statistic, written out with numpy linear algebra."""
    n, k = X.shape
    XtX = X.T @ X
    beta = np.linalg.solve(XtX, X.T @ y)
    sim = X @ beta if simulated is None else simulated
    r = sim - y
    ssr = float(r @ r)
    rmse = math.sqrt(ssr / n)
    m2lnl = n * math.log(2 * math.pi * ssr / n) + n
    s2 = ssr / (n - k)
    cov = s2 * np.linalg.inv(XtX)
    if tare_n:
        g = np.linalg.solve(XtX, X.T @ np.ones(n))
        cov = cov + s2 * np.outer(g, g) / tare_n
    se = np.sqrt(np.diag(cov))
    return {"beta": beta, "ssr": ssr, "rmse": rmse, "nrmse": rmse / np.abs(y).max(),
            "r2": 1 - ssr / float(((y - y.mean()) ** 2).sum()), "r2_uncentred": 1 - ssr / float(y @ y),
            "lag1": float(r[1:] @ r[:-1] / ssr), "aic": m2lnl + 2 * k, "bic": m2lnl + k * math.log(n),
            "se": se, "corr": cov[0, 1] / (se[0] * se[1]), "cov": cov}


def test_the_case_tells_centred_from_uncentred_r2():
    t, disp, y = _data()
    ref = _closed_form(_design(t, disp), y)
    assert ref["r2"] < 0.9 and ref["r2_uncentred"] > 0.97, (ref["r2"], ref["r2_uncentred"])
    assert abs(ref["corr"]) > 0.1  # the correlation is not trivially zero


def test_goodness_and_information_criteria():
    t, disp, y = _data()
    X = _design(t, disp)
    ref = _closed_form(X, y)
    sim = X @ ref["beta"]
    g = goodness(y, sim)
    assert g["ssr"] == pytest.approx(ref["ssr"], rel=1e-12)
    assert g["rmse_N"] == pytest.approx(ref["rmse"], rel=1e-12)
    assert g["nrmse"] == pytest.approx(ref["nrmse"], rel=1e-12)
    assert g["r2"] == pytest.approx(ref["r2"], rel=1e-12)
    assert g["lag1"] == pytest.approx(ref["lag1"], rel=1e-10)
    aic, bic = information_criteria(ref["ssr"], len(y), 2)
    assert aic == pytest.approx(ref["aic"], rel=1e-12) and bic == pytest.approx(ref["bic"], rel=1e-12)


@pytest.mark.parametrize("tare_n", [0, 25])
def test_covariance_standard_errors_and_correlation(tare_n):
    """J = ∂r/∂z = X diag(dp/dz) for p = p(z): mapped back by dp/dz the covariance is
    SSR/(N-k) (XᵀX)⁻¹ (+ the tare's s² g gᵀ / n)."""
    t, disp, y = _data()
    X = _design(t, disp)
    ref = _closed_form(X, y, tare_n=tare_n)
    dpdz = np.array([3.0, 0.5])  # a scaling of each parameter
    cov, se, corr, rank = covariance(X * dpdz, dpdz, ref["ssr"], offset_samples=tare_n)
    assert rank == 2
    np.testing.assert_allclose(cov, ref["cov"], rtol=1e-10)
    np.testing.assert_allclose(se, ref["se"], rtol=1e-10)
    assert corr[0, 1] == pytest.approx(ref["corr"], rel=1e-10) and corr[0, 0] == pytest.approx(1.0)


def test_compare_curves_statistics():
    t, disp, y = _data()
    X = _design(t, disp)
    sim = X @ np.array([1.4e2, 0.9])  # not the best fit: a compare of another trial
    ref = _closed_form(X, y, simulated=sim)
    m = compare_curves(t, y, sim, disp)
    assert m["rmse_N"] == pytest.approx(ref["rmse"], rel=1e-12)
    assert m["nrmse"] == pytest.approx(ref["nrmse"], rel=1e-12)
    assert m["r2"] == pytest.approx(ref["r2"], rel=1e-12) and m["n_samples"] == len(t)
    assert m["peak_force_simulated_N"] == pytest.approx(sim.max())
    assert m["peak_force_measured_N"] == pytest.approx(y.max())
    assert m["peak_force_error_N"] == pytest.approx(sim.max() - y.max(), rel=1e-12)


class LinearModel:
    """The forward model a g_1 + b g_2 of the recording's own times and displacement."""

    resolution = {"model": "linear in (a, b)"}

    def __init__(self, scene, times, displacement):
        self.X = _design(np.asarray(times), np.asarray(displacement))
        self.fixed = {"lin.a": scene["lin"]["a"], "lin.b": scene["lin"]["b"]}

    def simulate(self, params):
        p = dict(self.fixed, **params)
        return self.X @ np.array([p["lin.a"], p["lin.b"]])


def linear_factory(scene, times, displacement, *, coarse=False):
    return LinearModel(scene, times, displacement)


def _write(path, t, disp, y):
    with open(path, "w") as fh:
        fh.write("time,pz,fz\n")
        for row in zip(t, disp, y):
            fh.write(",".join(repr(float(v)) for v in row) + "\n")


def test_fit_json_and_compare_json_against_the_closed_form(tmp_path):
    t, disp, y = _data()
    X = _design(t, disp)
    ref = _closed_form(X, y)
    _write(tmp_path / "trial.csv", t, disp, y)
    scene = {"lin": {"a": 1.0e2, "b": 0.5}}
    res, folder = fit_recording(tmp_path / "trial.csv", "t=time,depth=pz,force=fz", scene,
                                "lin.a=0:1e3,lin.b=-1:1", linear_factory, out=tmp_path / "fit", jobs=1,
                                tare_mode="none", figure=False, check_jacobian=False)
    data = json.loads((folder / "fit.json").read_text())
    assert data["status"] == "converged" and data["n_samples"] == len(t) and data["n_parameters"] == 2
    np.testing.assert_allclose([data["params"]["lin.a"], data["params"]["lin.b"]], ref["beta"], rtol=1e-7)
    for key, name in (("rmse_N", "rmse"), ("nrmse", "nrmse"), ("r2", "r2"), ("aic", "aic"), ("bic", "bic")):
        assert data[key] == pytest.approx(ref[name], rel=1e-7), key
    assert data["residual_lag1_autocorrelation"] == pytest.approx(ref["lag1"], rel=1e-5)
    np.testing.assert_allclose([data["std_errors"]["lin.a"], data["std_errors"]["lin.b"]], ref["se"], rtol=1e-6)
    corr = np.array(data["correlation"]["matrix"])
    assert data["correlation"]["keys"] == ["lin.a", "lin.b"]
    assert corr[0, 1] == pytest.approx(ref["corr"], rel=1e-6) and corr[1, 0] == pytest.approx(ref["corr"], rel=1e-6)
    # compare on the same trial at other values of the keys
    other = {"lin": {"a": 1.4e2, "b": 0.9}}
    m, cfolder = compare_recording(other, tmp_path / "trial.csv", "t=time,depth=pz,force=fz", linear_factory,
                                   out=tmp_path / "cmp", tare_mode="none", figure=False)
    cmp_ref = _closed_form(X, y, simulated=X @ np.array([1.4e2, 0.9]))
    data = json.loads((cfolder / "compare.json").read_text())
    for key, name in (("rmse_N", "rmse"), ("nrmse", "nrmse"), ("r2", "r2")):
        assert data[key] == pytest.approx(cmp_ref[name], rel=1e-10), key

"""Goodness of fit, parameter uncertainties, information criteria and curve features.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration.statistics`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["goodness", "information_criteria", "covariance", "Puncture", "detect_puncture",
           "compare_curves"]


def goodness(measured: np.ndarray, simulated: np.ndarray) -> dict:
    """RMSE (N), NRMSE and R² of a simulated force against a measured one.

    Args:
        measured: the measured force at the sample times, N.
        simulated: the simulated force at the same times, N.

    Returns:
        ``{"rmse_N", "nrmse", "r2", "ssr", "lag1"}``; ``lag1`` is the residuals' lag-1
        autocorrelation: near 0 for white noise, near 1 when the residual is a misfit of
        the model or correlated noise, for which the standard errors are too small.
    """
    m = np.asarray(measured, float)
    r = np.asarray(simulated, float) - m
    ssr = float(r @ r)
    rmse = math.sqrt(ssr / m.size)
    peak = float(np.max(np.abs(m)))
    sst = float(((m - m.mean()) ** 2).sum())
    return {"rmse_N": rmse, "nrmse": rmse / peak if peak > 0 else math.inf,
            "r2": 1.0 - ssr / sst if sst > 0 else math.nan, "ssr": ssr,
            "lag1": float(r[1:] @ r[:-1] / ssr) if ssr > 0 else 0.0}


def information_criteria(ssr: float, n: int, k: int) -> tuple[float, float]:
    """(AIC, BIC) of a least-squares fit under Gaussian noise of unknown variance.

    Args:
        ssr: the sum of squared residuals, N².
        n: the number of samples.
        k: the number of fitted parameters.
    """
    m2lnl = n * math.log(2.0 * math.pi * max(ssr, 1e-300) / n) + n
    return m2lnl + 2.0 * k, m2lnl + k * math.log(n)


def covariance(jac_z: np.ndarray, dp_dz: np.ndarray, ssr: float, rcond: float = 1e-10,
               smoother=None, offset_samples: int = 0):
    """Covariance, standard errors and correlation of the estimates from the Jacobian.

    Args:
        jac_z: ∂r/∂z at the solution, shape (N, k), z the scaled variables.
        dp_dz: dp/dz of each parameter at the solution, shape (k,).
        ssr: the sum of squared residuals at the solution.
        rcond: singular values of J below ``rcond`` × the largest count as zero: the
            parameter combinations they span are not identifiable from the data and get
            infinite standard errors.
        smoother: the matrix A (N x N, dense or sparse) of a fit on smoothed curves, with
            ``jac_z`` = A ∂r/∂z and ``ssr`` the unsmoothed residual's: the sandwich
            covariance; None: a fit on the curves themselves.
        offset_samples: the measured force was tared by the mean of this many of its own
            samples (0: not tared, or the offset is known). That mean has the variance
            s² / n, and its error shifts every sample alike: the estimates move by
            g δ, g = (JᵀJ)⁻¹ Jᵀ 1, so s² g gᵀ / n is added to their covariance (a smoothed
            curve keeps a constant, so the same g serves a smoothed fit).

    Returns:
        (cov, std_errors, correlation, rank): the covariance in the physical units, its
        square-rooted diagonal, the correlation matrix (NaN where an error is infinite),
        the numerical rank of J.
    """
    J = np.asarray(jac_z, float)
    n, k = J.shape
    s2 = ssr / max(n - k, 1)
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    keep = sv > rcond * (sv[0] if sv.size and sv[0] > 0 else 1.0)
    rank = int(keep.sum())
    inv = np.where(keep, 1.0 / np.where(keep, sv, 1.0) ** 2, 0.0)
    cov_z = (vt.T * inv) @ vt * s2
    if smoother is not None:
        AtJ = np.asarray(smoother.T @ J)
        cov_z = cov_z @ (AtJ.T @ AtJ) @ cov_z / s2
    if offset_samples > 0:
        g = (vt.T * inv) @ vt @ (J.T @ np.ones(n))
        cov_z = cov_z + np.outer(g, g) * s2 / offset_samples
    if rank < k:
        # a direction with no information: every parameter it touches is undetermined
        null = vt[~keep]
        touched = np.any(np.abs(null) > 1e-8, axis=0)
        cov_z[touched, :] = np.inf
        cov_z[:, touched] = np.inf
    d = np.asarray(dp_dz, float)
    with np.errstate(invalid="ignore"):
        cov = cov_z * np.outer(d, d)
        se = np.sqrt(np.abs(np.diag(cov)))
        corr = cov / np.outer(se, se)
    corr[~np.isfinite(corr)] = np.nan
    return cov, se, corr, rank


@dataclass(frozen=True)
class Puncture:
    """The puncture found on a force curve.

    Attributes:
        index: the sample of the peak before the drop.
        t: its time, s.
        force: the peak force, N.
        drop: how far the force falls within the window after it, N.
    """

    index: int
    t: float
    force: float
    drop: float


def _noise(f: np.ndarray) -> float:
    d = np.diff(f)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0)) if d.size > 2 else 0.0


def detect_puncture(t: np.ndarray, force: np.ndarray, depth: np.ndarray | None = None, *,
                    window: float = 0.1, drop: float = 0.2, k: float = 5.0) -> Puncture | None:
    """The puncture: the first sharp drop of the force after a peak, while inserting.

    A sample i is the puncture when it is the largest force within ``window`` seconds on
    either side, the force is positive there and falls within the ``window`` after it by at
    least ``drop`` × the peak and ``k`` × the noise level, and (with ``depth``) the needle
    is still advancing over that window: the drop at the start of a retraction, where the
    friction reverses, is not a puncture. The noise level is estimated from the curve.

    Args:
        t: sample times, s (any spacing).
        force: the force, N (positive resisting insertion).
        depth: the needle's displacement, m, or None.
        window: the time scale of a drop, s.
        drop: the smallest drop, as a fraction of the peak force.
        k: the smallest drop in noise levels.

    Returns:
        The :class:`Puncture`, or None when the curve has none.
    """
    t = np.asarray(t, float)
    f = np.asarray(force, float)
    sigma = _noise(f)
    lo = np.searchsorted(t, t - window, side="left")
    hi = np.searchsorted(t, t + window, side="right")
    for i in range(f.size - 1):
        fi = f[i]
        if fi <= k * sigma or hi[i] <= i + 1:
            continue
        if fi < f[lo[i]:hi[i]].max():
            continue
        fall = fi - f[i + 1:hi[i]].min()
        if fall < max(drop * fi, k * sigma):
            continue
        if depth is not None and not depth[hi[i] - 1] > depth[i]:
            continue
        return Puncture(i, float(t[i]), float(fi), float(fall))
    return None


def compare_curves(t: np.ndarray, measured: np.ndarray, simulated: np.ndarray,
                   depth: np.ndarray | None = None) -> dict:
    """Metrics of a simulated force curve against a measured one at the same sample times.

    Args:
        t: sample times, s.
        measured: the measured (tared) force, N.
        simulated: the simulated force, N.
        depth: the needle's displacement, m (helps tell a puncture from a retraction).

    Returns:
        ``rmse_N``, ``nrmse``, ``r2``; ``peak_force_measured_N``, ``peak_force_simulated_N``,
        ``peak_force_error_N`` (simulated - measured) and ``peak_force_error_rel``;
        ``puncture_time_measured_s``, ``puncture_time_simulated_s`` and
        ``puncture_time_error_s`` (simulated - measured; None where a curve has no puncture).
    """
    g = goodness(measured, simulated)
    pm, ps = float(np.max(measured)), float(np.max(simulated))
    a = detect_puncture(t, measured, depth)
    b = detect_puncture(t, simulated, depth)
    return {"rmse_N": g["rmse_N"], "nrmse": g["nrmse"], "r2": g["r2"], "n_samples": int(len(t)),
            "peak_force_measured_N": pm, "peak_force_simulated_N": ps,
            "peak_force_error_N": ps - pm, "peak_force_error_rel": (ps - pm) / pm if pm else None,
            "puncture_time_measured_s": a.t if a else None,
            "puncture_time_simulated_s": b.t if b else None,
            "puncture_time_error_s": (b.t - a.t) if (a and b) else None}

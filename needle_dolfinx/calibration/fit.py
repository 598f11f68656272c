"""Bounded nonlinear least squares of a forward model on a measured force curve.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration.fit`.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from needle_dolfinx.calibration.forward import ForwardModel, ForwardRuns, WorkersLost
from needle_dolfinx.calibration.pools import Pool
from needle_dolfinx.calibration.parameters import FitParameter
from needle_dolfinx.calibration.sampling import window_means
from needle_dolfinx.calibration.statistics import covariance, goodness, information_criteria

__all__ = ["FitOptions", "FitResult", "fit", "box_average", "box_matrix", "SMOOTHING", "FINAL_WIDTH",
           "SMOOTHED_TOL"]

#: ftol and xtol of the smoothed continuation stages: they need only place the puncture for
#: the last stage (docs/design.md, "A 7-key fit in minutes").
SMOOTHED_TOL = 1e-4


@dataclass(kw_only=True)
class FitResult:
    """The outcome of a fit; :meth:`as_dict` is fit.json's content.

    Attributes:
        parameters: the fitted parameters (key, start, bounds, scaling).
        params: fitted values, key -> SI value.
        start: the starts, key -> value.
        bounds: key -> [lower, upper] (None: unbounded).
        std_errors: key -> standard error (inf: not identifiable from the data).
        correlation: the correlation matrix, rows and columns in ``parameters`` order.
        rmse_N, nrmse, r2: goodness of the final model's fit.
        aic, bic: information criteria (k = number of fitted parameters).
        n_samples: the number of samples fitted.
        n_simulations: every forward run, failed ones and both stages' included.
        n_failed: the forward runs that failed.
        wall_s: wall time of the fit, s.
        status: ``converged``, ``max_iterations``, ``failed`` or ``interrupted`` (stopped:
            the best point so far, no errors).
        message: one line on how it ended.
        resolution: the models' resolutions: ``search`` (the one the optimizer used) and
            ``final`` (the one the reported fit and residuals come from).
        at_bounds: keys whose fitted value lies on a bound (their errors are unreliable).
        rank: the numerical rank of the Jacobian (< number of parameters: some are not
            identifiable).
        lag1: the residuals' lag-1 autocorrelation (near 0: white, the errors hold; near 1:
            a systematic misfit or correlated noise, the errors are too small).
        simulated: the final model's force at the sample times, N.
        measured: the measured force fitted, N.
        optimizer: nfev, njev, cost, optimality of least_squares.
        jacobian_check: key -> the relative change of its Jacobian column between the
            difference step and :data:`CHECK_FACTOR` times it (:func:`fit`'s
            ``check_jacobian``); small for a model smooth at that scale.
        warnings: one line each: what makes the result less trustworthy (a rough model,
            a parameter on a bound, a rank-deficient Jacobian).
        timing: the pool (kind, size), the runs' wall time (median, max) and the runs
            a minute (:meth:`~needle_dolfinx.calibration.pools.Pool.info`).
        untouched: key -> why the fit could not move it: it never left its start, its
            Jacobian column is zero, or its event never happened in the model (the
            model's ``inactive``); each also a warning.
        restart: the restart of the untouched keys from starts where they act
            (:func:`fit`): the starts, the first fit's RMSE and which fit is kept; empty
            when there was none.
    """

    parameters: list[FitParameter]
    params: dict
    start: dict
    bounds: dict
    std_errors: dict
    correlation: np.ndarray
    rmse_N: float
    nrmse: float
    r2: float
    aic: float
    bic: float
    n_samples: int
    n_simulations: int
    n_failed: int
    wall_s: float
    status: str
    message: str
    resolution: dict
    at_bounds: list
    rank: int
    lag1: float
    simulated: np.ndarray = field(repr=False)
    measured: np.ndarray = field(repr=False)
    optimizer: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    jacobian_check: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    untouched: dict = field(default_factory=dict)
    restart: dict = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        """The fitted keys, in order."""
        return [p.key for p in self.parameters]

    def as_dict(self) -> dict:
        """The result as a JSON-ready dict (no arrays but the correlation)."""
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        return {
            "status": self.status, "message": self.message,
            "params": {k: float(v) for k, v in self.params.items()},
            "start": {k: float(v) for k, v in self.start.items()},
            "bounds": self.bounds,
            "scaling": {p.key: p.scaling for p in self.parameters},
            "std_errors": {k: num(v) for k, v in self.std_errors.items()},
            "correlation": {"keys": self.keys,
                            "matrix": [[num(x) for x in row] for row in self.correlation]},
            "rmse_N": self.rmse_N, "nrmse": self.nrmse, "r2": num(self.r2),
            "aic": self.aic, "bic": self.bic,
            "n_parameters": len(self.parameters), "n_samples": self.n_samples,
            "n_simulations": self.n_simulations, "n_failed": self.n_failed,
            "wall_s": self.wall_s, "resolution": self.resolution,
            "at_bounds": self.at_bounds, "jacobian_rank": self.rank,
            "residual_lag1_autocorrelation": num(self.lag1),
            "optimizer": self.optimizer, "failures": self.failures,
            "jacobian_check": {k: num(v) for k, v in self.jacobian_check.items()},
            "warnings": self.warnings, "timing": self.timing, "untouched": self.untouched,
            "restart": self.restart,
        }


def box_average(t: np.ndarray, f: np.ndarray, width: float) -> np.ndarray:
    """The mean of a piecewise-linear f over [t_i - width, t_i + width] (clipped to the record).

    Exact for the linear interpolant on any sample spacing (a cumulative trapezoid integral);
    ``width`` <= 0 returns f. Linear in f, so it commutes with the finite differences.
    ``f`` may be (N,) or (N, m): the columns are averaged alike.
    """
    if width <= 0:
        return f
    t = np.asarray(t, float)
    return window_means(t, f, np.clip(t - width, t[0], t[-1]), np.clip(t + width, t[0], t[-1]))


def box_matrix(t: np.ndarray, width: float, chunk: int = 256):
    """The sparse matrix A of :func:`box_average`: ``A @ f == box_average(t, f, width)``.

    Args:
        t: the sample times, s.
        width: the half-width, s (> 0).
        chunk: columns averaged at once.

    Returns:
        A ``scipy.sparse.csr_matrix`` of shape (N, N), banded (a row spans the samples
        within ``width`` and one beyond on either side).
    """
    from scipy import sparse
    n = t.size
    blocks = []
    for j0 in range(0, n, chunk):
        eye = np.zeros((n, min(chunk, n - j0)))
        eye[np.arange(j0, j0 + eye.shape[1]), np.arange(eye.shape[1])] = 1.0
        blocks.append(sparse.csc_matrix(box_average(t, eye, width)))
    return sparse.hstack(blocks).tocsr()


@dataclass(frozen=True)
class FitOptions:
    """How :func:`fit` searches (every option of the fit, on one object).

    Attributes:
        jobs: processes for the forward runs (None: the core count; 1: this process).
        smoothing: half-widths (s) of the continuation stages: the curves' box averages
            over ±width are fitted first, each stage starting from the last, then the
            curves themselves. A sharp event (the puncture) at a wrong time gives the plain
            residual no slope towards the right time; averaged over a wider window it does.
            None: :data:`SMOOTHING` × the duration; ``()``: no continuation.
        final_width: the last stage's half-width, s: 0 (default): the curves sample by
            sample; None: :data:`FINAL_WIDTH` × the median sample spacing.
        diff_step: the forward-difference step in the scaled variables (for a log-scaled
            parameter, a relative change of that size). It must exceed the model's own
            noise (solver tolerances, events quantized to time steps) by far.
        central: central differences (2 runs per parameter) where both steps stay within
            the bounds; forward elsewhere (docs/design.md, "Calibration").
        central_smoothed: central differences in the smoothed continuation stages too
            (False: forward ones there, k runs a Jacobian instead of 2k; the last stage,
            whose Jacobian gives the errors, keeps ``central``).
        smoothed_tol: ftol and xtol of the smoothed stages (they place the puncture for
            the last stage, which has ``ftol``, ``xtol``). None: ``ftol``, ``xtol``.
        max_nfev: the most residual evaluations of each stage (the Jacobians' runs aside);
            reaching it in the last stage gives status ``max_iterations``.
        ftol, xtol, gtol: least_squares' tolerances.
        context: the multiprocessing start method of the pool.
        tare_samples: the measured force was tared by the mean of this many of its samples
            (0: not tared): the tare's own error is propagated into the standard errors.
        mapping: ``--quick``'s space-mapping iterations (0: the search's solution, one run
            of the fine model there).
        mapping_kind: ``extraction`` (each iteration a coarse fit to the fine curve) or
            ``linear`` (each iteration one Gauss-Newton step of the fine residual with the
            search's last Jacobian: no coarse runs; for a coarse model that differs from
            the fine one by a small bias, e.g. Δt alone). None: the coarse model's
            ``mapping_kind`` attribute if it has one, else ``extraction``.
        polish: ``--quick``: the most Jacobians of the final model taken after the mapping
            (:func:`_polish`): Gauss-Newton steps of the final model's residual from the
            mapped point, until a step is below :data:`POLISH_STEP` standard errors; the
            point, the standard errors and the Jacobian check are then the final model's.
            0 (default): none, the errors from the search model's Jacobian at its solution
            (2k + 1 fine runs an iteration and 2k for the check: docs/design.md, "A 7-key
            fit in minutes", has what they cost and gave).
        check_jacobian: at the solution, take the Jacobian again with :data:`CHECK_FACTOR`
            times the step and report each column's relative change (``jacobian_check``),
            with a warning where it exceeds :data:`ROUGH`.
    """

    jobs: int | None = None
    smoothing: tuple[float, ...] | None = None
    final_width: float | None = 0.0
    diff_step: float = 1e-3
    central: bool = True
    central_smoothed: bool = False
    smoothed_tol: float | None = SMOOTHED_TOL
    max_nfev: int = 60
    ftol: float = 1e-8
    xtol: float = 1e-8
    gtol: float = 1e-8
    context: str = "spawn"
    tare_samples: int = 0
    mapping: int = 2
    mapping_kind: str | None = None
    polish: int = 0
    check_jacobian: bool = True


@dataclass
class _Setting:
    """One fit's data and options, as its stages share them."""

    t: np.ndarray
    measured: np.ndarray
    parameters: list[FitParameter]
    widths: tuple[float, ...]
    final: float
    opts: FitOptions
    tracker: "_Tracker"
    t0: float
    pool: Pool | None = None


class _Tracker:
    """The fit's progress: runs made, the stage, and the best point on the measured curve.

    The best point is the one with the smallest plain sum of squares against the measured
    force among the runs of the search (and, with ``--quick``, the fine runs of the
    mapping): what an interrupted fit reports. ``progress`` (if given) is called after
    every round of runs with :meth:`info`.
    """

    def __init__(self, measured: np.ndarray, progress: Callable[[dict], None] | None = None) -> None:
        self.m = measured
        self.progress = progress
        self.t0 = time.perf_counter()
        self.n_runs = 0
        self.n_failed = 0
        self.stage = "start"
        self.best: tuple[float, dict, np.ndarray, str] | None = None  # ssr, point, force, model

    def ran(self, n: int, failed: int = 0) -> None:
        self.n_runs += n
        self.n_failed += failed
        if self.progress is not None and n:
            self.progress(self.info())

    def offer(self, point: dict, f: np.ndarray | None, model: str) -> None:
        if f is None:
            return
        r = f - self.m
        ssr = float(r @ r)
        if math.isfinite(ssr) and (self.best is None or ssr < self.best[0]):
            self.best = (ssr, dict(point), f, model)

    def info(self) -> dict:
        """``{"stage", "n_simulations", "elapsed_s", "best_rmse_N", "best_params"}``."""
        best = self.best
        return {"stage": self.stage, "n_simulations": self.n_runs,
                "elapsed_s": time.perf_counter() - self.t0,
                "best_rmse_N": None if best is None else math.sqrt(best[0] / self.m.size),
                "best_params": None if best is None else dict(best[1])}


class _Problem:
    """Residuals and the forward-difference Jacobian of one model, with the last ones kept.

    ``width`` > 0 compares box averages of the curves (:func:`box_average`) instead of the
    curves: the continuation stages of :func:`fit`.
    """

    def __init__(self, runs: ForwardRuns, parameters: list[FitParameter], t: np.ndarray,
                 measured: np.ndarray, diff_step: float, penalty: float, central: bool = False,
                 tracker: _Tracker | None = None, offer: str = ""):
        self.runs, self.pars, self.t, self.m = runs, parameters, t, measured
        self.tracker, self.offer = tracker, offer  # offer: the model's name, "" for none
        self.h = diff_step
        self.central = bool(central)
        self.penalty = penalty
        self.width = 0.0
        self.m_w = measured
        self.zlo = np.array([p.z_bounds()[0] for p in parameters])
        self.zhi = np.array([p.z_bounds()[1] for p in parameters])
        self.cache: dict[bytes, np.ndarray | None] = {}
        self.last_jac: tuple[bytes, float, np.ndarray] | None = None

    def set_width(self, width: float) -> None:
        self.width = float(width)
        self.m_w = box_average(self.t, self.m, self.width)

    def point(self, z) -> dict[str, float]:
        return {p.key: p.from_z(float(v)) for p, v in zip(self.pars, z)}

    def forces(self, zs: list[np.ndarray]) -> list[np.ndarray | None]:
        keys = [np.asarray(z, float).tobytes() for z in zs]
        todo = [i for i, k in enumerate(keys) if k not in self.cache]
        if todo:
            fs = self.runs.run([self.point(zs[i]) for i in todo])
            for i, f in zip(todo, fs):
                self.cache[keys[i]] = f
                if self.tracker is not None and self.offer:
                    self.tracker.offer(self.point(zs[i]), f, self.offer)
            if self.tracker is not None:
                self.tracker.ran(len(todo), sum(f is None for f in fs))
        out = [self.cache[k] for k in keys]
        if len(self.cache) > 256:  # the recent points are the ones asked again
            for k in list(self.cache)[:128]:
                del self.cache[k]
        return out

    def residual(self, z) -> np.ndarray:
        f = self.forces([z])[0]
        if f is None:
            return np.full(self.m.size, self.penalty)
        return box_average(self.t, f, self.width) - self.m_w

    def jacobian(self, z) -> np.ndarray:
        z = np.asarray(z, float)
        f0 = self.forces([z])[0]
        if f0 is None:  # the optimizer asks only at accepted points; be safe anyway
            f0 = self.m + self.penalty
        k = z.size
        steps = [self.h if z[j] + self.h <= self.zhi[j] else -self.h for j in range(k)]
        # central differences where the opposite step stays within the bounds too
        both = [self.central and self.zlo[j] <= z[j] - steps[j] <= self.zhi[j] for j in range(k)]

        def shifted(j, sign=1.0):
            zj = z.copy()
            zj[j] += sign * steps[j]
            return zj
        opp = [j for j in range(k) if both[j]]
        runs = self.forces([shifted(j) for j in range(k)] + [shifted(j, -1.0) for j in opp])
        fs, back = runs[:k], dict(zip(opp, runs[k:]))
        retry = [j for j, f in enumerate(fs) if f is None and back.get(j) is None]
        for j in retry:
            steps[j] = -steps[j]
        for j, f in zip(retry, self.forces([shifted(j) for j in retry])):
            fs[j] = f
        J = np.zeros((self.m.size, k))
        for j in range(k):
            f, b = fs[j], back.get(j)
            if f is not None and b is not None:
                d = (f - b) / (2.0 * steps[j])
            elif f is not None:
                d = (f - f0) / steps[j]
            elif b is not None:
                d = (f0 - b) / steps[j]
            else:
                continue
            J[:, j] = box_average(self.t, d, self.width)
        self.last_jac = (z.tobytes(), self.width, J)
        return J


def _solve(prob: _Problem, z0: np.ndarray, zlo: np.ndarray, zhi: np.ndarray, **options):
    """``least_squares`` (trf) of ``prob`` from ``z0`` within ``[zlo, zhi]``, in the variable
    y = z - z0 + e/√k (e the vector of ones, k parameters): y starts at norm 1, so the
    first trust region spans one unit of z (a factor e of a log-scaled parameter) and xtol
    is a change of the parameters, relative for the log-scaled ones, whatever their
    magnitudes. Returns the result with ``x`` in z."""
    z0 = np.asarray(z0, float)
    y0 = np.full(z0.size, 1.0 / math.sqrt(z0.size))
    shift = z0 - y0

    def z_of(y):  # z0 itself at the start (its run is cached by its bytes)
        y = np.asarray(y, float)
        return z0.copy() if np.array_equal(y, y0) else y + shift
    res = least_squares(lambda y: prob.residual(z_of(y)), y0, jac=lambda y: prob.jacobian(z_of(y)),
                        bounds=(zlo - shift, zhi - shift), method="trf", x_scale=1.0, **options)
    res.x = z_of(res.x)
    return res


def _search(model, z0: np.ndarray, st: _Setting, check: bool):
    """The continuation stages of least squares, then the Jacobian at the solution (and, with
    ``check``, :func:`_jacobian_check` there, in the same pool).

    Returns:
        (the last stage's least_squares result or None when the start failed, the problem,
        the runs, the force at the solution, the stages' summaries, the Jacobian check).
    """
    o, measured, tracker = st.opts, st.measured, st.tracker
    runs = ForwardRuns(model, measured.size, pool=st.pool, name="search")
    scale = float(np.max(np.abs(measured))) or 1.0
    prob = _Problem(runs, st.parameters, st.t, measured, o.diff_step, penalty=10.0 * scale, central=o.central,
                    tracker=tracker, offer="search")
    stages: list[dict] = []
    with runs:
        if prob.forces([z0])[0] is None:
            return None, prob, runs, None, stages, {}
        z = z0
        ws = list(st.widths) + [st.final]
        for i, w in enumerate(ws):
            tracker.stage = f"stage {i + 1}/{len(ws)}" + (f" (±{w:.3g} s)" if w > 0 else "")
            prob.set_width(w)
            last = i == len(ws) - 1
            prob.central = o.central and (bool(o.central_smoothed) or last)
            tol = (o.ftol, o.xtol) if last or o.smoothed_tol is None else (o.smoothed_tol, o.smoothed_tol)
            n0 = runs.n_runs
            res = _solve(prob, z, prob.zlo, prob.zhi, ftol=tol[0], xtol=tol[1], gtol=o.gtol, max_nfev=o.max_nfev)
            z = res.x
            stages.append({"width_s": w, "status": int(res.status), "nfev": int(res.nfev),
                           "n_simulations": runs.n_runs - n0, "cost": float(res.cost),
                           "params": prob.point(z)})
        if prob.last_jac is None or prob.last_jac[0] != z.tobytes() or prob.last_jac[1] != st.final:
            prob.jacobian(z)
        sim = prob.forces([z])[0]
        tracker.stage = "Jacobian check"
        checked = _jacobian_check(prob, z) if check else {}
    return res, prob, runs, sim, stages, checked


def _jacobian_check(prob: _Problem, z: np.ndarray) -> dict[str, float]:
    """Each column's relative change between the Jacobian ``prob`` last took at z and the one
    with CHECK_FACTOR times its step (same runs, same width).

    Returns:
        key -> ||J_h - J_ch|| / ||J_ch|| (inf where a column is zero at the larger step
        only, 0 where both are).
    """
    wide = _Problem(prob.runs, prob.pars, prob.t, prob.m, CHECK_FACTOR * prob.h, prob.penalty, prob.central,
                    tracker=prob.tracker, offer=prob.offer)
    wide.cache = prob.cache  # the runs are the model's, whatever the step: z's own is there
    wide.set_width(prob.width)
    J_wide = wide.jacobian(z)
    assert prob.last_jac is not None and prob.last_jac[0] == z.tobytes()
    J = prob.last_jac[2]
    out = {}
    for j, par in enumerate(prob.pars):
        a, b = np.linalg.norm(J[:, j] - J_wide[:, j]), np.linalg.norm(J_wide[:, j])
        out[par.key] = float(a / b) if b > 0 else (0.0 if a == 0 else math.inf)
    return out


def _space_mapping(model, coarse, z_c: np.ndarray, st: _Setting, jac: np.ndarray | None = None):
    """Correct a coarse model's solution for the coarse model's own bias (``--quick``).

    Aggressive space mapping with a shift in the scaled variables: if the fine model at z
    draws the curve the coarse one draws at z + δ, the fine solution is z_c - δ, z_c the
    coarse model's solution. δ is found by parameter extraction: the coarse model fitted
    (noise-free, from z_c) to the fine curve at the current point z gives z_e = z + δ; the
    next point is z + (z_c - z_e). Each iteration costs one fine run and one small coarse
    fit; a point whose fine residual is not smaller ends the iterations, the best kept.
    ``mapping_kind = "linear"``: the extraction linearized at z_c, z_e = z_c + J⁺(F_fine(z)
    - F_coarse(z_c)) with ``jac`` (the search's Jacobian there, J⁺ its pseudo-inverse),
    which with Jᵀ(F_coarse(z_c) - m) = 0 at the search's solution is the Gauss-Newton step
    z - J⁺(F_fine(z) - m) of the fine residual with the coarse Jacobian: one fine run an
    iteration, no coarse ones.

    Returns:
        (the best point, the fine force there or None when the first fine run failed, the
        fine runs and the coarse ones made, the iterations' summaries).
    """
    o, parameters, t, measured, tracker = st.opts, st.parameters, st.t, st.measured, st.tracker
    widths, iterations = st.widths[-1:], int(o.mapping)
    fine = ForwardRuns(model, measured.size, pool=st.pool, name="final")
    extract = ForwardRuns(coarse, measured.size, pool=st.pool, name="search")
    zlo = np.array([p.z_bounds()[0] for p in parameters])
    zhi = np.array([p.z_bounds()[1] for p in parameters])
    history: list[dict] = []
    with fine, extract:
        z = np.asarray(z_c, float)
        tracker.stage = "mapping: the search's solution at full resolution"
        point = {p.key: p.from_z(float(v)) for p, v in zip(parameters, z)}
        f = fine.run([point])[0]
        tracker.offer(point, f, "final")
        tracker.ran(1, int(f is None))
        if f is None:
            return z, None, fine, extract, history
        best = (float(np.sum((f - measured) ** 2)), z, f)
        history.append({"ssr": best[0], "params": {p.key: p.from_z(float(v)) for p, v in zip(parameters, z)}})
        delta = None
        for it in range(iterations):
            tracker.stage = f"mapping {it + 1}/{iterations}"
            extra: dict = {}
            if o.mapping_kind == "linear" and jac is not None:
                step = -np.linalg.lstsq(jac, box_average(t, f - measured, st.final), rcond=None)[0]
            else:
                scale = float(np.max(np.abs(f))) or 1.0
                pe = _Problem(extract, parameters, t, f, o.diff_step, penalty=10.0 * scale, central=o.central,
                              tracker=tracker)
                # the first extraction starts at z_c through the continuation's last width (the
                # coarse curve's puncture may be far from the fine one's); later ones start
                # where the last shift puts them, on the curves themselves
                ze = np.asarray(z_c, float) if delta is None else np.clip(z + delta, zlo, zhi)
                for w in (list(widths) if delta is None else []) + [0.0]:
                    pe.set_width(w)
                    res = _solve(pe, ze, zlo, zhi, ftol=MAPPING_TOL, xtol=MAPPING_TOL, gtol=o.gtol,
                                 max_nfev=o.max_nfev)
                    ze = res.x
                delta = ze - z
                step = np.asarray(z_c, float) - ze
                extra = {"extracted": pe.point(ze)}
            z_new = np.clip(z + step, zlo, zhi)
            point = {p.key: p.from_z(float(v)) for p, v in zip(parameters, z_new)}
            f_new = fine.run([point])[0]
            tracker.offer(point, f_new, "final")
            tracker.ran(1, int(f_new is None))
            ssr = math.inf if f_new is None else float(np.sum((f_new - measured) ** 2))
            history.append({"ssr": ssr if math.isfinite(ssr) else None, "params": point, **extra})
            if f_new is None or not ssr < best[0]:
                break
            best = (ssr, z_new, f_new)
            z, f = z_new, f_new
            if np.max(np.abs(step)) < 10 * o.xtol:
                break
    return best[1], best[2], fine, extract, history


def _polish(model, z: np.ndarray, f: np.ndarray, st: _Setting):
    """Gauss-Newton steps of the final model's residual from ``--quick``'s mapped point z
    (its fine force f), each with the final model's own Jacobian (central differences, the
    last stage's width), so that the point and its standard errors are the final model's.

    The search model's Jacobian stands in for the final one's in the mapping; where the
    curve has a sharp feature whose shape the coarse model draws otherwise (the puncture's
    drop over one coarse Δt), its columns differ (by 60 % on the phantom scene) and both the
    mapped point and the errors with them (docs/design.md, "A 7-key fit in minutes"). An
    iteration takes the Jacobian at z, stops when every component of the step is within
    :data:`POLISH_STEP` of its standard error, else runs z + step (then z + step / 2) and
    moves there if the sum of squares falls. The Jacobian returned is at the point returned;
    with ``check_jacobian``, :func:`_jacobian_check` of it there.

    Returns:
        (the point, its fine force, the problem holding its Jacobian, the fine runs, the
        Jacobian check, the iterations' summaries).
    """
    o, tracker, measured = st.opts, st.tracker, st.measured
    runs = ForwardRuns(model, measured.size, pool=st.pool, name="final")
    scale = float(np.max(np.abs(measured))) or 1.0
    prob = _Problem(runs, st.parameters, st.t, measured, o.diff_step, penalty=10.0 * scale, central=o.central,
                    tracker=tracker, offer="final")
    prob.set_width(st.final)
    z = np.asarray(z, float)
    prob.cache[z.tobytes()] = f  # the mapping's run at z
    history: list[dict] = []
    with runs:
        for it in range(int(o.polish)):
            tracker.stage = f"polish {it + 1}/{o.polish}"
            J = prob.jacobian(z)
            r = prob.residual(z)
            ssr = float(r @ r)
            _, se_z, _, _ = covariance(J, np.ones(z.size), ssr, offset_samples=int(o.tare_samples))
            step = -np.linalg.lstsq(J, r, rcond=None)[0]
            in_se = np.divide(np.abs(step), se_z, out=np.zeros_like(step), where=se_z > 0)
            largest = float(np.max(in_se))
            history.append({"ssr": ssr, "params": prob.point(z), "step_in_se": largest})
            if largest <= POLISH_STEP or it == int(o.polish) - 1:
                break
            for frac in (1.0, 0.5):
                z_new = np.clip(z + frac * step, prob.zlo, prob.zhi)
                r_new = prob.residual(z_new)
                if float(r_new @ r_new) < ssr:
                    break
            else:
                break  # neither step lowers the sum of squares: z stands, with its Jacobian
            z = z_new
        sim = prob.forces([z])[0]
        tracker.stage = "Jacobian check"
        check = _jacobian_check(prob, z) if o.check_jacobian else {}
    return z, sim, prob, runs, check, history


#: ``--quick``'s polish stops when every component of its Gauss-Newton step is within this
#: fraction of its standard error: moving further changes the estimate by less than that.
POLISH_STEP = 0.1


#: The second difference step of the Jacobian check, in units of the first.
CHECK_FACTOR = 2.0

#: A Jacobian column that changes by more than this (relative) between the two steps is
#: reported: the model is rough at the difference step, the standard errors unreliable.
ROUGH = 0.2

#: The relative tolerances (ftol, xtol) of the space mapping's extractions: a fit of the
#: coarse model to a noise-free fine curve, needed to well within the standard errors
#: (0.1-0.6 % on the puncture scene), not to the search's 1e-8.
MAPPING_TOL = 1e-5

#: The continuation's smoothing half-widths as fractions of the recording's duration: a
#: first window wide enough to span a puncture depth off by a factor 2 at the stage speeds
#: of a trial, a second to place it (docs/design.md, "Calibration", has the measurements).
SMOOTHING = (1 / 8, 1 / 32)

#: The last stage's half-width in median sample spacings (module docstring).
FINAL_WIDTH = 2.0


def fit(model: ForwardModel, t: np.ndarray, measured: np.ndarray, parameters: list[FitParameter],
        *, coarse: ForwardModel | None = None, options: FitOptions | None = None,
        progress: Callable[[dict], None] | None = None, **option_values) -> FitResult:
    """Fit a forward model's parameters to a measured force curve.

    Args:
        model: the forward model at the resolution the result is reported at.
        t: the sample times, s.
        measured: the measured (tared) force at those times, N.
        parameters: the parameters to fit (:func:`~needle_dolfinx.calibration.parse_params`).
        coarse: ``--quick``: search with this cheaper model (a coarser mesh and Δt), then
            correct its solution for the coarse model's bias by space mapping
            (:func:`_space_mapping`); the fit, residuals and information criteria are the
            final run's, the standard errors the search model's Jacobian's with the final
            run's residual variance, or, with ``polish``, the final model's after its
            Gauss-Newton steps.
        options: how to search (:class:`FitOptions`; default: its defaults).
        progress: called after every round of forward runs with a dict: ``stage``,
            ``n_simulations``, ``elapsed_s``, ``best_rmse_N`` and ``best_params`` (the
            point with the smallest sum of squares so far).
        option_values: fields of :class:`FitOptions` given one by one (they replace those
            of ``options``).

    Returns:
        The :class:`FitResult`. A stop (``KeyboardInterrupt``: Ctrl-C, or a stop signal
        the command line turns into one) ends the fit with status ``interrupted``, a dead
        worker process with ``failed``: the best point so far, its force and goodness, no
        standard errors.

    Raises:
        ValueError: times and forces of different lengths, no parameters, or an unknown
            ``mapping_kind``.
        TypeError: an option that :class:`FitOptions` does not have.
    """
    o = dataclasses.replace(options or FitOptions(), **option_values)
    o = dataclasses.replace(
        o, mapping_kind=(getattr(coarse, "mapping_kind", None) or "extraction") if o.mapping_kind is None
        else o.mapping_kind)
    if o.mapping_kind not in ("extraction", "linear"):
        raise ValueError(f"fit: mapping_kind {o.mapping_kind!r}: must be 'extraction' or 'linear'")
    t = np.asarray(t, float)
    measured = np.asarray(measured, float)
    if t.shape != measured.shape:
        raise ValueError(f"fit: {t.size} times but {measured.size} measured forces")
    if not parameters:
        raise ValueError("fit: no parameters to fit")
    widths = tuple(f * (t[-1] - t[0]) for f in SMOOTHING) if o.smoothing is None else tuple(o.smoothing)
    final = FINAL_WIDTH * float(np.median(np.diff(t))) if o.final_width is None else float(o.final_width)
    st = _Setting(t=t, measured=measured, parameters=parameters, widths=widths, final=final, opts=o,
                  tracker=_Tracker(measured, progress), t0=time.perf_counter())
    z0 = np.array([p.to_z(p.start) for p in parameters])
    for m in (model, coarse):  # the runs are differenced: Newton's error below the quotient's
        if m is not None and hasattr(m, "newton_rtol_cap"):
            m.newton_rtol_cap = o.diff_step ** (3 if o.central else 2)
    searcher = coarse if coarse is not None else model
    models = {"search": searcher} if coarse is None else {"search": coarse, "final": model}
    pool = Pool(models, o.jobs, o.context)
    st.pool = pool
    try:
        with pool:
            res = _fit(model, coarse, searcher, z0, st)
            res = _restarted(res, model, coarse, searcher, st)
    except KeyboardInterrupt as e:
        res = _stopped(f"interrupted by {getattr(e, 'signal_name', None) or 'SIGINT'}", "interrupted", st,
                       searcher, model)
    except WorkersLost as e:
        res = _stopped(str(e), "failed", st, searcher, model)
    res.timing = pool.info(res.wall_s)
    return res


def _resolution(searcher, model) -> dict:
    """fit.json's ``resolution``: the search model's, the final model's, whether they differ."""
    return {"search": dict(getattr(searcher, "resolution", {}) or {}),
            "final": dict(getattr(model, "resolution", {}) or {}), "quick": searcher is not model}


def _without_errors(st: _Setting, params: dict, sim: np.ndarray | None, status: str, msg: str,
                    resolution: dict, n_sim: int, n_fail: int, **extra) -> FitResult:
    """A result with no standard errors or criteria (a failed or an interrupted fit): the
    point ``params`` and, when its force ``sim`` is known, its goodness."""
    parameters, measured = st.parameters, st.measured
    k = len(parameters)
    nan = math.nan
    if sim is None:
        sim, g = np.full(measured.size, nan), {"rmse_N": nan, "nrmse": nan, "r2": nan, "lag1": nan}
    else:
        g = goodness(measured, sim)
    return FitResult(parameters=parameters, params=dict(params), start={p.key: p.start for p in parameters},
                     bounds={p.key: p.bounds() for p in parameters}, std_errors={p.key: nan for p in parameters},
                     correlation=np.full((k, k), nan), rmse_N=g["rmse_N"], nrmse=g["nrmse"], r2=g["r2"],
                     aic=nan, bic=nan, n_samples=measured.size, n_simulations=n_sim, n_failed=n_fail,
                     wall_s=time.perf_counter() - st.t0, status=status, message=msg, resolution=resolution,
                     at_bounds=[], rank=0, lag1=g["lag1"], simulated=sim, measured=measured, **extra)


def _stopped(why: str, status: str, st: _Setting, searcher, model) -> FitResult:
    """The result of a fit stopped (``why``): the best point so far, without errors."""
    tracker = st.tracker
    why = f"{why} after {tracker.n_runs} simulations"
    resolution = _resolution(searcher, model)
    if tracker.best is None:
        params, sim, msg = {p.key: p.start for p in st.parameters}, None, f"{why}, before any run ended"
    else:
        _, params, sim, which = tracker.best
        msg = f"{why}; the best point so far (of the {which} model's runs)"
        resolution["best_of"] = which
    return _without_errors(st, params, sim, status, msg, resolution, tracker.n_runs, tracker.n_failed,
                           optimizer={"stage": tracker.stage})


def _fit(model, coarse, searcher, z0: np.ndarray, st: _Setting) -> FitResult:
    """:func:`fit` after its checks: the search, the mapping, the result."""
    o = st.opts
    polish = coarse is not None and int(o.polish) > 0
    res, prob, runs, sim, stages, check = _search(searcher, z0, st, check=o.check_jacobian and not polish)
    n_sim, n_fail, failures = runs.n_runs, runs.n_failed, list(runs.failures)
    rounds = runs.n_rounds
    resolution = _resolution(searcher, model)

    def failed(msg, z):
        return _without_errors(st, prob.point(z), None, "failed", msg, resolution, n_sim, n_fail,
                               optimizer={"stages": stages}, failures=failures)

    if res is None:
        return failed(f"the forward run at the start failed: {failures[0] if failures else '?'}", z0)
    z = np.asarray(res.x, float)
    if coarse is not None:
        z_map, sim, fine, extract, mapped = _space_mapping(model, coarse, z, st, prob.last_jac[2] if prob.last_jac
                                                           is not None else None)
        for r in (fine, extract):
            n_sim, rounds, n_fail = n_sim + r.n_runs, rounds + r.n_rounds, n_fail + r.n_failed
            failures += r.failures
        if sim is None:
            return failed(f"the final run at the search's solution failed: {fine.failures[0]}", z)
        z = z_map
        resolution["mapping"] = {"kind": o.mapping_kind, "iterations": len(mapped) - 1, "fine_runs": fine.n_runs,
                                 "coarse_runs": extract.n_runs, "history": mapped}
        if polish:
            z, sim, prob, fine, check, polished = _polish(model, z, sim, st)
            n_sim, rounds, n_fail = n_sim + fine.n_runs, rounds + fine.n_rounds, n_fail + fine.n_failed
            failures += fine.failures
            if sim is None:
                return failed(f"the final run at the polished point failed: {fine.failures[0]}", z)
            resolution["polish"] = {"jacobians": len(polished), "fine_runs": fine.n_runs,
                                    "settled": polished[-1]["step_in_se"] <= POLISH_STEP, "history": polished}
        resolution["errors"] = "final" if polish else "search"
    if sim is None:
        return failed("the forward run at the solution failed", z)
    optimizer = {"method": "trf", "nfev": int(res.nfev), "njev": int(res.njev or 0), "cost": float(res.cost),
                 "optimality": float(res.optimality), "diff_step": o.diff_step, "central": o.central,
                 "final_width_s": st.final, "tare_samples_in_errors": int(o.tare_samples), "jobs": runs.jobs,
                 "rounds": rounds, "stages": stages}
    out = _result(st, res, prob, z, sim, check, resolution, optimizer, n_sim, n_fail, failures)
    pol = resolution.get("polish")
    if pol is not None and not pol["settled"]:
        out.warnings.append(f"the final model's Gauss-Newton steps had not settled after {pol['jacobians']} "
                            f"Jacobians (the last step {pol['history'][-1]['step_in_se']:.2g} standard errors): "
                            f"the point is not the final model's least-squares solution")
    return out


def _result(st: _Setting, res, prob: _Problem, z: np.ndarray, sim: np.ndarray, check: dict, resolution: dict,
            optimizer: dict, n_sim: int, n_fail: int, failures: list) -> FitResult:
    """The converged (or stopped-by-count) fit at z: errors, criteria, warnings."""
    o, parameters, measured = st.opts, st.parameters, st.measured
    k = len(parameters)
    warnings: list = []
    for key, rel in check.items():
        if not rel <= ROUGH:
            warnings.append(f"{key}: its Jacobian column changes by {rel:.0%} between difference steps "
                            f"{o.diff_step:g} and {CHECK_FACTOR * o.diff_step:g}: the simulated force is rough "
                            f"in it at that scale and its standard error is unreliable (a larger "
                            f"--diff-step, or a smoother model, e.g. friction.law = \"tanh\")")
    g = goodness(measured, sim)
    aic, bic = information_criteria(g["ssr"], measured.size, k)
    p = prob.point(z)
    dpdz = np.array([par.dp_dz(p[par.key]) for par in parameters])
    assert prob.last_jac is not None  # the search took the Jacobian at z
    _, se, corr, rank = covariance(prob.last_jac[2], dpdz, g["ssr"],
                                   smoother=box_matrix(st.t, st.final) if st.final > 0 else None,
                                   offset_samples=int(o.tare_samples))
    at_bounds = [par.key for par, zj, a, b in zip(parameters, z, prob.zlo, prob.zhi)
                 if np.isclose(zj, a, rtol=0, atol=1e-6) or np.isclose(zj, b, rtol=0, atol=1e-6)]
    warnings += [f"{key}: on a bound of the fit; its standard error is unreliable" for key in at_bounds]
    J = prob.last_jac[2]
    untouched = {par.key: "its sensitivity is zero at the solution (the force does not change with it)"
                 for j, par in enumerate(parameters) if not np.any(J[:, j])}
    for j, par in enumerate(parameters):
        if par.key not in untouched and z[j] == par.to_z(par.start):
            untouched[par.key] = "its value never left its start"
    if rank < k:
        warnings.append(f"the Jacobian has rank {rank} < {k}: some parameters are not identifiable "
                        f"from this recording (infinite standard errors)")
    if res.status > 0:
        status, msg = "converged", res.message
    elif res.status == 0:
        status, msg = "max_iterations", f"stopped after {res.nfev} evaluations (max_nfev = {o.max_nfev})"
    else:
        status, msg = "failed", res.message
    return FitResult(parameters=parameters, params=p, start={par.key: par.start for par in parameters},
                     bounds={par.key: par.bounds() for par in parameters},
                     std_errors={par.key: float(s) for par, s in zip(parameters, se)}, correlation=corr,
                     rmse_N=g["rmse_N"], nrmse=g["nrmse"], r2=g["r2"], aic=aic, bic=bic, n_samples=measured.size,
                     n_simulations=n_sim, n_failed=n_fail, wall_s=time.perf_counter() - st.t0, status=status,
                     message=msg, resolution=resolution, at_bounds=at_bounds, rank=rank, lag1=g["lag1"],
                     simulated=sim, measured=measured, optimizer=optimizer, failures=failures,
                     jacobian_check=check, warnings=warnings, untouched=untouched)


def _events(model, res: FitResult) -> dict:
    """The model's keys whose event never happened at the fit (its ``inactive``, if any)."""
    inactive = getattr(model, "inactive", None)
    if not callable(inactive):
        return {}
    try:
        return dict(inactive(dict(res.params)))
    except Exception:  # a failed check run: no verdict, the fit stands
        return {}


def _restarted(res: FitResult, model, coarse, searcher, st: _Setting) -> FitResult:
    """Name the keys a finished fit left untouched (a warning each, with its reason) and,
    once, fit again from starts where they act (the model's, e.g. a puncture force below
    its peak contact force; the other keys at their fitted values); the fit with the
    smaller sum of squares is returned."""
    if res.status in ("failed", "interrupted"):
        return res
    events = _events(model, res)
    untouched = {**res.untouched, **{k: why for k, (why, _) in events.items()}}
    starts = {k: v for k, (_, v) in events.items() if v is not None}
    res.untouched = untouched
    res.warnings += [f"{k}: untouched by the fit: {why}" for k, why in untouched.items()]
    if not starts:
        return res
    new = {p.key: float(np.clip(starts[p.key], p.lower, p.upper)) if p.key in starts else res.params[p.key]
           for p in st.parameters}
    st.tracker.stage = "restart"
    z0 = np.array([p.to_z(new[p.key]) for p in st.parameters])
    again = _fit(model, coarse, searcher, z0, st)
    info = {"starts": {k: new[k] for k in starts}, "first_rmse_N": res.rmse_N, "first_params": dict(res.params)}
    runs = res.n_simulations
    if again.status == "failed" or not again.rmse_N < res.rmse_N:
        res.restart = {**info, "restart_rmse_N": again.rmse_N, "kept": "first"}
        res.n_simulations += again.n_simulations
        res.warnings.append(f"restarted {', '.join(starts)} from {', '.join(f'{v:.4g}' for v in starts.values())}: "
                            f"no better (RMSE {again.rmse_N:.4g} N against {res.rmse_N:.4g} N), the first fit kept")
        return res
    again.n_simulations += runs
    again.restart = {**info, "restart_rmse_N": again.rmse_N, "kept": "restart"}
    later = {**again.untouched, **{k: why for k, (why, _) in _events(model, again).items()}}
    again.untouched = later
    again.warnings.append(f"{', '.join(untouched)} untouched by the first fit ({'; '.join(untouched.values())}): "
                          f"restarted {', '.join(starts)} from {', '.join(f'{new[k]:.4g}' for k in starts)}, "
                          f"RMSE {res.rmse_N:.4g} -> {again.rmse_N:.4g} N")
    again.warnings += [f"{k}: untouched by the fit after its restart: {why}" for k, why in later.items()]
    return again

"""The implicit friction of a step: f_k = l_k q(v*_k) with v* = w0 + W f, stick included.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.stick_slip`.
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.numerics.kernels import jit

__all__ = ["solve_stick_slip", "DECISION_TOL", "SOLVERS"]

#: The values of a law's ``stick_slip`` attribute.
SOLVERS = ("box", "static-kinetic", "smooth", "active-set")

#: Relative margin of the stick/slip decisions.
DECISION_TOL = 1e-9


def solve_stick_slip(law, w0: np.ndarray, W: np.ndarray, length: np.ndarray,
                     stuck: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 40):
    """Implicit friction: f_k = l_k q(v*_k) with v* = w0 + W f, stick included.

    Solved by an active-set Newton iteration: a sticking region satisfies v*_k = 0 with
    |f_k| <= l_k * stick; a sliding one f_k = l_k q(v*_k) on its branch, linearized. A
    sticking region whose holding force exceeds the bound starts to slide opposite to the
    force; a sliding region whose velocity changes sign sticks.

    Args:
        law: friction law (``stick_slip``, ``stick``, ``slip``, ``dslip``, callable).
        w0: (R,) relative velocities for zero friction, m/s.
        W: (R, R) symmetric positive definite velocity response to unit forces, m/(N s).
        length: (R,) contact lengths l_k, m.
        stuck: (R,) the previous step's result per region, as returned (a warm start).
        tol: relative tolerance on the forces.
        max_iter: iteration cap; the last iterate is returned.

    Returns:
        (f, v, state, iterations): forces on the tissue (N), relative velocities, and the
        state of each region to warm-start the next call (sticking where it is 0 or True;
        a smooth law: the force as a fraction of its bound l_k K).
    """
    R = w0.size
    kind = law.stick_slip
    if kind not in SOLVERS:
        raise ValueError(f"friction law {law.name!r}: stick_slip must be one of {SOLVERS}, not {kind!r}")
    if kind == "smooth":
        return _solve_smooth(law, w0, W, length, stuck, tol, max_iter)
    if kind == "box":
        return _solve_box(w0, W, length * law.stick, stuck, max_iter)
    if kind == "static-kinetic":
        # Static and kinetic levels: a region that stuck in the last step holds up to D,
        # one that slid resists with C; each step is then a convex box QP.
        prev = np.full(R, np.nan) if stuck is None else np.asarray(stuck, dtype=float)
        level = np.where(prev == 0.0, law.D, law.C)
        return _solve_box(w0, W, length * level, stuck, max_iter)
    has_stick = law.stick is not None
    sticking = (np.zeros(R, dtype=bool) if stuck is None or not has_stick
                else np.asarray(stuck, dtype=float) == 0.0)
    v = w0.copy()
    s = np.where(w0 >= 0.0, 1.0, -1.0)
    f = np.zeros(R)
    eye = np.eye(R)
    v_scale = np.abs(w0).max(initial=0.0)
    for it in range(1, max_iter + 1):
        q = length * law.slip(v, s)
        dq = length * law.dslip(v)
        J = eye - dq[:, None] * W
        rhs = q - dq * v + dq * w0
        J[sticking] = W[sticking]
        rhs[sticking] = -w0[sticking]
        f_new = np.linalg.solve(J, rhs)
        v_new = w0 + W @ f_new
        changed = False
        if has_stick:
            bound = length * law.stick
            # Margins well above round-off: the same decision whatever solver or process
            # count produced the inputs (they differ by ~1e-12 relative).
            breaks = sticking & (np.abs(f_new) > bound * (1.0 + DECISION_TOL))
            sticks = ~sticking & (v_new * s < -DECISION_TOL * v_scale)
            if breaks.any() or sticks.any():
                changed = True
                s[breaks] = -np.sign(f_new[breaks])
                sticking = (sticking & ~breaks) | sticks
        done = not changed and np.abs(f_new - f).max(initial=0.0) <= tol * max(np.abs(f_new).max(initial=0.0), 1e-300)
        f, v = f_new, v_new
        if done:
            break
        if not has_stick:
            s = np.where(v >= 0.0, 1.0, -1.0)
    return f, v, np.where(sticking, 0.0, s), it


def _solve_smooth(law, w0: np.ndarray, W: np.ndarray, length: np.ndarray, start: np.ndarray | None,
                  tol: float, max_iter: int):
    """A bounded, strictly monotone law (tanh): Newton on its inverse.

    With q = f/l and v*(q) the inverse law, F(f) = w0 + W f - v*(f/l) = 0 is the gradient
    of a strictly convex function (W is SPD and v* decreasing), so Newton's method with a
    fraction-to-the-boundary step (|f_k| < l_k K) converges where Newton on q(v*) does
    not (a steep tanh overshoots). It stops once a full Newton step moves no force by more
    than tol max(l_k K), a force at its clip pushed outwards (within 1e-12 of its bound)
    not counted. A test on |F| is none: a sliding region far on its branch (|v*| >> v_s)
    sits within ~e^{-2|v*|/v_s} of its bound, where v*(f/l) is rounded to
    ~ε v_s/(1 - |f|/(l K)) (|v*| = 13 v_s: ~1e-5 v_s), and where W is small a velocity
    residual of 1e-11 m/s leaves the force 1e-8 of its bound off (a warm start stopped at
    its first iterate). ``start``: the last call's forces as fractions of their bounds (NaN
    or None: 0), the iteration's first iterate (a step changes the forces little).
    """
    R = w0.size
    f = np.zeros(R)
    on = length > 1e-12 * length.max(initial=0.0)  # a region of no length carries no force
    if not on.any():
        return f, w0.copy(), np.zeros(R, dtype=bool), 0
    w0_, W_, l_ = w0[on], W[np.ix_(on, on)], length[on]
    bound = l_ * law.K
    clip = (1.0 - 1e-12) * bound  # round-off at the bound: the inverse law is finite inside it
    g = np.zeros(on.sum())
    if start is not None:
        g = np.clip(np.nan_to_num(np.asarray(start, dtype=float)[on]) * bound, -clip, clip)
    for it in range(1, max_iter + 1):
        v_law, dv = law.inverse(g / l_)
        F = w0_ + W_ @ g - v_law
        J = W_ - np.diag(dv / l_)
        step = -np.linalg.solve(J, F)
        # a force at the clip pushed outwards is at its bound to 1e-12: it neither limits
        # the step of the others nor counts as one still moving
        pinned = (np.abs(g) >= clip - 1e-12 * bound) & (step * g > 0.0)
        room = np.where(step > 0, bound - g, bound + g)  # distance to ±bound along the step
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where((np.abs(step) > 0) & ~pinned, 0.99 * room / np.abs(step), np.inf)
        alpha = min(1.0, float(limit.min(initial=np.inf)))
        g_new = g + alpha * step
        g_new = np.clip(g_new, -clip, clip)
        moved = np.abs(np.where(pinned, 0.0, g_new - g)).max(initial=0.0)
        g = g_new
        if alpha == 1.0 and moved <= tol * bound.max():
            break
    f[on] = g
    v = w0 + W @ f
    fraction = np.zeros(R)
    fraction[on] = g / bound
    return f, v, fraction, it


@jit
def _box_active_set(w0, W, bound, state, max_iter):
    """The primal-dual active-set iteration of :func:`_solve_box`, compiled (a loop over
    the few regions). ``state`` (+1 at the upper bound, -1 the lower, 0 inside, NaN
    unknown) is the warm start and is updated in place; returns (f, v, iterations, none),
    iterations = max_iter + 1 if it cycled, none: the regions without contact length."""
    R = w0.size
    none = bound <= 1e-12 * bound.max()  # no contact length: no force at all
    for k in range(R):
        if np.isnan(state[k]):
            state[k] = 1.0 if w0[k] < 0.0 else -1.0  # tissue slower: dragged forwards
    gamma = 1.0 / np.maximum(np.diag(W), 1e-300)
    f = np.zeros(R)
    v = w0.copy()
    for it in range(1, max_iter + 1):
        for k in range(R):
            f[k] = 0.0 if none[k] or state[k] == 0.0 else bound[k] * state[k]
        inner = np.flatnonzero((state == 0.0) & ~none)
        if inner.size:
            rhs = -(w0[inner] + W[inner] @ f)  # f is zero on the inner set
            f[inner] = np.linalg.solve(W[inner][:, inner], rhs)
        v = w0 + W @ f
        same = True
        for k in range(R):
            if none[k]:
                state[k] = 0.0  # no length, no force: labelled inside, never a change
                continue
            z = f[k] - (0.0 if state[k] == 0.0 else gamma[k] * v[k])
            new = 1.0 if z > bound[k] else (-1.0 if z < -bound[k] else 0.0)
            if new != state[k]:
                same = False
            state[k] = new
        if same:
            return f, v, it, none
    return f, v, max_iter + 1, none


def _solve_box(w0: np.ndarray, W: np.ndarray, bound: np.ndarray, stuck: np.ndarray | None,
               max_iter: int):
    """Coulomb friction (eq. 18 read with its set-valued sign): a box-constrained QP.

    f_k ∈ -c_k Sign(v*_k) with v* = w0 + W f are the optimality conditions of
    min ½ fᵀ W f + w0ᵀ f subject to |f_k| <= c_k (the multiplier of an active bound is
    -v*_k), a strictly convex problem: its solution is unique, so it does not depend on
    round-off in the inputs. Solved by the primal-dual active-set method (Hintermüller,
    Ito & Kunisch 2002), warm-started from the last sticking set, with scipy's bounded
    least squares (BVLS, exact) as the fallback should it cycle.
    """
    R = w0.size
    if R == 0:
        return np.zeros(0), w0.copy(), np.zeros(0, dtype=bool), 0
    # warm start: +1 at the upper bound, -1 at the lower, 0 sticking, anything else unknown
    state = np.full(R, np.nan) if stuck is None else np.array(stuck, dtype=float)
    f, v, it, none = _box_active_set(w0, W, bound, state, max_iter)
    if it <= max_iter:
        return f, v, state, it
    # cycling (rare): the exact bounded least-squares solution of the same QP
    from scipy.optimize import lsq_linear
    # W is a Schur complement, positive definite in exact arithmetic; a relative shift of
    # 1e-12 keeps its Cholesky factor defined when rounding makes it semi-definite.
    L = np.linalg.cholesky(W + 1e-12 * np.trace(W) / R * np.eye(R))
    rhs = -np.linalg.solve(L, w0)
    lim = np.maximum(bound, 1e-300)
    sol = lsq_linear(L.T, rhs, bounds=(-lim, lim), method="bvls", tol=1e-14)
    f = np.clip(sol.x, -bound, bound)
    # BVLS finds the active set; the forces on it are then solved exactly (BVLS's own
    # iterate is only as accurate as its tolerance): one pass of the active-set loop
    up = (f >= bound * (1.0 - 1e-9)) & ~none
    lo = (f <= -bound * (1.0 - 1e-9)) & ~none
    state = up.astype(float) - lo
    f, v, _, _ = _box_active_set(w0, W, bound, state.copy(), 1)
    return f, v, state, max_iter + 1

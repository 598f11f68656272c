"""Friction laws: the force per unit contact length that the needle exerts on the tissue.

The paper's local friction force (eq. 15) is f_k = 2πr R_f(v*_k) l_k along the needle
axis, with R_f the distribution coefficient of eq. 1. A law here returns
q(v*) = 2πr R_f(v*) in N/m, the force on the *tissue* per unit contact length, signed
along the axis n (pointing into the tissue). v* = n·(v_tissue - v_needle) is the tissue's
velocity relative to the needle (eq. 13).

Sign convention: friction drags the tissue along with the needle's motion relative to it,
so q opposes v*: q(v*) < 0 when v* > 0. The paper's eq. 18 gives the force on the needle,
f = +K l_c for v* > 0; the force on the tissue is its opposite.

A law is an object with a ``name`` and

- ``law(v)``: q(v*) (the explicit evaluation of the paper, through the load hook);
- ``stick``: the bound on |q| while the tissue sticks to the needle (v* = 0), or None for
  a law without a stick branch;
- ``slip(v, s)`` and ``dslip(v)``: q and dq/dv* on the sliding branch in the direction
  s = sgn v*, used by the implicit (stick-slip) solve of :mod:`needle_dolfinx.lcm.local_system`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needle_dolfinx.numerics.kernels import jit


@dataclass(frozen=True)
class SignLaw:
    """Eq. 18, the paper's simplest law: |q| = K, opposite to v*; q(0) = 0.

    Attributes:
        K: force per unit contact length, N/m.
    """

    K: float = 50.0
    name: str = "sign"
    #: Coulomb-type (stick bound = sliding force, no viscous term): the implicit problem
    #: is then a convex box-constrained QP with a unique solution.
    coulomb = True

    @property
    def stick(self) -> float:
        return self.K

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.sign(v_star)

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return -self.K * s

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return np.zeros_like(v)


@dataclass(frozen=True)
class TanhLaw:
    """Eq. 18 with the sign regularized: q = -K tanh(v*/v_s).

    Attributes:
        K: force per unit contact length at |v*| >> v_s, N/m.
        v_s: velocity scale of the regularization, m/s.
    """

    K: float = 50.0
    v_s: float = 1e-3
    name: str = "tanh"

    stick = None

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.tanh(v_star / self.v_s)

    def inverse(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v*, dv*/dq) on the law's graph for |q| < K: v* = v_s artanh(-q/K)."""
        r = -q / self.K
        return self.v_s * np.arctanh(r), -self.v_s / (self.K * (1.0 - r * r))

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self(v)

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return -self.K / self.v_s / np.cosh(v / self.v_s) ** 2


@dataclass(frozen=True)
class KarnoppLaw:
    """A Karnopp law with a stick band (after Okamura et al.'s modified Karnopp model).

    Outside the stick band, |v*| > Δv: Coulomb plus viscous, q = -(C sgn v* + b v*).
    Inside, the tissue sticks: Karnopp's force is whatever holds the relative velocity at
    zero, bounded by the breakaway level D. The implicit solve computes that force exactly
    (stick at v* = 0 while |q| <= D). The explicit evaluation does not know it, so there it
    is approximated by a stiff linear branch q = -D v*/Δv, which reaches D at the band edge.

    Attributes:
        C: dynamic (Coulomb) force per unit length, N/m.
        b: viscous coefficient, N·s/m^2.
        D: breakaway (static) force per unit length, N/m, D >= C.
        dv: half-width Δv of the stick band, m/s.
    """

    C: float = 40.0
    b: float = 0.0
    D: float = 50.0
    dv: float = 1e-4
    name: str = "karnopp"

    @property
    def stick(self) -> float:
        return self.D

    @property
    def coulomb(self) -> bool:
        return self.C == self.D and self.b == 0.0

    @property
    def static_kinetic(self) -> bool:
        """No viscous term: the implicit solve uses D while sticking, C while sliding."""
        return self.b == 0.0

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        v = np.asarray(v_star, dtype=float)
        slide = -(self.C * np.sign(v) + self.b * v)
        stick = -self.D * v / self.dv
        return np.where(np.abs(v) > self.dv, slide, stick)

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return -(self.C * s + self.b * v)

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return np.full_like(v, -self.b)


LAWS = {"sign": SignLaw, "tanh": TanhLaw, "karnopp": KarnoppLaw}


def make_law(name: str, **params) -> object:
    """Build a law by name with its parameters (see :data:`LAWS`)."""
    if name not in LAWS:
        raise ValueError(f"friction.law must be one of {sorted(LAWS)}, not {name!r}")
    return LAWS[name](**params)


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
        law: friction law (``stick``, ``slip``, ``dslip``, callable).
        w0: (R,) relative velocities for zero friction, m/s.
        W: (R, R) symmetric positive definite velocity response to unit forces, m/(N s).
        length: (R,) contact lengths l_k, m.
        stuck: (R,) the previous step's result per region, as returned (a warm start).
        tol: relative tolerance on the forces.
        max_iter: iteration cap; the last iterate is returned.

    Returns:
        (f, v, state, iterations): forces on the tissue (N), relative velocities, and the
        state of each region to warm-start the next call (sticking where it is 0 or True).
    """
    R = w0.size
    if hasattr(law, "inverse"):
        return _solve_smooth(law, w0, W, length, tol, max_iter)
    if getattr(law, "coulomb", False):
        return _solve_box(w0, W, length * law.stick, stuck, max_iter)
    if getattr(law, "static_kinetic", False):
        # Static and kinetic levels: a region that stuck in the last step holds up to D,
        # one that slid resists with C; each step is then a convex box QP.
        prev = np.full(R, np.nan) if stuck is None else np.asarray(stuck, dtype=float)
        level = np.where(prev == 0.0, law.D, law.C)
        return _solve_box(w0, W, length * level, stuck, max_iter)
    has_stick = law.stick is not None
    stuck = (np.zeros(R, dtype=bool) if stuck is None or not has_stick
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
        J[stuck] = W[stuck]
        rhs[stuck] = -w0[stuck]
        f_new = np.linalg.solve(J, rhs)
        v_new = w0 + W @ f_new
        changed = False
        if has_stick:
            bound = length * law.stick
            # Margins well above round-off: the same decision whatever solver or process
            # count produced the inputs (they differ by ~1e-12 relative).
            breaks = stuck & (np.abs(f_new) > bound * (1.0 + DECISION_TOL))
            sticks = ~stuck & (v_new * s < -DECISION_TOL * v_scale)
            if breaks.any() or sticks.any():
                changed = True
                s[breaks] = -np.sign(f_new[breaks])
                stuck = (stuck & ~breaks) | sticks
        done = not changed and np.abs(f_new - f).max(initial=0.0) <= tol * max(np.abs(f_new).max(initial=0.0), 1e-300)
        f, v = f_new, v_new
        if done:
            break
        if not has_stick:
            s = np.where(v >= 0.0, 1.0, -1.0)
    return f, v, np.where(stuck, 0.0, s), it


def _solve_smooth(law, w0: np.ndarray, W: np.ndarray, length: np.ndarray, tol: float, max_iter: int):
    """A bounded, strictly monotone law (tanh): Newton on its inverse.

    With q = f/l and v*(q) the inverse law, F(f) = w0 + W f - v*(f/l) = 0 is the gradient
    of a strictly convex function (W is SPD and v* decreasing), so Newton's method with a
    fraction-to-the-boundary step (|f_k| < l_k K) converges where Newton on q(v*) does
    not (a steep tanh overshoots).
    """
    R = w0.size
    f = np.zeros(R)
    on = length > 1e-12 * length.max(initial=0.0)  # a region of no length carries no force
    if not on.any():
        return f, w0.copy(), np.zeros(R, dtype=bool), 0
    w0_, W_, l_ = w0[on], W[np.ix_(on, on)], length[on]
    g = np.zeros(on.sum())
    bound = l_ * law.K
    scale = np.abs(w0_).max() + law.v_s
    for it in range(1, max_iter + 1):
        v_law, dv = law.inverse(g / l_)
        F = w0_ + W_ @ g - v_law
        if np.abs(F).max() <= 1e3 * tol * scale:
            break
        J = W_ - np.diag(dv / l_)
        step = -np.linalg.solve(J, F)
        room = np.where(step > 0, bound - g, bound + g)  # distance to ±bound along the step
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(np.abs(step) > 0, 0.99 * room / np.abs(step), np.inf)
        g = g + min(1.0, float(limit.min(initial=np.inf))) * step
        g = np.clip(g, -(1.0 - 1e-12) * bound, (1.0 - 1e-12) * bound)  # round-off at the bound
    f[on] = g
    v = w0 + W @ f
    return f, v, np.where(v >= 0.0, 1.0, -1.0), it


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

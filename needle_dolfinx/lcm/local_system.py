"""The local constraints and the friction solved on the factorized tissue matrix.

A step of the tissue solves A Δu = b + G_c μ + G_f f (see
:mod:`needle_dolfinx.dynamics`), where

- G_c μ are the shaft-constraint forces (eq. 6), μ such that G_c^T (u_n + Δu) = d;
- G_f f are the friction point loads (eqs. 15-17), f_k = l_k q(v*_k), with v*_k the
  relative velocity at the end of the step, v_{n+1} = c_1 Δu + v_known (Newmark,
  c_1 = γ/(β Δt)), and the stick-slip law of
  :func:`needle_dolfinx.physics.friction.solve_stick_slip`. Sticking is enforced on
  v_{n+1}: enforcing it at the generalized-α level instead leaves v_{n+1} alternating
  in sign, decaying only by α_f/(1 - α_f) per step.

Both act only on the few dofs T of the region nodes, so with Δu = Δu_0 + A^{-1} Y z
(Y = [G_c G_f], z = [μ; f]) everything reduces to the small matrix P = Y^T A^{-1} Y, built
from the block (A^{-1})_TT of the columns of :mod:`needle_dolfinx.lcm.columns`, computed
once per dof, with the existing factors, when a node joins the chain. The big matrix is
never refactorized (in the spirit of DiMaio & Salcudean's low-rank updates). In serial
the correction goes through the forward half of the Cholesky factor, so that a step
costs one solve.

All indices here are band dofs (:mod:`needle_dolfinx.geometry.band`): the small systems
are identical on every process; under MPI the columns are distributed like the tissue's
vectors, and each entry of (A^{-1})_TT is summed from its owner.

Eliminating μ leaves the friction problem v* = w_0 + W f with W = c_C (P_ff - P_fc P_cc^{-1}
P_cf) (c_1 in place of c_C), symmetric positive definite; then μ, and Δu += A^{-1} Y z.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from needle_dolfinx.lcm.columns import GreensColumns, HalfColumns
from needle_dolfinx.physics.friction import solve_stick_slip


class SPDSolver:
    """Solves with a small symmetric positive semi-definite matrix (the constraints' Schur matrix).

    Cholesky when the matrix is safely definite; otherwise, when two constrained points
    coincide (a crossing point a rounding error away from a vertex that is constrained too),
    the rows are dependent and the pseudo-inverse on the numerical range is used: the
    constraints are consistent, so this is the minimum-norm multiplier that meets them all.
    """

    def __init__(self, P: np.ndarray) -> None:
        self._chol = None
        try:
            c = scipy.linalg.cho_factor(P, check_finite=False)
            d = np.abs(np.diag(c[0]))
            if d.min(initial=np.inf) > 1e-7 * d.max(initial=0.0):
                self._chol = c
        except np.linalg.LinAlgError:
            pass
        if self._chol is None:
            lam, V = np.linalg.eigh(0.5 * (P + P.T))
            keep = lam > 1e-12 * lam.max(initial=0.0)
            self._V, self._inv = V[:, keep], 1.0 / lam[keep]

    def __call__(self, b: np.ndarray) -> np.ndarray:
        if self._chol is not None:
            return scipy.linalg.cho_solve(self._chol, b, check_finite=False)
        y = self._V.T @ b
        return self._V @ (y * self._inv if y.ndim == 1 else y * self._inv[:, None])


class LocalSystem:
    """Shaft constraints and (optionally implicit) friction enforced on each tissue solve.

    Implements the :class:`needle_dolfinx.dynamics.Constraint` protocol.

    Args:
        dyn: the tissue dynamics.
        band: the needle band; ``state`` holds the band arrays u, v, a at t_n.
        state: refreshed by the simulation at the start of every step.
        constraint: the shaft-constraint rows (band dofs), or None.
        friction: the friction loads (geometry of the regions), or None.
        implicit: solve friction implicitly (stick-slip); False leaves it to the explicit
            load hook, as the paper does.
    """

    def __init__(self, dyn, band, state, constraint=None, friction=None, implicit: bool = True) -> None:
        self.dyn, self.band, self.state = dyn, band, state
        self.constraint, self.friction = constraint, friction
        self.implicit = implicit and friction is not None
        # the step works on the forward half of the factor where there is one (serial)
        self.greens = (HalfColumns(dyn, band) if getattr(dyn, "halves", None) is not None
                       else GreensColumns(dyn, band))
        # v_{n+1} = c_1 Δu + k_v v_n + k_a a_n: the update is linear, unit inputs give it.
        self.c_1 = dyn.scheme.update(1.0, 0.0, 0.0)[0]
        self._k_v = dyn.scheme.update(0.0, 1.0, 0.0)[0]
        self._k_a = dyn.scheme.update(0.0, 0.0, 1.0)[0]
        fixed = np.zeros(2 * band.num_blocks, dtype=bool)
        fixed[band.fixed_dofs(dyn.fixed_blocks)] = True
        self._fixed = fixed
        self.mu = np.zeros(0)
        self.iterations = 0
        self._state = np.full(band.num_cells, np.nan)  # last stick-slip state per band cell
        self._m = self._R = 0

    @property
    def active(self) -> bool:
        return self._m + self._R > 0

    def refresh(self) -> None:
        """Rebuild what depends only on the active sets: call when the chain changes.

        The dofs T, their Green's columns, (A^{-1})_TT and the constraint part of the
        Schur matrix stay the same until the next change; only the tip's weights move.
        """
        ci = self.constraint.idx if self.constraint is not None else np.zeros((0, 4), dtype=np.int64)
        fi = (self.friction.rows()[0] if self.implicit and len(self.friction.chain)
              else np.zeros((0, 12), dtype=np.int64))
        self._m, self._R = len(ci), len(fi)
        T, inv = np.unique(np.concatenate([ci.ravel(), fi.ravel()]), return_inverse=True)
        self._T, self._ci = T, ci
        self._sel = self.greens.select(T)
        self._Ainv = self.greens.block(self._sel)  # (A^{-1})_TT
        self._moves = ~self._fixed[T]  # loads on fixed dofs count, but move nothing
        m = self._m
        self._inv_c, self._inv_f = inv[:4 * m], inv[4 * m:]
        self._rows_f = np.repeat(np.arange(self._R), 12)
        self._flat_f = self._inv_f * self._R + self._rows_f  # entries of Y_f, row-major
        Yc = np.zeros((len(T), m))
        if m:
            np.add.at(Yc, (self._inv_c, np.repeat(np.arange(m), 4)), self.constraint.val.ravel())
            Yc[~self._moves] = 0.0
            self._AYc = self._Ainv @ Yc
            self._chol_c = SPDSolver(Yc.T @ self._AYc)
        self._Yc = Yc

    def correct(self, du: np.ndarray, u: np.ndarray):
        """Add A^{-1} Y z to the unconstrained increment in place; return (G_f f, G_c μ) owned.

        ``du`` is the increment as the column class holds it: Δu itself
        (:class:`GreensColumns`) or the forward half F b (:class:`HalfColumns`).
        """
        if self.implicit and len(self.friction.chain) == 0:
            self.friction.reset_observables()
        if not self.active:
            return None, None
        dyn, m, R, T, st = self.dyn, self._m, self._R, self._T, self.state
        du_T = self.greens.restrict(self._sel, du)  # Δu_0 on T, the same on every process
        z_c = np.zeros(m)
        f = np.zeros(R)
        if m:
            r_c = self.constraint.d - (self.constraint.val * st.u[self._ci]).sum(axis=1) - self._Yc.T @ du_T
        if R:
            Yf_full = np.bincount(self._flat_f, weights=self.friction.rows()[1].ravel(),
                                  minlength=len(T) * R).reshape(len(T), R)
            Yf = Yf_full * self._moves[:, None]
            AYf = self._Ainv @ Yf
            v_known = self._k_v * st.v[T] + self._k_a * st.a[T]
            t_next = dyn.t + dyn.scheme.dt
            # v* = w0 + W f once μ is eliminated (v at t_{n+1}, see the module docstring)
            w0 = self.c_1 * (Yf.T @ du_T) + Yf_full.T @ v_known - self.friction.needle.speed(t_next)
            W = self.c_1 * (Yf.T @ AYf)
            if m:
                Pcf = self._AYc.T @ Yf
                S = self._chol_c(Pcf)
                w0 = w0 + self.c_1 * (Pcf.T @ self._chol_c(r_c))
                W = W - self.c_1 * (Pcf.T @ S)
            length = self.friction.segment_lengths()
            cells = self.friction.chain.cells
            f, v_star, state, self.iterations = solve_stick_slip(
                self.friction.law, w0, 0.5 * (W + W.T), length, self._state[cells])
            self._state[cells] = state
            self.friction.set_solution(length, v_star, f)
        if m:
            rhs = r_c - (self._AYc.T @ Yf) @ f if R else r_c
            z_c = self._chol_c(rhs)
            self.mu = z_c
        c_con = self._Yc @ z_c
        c_T = c_con + (Yf @ f if R else 0.0)  # forces on the dofs T that move them
        self.greens.apply(self._sel, c_T, du)
        n = dyn.n_owned
        f_fric = np.zeros(n)
        f_con = np.zeros(n)
        if R:
            self.band.add_to_local(f_fric, T, Yf_full @ f)
        self.band.add_to_local(f_con, T, c_con)
        return f_fric, f_con

"""Shaft constraint (paper eq. 6, R_con): the tissue points on the shaft stay on the needle line.

Every frozen crossing point C = (1 - s) P_a + s P_b of the region chain (eq. 11) is held
on the needle line in the direction normal to the axis, while it slides freely along it
(friction acts there). With n⊥ the unit normal and o a point of the line, one constraint

    g^T u = n⊥·((1 - s) u_a + s u_b) = n⊥·(o - (1 - s) X_a - s X_b) = d

per point, i.e. G^T u_{n+1} = d for the chain. It is imposed with Lagrange multipliers on
the factorized effective matrix A through a small Schur complement, so the big matrix is
never refactorized when the chain changes (in the spirit of DiMaio & Salcudean's low-rank
updates):

    Δu = Δu_0 + Z μ,  Z = A^{-1} G,  (G^T Z) μ = d - G^T (u_n + Δu_0),

and G μ is the constraint force on the tissue. A column of Z costs one solve with the
existing factors and is computed once, when its point joins the chain; the m x m Schur
matrix is refactorized (m is a few tens) when the set changes.

Lifecycle, as in dolfinx_mpc: :meth:`ShaftConstraint.set_points` collects and finalizes
the active set, :meth:`ShaftConstraint.correct` uses it in every solve.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat

#: Ratios closer than this to 0 or 1 name the vertex itself.
VERTEX_TOL = 1e-12


def point_key(a: int, b: int, s: float) -> tuple:
    """A key naming a crossing point independently of how its edge is oriented."""
    if s <= VERTEX_TOL:
        return ("v", int(a))
    if s >= 1.0 - VERTEX_TOL:
        return ("v", int(b))
    return ("e", int(a), int(b), float(s)) if a < b else ("e", int(b), int(a), 1.0 - float(s))


class ShaftConstraint:
    """Shaft points held on the needle line, enforced on a factorized tissue solve.

    Args:
        dyn: the tissue dynamics (its KSP, fixed dofs and layout are used).
        needle: the rigid needle (``origin``, ``normal``).
        X: reference coordinates per dof block, (n_blocks, 2).
    """

    def __init__(self, dyn, needle, X: np.ndarray) -> None:
        self.dyn, self.X = dyn, X
        self.normal, self.origin = needle.normal, needle.origin
        self._fixed = np.zeros(dyn.u.x.array.size, dtype=bool)
        self._fixed[np.concatenate([2 * dyn.fixed_blocks, 2 * dyn.fixed_blocks + 1])] = True
        self._w = fem.Function(dyn.V)
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray, float, np.ndarray]] = {}
        self.keys: list[tuple] = []
        self.solves = 0  # solves spent on columns of Z
        self._set_empty()

    def _set_empty(self) -> None:
        self.idx = np.zeros((0, 4), dtype=np.int64)
        self.val = np.zeros((0, 4))
        self.d = np.zeros(0)
        self.Z = np.zeros((self.dyn.u.x.array.size, 0))
        self._lu = None
        self.mu = np.zeros(0)

    @property
    def active(self) -> bool:
        return len(self.keys) > 0

    def _column(self, a: int, b: int, s: float):
        """(dof indices, coefficients, d, Z column) of one crossing point."""
        idx = np.array([2 * a, 2 * a + 1, 2 * b, 2 * b + 1], dtype=np.int64)
        val = np.concatenate([(1.0 - s) * self.normal, s * self.normal])
        val[self._fixed[idx]] = 0.0  # a fixed dof takes no constraint force
        x_ref = (1.0 - s) * self.X[a] + s * self.X[b]
        d = float(self.normal @ (self.origin - x_ref))
        g = self.dyn._b
        g.array[:] = 0.0
        n_owned = self.dyn.n_owned
        own = idx < n_owned
        np.add.at(g.array, idx[own], val[own])
        self.dyn.ksp.solve(g, compat.petsc_vec(self._w))
        self._w.x.scatter_forward()
        self.solves += 1
        return idx, val, d, self._w.x.array.copy()

    def set_points(self, points: Sequence) -> None:
        """Make ``points`` (objects with a, b, s) the active set: collect and finalize."""
        keys, cols = [], []
        for p in points:
            k = point_key(p.a, p.b, p.s)
            if k in keys:
                continue
            if k not in self._cache:
                self._cache[k] = self._column(p.a, p.b, p.s)
            if not np.any(self._cache[k][1]):
                continue  # entirely on fixed dofs: nothing to hold
            keys.append(k)
            cols.append(self._cache[k])
        self.keys = keys
        if not keys:
            self._set_empty()
            return
        self.idx = np.array([c[0] for c in cols])
        self.val = np.array([c[1] for c in cols])
        self.d = np.array([c[2] for c in cols])
        self.Z = np.column_stack([c[3] for c in cols])
        S = self._gt(self.Z)  # G^T A^{-1} G: symmetric positive definite
        self._lu = scipy.linalg.cho_factor(S)

    def _gt(self, y: np.ndarray) -> np.ndarray:
        """G^T y for y (n_local,) or (n_local, k); each entry summed over owned dofs only."""
        own = self.idx < self.dyn.n_owned
        w = self.val * own
        out = np.einsum("mk,mk...->m...", w, y[self.idx])
        if self.dyn.comm.size > 1:
            out = self.dyn.comm.allreduce(out, op=MPI.SUM)
        return out

    def residual(self, u: np.ndarray) -> np.ndarray:
        """G^T u - d: the distance of each constrained point from the line, m."""
        return self._gt(u) - self.d if self.active else np.zeros(0)

    def correct(self, du: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """Turn Δu_0 into the constrained increment in place; return G μ (owned, N)."""
        if not self.active:
            self.mu = np.zeros(0)
            return None
        self.mu = scipy.linalg.cho_solve(self._lu, -self.residual(u + du))
        du += self.Z @ self.mu
        f_con = np.zeros(self.dyn.n_owned)
        own = self.idx < self.dyn.n_owned
        np.add.at(f_con, self.idx[own], (self.val * self.mu[:, None])[own])
        return f_con

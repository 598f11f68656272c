"""Shaft constraint rows (paper eq. 6, R_con): the tissue points on the shaft stay on the needle line.

Every frozen crossing point C = (1 - s) P_a + s P_b of the region chain (eq. 11) is held
on the needle line in the direction normal to the axis, while it slides freely along it
(friction acts there). With n⊥ the unit normal and o a point of the line, one constraint

    g^T u = n⊥·((1 - s) u_a + s u_b) = n⊥·(o - (1 - s) X_a - s X_b) = d

per point, i.e. G^T u_{n+1} = d for the chain. :class:`ShaftConstraint` keeps the rows of
G for the active set; :mod:`needle_dolfinx.lcm.local_system` enforces them on the solve.

Lifecycle, as in dolfinx_mpc: :meth:`ShaftConstraint.set_points` collects and finalizes
the active set when the chain changes; the rows are then used in every solve.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from needle_dolfinx.numerics.kernels import jit

#: Ratios closer than this to 0 or 1 name the vertex itself.
VERTEX_TOL = 1e-12


def point_key(a: int, b: int, s: float) -> tuple:
    """A key naming a crossing point independently of how its edge is oriented."""
    if s <= VERTEX_TOL:
        return ("v", int(a))
    if s >= 1.0 - VERTEX_TOL:
        return ("v", int(b))
    return ("e", int(a), int(b), float(s)) if a < b else ("e", int(b), int(a), 1.0 - float(s))


@jit
def _max_residual(idx, val, d, u):
    out = 0.0
    for k in range(d.size):
        r = -d[k]
        for j in range(4):
            r += val[k, j] * u[idx[k, j]]
        out = max(out, abs(r))
    return out


class ShaftConstraint:
    """The rows of G^T u = d for the chain's crossing points.

    Args:
        normal: unit normal n⊥ of the needle axis, (2,).
        origin: a point o of the needle line, (2,).
        X: reference coordinates per dof block, (n_blocks, 2).
        fixed_dofs: unrolled dofs held by Dirichlet conditions (they take no constraint force).
    """

    def __init__(self, normal: np.ndarray, origin: np.ndarray, X: np.ndarray,
                 fixed_dofs: np.ndarray) -> None:
        self.normal, self.origin, self.X = np.asarray(normal), np.asarray(origin), X
        self._fixed = set(int(d) for d in fixed_dofs)
        self.keys: list[tuple] = []
        self.idx = np.zeros((0, 4), dtype=np.int64)
        self.val = np.zeros((0, 4))
        self.d = np.zeros(0)
        self.finalized = True

    def __len__(self) -> int:
        return len(self.keys)

    def set_points(self, points: Sequence) -> None:
        """Make ``points`` (objects with a, b, s) the active set: collect and finalize."""
        keys, idx, val, d = [], [], [], []
        for p in points:
            k = point_key(p.a, p.b, p.s)
            if k in keys:
                continue
            i = np.array([2 * p.a, 2 * p.a + 1, 2 * p.b, 2 * p.b + 1], dtype=np.int64)
            g = np.concatenate([(1.0 - p.s) * self.normal, p.s * self.normal])
            g[[int(j) in self._fixed for j in i]] = 0.0
            if not np.any(g):
                continue  # entirely on fixed dofs: nothing to hold
            keys.append(k)
            idx.append(i)
            val.append(g)
            x_ref = (1.0 - p.s) * self.X[p.a] + p.s * self.X[p.b]
            d.append(float(self.normal @ (self.origin - x_ref)))
        self.keys = keys
        self.idx = np.array(idx, dtype=np.int64).reshape(-1, 4)
        self.val = np.array(val).reshape(-1, 4)
        self.d = np.array(d)

    def max_residual(self, u: np.ndarray) -> float:
        """max |G^T u - d| over the points (0 without points), m."""
        return float(_max_residual(self.idx, self.val, self.d, u))

    def residual(self, u: np.ndarray) -> np.ndarray:
        """G^T u - d: the signed distance of each constrained point from the line, m."""
        return (self.val * u[self.idx]).sum(axis=1) - self.d

"""Shaft constraint rows (paper eq. 6, R_con): the tissue points on the shaft stay on the needle line.

Every frozen crossing point C = (1 - s) P_a + s P_b of the region chain (eq. 11) is held
on the needle line in the direction normal to the axis, while it slides freely along it
(friction acts there). With n⊥ the unit normal and o a point of the line, one constraint

    g^T u = n⊥·((1 - s) u_a + s u_b) = n⊥·(o - (1 - s) X_a - s X_b) = d

per point, i.e. G^T u_{n+1} = d for the chain. :class:`ShaftConstraint` keeps the rows of
G for the active set; :mod:`needle_dolfinx.lcm.local_system` enforces them on the solve.

The target of a point is its own g^T u when it is frozen: the trace put it on the line
then, in the current coordinates, so holding it there is the equation above. The right-hand
side n⊥·(o - X_C) says the same in exact arithmetic, but evaluated from the absolute
coordinates it carries their rounding, ~1 ulp of |X| (7e-18 m at 40 mm), and the first
solve would pull the point on the line by that much. That is harmless for one point but
not for the nearly dependent rows of points a small ε h apart (a needle passing near a
vertex, see :mod:`needle_dolfinx.lcm.local_system`): their difference constrains the
tissue's normal displacement gradient across the sliver cells, and its target is the
difference of the two right-hand sides over ε. On the paper's scene (ε = 1.4e-4) a random
7e-18 m on the targets of new points changed bottom_force_x by 7e-8 of its range when the
tip passed that vertex (t = 0.448 s), where a run on 3 processes differed from the serial
one by 1.9e-8 (there X + u, from which the trace freezes the points, differs in its last
bits). The line's form is kept for the residual (:meth:`ShaftConstraint.residual`), the
points' distance from the line: ~1e-17 m, the rounding of the trace, as the points are no
longer pulled on the line by it.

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
        self.d_line = np.zeros(0)
        self.finalized = True

    def __len__(self) -> int:
        return len(self.keys)

    def set_points(self, points: Sequence, u: np.ndarray | None = None) -> None:
        """Make ``points`` (objects with a, b, s) the active set: collect and finalize.

        Args:
            points: the frozen crossing points of the chain, in order.
            u: the displacement (unrolled, the numbering of ``X``) in which the new points
                were found on the line: each new point is held at its g^T u (see the
                module docstring). None: at n⊥·(o - X_C). Points already active keep
                their target.
        """
        held = dict(zip(self.keys, self.d))
        keys, idx, val, d, d_line = [], [], [], [], []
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
            d_line.append(float(self.normal @ (self.origin - x_ref)))
            if k in held:
                d.append(held[k])
            elif u is None:
                d.append(d_line[-1])
            else:
                d.append(float((g * u[i]).sum()))  # as G^T u is summed in the solve
        self.keys = keys
        self.idx = np.array(idx, dtype=np.int64).reshape(-1, 4)
        self.val = np.array(val).reshape(-1, 4)
        self.d = np.array(d)
        self.d_line = np.array(d_line)

    def max_residual(self, u: np.ndarray) -> float:
        """max |G^T u - d| over the points (0 without points), m."""
        return float(_max_residual(self.idx, self.val, self.d_line, u))

    def residual(self, u: np.ndarray) -> np.ndarray:
        """G^T u - n⊥·(o - X_C): the signed distance of each constrained point from the line, m."""
        return (self.val * u[self.idx]).sum(axis=1) - self.d_line

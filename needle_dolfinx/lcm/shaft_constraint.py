"""Shaft constraint rows (paper eq. 6, R_con): the tissue points on the shaft stay on the needle line.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.shaft_constraint`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from needle_dolfinx.geometry.tip3d import MeshPoint
from needle_dolfinx.numerics.kernels import jit

#: Ratios closer than this to 0 or 1 name the vertex itself.
VERTEX_TOL = 1e-12

#: A new point farther from the needle line than this fraction of the band's extent is
#: held on the line, not where it is (the trace's rounding and its vertex snapping,
#: tip.DEFAULT_TOL h_min, are far below it).
OFF_LINE = 1e-9


def point_key(a: int, b: int, s: float) -> tuple:
    """A key naming a crossing point independently of how its edge is oriented."""
    if s <= VERTEX_TOL:
        return ("v", int(a))
    if s >= 1.0 - VERTEX_TOL:
        return ("v", int(b))
    return ("e", int(a), int(b), float(s)) if a < b else ("e", int(b), int(a), 1.0 - float(s))


def point_rows(p) -> tuple[tuple, list, list]:
    """(key, blocks, weights) of a frozen crossing point: a 2D edge point (a, b, s) or a 3D
    :class:`needle_dolfinx.geometry.tip3d.MeshPoint` (1-3 blocks with their weights)."""
    if isinstance(p, MeshPoint):
        return ("p",) + tuple(p.key), list(p.blocks), list(p.weights)
    return point_key(p.a, p.b, p.s), [p.a, p.b], [1.0 - p.s, p.s]


@jit
def _max_residual(idx, val, d, u):
    out = 0.0
    for k in range(d.size):
        r = -d[k]
        for j in range(idx.shape[1]):
            r += val[k, j] * u[idx[k, j]]
        out = max(out, abs(r))
    return out


class ShaftConstraint:
    """The rows of G^T u = d for the chain's crossing points.

    In 2D one row per point (the normal n⊥ of the axis); in 3D two rows per point, one for
    each of two orthonormal normals of the axis (eq. 6 in both normal directions). A row
    has (nodes per point) x dim entries: 2 x 2 in 2D (an edge), 3 x 3 in 3D (a face; an
    edge or vertex point pads with zero weights on its first block).

    Args:
        normal: unit normal(s) of the needle axis: (2,) in 2D, (k, dim) in general.
        origin: a point o of the needle line, (dim,).
        X: reference coordinates per dof block, (n_blocks, dim).
        fixed_dofs: unrolled dofs held by Dirichlet conditions (they take no constraint force).
    """

    def __init__(self, normal: np.ndarray, origin: np.ndarray, X: np.ndarray,
                 fixed_dofs: np.ndarray) -> None:
        normals = np.atleast_2d(np.asarray(normal, dtype=float))
        self.normals = normals
        self.normal = normals[0]
        self.origin, self.X = np.asarray(origin), X
        self.dim = normals.shape[1]
        #: blocks per point row: an edge's 2 in 2D, a face's 3 in 3D
        self.point_blocks = self.dim
        self.entries = self.point_blocks * self.dim
        self._fixed = set(int(d) for d in fixed_dofs)
        self._off_line = OFF_LINE * (float(np.ptp(X, axis=0).max()) if len(X) else 1.0)
        self.keys: list[tuple] = []
        self.idx = np.zeros((0, self.entries), dtype=np.int64)
        self.val = np.zeros((0, self.entries))
        self.d = np.zeros(0)
        self.d_line = np.zeros(0)
        #: the index in ``points`` of each row's point (:meth:`set_points`)
        self.point_index = np.zeros(0, dtype=np.int64)
        #: each row's normal, (m, dim), and its index among its point's normals
        self.row_normals = np.zeros((0, self.dim))
        self.normal_index = np.zeros(0, dtype=np.int64)
        #: the rows whose point was off the line when it joined and is moved onto it (their
        #: forces do work in the next solve); cleared by the LCM at the end of the step
        self.pulled = np.zeros(0, dtype=bool)
        self.finalized = True

    def __len__(self) -> int:
        return len(self.keys)

    def set_points(self, points: Sequence, u: np.ndarray | None = None,
                   normals: np.ndarray | None = None, fresh=(), on_line: bool = True) -> None:
        """Make ``points`` (2D edge points with a, b, s; 3D MeshPoints) the active set:
        collect and finalize.

        Args:
            points: the frozen crossing points of the chain, in order.
            u: the displacement (unrolled, the numbering of ``X``) in which the new points
                were found on the line: each new point is held at its g^T u (see the
                module docstring). None: at n⊥·(o - X_C). Points already active keep
                their target.
            normals: each point's own normals, (len(points), dim - 1, dim) (a bending
                needle's, where the point sits on it); None: the axis' normals.
            fresh: point keys whose targets are taken anew from ``u`` (their normals changed).
            on_line: the points are on the needle line (its crossings); False: nodes of the
                needle's volume (:class:`~needle_dolfinx.lcm.shaft_nodes.ShaftNodes`), each
                held at its offset from the axis where it joined (G^T u then; its own
                reference for :meth:`residual`).
        """
        held = dict(zip(self.keys, self.d))
        for key in list(held):
            if (key if len(self.normals) == 1 else key[0]) in fresh:
                del held[key]
        dim, nb = self.dim, self.point_blocks
        one = len(self.normals) == 1
        seen: set = set()
        keys, idx, val, d, d_line, pulled, rows_of, row_normals, which = [], [], [], [], [], [], [], [], []
        for p_i, p in enumerate(points):
            pk, blocks, weights = point_rows(p)
            if pk in seen:
                continue
            seen.add(pk)
            pad = nb - len(blocks)
            blocks, weights = blocks + [blocks[0]] * pad, weights + [0.0] * pad
            i = np.array([dim * b + c for b in blocks for c in range(dim)], dtype=np.int64)
            x_ref = weights[0] * self.X[blocks[0]]
            for b, w in zip(blocks[1:], weights[1:]):
                x_ref = x_ref + w * self.X[b]
            for j, normal in enumerate(self.normals if normals is None else normals[p_i]):
                k = pk if one else (pk, j)
                g = np.concatenate([w * normal for w in weights])
                g[[int(q) in self._fixed for q in i]] = 0.0
                if not np.any(g):
                    continue  # entirely on fixed dofs: nothing to hold
                keys.append(k)
                idx.append(i)
                val.append(g)
                rows_of.append(p_i)
                row_normals.append(normal)
                which.append(j)
                d_line.append(float(normal @ (self.origin - x_ref)))
                off = False
                if not on_line:
                    d.append(held[k] if k in held else
                             float((g * u[i]).sum()) if u is not None else 0.0)
                    d_line[-1] = d[-1]
                elif k in held:
                    d.append(held[k])
                elif u is None:
                    d.append(d_line[-1])
                else:
                    held_at = float((g * u[i]).sum())  # as G^T u is summed in the solve
                    # (a bending needle's points are held where they were found: no line)
                    off = normals is None and abs(held_at - d_line[-1]) > self._off_line
                    d.append(d_line[-1] if off else held_at)
                pulled.append(off)
        self.keys = keys
        self.idx = np.array(idx, dtype=np.int64).reshape(-1, self.entries)
        self.val = np.array(val).reshape(-1, self.entries)
        self.d = np.array(d)
        self.d_line = np.array(d_line)
        self.point_index = np.array(rows_of, dtype=np.int64)
        self.row_normals = np.array(row_normals).reshape(-1, self.dim)
        self.normal_index = np.array(which, dtype=np.int64)
        self.pulled = np.array(pulled, dtype=bool)

    def max_residual(self, u: np.ndarray) -> float:
        """max |G^T u - d| over the points (0 without points), m."""
        return float(_max_residual(self.idx, self.val, self.d_line, u))

    def residual(self, u: np.ndarray) -> np.ndarray:
        """G^T u - n⊥·(o - X_C): the signed distance of each constrained point from the line
        along each normal, m."""
        return (self.val * u[self.idx]).sum(axis=1) - self.d_line

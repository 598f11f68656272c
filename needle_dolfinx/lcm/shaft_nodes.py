"""The shaft spread over the needle's radius: the band nodes within r of the axis, behind the tip.

The needle's volume in the tissue, resolved by the nodes it holds, instead of the points
on its line (eq. 6 and eqs. 12-17 on a line have no capacity in 3D); or, where the mesh
has the surface at r (the 3D cylinder's tube), the nodes of that surface. More in
docs/design.md, "The shaft over the needle's radius".
"""
from __future__ import annotations

import math

import numpy as np

from needle_dolfinx.geometry.tip import EdgePoint
from needle_dolfinx.geometry.tip3d import MeshPoint

__all__ = ["ShaftNodes", "lumped_volumes"]

#: Nodes farther from the axis than radius (1 + RADIUS_TOL) are outside the needle.
RADIUS_TOL = 1e-9


def lumped_volumes(cells: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Each node's share of the measure of its simplices, |cell| / (k + 1) a vertex: the
    volume (2D: area) of triangles or tetrahedra, the area of triangles in 3D.

    Args:
        cells: (nc, k + 1) vertex blocks of simplices of dimension k <= d.
        X: (nb, d) reference coordinates.

    Returns:
        (nb,) lumped measures, m^k (0 for a node in no cell).
    """
    k = cells.shape[1] - 1
    edges = X[cells[:, 1:]] - X[cells[:, :1]]  # (nc, k, d)
    if k == X.shape[1]:
        vol = np.abs(np.linalg.det(edges)) / math.factorial(k)
    else:  # the Gram determinant of the edges
        vol = np.sqrt(np.abs(np.linalg.det(edges @ edges.transpose(0, 2, 1)))) / math.factorial(k)
    out = np.zeros(len(X))
    np.add.at(out, cells.ravel(), np.repeat(vol / (k + 1), k + 1))
    return out


class ShaftNodes:
    """The nodes of the needle's volume in the tissue: lateral offset <= r, behind the tip.

    A node whose reference offset from the axis is at most the radius belongs to the shaft
    while its current axial coordinate (x_i - o)·n is at most the tip's depth (and the tip
    is in the tissue). Its share of the shaft is its lumped volume over the set's. With the
    shaft's surface (``surface``, the tube at r) the candidates are that surface's nodes
    instead, each sharing by its lumped area: a traction on the surface, the core free.

    Args:
        X: reference coordinates of the band's blocks, (nb, dim).
        cells: the band's cells, (nc, dim + 1).
        origin: N_C's reference position o, (dim,).
        n: the unit axis, (dim,).
        radius: the needle's radius r, m.
        fixed_dofs: band dofs held by Dirichlet conditions: a node fixed in every
            direction is not held again.
        surface: (nf, dim) blocks of the shaft surface's facets (triangles in 3D), or
            None: the nodes within the radius.

    Note:
        Raises ValueError if no node lies within the radius (the mesh's path size must be
        below it) or on the surface.
    """

    def __init__(self, X: np.ndarray, cells: np.ndarray, origin: np.ndarray, n: np.ndarray,
                 radius: float, fixed_dofs: np.ndarray, surface: np.ndarray | None = None) -> None:
        self.X, self.origin, self.n = X, np.asarray(origin, float), np.asarray(n, float)
        self.radius = float(radius)
        self.dim = X.shape[1]
        rel = X - self.origin
        along = rel @ self.n
        offset = np.linalg.norm(rel - along[:, None] * self.n, axis=1)
        fixed = np.zeros(self.dim * len(X), dtype=bool)
        fixed[np.asarray(fixed_dofs, dtype=np.int64)] = True
        free = ~fixed.reshape(-1, self.dim).all(axis=1)
        if surface is None:
            inside = offset <= self.radius * (1.0 + RADIUS_TOL)
            measure = lumped_volumes(cells, X)
        else:
            inside = np.zeros(len(X), dtype=bool)
            inside[np.asarray(surface, dtype=np.int64).ravel()] = True
            measure = lumped_volumes(np.asarray(surface, dtype=np.int64), X)
        #: the blocks that can belong to the shaft, ascending
        self.candidates = np.flatnonzero(inside & free)
        if self.candidates.size == 0:
            where = "within" if surface is None else "on the shaft's surface at"
            raise ValueError(f"ShaftNodes: no node {where} the needle's radius {self.radius!r} m of its axis")
        #: each candidate's reference offset from the axis, m
        self.offsets = offset[self.candidates]
        self._volume = measure[self.candidates]
        #: the blocks on the shaft now, ascending, and their shares (summing to 1)
        self.blocks = np.zeros(0, dtype=np.int64)
        self.shares = np.zeros(0)

    def __len__(self) -> int:
        return len(self.blocks)

    def update(self, x: np.ndarray, depth: float, inside: bool) -> bool:
        """The set for the current coordinates x (nb, dim) and the tip's depth, m.

        Args:
            x: current coordinates of the band's blocks.
            depth: the tip's depth along the axis from o, m.
            inside: whether the tip is in the tissue (the chain has regions).

        Returns:
            Whether the set changed.
        """
        c = self.candidates
        if inside:
            keep = (x[c] - self.origin) @ self.n <= depth
            blocks = c[keep]
        else:
            keep, blocks = None, c[:0]
        if np.array_equal(blocks, self.blocks):
            return False
        self.blocks = blocks
        vol = self._volume[keep] if keep is not None else self._volume[:0]
        self.shares = vol / vol.sum() if vol.size else vol
        return True

    def points(self) -> list:
        """The shaft's nodes as crossing points of one block (a vertex), for the shaft rows."""
        if self.dim == 2:
            return [EdgePoint(int(b), int(b), 0.0) for b in self.blocks]
        return [MeshPoint((int(b),), (1.0,)) for b in self.blocks]

"""A force spread along a segment of the tissue mesh: the P1 shape functions integrated
along it (a consistent line load), not lumped at the point where the segment starts.

The tissue's share of a flexible needle's cutting force is such a load ahead of the tip: at
a point inside a triangle the P1 response to an axial push has a lateral part set by the
cell's shape, which drives the path (docs/design.md, "Flexible needle").
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.geometry.tip import DEFAULT_TOL, trace
from needle_dolfinx.geometry.topology import CellTopology

__all__ = ["segment_weights"]

#: Two Gauss points integrate a shape function times the linear weight exactly.
_GAUSS = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))


def _crossings(topo: CellTopology, x: np.ndarray, cell: int, p, d, length: float, tol: float):
    """The trace from p along d over ``length`` in 2D, shortened (halved, at most 6 times)
    where the segment leaves the local mesh; (crossings, the length covered)."""
    for _ in range(7):
        try:
            return trace(topo, x, np.asarray(p, dtype=float), np.asarray(d, dtype=float), 0.0, int(cell), length,
                         tol), length
        except ValueError:
            length *= 0.5
    return [], 0.0


def segment_weights(topo: CellTopology, x: np.ndarray, cell: int, p, direction, length: float,
                    tol: float = DEFAULT_TOL) -> tuple[np.ndarray, np.ndarray, float]:
    """a_i = ∫_0^ℓ N_i(p + s d) w(s) ds with w(s) = 2 (ℓ - s) / ℓ² (Σ a_i = 1: a unit force
    falling linearly from the segment's start to zero at its end).

    Args:
        topo: the 2D mesh topology.
        x: (n_blocks, 2) current coordinates.
        cell: the cell holding p.
        p: (2,) the start, m.
        direction: (2,) unit direction.
        length: ℓ, m.
        tol: the trace's relative tolerance.

    Returns:
        (blocks (k,), weights (k,), ℓ covered): ℓ shortened where the segment leaves the
        local mesh; all at p (its barycentric coordinates in ``cell``) when ℓ is 0.
    """
    xs, ell = _crossings(topo, x, cell, p, direction, length, tol)
    cl = topo.cell_list
    p = np.asarray(p, dtype=float)
    d = np.asarray(direction, dtype=float)
    if not xs or not ell > 0.0:
        blocks = np.asarray(cl[int(cell)], dtype=np.int64)
        lam = np.asarray(_bary(x, blocks, p))
        return blocks, lam / lam.sum(), 0.0
    out: dict = {}
    for cr in xs:
        s0, s1 = max(cr.t_in, 0.0), min(cr.t_out, ell)
        if s1 <= s0:
            continue
        blocks = cl[cr.cell]
        for g in _GAUSS:
            s = s0 + g * (s1 - s0)
            wq = 0.5 * (s1 - s0) * 2.0 * (ell - s) / ell ** 2
            for b, lam in zip(blocks, _bary(x, np.asarray(blocks), p + s * d)):
                out[b] = out.get(b, 0.0) + wq * lam
    keys = np.array(sorted(out), dtype=np.int64)
    a = np.array([out[k] for k in keys.tolist()])
    return keys, a / a.sum(), ell


def _bary(x: np.ndarray, blocks: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of p in the triangle of ``blocks`` (current coordinates)."""
    a, b, c = x[blocks[0]], x[blocks[1]], x[blocks[2]]
    T = np.array([[b[0] - a[0], c[0] - a[0]], [b[1] - a[1], c[1] - a[1]]])
    l1, l2 = np.linalg.solve(T, p - a)
    return np.array([1.0 - l1 - l2, l1, l2])

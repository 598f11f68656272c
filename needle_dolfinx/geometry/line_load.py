"""A force spread along a segment of the tissue mesh: the P1 shape functions integrated
along it (a consistent line load), not lumped at the point where the segment starts.

The tissue's share of a flexible needle's cutting force is such a load ahead of the tip: at
a point inside a triangle the P1 response to an axial push has a lateral part set by the
cell's shape, which drives the path (docs/design.md, "Flexible needle").
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.geometry.tip import DEFAULT_TOL, bary1, trace
from needle_dolfinx.geometry.tip3d import trace3d
from needle_dolfinx.geometry.topology import CellTopology

__all__ = ["segment_weights"]

#: Two Gauss points integrate a shape function times the linear weight exactly.
_GAUSS = (0.5 - 0.5 / 3.0 ** 0.5, 0.5 + 0.5 / 3.0 ** 0.5)


def _crossings(topo: CellTopology, x: np.ndarray, cell: int, p, d, length: float, tol: float):
    """The trace from p along d over ``length`` (2D or 3D), shortened (halved, at most 6
    times) where the segment leaves the local mesh; (crossings, the length covered)."""
    p, d = np.asarray(p, dtype=float), np.asarray(d, dtype=float)
    for _ in range(7):
        try:
            if x.shape[1] == 2:
                return list(trace(topo, x, p, d, 0.0, int(cell), length, tol)), length
            return list(trace3d(topo, x, p, d, 0.0, int(cell), length, tol)), length
        except ValueError:
            length *= 0.5
    return [], 0.0


def segment_weights(topo: CellTopology, x: np.ndarray, cell: int, p, direction, length: float,
                    tol: float = DEFAULT_TOL) -> tuple[np.ndarray, np.ndarray, float]:
    """a_i = ∫_0^ℓ N_i(p + s d) w(s) ds with w(s) = 2 (ℓ - s) / ℓ² (Σ a_i = 1: a unit force
    falling linearly from the segment's start to zero at its end).

    Args:
        topo: the mesh topology (triangles or tetrahedra).
        x: (n_blocks, d) current coordinates.
        cell: the cell holding p.
        p: (d,) the start, m.
        direction: (d,) unit direction.
        length: ℓ, m.
        tol: the trace's relative tolerance.

    Returns:
        (blocks (k,), weights (k,), ℓ covered): ℓ shortened where the segment leaves the
        local mesh; all at p (its barycentric coordinates in ``cell``) when ℓ is 0.
    """
    xs, ell = _crossings(topo, x, cell, p, direction, length, tol)
    cl = topo.cell_list
    dim = x.shape[1]
    pc = [float(c) for c in np.asarray(p, dtype=float)[:dim]]
    dc = [float(c) for c in np.asarray(direction, dtype=float)[:dim]]
    if not xs or not ell > 0.0:
        pairs = sorted(zip(cl[int(cell)], bary1(x, cl[int(cell)], pc)))
        lam = np.array([w for _, w in pairs])
        return np.array([b for b, _ in pairs], dtype=np.int64), lam / lam.sum(), 0.0
    out: dict = {}
    for cr in xs:
        s0, s1 = max(cr.t_in, 0.0), min(cr.t_out, ell)
        if s1 <= s0:
            continue
        blocks = cl[cr.cell]
        for g in _GAUSS:
            s = s0 + g * (s1 - s0)
            wq = (s1 - s0) * (ell - s) / (ell * ell)  # ½ (s1 - s0) w(s)
            for b, lam in zip(blocks, bary1(x, blocks, [c0 + s * c1 for c0, c1 in zip(pc, dc)])):
                out[b] = out.get(b, 0.0) + wq * lam
    keys = sorted(out)
    a = np.array([out[k] for k in keys])
    return np.array(keys, dtype=np.int64), a / a.sum(), ell

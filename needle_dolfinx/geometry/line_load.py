"""A force spread along a segment of the tissue mesh: the P1 shape functions integrated
along it (a consistent line load), not lumped at the point where the segment starts.

The tissue's share of a flexible needle's cutting force is such a load ahead of the tip: at
a point inside a triangle the P1 response to an axial push has a lateral part set by the
cell's shape, which drives the path (docs/design.md, "Flexible needle").
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.geometry.tip import DEFAULT_TOL, bary1, trace
from needle_dolfinx.geometry.topology import CellTopology

__all__ = ["segment_weights"]

#: Two Gauss points integrate a shape function times the linear weight exactly.
_GAUSS = (0.5 - 0.5 / 3.0 ** 0.5, 0.5 + 0.5 / 3.0 ** 0.5)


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
    px, py = (float(c) for c in np.asarray(p, dtype=float)[:2])
    dx, dy = (float(c) for c in np.asarray(direction, dtype=float)[:2])
    if not xs or not ell > 0.0:
        pairs = sorted(zip(cl[int(cell)], bary1(x, cl[int(cell)], [px, py])))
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
            for b, lam in zip(blocks, bary1(x, blocks, [px + s * dx, py + s * dy])):
                out[b] = out.get(b, 0.0) + wq * lam
    keys = sorted(out)
    a = np.array([out[k] for k in keys])
    return np.array(keys, dtype=np.int64), a / a.sum(), ell

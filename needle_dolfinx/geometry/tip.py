"""Needle-tip location (paper eq. 7) and tracing of the needle line through the mesh.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.tip`.
"""
from __future__ import annotations

import math
from typing import List, NamedTuple, Optional, Tuple

import numpy as np

from needle_dolfinx.geometry.topology import CellTopology

__all__ = [
    "DEFAULT_TOL", "EdgePoint", "Crossing", "barycentric", "bary1", "locate", "locate_global",
    "enter_cell_at_vertex", "trace",
]

DEFAULT_TOL = 1e-10


class EdgePoint(NamedTuple):
    """A point on the mesh edge from block ``a`` to block ``b``: (1 - s) x_a + s x_b (eq. 11).

    ``a`` and ``b`` are dof-block ids (rows of ``x``), not cell-local vertex numbers. A
    mesh vertex v is written with s = 0 on an edge leaving v.
    """

    a: int
    b: int
    s: float

    def position(self, x: np.ndarray) -> np.ndarray:
        """Coordinates (2,) of the point in the configuration ``x`` (n_blocks, 2)."""
        return (1.0 - self.s) * x[self.a] + self.s * x[self.b]

    def position_list(self, x: np.ndarray) -> list:
        """Same as :meth:`position`, as a list (cheap for per-step use)."""
        s = self.s
        r = 1.0 - s
        return [r * pa + s * pb for pa, pb in zip(x[self.a].tolist(), x[self.b].tolist())]

    @property
    def is_vertex(self) -> bool:
        """True if the point is a mesh vertex (s = 0 or 1)."""
        return self.s == 0.0 or self.s == 1.0

    @property
    def blocks(self) -> tuple:
        """The blocks the point is a combination of (the edge's two ends)."""
        return (self.a, self.b)

    @property
    def weights(self) -> tuple:
        """The point's weights on :attr:`blocks`: (1 - s, s) (eq. 11)."""
        return (1.0 - self.s, self.s)

    @property
    def key(self) -> tuple:
        """The same point however its edge is named (a vertex by itself)."""
        if self.s == 0.0:
            return ("v", self.a)
        if self.s == 1.0:
            return ("v", self.b)
        if self.a < self.b:
            return ("e", self.a, self.b, self.s)
        return ("e", self.b, self.a, 1.0 - self.s)


class Crossing(NamedTuple):
    """One cell crossed by the needle line.

    Attributes:
        cell: the cell.
        entry: where the line enters the cell (an edge point of the cell).
        exit: where it leaves the cell.
        t_in: line parameter of ``entry`` (its projection on the axis).
        t_out: line parameter of ``exit``.
    """

    cell: int
    entry: EdgePoint
    exit: EdgePoint
    t_in: float
    t_out: float


# ---------------------------------------------------------------------- eq. 7
def barycentric(x: np.ndarray, cells: np.ndarray, c, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of points in cells from signed areas / volumes (eq. 7).

    λ_k is the signed measure of the cell with vertex k replaced by the point, over the
    cell's: twice the areas of the sub-triangles (eq. 7) in 2D, six times the volumes of
    the sub-tetrahedra in 3D (:func:`_sub_measures`).

    Args:
        x: (n_blocks, d) current coordinates.
        cells: (ncells, d + 1) positively oriented cells (``CellTopology.cells``).
        c: a cell id, or an array (N,) of cell ids.
        p: a point (d,), or points (N, d) (one per cell of ``c``, or broadcast).

    Returns:
        (d + 1,) or (N, d + 1): coordinates summing to 1; all >= 0 inside.
    """
    d = x[cells[c]] - np.asarray(p, dtype=float)[..., None, :]  # vertices relative to p
    lam = _sub_measures(d)
    return lam / lam.sum(axis=-1, keepdims=True)


def _sub_measures(d: np.ndarray) -> np.ndarray:
    """Signed measures of the sub-simplices (p, other vertices), p at the origin.

    Args:
        d: (..., d + 1, d) the cells' vertices relative to the point.
    """
    if d.shape[-1] == 2:
        # Eq. 7 with the tip moved to the origin: twice the area of (p, P_j, P_m), etc.
        return (d[..., [1, 2, 0], 0] * d[..., [2, 0, 1], 1]
                - d[..., [1, 2, 0], 1] * d[..., [2, 0, 1], 0])
    d0, d1, d2, d3 = d[..., 0, :], d[..., 1, :], d[..., 2, :], d[..., 3, :]

    def det(a, b, cc):
        return np.einsum("...i,...i->...", a, np.cross(b, cc))

    # 3D eq. 7: λ_0 ∝ det(d_1, d_2, d_3), λ_1 ∝ -det(d_0, d_2, d_3), ...
    return np.stack([det(d1, d2, d3), -det(d0, d2, d3), det(d0, d1, d3), -det(d0, d1, d2)],
                    axis=-1)


def _bary_tri(x: np.ndarray, cell: list, p: list) -> tuple:
    """Scalar eq. 7 for one triangle (fast path: plain floats)."""
    i, j, m = cell
    xa, ya = x[i].tolist()
    xb, yb = x[j].tolist()
    xc, yc = x[m].tolist()
    px, py = p[0], p[1]
    ax, ay = xa - px, ya - py
    bx, by = xb - px, yb - py
    cx, cy = xc - px, yc - py
    li = bx * cy - by * cx
    lj = cx * ay - cy * ax
    lm = ax * by - ay * bx
    tot = li + lj + lm
    if tot <= 0.0:  # inverted or degenerate cell: no meaningful coordinates
        return -math.inf, -math.inf, -math.inf
    return li / tot, lj / tot, lm / tot


def _bary_tet(x: np.ndarray, cell: list, p: list) -> tuple:
    """Scalar 3D eq. 7 for one tetrahedron (fast path: plain floats)."""
    i, j, k, m = cell
    ax, ay, az = x[i].tolist()
    bx, by, bz = x[j].tolist()
    cx, cy, cz = x[k].tolist()
    dx, dy, dz = x[m].tolist()
    px, py, pz = p[0], p[1], p[2]
    ax, ay, az = ax - px, ay - py, az - pz
    bx, by, bz = bx - px, by - py, bz - pz
    cx, cy, cz = cx - px, cy - py, cz - pz
    dx, dy, dz = dx - px, dy - py, dz - pz
    # cross products shared by the four minors
    cd = (cy * dz - cz * dy, cz * dx - cx * dz, cx * dy - cy * dx)
    bd = (by * dz - bz * dy, bz * dx - bx * dz, bx * dy - by * dx)
    bc = (by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx)
    l0 = bx * cd[0] + by * cd[1] + bz * cd[2]
    l1 = -(ax * cd[0] + ay * cd[1] + az * cd[2])
    l2 = ax * bd[0] + ay * bd[1] + az * bd[2]
    l3 = -(ax * bc[0] + ay * bc[1] + az * bc[2])
    tot = l0 + l1 + l2 + l3
    if tot <= 0.0:  # inverted or degenerate cell
        return -math.inf, -math.inf, -math.inf, -math.inf
    return l0 / tot, l1 / tot, l2 / tot, l3 / tot


#: The scalar eq. 7 of one cell, by the dimension: ``BARY1[d](x, cell, p)`` with x the
#: current coordinates, cell its d + 1 blocks and p the point as a list.
BARY1 = {2: _bary_tri, 3: _bary_tet}


def bary1(x: np.ndarray, cell: list, p: list) -> tuple:
    """Barycentric coordinates of point ``p`` in one cell (scalar eq. 7, either dimension).

    Args:
        x: (n_blocks, d) current coordinates.
        cell: the cell's d + 1 blocks.
        p: the point's d coordinates.

    Returns:
        d + 1 coordinates (all -inf for an inverted or degenerate cell).
    """
    return BARY1[len(cell) - 1](x, cell, p)


# ---------------------------------------------------------------------- location
def locate_global(topo: CellTopology, x: np.ndarray, p: np.ndarray,
                  tol: float = DEFAULT_TOL) -> Tuple[int, Optional[np.ndarray]]:
    """Vectorized search of all cells (the fallback of :func:`locate`).

    Among the cells containing ``p`` (smallest barycentric coordinate >= -tol) it returns
    the one where ``p`` is deepest inside, so the answer is deterministic on facets, edges
    and vertices.

    Returns:
        (cell, barycentric (d + 1,)), or (-1, None) if no local cell contains ``p``.
    """
    if topo.num_cells == 0:
        return -1, None
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = barycentric(x, topo.cells, slice(None), np.asarray(p, dtype=float)[:topo.dim])
    m = lam.min(axis=1)
    m[~np.isfinite(m)] = -np.inf
    c = int(np.argmax(m))
    if m[c] >= -tol:
        return c, lam[c]
    return -1, None


def locate(topo: CellTopology, x: np.ndarray, p: np.ndarray, start_cell: int = 0,
           tol: float = DEFAULT_TOL) -> Tuple[int, Optional[np.ndarray]]:
    """Cell containing point ``p`` in the configuration ``x`` (eq. 7), in 2D or 3D.

    Walks from ``start_cell`` through neighbours, each time across the facet opposite the
    most negative barycentric coordinate (``p`` lies beyond that facet's line or plane):
    O(1) steps when the point moved little since ``start_cell`` was found. If the walk
    reaches the boundary of the local mesh (the point may be outside, or the local mesh
    is not convex) or comes back to a cell, the vectorized :func:`locate_global` decides.

    Args:
        topo: mesh topology.
        x: (n_blocks, d) current coordinates.
        p: point (d,).
        start_cell: cell to start from (e.g. the previous answer).
        tol: relative barycentric tolerance; a point on a facet, edge or vertex (within
            tol) belongs to every cell sharing it, and any of them may be returned.

    Returns:
        (cell, barycentric (d + 1,) in the cell's vertex order), or (-1, None) if ``p`` is
        outside the local mesh.
    """
    cl, nl, opp = topo.cell_list, topo.neighbor_list, topo.opposite
    nc = len(cl)
    if nc == 0:
        return -1, None
    dim = topo.dim
    kernel = BARY1[dim]
    pl = [float(v) for v in p[:dim]]
    c = int(start_cell) if 0 <= start_cell < nc else 0
    visited = set()
    for _ in range(nc):
        lam = kernel(x, cl[c], pl)
        k = min(range(dim + 1), key=lam.__getitem__)  # the first most negative
        if lam[k] >= -tol:
            return c, np.array(lam)
        if lam[k] == -math.inf:
            break
        visited.add(c)
        nxt = nl[c][opp[k]]  # across the facet opposite vertex k
        if nxt < 0 or nxt in visited:
            break
        c = nxt
    return locate_global(topo, x, p, tol)


# ---------------------------------------------------------------------- line trace
class _Line:
    """The needle line p(t) = o + t n with per-vertex cached offsets.

    d(v) = n × (x_v - o) is the signed distance of vertex v to the line (> 0: left of n),
    τ(v) = n · (x_v - o) its axial coordinate. Both are computed once per vertex per trace,
    which makes every cell-local decision consistent with its neighbours'.
    """

    __slots__ = ("x", "ox", "oy", "nx", "ny", "eps", "cache", "forced")

    def __init__(self, x: np.ndarray, o: np.ndarray, n: np.ndarray, eps: float) -> None:
        self.x = x
        self.ox, self.oy = float(o[0]), float(o[1])
        self.nx, self.ny = float(n[0]), float(n[1])
        self.eps = eps
        self.cache: dict = {}
        self.forced: Optional[int] = None  # a vertex taken as on the line (N_C)

    def dt(self, v: int) -> Tuple[float, float, int]:
        """(d, τ, sign) of vertex v; sign is 0 when |d| <= eps."""
        r = self.cache.get(v)
        if r is None:
            px, py = self.x[v].tolist()
            rx, ry = px - self.ox, py - self.oy
            d = self.nx * ry - self.ny * rx
            if v == self.forced:
                d = 0.0
            sg = 0 if abs(d) <= self.eps else (1 if d > 0.0 else -1)
            r = (d, self.nx * rx + self.ny * ry, sg)
            self.cache[v] = r
        return r

    def edge_point(self, a: int, b: int) -> Tuple[EdgePoint, float]:
        """Crossing of the line with edge a -> b (opposite strict signs) and its t."""
        da, ta, _ = self.dt(a)
        db, tb, _ = self.dt(b)
        s = min(max(da / (da - db), 0.0), 1.0)
        return EdgePoint(a, b, s), (1.0 - s) * ta + s * tb


def _vertex_point(cell: list, k: int) -> EdgePoint:
    """Local vertex k of a cell as an edge point: s = 0 on its outgoing edge."""
    return EdgePoint(cell[k], cell[(k + 1) % 3], 0.0)


def _exit_from_vertex(line: _Line, cell: list, k: int):
    """Exit of a cell the line enters at its local vertex k (going forward).

    Returns:
        (exit EdgePoint, t_out, ("v", local vertex) or ("e", local edge)).
    """
    v, b, w = cell[k], cell[(k + 1) % 3], cell[(k + 2) % 3]
    _, tv, _ = line.dt(v)
    _, tb, sb = line.dt(b)
    _, tw, sw = line.dt(w)
    if sb == 0 and sw == 0:  # degenerate (all on the line): leave by the farther vertex
        kk = (k + 1) % 3 if tb >= tw else (k + 2) % 3
        return _vertex_point(cell, kk), max(tb, tw), ("v", kk)
    if sb == 0:  # along edge v -> b
        return _vertex_point(cell, (k + 1) % 3), tb, ("v", (k + 1) % 3)
    if sw == 0:  # along edge w -> v (travelled from v to w)
        return _vertex_point(cell, (k + 2) % 3), tw, ("v", (k + 2) % 3)
    if sb != sw:  # through the interior, out across the opposite edge b -> w
        ep, t = line.edge_point(b, w)
        return ep, t, ("e", (k + 1) % 3)
    return _vertex_point(cell, k), tv, ("v", k)  # touches the cell at v only


def _exit_from_edge(line: _Line, cell: list, e: int):
    """Exit of a cell the line enters across the interior of its local edge e."""
    a, b, w = cell[e], cell[(e + 1) % 3], cell[(e + 2) % 3]
    _, tw, sw = line.dt(w)
    if sw == 0:
        return _vertex_point(cell, (e + 2) % 3), tw, ("v", (e + 2) % 3)
    _, _, sb = line.dt(b)
    if sw != sb:  # the sign changes on edge b -> w
        ep, t = line.edge_point(b, w)
        return ep, t, ("e", (e + 1) % 3)
    ep, t = line.edge_point(w, a)  # otherwise on edge w -> a
    return ep, t, ("e", (e + 2) % 3)


def _clip_cell(line: _Line, cell: list):
    """Where the line meets a cell, from the per-vertex signs (no entry known).

    The features are the cell's vertices on the line and its edges whose ends have
    opposite strict signs; the entry is the first of lowest t, the exit the first of
    highest t (vertices before edges, in local order).

    Returns:
        (entry, t_in, exit, t_out, exit kind), or None if the line misses the cell.
    """
    info = [line.dt(v) for v in cell]
    lo = hi = None  # (t, kind) of the extreme features so far
    for k in range(3):
        if info[k][2] == 0:
            t = info[k][1]
            if lo is None or t < lo[0]:
                lo = (t, ("v", k))
            if hi is None or t > hi[0]:
                hi = (t, ("v", k))
    ratio = {}
    for e in range(3):
        da, ta, sa = info[e]
        db, tb, sb = info[(e + 1) % 3]
        if sa != 0 and sb != 0 and sa != sb:
            # the crossing of edge e as in _Line.edge_point, from the signs already at hand
            r = min(max(da / (da - db), 0.0), 1.0)
            ratio[e] = r
            t = (1.0 - r) * ta + r * tb
            if lo is None or t < lo[0]:
                lo = (t, ("e", e))
            if hi is None or t > hi[0]:
                hi = (t, ("e", e))
    if lo is None or hi is None:
        return None

    def point(kind):
        k = kind[1]
        if kind[0] == "v":
            return _vertex_point(cell, k)
        return EdgePoint(cell[k], cell[(k + 1) % 3], ratio[k])

    return point(lo[1]), lo[0], point(hi[1]), hi[0], hi[1]


def _corner_class(line: _Line, cell: list, k: int) -> int:
    """How the line leaving local vertex k of a cell forward meets the cell.

    For a counterclockwise cell (v, b, w) the direction n points into the cell's corner
    at v iff n × (x_b - x_v) <= 0 <= n × (x_w - x_v), i.e. sign d(b) <= 0 <= sign d(w)
    with v on the line.

    Returns:
        2 if the line goes through the cell's interior, 1 if it runs forward along the
        edge v -> b with the cell on its left (d(w) > 0), 0 if along the edge v -> w
        (cell on the right), -1 if it does not enter the cell.
    """
    _, tv, _ = line.dt(cell[k])
    _, tb, sb = line.dt(cell[(k + 1) % 3])
    _, tw, sw = line.dt(cell[(k + 2) % 3])
    if sb < 0 < sw:
        return 2
    if sb == 0 and sw > 0 and tb > tv:
        return 1
    if sb < 0 and sw == 0 and tw > tv:
        return 0
    return -1


def _enter_at_vertex(topo: CellTopology, line: _Line, v: int, exclude) -> Tuple[int, int]:
    """The cell of v's star that the line enters going forward from v.

    A cell the line crosses strictly wins over a cell whose edge the line runs along; of
    the two cells along an edge the one on the left of the needle is taken (any fixed
    choice would do: both have the edge as their contact, of the same length).

    Returns:
        (cell, local index of v in it), or (-1, -1) if the line leaves the mesh at v.
    """
    cl = topo.cell_list
    best, best_cls = (-1, -1), -1
    for c in topo.star_list(v):
        if c in exclude:
            continue
        k = cl[c].index(v)
        cls = _corner_class(line, cl[c], k)
        if cls == 2:
            return c, k
        if cls > best_cls:
            best, best_cls = (c, k), cls
    return best


def enter_cell_at_vertex(topo: CellTopology, x: np.ndarray, o: np.ndarray, n: np.ndarray,
                         v: int, tol: float = DEFAULT_TOL) -> int:
    """The cell of vertex v's star that the line through v along ``n`` enters.

    ``v`` is taken as on the line (it is e.g. N_C). Returns -1 if the line leaves the mesh
    at ``v`` (e.g. ``n`` points out of the tissue).
    """
    line = _Line(x, o, n, tol * topo.h_min)
    line.forced = v
    return _enter_at_vertex(topo, line, v, ())[0]


def trace(topo: CellTopology, x: np.ndarray, o: np.ndarray, n: np.ndarray, t_start: float,
          start_cell: int, t_end: float, tol: float = DEFAULT_TOL,
          start_vertex: Optional[int] = None) -> List[Crossing]:
    """Cells crossed by the needle line p(t) = o + t n from t_start to t_end, in order.

    The walk goes from cell to cell across the edge (or through the vertex) where the line
    leaves the current cell: through an edge to the neighbour across it; through a vertex
    to the cell of the vertex's star that the line enters (see
    :func:`_enter_at_vertex`); along an edge from vertex to vertex. It stops in the first
    cell whose exit is at or beyond ``t_end`` (that cell contains p(t_end)).

    Args:
        topo: mesh topology.
        x: (n_blocks, 2) current coordinates.
        o: (2,) line origin; n: (2,) unit direction.
        t_start: parameter of the start point, which the caller knows to be in/on
            ``start_cell``. The walk uses the line's own intersection with
            ``start_cell`` (so a start point slightly off after deformation is harmless);
            if ``t_end <= t_start`` only the start cell is returned.
        start_cell: first cell; with ``start_vertex`` given it may be -1 (then the cell
            of the vertex's star that the line enters is used).
        t_end: parameter where the walk stops (the tip).
        tol: relative tolerance (see the module docstring).
        start_vertex: a vertex of ``start_cell`` where the line starts (e.g. N_C); it is
            taken as exactly on the line.

    Returns:
        One :class:`Crossing` per cell. Entry and exit points are edge points in block
        ids; the exit of one cell is the entry of the next (the same tuple for an edge
        crossing; for a vertex, s = 0 on the vertex's outgoing edge in each cell). The
        first entry is where the line enters ``start_cell`` (``start_vertex`` if
        given); the last exit is where the line would leave the last cell (t_out >= t_end).

    Raises:
        ValueError: the line misses ``start_cell``, leaves the local mesh before
            ``t_end``, or comes back to a cell (tangled mesh).
    """
    line = _Line(x, o, n, tol * topo.h_min)
    cl, nl = topo.cell_list, topo.neighbor_list
    if start_vertex is not None:
        line.forced = int(start_vertex)
        if start_cell < 0:
            start_cell, _ = _enter_at_vertex(topo, line, int(start_vertex), ())
            if start_cell < 0:
                raise ValueError(f"needle line leaves the mesh at vertex {start_vertex} "
                                 f"(t = {t_start:.6g}) while the tip is still ahead")
        cell = cl[start_cell]
        k = cell.index(int(start_vertex))
        if _corner_class(line, cell, k) < 0:
            raise ValueError(f"needle line does not enter cell {start_cell} at vertex "
                             f"{start_vertex}")
        entry = _vertex_point(cell, k)
        t_in = line.dt(int(start_vertex))[1]
        ex, t_out, kind = _exit_from_vertex(line, cell, k)
    else:
        cell = cl[start_cell]
        clip = _clip_cell(line, cell)
        if clip is None:
            raise ValueError(f"needle line does not meet start cell {start_cell} in the "
                             "current configuration")
        entry, t_in, ex, t_out, kind = clip
    c = int(start_cell)
    out = [Crossing(c, entry, ex, t_in, t_out)]
    visited = {c}
    if t_end <= t_start:
        return out
    while t_out < t_end:
        if kind[0] == "e":
            a, b = ex.a, ex.b
            nxt = nl[c][kind[1]]
            if nxt < 0:
                raise ValueError(f"needle line leaves the local mesh at t = {t_out:.6g} "
                                 f"(edge {a}-{b}) while the tip is still ahead (t = {t_end:.6g})")
            ncell = cl[nxt]
            e = ncell.index(b)  # the shared edge is b -> a in the neighbour
            entry = ex
            t_in = t_out
            ex, t_out, kind = _exit_from_edge(line, ncell, e)
        else:
            v = cell[kind[1]]
            nxt, k = _enter_at_vertex(topo, line, v, visited)
            if nxt < 0:
                raise ValueError(f"needle line leaves the local mesh at t = {t_out:.6g} "
                                 f"(vertex {v}) while the tip is still ahead (t = {t_end:.6g})")
            ncell = cl[nxt]
            entry = _vertex_point(ncell, k)
            t_in = t_out
            ex, t_out, kind = _exit_from_vertex(line, ncell, k)
        if nxt in visited:
            raise ValueError(f"needle line comes back to cell {nxt}: tangled mesh")
        visited.add(nxt)
        c, cell = nxt, ncell
        out.append(Crossing(c, entry, ex, t_in, t_out))
    return out

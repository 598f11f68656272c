"""The needle line's trace through tetrahedra (the 3D line trace of the region chain).

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.tip3d`.
"""
from __future__ import annotations

import math
from typing import List, NamedTuple, Optional, Tuple

import numpy as np

from needle_dolfinx.geometry.tip import DEFAULT_TOL
from needle_dolfinx.geometry.topology import CellTopology

__all__ = ["DEFAULT_TOL", "MeshPoint", "Crossing3D", "LineReentersCell", "normal_basis",
           "trace3d"]


class MeshPoint(NamedTuple):
    """A point of the mesh skeleton: Σ_k weights[k] x[blocks[k]].

    ``blocks`` is sorted ascending; one block for a vertex, two for a point inside an
    edge, three for a point inside a face. The tuple itself is the point's key: the same
    point has the same value whichever tetrahedron it was found in.
    """

    blocks: tuple
    weights: tuple

    def position(self, x: np.ndarray) -> np.ndarray:
        """Coordinates (3,) of the point in the configuration ``x`` (n_blocks, 3)."""
        return np.array(self.position_list(x))

    def position_list(self, x: np.ndarray) -> list:
        """Same as :meth:`position`, as a list (cheap for per-step use)."""
        px = py = pz = 0.0
        for b, w in zip(self.blocks, self.weights):
            xb = x[b].tolist()
            px += w * xb[0]
            py += w * xb[1]
            pz += w * xb[2]
        return [px, py, pz]

    @property
    def key(self) -> tuple:
        """A hashable key naming the point independently of the cell that holds it."""
        return (self.blocks, self.weights)

    @property
    def kind(self) -> str:
        """"vertex", "edge" or "face"."""
        return ("vertex", "edge", "face")[len(self.blocks) - 1]


class Crossing3D(NamedTuple):
    """One tetrahedron crossed by the needle line: entry and exit points, their τ."""

    cell: int
    entry: MeshPoint
    exit: MeshPoint
    t_in: float
    t_out: float


# ---------------------------------------------------------------------- line trace
def normal_basis(nx: float, ny: float, nz: float) -> Tuple[list, list]:
    """Two unit normals e1, e2 of the unit axis n, (e1, e2, n) orthonormal and right-handed.

    e1 = n × a / |n × a| for the coordinate axis a least aligned with n (well
    conditioned), e2 = n × e1. The line trace projects on them; the shaft constraint in 3D
    (eq. 6, two rows a point) can use the same pair.
    """
    ax, ay, az = abs(nx), abs(ny), abs(nz)
    if ax <= ay and ax <= az:  # a = x: n × a = (0, nz, -ny)
        e1 = [0.0, nz, -ny]
    elif ay <= az:  # a = y: (-nz, 0, nx)
        e1 = [-nz, 0.0, nx]
    else:  # a = z: (ny, -nx, 0)
        e1 = [ny, -nx, 0.0]
    s = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1 = [e1[0] / s, e1[1] / s, e1[2] / s]
    e2 = [ny * e1[2] - nz * e1[1], nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0]]
    return e1, e2


class _Line3:
    """The needle line o + t n with the per-vertex and per-edge decisions cached."""

    __slots__ = ("x", "o", "n", "e1", "e2", "eps", "vcache", "ecache", "fcache", "forced")

    def __init__(self, x: np.ndarray, o, n, eps: float) -> None:
        self.x = x
        self.o = [float(v) for v in o[:3]]
        self.n = [float(v) for v in n[:3]]
        self.e1, self.e2 = normal_basis(*self.n)
        self.eps = eps
        self.vcache: dict = {}
        self.ecache: dict = {}
        self.fcache: dict = {}
        self.forced: Optional[int] = None  # a vertex taken as on the line (N_C)

    def vertex(self, v: int) -> Tuple[float, float, float, bool]:
        """(q_1, q_2, τ, on the line) of vertex v."""
        r = self.vcache.get(v)
        if r is None:
            px, py, pz = self.x[v].tolist()
            o, e1, e2, n = self.o, self.e1, self.e2, self.n
            rx, ry, rz = px - o[0], py - o[1], pz - o[2]
            q1 = rx * e1[0] + ry * e1[1] + rz * e1[2]
            q2 = rx * e2[0] + ry * e2[1] + rz * e2[2]
            tau = rx * n[0] + ry * n[1] + rz * n[2]
            on = v == self.forced or math.hypot(q1, q2) <= self.eps
            r = (0.0, 0.0, tau, True) if on else (q1, q2, tau, False)
            self.vcache[v] = r
        return r

    def edge(self, a: int, b: int) -> Tuple[float, int, Optional[MeshPoint], float]:
        """(q_a × q_b, side σ, the point where the edge holds the line or None, its τ)
        for a < b."""
        key = (a, b)
        r = self.ecache.get(key)
        if r is None:
            qa1, qa2, ta, ona = self.vertex(a)
            qb1, qb2, tb, onb = self.vertex(b)
            cr = qa1 * qb2 - qa2 * qb1
            pt, t = None, 0.0
            if ona or onb:
                sg = 0
            else:
                d1, d2 = qb1 - qa1, qb2 - qa2
                ll = d1 * d1 + d2 * d2
                s = -(qa1 * d1 + qa2 * d2) / ll if ll > 0.0 else -1.0
                if abs(cr) <= self.eps * math.sqrt(ll) and 0.0 < s < 1.0:
                    sg, pt, t = 0, MeshPoint((a, b), (1.0 - s, s)), (1.0 - s) * ta + s * tb
                else:
                    sg = 0 if cr == 0.0 else (1 if cr > 0.0 else -1)
            r = (cr, sg, pt, t)
            self.ecache[key] = r
        return r

    def face(self, a: int, b: int, c: int) -> Optional[Tuple[MeshPoint, float]]:
        """The interior crossing of face (a < b < c) and its τ, or None."""
        key = (a, b, c)
        if key in self.fcache:
            return self.fcache[key]
        return self._face(key, self.edge(a, b), self.edge(b, c), self.edge(a, c))

    def _face(self, key: tuple, eab: tuple, ebc: tuple, eac: tuple) -> Optional[Tuple[MeshPoint, float]]:
        """:meth:`face` of ``key`` = (a, b, c) from its three edges' decisions."""
        cab, sab = eab[0], eab[1]
        cbc, sbc = ebc[0], ebc[1]
        cac, sac = eac[0], eac[1]
        r = None
        # sides of the cycle a -> b -> c -> a: σ(a, b), σ(b, c), σ(c, a) = -σ(a, c)
        if sab != 0 and sab == sbc and sab == -sac:
            a, b, c = key
            la, lb, lc = cbc, -cac, cab  # origin's barycentric coordinates (areas)
            tot = la + lb + lc
            la, lb, lc = la / tot, lb / tot, lc / tot
            ta, tb, tc = self.vertex(a)[2], self.vertex(b)[2], self.vertex(c)[2]
            r = (MeshPoint(key, (la, lb, lc)), la * ta + lb * tb + lc * tc)
        self.fcache[key] = r
        return r

    def features(self, cell: list) -> List[Tuple[float, MeshPoint]]:
        """Every point where the line meets the cell's boundary, with its τ: the vertices
        on the line (in the cell's order), the edges holding it, the faces crossed inside
        (each in ascending order of its blocks)."""
        out = []
        for v in cell:
            q1, q2, tau, on = self.vertex(v)
            if on:
                out.append((tau, MeshPoint((v,), (1.0,))))
        s0, s1, s2, s3 = sorted(cell)
        edge = self.edge
        # the six edges once (their pairs of sorted local indices), then the four faces
        # from them: the faces of a cell share its edges
        e01, e02, e03 = edge(s0, s1), edge(s0, s2), edge(s0, s3)
        e12, e13, e23 = edge(s1, s2), edge(s1, s3), edge(s2, s3)
        for e in (e01, e02, e03, e12, e13, e23):
            if e[2] is not None:
                out.append((e[3], e[2]))
        fc = self.fcache
        for key, eab, ebc, eac in (((s1, s2, s3), e12, e23, e13), ((s0, s2, s3), e02, e23, e03),
                                   ((s0, s1, s3), e01, e13, e03), ((s0, s1, s2), e01, e12, e02)):
            r = fc[key] if key in fc else self._face(key, eab, ebc, eac)
            if r is not None:
                out.append((r[1], r[0]))
        return out

    def clip(self, cell: list):
        """(entry, t_in, exit, t_out) of the line in the cell, or None if it misses it."""
        feats = self.features(cell)
        if not feats:
            return None
        lo = min(feats, key=lambda f: (f[0], f[1]))
        hi = max(feats, key=lambda f: (f[0], f[1]))
        return lo[1], lo[0], hi[1], hi[0]


def _enter(topo: CellTopology, line: _Line3, point: MeshPoint, t_in: float,
           exclude) -> Tuple[int, Optional[MeshPoint], float]:
    """The cell around a vertex or edge point that the line enters going forward from it.

    Among the cells of the point's star (not in ``exclude``) that the line meets at the
    point's vertex or edge, the one it leaves farthest ahead (ties: the lowest cell id, so
    every process choosing on the same band agrees). A cell merely touched at the point does not count.

    Returns:
        (cell, exit point, t_out), or (-1, None, t_in) if the line leaves the mesh there.
    """
    cl = topo.cell_list
    if len(point.blocks) == 1:
        cand = topo.star_list(point.blocks[0])
    else:
        cand = topo.edge_star_list(point.blocks[0], point.blocks[1])
    best: tuple[int, MeshPoint | None, float] = (-1, None, t_in)
    for c in sorted(cand):
        if c in exclude:
            continue
        feats = line.features(cl[c])
        # The same vertex or edge (a frozen start point's weights, found anew on the line
        # through its current position, agree only to round-off).
        if not any(p.blocks == point.blocks for _, p in feats):
            continue
        t_out, ex = max(feats, key=lambda f: (f[0], f[1]))
        if t_out > t_in and (best[0] < 0 or t_out > best[2]):
            best = (c, ex, t_out)
    return best


def trace3d(topo: CellTopology, x: np.ndarray, o: np.ndarray, n: np.ndarray, t_start: float,
            start_cell: int, t_end: float, tol: float = DEFAULT_TOL,
            start_vertex: Optional[int] = None, start_point: Optional[MeshPoint] = None,
            exclude=()) -> List[Crossing3D]:
    """Tetrahedra crossed by the needle line p(t) = o + t n from t_start to t_end, in order.

    The walk goes from cell to cell through the point where the line leaves the current
    one: across a face to the neighbour behind it, through an edge or a vertex to the
    cell of its star that the line enters (:func:`_enter`). It stops in the first cell
    whose exit is at or beyond ``t_end`` (that cell contains p(t_end)).

    Args:
        topo: mesh topology.
        x: (n_blocks, 3) current coordinates.
        o: (3,) line origin; n: (3,) unit direction.
        t_start: parameter of the start point, on ``start_cell``'s boundary; the walk
            uses the line's own intersection with ``start_cell``. If ``t_end <= t_start``
            only the start cell is returned.
        start_cell: first cell; with ``start_vertex`` given it may be -1 (then the cell
            of the vertex's star that the line enters is used).
        t_end: parameter where the walk stops (the tip).
        tol: relative tolerance (module docstring).
        start_vertex: a vertex where the line starts (e.g. N_C), taken as on the line.
        start_point: the point of ``start_cell``'s boundary where the line starts (e.g.
            LR_T's entry). If the line only touches ``start_cell`` there (nodes near the
            line drifted), the walk goes on from that point instead: through a vertex or
            edge point into the cell of its star that the line enters (the first
            crossing then names that cell), through a face point into the cell behind.
        exclude: cells the walk must not enter (those already in the chain): reaching
            one raises :class:`LineReentersCell`.

    Returns:
        One :class:`Crossing3D` per cell; the exit of one cell is the entry of the next
        (the same :class:`MeshPoint`).

    Raises:
        LineReentersCell: the walk reaches a cell of ``exclude``.
        ValueError: the line misses ``start_cell``, leaves the local mesh before
            ``t_end``, or comes back to a cell (tangled mesh).
    """
    line = _Line3(x, o, n, tol * topo.h_min)
    cl = topo.cell_list
    exclude = set(exclude)
    if start_vertex is not None:
        v = int(start_vertex)
        line.forced = v
        entry = MeshPoint((v,), (1.0,))
        t_in = line.vertex(v)[2]
        skip = set(exclude)
        if start_cell >= 0:
            skip |= set(topo.star_list(v)) - {int(start_cell)}
        c, ex, t_out = _enter(topo, line, entry, t_in, skip)
        if c < 0:
            raise ValueError(f"needle line leaves the mesh at vertex {v} (t = {t_start:.6g}) "
                             "while the tip is still ahead")
    else:
        c = int(start_cell)
        clip = line.clip(cl[c])
        if clip is None:
            raise ValueError(f"needle line does not meet start cell {c} in the current "
                             "configuration")
        entry, t_in, ex, t_out = clip
        # Nothing of the start cell ahead of the start point (the line touches the cell
        # there only, or crosses it behind the point): it goes on through another cell
        # around that point.
        ahead = t_out > t_start + line.eps
        if start_point is not None and t_end > t_start and not ahead:
            entry, ex, t_in, t_out = start_point, start_point, t_start, t_start
            if len(start_point.blocks) < 3:
                c2, ex2, t2 = _next_cell(topo, line, c, start_point, t_in, {c}, exclude, t_end,
                                         first=True)
                return _walk(topo, line, [Crossing3D(c2, start_point, ex2, t_in, t2)],
                             {c, c2}, exclude, t_end)
    assert ex is not None  # the start cell was entered or clipped: it has an exit
    out = [Crossing3D(c, entry, ex, t_in, t_out)]
    if t_end <= t_start:
        return out
    return _walk(topo, line, out, {c}, exclude, t_end,
                 first=start_point is not None and not ahead)


class LineReentersCell(ValueError):
    """The walk reached a cell it was told to avoid (one already in the region chain).

    Attributes:
        cell: that cell.
        first: True if it happened right at the start point, the line only touching the
            start cell there (the start cell's stretch of line has zero length).
    """

    def __init__(self, cell: int, t: float, first: bool) -> None:
        super().__init__(f"needle line re-enters cell {cell} at t = {t:.6g}, already in the "
                         "chain: the tissue folded across the needle")
        self.cell = cell
        self.first = first


def _next_cell(topo: CellTopology, line: _Line3, c: int, ex: MeshPoint, t_out: float,
               visited: set, exclude: set, t_end: float, first: bool = False):
    """(next cell, its exit, t_out) after leaving cell c at ``ex``.

    Raises:
        LineReentersCell: the line goes on into a cell of ``exclude``.
        ValueError: it leaves the local mesh, or comes back to a visited cell.
    """
    cl, nl = topo.cell_list, topo.neighbor_list
    if len(ex.blocks) == 3:
        k = next(i for i, v in enumerate(cl[c]) if v not in ex.blocks)
        nxt = nl[c][k]
        if nxt < 0:
            raise ValueError(f"needle line leaves the local mesh at t = {t_out:.6g} "
                             f"(face {ex.blocks}) while the tip is still ahead "
                             f"(t = {t_end:.6g})")
        if nxt in exclude:
            raise LineReentersCell(nxt, t_out, first)
        if nxt in visited:
            raise ValueError(f"needle line comes back to cell {nxt}: tangled mesh")
        clip = line.clip(cl[nxt])
        if clip is None or clip[3] <= t_out:
            raise ValueError(f"needle line does not go on into cell {nxt} at t = "
                             f"{t_out:.6g}: tangled mesh")
        return nxt, clip[2], clip[3]
    nxt, ex_next, t_next = _enter(topo, line, ex, t_out, visited | exclude)
    if nxt < 0:
        other = _enter(topo, line, ex, t_out, visited)[0]
        if other >= 0 and other in exclude:
            raise LineReentersCell(other, t_out, first)
        raise ValueError(f"needle line leaves the local mesh at t = {t_out:.6g} "
                         f"({ex.kind} {ex.blocks}) while the tip is still ahead "
                         f"(t = {t_end:.6g})")
    return nxt, ex_next, t_next


def _walk(topo: CellTopology, line: _Line3, out: list, visited: set, exclude: set,
          t_end: float, first: bool = False) -> List[Crossing3D]:
    """Extend the crossings ``out`` cell by cell until the exit reaches ``t_end``."""
    c, ex, t_out = out[-1].cell, out[-1].exit, out[-1].t_out
    while t_out < t_end:
        nxt, ex_next, t_next = _next_cell(topo, line, c, ex, t_out, visited, exclude, t_end,
                                          first=first and len(out) == 1)
        visited.add(nxt)
        out.append(Crossing3D(nxt, ex, ex_next, t_out, t_next))
        c, ex, t_out = nxt, ex_next, t_next
    return out

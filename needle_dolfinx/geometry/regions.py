"""The chain of local regions along the needle: LR_array (paper eq. 8), eqs. 10-11.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.regions`.
"""
from __future__ import annotations

from typing import Iterator, List, Optional, Union

import numpy as np

from needle_dolfinx.geometry.tip import BARY1, DEFAULT_TOL, EdgePoint, trace
from needle_dolfinx.geometry.tip3d import LineReentersCell, MeshPoint, trace3d
from needle_dolfinx.geometry.topology import CellTopology

__all__ = ["EdgePoint", "MeshPoint", "LocalRegion", "LocalRegion3D", "RegionChain",
           "RegionChain3D", "ratio_vector"]

#: A frozen crossing point: on a 2D edge, or on a 3D face, edge or vertex.
Point = Union[EdgePoint, MeshPoint]


def _slots(cell: list, ep: EdgePoint) -> list:
    """Ways to write an edge point as (local edge, ratio) in a cell, preferred first."""
    if ep.s == 0.0 or ep.s == 1.0:
        v = ep.a if ep.s == 0.0 else ep.b
        if v not in cell:
            raise ValueError(f"point at vertex {v} is not on cell {cell}")
        k = cell.index(v)
        # The convention (ratio 0 on the outgoing edge) first; ratio 1 on the incoming
        # edge is the same point and is used only if the other end already holds edge k.
        return [(k, 0.0), ((k + 2) % 3, 1.0)]
    if ep.a not in cell or ep.b not in cell:
        raise ValueError(f"edge {ep.a}-{ep.b} is not an edge of cell {cell}")
    ka, kb = cell.index(ep.a), cell.index(ep.b)
    if kb == (ka + 1) % 3:
        return [(ka, float(ep.s))]
    return [(kb, 1.0 - float(ep.s))]  # the edge runs b -> a in this cell


def ratio_vector(cell: list, entry: EdgePoint, exit: Optional[EdgePoint]) -> np.ndarray:
    """Ratio vector P_k = [α β χ] of a 2D region (eq. 10).

    Args:
        cell: the cell's three blocks in counterclockwise order (P_i, P_j, P_m).
        entry: entry point of the needle into the cell.
        exit: exit point, or None for LR_T (then only the entry's ratio is set).

    Returns:
        (3,) ratios in [0, 1] on the edges holding an end, -1 elsewhere.

    Raises:
        ValueError: both ends on the same edge (no straight stretch of needle in a
            triangle does that; it means the mesh folded across the needle).
    """
    r = np.full(3, -1.0)
    ends = [entry] if exit is None else [entry, exit]
    options = [_slots(cell, ep) for ep in ends]
    if exit is None:
        e, val = options[0][0]
        r[e] = val
        return r
    for e0, v0 in options[0]:
        for e1, v1 in options[1]:
            if e0 != e1:
                r[e0], r[e1] = v0, v1
                return r
    raise ValueError(f"entry {entry} and exit {exit} on the same edge of cell {cell}")


class LocalRegion:
    """One local region LR_k (a cell the needle passes through).

    Attributes:
        cell: cell id.
        entry: where the needle entered the cell (for the first region: N_C itself).
        exit: where it leaves it; None for the tip region LR_T.
        ratios: 2D: (3,) ratio vector (eq. 10), frozen once the region is a shaft region;
            for LR_T only the entry's ratio is set (its other end, the tip, is inside).
            3D: None (the frozen weights of ``entry`` and ``exit`` are the counterpart).
    """

    __slots__ = ("cell", "entry", "exit", "ratios")

    def __init__(self, cell: int, entry: Point, exit: Optional[Point],
                 ratios: Optional[np.ndarray] = None) -> None:
        self.cell = cell
        self.entry = entry
        self.exit = exit
        self.ratios = ratios

    @property
    def is_tip(self) -> bool:
        """True for LR_T."""
        return self.exit is None

    def __repr__(self) -> str:
        kind = "LR_T" if self.exit is None else "LR_S"
        extra = "" if self.ratios is None else f", ratios={self.ratios}"
        return (f"LocalRegion({kind}, cell={self.cell}, entry={tuple(self.entry)}, "
                f"exit={None if self.exit is None else tuple(self.exit)}{extra})")


class RegionChain:
    """LR_array (eq. 8) kept up to date as the tip moves, on triangles or tetrahedra.

    Per step call :meth:`update` with the current coordinates and the tip's depth. Rules:

    - empty and the tip is beyond N_C's current position along the axis: the first region
      is the cell of N_C's star that the axis through N_C enters (its entry point is N_C);
    - forward: the needle is traced from LR_T's entry point to the tip's depth along the
      axis (on the parallel to n through the entry point's current position: the needle
      line itself while the shaft points stay on it); the old LR_T and every cell crossed
      before the tip's cell become shaft regions, their exit points computed from the
      current coordinates and then frozen;
    - backward: while the tip is behind LR_T's entry point ((x_entry - o) · n > t_tip),
      LR_T is dropped and the previous region becomes LR_T with its frozen entry;
      dropping the first region empties the chain;
    - degenerate crossings: a vertex lying on the needle line (within round-off) can
      drift across it as the tissue deforms. If the line then re-enters a cell that the
      chain holds as a zero-length region (entry = exit = that vertex), the region is
      dropped and the cell entered anew (:meth:`_drop_degenerate`). In 3D the trace
      also reports the line only touching LR_T's cell at its entry (a vertex or edge
      point) and going on through another cell of the point's star: LR_T moves to that
      cell, same entry. If the line beyond LR_T's entry goes back into the previous
      region's cell (3D: the faces at the entry turned past the axis; 2D: a bending
      needle's path running nearly along LR_T's entry edge, the tip back on the other
      side), LR_T is dropped as on retraction and the previous region traced again from
      its entry (``num_refolds`` counts these). Any other return into a chain cell
      raises.

    Arrays for the load code (R regions, end 0 = entry, end 1 = exit, or the tip for
    LR_T): ``nodes`` (R, 2, d + 1), the region's cell vertices for both ends, and
    ``weights`` (R, 2, d + 1), so that end e of region r is at ``weights[r, e] @
    x[nodes[r, e]]``: a crossing point's weights on its facet's blocks, 0 on the others
    (eq. 11); the tip has its barycentric coordinates in LR_T (eq. 7), recomputed at each
    update.

    Under MPI the chain lives on the rank's local mesh (with ghosts); the needle must stay
    inside it. Only the cells near the tip are touched per update: the trace starts in
    LR_T.
    """

    @classmethod
    def for_needle(cls, band, needle, tol: float = DEFAULT_TOL) -> "RegionChain":
        """The chain of a needle in its band: the band's topology, the needle's line (origin
        and axis) and N_C the band block nearest to the needle's origin.

        Args:
            band: the :class:`~needle_dolfinx.geometry.band.NeedleBand` along the needle.
            needle: the :class:`~needle_dolfinx.geometry.needle.Needle`.
            tol: relative tolerance of the line trace.
        """
        return cls(band.topo, needle.origin, needle.n, band.nearest_block(needle.origin), tol)

    def __init__(self, topo: CellTopology, o: np.ndarray, n: np.ndarray, nc_block: int,
                 tol: float = DEFAULT_TOL) -> None:
        """Args:
            topo: mesh topology (its dimension d is the chain's).
            o: (d,) line origin (reference position of N_C).
            n: (d,) unit needle axis, pointing into the tissue.
            nc_block: dof block of the contact node N_C.
            tol: relative tolerance of the line trace (see :mod:`..tip`).
        """
        self.topo = topo
        d = self.dim = topo.dim
        self.o = np.array(o, dtype=float)[:d]
        self.n = np.array(n, dtype=float)[:d]
        if abs(np.linalg.norm(self.n) - 1.0) > 1e-9:
            raise ValueError(f"needle axis n must be a unit vector, |n| = {np.linalg.norm(self.n)}")
        self.nc_block = int(nc_block)
        if not 0 <= self.nc_block < topo.num_blocks:
            raise ValueError(f"nc_block {nc_block} is not a local dof block")
        self.tol = float(tol)
        self._bary = BARY1[d]  # eq. 7 of one cell
        self._o_list: list = self.o.tolist()
        self._n_list: list = self.n.tolist()
        self._regions: List[LocalRegion] = []
        self._cellset: set = set()
        #: Times LR_T was dropped because the line went back into the previous region's
        #: cell right at LR_T's entry (see the class docstring).
        self.num_refolds: int = 0
        cap = 16
        self._nodes = np.zeros((cap, 2, d + 1), dtype=np.int32)
        self._weights = np.zeros((cap, 2, d + 1))
        self._ratios = np.full((cap, 3), -1.0)  # eq. 10, 2D only
        self._cells = np.zeros(cap, dtype=np.int32)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return len(self._regions)

    def __iter__(self) -> Iterator[LocalRegion]:
        return iter(self._regions)

    @property
    def regions(self) -> List[LocalRegion]:
        """The regions LR_S1 .. LR_T (a copy of the list)."""
        return list(self._regions)

    @property
    def tip_region(self) -> Optional[LocalRegion]:
        """LR_T, or None if the needle is not in the tissue."""
        return self._regions[-1] if self._regions else None

    @property
    def cells(self) -> np.ndarray:
        """(R,) cell of each region, in insertion order (a view: copy to keep)."""
        return self._cells[:len(self._regions)]

    @property
    def nodes(self) -> np.ndarray:
        """(R, 2, d + 1) blocks of the two ends of each region (a view)."""
        return self._nodes[:len(self._regions)]

    @property
    def weights(self) -> np.ndarray:
        """(R, 2, d + 1) weights of the two ends on ``nodes`` (a view)."""
        return self._weights[:len(self._regions)]

    @property
    def ratios(self) -> np.ndarray:
        """(R, 3) ratio vectors (eq. 10) of the regions (a view; 2D only).

        Raises:
            AttributeError: a 3D chain (its frozen weights are :attr:`weights`).
        """
        if self.dim != 2:
            raise AttributeError("ratio vectors (eq. 10) are defined on triangles only; "
                                 "a 3D chain's frozen crossings are its weights")
        return self._ratios[:len(self._regions)]

    @property
    def entry_points(self) -> List[Point]:
        """Entry point of each region (the first is N_C); ``p.key`` names it uniquely."""
        return [r.entry for r in self._regions]

    @property
    def exit_points(self) -> List[Optional[Point]]:
        """Exit point of each region (None for LR_T)."""
        return [r.exit for r in self._regions]

    def depth(self, x: np.ndarray, t_tip: float) -> float:
        """Tip depth beyond N_C's current position along the axis: t_tip - (x_NC - o) · n."""
        return float(t_tip) - float((x[self.nc_block] - self.o) @ self.n)

    def contact_lengths(self, x: np.ndarray, tip: np.ndarray) -> np.ndarray:
        """Contact length of each region in the configuration ``x`` (eq. 11).

        Args:
            x: (n_blocks, d) current coordinates.
            tip: (d,) tip position; LR_T's length runs from its entry point to it.

        Returns:
            (R,) lengths |C_exit - C_entry| (LR_T: |tip - C_entry|).
        """
        R = len(self._regions)
        if R == 0:
            return np.zeros(0)
        ends = np.einsum("rek,rekd->red", self._weights[:R], x[self._nodes[:R]])  # eq. 11
        ends[R - 1, 1] = np.asarray(tip, dtype=float)[:self.dim]
        d = ends[:, 1] - ends[:, 0]
        return np.sqrt(np.einsum("rd,rd->r", d, d))

    # ------------------------------------------------------------------ update
    def update(self, x: np.ndarray, t_tip: float) -> bool:
        """Bring LR_array up to date for the tip at o + t_tip n in the configuration x.

        Args:
            x: (n_blocks, d) current coordinates.
            t_tip: tip parameter along the line (depth below the reference N_C).

        Returns:
            True if regions were added or removed (the caller refreshes constraints).

        Raises:
            ValueError: the needle line leaves the local mesh while the tip is ahead, or
                the tissue folded across the needle.
        """
        return self._update(x, float(t_tip), None, None)

    def follow(self, x: np.ndarray, tip, tangent) -> bool:
        """:meth:`update` for a needle that bends: the tip at ``tip`` with unit tangent
        ``tangent`` (a point and direction, not a depth on a fixed line).

        The chain follows the path the tip cuts: the first region is traced from N_C's
        current position towards the tip, each later trace from LR_T's entry point along
        the chord to the tip, so that the frozen crossing points lie on the cut path; LR_T
        is dropped while the tip is behind its entry along ``tangent``.

        Args:
            x: (n_blocks, d) current coordinates.
            tip: (d,) the tip's position, m.
            tangent: (d,) the unit tangent of the needle at the tip, into the tissue.

        Returns:
            True if regions were added or removed.

        Raises:
            ValueError: as :meth:`update`.
        """
        tip_l = [float(c) for c in np.asarray(tip, dtype=float)[:self.dim]]
        tan_l = [float(c) for c in np.asarray(tangent, dtype=float)[:self.dim]]
        return self._update(x, 0.0, tip_l, tan_l)

    def _chord(self, p: list, tip: list, tangent: list) -> tuple:
        """(origin p, unit direction from p to the tip, 0, length) of the line to trace; the
        tangent's direction when the tip is within round-off of p."""
        r = [tip[k] - p[k] for k in range(self.dim)]
        ln = float(np.sqrt(sum(c * c for c in r)))
        if ln <= 1e-12 * self.topo.h_min:
            return p, np.array(tangent), 0.0, ln
        return p, np.array([c / ln for c in r]), 0.0, ln

    def _update(self, x: np.ndarray, t_tip: float, tip: Optional[list], tangent: Optional[list]) -> bool:
        """The update along the fixed line (``tip`` None: depth ``t_tip``) or to a free tip."""
        regs = self._regions
        changed = popped = False
        # Backward: drop LR_T while the tip is behind its entry point. Axial coordinates
        # are taken relative to o, as t is, so that (x_entry - tip) . n > 0 reads
        # tau_entry > t_tip without the cancellation of subtracting two positions.
        p_entry: list = []
        while regs:
            p_entry = regs[-1].entry.position_list(x)
            if tip is None:
                behind = self._axial(p_entry) > t_tip
            else:
                assert tangent is not None
                behind = sum((p_entry[k] - tip[k]) * tangent[k] for k in range(self.dim)) > 0.0
            if behind:
                self._cellset.discard(regs.pop().cell)
                popped = True
            else:
                break
        if popped:
            changed = True
            if regs:
                self._make_tip(len(regs) - 1)
        elif not regs:
            if tip is None:
                ahead = self.depth(x, t_tip) > 0.0
            else:
                assert tangent is not None
                p_nc = x[self.nc_block].tolist()
                ahead = sum((tip[k] - p_nc[k]) * tangent[k] for k in range(self.dim)) > 0.0
            if ahead:
                if tip is None:
                    o_s, tau = self._axis_through(x[self.nc_block].tolist())
                    n_line, t_end = self.n, t_tip
                else:
                    assert tangent is not None
                    o_s, n_line, tau, t_end = self._chord(p_nc, tip, tangent)
                xs: list
                if self.dim == 2:
                    xs = trace(self.topo, x, o_s, n_line, tau, -1, t_end, self.tol,
                               start_vertex=self.nc_block)
                else:
                    xs = trace3d(self.topo, x, o_s, n_line, tau, -1, t_end, self.tol,
                                 start_vertex=self.nc_block)
                self._append(xs, first_is_new=True)
                changed = True
        else:
            # Trace from LR_T's entry point (where it is now) to the tip's depth. The
            # walk follows the parallel to the axis through that point: the point is on
            # LR_T's boundary whatever the tissue did, whereas the fixed needle line may
            # miss the cell once the nodes have drifted sideways (no shaft constraint).
            # With the points kept on the needle (shaft constraint) the two lines agree.
            # The walk is the dimension's: in 2D through edges and vertices (re-entries
            # into the chain are handled by _append); in 3D from the frozen entry point,
            # told the chain's other cells (it raises LineReentersCell on reaching one).
            # A bending needle's line is the chord from that point to its tip.
            while True:
                lr = regs[-1]
                if tip is None:
                    o_s, tau = self._axis_through(p_entry)
                    n_line, t_end = self.n, t_tip
                else:
                    assert tangent is not None
                    o_s, n_line, tau, t_end = self._chord(p_entry, tip, tangent)
                try:
                    if self.dim == 2:
                        xs = trace(self.topo, x, o_s, n_line, tau, lr.cell, t_end, self.tol)
                        prev = regs[-2] if len(regs) > 1 else None
                        if len(xs) > 1 and prev is not None and xs[1].cell == prev.cell \
                                and prev.exit is not None and prev.entry.key != prev.exit.key:
                            # The line leaves LR_T back through its entry edge into the
                            # previous region's cell (a curved path running nearly along
                            # that edge, the tip on its other side): LR_T's stretch has
                            # zero length, the case the 3D walk raises for below.
                            raise LineReentersCell(regs[-2].cell, xs[1].t_in, True)
                    else:
                        entry = lr.entry
                        assert isinstance(entry, MeshPoint)
                        xs = trace3d(self.topo, x, o_s, n_line, tau, lr.cell, t_end, self.tol,
                                     start_point=entry, exclude=self._cellset - {lr.cell})
                    break
                except LineReentersCell as err:
                    # Right at LR_T's entry the line goes back into the previous region's
                    # cell: the faces there turned past the needle axis, LR_T's stretch has
                    # zero length. LR_T is dropped (as on retraction) and the previous
                    # region traced again from its frozen entry.
                    if not (err.first and len(regs) > 1 and err.cell == regs[-2].cell):
                        raise ValueError(str(err)) from None
                    self._cellset.discard(regs.pop().cell)
                    self._make_tip(len(regs) - 1)
                    self.num_refolds += 1
                    changed = True
                    p_entry = regs[-1].entry.position_list(x)
            if xs[0].cell != lr.cell:
                self._reseat_tip(xs[0].cell)
                changed = True
            if len(xs) > 1:
                self._append(xs, first_is_new=False)
                changed = True
        if regs:  # the tip's barycentric coordinates in LR_T (eq. 7)
            if tip is None:
                o, n = self._o_list, self._n_list
                tip = [o[0] + t_tip * n[0], o[1] + t_tip * n[1]] if self.dim == 2 else \
                    [o[0] + t_tip * n[0], o[1] + t_tip * n[1], o[2] + t_tip * n[2]]
            self._weights[len(regs) - 1, 1] = self._bary(x, self.topo.cell_list[regs[-1].cell], tip)
        return changed

    # ------------------------------------------------------------------ internals
    def _axial(self, p: list) -> float:
        """Axial coordinate (p - o) · n of a point given as a list."""
        o, n = self._o_list, self._n_list
        if self.dim == 2:
            return (p[0] - o[0]) * n[0] + (p[1] - o[1]) * n[1]
        return (p[0] - o[0]) * n[0] + (p[1] - o[1]) * n[1] + (p[2] - o[2]) * n[2]

    def _axis_through(self, p: list):
        """Origin of the parallel to the axis through point p, and p's axial coordinate.

        Returns (o', tau) with o' = o + (p - o) - tau n, so that the parallel line is
        o' + t n with the needle's own parameter t, and p = o' + tau n. In 2D o' is
        written o + δ n⊥ (δ = n × (p - o), n⊥ the left normal): the 2D line trace
        measures its signed distances from n⊥ the same way.
        """
        o, n = self._o_list, self._n_list
        if self.dim == 2:
            ox, oy = o
            nx, ny = n
            rx, ry = p[0] - ox, p[1] - oy
            delta = nx * ry - ny * rx
            return (ox - delta * ny, oy + delta * nx), nx * rx + ny * ry
        r = [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
        tau = r[0] * n[0] + r[1] * n[1] + r[2] * n[2]
        return [o[k] + r[k] - tau * n[k] for k in range(3)], tau

    def _grow(self, need: int) -> None:
        cap = len(self._cells)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in ("_nodes", "_weights", "_ratios", "_cells"):
            old = getattr(self, name)
            arr = np.zeros((new,) + old.shape[1:], dtype=old.dtype)
            arr[:cap] = old
            setattr(self, name, arr)

    def _set_end(self, r: int, end: int, p: Point, cell: list) -> None:
        # A crossing point: its weights on its blocks, 0 on the cell's other vertices.
        self._nodes[r, end] = cell
        w = self._weights[r, end]
        w[:] = 0.0
        for b, wb in zip(p.blocks, p.weights):
            w[cell.index(b)] = wb

    def _set_ratios(self, r: int, lr: LocalRegion) -> None:
        """The 2D ratio vector of region r from its ends (eq. 10); nothing in 3D."""
        if self.dim == 2:
            assert isinstance(lr.entry, EdgePoint) and not isinstance(lr.exit, MeshPoint)
            lr.ratios = ratio_vector(self.topo.cell_list[lr.cell], lr.entry, lr.exit)
            self._ratios[r] = lr.ratios

    def _make_tip(self, r: int) -> None:
        """Region r becomes LR_T: keep the frozen entry, drop the exit (and its ratio)."""
        lr = self._regions[r]
        lr.exit = None
        self._set_ratios(r, lr)
        self._nodes[r, 1] = self.topo.cell_list[lr.cell]

    def _reseat_tip(self, cell: int) -> None:
        """LR_T moves to another cell around its frozen entry point (a vertex or edge point).

        Once nodes near the line drift, the parallel to the axis through LR_T's entry may
        only touch LR_T's cell at that point and go on through another cell of the point's
        star; the tip is in that one, and the entry stays the same point.
        """
        r = len(self._regions) - 1
        lr = self._regions[r]
        self._cellset.discard(lr.cell)
        lr.cell = cell
        self._cellset.add(cell)
        self._cells[r] = cell
        self._set_ratios(r, lr)
        self._set_end(r, 0, lr.entry, self.topo.cell_list[cell])
        self._nodes[r, 1] = self.topo.cell_list[cell]

    def _append(self, xs: list, first_is_new: bool) -> None:
        """Turn a trace into regions: shaft regions up to the tip's cell, then LR_T."""
        cl = self.topo.cell_list
        regs = self._regions
        new = xs if first_is_new else xs[1:]
        for cr in new:
            if cr.cell in self._cellset:
                self._drop_degenerate(cr.cell)
        self._grow(len(regs) + len(new))
        if not first_is_new:
            # The old LR_T becomes a shaft region: its exit is where the line leaves it
            # now; entry and exit are frozen from here on (eq. 10).
            r = len(regs) - 1
            lr = regs[r]
            lr.exit = ex = xs[0].exit
            self._set_ratios(r, lr)
            self._set_end(r, 1, ex, cl[lr.cell])
        for i, cr in enumerate(new):
            last = i == len(new) - 1
            cell = cl[cr.cell]
            lr = LocalRegion(cr.cell, cr.entry, None if last else cr.exit)
            r = len(regs)
            regs.append(lr)
            self._cellset.add(cr.cell)
            self._cells[r] = cr.cell
            self._set_ratios(r, lr)
            self._set_end(r, 0, cr.entry, cell)
            if last:
                self._nodes[r, 1] = cell
            else:
                self._set_end(r, 1, cr.exit, cell)

    def _drop_degenerate(self, cell: int) -> None:
        """Let the line re-enter ``cell``: allowed only if its region has zero length.

        A vertex lying on the needle line (within round-off) can drift across it as the
        tissue deforms; the line then passes on the other side of that vertex, through a
        cell that the chain holds as a zero-length region (entry = exit = the vertex).
        That region carries no contact, so it is dropped and the cell is entered anew.

        Raises:
            ValueError: the cell holds a region of non-zero length (the mesh folded).
        """
        regs = self._regions
        j = next(k for k, r in enumerate(regs) if r.cell == cell)
        r = regs[j]
        if r.exit is None or r.entry.key != r.exit.key:
            raise ValueError(f"needle line re-enters cell {cell} already in the chain")
        R = len(regs)
        arrays: tuple[np.ndarray, ...] = (self._nodes, self._weights, self._ratios, self._cells)
        for arr in arrays:
            arr[j:R - 1] = arr[j + 1:R].copy()
        del regs[j]
        self._cellset.discard(cell)


#: The tetrahedral chain is the same class (its dimension comes from the topology).
RegionChain3D = RegionChain
LocalRegion3D = LocalRegion

"""The chain of local regions along the needle in 3D: LR_array (eq. 8) on tetrahedra.

The same rules and interface as the 2D :class:`needle_dolfinx.geometry.regions.RegionChain`:
LR_array = (LR_S1, ..., LR_T) lists the tetrahedra the tip entered, in order; each region
holds the two ends of its stretch of needle, where the needle entered and left the cell,
as :class:`~needle_dolfinx.geometry.tip3d.MeshPoint` (three weights on a face's vertices,
two on an edge's, one at a vertex: the 3D counterpart of the ratio vector, eq. 10). The
weights are computed from the current coordinates when the tip leaves the cell and then
frozen (§IV.C.3); contact lengths (eq. 11) follow the deforming nodes.

The needle line is fixed in space: p(t) = o + t n, o the reference position of N_C, n the
unit axis into the tissue, t_tip the tip's depth.
"""
from __future__ import annotations

from typing import Iterator, List, Optional

import numpy as np

from needle_dolfinx.geometry.tet_topology import TetTopology
from needle_dolfinx.geometry.tip3d import (DEFAULT_TOL, Crossing3D, LineReentersCell, MeshPoint,
                                           _bary1, trace3d)

__all__ = ["MeshPoint", "LocalRegion3D", "RegionChain3D"]


class LocalRegion3D:
    """One local region LR_k: a tetrahedron the needle passes through.

    Attributes:
        cell: cell id.
        entry: where the needle entered the cell (for the first region: N_C itself).
        exit: where it leaves it; None for the tip region LR_T.
    """

    __slots__ = ("cell", "entry", "exit")

    def __init__(self, cell: int, entry: MeshPoint, exit: Optional[MeshPoint]) -> None:
        self.cell = cell
        self.entry = entry
        self.exit = exit

    @property
    def is_tip(self) -> bool:
        """True for LR_T."""
        return self.exit is None

    def __repr__(self) -> str:
        kind = "LR_T" if self.exit is None else "LR_S"
        return f"LocalRegion3D({kind}, cell={self.cell}, entry={self.entry}, exit={self.exit})"


class RegionChain3D:
    """LR_array (eq. 8) on tetrahedra, kept up to date as the tip moves.

    Per step call :meth:`update` with the current coordinates and the tip's depth. Rules
    (those of the 2D chain):

    - empty and the tip beyond N_C's current position along the axis: the first region is
      the tetrahedron of N_C's star that the axis through N_C enters (entry point N_C);
    - forward: the needle is traced from LR_T's entry point to the tip's depth, on the
      parallel to n through that point's current position; the old LR_T and every cell
      crossed before the tip's cell become shaft regions, their exits computed from the
      current coordinates and then frozen;
    - backward: while the tip is behind LR_T's entry point ((x_entry - o)·n > t_tip), LR_T
      is dropped and the previous region becomes LR_T with its frozen entry;
    - degenerate: if the line through LR_T's entry only touches LR_T's cell there and goes
      on through another cell around a vertex or edge entry, LR_T moves to that cell (same
      entry); if it goes back into the previous region's cell (the faces at the entry
      turned past the axis as the tissue moved), LR_T is dropped as on retraction and the
      previous region is traced again from its entry (its exit is then found anew:
      ``num_refolds`` counts these). Any other return into a chain cell raises.

    Arrays for the load code (R regions, end 0 = entry, end 1 = exit, or the tip for
    LR_T): ``nodes`` (R, 2, 4), the region's cell vertices for both ends, and ``weights``
    (R, 2, 4), so that end e of region r is ``weights[r, e] @ x[nodes[r, e]]``. The tip's
    weights are its barycentric coordinates in LR_T (3D eq. 7), recomputed at each update.

    Only the cells near the tip are touched per update: the trace starts in LR_T.
    """

    def __init__(self, topo: TetTopology, o: np.ndarray, n: np.ndarray, nc_block: int,
                 tol: float = DEFAULT_TOL) -> None:
        """Args:
            topo: tetrahedral topology.
            o: (3,) line origin (reference position of N_C).
            n: (3,) unit needle axis, pointing into the tissue.
            nc_block: dof block of the contact node N_C.
            tol: relative tolerance of the line trace (see :mod:`..tip3d`).
        """
        self.topo = topo
        self.o = np.array(o, dtype=float)[:3]
        self.n = np.array(n, dtype=float)[:3]
        if abs(np.linalg.norm(self.n) - 1.0) > 1e-9:
            raise ValueError(f"needle axis n must be a unit vector, |n| = {np.linalg.norm(self.n)}")
        self.nc_block = int(nc_block)
        if not 0 <= self.nc_block < topo.num_blocks:
            raise ValueError(f"nc_block {nc_block} is not a local dof block")
        self.tol = float(tol)
        self._o_list: list = self.o.tolist()
        self._n_list: list = self.n.tolist()
        self._regions: List[LocalRegion3D] = []
        self._cellset: set = set()
        #: Times LR_T was dropped because the line went back into the previous region's
        #: cell right at LR_T's entry (faces turned past the axis; see :meth:`update`).
        self.num_refolds: int = 0
        cap = 16
        self._nodes = np.zeros((cap, 2, 4), dtype=np.int32)
        self._weights = np.zeros((cap, 2, 4))
        self._cells = np.zeros(cap, dtype=np.int32)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return len(self._regions)

    def __iter__(self) -> Iterator[LocalRegion3D]:
        return iter(self._regions)

    @property
    def regions(self) -> List[LocalRegion3D]:
        """The regions LR_S1 .. LR_T (a copy of the list)."""
        return list(self._regions)

    @property
    def tip_region(self) -> Optional[LocalRegion3D]:
        """LR_T, or None if the needle is not in the tissue."""
        return self._regions[-1] if self._regions else None

    @property
    def cells(self) -> np.ndarray:
        """(R,) cell of each region, in insertion order (a view: copy to keep)."""
        return self._cells[:len(self._regions)]

    @property
    def nodes(self) -> np.ndarray:
        """(R, 2, 4) blocks of the two ends of each region (a view)."""
        return self._nodes[:len(self._regions)]

    @property
    def weights(self) -> np.ndarray:
        """(R, 2, 4) weights of the two ends on ``nodes`` (a view)."""
        return self._weights[:len(self._regions)]

    @property
    def entry_points(self) -> List[MeshPoint]:
        """Entry point of each region (the first is N_C); ``p.key`` names it uniquely."""
        return [r.entry for r in self._regions]

    @property
    def exit_points(self) -> List[Optional[MeshPoint]]:
        """Exit point of each region (None for LR_T)."""
        return [r.exit for r in self._regions]

    def depth(self, x: np.ndarray, t_tip: float) -> float:
        """Tip depth beyond N_C's current position along the axis: t_tip - (x_NC - o)·n."""
        return float(t_tip) - float((x[self.nc_block] - self.o) @ self.n)

    def contact_lengths(self, x: np.ndarray, tip: np.ndarray) -> np.ndarray:
        """Contact length of each region in the configuration ``x`` (eq. 11).

        Args:
            x: (n_blocks, 3) current coordinates.
            tip: (3,) tip position; LR_T's length runs from its entry point to it.

        Returns:
            (R,) lengths |C_exit - C_entry| (LR_T: |tip - C_entry|).
        """
        R = len(self._regions)
        if R == 0:
            return np.zeros(0)
        ends = np.einsum("rek,rekd->red", self._weights[:R], x[self._nodes[:R]])  # eq. 11
        ends[R - 1, 1] = np.asarray(tip, dtype=float)[:3]
        d = ends[:, 1] - ends[:, 0]
        return np.sqrt(np.einsum("rd,rd->r", d, d))

    # ------------------------------------------------------------------ update
    def update(self, x: np.ndarray, t_tip: float) -> bool:
        """Bring LR_array up to date for the tip at o + t_tip n in the configuration x.

        Args:
            x: (n_blocks, 3) current coordinates.
            t_tip: tip parameter along the line (depth below the reference N_C).

        Returns:
            True if regions were added or removed (the caller refreshes constraints).

        Raises:
            ValueError: the needle line leaves the local mesh while the tip is ahead.
        """
        t_tip = float(t_tip)
        n = self.n
        ox, oy, oz = self._o_list
        nx, ny, nz = self._n_list
        regs = self._regions
        changed = popped = False
        while regs:  # backward: axial coordinates relative to o, as t is
            px, py, pz = regs[-1].entry.position_list(x)
            if (px - ox) * nx + (py - oy) * ny + (pz - oz) * nz > t_tip:
                self._cellset.discard(regs.pop().cell)
                popped = True
            else:
                break
        if popped:
            changed = True
            if regs:
                self._make_tip(len(regs) - 1)
        elif not regs:
            if self.depth(x, t_tip) > 0.0:
                o_s, tau = self._axis_through(x[self.nc_block].tolist())
                xs = trace3d(self.topo, x, o_s, n, tau, -1, t_tip, self.tol,
                             start_vertex=self.nc_block)
                self._append(xs, first_is_new=True)
                changed = True
        else:
            # From LR_T's entry point as it is now, on the parallel to the axis through it
            # (the needle line itself while the shaft points stay on it).
            while True:
                lr = regs[-1]
                o_s, tau = self._axis_through(lr.entry.position_list(x))
                try:
                    xs = trace3d(self.topo, x, o_s, n, tau, lr.cell, t_tip, self.tol,
                                 start_point=lr.entry, exclude=self._cellset - {lr.cell})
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
            if xs[0].cell != lr.cell:
                self._reseat_tip(xs[0].cell)
                changed = True
            if len(xs) > 1:
                self._append(xs, first_is_new=False)
                changed = True
        if regs:
            self._set_tip_weights(x, ox + t_tip * nx, oy + t_tip * ny, oz + t_tip * nz)
        return changed

    # ------------------------------------------------------------------ internals
    def _axis_through(self, p: list):
        """(o', τ): the parallel to the axis through p is o' + t n with the needle's own
        parameter t, and p = o' + τ n."""
        ox, oy, oz = self._o_list
        nx, ny, nz = self._n_list
        rx, ry, rz = p[0] - ox, p[1] - oy, p[2] - oz
        tau = rx * nx + ry * ny + rz * nz
        return [ox + rx - tau * nx, oy + ry - tau * ny, oz + rz - tau * nz], tau

    def _grow(self, need: int) -> None:
        cap = len(self._cells)
        if need <= cap:
            return
        new = max(need, 2 * cap)

        def grown(old: np.ndarray) -> np.ndarray:
            arr = np.zeros((new,) + old.shape[1:], dtype=old.dtype)
            arr[:cap] = old
            return arr

        self._nodes, self._weights, self._cells = grown(self._nodes), grown(self._weights), grown(self._cells)

    def _set_end(self, r: int, end: int, p: MeshPoint, cell: list) -> None:
        self._nodes[r, end] = cell
        w = self._weights[r, end]
        w[:] = 0.0
        for b, wb in zip(p.blocks, p.weights):
            w[cell.index(b)] = wb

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
        self._set_end(r, 0, lr.entry, self.topo.cell_list[cell])
        self._nodes[r, 1] = self.topo.cell_list[cell]

    def _make_tip(self, r: int) -> None:
        """Region r becomes LR_T: keep the frozen entry, drop the exit."""
        lr = self._regions[r]
        lr.exit = None
        self._nodes[r, 1] = self.topo.cell_list[lr.cell]

    def _append(self, xs: List[Crossing3D], first_is_new: bool) -> None:
        """Turn a trace into regions: shaft regions up to the tip's cell, then LR_T."""
        cl = self.topo.cell_list
        regs = self._regions
        new = xs if first_is_new else xs[1:]
        for cr in new:
            if cr.cell in self._cellset:
                raise ValueError(f"needle line re-enters cell {cr.cell} already in the chain")
        self._grow(len(regs) + len(new))
        if not first_is_new:
            # The old LR_T becomes a shaft region: its exit is where the line leaves it
            # now, frozen from here on.
            r = len(regs) - 1
            regs[r].exit = xs[0].exit
            self._set_end(r, 1, xs[0].exit, cl[regs[r].cell])
        for i, cr in enumerate(new):
            last = i == len(new) - 1
            cell = cl[cr.cell]
            lr = LocalRegion3D(cr.cell, cr.entry, None if last else cr.exit)
            r = len(regs)
            regs.append(lr)
            self._cellset.add(cr.cell)
            self._cells[r] = cr.cell
            self._set_end(r, 0, cr.entry, cell)
            if last:
                self._nodes[r, 1] = cell
            else:
                self._set_end(r, 1, cr.exit, cell)

    def _set_tip_weights(self, x: np.ndarray, tx: float, ty: float, tz: float) -> None:
        r = len(self._regions) - 1
        cell = self.topo.cell_list[self._regions[r].cell]
        self._weights[r, 1] = _bary1([x[v].tolist() for v in cell], tx, ty, tz)

"""P1 triangle-mesh topology as plain numpy arrays, built once.

The needle geometry (tip location, line tracing, local regions) runs every time step, so
it must not call DOLFINx: :class:`CellTopology` copies what it needs out of a P1 vector
function space once, and everything afterwards is numpy (or plain Python on the few
cells along the needle).

Conventions (``docs/design.md``):

- Cell vertices are P1 dof *blocks* (rows of ``x = X + u.reshape(-1, 2)``), reordered so
  that every cell is counterclockwise in the reference configuration. Local vertices
  0, 1, 2 are the paper's P_i, P_j, P_m.
- Edge ``e`` of a cell joins local vertices ``e`` and ``(e + 1) % 3``: edge 0 = P_iP_j,
  edge 1 = P_jP_m, edge 2 = P_mP_i (the order of the ratio vector, eq. 10).

Under MPI every array is the calling rank's *local* mesh: owned cells followed by ghost
cells, and owned dof blocks followed by ghost blocks, as DOLFINx numbers them locally.
Neighbours and vertex stars stop at the boundary of that local mesh (``-1``), which is
the partition boundary as well as the physical one.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["CellTopology"]


class CellTopology:
    """Triangles, reference coordinates, cell neighbours and vertex stars of a P1 mesh.

    Attributes:
        cells: (ncells, 3) int32 dof-block ids per cell, counterclockwise in ``X``.
        X: (nblocks, 2) float64 reference coordinates of each dof block.
        neighbors: (ncells, 3) int32; ``neighbors[c, e]`` is the cell across edge ``e``
            (local vertices ``e``, ``(e + 1) % 3``) of cell ``c``, -1 on the boundary of
            the local mesh.
        star_ptr: (nblocks + 1,) int64 CSR offsets of the vertex -> cells star.
        star_cells: (3 * ncells,) int32 CSR cell ids: the cells around block ``v`` are
            ``star_cells[star_ptr[v]:star_ptr[v + 1]]``.
        h_min: shortest edge length in the reference configuration.
        num_owned_cells: cells owned by this rank (the first ones); all of them in serial.
        num_owned_blocks: dof blocks owned by this rank (the first ones).
    """

    def __init__(self, cells: np.ndarray, X: np.ndarray,
                 num_owned_cells: Optional[int] = None,
                 num_owned_blocks: Optional[int] = None) -> None:
        cells = np.array(cells, dtype=np.int32, copy=True)
        X = np.ascontiguousarray(np.asarray(X, dtype=np.float64)[:, :2])
        if cells.ndim != 2 or cells.shape[1] != 3:
            raise ValueError(f"cells must have shape (ncells, 3), got {cells.shape}")
        if cells.size and (cells.min() < 0 or cells.max() >= len(X)):
            raise ValueError("cells refer to blocks outside X")
        nb = len(X)

        # Orientation: swap the last two vertices of every clockwise cell, so that the
        # signed areas (eq. 7) are positive inside every cell in the reference state.
        p0, p1, p2 = X[cells[:, 0]], X[cells[:, 1]], X[cells[:, 2]]
        area2 = ((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
                 - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))
        if np.any(area2 == 0.0):
            raise ValueError(f"{int(np.sum(area2 == 0.0))} degenerate (zero-area) cells")
        cw = area2 < 0.0
        cells[cw, 1], cells[cw, 2] = cells[cw, 2].copy(), cells[cw, 1].copy()

        # Neighbours: key every edge by its sorted vertex pair; the two half-edges of an
        # interior edge are adjacent after sorting the keys.
        nc = len(cells)
        a = cells.ravel()  # vertex e of cell c at 3c + e
        b = cells[:, [1, 2, 0]].ravel()  # vertex e + 1
        lo = np.minimum(a, b).astype(np.int64)
        hi = np.maximum(a, b).astype(np.int64)
        key = lo * nb + hi
        order = np.argsort(key, kind="stable")
        ks = key[order]
        if len(ks) > 2 and np.any(ks[2:] == ks[:-2]):
            raise ValueError("non-manifold mesh: an edge is shared by more than two cells")
        same = ks[1:] == ks[:-1]
        h1, h2 = order[:-1][same], order[1:][same]
        nbr = np.full(3 * nc, -1, dtype=np.int32)
        nbr[h1] = h2 // 3
        nbr[h2] = h1 // 3

        # Vertex star (CSR): the cells around each block, for passing through vertices.
        flat = cells.ravel()
        star_order = np.argsort(flat, kind="stable")
        counts = np.bincount(flat, minlength=nb)
        star_ptr = np.zeros(nb + 1, dtype=np.int64)
        np.cumsum(counts, out=star_ptr[1:])

        edge_len = np.hypot(*(X[b] - X[a]).T) if nc else np.zeros(0)

        self.cells: np.ndarray = cells
        self.X: np.ndarray = X
        self.neighbors: np.ndarray = nbr.reshape(nc, 3)
        self.star_ptr: np.ndarray = star_ptr
        self.star_cells: np.ndarray = (star_order // 3).astype(np.int32)
        self.h_min: float = float(edge_len.min()) if nc else 0.0
        self.num_owned_cells: int = nc if num_owned_cells is None else int(num_owned_cells)
        self.num_owned_blocks: int = nb if num_owned_blocks is None else int(num_owned_blocks)
        # Python lists of the same data: the per-step code walks a handful of cells,
        # where list indexing is several times cheaper than numpy scalar indexing.
        self.cell_list: list = cells.tolist()
        self.neighbor_list: list = self.neighbors.tolist()
        self._star_ptr_list: list = star_ptr.tolist()
        self._star_cells_list: list = self.star_cells.tolist()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, cells: np.ndarray, X: np.ndarray) -> "CellTopology":
        """Topology of a triangle mesh given as arrays (serial, no DOLFINx needed).

        Args:
            cells: (ncells, 3) vertex ids, any orientation.
            X: (nvertices, 2) (or (nvertices, 3)) reference coordinates.
        """
        return cls(cells, X)

    @classmethod
    def from_space(cls, V) -> "CellTopology":
        """Topology of a P1 vector function space (DOLFINx), built once.

        Args:
            V: P1 vector Lagrange space on a triangle mesh. Its dof blocks are the mesh
                vertices; ``x = X + u.x.array.reshape(-1, 2)`` are their current positions.

        Returns:
            The rank's local topology (owned cells then ghosts; owned blocks then ghosts).
        """
        from needle_dolfinx import compat  # DOLFINx only at construction

        cells = compat.dofmap_array(V)
        if cells.shape[1] != 3:
            raise ValueError(f"expected a P1 space on triangles, got {cells.shape[1]} "
                             "dofs per cell")
        X = V.tabulate_dof_coordinates()[:, :2]
        tdim = V.mesh.topology.dim
        n_own_cells = V.mesh.topology.index_map(tdim).size_local
        n_own_blocks = V.dofmap.index_map.size_local
        return cls(cells, X, n_own_cells, n_own_blocks)

    # ------------------------------------------------------------------ queries
    @property
    def num_cells(self) -> int:
        """Local cells, ghosts included."""
        return len(self.cells)

    @property
    def num_blocks(self) -> int:
        """Local dof blocks (vertices), ghosts included."""
        return len(self.X)

    def star(self, v: int) -> np.ndarray:
        """Cells that have block ``v`` as a vertex."""
        return self.star_cells[self.star_ptr[v]:self.star_ptr[v + 1]]

    def star_list(self, v: int) -> list:
        """Same as :meth:`star`, as a Python list (cheap for per-step use)."""
        return self._star_cells_list[self._star_ptr_list[v]:self._star_ptr_list[v + 1]]

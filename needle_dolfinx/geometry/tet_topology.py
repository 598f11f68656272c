"""P1 tetrahedral-mesh topology as plain numpy arrays, built once (the 3D CellTopology).

As :class:`needle_dolfinx.geometry.topology.CellTopology` does for triangles, this copies
what the needle geometry needs out of a P1 vector space once; the per-step code (tip walk,
line trace, region chain) then touches a few tetrahedra in plain Python.

Conventions (``docs/design.md``, "3D geometry"):

- Cell vertices are P1 dof blocks (rows of ``x = X + u.reshape(-1, 3)``), reordered so
  that every tetrahedron is positively oriented in the reference configuration:
  det(x_1 - x_0, x_2 - x_0, x_3 - x_0) > 0.
- Face ``f`` of a cell is the face opposite local vertex ``f``; ``neighbors[c, f]`` is the
  cell across it (-1 on the boundary of the local mesh).

Under MPI every array is the calling rank's local mesh (owned cells then ghosts), as for
the 2D topology.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["TetTopology", "signed_volumes6"]


def signed_volumes6(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Six times the signed volume of each tetrahedron, det(x_1 - x_0, x_2 - x_0, x_3 - x_0)."""
    p = x[cells]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    return np.einsum("ij,ij->i", a, np.cross(b, c))


class TetTopology:
    """Tetrahedra, reference coordinates, face neighbours and vertex stars of a P1 mesh.

    Attributes:
        cells: (ncells, 4) int32 dof-block ids per cell, positively oriented in ``X``.
        X: (nblocks, 3) float64 reference coordinates of each dof block.
        neighbors: (ncells, 4) int32; ``neighbors[c, f]`` is the cell across the face
            opposite local vertex ``f`` of cell ``c``, -1 on the boundary of the local mesh.
        star_ptr: (nblocks + 1,) int64 CSR offsets of the vertex -> cells star.
        star_cells: (4 * ncells,) int32 CSR cell ids.
        h_min: shortest edge length in the reference configuration.
        num_owned_cells, num_owned_blocks: the rank's owned cells and blocks (the first ones).
    """

    def __init__(self, cells: np.ndarray, X: np.ndarray,
                 num_owned_cells: Optional[int] = None,
                 num_owned_blocks: Optional[int] = None) -> None:
        cells = np.array(cells, dtype=np.int32, copy=True)
        X = np.ascontiguousarray(np.asarray(X, dtype=np.float64)[:, :3])
        if cells.ndim != 2 or cells.shape[1] != 4:
            raise ValueError(f"cells must have shape (ncells, 4), got {cells.shape}")
        if X.shape[1] != 3:
            raise ValueError(f"X must have 3 coordinates per block, got {X.shape[1]}")
        if cells.size and (cells.min() < 0 or cells.max() >= len(X)):
            raise ValueError("cells refer to blocks outside X")
        nb, nc = len(X), len(cells)

        # Orientation: swap local vertices 2 and 3 of every negative cell, so that the
        # signed volumes (3D eq. 7) are positive inside every cell in the reference state.
        vol6 = signed_volumes6(X, cells) if nc else np.zeros(0)
        if np.any(vol6 == 0.0):
            raise ValueError(f"{int(np.sum(vol6 == 0.0))} degenerate (zero-volume) cells")
        neg = vol6 < 0.0
        cells[neg, 2], cells[neg, 3] = cells[neg, 3].copy(), cells[neg, 2].copy()

        # Face neighbours: face f of cell c (the vertices other than f) keyed by its sorted
        # vertex triple; the two copies of an interior face are adjacent after sorting.
        others = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
        faces = np.sort(cells[:, others], axis=2).reshape(-1, 3).astype(np.int64)  # 4c + f
        order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
        fs = faces[order]
        same = np.all(fs[1:] == fs[:-1], axis=1)
        if len(fs) > 2 and np.any(same[1:] & same[:-1]):
            raise ValueError("non-manifold mesh: a face is shared by more than two cells")
        h1, h2 = order[:-1][same], order[1:][same]
        nbr = np.full(4 * nc, -1, dtype=np.int32)
        nbr[h1] = h2 // 4
        nbr[h2] = h1 // 4

        flat = cells.ravel()
        star_order = np.argsort(flat, kind="stable")
        star_ptr = np.zeros(nb + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=nb), out=star_ptr[1:])

        if nc:
            ii, jj = np.triu_indices(4, 1)
            e = X[cells[:, jj]] - X[cells[:, ii]]
            h_min = float(np.sqrt((e * e).sum(-1)).min())
        else:
            h_min = 0.0

        self.cells: np.ndarray = cells
        self.X: np.ndarray = X
        self.neighbors: np.ndarray = nbr.reshape(nc, 4)
        self.star_ptr: np.ndarray = star_ptr
        self.star_cells: np.ndarray = (star_order // 4).astype(np.int32)
        self.h_min: float = h_min
        self.num_owned_cells: int = nc if num_owned_cells is None else int(num_owned_cells)
        self.num_owned_blocks: int = nb if num_owned_blocks is None else int(num_owned_blocks)
        # Python lists of the same data for the per-step walks (cheap scalar indexing).
        self.cell_list: list = cells.tolist()
        self.neighbor_list: list = self.neighbors.tolist()
        self._star_ptr_list: list = star_ptr.tolist()
        self._star_cells_list: list = self.star_cells.tolist()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, cells: np.ndarray, X: np.ndarray) -> "TetTopology":
        """Topology of a tetrahedral mesh given as arrays (serial, no DOLFINx needed).

        Args:
            cells: (ncells, 4) vertex ids, any orientation.
            X: (nvertices, 3) reference coordinates.
        """
        return cls(cells, X)

    @classmethod
    def from_space(cls, V) -> "TetTopology":
        """Topology of a P1 vector function space on tetrahedra (DOLFINx), built once.

        Args:
            V: P1 vector Lagrange space on a tetrahedral mesh; ``x = X +
                u.x.array.reshape(-1, 3)`` are the current positions of its dof blocks.
        """
        from needle_dolfinx import compat  # DOLFINx only at construction

        cells = compat.dofmap_array(V)
        if cells.shape[1] != 4:
            raise ValueError(f"expected a P1 space on tetrahedra, got {cells.shape[1]} "
                             "dofs per cell")
        X = V.tabulate_dof_coordinates()[:, :3]
        tdim = V.mesh.topology.dim
        return cls(cells, X, V.mesh.topology.index_map(tdim).size_local,
                   V.dofmap.index_map.size_local)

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

    def edge_star_list(self, a: int, b: int) -> list:
        """Cells that have both blocks ``a`` and ``b`` as vertices (the cells around an edge)."""
        cl = self.cell_list
        return [c for c in self.star_list(a) if b in cl[c]]

"""P1 simplex-mesh topology (triangles or tetrahedra) as plain numpy arrays, built once.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.topology`.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["CellTopology", "TetTopology", "FACETS", "signed_volumes"]

#: Local vertices of each facet, by the dimension d: facet k of a cell is
#: ``cell[FACETS[d][k]]``.
FACETS = {2: np.array([[0, 1], [1, 2], [2, 0]]),
          3: np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])}

#: The facet opposite each local vertex, by the dimension (the walk of eq. 7 steps
#: across the facet opposite the most negative barycentric coordinate).
OPPOSITE = {2: [1, 2, 0], 3: [0, 1, 2, 3]}


def signed_volumes(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """d! times the signed measure of each simplex, det(x_1 - x_0, ..., x_d - x_0).

    Args:
        x: (n_blocks, d) coordinates.
        cells: (ncells, d + 1) vertex ids.

    Returns:
        (ncells,) twice the signed areas (d = 2) or six times the signed volumes (d = 3).
    """
    p = x[cells]
    if cells.shape[1] == 3:
        a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    return np.einsum("ij,ij->i", a, np.cross(b, c))


class CellTopology:
    """Simplices, reference coordinates, facet neighbours and vertex stars of a P1 mesh.

    Attributes:
        dim: 2 (triangles) or 3 (tetrahedra).
        cells: (ncells, dim + 1) int32 dof-block ids per cell, positively oriented in ``X``.
        X: (nblocks, dim) float64 reference coordinates of each dof block.
        neighbors: (ncells, dim + 1) int32; ``neighbors[c, k]`` is the cell across facet
            ``k`` of cell ``c`` (:data:`FACETS`), -1 on the boundary of the local mesh.
        opposite: the facet opposite each local vertex (:data:`OPPOSITE`).
        star_ptr: (nblocks + 1,) int64 CSR offsets of the vertex -> cells star.
        star_cells: ((dim + 1) * ncells,) int32 CSR cell ids: the cells around block ``v``
            are ``star_cells[star_ptr[v]:star_ptr[v + 1]]``.
        h_min: shortest edge length in the reference configuration.
        num_owned_cells: cells owned by this rank (the first ones); all of them in serial.
        num_owned_blocks: dof blocks owned by this rank (the first ones).
    """

    def __init__(self, cells: np.ndarray, X: np.ndarray,
                 num_owned_cells: Optional[int] = None,
                 num_owned_blocks: Optional[int] = None) -> None:
        cells = np.array(cells, dtype=np.int32, copy=True)
        if cells.ndim != 2 or cells.shape[1] not in (3, 4):
            raise ValueError(f"cells must have shape (ncells, 3) (triangles) or (ncells, 4) "
                             f"(tetrahedra), got {cells.shape}")
        nv = cells.shape[1]
        dim = nv - 1
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] < dim:
            raise ValueError(f"X must have {dim} coordinates per block, got shape {X.shape}")
        X = np.ascontiguousarray(X[:, :dim])
        if cells.size and (cells.min() < 0 or cells.max() >= len(X)):
            raise ValueError("cells refer to blocks outside X")
        nb, nc = len(X), len(cells)

        # Orientation: swap the last two vertices of every negative cell, so that the
        # signed areas / volumes (eq. 7) are positive inside every cell in the reference
        # state.
        vol = signed_volumes(X, cells) if nc else np.zeros(0)
        if np.any(vol == 0.0):
            kind = "zero-area" if dim == 2 else "zero-volume"
            raise ValueError(f"{int(np.sum(vol == 0.0))} degenerate ({kind}) cells")
        neg = vol < 0.0
        cells[neg, dim - 1], cells[neg, dim] = cells[neg, dim].copy(), cells[neg, dim - 1].copy()

        # Facet neighbours: facet k of cell c keyed by its sorted vertices; the two copies
        # of an interior facet are adjacent after a stable sort of the keys.
        facets = np.sort(cells[:, FACETS[dim]], axis=2).reshape(-1, dim).astype(np.int64)
        order = np.lexsort(facets.T[::-1])  # facet k of cell c at nv c + k
        fs = facets[order]
        same = np.all(fs[1:] == fs[:-1], axis=1)
        if len(fs) > 2 and np.any(same[1:] & same[:-1]):
            what = "an edge" if dim == 2 else "a face"
            raise ValueError(f"non-manifold mesh: {what} is shared by more than two cells")
        h1, h2 = order[:-1][same], order[1:][same]
        nbr = np.full(nv * nc, -1, dtype=np.int32)
        nbr[h1] = h2 // nv
        nbr[h2] = h1 // nv

        # Vertex star (CSR): the cells around each block, for passing through vertices.
        flat = cells.ravel()
        star_order = np.argsort(flat, kind="stable")
        star_ptr = np.zeros(nb + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=nb), out=star_ptr[1:])

        if nc:
            ii, jj = np.triu_indices(nv, 1)
            e = X[cells[:, jj]] - X[cells[:, ii]]
            h_min = float(np.sqrt((e * e).sum(-1)).min())
        else:
            h_min = 0.0

        self.dim: int = dim
        self.cells: np.ndarray = cells
        self.X: np.ndarray = X
        self.neighbors: np.ndarray = nbr.reshape(nc, nv)
        self.opposite: list = OPPOSITE[dim]
        self.star_ptr: np.ndarray = star_ptr
        self.star_cells: np.ndarray = (star_order // nv).astype(np.int32)
        self.h_min: float = h_min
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
        """Topology of a triangle or tetrahedral mesh given as arrays (serial, no DOLFINx).

        Args:
            cells: (ncells, d + 1) vertex ids, any orientation (d = 2 or 3).
            X: (nvertices, d) (or more columns: the first d are used) reference coordinates.

        Returns:
            The topology; its dimension is that of the cells.
        """
        return cls(cells, X)

    @classmethod
    def from_space(cls, V) -> "CellTopology":
        """Topology of a P1 vector function space (DOLFINx) on triangles or tetrahedra.

        Args:
            V: P1 vector Lagrange space. Its dof blocks are the mesh vertices;
                ``x = X + u.x.array.reshape(-1, d)`` are their current positions.

        Returns:
            The rank's local topology (owned cells then ghosts; owned blocks then ghosts).
        """
        from needle_dolfinx import compat  # DOLFINx only at construction

        tdim = V.mesh.topology.dim
        cells = compat.dofmap_array(V)
        if cells.shape[1] != tdim + 1:
            kind = {2: "triangles", 3: "tetrahedra"}.get(tdim, f"{tdim}D cells")
            raise ValueError(f"expected a P1 space on {kind}, got {cells.shape[1]} dofs per cell")
        X = V.tabulate_dof_coordinates()[:, :tdim]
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


#: The tetrahedral topology is the same class (its dimension comes from the cells).
TetTopology = CellTopology

"""The needle band: the cells around the needle path, the same on every process.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.band`.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.geometry.topology import CellTopology
from needle_dolfinx.numerics.kernels import jit


@jit
def _gather_blocks(out, u, v, a, band_blocks, local_blocks, dim):
    """out[:, dim b + d] = (u, v, a)[dim l + d] for the pairs (b, l): band <- local, unrolled."""
    for k in range(band_blocks.size):
        b, l = dim * band_blocks[k], dim * local_blocks[k]
        for d in range(dim):
            out[0, b + d] = u[l + d]
            out[1, b + d] = v[l + d]
            out[2, b + d] = a[l + d]


class NeedleBand:
    """Cells within ``width`` of the segment o - back n .. o + ahead n, replicated.

    Args:
        V: the displacement space (P1, or P2 whose vertex dofs are used), on triangles
            (2D) or tetrahedra (3D).
        o: a point of the needle line (N_C's reference position), (dim,).
        n: unit axis, (dim,).
        ahead: length of the path into the tissue to cover, m.
        back: length behind o to cover (tissue dragged outwards by retraction), m.
        width: lateral half-width, m.
    """

    def __init__(self, V, o: np.ndarray, n: np.ndarray, ahead: float, back: float, width: float) -> None:
        msh = V.mesh
        self.comm = msh.comm
        #: the lateral half-width, m
        self.width = float(width)
        dim = self.dim = msh.topology.dim
        nv = dim + 1  # vertices of a cell
        imap = V.dofmap.index_map
        self.n_owned_blocks = imap.size_local
        n_own_cells = msh.topology.index_map(msh.topology.dim).size_local
        cells = compat.dofmap_array(V)[:n_own_cells, :nv]  # vertex dofs come first (P1, P2)
        X = V.tabulate_dof_coordinates()[:, :dim]
        if dim == 3:
            X = self._vertex_coordinates(V, X)
        rel = X - o
        along = rel @ n
        if dim == 2:
            across = np.abs(rel @ np.array([-n[1], n[0]]))
        else:  # distance from the line
            across = np.linalg.norm(rel - along[:, None] * n, axis=1)
        near = (along >= -back - width) & (along <= ahead + width) & (across <= width)
        keep = near[cells].any(axis=1)
        self._local_cell_ids = np.flatnonzero(keep)
        local_cells = cells[keep]
        n_local = imap.size_local + imap.num_ghosts
        l2g = imap.local_to_global(np.arange(n_local, dtype=np.int32))
        g_cells = l2g[local_cells]
        g_blocks, idx = np.unique(g_cells, return_index=True)
        g_coords = X[local_cells.ravel()[idx]]
        owner = np.full(len(g_cells), self.comm.rank)
        if self.comm.size > 1:
            owner = np.concatenate(self.comm.allgather(owner))
            g_cells = np.concatenate(self.comm.allgather(g_cells))
            g_blocks = np.concatenate(self.comm.allgather(g_blocks))
            g_coords = np.concatenate(self.comm.allgather(g_coords))
        self._owner_all = owner
        self.global_blocks, first = np.unique(g_blocks, return_index=True)
        self.X = np.ascontiguousarray(g_coords[first])
        band_cells = np.searchsorted(self.global_blocks, g_cells).reshape(-1, nv)
        self._cell_order = None
        if dim == 3:
            band_cells = self._canonical(band_cells)
        else:
            self.cell_owner = owner  # the process that owns each band cell
        self.topo = CellTopology.from_arrays(band_cells, self.X)
        # Local index of every band block on this process (-1: not here).
        order = np.argsort(l2g)
        pos = np.searchsorted(l2g[order], self.global_blocks)
        pos = np.minimum(pos, len(order) - 1)
        here = l2g[order][pos] == self.global_blocks
        self.local = np.where(here, order[pos], -1).astype(np.int64)
        self.owned = (self.local >= 0) & (self.local < self.n_owned_blocks)
        self._own_band = np.flatnonzero(self.owned)
        self._own_local = self.local[self._own_band]
        self.num_blocks = len(self.global_blocks)

    @staticmethod
    def _vertex_coordinates(V, X_tab: np.ndarray) -> np.ndarray:
        """The vertex blocks' coordinates as the mesh holds them (bit for bit the mesher's).

        ``tabulate_dof_coordinates`` pushes each dof forward through the coordinate map of
        the first cell it meets, which differs by ~1 ulp with the cell, so with the
        partition: a tip at N_C's depth to 1e-17 m would then enter the tissue one step
        apart in serial and in parallel. Vertex dof i of a cell is its geometry node i
        (P1 geometry; P1 or the vertex dofs of P2)."""
        msh = V.mesh
        nv = msh.topology.dim + 1
        cells = compat.dofmap_array(V)[:, :nv]
        geo = msh.geometry.dofmap.array.reshape(len(cells), -1)[:, :nv]
        X = X_tab.copy()
        X[cells.ravel()] = msh.geometry.x[geo.ravel(), :3]
        if not np.allclose(X, X_tab, rtol=0.0, atol=1e-9 * max(np.abs(X_tab).max(), 1e-300)):
            raise RuntimeError("NeedleBand: the space's vertex dofs do not match the mesh geometry")
        return X

    def _canonical(self, band_cells: np.ndarray) -> np.ndarray:
        """Number the band by geometry alone: blocks in lexicographic order of their
        reference coordinates, each cell's vertices ascending, cells in lexicographic
        order of their vertices. The global dof numbering of DOLFINx depends on the
        partition; this does not, so the tie-breaks of the 3D line trace (lowest cell,
        lowest block) and every sum over the band run alike in serial and on any number
        of processes."""
        perm = np.lexsort(self.X.T[::-1])  # by x, then y, then z
        rank_of = np.empty_like(perm)
        rank_of[perm] = np.arange(len(perm))
        self.global_blocks, self.X = self.global_blocks[perm], np.ascontiguousarray(self.X[perm])
        cells = np.sort(rank_of[band_cells], axis=1)
        order = np.lexsort(cells.T[::-1])
        self._cell_order = order
        self.cell_owner = self._owner_all[order]
        return cells[order]

    @property
    def num_cells(self) -> int:
        return self.topo.num_cells

    def facet_blocks(self, msh, facets: np.ndarray) -> np.ndarray:
        """The band blocks of local facets of the mesh, the same on every process.

        Args:
            msh: the mesh of the band's space.
            facets: local facet indices (e.g. ``facet_tags.find(tag)``; ghosts allowed).

        Returns:
            (nf, dim) the facets' vertex blocks, each row ascending, rows ascending and
            unique; a facet with a vertex outside the band left out.
        """
        from scipy.spatial import cKDTree  # only a scene with the tube pays its import
        dim = self.dim
        xf = compat.entity_coordinates(msh, dim - 1, facets)[:, :, :dim].reshape(-1, dim)
        if self.comm.size > 1:
            xf = np.concatenate(self.comm.allgather(xf))
        dist, blocks = cKDTree(self.X).query(xf) if len(xf) else (np.zeros(0), np.zeros(0, dtype=np.int64))
        scale = max(float(np.abs(self.X).max()), 1e-300)
        inside = (dist <= 1e-12 * scale).reshape(-1, dim).all(axis=1)
        tri = np.sort(np.asarray(blocks, dtype=np.int64).reshape(-1, dim)[inside], axis=1)
        return np.unique(tri, axis=0) if len(tri) else tri

    def nearest_block(self, p: np.ndarray) -> int:
        """The band block nearest to p (the same on every process)."""
        return int(np.argmin(np.linalg.norm(self.X - p, axis=1)))

    def gather(self, u: np.ndarray, v: np.ndarray, a: np.ndarray) -> list[np.ndarray]:
        """Local unrolled arrays u, v, a (dof = dim block + d) -> band arrays (dim num_blocks,)."""
        out = np.zeros((3, self.dim * self.num_blocks))
        _gather_blocks(out, u, v, a, self._own_band, self._own_local, self.dim)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return list(out)

    def gather_dofs(self, a: np.ndarray, dofs: np.ndarray) -> np.ndarray:
        """Values of the local unrolled array a at band dofs (the same on every process)."""
        dim = self.dim
        blocks, comp = dofs // dim, dofs % dim
        loc = self.local[blocks]
        out = np.where(self.owned[blocks], a[dim * np.maximum(loc, 0) + comp], 0.0)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    def local_dofs(self, dofs: np.ndarray) -> np.ndarray:
        """Local index of band dofs on this process (owned or ghost), -1 where absent."""
        dim = self.dim
        loc = self.local[dofs // dim]
        return np.where(loc >= 0, dim * loc + dofs % dim, -1)

    def add_to_local(self, f: np.ndarray, dofs: np.ndarray, values: np.ndarray) -> None:
        """f[local(dofs)] += values for the dofs this process owns (each force once)."""
        dim = self.dim
        blocks = dofs // dim
        own = self.owned[blocks]
        f += np.bincount(dim * self.local[blocks[own]] + dofs[own] % dim, weights=values[own], minlength=f.size)

    def cell_data(self, local_values: np.ndarray) -> np.ndarray:
        """Per-cell values of the local mesh (e.g. layer tags) in band cell order."""
        vals = np.asarray(local_values)[self._local_cell_ids]
        if self.comm.size > 1:
            vals = np.concatenate(self.comm.allgather(vals))
        return vals if self._cell_order is None else vals[self._cell_order]

    def fixed_dofs(self, fixed_local_blocks: np.ndarray, held_local_dofs: np.ndarray | None = None) -> np.ndarray:
        """Band dofs that are fixed (Dirichlet), known everywhere: every component of the
        fixed blocks, and the held local unrolled dofs (one component of a block, e.g. u_r
        on the axis)."""
        mark = np.zeros(self.num_blocks)
        is_fixed = np.zeros(self.n_owned_blocks + 1, dtype=bool)
        own_fixed = fixed_local_blocks[fixed_local_blocks < self.n_owned_blocks]
        is_fixed[own_fixed] = True
        mark[self._own_band] = is_fixed[self._own_local]
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, mark, op=MPI.MAX)
        b = np.flatnonzero(mark > 0)
        out = np.concatenate([self.dim * b + d for d in range(self.dim)])
        if held_local_dofs is None or len(held_local_dofs) == 0:
            return out
        dim = self.dim
        held = np.asarray(held_local_dofs, dtype=np.int64)
        is_held = np.zeros(dim * (self.n_owned_blocks + 1), dtype=bool)
        is_held[held[held < dim * self.n_owned_blocks]] = True
        dmark = np.zeros(dim * self.num_blocks)
        for d in range(dim):
            dmark[dim * self._own_band + d] = is_held[dim * self._own_local + d]
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, dmark, op=MPI.MAX)
        return np.union1d(out, np.flatnonzero(dmark > 0))

"""Columns of A^{-1} on the few dofs T of the local regions, computed once per dof.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.columns`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat


@dataclass
class Selection:
    """The active dofs T (band numbering) and what a column class prepared for them."""

    dofs: np.ndarray
    rows: np.ndarray  # which stored column each dof uses
    data: Any = None


class _ColumnCache:
    """Bookkeeping shared by the column classes: band dof -> stored column, lazily."""

    def __init__(self, dyn, band) -> None:
        self.dyn, self.band = dyn, band
        self._colmap = np.full(band.dim * band.num_blocks, -1, dtype=np.int64)
        self.count = 0
        #: solves spent on columns (one per dof, or per dof again after :meth:`invalidate`)
        self.solves = 0

    def invalidate(self) -> None:
        """Forget every column: A changed (a nonlinear tissue's new Jacobian).

        The next :meth:`select` recomputes the columns it needs with the new factors;
        whoever holds blocks built from them (LocalSystem.refresh) must rebuild them too.
        """
        self._colmap[:] = -1
        self.count = 0

    def _rows(self, dofs: np.ndarray) -> np.ndarray:
        """Stored column of each band dof, computing the missing ones (collectively)."""
        out = self._colmap[dofs]
        for i in np.flatnonzero(out < 0):
            t = int(dofs[i])
            out[i] = self._colmap[t] = self._compute(t)
            self.count += 1
            self.solves += 1
        return out

    def _unit(self, vec, t: int) -> None:
        """vec = e_t (the band dof t; nonzero only on its owner)."""
        vec.array[:] = 0.0
        lt = int(self.band.local_dofs(np.array([t]))[0])
        if 0 <= lt < self.dyn.n_owned:
            vec.array[lt] = 1.0

    def _compute(self, t: int) -> int:
        raise NotImplementedError


class GreensColumns(_ColumnCache):
    """Columns A^{-1} e_t of single dofs, each computed once with the factorized A.

    The increment the local system works on is Δu itself (local array).

    Args:
        dyn: the tissue dynamics (its KSP and layout).
        band: the needle band (band dof -> local dof).
    """

    def __init__(self, dyn, band) -> None:
        super().__init__(dyn, band)
        self._w = fem.Function(dyn.V)
        self._e = dyn.A.createVecRight()
        # Row j holds the local part of A^{-1} e_t for the j-th dof met: contiguous, so
        # that the correction Σ_j c_j Z_j is one product over rows, without copies.
        self.Z = np.zeros((64, dyn.u.x.array.size))

    def select(self, dofs: np.ndarray) -> Selection:
        """Prepare the band dofs T (collective: may compute columns)."""
        return Selection(dofs, self._rows(dofs), self.band.local_dofs(dofs))

    def block(self, sel: Selection) -> np.ndarray:
        """(A^{-1})_TT, each entry summed from the owner of its row."""
        loc = sel.data
        own = (loc >= 0) & (loc < self.dyn.n_owned)
        out = np.zeros((len(sel.rows), len(sel.dofs)))
        out[:, own] = self.Z[np.ix_(sel.rows, loc[own])]
        if self.dyn.comm.size > 1:
            self.dyn.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    def restrict(self, sel: Selection, du: np.ndarray) -> np.ndarray:
        """Δu on T, the same on every process."""
        return self.band.gather_dofs(du, sel.dofs)

    def apply(self, sel: Selection, c: np.ndarray, du: np.ndarray) -> None:
        """du += A^{-1} E_T c (local entries).

        This streams |T| columns of length n through memory: with the solve, the one
        cost of a step that grows with both the mesh and the number of regions.
        """
        rows = sel.rows
        if 2 * len(rows) < self.count:
            du += c @ self.Z[rows]  # few of the cached columns are active (retraction)
            return
        full = np.bincount(rows, weights=c, minlength=self.count)
        du += full @ self.Z[:self.count]

    def _compute(self, t: int) -> int:
        j = self.count
        if j == self.Z.shape[0]:
            self.Z = np.concatenate([self.Z, np.zeros_like(self.Z)], axis=0)
        self._unit(self._e, t)
        self.dyn.ksp.solve(self._e, compat.petsc_vec(self._w))
        self._w.x.scatter_forward()
        self.Z[j] = self._w.x.array
        return j


class HalfColumns(_ColumnCache):
    """Sparse columns F e_t of the forward half of the Cholesky factor (A^{-1} = F^T F).

    The increment the local system works on is the forward half y = F b; the dynamics
    finishes the step with the backward solve Δu = F^T y. Serial only.

    Args:
        dyn: the tissue dynamics; ``dyn.halves`` is a
            :class:`needle_dolfinx.numerics.solvers.CholeskyHalves`.
        band: the needle band (band dof -> local dof).
    """

    def __init__(self, dyn, band) -> None:
        if dyn.comm.size > 1:
            raise ValueError("HalfColumns is serial; use GreensColumns under MPI")
        super().__init__(dyn, band)
        self.halves = dyn.halves
        self._e, self._y = dyn.A.createVecRight(), dyn.A.createVecRight()
        self._idx: list[np.ndarray] = []
        self._val: list[np.ndarray] = []
        self._in_U = np.zeros(dyn.A.getLocalSize()[0], dtype=bool)  # scratch of select
        # The last block (A^{-1})_TT and the position of each band dof in its T (-1: not
        # in it): an entry depends only on its two dofs, so a new T reuses the old entries
        self._last_block = np.zeros((0, 0))
        self._last_pos = np.full(band.dim * band.num_blocks, -1, dtype=np.int64)

    def invalidate(self) -> None:
        super().invalidate()
        self._idx.clear()
        self._val.clear()
        self._last_block = np.zeros((0, 0))
        self._last_pos[:] = -1

    #: Below this fill of the block F_{U,T} it is kept sparse (CSR) rather than dense: on
    #: fine meshes the supports overlap less (h = 1 mm: 53 % full, dense is faster).
    SPARSE_BELOW = 0.3

    def select(self, dofs: np.ndarray) -> Selection:
        """Prepare T: the block F_{U,T} (rows: T) on the union U of the columns' supports."""
        rows = self._rows(dofs)
        idx = [self._idx[r] for r in rows]
        in_U = self._in_U  # the union by a mask: linear, where sorting the ~|T| |U| entries is not
        for i in idx:
            in_U[i] = True
        U = np.flatnonzero(in_U)
        at = np.cumsum(in_U) - 1  # position in U of each entry of U
        cols = [at[i] for i in idx]
        in_U[U] = False
        indptr = np.concatenate([[0], np.cumsum([len(c) for c in cols])])
        FU = scipy.sparse.csr_matrix(
            (np.concatenate([self._val[r] for r in rows]) if len(rows) else np.zeros(0),
             np.concatenate(cols) if len(rows) else np.zeros(0, int), indptr), shape=(len(rows), len(U)))
        if FU.nnz >= self.SPARSE_BELOW * max(FU.shape[0] * FU.shape[1], 1):
            FU = FU.toarray()
        return Selection(dofs, rows, (U, FU))

    def block(self, sel: Selection) -> np.ndarray:
        """(A^{-1})_TT = F_T^T F_T: the entries of dofs that were in the last block's T from
        it, the rows and columns of the other dofs as products of their columns."""
        _, FU = sel.data
        pos = self._last_pos[sel.dofs]
        kept, new = np.flatnonzero(pos >= 0), np.flatnonzero(pos < 0)
        n = len(sel.dofs)
        B = np.empty((n, n))
        B[np.ix_(kept, kept)] = self._last_block[np.ix_(pos[kept], pos[kept])]
        if new.size:
            rows = FU[new] @ FU.T
            rows = rows.toarray() if scipy.sparse.issparse(rows) else rows
            B[new, :] = rows
            B[:, new] = rows.T
        self._last_pos[self._last_pos >= 0] = -1
        self._last_pos[sel.dofs] = np.arange(n)
        self._last_block = B
        return B.copy()

    def restrict(self, sel: Selection, y: np.ndarray) -> np.ndarray:
        """Δu_0 on T = F_T^T y."""
        U, FU = sel.data
        if scipy.sparse.issparse(FU):
            return FU @ y[U]
        return np.einsum("ij,j->i", FU, y[U])  # numpy's loop: 2x the reference BLAS here

    def apply(self, sel: Selection, c: np.ndarray, y: np.ndarray) -> None:
        """y += F E_T c, so that the backward solve adds A^{-1} E_T c to Δu."""
        U, FU = sel.data
        y[U] += FU.T @ c if scipy.sparse.issparse(FU) else np.einsum("i,ij->j", c, FU)

    def _compute(self, t: int) -> int:
        self._unit(self._e, t)
        self.halves.forward(self._e, self._y)
        y = self._y.array
        idx = np.flatnonzero(y)
        self._idx.append(idx)
        self._val.append(y[idx].copy())
        return len(self._idx) - 1

"""Sparse matrix-vector products of the assembled matrices, the fastest way per layout.

Measured here (README, performance section): for the 15k-dof tissue matrix in serial,
scipy's CSR product took 0.24 ms against 0.72 ms for PETSc's MatMult on the same matrix,
so in serial the matrix is copied once to scipy; under MPI, PETSc does the product. A
matrix that acts on each displacement component alike (the mass matrix, A = A_s ⊗ I) is
applied through its scalar block A_s, a quarter of the entries: 0.10 ms against 0.24 ms.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
from petsc4py import PETSc

from needle_dolfinx.numerics import kernels


class SparseProduct:
    """y = A x on owned entries, for a fixed assembled matrix.

    Args:
        A: the assembled PETSc matrix (copied in serial; not referenced after).
        bs: block size of the dofs (interleaved components); in serial, a matrix equal to
            A_s ⊗ I_bs is stored and applied as A_s.
    """

    def __init__(self, A: PETSc.Mat, bs: int = 1) -> None:
        self.serial = A.getComm().getSize() == 1
        self.bs = 1
        if self.serial:
            ai, aj, av = A.getValuesCSR()
            self._csr = scipy.sparse.csr_matrix((av, aj, ai), shape=A.getSize())
            if bs > 1:
                scalar = self._csr[::bs, ::bs].tocsr()
                # exact comparison: the fast path must give the same numbers
                if (scipy.sparse.kron(scalar, scipy.sparse.identity(bs)) != self._csr).nnz == 0:
                    self._csr, self.bs = scalar, bs
        else:
            self._A = A
            self._x, self._y = A.createVecRight(), A.createVecLeft()
        self.n = A.getLocalSize()[0]

    def scalar_block(self, bs: int) -> scipy.sparse.csr_matrix | None:
        """A_s if A = A_s ⊗ I_bs was detected (serial), else None."""
        return self._csr if self.serial and self.bs == bs else None

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[:] = A x, with x the local array (owned entries first)."""
        if self.bs > 1:
            out.reshape(-1, self.bs)[:] = self._csr @ x[:self.n].reshape(-1, self.bs)
        elif self.serial:
            out[:] = self._csr @ x[:self.n]
        else:
            self._x.array[:] = x[:self.n]
            self._A.mult(self._x, self._y)
            out[:] = self._y.array
        return out


class RowProduct:
    """y = A[rows, :] x for a few rows of a fixed assembled matrix (serial).

    Args:
        A: the assembled PETSc matrix.
        rows: local row indices.
    """

    def __init__(self, A: PETSc.Mat, rows: np.ndarray) -> None:
        ai, aj, av = A.getValuesCSR()
        self._csr = scipy.sparse.csr_matrix((av, aj, ai), shape=A.getSize())[rows].tocsr()
        self.n = A.getLocalSize()[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if kernels.JIT:  # a compiled loop: scipy's call overhead is most of this small product
            c = self._csr
            return kernels.csr_matvec(c.indptr, c.indices, c.data, x)
        return self._csr @ x[:self.n]

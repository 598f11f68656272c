"""Sparse matrix-vector products of the assembled matrices, the fastest way per layout.

Measured here (README, performance section): for the 15k-dof tissue matrix in serial,
scipy's CSR product took 0.24 ms against 0.72 ms for PETSc's MatMult on the same matrix,
so in serial the matrix is copied once to scipy; under MPI, PETSc does the product.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
from petsc4py import PETSc


class SparseProduct:
    """y = A x on owned entries, for a fixed assembled matrix.

    Args:
        A: the assembled PETSc matrix (copied in serial; not referenced after).
    """

    def __init__(self, A: PETSc.Mat) -> None:
        self.serial = A.getComm().getSize() == 1
        if self.serial:
            ai, aj, av = A.getValuesCSR()
            self._csr = scipy.sparse.csr_matrix((av, aj, ai), shape=A.getSize())
        else:
            self._A = A
            self._x, self._y = A.createVecRight(), A.createVecLeft()
        self.n = A.getLocalSize()[0]

    def __call__(self, x: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out[:] = A x, with x the local array (owned entries first)."""
        if self.serial:
            out[:] = self._csr @ x[:self.n]
        else:
            self._x.array[:] = x[:self.n]
            self._A.mult(self._x, self._y)
            out[:] = self._y.array
        return out

"""Band storage of a beam's matrices (LAPACK's ``gbsv`` layout) and their assembly.

A chain of two-node elements with k dofs a node couples dofs at most 2k - 1 apart, so every
matrix of the beam lives in a band of half-width b = 2k - 1: entry (i, j) at ab[b + i - j, j].
Element matrices are summed into it with one ``np.bincount``; the base's dofs are dropped by
slicing the columns (``ab[:, k:]`` is the band of the free dofs: the entries of the dropped
rows fall in the storage's unused corner).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgbtrf as _gbtrf, dgbtrs as _gbtrs

from needle_dolfinx.numerics.kernels import jit

__all__ = ["Band", "station_loads"]


@jit
def station_loads(dpn, elements, J, F, W, f, ab, bw):
    """Loads at stations between nodes: f += Σ_m J_m^T F_m and ab += Σ_m J_m^T W_m J_m.

    Args:
        dpn: dofs a node; station m acts on its element's 2 dpn dofs from dpn elements[m].
        elements: (m,) elements.
        J: (m, dim, 2 dpn) the stations' :meth:`load_matrix`.
        F: (m, dim) forces, N.
        W: (m, dim, dim) their stiffness -∂F/∂x (springs), or (0, dim, dim): none.
        f: (ndof,) nodal loads, added to.
        ab: the band of half-width bw, added to (unused without W).
    """
    k2 = J.shape[2]
    dim = J.shape[1]
    stiff = W.shape[0] > 0
    WJ = np.empty((dim, k2))
    for m in range(elements.size):
        base = dpn * elements[m]
        for k in range(k2):
            acc = 0.0
            for d in range(dim):
                acc += J[m, d, k] * F[m, d]
            f[base + k] += acc
        if not stiff:
            continue
        for d in range(dim):
            for j in range(k2):
                acc = 0.0
                for c in range(dim):
                    acc += W[m, d, c] * J[m, c, j]
                WJ[d, j] = acc
        for j in range(k2):
            col = base + j
            for i in range(k2):
                acc = 0.0
                for d in range(dim):
                    acc += J[m, d, i] * WJ[d, j]
                ab[bw + i - j, col] += acc


class Band:
    """Assembly and solves in band storage for a chain of two-node elements.

    Args:
        n_nodes: nodes of the chain.
        dpn: dofs per node (3 in 2D, 6 in 3D).

    Attributes:
        b: half-bandwidth 2 dpn - 1.
        ndof: n_nodes dpn.
    """

    def __init__(self, n_nodes: int, dpn: int) -> None:
        self.dpn, self.ndof = dpn, n_nodes * dpn
        self.b = b = 2 * dpn - 1
        self.shape = (2 * b + 1, self.ndof)
        ne, k = n_nodes - 1, 2 * dpn
        i = np.arange(k)
        rows = dpn * np.arange(ne)[:, None, None] + i[None, :, None]
        cols = dpn * np.arange(ne)[:, None, None] + i[None, None, :]
        self._element_index = ((b + rows - cols) * self.ndof + cols).ravel()

    def zeros(self) -> np.ndarray:
        """An empty band matrix."""
        return np.zeros(self.shape)

    def assemble(self, Ke: np.ndarray) -> np.ndarray:
        """The band of Σ_e K_e for element matrices Ke, (n_elements, 2 dpn, 2 dpn)."""
        return np.bincount(self._element_index, weights=Ke.ravel(),
                           minlength=self.shape[0] * self.ndof).reshape(self.shape)

    def add(self, ab: np.ndarray, dofs: np.ndarray, blocks: np.ndarray) -> None:
        """ab += the blocks (m, k, k) on the dofs (m, k) (each block within one element's dofs)."""
        dofs = np.asarray(dofs, dtype=np.int64)
        r, c = dofs[:, :, None], dofs[:, None, :]
        r, c = np.broadcast_arrays(r, c)
        idx = (self.b + r - c) * self.ndof + c
        np.add.at(ab.reshape(-1), idx.ravel(), np.asarray(blocks, dtype=float).ravel())

    def dense(self, ab: np.ndarray) -> np.ndarray:
        """The full matrix of a band (for tests and small problems)."""
        n, b = self.ndof, self.b
        A = np.zeros((n, n))
        for k in range(-b, b + 1):
            j = np.arange(max(0, k), min(n, n + k))
            A[j - k, j] = ab[b - k, j]
        return A

    def matvec(self, ab: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A x for a band A."""
        n, b = self.ndof, self.b
        y = np.zeros(n)
        for k in range(-b, b + 1):  # diagonal k: entries (j - k, j)
            lo, hi = max(0, k), min(n, n + k)
            y[lo - k:hi - k] += ab[b - k, lo:hi] * x[lo:hi]
        return y

    def solve_free(self, ab: np.ndarray, rhs: np.ndarray, first: int) -> np.ndarray:
        """Solve A_ff x = rhs for the dofs from ``first`` on (LU with partial pivoting)."""
        return self.solve(self.factor(ab, first), rhs)

    def factor(self, ab: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray]:
        """LAPACK's banded LU (``gbtrf``) of A_ff, the dofs from ``first`` on.

        Note:
            Raises numpy.linalg.LinAlgError for a singular A_ff.
        """
        b = self.b
        lu = np.zeros((3 * b + 1, self.ndof - first))  # b rows above for the pivots' fill-in
        lu[b:] = ab[:, first:]
        lu, piv, info = _gbtrf(lu, b, b, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"Band.factor: singular matrix (gbtrf info {info})")
        return lu, piv

    def solve(self, factors: tuple[np.ndarray, np.ndarray], rhs: np.ndarray) -> np.ndarray:
        """x with A_ff x = rhs from :meth:`factor`'s factors (``gbtrs``)."""
        lu, piv = factors
        x, info = _gbtrs(lu, self.b, self.b, rhs, piv)
        return x

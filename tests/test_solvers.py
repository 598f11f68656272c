"""The factorized solve and what the step builds on it.

- PETSc's Cholesky halves: forward then backward is the solve, and A^{-1} = F^T F, checked
  against a dense inverse of the same matrix;
- the sparse forward columns (HalfColumns) against the full Green's columns
  (GreensColumns, plain solves) on the same band dofs: block, restriction and correction;
- the scalar-block product of the mass matrix against the full product;
- the carried products (one of them taken from the solve, not multiplied) against fresh
  products after a run, for proportional and non-proportional damping.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from petsc4py import PETSc

from needle_dolfinx.lcm.columns import GreensColumns, HalfColumns
from needle_dolfinx.numerics.products import SparseProduct
from needle_dolfinx.numerics.solvers import cholesky_halves, factorized_solver
from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def _spd(n: int = 12, seed: int = 0) -> np.ndarray:
    """A sparse-ish SPD matrix: a 2D grid Laplacian with random positive weights and shift."""
    rng = np.random.default_rng(seed)
    L = scipy.sparse.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    A = scipy.sparse.kron(L, scipy.sparse.eye(n)) + scipy.sparse.kron(scipy.sparse.eye(n), L)
    D = scipy.sparse.diags(rng.uniform(0.1, 1.0, n * n))
    return (D @ A @ D + 0.05 * scipy.sparse.eye(n * n)).toarray()


def _petsc(A: np.ndarray) -> PETSc.Mat:
    S = scipy.sparse.csr_matrix(A)
    M = PETSc.Mat().createAIJ(size=A.shape, csr=(S.indptr, S.indices, S.data), comm=PETSc.COMM_SELF)
    M.assemble()
    return M


@pytest.mark.parametrize("ordering", ["nd", "amd"])  # the 2D and the 3D default (ORDERINGS)
def test_cholesky_halves_are_the_inverse(ordering):
    A = _spd()
    n = A.shape[0]
    ksp = factorized_solver(_petsc(A), "petsc-cholesky", ordering=ordering)
    halves = cholesky_halves(ksp)
    assert halves is not None
    assert cholesky_halves(factorized_solver(_petsc(A), "petsc-lu")) is None  # LU has no F^T F
    b, y, x = (PETSc.Vec().createSeq(n) for _ in range(3))
    F = np.zeros((n, n))
    for j in range(n):
        b.set(0.0)
        b.setValue(j, 1.0)
        halves.forward(b, y)
        F[:, j] = y.array
    Ainv = np.linalg.inv(A)
    assert np.abs(F.T @ F - Ainv).max() <= 1e-12 * np.abs(Ainv).max()
    r = np.random.default_rng(1).standard_normal(n)
    y.array[:] = r
    halves.backward(y, x)
    assert np.allclose(x.array, F.T @ r, rtol=0, atol=1e-12 * np.abs(F).max() * np.abs(r).sum())
    b.array[:] = r
    halves.forward(b, y)
    halves.backward(y, x)
    assert np.abs(x.array - np.linalg.solve(A, r)).max() <= 1e-12 * np.abs(np.linalg.solve(A, r)).max()


def _factor_nnz(M: PETSc.Mat, ordering=None) -> int:
    return int(factorized_solver(M, "petsc-cholesky", ordering=ordering).getPC().getFactorMatrix()
               .getInfo()["nz_used"])


def test_default_ordering_by_block_size():
    """Three components a node (3D) take AMD, two (2D) nested dissection: the factor of the
    default is the one of that ordering (their fills differ on a 3D grid)."""
    n = 7
    L = scipy.sparse.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    eye = scipy.sparse.eye(n)
    lap = (scipy.sparse.kron(scipy.sparse.kron(L, eye), eye) + scipy.sparse.kron(scipy.sparse.kron(eye, L), eye)
           + scipy.sparse.kron(scipy.sparse.kron(eye, eye), L))
    fills = {}
    for bs in (2, 3):
        A = scipy.sparse.kron(lap, np.ones((bs, bs)) + bs * np.eye(bs)).tocsr()
        M = PETSc.Mat().createAIJ(size=A.shape, bsize=bs, csr=(A.indptr, A.indices, A.data),
                                  comm=PETSc.COMM_SELF)
        M.assemble()
        assert M.getBlockSize() == bs
        fills[bs] = {o: _factor_nnz(M, o) for o in ("nd", "amd")}
        assert fills[bs]["nd"] != fills[bs]["amd"]
        assert _factor_nnz(M) == fills[bs][{2: "nd", 3: "amd"}[bs]], bs


@pytest.fixture(scope="module")
def fast_sim():
    scene = from_dict({"mesh": {"h": 4e-3}, "time": {"dt": 4e-3, "t_end": 1.0},
                       "output": {"interval": 0.0, "figures": False}})
    return Simulation.from_scene(scene)


@pytest.mark.parametrize("sparse", [False, True])  # the block F_{U,T} dense or CSR
def test_half_columns_match_greens_columns(fast_sim, monkeypatch, sparse):
    dyn, band = fast_sim.dyn, fast_sim.band
    assert dyn.halves is not None  # serial default: PETSc's Cholesky
    monkeypatch.setattr(HalfColumns, "SPARSE_BELOW", 1.1 if sparse else 0.0)
    half, green = HalfColumns(dyn, band), GreensColumns(dyn, band)
    rng = np.random.default_rng(2)
    T = np.sort(rng.choice(2 * band.num_blocks, size=20, replace=False))
    sh, sg = half.select(T), green.select(T)
    Bh, Bg = half.block(sh), green.block(sg)
    assert np.abs(Bh - Bg).max() <= 1e-10 * np.abs(Bg).max()
    assert half.solves == green.solves == len(T)
    # a right-hand side, unconstrained increment on T, and a correction by loads c on T
    b = dyn.A.createVecRight()
    b.array[:] = rng.standard_normal(b.array.size)
    x, y = b.duplicate(), b.duplicate()
    dyn.ksp.solve(b, x)
    dyn.halves.forward(b, y)
    rh, rg = half.restrict(sh, y.array), green.restrict(sg, x.array)
    assert np.abs(rh - rg).max() <= 1e-10 * np.abs(rg).max()
    c = rng.standard_normal(len(T))
    du_g = x.array.copy()
    green.apply(sg, c, du_g)
    half.apply(sh, c, y.array)
    dyn.halves.backward(y, x)
    assert np.abs(x.array - du_g).max() <= 1e-10 * np.abs(du_g).max()
    # the columns are sparse: that is the point of the halves
    U, FU = sh.data
    assert scipy.sparse.issparse(FU) is sparse
    assert len(U) < 0.5 * b.array.size


def test_half_columns_block_after_a_change_of_dofs(fast_sim):
    """A block that reuses the entries of the last one (dofs kept, dofs added and dropped)
    equals the block of a fresh column set and the Green's columns' block."""
    dyn, band = fast_sim.dyn, fast_sim.band
    rng = np.random.default_rng(4)
    dofs = rng.choice(2 * band.num_blocks, size=30, replace=False)
    T1, T2 = np.sort(dofs[:20]), np.sort(np.concatenate([dofs[5:20], dofs[20:]]))
    half, green = HalfColumns(dyn, band), GreensColumns(dyn, band)
    half.block(half.select(T1))
    B2 = half.block(half.select(T2))
    fresh = HalfColumns(dyn, band)
    Bf = fresh.block(fresh.select(T2))
    Bg = green.block(green.select(T2))
    assert np.abs(B2 - Bf).max() <= 1e-13 * np.abs(Bf).max()
    assert np.abs(B2 - Bg).max() <= 1e-10 * np.abs(Bg).max()


def test_scalar_block_product(fast_sim):
    dyn = fast_sim.dyn
    rng = np.random.default_rng(3)
    x = rng.standard_normal(dyn.u.x.array.size)
    for name, mat, blocked in (("M", dyn.M, True), ("K", dyn.K, False)):
        p = SparseProduct(mat, bs=2)
        assert (p.bs == 2) is blocked, name
        ai, aj, av = mat.getValuesCSR()
        full = scipy.sparse.csr_matrix((av, aj, ai), shape=mat.getSize()) @ x[:dyn.n_owned]
        out = p(x, np.zeros(dyn.n_owned))
        assert np.abs(out - full).max() <= 1e-14 * np.abs(full).max(), name


@pytest.mark.parametrize("nu_vis", [0.35, 0.2])  # C = κ K (the paper), and C not ∝ K
def test_carried_products_match_fresh_products(nu_vis):
    scene = from_dict({"mesh": {"h": 4e-3}, "tissue": {"nu_vis": nu_vis},
                       "time": {"dt": 4e-3, "t_end": 2.6},
                       "output": {"interval": 0.0, "figures": False}})
    sim = Simulation.from_scene(scene)
    dyn = sim.dyn
    assert dyn._given is not None and dyn._given[0] == ("K" if nu_vis == 0.35 else "C")
    for _ in range(sim.n_steps):
        sim.step()
    assert len(sim.chain) > 0 and np.abs(dyn.u.x.array).max() > 1e-4  # a loaded, moving state
    fresh = {}
    for name, mat, fn in (("Mv", dyn.M, dyn.v), ("Ma", dyn.M, dyn.a), ("Cv", dyn.C, dyn.v),
                          ("Ca", dyn.C, dyn.a), ("Ku", dyn.K, dyn.u)):
        x, y = mat.createVecRight(), mat.createVecLeft()
        x.array[:] = fn.x.array[:dyn.n_owned]
        mat.mult(x, y)  # PETSc's own product, not the step's
        fresh[name] = y.array.copy()
        carried = getattr(dyn, name)
        assert np.abs(carried - fresh[name]).max() <= 1e-8 * np.abs(fresh[name]).max(), name

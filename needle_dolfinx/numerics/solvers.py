"""Factorized direct solvers for the effective matrix, built once and reused every step.

More in docs/design.md, "Module notes", `needle_dolfinx.numerics.solvers`.
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc

#: Direct solver kinds: name -> (PC type, factor package, whether PETSc's ordering applies).
KINDS = {
    "petsc-lu": ("lu", "petsc", True),
    "petsc-cholesky": ("cholesky", "petsc", True),
    "mumps": ("lu", "mumps", False),
    "mumps-cholesky": ("cholesky", "mumps", False),
}
#: Fill-reducing ordering of PETSc's own factorizations by the matrix's block size (the
#: number of displacement components); any other block size takes "nd".
ORDERINGS = {2: "nd", 3: "amd"}
#: Iterative kinds: conjugate gradients with algebraic multigrid, warm-started from the
#: solution vector it is given (the last step's increment); relative tolerance.
ITERATIVE = {"cg-gamg": 1e-10}


class CholeskyHalves:
    """The two triangular halves of PETSc's own Cholesky factorization: A^{-1} = F^T F.

    PETSc factors P A P^T = U^T D U; MatForwardSolve applies F = D^{-1/2} U^{-T} P and
    MatBackwardSolve applies F^T (tests/test_solvers.py checks both against A). Splitting
    the solve lets a step correct the forward half on a few dofs before the backward
    sweep, at the price of one solve (:class:`needle_dolfinx.lcm.columns.HalfColumns`).
    """

    def __init__(self, ksp: PETSc.KSP) -> None:
        self.factor = ksp.getPC().getFactorMatrix()

    def forward(self, b: PETSc.Vec, y: PETSc.Vec) -> None:
        """y = F b."""
        self.factor.solveForward(b, y)

    def backward(self, y: PETSc.Vec, x: PETSc.Vec) -> None:
        """x = F^T y."""
        self.factor.solveBackward(y, x)


def cholesky_halves(ksp: PETSc.KSP) -> CholeskyHalves | None:
    """The halves of ``ksp``'s factorization if it is PETSc's own Cholesky (serial), else None."""
    pc = ksp.getPC()
    if (ksp.getComm().getSize() == 1 and ksp.getType() == "preonly" and pc.getType() == "cholesky"
            and pc.getFactorSolverType() == "petsc"):
        return CholeskyHalves(ksp)
    return None


def is_direct(ksp: PETSc.KSP) -> bool:
    """True if ``ksp`` applies a factorization (its solutions are exact to round-off)."""
    return ksp.getType() == "preonly"


def default_kind(comm) -> str:
    """The measured-fastest kind for this communicator size."""
    return "petsc-cholesky" if comm.size == 1 else "mumps"


def rigid_body_modes(A: PETSc.Mat, coords: np.ndarray) -> PETSc.NullSpace:
    """The rigid-body modes as an orthonormal PETSc null space, on the owned dofs of A, as
    DOLFINx's elasticity demo builds them for GAMG: in 2D the two translations and the
    rotation (-y, x); in 3D the three translations and the three rotations ω × x
    (about x: (0, -z, y); about y: (z, 0, -x); about z: (-y, x, 0)).

    Args:
        A: the matrix whose row layout the vectors take (``dim`` components per node,
            interleaved: block size ``dim``).
        coords: (n_owned_nodes, dim) coordinates of the owned nodes, m; ``dim`` (2 or 3)
            is the number of displacement components.

    Returns:
        The 3 (2D) or 6 (3D) orthonormal vectors as a PETSc null space.
    """
    dim = coords.shape[1]
    if dim not in (2, 3) or A.getLocalSize()[0] != dim * coords.shape[0]:
        raise ValueError(f"rigid_body_modes: {coords.shape[0]} nodes of {dim} coordinates do not "
                         f"match the {A.getLocalSize()[0]} owned rows of the matrix")
    x = [coords[:, k] for k in range(dim)]
    one, zero = np.ones_like(x[0]), np.zeros_like(x[0])
    modes: list[tuple[np.ndarray, ...]]
    if dim == 2:
        modes = [(one, zero), (zero, one), (-x[1], x[0])]
    else:
        X, Y, Z = x
        modes = [(one, zero, zero), (zero, one, zero), (zero, zero, one),
                 (zero, -Z, Y), (Z, zero, -X), (-Y, X, zero)]
    vecs = [A.createVecRight() for _ in modes]
    for vec, comps in zip(vecs, modes):
        arr = vec.array
        for k, c in enumerate(comps):
            arr[k::dim] = c
    for i, v in enumerate(vecs):  # modified Gram-Schmidt, global dot products
        for w in vecs[:i]:
            v.axpy(-v.dot(w), w)
        v.normalize()
    return PETSc.NullSpace().create(vectors=vecs, comm=A.getComm())


def default_ordering(A: PETSc.Mat) -> str:
    """The ordering of PETSc's own factorizations for ``A``: :data:`ORDERINGS` by block size."""
    return ORDERINGS.get(A.getBlockSize(), "nd")


def factorized_solver(A: PETSc.Mat, kind: str | None = None, prefix: str = "needle_",
                      coords: np.ndarray | None = None, ordering: str | None = None) -> PETSc.KSP:
    """A KSP that applies A^{-1} through one factorization, done here.

    Args:
        A: assembled square matrix (symmetric for the Cholesky kinds).
        kind: one of :data:`KINDS`; None picks :func:`default_kind`.
        prefix: PETSc options prefix, so ``-needle_pc_factor_mat_solver_type`` etc. apply.
        coords: owned node coordinates (n, dim) of a displacement matrix: the iterative
            kind then gives GAMG the rigid-body near null space (:func:`rigid_body_modes`).
        ordering: PETSc's fill-reducing ordering for its own kinds ("nd", "amd", "qmd",
            "rcm", "natural"); None: :func:`default_ordering`. MUMPS orders by itself.

    Returns:
        The set-up KSP; ``ksp.solve(b, x)`` reuses the factors until A changes.
    """
    comm = A.getComm()
    kind = kind or default_kind(comm.tompi4py())
    if kind in ITERATIVE:
        return _iterative(A, ITERATIVE[kind], prefix, coords)
    if kind not in KINDS:
        raise ValueError(f"unknown solver {kind!r}; choose one of {sorted(KINDS) + sorted(ITERATIVE)}")
    pc_type, package, ordered = KINDS[kind]
    if package == "petsc" and comm.getSize() > 1:
        raise ValueError(f"solver {kind!r} is sequential; use 'mumps' under MPI")
    if pc_type == "cholesky":
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        A.setOption(PETSc.Mat.Option.SPD, True)
    ksp = PETSc.KSP().create(comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(A)
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType(pc_type)
    pc.setFactorSolverType(package)
    if ordered:
        pc.setFactorOrdering(ordering or default_ordering(A))
    ksp.setFromOptions()
    ksp.setUp()
    return ksp


def _iterative(A: PETSc.Mat, rtol: float, prefix: str, coords: np.ndarray | None) -> PETSc.KSP:
    """CG + GAMG on the SPD effective matrix; the multigrid hierarchy is built once here."""
    A.setOption(PETSc.Mat.Option.SPD, True)
    if coords is not None:
        A.setBlockSize(coords.shape[1])  # dim displacement components per node
        A.setNearNullSpace(rigid_body_modes(A, coords))
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(A)
    ksp.setType("cg")
    ksp.setTolerances(rtol=rtol, atol=0.0, max_it=1000)
    ksp.setInitialGuessNonzero(True)
    ksp.getPC().setType("gamg")
    ksp.setFromOptions()
    ksp.setUp()
    return ksp

"""Shared fixtures and helpers for the tissue-core tests.

The helpers here are deliberately independent of the code under test: the Lamé formulas,
the stress, the energies and the linear solves are written out again from the textbook
definitions, so that a wrong coefficient in ``needle_dolfinx`` cannot cancel out of a
comparison.
"""
from __future__ import annotations

import contextlib
import os
import subprocess

# A pytest-xdist worker inherits the environment the controller's MPI singleton set up
# (OMPI_*, PMIX_*: the controller imported mpi4py first); a worker's own mpirun would then
# take itself for a nested launch and exit 1 without a word. Dropped before this worker's
# own MPI starts, so it and its children start fresh.
if os.environ.get("PYTEST_XDIST_WORKER"):
    for _key in [k for k in os.environ if k.startswith(("OMPI_", "PMIX_"))]:
        del os.environ[_key]

import numpy as np
import pytest
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem
import dolfinx.fem.petsc  # noqa: F401  (fem.petsc is a submodule)

from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh

compat.silence_jit()

#: True when the slow tests should run in their full form (``make test-full``).
FULL = os.environ.get("NEEDLE_FULL", "") not in ("", "0")

#: Block size of the tests' meshes, m: the paper's 80 x 80 mm tissue.
W = H = 0.08


# -- independent material law ------------------------------------------------------------
def lame_pair(modulus: float, poisson: float, plane: str = "strain") -> tuple[float, float]:
    """(λ, μ) from a modulus and a Poisson ratio, written out again from eq. 3.

    Plane stress replaces λ by 2λμ/(λ + 2μ) = Eν/(1 - ν²) (σ_zz = 0).
    """
    lam = modulus * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson))
    mu = modulus / (2.0 * (1.0 + poisson))
    if plane == "stress":
        lam = modulus * poisson / (1.0 - poisson * poisson)
    return lam, mu


def stress(w, lam: float, mu: float):
    """σ(w) = λ div w I + μ (∇w + ∇wᵀ), without the library's helpers."""
    g = ufl.grad(w)
    return lam * ufl.tr(g) * ufl.Identity(2) + mu * (g + g.T)


# -- meshes -------------------------------------------------------------------------------
def perturb_interior(msh, fraction: float, h: float, seed: int = 0) -> None:
    """Move every interior geometry node of the W x H block by a random offset.

    Each node moves by up to ``fraction * h`` in each direction; the move is halved node
    by node until no cell is inverted or squashed (area > 5 % of its original area), so
    the mesh stays valid yet irregular. Boundary nodes stay, so the block is unchanged.

    Args:
        msh: DOLFINx mesh of the block (serial: the perturbation is not MPI-consistent).
        fraction: maximum offset as a fraction of ``h``.
        h: nominal element size, m.
        seed: seed of the random generator, so the test mesh is reproducible.
    """
    x = msh.geometry.x
    cells = compat.geometry_dofmap(msh)
    tol = 1e-9 * W
    interior = ~(np.isclose(x[:, 0], 0.0, atol=tol) | np.isclose(x[:, 0], W, atol=tol)
                 | np.isclose(x[:, 1], 0.0, atol=tol) | np.isclose(x[:, 1], H, atol=tol))
    area0 = _signed_areas(x, cells)
    rng = np.random.default_rng(seed)
    delta = np.zeros_like(x)
    delta[interior, :2] = rng.uniform(-fraction * h, fraction * h, size=(interior.sum(), 2))
    x0 = x.copy()
    for _ in range(30):
        x[:] = x0 + delta
        bad = _signed_areas(x, cells) / area0 < 0.05
        if not bad.any():
            return
        delta[np.unique(cells[bad])] *= 0.5  # shrink only the offending nodes' moves
    raise RuntimeError("could not perturb the mesh without inverting cells")


def _signed_areas(x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    p0, p1, p2 = (x[cells[:, k], :2] for k in range(3))
    d1, d2 = p1 - p0, p2 - p0
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def min_area_ratio(msh) -> float:
    """Smallest cell area over the mean cell area (a distortion indicator)."""
    a = np.abs(_signed_areas(msh.geometry.x, compat.geometry_dofmap(msh)))
    return float(a.min() / a.mean())


DISTORTED = {
    # An unstructured gmsh block, every interior node moved by up to 0.3 h.
    "block": BlockGeometry(h=0.01),
    # The same with a graded band along a 60-degree needle path (sizes 0.003 to 0.012).
    # N_C stays at its default, mid-width: gmsh keeps "-setnumber" values for the rest of
    # the process, so a non-default XC here would leak into any later gmsh.open of the
    # .geo that does not set XC itself.
    "graded": BlockGeometry(h=0.012, h_path=0.003, theta_deg=60.0),
}


@pytest.fixture(scope="session", params=sorted(DISTORTED))
def distorted_mesh(request):
    """A distorted unstructured gmsh mesh of the block (two variants, see ``DISTORTED``)."""
    geom = DISTORTED[request.param]
    tm = build_tissue_mesh(geom, comm=MPI.COMM_SELF)
    perturb_interior(tm.mesh, 0.3, geom.h_path or geom.h, seed=2)
    return tm


@pytest.fixture(scope="session")
def coarse_block():
    """A coarse unperturbed gmsh block (h = 10 mm) with its facet tags, for dynamics runs."""
    return build_tissue_mesh(BlockGeometry(h=0.01), comm=MPI.COMM_SELF)


# -- linear algebra -----------------------------------------------------------------------
def lu_solve(A: PETSc.Mat, b: PETSc.Vec, x: PETSc.Vec) -> None:
    """x = A⁻¹ b by a direct LU (MUMPS), independent of needle_dolfinx's solvers."""
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    ksp.solve(b, x)
    ksp.destroy()


def solve_linear(a_form, L_form, bcs, uh: fem.Function) -> None:
    """Solve a(u, w) = L(w) with Dirichlet bcs by plain DOLFINx assembly and LU."""
    a, L = fem.form(a_form), fem.form(L_form)
    A = fem.petsc.assemble_matrix(a, bcs=bcs)
    A.assemble()
    b = fem.petsc.assemble_vector(L)
    fem.petsc.apply_lifting(b, [a], bcs=[bcs])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fem.petsc.set_bc(b, bcs)
    lu_solve(A, b, uh.vector)
    uh.x.scatter_forward()
    A.destroy()
    b.destroy()


def held_reaction_3d(sim, pts, depth: float, atol: float) -> float:
    """The z reaction of the tissue vertices at ``pts`` (k, 3) held at u_z = -depth (free
    sideways), the bottom fixed, in a plain DOLFINx static solve on the simulation's 3D
    mesh with the scene's (E, ν): the forms written out here, summed over owned dofs."""
    from dolfinx import mesh as dmesh

    msh = sim.tissue_mesh.mesh
    t = sim.scene["tissue"]
    lam, mu = lame_pair(t["E"], t["nu"])  # 3D: the full λ

    def sigma(w):
        g = ufl.grad(w)
        return lam * ufl.tr(g) * ufl.Identity(3) + mu * (g + g.T)

    V = fem.VectorFunctionSpace(msh, ("Lagrange", 1))
    verts = dmesh.locate_entities(msh, 0, lambda x: np.any(
        [np.all(np.isclose(x.T, p, rtol=0, atol=atol), axis=1) for p in pts], axis=0))
    zero = np.zeros(3, dtype=PETSc.ScalarType)
    bottom = sim.tissue_mesh.facet_tags.find(TAGS["bottom"])
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V, 2, bottom), V)]
    zdofs = fem.locate_dofs_topological(V.sub(2), 0, verts)
    bcs.append(fem.dirichletbc(PETSc.ScalarType(-depth), zdofs, V.sub(2)))
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    uh = fem.Function(V)
    solve_linear(ufl.inner(sigma(u), ufl.sym(ufl.grad(w))) * ufl.dx,
                 ufl.inner(fem.Constant(msh, zero), w) * ufl.dx, bcs, uh)
    r = fem.petsc.assemble_vector(fem.form(ufl.inner(sigma(uh), ufl.sym(ufl.grad(w))) * ufl.dx))
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    owned = zdofs[zdofs < V.dofmap.index_map.size_local * 3]
    return -msh.comm.allreduce(float(r.array[owned].sum()))


def assemble(expr) -> float:
    """A scalar form assembled and summed over the ranks of its mesh."""
    form = fem.form(expr) if isinstance(expr, ufl.Form) else expr  # compiled forms pass through
    comm = form.mesh.comm
    val = fem.assemble_scalar(form)
    return comm.allreduce(val, op=MPI.SUM) if comm.size > 1 else float(val)


def top_traction_vector(V, facet_tags, traction, thickness: float) -> np.ndarray:
    """Nodal forces (N) of a uniform traction (Pa) on the top edge, local array.

    Assembled here from ∫_top b t·w ds, independently of the dynamics' load hooks.
    """
    msh = V.mesh
    w = ufl.TestFunction(V)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    t = fem.Constant(msh, np.asarray(traction, dtype=compat.ScalarType))
    vec = compat.assemble_vector(fem.form(thickness * ufl.inner(t, w) * ds(TAGS["top"])))
    out = np.zeros((V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts)
                   * V.dofmap.index_map_bs)
    out[:vec.array.size] = vec.array
    vec.destroy()
    return out


# -- scenes and runs ----------------------------------------------------------------------
def merged(base: dict, sections: dict) -> dict:
    """``base`` with each section of ``sections`` merged into it (key by key), in place."""
    for sec, vals in sections.items():
        base.setdefault(sec, {}).update(vals)
    return base


def run_rows(sim, each=None) -> list[dict]:
    """Step a Simulation to its end; the observables of every step (``each(sim, solved)``
    called after each step, if given)."""
    rows = []
    for _ in range(sim.n_steps):
        solved = sim.step()
        if each is not None:
            each(sim, solved)
        rows.append(sim.observables(solved))
    return rows


@contextlib.contextmanager
def reaped(p: subprocess.Popen):
    """A started process, killed on leaving the block if it still runs (a failed wait or
    assertion must not leave it behind)."""
    try:
        yield p
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()

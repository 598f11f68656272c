"""Manufactured-solution convergence of static elasticity with the tissue stiffness form.

For a smooth exact field u* (non-zero on the boundary, not a polynomial) the body force
f = -div σ(u*) is derived symbolically by UFL from a stress law written out in
``conftest.stress`` (not the library's), u* is imposed on the whole boundary, and the
FE solution of a_K(u, w) = ∫ b f·w dx is compared with u* itself as a UFL expression of
the spatial coordinate, integrated with a raised quadrature degree. Lagrange P_k must
converge at rate k + 1 in L2 and k in the H1 seminorm (P1 ≥ 1.9 / 0.95, P2 ≥ 2.9 / 1.9
and P3 ≥ 3.9 / 2.9), on structured rectangles and on distorted unstructured gmsh blocks
refined uniformly.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_mesh import BlockGeometry, build_tissue_mesh
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import FULL, H, W, assemble, lame_pair, perturb_interior, solve_linear, stress

U0 = 1e-3  # amplitude of the manufactured field, m (small strains, as in the tissue)

#: Rate bars (L2, H1 seminorm) per degree.
BARS = {1: (1.9, 0.95), 2: (2.9, 1.9), 3: (3.9, 2.9)}


def exact(x, m):
    """The manufactured displacement; ``m`` is ``np`` (interpolation) or ``ufl`` (errors)."""
    X, Y = x[0] / W, x[1] / H
    return (U0 * (m.sin(2.0 * np.pi * X + 0.3) * m.cos(np.pi * Y) + X * X * Y),
            U0 * (m.cos(1.5 * np.pi * X) * m.sin(np.pi * Y + 0.5) - 0.5 * X * Y * Y))


def errors(msh, degree: int, tissue: KelvinVoigt) -> tuple[float, float]:
    """(‖u_h - u*‖_L2, |u_h - u*|_H1) of the Dirichlet problem on ``msh``."""
    V = compat.vector_space(msh, degree)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    u_ex = ufl.as_vector(exact(x, ufl))
    lam, mu = lame_pair(tissue.E, tissue.nu, tissue.plane)
    f = -ufl.div(stress(u_ex, lam, mu))
    dx = ufl.dx(domain=msh, metadata={"quadrature_degree": 2 * degree + 4})
    a = tissue.stiffness(u, w, ufl.dx(domain=msh))
    L = tissue.thickness * ufl.inner(f, w) * dx

    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    bdofs = fem.locate_dofs_topological(V, msh.topology.dim - 1,
                                        dmesh.exterior_facet_indices(msh.topology))
    u_bc = fem.Function(V)
    u_bc.interpolate(lambda p: np.vstack(exact(p, np)))
    uh = fem.Function(V)
    solve_linear(a, L, [fem.dirichletbc(u_bc, bdofs)], uh)

    e = uh - u_ex
    dxe = ufl.dx(domain=msh, metadata={"quadrature_degree": 2 * degree + 6})
    return (np.sqrt(assemble(ufl.inner(e, e) * dxe)),
            np.sqrt(assemble(ufl.inner(ufl.grad(e), ufl.grad(e)) * dxe)))


def rectangle(n: int):
    return dmesh.create_rectangle(MPI.COMM_SELF, points=[np.zeros(2), np.array([W, H])], n=[n, n],
                                  cell_type=dmesh.CellType.triangle,
                                  diagonal=dmesh.DiagonalType.crossed)


def distorted_gmsh_family(h0: float, levels: int = 3) -> list:
    """An unstructured gmsh block at h0, its interior nodes perturbed, refined uniformly.

    Each refinement splits every triangle into four, so the sizes are exactly h0, h0/2,
    h0/4 and the distortion of the coarse mesh is inherited by the finer ones (separately
    meshed gmsh blocks are not nested, and their rates scatter by ±0.2).
    """
    msh = build_tissue_mesh(BlockGeometry(h=h0), comm=MPI.COMM_SELF).mesh
    perturb_interior(msh, 0.3, h0, seed=5)
    meshes = [msh]
    for _ in range(levels - 1):
        msh.topology.create_entities(1)
        msh = dmesh.refine(msh, redistribute=False)
        meshes.append(msh)
    return meshes


#: Three meshes each, size halved twice: a builder of the mesh list per family/degree.
#: NEEDLE_FULL=1 adds a fourth level (the rates then cover three halvings).
LEVELS = 4 if FULL else 3
FAMILIES = {
    ("rectangle", 1): lambda: [rectangle(8 * 2 ** i) for i in range(LEVELS)],
    ("rectangle", 2): lambda: [rectangle(4 * 2 ** i) for i in range(LEVELS)],
    ("gmsh", 1): lambda: distorted_gmsh_family(0.008, LEVELS),
    ("gmsh", 2): lambda: distorted_gmsh_family(0.01, LEVELS),
    ("rectangle", 3): lambda: [rectangle(2 * 2 ** i) for i in range(LEVELS)],
    ("gmsh", 3): lambda: distorted_gmsh_family(0.01, LEVELS),
}


def observed_rates(sizes, errs):
    """Rates log(e_i/e_{i+1}) / log(h_i/h_{i+1}) between consecutive meshes."""
    h, e = np.asarray(sizes), np.asarray(errs)
    return np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])


@pytest.mark.slow
@pytest.mark.parametrize("plane", ["strain", "stress"])
@pytest.mark.parametrize("family,degree", sorted(FAMILIES))
def test_manufactured_rates(family, degree, plane):
    """L2 and H1-seminorm rates over three refinements meet the bars of ``BARS``."""
    tissue = KelvinVoigt(E=20e3, nu=0.35, plane=plane)
    meshes = FAMILIES[(family, degree)]()
    errs = np.array([errors(msh, degree, tissue) for msh in meshes])
    # Mesh size from the cell count: each refinement quarters the cell size.
    sizes = [np.sqrt(W * H / msh.topology.index_map(2).size_local) for msh in meshes]
    r_l2, r_h1 = observed_rates(sizes, errs[:, 0]), observed_rates(sizes, errs[:, 1])
    print(f"{family} P{degree} plane {plane}: L2 {errs[:, 0]} rates {r_l2}; "
          f"H1 {errs[:, 1]} rates {r_h1}")
    bar_l2, bar_h1 = BARS[degree]
    assert r_l2.min() >= bar_l2
    assert r_h1.min() >= bar_h1


def test_wrong_body_force_is_detected():
    """With λ off by 10 % in the body force the L2 error stalls: the rates can fail."""
    good = KelvinVoigt(E=20e3, nu=0.35)
    bad = KelvinVoigt(E=20e3, nu=0.30)  # the stiffness form with the wrong ν
    sizes = [W / 8, W / 16, W / 32]
    # Body force from ν = 0.35 but the form uses ν = 0.30: inconsistent on purpose.
    errs = []
    for h in sizes:
        msh = rectangle(round(W / h))
        V = compat.vector_space(msh, 1)
        u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
        x = ufl.SpatialCoordinate(msh)
        u_ex = ufl.as_vector(exact(x, ufl))
        f = -ufl.div(stress(u_ex, *lame_pair(good.E, good.nu)))
        msh.topology.create_connectivity(1, 2)
        bdofs = fem.locate_dofs_topological(V, 1, dmesh.exterior_facet_indices(msh.topology))
        u_bc = fem.Function(V)
        u_bc.interpolate(lambda p: np.vstack(exact(p, np)))
        uh = fem.Function(V)
        solve_linear(bad.stiffness(u, w, ufl.dx(domain=msh)),
                     bad.thickness * ufl.inner(f, w) * ufl.dx(domain=msh, metadata={"quadrature_degree": 6}),
                     [fem.dirichletbc(u_bc, bdofs)], uh)
        e = uh - u_ex
        errs.append(np.sqrt(assemble(ufl.inner(e, e) * ufl.dx(metadata={"quadrature_degree": 8}))))
    assert observed_rates(sizes, errs).min() < 1.0

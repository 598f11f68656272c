"""Patch test of the Kelvin-Voigt stiffness form.

A linear displacement u(x) = G x + c has constant strain, so div σ = 0: with u imposed on
the whole boundary and no body force, the exact solution of the elastic problem is u
itself, and any consistent Lagrange discretization (P1, P2) must reproduce it at every
node, also on a badly shaped mesh. The test uses the tissue's stiffness form assembled
by DOLFINx directly, so it checks the form (and its quadrature on distorted cells), not
the time integrator.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import min_area_ratio, solve_linear

#: A general linear field: stretch, shear and rotation all present, plus a translation.
GRAD = np.array([[1.3e-2, -0.7e-2], [0.4e-2, -2.1e-2]])
SHIFT = np.array([2e-4, -5e-4])


def linear_field(x: np.ndarray) -> np.ndarray:
    """u = G x + c at points x (3, N) -> (2, N)."""
    return GRAD @ x[:2] + SHIFT[:, None]


@pytest.mark.parametrize("plane,nu", [("strain", 0.35), ("stress", 0.35), ("strain", 0.49)])
@pytest.mark.parametrize("degree", [1, 2])
def test_linear_field_is_reproduced(distorted_mesh, degree, plane, nu):
    """Every nodal value of the FE solution equals the linear field to 1e-10 relative."""
    msh = distorted_mesh.mesh
    assert min_area_ratio(msh) < 0.5, "the mesh should be visibly distorted"
    V = compat.vector_space(msh, degree)
    tissue = KelvinVoigt(E=20e3, nu=nu, plane=plane)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = tissue.stiffness(u, w, ufl.dx(domain=msh))
    L = ufl.inner(fem.Constant(msh, np.zeros(2, dtype=compat.ScalarType)), w) * ufl.dx

    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    facets = dmesh.exterior_facet_indices(msh.topology)
    bdofs = fem.locate_dofs_topological(V, msh.topology.dim - 1, facets)
    u_bc = fem.Function(V)
    u_bc.interpolate(linear_field)
    uh = fem.Function(V)
    solve_linear(a, L, [fem.dirichletbc(u_bc, bdofs)], uh)

    # The exact values at the dof coordinates, evaluated here with numpy (not by
    # interpolation), at boundary and interior nodes alike.
    X = V.tabulate_dof_coordinates().T
    exact = linear_field(X).T.ravel()
    n_interior = X.shape[1] - bdofs.size
    assert n_interior > 20, "the patch must have interior nodes to test"
    err = np.abs(uh.x.array - exact).max() / np.abs(exact).max()
    print(f"patch P{degree} plane {plane} nu={nu}: {X.shape[1]} nodes "
          f"({n_interior} interior), max rel. nodal error {err:.2e}")
    assert err <= 1e-10


def test_patch_test_can_fail(distorted_mesh):
    """A field with div σ ≠ 0 imposed the same way is not reproduced: the check bites.

    (x² + y², xy) is not a solution without a body force, so the nodal comparison must
    see an error far above the 1e-10 bar; were it vacuous (e.g. comparing the boundary
    data with itself), this would pass silently.
    """
    msh = distorted_mesh.mesh
    V = compat.vector_space(msh, 1)
    tissue = KelvinVoigt(E=20e3, nu=0.35)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = tissue.stiffness(u, w, ufl.dx(domain=msh))
    L = ufl.inner(fem.Constant(msh, np.zeros(2, dtype=compat.ScalarType)), w) * ufl.dx
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    bdofs = fem.locate_dofs_topological(V, 1, dmesh.exterior_facet_indices(msh.topology))

    def quadratic(x):
        return np.vstack([x[0] ** 2 + x[1] ** 2, x[0] * x[1]])

    u_bc = fem.Function(V)
    u_bc.interpolate(quadratic)
    uh = fem.Function(V)
    solve_linear(a, L, [fem.dirichletbc(u_bc, bdofs)], uh)
    exact = quadratic(V.tabulate_dof_coordinates().T).T.ravel()
    err = np.abs(uh.x.array - exact).max() / np.abs(exact).max()
    assert err > 1e-4

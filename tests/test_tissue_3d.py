"""The tissue forms on a 3D vector space: patch tests, manufactured rates, no thickness.

In 3D the forms are the continuum's own: no out-of-plane thickness, no plane assumption.
The checks mirror the 2D ones (tests/test_tissue_patch.py, tests/test_convergence.py):

- a linear displacement G x + c imposed on the boundary of a distorted gmsh box is
  reproduced at every node by the Kelvin-Voigt stiffness, P1 and P2, to 1e-10;
- with the same field the internal force of every tissue model (Kelvin-Voigt, layered
  Kelvin-Voigt, Zener, neo-Hookean) vanishes at the interior nodes (constant stress);
- a smooth manufactured field converges at the P1 rates (L2 >= 1.9, H1 >= 0.95), the
  body force derived by UFL from a stress law written out here;
- the mass form integrates ρ over the volume, whatever ``thickness`` says.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_box import BoxGeometry, build_tissue_box
from needle_dolfinx.physics.forms import StepKinematics, internal_force
from needle_dolfinx.physics.layered import LayeredKelvinVoigt, piecewise_constant
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.tissue import KelvinVoigt
from needle_dolfinx.physics.zener import Zener
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha

from conftest import FULL, assemble, solve_linear

L = 0.08  # box edge, m

#: A general linear field: stretch, shear and rotation in all three directions.
GRAD = np.array([[1.3e-2, -0.7e-2, 0.5e-2],
                 [0.4e-2, -2.1e-2, 0.9e-2],
                 [-1.1e-2, 0.3e-2, 1.7e-2]])
SHIFT = np.array([2e-4, -5e-4, 3e-4])


def linear_field(x: np.ndarray) -> np.ndarray:
    """u = G x + c at points x (3, N) -> (3, N)."""
    return GRAD @ x + SHIFT[:, None]


def stress3(w, lam: float, mu: float):
    """σ(w) = λ div w I + μ (∇w + ∇wᵀ) in 3D, without the library's helpers."""
    g = ufl.grad(w)
    return lam * ufl.tr(g) * ufl.Identity(3) + mu * (g + g.T)


def lame3(E: float, nu: float) -> tuple[float, float]:
    """(λ, μ) of (E, ν), written out again (no plane adjustment in 3D)."""
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def _volumes(x, cells):
    p = x[cells]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    return np.einsum("ij,ij->i", np.cross(a, b), c) / 6.0


def perturb_box(msh, fraction: float, h: float, seed: int = 0) -> float:
    """Move every interior node of the L^3 box randomly by up to ``fraction * h`` per axis.

    Moves are halved node by node until no tetrahedron has less than 5 % of its volume.

    Returns:
        The smallest volume ratio (new/old) reached: < 1 shows the mesh was distorted.
    """
    x = msh.geometry.x
    cells = compat.geometry_dofmap(msh)
    tol = 1e-9 * L
    interior = np.all((x > tol) & (x < L - tol), axis=1)
    v0 = _volumes(x, cells)
    rng = np.random.default_rng(seed)
    delta = np.zeros_like(x)
    delta[interior] = rng.uniform(-fraction * h, fraction * h, size=(interior.sum(), 3))
    x0 = x.copy()
    for _ in range(30):
        x[:] = x0 + delta
        ratio = _volumes(x, cells) / v0
        bad = ratio < 0.05
        if not bad.any():
            return float(ratio.min())
        delta[np.unique(cells[bad])] *= 0.5
    raise RuntimeError("could not perturb the box without inverting cells")


@pytest.fixture(scope="module")
def distorted_box():
    """An unstructured gmsh box graded along an oblique path, interior nodes moved."""
    tb = build_tissue_box(BoxGeometry(h=0.016, h_path=0.006, theta_deg=30.0, phi_deg=30.0),
                          comm=MPI.COMM_SELF)
    ratio = perturb_box(tb.mesh, 0.3, 0.01, seed=3)
    return tb.mesh, ratio


def _boundary_dofs(V):
    msh = V.mesh
    msh.topology.create_connectivity(2, 3)
    return fem.locate_dofs_topological(V, 2, dmesh.exterior_facet_indices(msh.topology))


def _solve_patch(msh, degree, field, tissue):
    V = compat.vector_space(msh, degree)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = tissue.stiffness(u, w, ufl.dx(domain=msh))
    rhs = ufl.inner(fem.Constant(msh, np.zeros(3, dtype=compat.ScalarType)), w) * ufl.dx
    bdofs = _boundary_dofs(V)
    u_bc = fem.Function(V)
    u_bc.interpolate(field)
    uh = fem.Function(V)
    solve_linear(a, rhs, [fem.dirichletbc(u_bc, bdofs)], uh)
    X = V.tabulate_dof_coordinates().T
    return uh.x.array, field(X).T.ravel(), X.shape[1] - bdofs.size


@pytest.mark.parametrize("degree", [1, 2])
def test_linear_field_is_reproduced_3d(distorted_box, degree):
    """Every nodal value of the FE solution equals the linear field to 1e-10 relative."""
    msh, ratio = distorted_box
    assert ratio < 0.5, "the mesh should be visibly distorted"
    got, exact, n_interior = _solve_patch(msh, degree, linear_field,
                                          KelvinVoigt(E=20e3, nu=0.35, plane="stress"))
    assert n_interior > 40
    err = np.abs(got - exact).max() / np.abs(exact).max()
    print(f"3D patch P{degree}: {n_interior} interior nodes, max rel. nodal error {err:.2e}")
    assert err <= 1e-10


def test_patch_test_3d_can_fail(distorted_box):
    """A quadratic field (div σ ≠ 0) is not reproduced: the 1e-10 bar bites."""
    msh, _ = distorted_box

    def quadratic(x):
        return np.vstack([x[0] ** 2 + x[1] * x[2], x[0] * x[1], x[2] ** 2 - x[0] * x[2]])

    got, exact, _ = _solve_patch(msh, 1, quadratic, KelvinVoigt(E=20e3, nu=0.35))
    assert np.abs(got - exact).max() / np.abs(exact).max() > 1e-4


def _models(msh):
    """Every tissue model, on the mesh (the layered one with a two-valued DG0 modulus)."""
    ncell = msh.topology.index_map(3).size_local + msh.topology.index_map(3).num_ghosts
    x = msh.geometry.x[compat.geometry_dofmap(msh)].mean(axis=1)
    layer = (x[:, 2] < 0.5 * L).astype(np.int32)[:ncell]
    E = piecewise_constant(msh, layer, [20e3, 40e3], name="E")
    return {"kelvin_voigt": KelvinVoigt(),
            "layered": LayeredKelvinVoigt(E=E, c=E),
            "zener": Zener(),
            "neo_hookean": NeoHookean()}


@pytest.mark.parametrize("name", ["kelvin_voigt", "layered", "zener", "neo_hookean"])
def test_constant_strain_gives_no_interior_force_3d(distorted_box, name):
    """u = G x + c, v = G' x: the internal force is zero at every interior node.

    The stress of a homogeneous deformation is constant per material, so its divergence
    vanishes and only boundary (and, for the layered modulus, interface) nodes carry
    force. The check is made relative to the largest nodal force.
    """
    msh, _ = distorted_box
    tissue = _models(msh)[name]
    V = compat.vector_space(msh, 1)
    if hasattr(tissue, "attach"):
        tissue.attach(V)
    u, v, a, du = (fem.Function(V) for _ in range(4))
    u.interpolate(linear_field)
    v.interpolate(lambda x: 0.5 * (GRAD.T @ x))
    kin = StepKinematics(msh, u, v, a, du, GeneralizedAlpha(dt=1e-3, rho_inf=0.5), mode="state")
    w = ufl.TestFunction(V)
    f = compat.assemble_vector(fem.form(internal_force(tissue, kin, w, ufl.dx)))
    r = f.array.reshape(-1, 3)
    X = V.tabulate_dof_coordinates()
    inner = np.all((X > 1e-9 * L) & (X < L - 1e-9 * L), axis=1)
    if name == "layered":  # the interface z = L/2 carries the jump of the stress
        inner &= np.abs(X[:, 2] - 0.5 * L) > 0.2 * L
        assert inner.sum() > 20
    rel = np.abs(r[inner]).max() / np.abs(r).max()
    print(f"{name}: interior/boundary force ratio {rel:.1e}")
    assert np.abs(r).max() > 0.0
    assert rel < 1e-9
    f.destroy()


def test_3d_forms_have_no_thickness():
    """In 3D the mass form integrates ρ over the volume: thickness and plane are ignored."""
    msh = dmesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.full(3, L)], [2, 2, 2])
    V = compat.vector_space(msh, 1)
    one = fem.Function(V)
    one.interpolate(lambda x: np.vstack([np.ones(x.shape[1]), np.zeros(x.shape[1]),
                                         np.zeros(x.shape[1])]))
    for tissue in (KelvinVoigt(thickness=0.5, plane="stress"), Zener(thickness=0.5),
                   NeoHookean(thickness=0.5)):
        m = assemble(tissue.mass(one, one, ufl.dx(domain=msh)))
        assert m == pytest.approx(tissue.rho * L ** 3, rel=1e-12)
    # the stiffness of plane stress and plane strain is the same 3D form
    u = fem.Function(V)
    u.interpolate(linear_field)
    dx = ufl.dx(domain=msh)
    e1 = assemble(KelvinVoigt(plane="stress").stiffness(u, u, dx))
    e2 = assemble(KelvinVoigt(plane="strain", thickness=7.0).stiffness(u, u, dx))
    lam, mu = lame3(20e3, 0.35)
    e_ref = assemble(ufl.inner(stress3(u, lam, mu), ufl.sym(ufl.grad(u))) * dx)
    assert e1 == pytest.approx(e_ref, rel=1e-12) and e2 == pytest.approx(e_ref, rel=1e-12)


# -- manufactured solution ------------------------------------------------------------------
U0 = 1e-3


def exact(x, m):
    """A smooth non-polynomial field; ``m`` is ``np`` or ``ufl``."""
    X, Y, Z = x[0] / L, x[1] / L, x[2] / L
    return (U0 * (m.sin(np.pi * X + 0.3) * m.cos(0.5 * np.pi * Y) * (1 + Z)),
            U0 * (m.cos(0.75 * np.pi * X) * m.sin(np.pi * Y + 0.5) - 0.5 * X * Z * Z),
            U0 * (m.sin(np.pi * Z + 0.2) * m.cos(0.5 * np.pi * Y) + X * Y))


def errors(msh, tissue) -> tuple[float, float]:
    V = compat.vector_space(msh, 1)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    x = ufl.SpatialCoordinate(msh)
    u_ex = ufl.as_vector(exact(x, ufl))
    f = -ufl.div(stress3(u_ex, *lame3(tissue.E, tissue.nu)))
    dxq = ufl.dx(domain=msh, metadata={"quadrature_degree": 5})
    a = tissue.stiffness(u, w, ufl.dx(domain=msh))
    bdofs = _boundary_dofs(V)
    u_bc = fem.Function(V)
    u_bc.interpolate(lambda p: np.vstack(exact(p, np)))
    uh = fem.Function(V)
    solve_linear(a, ufl.inner(f, w) * dxq, [fem.dirichletbc(u_bc, bdofs)], uh)
    e = uh - u_ex
    dxe = ufl.dx(domain=msh, metadata={"quadrature_degree": 6})
    return (np.sqrt(assemble(ufl.inner(e, e) * dxe)),
            np.sqrt(assemble(ufl.inner(ufl.grad(e), ufl.grad(e)) * dxe)))


#: Boxes of n^3 cubes (6 tetrahedra each); NEEDLE_FULL=1 adds a finer one.
SIZES = [8, 16, 24] if FULL else [8, 16]


def _rates(sizes, errs):
    h, e = 1.0 / np.asarray(sizes, dtype=float), np.asarray(errs)
    return np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])


@pytest.mark.slow
def test_manufactured_rates_3d():
    """P1 in 3D: L2 rate >= 1.9, H1-seminorm rate >= 0.95 (the issue's bars)."""
    tissue = KelvinVoigt(E=20e3, nu=0.35)
    errs = []
    for n in SIZES:
        msh = dmesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.full(3, L)], [n, n, n])
        errs.append(errors(msh, tissue))
    errs = np.array(errs)
    r_l2, r_h1 = _rates(SIZES, errs[:, 0]), _rates(SIZES, errs[:, 1])
    print(f"3D P1 n={SIZES}: L2 {errs[:, 0]} rates {r_l2}; H1 {errs[:, 1]} rates {r_h1}")
    assert r_l2.min() >= 1.9
    assert r_h1.min() >= 0.95


def test_bottom_reaction_balances_the_weight_3d():
    """The box hanging on its fixed bottom face (facet tag "bottom") under its own weight:
    the three components of the bottom reaction sum to (0, 0, ρ g V) to round-off."""
    from needle_dolfinx.geometry.tissue_box import TAGS
    tb = build_tissue_box(BoxGeometry(h=0.016, h_path=0.006, theta_deg=30.0, phi_deg=30.0),
                          comm=MPI.COMM_SELF)
    msh = tb.mesh
    V = compat.vector_space(msh, 1)
    tissue = KelvinVoigt(rho=1000.0)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    g = fem.Constant(msh, np.array([0.0, 0.0, -9.81], dtype=compat.ScalarType))
    body = tissue.mass(g, w, ufl.dx(domain=msh))  # ρ g·w: the weight, through the mass form
    bottom = fem.locate_dofs_topological(V, 2, tb.facet_tags.find(TAGS["bottom"]))
    X = V.tabulate_dof_coordinates()
    assert np.allclose(X[bottom, 2], 0.0, atol=1e-15) and len(bottom) > 10
    uh = fem.Function(V)
    zero = fem.Function(V)
    solve_linear(tissue.stiffness(u, w, ufl.dx), body, [fem.dirichletbc(zero, bottom)], uh)
    # reaction = K u - f on the fixed dofs, with K and f assembled without conditions
    K = compat.assemble_matrix(fem.form(tissue.stiffness(u, w, ufl.dx)))
    f = compat.assemble_vector(fem.form(body))
    r = K.createVecLeft()
    K.mult(uh.vector, r)
    R = (r.array - f.array).reshape(-1, 3)[bottom].sum(axis=0)
    weight = 1000.0 * 9.81 * L ** 3
    print(f"bottom reaction {R} N, weight {weight} N")
    assert np.allclose(R, [0.0, 0.0, weight], rtol=0, atol=1e-9 * weight)
    assert np.abs(uh.x.array).max() > 0.0

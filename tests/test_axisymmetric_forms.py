"""The tissue forms in the axisymmetric setting (x[0] = r, x[1] = z, weight 2πr).

Every expected value is written out here from cylindrical-coordinate elasticity, not taken
from the forms:

- Patch test: u_r = a r, u_z = b z + c (ε = diag(a, a, b) in (r, θ, z), a homogeneous
  stress, σ_rr = σ_θθ so the cylindrical equilibrium holds without body force). The nodal
  forces of the Kelvin-Voigt stiffness, the layered Kelvin-Voigt form, the relaxed Zener
  form and the neo-Hookean residual (its nominal stress P is homogeneous too) equal the
  closed-form tractions ∫ t·w 2πr ds on every dof, and the solve under those tractions
  gives u at every node; on a mesh off the axis and on one that touches it (u_r = 0 there,
  :func:`kinematics.axis_dofs`).
- MMS: a smooth u with u_r(0) = 0, the body force from the strong form
  -(∂σ_rr/∂r + (σ_rr - σ_θθ)/r + ∂σ_rz/∂z, ∂σ_rz/∂r + σ_rz/r + ∂σ_zz/∂z) derived with
  sympy; P1 errors fall at rate 2 (L2) and 1 (H1) over four meshes.
- Lamé's thick-walled cylinder (ε_zz = 0: rollers on top and bottom), internal pressure:
  u_r = (1 + ν) p a² / (E (b² - a²)) [(1 - 2ν) r + b²/r].
- The mass of a uniform ring block, Σ M = 2π ρ ∫ r dA = π ρ (r_1² - r_0²) H.
- Zener relaxation: the patch field reached by a ramp over one step and held; the force on
  the outer face follows σ_rr(t) of (Z3) for that ramp.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem, mesh as dmesh
import dolfinx.fem.petsc  # noqa: F401

from needle_dolfinx import compat
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics import forms, kinematics
from needle_dolfinx.physics.layered import LayeredKelvinVoigt, piecewise_constant
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.tissue import KelvinVoigt
from needle_dolfinx.physics.zener import Zener

from conftest import lame_pair

compat.silence_jit()

E, NU, RHO = 20e3, 0.3, 1000.0
A, B, C = 2e-3, -3e-3, 1e-4  # patch field u_r = A r, u_z = B z + C


def block(r0: float, r1: float, h: float, nr: int, nz: int, seed: int = 1, jitter: float = 0.2):
    """A rectangle [r0, r1] x [0, h] with its interior vertices moved at random (irregular)."""
    msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.array([r0, 0.0]), np.array([r1, h])], [nr, nz],
                                 dmesh.CellType.triangle, diagonal=dmesh.DiagonalType.right)
    x = msh.geometry.x
    tol = 1e-12
    inner = ((x[:, 0] > r0 + tol) & (x[:, 0] < r1 - tol) & (x[:, 1] > tol) & (x[:, 1] < h - tol))
    rng = np.random.default_rng(seed)
    x[inner, 0] += rng.uniform(-jitter, jitter, inner.sum()) * (r1 - r0) / nr
    x[inner, 1] += rng.uniform(-jitter, jitter, inner.sum()) * h / nz
    return msh


def faces(msh, r0, r1, h):
    """Facet tags 1: r = r0, 2: r = r1, 3: z = 0, 4: z = h."""
    fdim = msh.topology.dim - 1
    found = [dmesh.locate_entities_boundary(msh, fdim, m) for m in (
        lambda x: np.isclose(x[0], r0), lambda x: np.isclose(x[0], r1),
        lambda x: np.isclose(x[1], 0.0), lambda x: np.isclose(x[1], h))]
    idx = np.concatenate(found).astype(np.int32)
    val = np.concatenate([np.full(f.size, k + 1, dtype=np.int32) for k, f in enumerate(found)])
    order = np.argsort(idx)
    return dmesh.meshtags(msh, fdim, idx[order], val[order])


def patch_stress(lam, mu):
    """(σ_rr = σ_θθ, σ_zz) of ε = diag(A, A, B)."""
    tr = 2 * A + B
    return lam * tr + 2 * mu * A, lam * tr + 2 * mu * B


def traction_load(V, ft, s_rr, s_zz, r0):
    """∫ t·w 2πr ds of the patch stress on the four faces (the axis face r0 = 0 carries none)."""
    msh = V.mesh
    w = ufl.TestFunction(V)
    r = ufl.SpatialCoordinate(msh)[0]
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    k = 2 * math.pi * r
    L = k * s_rr * w[0] * ds(2) + k * s_zz * w[1] * ds(4) - k * s_zz * w[1] * ds(3)
    if r0 > 0:
        L = L - k * s_rr * w[0] * ds(1)
    return compat.assemble_vector(fem.form(L)).array.copy()


def exact_patch(V):
    X = V.tabulate_dof_coordinates()
    u = np.zeros(X.shape[0] * 2)
    u[0::2], u[1::2] = A * X[:, 0], B * X[:, 1] + C
    return u


def function_of(V, arr):
    f = fem.Function(V)
    f.x.array[:] = arr
    return f


def internal_vector(tissue, V, u_arr, mode="static"):
    """The tissue's internal-force vector at u (kinematics in ``mode``, Δu = 0)."""
    u = function_of(V, u_arr)
    zeros = [fem.Function(V) for _ in range(3)]
    forms.attach(tissue, V)
    kin = forms.StepKinematics(V.mesh, u, zeros[0], zeros[1], zeros[2], GeneralizedAlpha(1.0, 1e-3), mode)
    w = ufl.TestFunction(V)
    return compat.assemble_vector(fem.form(forms.internal_force(tissue, kin, w, ufl.dx(domain=V.mesh)))).array.copy()


@pytest.mark.parametrize("r0", [0.0, 0.012])
def test_patch_nodal_forces(r0):
    r1, h = 0.05, 0.04
    msh = block(r0, r1, h, 7, 5)
    ft = faces(msh, r0, r1, h)
    V = compat.vector_space(msh, 1)
    lam, mu = lame_pair(E, NU)
    s_rr, s_zz = patch_stress(lam, mu)
    f = traction_load(V, ft, s_rr, s_zz, r0)
    u = exact_patch(V)
    scale = np.abs(f).max()
    kv = KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, plane="axisymmetric")
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.dx(domain=msh)
    K = compat.assemble_matrix(fem.form(kv.stiffness(p, w, dx)))
    ku, uf = K.createVecLeft(), function_of(V, u)
    K.mult(uf.vector, ku)
    # the axis dofs carry the reaction of u_r = 0 (none: u_r = a r vanishes there anyway)
    checks = {"kelvin-voigt": ku.array.copy()}
    checks["zener (relaxed)"] = internal_vector(Zener(E=E, nu=NU, E1=3 * E, tau=0.1, plane="axisymmetric"), V, u)
    Q = fem.FunctionSpace(msh, ("DG", 0))
    E_field = piecewise_constant(Q, np.zeros(msh.topology.index_map(2).size_local, dtype=np.int32), [E])
    lay = LayeredKelvinVoigt(E=E_field, nu=NU, c=0.0, nu_vis=NU, plane="axisymmetric")
    checks["layered kelvin-voigt"] = compat.assemble_vector(
        fem.form(ufl.action(lay.stiffness(p, w, dx), function_of(V, u)))).array.copy()
    for name, vec in checks.items():
        err = np.abs(vec - f).max() / scale
        print(f"r0 = {r0}: {name}: max nodal force error {err:.1e} of max |f| {scale:.3e} N")
        assert err < 1e-14 * 10, (name, err)  # a few roundings of the largest entry

    # neo-Hookean: F = diag(1 + A, 1 + A, 1 + B) homogeneous; its nominal stress P gives
    # the tractions P·N on the reference faces.
    Fr, Fz = 1 + A, 1 + B
    J = Fr * Fr * Fz
    P_rr = mu * (Fr - 1 / Fr) + lam * math.log(J) / Fr
    P_zz = mu * (Fz - 1 / Fz) + lam * math.log(J) / Fz
    f_nh = traction_load(V, ft, P_rr, P_zz, r0)
    nh = internal_vector(NeoHookean(E=E, nu=NU, c=0.0, nu_vis=NU, plane="axisymmetric"), V, u)
    err = np.abs(nh - f_nh).max() / np.abs(f_nh).max()
    print(f"r0 = {r0}: neo-hookean: max nodal force error {err:.1e}")
    assert err < 1e-13, err


def solve_linear(V, a_form, L_vec, bcs):
    """u with A u = L on the free dofs and u = g on the Dirichlet ones (lifted), direct LU."""
    a = fem.form(a_form)
    Amat = compat.assemble_matrix(a, bcs=bcs)
    b = Amat.createVecLeft()
    b.array[:] = L_vec
    fem.petsc.apply_lifting(b, [a], bcs=[bcs])
    fem.petsc.set_bc(b, bcs)
    ksp = PETSc.KSP().create(MPI.COMM_SELF)
    ksp.setOperators(Amat)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    uh = fem.Function(V)
    ksp.solve(b, uh.vector)
    return uh.x.array.copy()


@pytest.mark.parametrize("r0", [0.0, 0.012])
def test_patch_solution(r0):
    """Under the closed-form tractions, the solve gives u = (a r, b z + c) at every node."""
    r1, h = 0.05, 0.04
    msh = block(r0, r1, h, 6, 5, seed=3)
    ft = faces(msh, r0, r1, h)
    V = compat.vector_space(msh, 1)
    lam, mu = lame_pair(E, NU)
    f = traction_load(V, ft, *patch_stress(lam, mu), r0)
    # the one rigid motion of a body of revolution: a shift along z, fixed at a vertex
    corner = dmesh.locate_entities(msh, 0, lambda x: np.isclose(x[0], r1) & np.isclose(x[1], 0.0))
    bcs = [fem.dirichletbc(compat.ScalarType(C), fem.locate_dofs_topological(V.sub(1), 0, corner), V.sub(1))]
    if r0 == 0.0:
        axis = kinematics.axis_dofs(V)
        assert axis.size == 6, axis  # the 6 vertices on r = 0
        bcs.append(fem.dirichletbc(compat.ScalarType(0.0), axis, V.sub(0)))
    kv = KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, plane="axisymmetric")
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    uh = solve_linear(V, kv.stiffness(p, w, ufl.dx(domain=msh)), f, bcs)
    u = exact_patch(V)
    err = np.abs(uh - u).max() / np.abs(u).max()
    print(f"r0 = {r0}: max nodal displacement error {err:.1e} (relative to max |u|)")
    assert err < 1e-13, err


# -- MMS --------------------------------------------------------------------------------
def manufactured():
    """u_r = U r (1 - r²/2) cos(z), u_z = U (1 + r²) sin(z) (u_r odd in r, u_z even: smooth
    as a 3D field) and the body force of the strong form, from sympy."""
    r, z = sp.symbols("r z", positive=True)
    U = sp.Rational(1, 100)
    ur = U * r * (1 - r ** 2 / 2) * sp.cos(z)
    uz = U * (1 + r ** 2) * sp.sin(z)
    lam, mu = sp.Float(lame_pair(E, NU)[0]), sp.Float(lame_pair(E, NU)[1])
    err, ett, ezz = sp.diff(ur, r), ur / r, sp.diff(uz, z)
    erz = (sp.diff(ur, z) + sp.diff(uz, r)) / 2
    tr = err + ett + ezz
    srr, stt, szz, srz = (lam * tr + 2 * mu * err, lam * tr + 2 * mu * ett,
                          lam * tr + 2 * mu * ezz, 2 * mu * erz)
    fr = -(sp.diff(srr, r) + (srr - stt) / r + sp.diff(srz, z))
    fz = -(sp.diff(srz, r) + srz / r + sp.diff(szz, z))
    return (r, z), [sp.simplify(e) for e in (ur, uz, fr, fz)]


def to_ufl(expr, x, syms):
    printer = {"cos": ufl.cos, "sin": ufl.sin, "exp": ufl.exp}
    fn = sp.lambdify(syms, expr, modules=[printer, "math"])
    return fn(x[0], x[1])


def mms_errors(n: int, r0: float):
    r1, h = 1.0, 1.0
    msh = block(r0, r1, h, n, n, seed=n, jitter=0.15)
    V = compat.vector_space(msh, 1)
    syms, (ur, uz, fr, fz) = manufactured()
    x = ufl.SpatialCoordinate(msh)
    u_ex = ufl.as_vector([to_ufl(ur, x, syms), to_ufl(uz, x, syms)])
    f = ufl.as_vector([to_ufl(fr, x, syms), to_ufl(fz, x, syms)])
    kv = KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, plane="axisymmetric")
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.dx(domain=msh, metadata={"quadrature_degree": 6})
    L = compat.assemble_vector(fem.form(2 * math.pi * x[0] * ufl.inner(f, w) * dx)).array.copy()
    g = fem.Function(V)
    g.interpolate(fem.Expression(u_ex, V.element.interpolation_points()))
    # u = u_ex on the walls; on the axis u_r = 0 only (u_z free: the natural condition)
    walls = dmesh.locate_entities_boundary(
        msh, 1, lambda p: np.isclose(p[0], r1) | np.isclose(p[1], 0.0) | np.isclose(p[1], h)
        | (np.isclose(p[0], r0) & (r0 > 0)))
    bcs = [fem.dirichletbc(g, fem.locate_dofs_topological(V, 1, walls))]
    if r0 == 0.0:
        bcs.append(fem.dirichletbc(compat.ScalarType(0.0), kinematics.axis_dofs(V), V.sub(0)))
    uh = function_of(V, solve_linear(V, kv.stiffness(p, w, ufl.dx(domain=msh)), L, bcs))
    e = uh - u_ex
    # the norms of the body of revolution: r dr dz, the gradient with the hoop term e_r/r
    l2 = math.sqrt(fem.assemble_scalar(fem.form(x[0] * ufl.inner(e, e) * dx)))
    ge = ufl.grad(e)
    h1 = math.sqrt(fem.assemble_scalar(fem.form(x[0] * (ufl.inner(ge, ge) + (e[0] / x[0]) ** 2) * dx)))
    return l2, h1


@pytest.mark.slow
@pytest.mark.parametrize("r0", [0.0, 0.2])
def test_mms_rates(r0):
    ns = (4, 8, 16, 32)
    errs = np.array([mms_errors(n, r0) for n in ns])
    rates = np.log(errs[:-1] / errs[1:]) / np.log(2.0)
    print(f"r0 = {r0}: L2 {errs[:, 0]}, H1 {errs[:, 1]}; rates L2 {rates[:, 0]}, H1 {rates[:, 1]}")
    assert np.all(np.abs(rates[-2:, 0] - 2.0) < 0.1), rates
    assert np.all(np.abs(rates[-2:, 1] - 1.0) < 0.1), rates


# -- Lamé -------------------------------------------------------------------------------
def cylinder_errors(n: int, nu: float):
    """(max |u_r - Lamé| / max u_r, max |u_z| / max u_r) on an n x n/2 mesh of the wall."""
    a, b, h, p = 0.01, 0.03, 0.01, 1e3
    msh = block(a, b, h, n, n // 2, seed=5, jitter=0.1)
    ft = faces(msh, a, b, h)
    V = compat.vector_space(msh, 1)
    w = ufl.TestFunction(V)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    x = ufl.SpatialCoordinate(msh)
    L = compat.assemble_vector(fem.form(2 * math.pi * x[0] * p * w[0] * ds(1))).array.copy()
    rollers = np.concatenate([ft.find(3), ft.find(4)])
    bcs = [fem.dirichletbc(compat.ScalarType(0.0), fem.locate_dofs_topological(V.sub(1), 1, rollers), V.sub(1))]
    kv = KelvinVoigt(E=E, nu=nu, c=0.0, nu_vis=nu, plane="axisymmetric")
    uh = solve_linear(V, kv.stiffness(ufl.TrialFunction(V), w, ufl.dx(domain=msh)), L, bcs)
    X = V.tabulate_dof_coordinates()[:, 0]
    ur = (1 + nu) * p * a * a / (E * (b * b - a * a)) * ((1 - 2 * nu) * X + b * b / X)
    return np.abs(uh[0::2] - ur).max() / np.abs(ur).max(), np.abs(uh[1::2]).max() / np.abs(ur).max()


@pytest.mark.parametrize("nu", [0.1, 0.3])
def test_thick_walled_cylinder(nu):
    """Internal pressure, rollers on top and bottom (ε_zz = 0): u_r converges to Lamé's at
    every node (the largest error at the loaded wall, rate ≈ 1.7 there), u_z to 0."""
    (e1, _), (e2, z2) = cylinder_errors(40, nu), cylinder_errors(80, nu)
    print(f"Lamé cylinder ν = {nu}: max nodal |u_r - exact| / max u_r = {e1:.2e} (40 x 20), {e2:.2e} "
          f"(80 x 40), rate {math.log2(e1 / e2):.2f}; max |u_z| / max u_r = {z2:.1e}")
    assert e2 < 1e-3 and math.log2(e1 / e2) > 1.5 and z2 < 2e-4, (e1, e2, z2)


def test_mass_of_a_ring_block():
    r0, r1, h = 0.004, 0.03, 0.02
    msh = block(r0, r1, h, 9, 7, seed=2)
    V = compat.vector_space(msh, 1)
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    exact = math.pi * RHO * (r1 * r1 - r0 * r0) * h
    ones = fem.Function(V)
    ones.x.array[0::2] = 1.0  # a unit acceleration along r
    for tissue in (KelvinVoigt(rho=RHO, plane="axisymmetric"), Zener(rho=RHO, plane="axisymmetric"),
                   NeoHookean(rho=RHO, plane="axisymmetric")):
        M = compat.assemble_matrix(fem.form(tissue.mass(p, w, ufl.dx(domain=msh))))
        y = M.createVecLeft()
        M.mult(ones.vector, y)
        total = y.array[0::2].sum()
        print(f"{type(tissue).__name__}: mass {total:.15e} kg, exact {exact:.15e}")
        assert abs(total - exact) <= 1e-14 * exact, (total, exact)


def test_zener_relaxation_axisymmetric():
    """The patch field reached by a ramp over the first step, then held; every step's force
    on the outer face is 2π r_1 H σ_rr(t) with σ(t) = C_∞ ε_0 + C_1 ε_0 k(t),
    k(t) = (τ/Δt)(1 - e^{-Δt/τ}) e^{-(t - Δt)/τ} (the exact response to that ramp)."""
    r0, r1, h = 0.0, 0.03, 0.02
    E1, nu1, tau, dt = 2.5 * E, 0.2, 0.05, 0.01
    msh = block(r0, r1, h, 5, 4, seed=7)
    ft = faces(msh, r0, r1, h)
    V = compat.vector_space(msh, 1)
    tissue = Zener(E=E, nu=NU, E1=E1, nu1=nu1, tau=tau, plane="axisymmetric")
    forms.attach(tissue, V)
    u, v, a_, du = (fem.Function(V) for _ in range(4))
    scheme = GeneralizedAlpha(0.8, dt)
    kin = forms.StepKinematics(msh, u, v, a_, du, scheme, "step")
    state = forms.StepKinematics(msh, u, v, a_, du, scheme, "state")
    w = ufl.TestFunction(V)
    F_state = fem.form(forms.internal_force(tissue, state, w, ufl.dx(domain=msh)))
    outer = fem.locate_dofs_topological(V.sub(0), 1, ft.find(2))
    u_end = exact_patch(V)
    lam, mu = lame_pair(E, NU)
    lam1, mu1 = lame_pair(E1, nu1)
    worst = 0.0
    for n in range(1, 8):
        du.x.array[:] = u_end - u.x.array  # the whole ramp in step 1, then held
        tissue.commit(kin)
        u.x.array[:] = u_end
        t = n * dt
        force = compat.assemble_vector(F_state).array[outer].sum()
        k = tau / dt * (1 - math.exp(-dt / tau)) * math.exp(-(t - dt) / tau)
        s_rr = patch_stress(lam, mu)[0] + k * patch_stress(lam1, mu1)[0]
        exact = 2 * math.pi * r1 * h * s_rr
        worst = max(worst, abs(force - exact) / abs(exact))
    print(f"Zener axisymmetric relaxation: worst relative force error {worst:.1e}")
    assert worst < 1e-12, worst


def test_traction_on_a_ring():
    """A uniform traction t_z on the top face r0 <= r <= r1: total force π t (r1² - r0²)."""
    from needle_dolfinx.physics.loads import Traction
    r0, r1, h, t = 0.005, 0.03, 0.02, 250.0
    msh = block(r0, r1, h, 6, 4, seed=4)
    V = compat.vector_space(msh, 1)
    top = faces(msh, r0, r1, h).find(4)
    f = Traction(V, top, (0.0, t), thickness=None, plane="axisymmetric").nodal(0.0)
    exact = math.pi * t * (r1 * r1 - r0 * r0)
    print(f"ring traction: {f[1::2].sum():.15e} N, exact {exact:.15e}; r-sum {f[0::2].sum():.1e}")
    assert abs(f[1::2].sum() - exact) <= 1e-14 * exact and f[0::2].sum() == 0.0

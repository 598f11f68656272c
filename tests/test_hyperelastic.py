"""Strain-stiffening hyperelastic tissue (Ogden, Veronda-Westmann) with Prony viscoelasticity.

The expected values are written out here as scalar functions of the principal stretches
(sympy differentiates the textbook energies (H1)-(H3); scipy finds the free lateral
stretch), independent of the forms' tensor code:

- Uniaxial stress with free sides to λ = 1.5 and 0.7 (plane strain: F = diag(λ_x, λ, 1);
  axisymmetric and 3D: diag(λ_t, λ_t, λ)): the lateral stretch and the axial force within
  1e-6, the static Newton on the full tangent.
- Relaxation of a confined stretch (rollers on the sides, F = diag(1, λ, 1) in every
  setting) reached in one step and held: the axial stress of each step against
  P = P_vol + P_iso^∞ + F Σ Q_i with Q_i of the one-step ramp in closed form (the isochoric
  stress along the ramp integrated by quadrature against e^{-(t-s)/τ_i}), within 1e-3.
- The small-strain limit is Kelvin-Voigt's linear elasticity with the same (E, ν).
- Newton on the exact tangent converges quadratically.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import sympy as sp
import ufl
from mpi4py import MPI

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.dynamics import NonlinearDynamics, prescribe
from needle_dolfinx.dynamics.nonlinear import NewtonOptions
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics import kinematics
from needle_dolfinx.physics.hyperelastic import Ogden, VerondaWestmann
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import FULL, lame_pair

compat.silence_jit()

E, NU, B = 20e3, 0.35, 0.01
L_X, L_Y, L_Z = 0.03, 0.02, 0.025  # block sizes: width (x or r), height (y or z), depth (3D)
MODELS = {"ogden": (Ogden, {"ogden_alpha": 7.0}), "ogden-negative": (Ogden, {"ogden_alpha": -3.0}),
          "veronda-westmann": (VerondaWestmann, {"vw_c2": 3.0})}


# -- the closed forms ----------------------------------------------------------------------
def principal_piola(model: str):
    """P_a(λ_1, λ_2, λ_3) = ∂Ψ/∂λ_a of the model's energy, as numpy functions."""
    l1, l2, l3 = sp.symbols("l1 l2 l3", positive=True)
    lam, mu = lame_pair(E, NU)
    kappa = lam + 2 * mu / 3
    J = l1 * l2 * l3
    bar = [J ** sp.Rational(-1, 3) * x for x in (l1, l2, l3)]
    _, params = MODELS[model]
    if "ogden_alpha" in params:
        a = sp.Float(params["ogden_alpha"])
        iso = 2 * mu / a ** 2 * (sum(x ** a for x in bar) - 3)
    else:
        c2 = sp.Float(params["vw_c2"])
        I1 = sum(x ** 2 for x in bar)
        I2 = bar[0] ** 2 * bar[1] ** 2 + bar[1] ** 2 * bar[2] ** 2 + bar[0] ** 2 * bar[2] ** 2
        iso = mu / c2 * (sp.exp(c2 * (I1 - 3)) - 1) - mu / 2 * (I2 - 3)
    psi = kappa / 2 * sp.log(J) ** 2 + iso
    return [sp.lambdify((l1, l2, l3), sp.diff(psi, x), "numpy") for x in (l1, l2, l3)], \
        sp.lambdify((l1, l2, l3), sp.diff(iso, l2), "numpy")


def uniaxial(model: str, stretch: float, setting: str) -> tuple[float, float]:
    """(lateral stretch, axial nominal stress P) of uniaxial stress along the second axis."""
    P, _ = principal_piola(model)
    if setting == "strain":
        lat = scipy.optimize.brentq(lambda x: P[0](x, stretch, 1.0), 0.2, 5.0, xtol=1e-15)
        return lat, float(P[1](lat, stretch, 1.0))
    lat = scipy.optimize.brentq(lambda x: P[0](x, stretch, x), 0.2, 5.0, xtol=1e-15)
    return lat, float(P[1](lat, stretch, lat))


# -- meshes and conditions -----------------------------------------------------------------
def mesh_of(setting: str):
    if setting == "3d":
        return dmesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.array([L_X, L_Z, L_Y])], [2, 2, 3])
    return dmesh.create_rectangle(MPI.COMM_SELF, [np.zeros(2), np.array([L_X, L_Y])], [3, 2],
                                  diagonal=dmesh.DiagonalType.crossed)


def axial_component(setting: str) -> int:
    return 2 if setting == "3d" else 1


def tissue_of(model: str, setting: str, **kw):
    cls, params = MODELS[model]
    plane = "strain" if setting == "3d" else setting
    return cls(E=E, nu=NU, thickness=B, plane=plane, **params, **kw)


def free_sides(V, setting: str, stretch: float):
    """Bottom on rollers (axial u = 0), the top moved to λ L_Y, the lateral sides free; the
    rigid motions fixed at the origin's corner (and the axis, u_r = 0, axisymmetric)."""
    ax = axial_component(setting)
    bcs = [prescribe(V, ax, marker=lambda x: np.isclose(x[ax], 0.0)),
           prescribe(V, ax, marker=lambda x: np.isclose(x[ax], L_Y), value=lambda t: t * (stretch - 1.0) * L_Y)]
    at = {0: lambda x: np.isclose(x[0], 0.0), 1: lambda x: np.isclose(x[1], 0.0)}
    if setting == "axisymmetric":
        bcs.append(prescribe(V, 0, marker=at[0]))  # the axis, u_r = 0
    elif setting == "strain":
        bcs.append(prescribe(V, 0, marker=lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0)))
    else:  # 3D: x = 0 on the plane x = 0, y = 0 on the plane y = 0 (symmetry planes)
        bcs += [prescribe(V, 0, marker=at[0]), prescribe(V, 1, marker=at[1])]
    return bcs


def face_area(setting: str) -> float:
    """The loaded face's reference area times the weight: b L_X, π L_X², L_X L_Z."""
    return {"strain": B * L_X, "axisymmetric": math.pi * L_X ** 2, "3d": L_X * L_Z}[setting]


SETTINGS = ("strain", "axisymmetric", "3d")


def _cases(models, settings, full_3d=("ogden",)):
    """(model, setting) pairs, the non-plane ones slow; in the reduced form 3D for
    ``full_3d`` only (each 3D model compiles kernels of its own, ~15 s)."""
    out = []
    for m in models:
        for st in settings:
            if st == "3d" and m not in full_3d and not FULL:
                continue
            out.append(pytest.param(m, st, marks=pytest.mark.slow) if st != "strain" else (m, st))
    return out


@pytest.mark.parametrize("model, setting", _cases(list(MODELS), SETTINGS))
@pytest.mark.parametrize("stretch", [1.5, 0.7])
def test_uniaxial_stretch_with_free_sides(model, setting, stretch):
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    bcs = free_sides(V, setting, stretch)
    dyn = NonlinearDynamics(V, tissue_of(model, setting), np.zeros(0, dtype=np.int32),
                            GeneralizedAlpha(0.9, 1e-3), prescribed=bcs)
    for t in np.linspace(0.1, 1.0, 10):  # load steps
        dyn.equilibrate(t)
    lat, P = uniaxial(model, stretch, "strain" if setting == "strain" else "3d")
    X = V.tabulate_dof_coordinates()
    side = np.isclose(X[:, 0], L_X)
    u = dyn.u.x.array.reshape(-1, V.dofmap.index_map_bs)
    err_lat = np.abs(u[side, 0] - (lat - 1.0) * L_X).max() / abs((lat - 1.0) * L_X)
    force = dyn.reaction_on(bcs[1].dofs)
    err_force = abs(force - P * face_area(setting)) / abs(P * face_area(setting))
    print(f"{model} {setting} λ = {stretch}: lateral {lat:.8f} (error {err_lat:.1e}), P = {P:.6g} Pa "
          f"(force error {err_force:.1e}), Newton {len(dyn.history) - 1} iterations at the last load step")
    assert err_lat < 1e-6 and err_force < 1e-6, (err_lat, err_force)


def confined_bcs(V, setting: str, stretch: float, dt: float):
    """The sides on rollers (lateral u = 0), the top moved to λ L_Y over the first step and
    held; the bottom is the integrator's fixed facets."""
    ax = axial_component(setting)
    bcs = [prescribe(V, ax, marker=lambda x: np.isclose(x[ax], L_Y),
                     value=lambda t: min(t / dt, 1.0) * (stretch - 1.0) * L_Y)]
    lateral = [0] if setting != "3d" else [0, 1]
    for k in lateral:
        extent = (L_X, L_Z)[k]
        bcs.append(prescribe(V, k, marker=lambda x, k=k, e=extent: np.isclose(x[k], 0.0) | np.isclose(x[k], e)))
    return bcs


def ramp_internal_stress(model: str, stretch: float, g, tau, dt: float, t: float) -> float:
    """Σ_i g_i ∫_0^Δt e^{-(t-s)/τ_i} dS_iso/ds ds along λ(s) = 1 + (λ - 1) s/Δt (the axial
    component; laterals 1), the Prony stresses of the one-step ramp at t >= Δt."""
    _, dPiso = principal_piola(model)

    def S_iso(lam):  # principal second Piola-Kirchhoff stress along the axis
        return float(dPiso(1.0, lam, 1.0)) / lam

    def dS(s):
        lam = 1.0 + (stretch - 1.0) * s / dt
        h = 1e-6 * dt
        l1, l0 = 1.0 + (stretch - 1.0) * (s + h) / dt, 1.0 + (stretch - 1.0) * (s - h) / dt
        return (S_iso(l1) - S_iso(l0)) / (2 * h) if 0 < s < dt else 0.0 * lam

    return sum(gi * scipy.integrate.quad(lambda s, ti=ti: math.exp(-(t - s) / ti) * dS(s), 0.0, dt,
                                         epsabs=0.0, epsrel=1e-12, limit=200)[0]
               for gi, ti in zip(g, tau))


@pytest.mark.slow
@pytest.mark.parametrize("model, setting", _cases(["ogden", "veronda-westmann"], SETTINGS))
def test_relaxation_after_a_step_stretch(model, setting):
    stretch, g, tau = 1.4, (1.5, 0.8), (0.05, 0.4)
    dt = tau[0] / 50
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    ax = axial_component(setting)
    bottom = dmesh.locate_entities_boundary(msh, msh.topology.dim - 1, lambda x: np.isclose(x[ax], 0.0))
    tissue = tissue_of(model, setting, prony_g=g, prony_tau=tau, rho=0.0)
    dyn = NonlinearDynamics(V, tissue, bottom, GeneralizedAlpha(0.8, dt),
                            prescribed=confined_bcs(V, setting, stretch, dt),
                            newton=NewtonOptions(tangent="adaptive"))  # the kept factorization
    P, _ = principal_piola(model)
    P_inf = float(P[1](1.0, stretch, 1.0))
    top = dyn.prescribed[0].dofs

    def exact(t):
        return P_inf + stretch * ramp_internal_stress(model, stretch, g, tau, dt, t)

    worst, seen = 0.0, []
    for n in range(1, int(round(2 * tau[1] / dt)) + 1):
        dyn.step()
        if n % 25 and n > 2:
            continue
        force = -dyn.reaction[ax]  # the support pulls the bottom down: the tissue's axial force
        rel = abs(force / face_area(setting) - exact(dyn.t)) / abs(exact(dyn.t))
        if n > 1:  # the step's own balance, at the α level, on the moved top
            af = dyn.scheme.alpha_f
            mid = (1 - af) * exact(dyn.t) + af * exact(dyn.t - dt)
            rel = max(rel, abs(dyn.reaction_on(top) / face_area(setting) - mid) / abs(mid))
        worst = max(worst, rel)
        seen.append((dyn.t, force / face_area(setting), exact(dyn.t)))
    print(f"{model} {setting}: P(Δt) = {seen[0][1]:.6g} (exact {seen[0][2]:.6g}), P(2τ_2) = {seen[-1][1]:.6g} "
          f"(exact {seen[-1][2]:.6g}, long-time {P_inf:.6g}); worst relative error {worst:.1e}")
    assert worst < 1e-3, worst
    assert seen[-1][1] - P_inf < 0.1 * (seen[0][1] - P_inf)  # it relaxed most of the way
    # the energy the form keeps from its commit is the stored-energy form's, assembled
    U = fem.assemble_scalar(fem.form(tissue.stored_energy(dyn.u, ufl.dx(domain=msh))))
    assert abs(dyn.energy["strain"] - U) <= 1e-12 * abs(U), (dyn.energy["strain"], U)


# -- the tangent at rest and a sheared state ---------------------------------------------
def static_forms(tissue, V):
    """The internal force F_int(u + Δu) in "static" mode and its Jacobian, with (u, Δu)."""
    from needle_dolfinx.physics import forms
    forms.attach(tissue, V)
    u, v, a, du = (fem.Function(V) for _ in range(4))
    kin = forms.StepKinematics(V.mesh, u, v, a, du, GeneralizedAlpha(0.9, 1e-3), "static")
    w, p = ufl.TestFunction(V), ufl.TrialFunction(V)
    F = forms.internal_force(tissue, kin, w, ufl.dx(domain=V.mesh))
    return fem.form(F), fem.form(ufl.derivative(F, du, p)), du


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("model", list(MODELS))
def test_tangent_at_rest_is_linear_elasticity(model, setting):
    """The small-strain limit: the Jacobian at u = 0 is Kelvin-Voigt's stiffness matrix
    with the same (E, ν), whatever the exponent."""
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    _, Jf, _ = static_forms(tissue_of(model, setting), V)
    A = compat.assemble_matrix(Jf)
    kv = KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, thickness=B, plane="strain" if setting == "3d" else setting)
    # the same rule (axisymmetric u_r/r is not a polynomial: the rules differ at O(h²))
    dx = ufl.dx(domain=msh, metadata={"quadrature_degree": 2})
    K = compat.assemble_matrix(fem.form(kv.stiffness(ufl.TrialFunction(V), ufl.TestFunction(V), dx)))
    A.axpy(-1.0, K)
    rel = A.norm() / K.norm()
    print(f"{model} {setting}: |J(0) - K_KV| / |K_KV| = {rel:.1e}")
    assert rel < 1e-8, rel


def piola_closed_form(model: str, F: np.ndarray) -> np.ndarray:
    """P = ∂Ψ/∂F at a 3 x 3 F, from the energy on the principal stretches of C̄ (the roots of
    its characteristic polynomial in 40 digits, derivatives by mpmath's differentiation)."""
    import mpmath as mp
    mp.mp.dps = 40
    lam, mu = lame_pair(E, NU)
    kappa = lam + 2 * mu / 3
    _, params = MODELS[model]

    def psi(*f):
        Fm = mp.matrix([list(f[0:3]), list(f[3:6]), list(f[6:9])])
        J = mp.det(Fm)
        Cb = J ** (-mp.mpf(2) / 3) * (Fm.T * Fm)
        I1 = Cb[0, 0] + Cb[1, 1] + Cb[2, 2]
        I2 = (I1 ** 2 - sum(Cb[i, j] * Cb[j, i] for i in range(3) for j in range(3))) / 2
        c = [mp.re(x) for x in mp.polyroots([1, -I1, I2, -mp.det(Cb)], maxsteps=200, extraprec=60)]
        if "ogden_alpha" in params:
            a = mp.mpf(params["ogden_alpha"])
            iso = 2 * mu / a ** 2 * (sum(ci ** (a / 2) for ci in c) - 3)
        else:
            c2 = mp.mpf(params["vw_c2"])
            iso = mu / c2 * (mp.exp(c2 * (I1 - 3)) - 1) - mu / 2 * (I2 - 3)
        return kappa / 2 * mp.log(J) ** 2 + iso

    f0 = [mp.mpf(float(x)) for x in F.ravel()]
    P = np.zeros(9)
    for k in range(9):
        P[k] = float(mp.diff(lambda x, k=k: psi(*(f0[:k] + [x] + f0[k + 1:])), f0[k]))
    return P.reshape(3, 3)


@pytest.mark.parametrize("setting", ["strain", "3d"])
@pytest.mark.parametrize("model", ["ogden", "veronda-westmann"])
def test_sheared_homogeneous_state(model, setting):
    """A homogeneous F with shear and stretch on every node: the nodal forces are the
    tractions P·N of the closed-form P on the faces (P from mpmath, not from the forms)."""
    if setting == "strain":
        F2 = np.array([[1.15, 0.35], [-0.1, 0.8]])
        F = np.eye(3)
        F[:2, :2] = F2
    else:
        F = np.array([[1.15, 0.35, 0.05], [-0.1, 0.8, 0.2], [0.12, -0.05, 1.3]])
    P = piola_closed_form(model, F)
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    Ff, _, du = static_forms(tissue_of(model, setting), V)
    d = 3 if setting == "3d" else 2
    X = V.tabulate_dof_coordinates()[:, :d]
    du.x.array[:] = (X @ (F[:d, :d] - np.eye(d)).T).ravel()
    f_int = compat.assemble_vector(Ff).array.copy()
    # ∮ P N · w dA: the faces of the box, outward normals ±e_k
    w = ufl.TestFunction(V)
    n = ufl.FacetNormal(msh)
    Pc = ufl.as_matrix(P[:d, :d].tolist())
    wgt = B if setting == "strain" else 1.0
    f_tr = compat.assemble_vector(fem.form(wgt * ufl.inner(Pc * n, w) * ufl.ds(domain=msh))).array
    err = np.abs(f_int - f_tr).max() / np.abs(f_tr).max()
    print(f"{model} {setting}: max nodal force error {err:.1e} (P = {np.round(P[:d, :d], 1).tolist()} Pa)")
    assert err < 1e-8, err


# -- scene keys --------------------------------------------------------------------------
BAD_SCENES = {
    "unequal lists": (['tissue.model="ogden"', "tissue.prony_g=[0.5, 0.2]", "tissue.prony_tau=[1.0]"],
                      ["tissue.prony_g", "tissue.prony_tau", "one relaxation time per term"]),
    "four terms": (['tissue.model="ogden"', "tissue.prony_g=[0.1, 0.1, 0.1, 0.1]",
                    "tissue.prony_tau=[1, 2, 3, 4]"], ["at most 3 terms"]),
    "negative g": (['tissue.model="veronda-westmann"', "tissue.prony_g=[-0.5]", "tissue.prony_tau=[1.0]"],
                   ["tissue.prony_g", "[0, 1e3]"]),
    "tau zero": (['tissue.model="ogden"', "tissue.prony_g=[0.5]", "tissue.prony_tau=[0.0]"],
                 ["tissue.prony_tau", "[1e-6, 1e6] s"]),
    "alpha zero": (['tissue.model="ogden"', "tissue.ogden_alpha=0.0"], ["tissue.ogden_alpha", "|α| >= 0.1"]),
    "alpha too large": (["tissue.ogden_alpha=80.0"], ["tissue.ogden_alpha", "[-50, 50]"]),
    "c2 zero": (["tissue.vw_c2=0.0"], ["tissue.vw_c2", "(0, 100]"]),
    "prony on zener": (['tissue.model="zener"', "tissue.prony_g=[0.5]", "tissue.prony_tau=[1.0]"],
                       ["tissue.prony_g", "no Prony series"]),
    "plane stress": (['tissue.model="ogden"', 'tissue.plane="stress"'], ["tissue.plane", "strain"]),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_hyperelastic_keys_are_one_line(case):
    from needle_dolfinx import scene as sc
    overrides, words = BAD_SCENES[case]
    with pytest.raises(sc.SceneError) as exc:
        sc.load(None, overrides)
    msg = str(exc.value)
    assert "\n" not in msg.strip()
    for w in words:
        assert w in msg, (case, w, msg)


def test_scene_keys_build_the_form():
    """tissue.model and the keys reach the form (registry and builder), with float lists."""
    from needle_dolfinx import scene as sc
    from needle_dolfinx.simulation import builder
    s = sc.load(None, ['tissue.model="ogden"', "tissue.ogden_alpha=-4.5", "tissue.prony_g=[0.5, 2]",
                       "tissue.prony_tau=[0.1, 3]"])
    t = builder.build_tissue(s, None)
    assert isinstance(t, Ogden) and t.ogden_alpha == -4.5 and t.plane == "strain"
    assert t.prony_g == (0.5, 2.0) and t.prony_tau == (0.1, 3.0)
    assert np.allclose(t.relaxation([0.0, 1.0]), [3.5, 1 + 0.5 * math.exp(-10) + 2 * math.exp(-1 / 3)])
    s = sc.load(None, ['tissue.model="veronda-westmann"', "tissue.vw_c2=2.5"])
    t = builder.build_tissue(s, None)
    assert isinstance(t, VerondaWestmann) and t.vw_c2 == 2.5 and t.prony_g == ()


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("model", ["ogden", "veronda-westmann"])
def test_small_strain_force_is_linear_elasticity(model, setting):
    """At small strains the internal force is Kelvin-Voigt's K u to first order: the
    difference falls with the strain (no residual stress at rest, no rounding floor)."""
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    Ff, _, du = static_forms(tissue_of(model, setting), V)
    kv = KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, thickness=B, plane="strain" if setting == "3d" else setting)
    dx = ufl.dx(domain=msh, metadata={"quadrature_degree": 2})
    K = compat.assemble_matrix(fem.form(kv.stiffness(ufl.TrialFunction(V), ufl.TestFunction(V), dx)))
    base = np.random.default_rng(1).standard_normal(du.x.array.size) * 1e-2  # m: strains ~ amp
    rel = []
    for amp in (1e-9, 1e-7):
        du.x.array[:] = amp * base
        f = compat.assemble_vector(Ff).array.copy()
        y = K.createVecLeft()
        K.mult(du.vector, y)
        rel.append(np.abs(f - y.array).max() / np.abs(y.array).max())
    print(f"{model} {setting}: |F_int - K u| / |K u| = {rel[0]:.1e} (strain 1e-9), {rel[1]:.1e} (1e-7)")
    assert rel[0] < 1e-6 and rel[1] < 1e-5, rel


# -- near-incompressible tissue: P2 against P1 -------------------------------------------
def indentation_depth(plane: str, n: int, degree: int, nu: float = 0.49, p0: float = 4e3) -> float:
    """The depth under a smooth indenter's pressure p0 (1 - (x/a)²)² on a 40 x 20 mm
    block (the symmetry line x = 0, bottom fixed), Ogden α = 6, static equilibrium, m."""
    W, H, a = 0.04, 0.02, 0.004
    msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.zeros(2), np.array([W, H])], [2 * n, n],
                                 diagonal=dmesh.DiagonalType.right)
    V = compat.vector_space(msh, degree)
    bottom = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 0.0))
    top = np.sort(dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], H)))
    tissue = Ogden(E=E, nu=nu, ogden_alpha=6.0, plane=plane, thickness=B)
    dyn = NonlinearDynamics(V, tissue, bottom, GeneralizedAlpha(0.9, 1e-3),
                            prescribed=[prescribe(V, 0, marker=lambda x: np.isclose(x[0], 0.0))])
    x = ufl.SpatialCoordinate(msh)
    s = x[0] / a
    profile = ufl.conditional(ufl.lt(s, 1.0), (1 - s * s) ** 2, 0.0)
    wgt = kinematics.weight(ufl.TestFunction(V), B, plane)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=dmesh.meshtags(msh, 1, top, np.ones(top.size, dtype=np.int32)),
                     metadata={"quadrature_degree": 8})
    F0 = compat.assemble_vector(fem.form(-p0 * wgt * profile * ufl.TestFunction(V)[1] * ds(1))).array.copy()
    dyn.loads.append(lambda t, f: f[:F0.size].__iadd__(t * F0))
    for t in (0.25, 0.5, 0.75, 1.0):
        dyn.equilibrate(t)
    X = V.tabulate_dof_coordinates()
    k = np.flatnonzero(np.isclose(X[:, 0], 0.0) & np.isclose(X[:, 1], H))[0]
    return -dyn.u.x.array[2 * k + 1]


@pytest.mark.slow
@pytest.mark.parametrize("plane", ["strain"] + (["axisymmetric"] if FULL else []))
def test_no_locking_at_nu_049_with_p2(plane):
    """ν = 0.49: P2 is within 1 % of the converged P2 depth (h = 0.25 mm; 0.5 mm in the
    reduced form) at h = 1 mm (plane strain; 0.5 mm axisymmetric), P1 at the same h locks
    (> 10 % too shallow)."""
    n_ref, n = (80 if FULL else 40), (20 if plane == "strain" else 40)
    ref = indentation_depth(plane, n_ref, 2)
    p2, p1 = indentation_depth(plane, n, 2), indentation_depth(plane, n, 1)
    print(f"{plane}: depth P2 reference (h = {20 / n_ref:.2f} mm) {ref * 1e3:.5f} mm; h = {20 / n:.2f} mm: "
          f"P2 {100 * (p2 / ref - 1):+.2f} %, P1 {100 * (p1 / ref - 1):+.2f} %")
    assert abs(p2 / ref - 1) < 0.01 and p1 / ref - 1 < -0.10, (ref, p2, p1)


@pytest.mark.parametrize("model", ["ogden", "veronda-westmann"])
def test_small_loads_move_as_kelvin_voigt(model):
    """Dynamics at small strains: a hyperelastic block (no Prony) under a small ramped top
    traction moves as Kelvin-Voigt's elastic block (c = 0, the linear integrator
    TissueDynamics, the same generalized-α scheme) to 1e-4; a large load parts them."""
    from needle_dolfinx.dynamics import TissueDynamics
    from needle_dolfinx.physics.loads import Traction
    msh = mesh_of("strain")
    V = compat.vector_space(msh, 1)
    bottom = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 0.0))
    top = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], L_Y))
    scheme = GeneralizedAlpha(0.8, 2e-3)

    def pair(traction):
        out = []
        for dyn in (TissueDynamics(V, KelvinVoigt(E=E, nu=NU, c=0.0, nu_vis=NU, thickness=B), bottom, scheme),
                    NonlinearDynamics(V, tissue_of(model, "strain"), bottom, scheme)):
            tr = Traction(V, top, traction, thickness=B)
            dyn.loads.append(lambda t, f, tr=tr: f[:tr.unit[0].size].__iadd__(min(t / 0.02, 1.0) * tr.nodal(0.0)))
            for _ in range(30):
                dyn.step()
            out.append(dyn.u.x.array.copy())
        return np.linalg.norm(out[1] - out[0]) / np.linalg.norm(out[0])

    small, large = pair((0.01, -0.02)), pair((300.0, -600.0))
    print(f"{model}: |u - u_KV| / |u_KV| = {small:.1e} (strains ~1e-6), {large:.1e} (~3e-2)")
    assert small < 1e-4 and large > 1e-3, (small, large)


@pytest.mark.parametrize("model, setting", [("ogden", "strain"), ("veronda-westmann", "axisymmetric"),
                                            ("ogden", "axisymmetric"),
                                            pytest.param("ogden", "3d", marks=pytest.mark.slow)])
def test_start_force_is_the_residual_at_zero_increment(model, setting):
    """The step's first residual from the committed state (``start_force``: P_n and the
    decay of the Q_i over Δt, no constitutive kernel) is the residual form at Δu = 0, after
    two committed steps of a strained state with two Prony terms."""
    from needle_dolfinx.physics import forms
    msh = mesh_of(setting)
    V = compat.vector_space(msh, 1)
    tissue = tissue_of(model, setting, prony_g=[1.5, 0.8], prony_tau=[0.05, 0.4])
    forms.attach(tissue, V)
    u, v, a, du = (fem.Function(V) for _ in range(4))
    kin = forms.StepKinematics(msh, u, v, a, du, GeneralizedAlpha(0.8, 1e-2), "step")
    rng = np.random.default_rng(11)
    for f, size in ((v, 0.05), (a, 5.0)):
        f.x.array[:] = size * rng.standard_normal(f.x.array.size)
    if setting == "axisymmetric":  # u_r = 0 on the axis
        axis = kinematics.axis_dofs(V)
        a.x.array[axis] = v.x.array[axis] = 0.0
    for _ in range(2):  # two steps, each committed: strains of ~10 %, Q_i of both steps
        du.x.array[:] = 1e-3 * rng.standard_normal(du.x.array.size)
        if setting == "axisymmetric":
            du.x.array[axis] = 0.0
        forms.commit(tissue, kin)
        u.x.array[:] += du.x.array
    du.x.array[:] = 0.0
    w = ufl.TestFunction(V)
    dx = ufl.dx(domain=msh)
    full = compat.assemble_vector(fem.form(forms.internal_force(tissue, kin, w, dx))).array
    start = compat.assemble_vector(fem.form(forms.start_force(tissue, kin, w, dx))).array
    relaxed = compat.assemble_vector(fem.form(ufl.inner(tissue._P, kinematics.grad(w, tissue.plane))
                                              * tissue.weight_of(w) * tissue._space.rule(dx))).array
    rel = np.abs(start - full).max() / np.abs(full).max()
    print(f"{model} {setting}: start force against the residual at Δu = 0: {rel:.1e} "
          f"(P_n alone: {np.abs(relaxed - full).max() / np.abs(full).max():.1e})")
    assert rel < 1e-12, rel
    assert np.abs(relaxed - full).max() > 1e-3 * np.abs(full).max()  # the Q_i's decay matters here


def test_first_residual_after_set_state_is_assembled():
    """After ``set_state`` the stored P_n is not that of the new u (the internal variables
    stay, zero here): the next step's first residual is the residual form's, (1 - α_f) P(u)
    at rest (against the internal force of u assembled in "static" mode, the form's relaxed
    stress), not the committed state's (P_n = 0: |r_0| = 0)."""
    from needle_dolfinx.physics import forms
    msh = mesh_of("strain")
    V = compat.vector_space(msh, 1)
    bottom = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 0.0))
    scheme = GeneralizedAlpha(0.8, 2e-3)
    dyn = NonlinearDynamics(V, tissue_of("ogden", "strain"), bottom, scheme)
    state, zero = fem.Function(V), fem.Function(V)
    x = V.tabulate_dof_coordinates()
    state.x.array[1::2] = -0.05 * x[:, 1] ** 2 / L_Y  # a sheared, compressed column, zero on the bottom
    state.x.array[0::2] = 0.02 * x[:, 0] * x[:, 1] / L_Y
    dyn.set_state(u=state.x.array)
    tissue = tissue_of("ogden", "strain")
    forms.attach(tissue, V)
    kin = forms.StepKinematics(msh, state, zero, zero, zero, scheme, "static")
    r = compat.assemble_vector(fem.form(forms.internal_force(tissue, kin, ufl.TestFunction(V),
                                                             ufl.dx(domain=msh)))).array
    free = np.setdiff1d(np.arange(dyn.n_owned), dyn._constrained)
    expected = (1.0 - scheme.alpha_f) * np.linalg.norm(r[free])
    dyn.step()
    print(f"|r_0| = {dyn.history[0]:.6e} N, expected {expected:.6e} N")
    assert expected > 0 and abs(dyn.history[0] - expected) <= 1e-10 * expected, (dyn.history[0], expected)


# -- the written-out planar stress against the energy's derivative -----------------------
#: Deformation gradients (3 x 3, the plane strain or axisymmetric block structure): sheared,
#: compressed, and equal in-plane stretches (q = 0) or nearly (q/m² ~ 1e-12, below the
#: series' switch, and ~1e-7, above it)
PLANAR_F = {"sheared": [[1.15, 0.35], [-0.1, 0.8]], "compressed": [[0.7, 0.02], [0.05, 0.9]],
            "q = 0": [[1.2, 0.0], [0.0, 1.2]], "q ~ 1e-12": [[1.2, 1e-6], [0.0, 1.2]],
            "q ~ 1e-7": [[1.2, 4e-4], [0.0, 1.2]]}
#: 3D: sheared, uniaxial (two roots within the regularization's ε of each other), near rest
SPATIAL_F = {"sheared": [[1.15, 0.35, 0.05], [-0.1, 0.8, 0.2], [0.12, -0.05, 1.3]],
             "uniaxial": [[0.9, 0.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 1.3]],
             "near rest": [[1.0 + 1e-6, 2e-7, 0.0], [0.0, 1.0, -1e-7], [3e-7, 0.0, 1.0 - 2e-6]]}


@pytest.mark.parametrize("setting", ["strain", "axisymmetric", "3d"])
@pytest.mark.parametrize("model", ["ogden", "ogden-negative"])
def test_ogden_stress_is_the_energy_derivative(model, setting):
    """The written-out Ogden stress (S_iso and S_vol by hand on the principal pair, or in
    3D on the cubic's roots) gives P = F S = ∂Ψ/∂F, Ψ of (H1)-(H2) differentiated by UFL, and
    its energy density Ψ, at each F of PLANAR_F (both sides of the series' switch) or
    SPATIAL_F, to rounding on the scale of P and Ψ or of μ, whichever is larger (near rest
    both sum terms of μ's size)."""
    msh = mesh_of("3d" if setting == "3d" else "strain")
    V = compat.vector_space(msh, 1)
    tissue = tissue_of(model, setting)
    field = fem.Function(V)
    Fc = fem.Constant(msh, np.eye(3))
    S_vol, S_iso, psi = tissue._stresses_and_energy(Fc, field)
    Fv = ufl.variable(ufl.as_tensor(Fc))
    ref = ufl.diff(tissue.energy_density(Fv, field), Fv)
    comps = [(Fc * (S_vol + S_iso))[i, j] for i in range(3) for j in range(3)]
    comps += [ref[i, j] for i in range(3) for j in range(3)] + [psi, tissue.energy_density(Fc, field)]
    expr = fem.Expression(ufl.as_vector(comps), np.full((1, msh.topology.dim), 0.25))
    a, b, h = (0, 1, 2) if setting == "strain" else (0, 2, 1)
    mu = lame_pair(E, NU)[1]
    worst = {}
    for name, F2 in (SPATIAL_F if setting == "3d" else PLANAR_F).items():
        F = np.zeros((3, 3))
        if setting == "3d":
            F[:] = F2
        else:
            F[np.ix_([a, b], [a, b])] = F2
            F[h, h] = 1.0 if setting == "strain" else 1.1
        Fc.value[:] = F
        val = expr.eval(np.array([0], dtype=np.int32)).ravel()
        P, P_ref = val[:9], val[9:18]
        err_P = np.abs(P - P_ref).max() / max(np.abs(P_ref).max(), mu)
        err_psi = abs(val[18] - val[19]) / max(abs(val[19]), mu)
        worst[name] = (err_P, err_psi)
    print(f"{model} {setting}: |P - ∂Ψ/∂F|, |ψ - Ψ| on their scales: "
          + ", ".join(f"{k} {e[0]:.1e} {e[1]:.1e}" for k, e in worst.items()))
    for name, (err_P, err_psi) in worst.items():
        assert err_P < 1e-13 and err_psi < 1e-13, (name, err_P, err_psi)

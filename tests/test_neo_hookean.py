"""Compressible neo-Hookean tissue with Kelvin-Voigt viscosity.

- Small loads: the nonlinear dynamics of the neo-Hookean form equals the linear
  Kelvin-Voigt dynamics (the other integrator, TissueDynamics) to 1e-4 relative; a large
  load makes them differ, so the comparison can fail.
- Uniaxial stretch with free sides: the homogeneous large-stretch state (λ_y = 1.5 and
  0.7) matches the plane-strain analytic response, lateral stretch and nominal stress,
  solved here by an independent scalar root finder, to 1e-6.
- Newton: the residual norms of a large-load static solve and of a dynamic step fall
  quadratically; the observed order log(r_{k+1}/r_k)/log(r_k/r_{k-1}) is >= 1.8.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.dynamics import NonlinearDynamics, prescribe
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import H, W, lame_pair, top_traction_vector

E, NU, C, NU_VIS, B = 20e3, 0.35, 2e3, 0.3, 0.01


@pytest.fixture(scope="module")
def block():
    return build_tissue_mesh(BlockGeometry(h=0.01), comm=MPI.COMM_SELF)


def run_pair(block, traction, steps=30):
    """u after `steps` steps under a ramped top traction: (linear KV, neo-Hookean)."""
    V = compat.vector_space(block.mesh, 1)
    bottom = block.facet_tags.find(TAGS["bottom"])
    scheme = GeneralizedAlpha(0.9, 2e-3)
    F0 = top_traction_vector(V, block.facet_tags, traction, B)
    out = []
    for dyn in (TissueDynamics(V, KelvinVoigt(E=E, nu=NU, c=C, nu_vis=NU_VIS, thickness=B), bottom, scheme),
                NonlinearDynamics(V, NeoHookean(E=E, nu=NU, c=C, nu_vis=NU_VIS, thickness=B), bottom, scheme)):
        dyn.loads.append(lambda t, f: f.__iadd__(min(t / 0.02, 1.0) * F0))
        for _ in range(steps):
            dyn.step()
        out.append(dyn.u.x.array.copy())
    return out


def test_small_loads_equal_linear(block):
    u_lin, u_nh = run_pair(block, (0.01, -0.02))  # Pa: strains ~1e-6
    rel = np.linalg.norm(u_nh - u_lin) / np.linalg.norm(u_lin)
    print(f"small load: |u_NH - u_KV|/|u_KV| = {rel:.2e}")
    assert rel < 1e-4, rel
    # the comparison can fail: at strains ~1e-2 the two differ by more than 1e-4
    u_lin, u_nh = run_pair(block, (100.0, -200.0))
    rel_big = np.linalg.norm(u_nh - u_lin) / np.linalg.norm(u_lin)
    print(f"large load: |u_NH - u_KV|/|u_KV| = {rel_big:.2e}")
    assert rel_big > 1e-3, rel_big


def analytic_uniaxial(stretch: float) -> tuple[float, float]:
    """(λ_x, P_yy) of plane-strain uniaxial stretch with σ_xx = 0, from ψ (N1) directly."""
    lam, mu = lame_pair(E, NU)

    def P(lx, ly):  # P = μ(F - F^-T) + λ ln J F^-T, diagonal F = diag(lx, ly)
        lnJ = np.log(lx * ly)
        return mu * (lx - 1 / lx) + lam * lnJ / lx, mu * (ly - 1 / ly) + lam * lnJ / ly

    lx = scipy.optimize.brentq(lambda x: P(x, stretch)[0], 0.2, 5.0, xtol=1e-16)
    return lx, P(lx, stretch)[1]


@pytest.mark.parametrize("stretch", [1.5, 0.7])
def test_uniaxial_large_stretch_with_free_sides(block, stretch):
    V = compat.vector_space(block.mesh, 1)
    ft = block.facet_tags
    bcs = [prescribe(V, 1, facets=ft.find(TAGS["bottom"])),
           prescribe(V, 0, marker=lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0)),
           prescribe(V, 1, facets=ft.find(TAGS["top"]), value=lambda t: t * (stretch - 1.0) * H)]
    tissue = NeoHookean(E=E, nu=NU, c=C, nu_vis=NU_VIS, thickness=B)
    dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), GeneralizedAlpha(0.9, 1e-3),
                            prescribed=bcs)
    for t in np.linspace(0.1, 1.0, 10):  # load steps t: the top at (t (λ - 1) H)
        dyn.equilibrate(t)
    lx, P = analytic_uniaxial(stretch)
    X = V.tabulate_dof_coordinates()[:, :2]
    right = np.isclose(X[:, 0], W)
    ux = dyn.u.x.array.reshape(-1, 2)[right, 0]
    err_lateral = np.abs(ux - (lx - 1.0) * W).max() / abs((lx - 1.0) * W)
    force = dyn.reaction_on(bcs[2].dofs)
    err_force = abs(force - P * W * B) / abs(P * W * B)
    print(f"stretch {stretch}: lateral {err_lateral:.2e}, force {err_force:.2e} "
          f"(λ_x = {lx:.6f}, P_yy = {P:.6g} Pa)")
    assert err_lateral < 1e-6 and err_force < 1e-6, (err_lateral, err_force)


def observed_orders(r: list[float], floor: float) -> list[float]:
    """log(r_{k+1}/r_k)/log(r_k/r_{k-1}) over the iterates above the rounding floor."""
    r = [x for x in r if x > floor]
    return [np.log(r[k + 1] / r[k]) / np.log(r[k] / r[k - 1]) for k in range(1, len(r) - 1)]


def test_newton_converges_quadratically(block):
    V = compat.vector_space(block.mesh, 1)
    ft = block.facet_tags
    tissue = NeoHookean(E=E, nu=NU, c=C, nu_vis=NU_VIS, thickness=B)
    scheme = GeneralizedAlpha(0.9, 5e-3)
    dyn = NonlinearDynamics(V, tissue, ft.find(TAGS["bottom"]), scheme)
    dyn.newton.rtol = 1e-14
    F0 = top_traction_vector(V, ft, (500.0, -1500.0), B)  # strains ~0.1
    dyn.loads.append(lambda t, f: f.__iadd__(t * F0))
    dyn.equilibrate(0.5)  # half the load, then the other half: one load step
    dyn.equilibrate(1.0)
    static = list(dyn.history)
    F0 = F0.copy()
    dyn.loads[0] = lambda t, f: f.__iadd__(-F0)  # reverse the load: a large dynamic step
    dyn.step()
    dynamic = list(dyn.history)
    for name, hist in (("static", static), ("dynamic", dynamic)):
        orders = observed_orders(hist, floor=1e-9 * hist[0])
        print(f"{name}: residuals {['%.1e' % x for x in hist]}, orders {['%.2f' % p for p in orders]}")
        assert len(orders) >= 1 and orders[-1] >= 1.8, (name, hist, orders)


@pytest.mark.parametrize("setting", ["strain", "axisymmetric", "3d"])
def test_written_out_stresses_are_the_textbook_ones(setting):
    """P of (N1) written out (μ F + (λ ln J - μ) cof F / J) equals ∂ψ/∂F by UFL's
    differentiation of ψ, and P_v = σ_v cof F equals J σ_v F⁻ᵀ with UFL's inverse (N2), to
    rounding at a sheared, stretched F and a random velocity gradient."""
    import ufl
    from dolfinx import fem, mesh as dmesh
    from needle_dolfinx.physics import kinematics
    if setting == "3d":
        msh = dmesh.create_unit_cube(MPI.COMM_SELF, 1, 1, 1)
        F = np.array([[1.15, 0.35, 0.05], [-0.1, 0.8, 0.2], [0.12, -0.05, 1.3]])
    else:
        msh = dmesh.create_unit_square(MPI.COMM_SELF, 1, 1)
        F = np.array([[1.15, 0.35], [-0.1, 0.8]])
        if setting == "axisymmetric":  # (r, θ, z): the hoop stretch 1.1
            F = np.array([[1.15, 0.0, 0.35], [0.0, 1.1, 0.0], [-0.1, 0.0, 0.8]])
    V = compat.vector_space(msh, 1)
    v = fem.Function(V)
    v.x.array[:] = np.random.default_rng(3).standard_normal(v.x.array.size)
    tissue = NeoHookean(E=E, nu=NU, c=C, nu_vis=NU_VIS, thickness=B,
                        plane="strain" if setting == "3d" else setting)
    Fc = fem.Constant(msh, F)
    Fv = ufl.variable(ufl.as_tensor(Fc))
    lam_v, mu_v = lame_pair(C, NU_VIS)
    Finv = ufl.inv(Fc)
    d = ufl.sym(kinematics.grad(v, tissue.plane) * Finv)
    sig = lam_v * ufl.tr(d) * ufl.Identity(F.shape[0]) + 2.0 * mu_v * d
    pairs = [(tissue.piola(Fc, v), ufl.diff(tissue.energy_density(Fv, v), Fv)),
             (tissue.viscous_piola(Fc, v, v), ufl.det(Fc) * sig * Finv.T)]
    comps = [T[i, j] for A, B_ in pairs for T in (A, B_) for i in range(F.shape[0]) for j in range(F.shape[0])]
    cell = np.array([0], dtype=np.int32)
    val = fem.Expression(ufl.as_vector(comps), np.full((1, msh.topology.dim), 0.25)).eval(cell).reshape(4, -1)
    err = [np.abs(val[2 * k] - val[2 * k + 1]).max() / np.abs(val[2 * k + 1]).max() for k in range(2)]
    print(f"{setting}: P against ∂ψ/∂F {err[0]:.1e}, P_v against J σ_v F⁻ᵀ {err[1]:.1e}")
    assert max(err) < 1e-13, err

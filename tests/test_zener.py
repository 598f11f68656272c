"""Standard linear solid (Zener): stress relaxation and creep against their
analytic curves, through the full FE dynamics (NonlinearDynamics on its one-factorization
linear path).

Both runs are on an unstructured gmsh block in plane strain with free sides (bottom on
rollers, one corner pinned), so the state is uniaxial stress. Both arms share ν, so the
relaxation tensor is a scalar multiple of C_∞ and the 1D curves hold for the block:

- step strain ε_0 (top held at δ = ε_0 H from t = 0): the top force relaxes as
  F(t) = E'_∞ ε_0 (1 + (E_1/E_∞) e^{-t/τ}) W b, E' = E/(1 - ν²);
- step stress σ_0 (top traction from t = 0): the strain creeps as
  ε(t) = σ_0 (1 - ν²)/E_∞ [1 - (E_1/E_0) e^{-t/τ_c}], τ_c = τ E_0/E_∞, E_0 = E_∞ + E_1.

The references are written out here from the SLS equations, not taken from the code.
Kelvin-Voigt cannot relax (its force stays E' ε_0 W b): the relaxation test checks the
force actually decays by the factor (E_∞ + E_1)/E_∞ predicted.
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.dynamics import NonlinearDynamics, prescribe
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.zener import Zener

from conftest import H, W, top_traction_vector

E_INF, E_1, NU, TAU, B = 10e3, 30e3, 0.3, 0.2, 0.01


@pytest.fixture(scope="module")
def block():
    return build_tissue_mesh(BlockGeometry(h=0.02), comm=MPI.COMM_SELF)


def uniaxial_bcs(V, ft, top_value=None):
    """Bottom on rollers, the corner (0, 0) pinned in x, optionally the top's u_y held."""
    bcs = [prescribe(V, 1, facets=ft.find(TAGS["bottom"])),
           prescribe(V, 0, marker=lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0))]
    if top_value is not None:
        bcs.append(prescribe(V, 1, facets=ft.find(TAGS["top"]), value=top_value))
    return bcs


def uniaxial_field(V, eps_y: float) -> np.ndarray:
    """Homogeneous plane-strain uniaxial-stress field: ε_x = -ν/(1-ν) ε_y."""
    X = V.tabulate_dof_coordinates()[:, :2]
    u = np.zeros((len(X), 2))
    u[:, 0] = -NU / (1.0 - NU) * eps_y * X[:, 0]
    u[:, 1] = eps_y * X[:, 1]
    return u.ravel()


@pytest.mark.parametrize("rho_inf", [0.0, 0.9])
def test_stress_relaxation_under_step_strain(block, rho_inf):
    V = compat.vector_space(block.mesh, 1)
    eps0 = 1e-3
    tissue = Zener(E=E_INF, nu=NU, E1=E_1, tau=TAU, rho=1000.0, thickness=B)
    scheme = GeneralizedAlpha(rho_inf, TAU / 20)
    bcs = uniaxial_bcs(V, block.facet_tags, top_value=eps0 * H)
    dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), scheme, prescribed=bcs)
    dyn.set_state(u=uniaxial_field(V, eps0))  # the step: strained at t = 0+, ε_v = 0
    top = bcs[2].dofs

    def force(t):  # uniaxial plane-strain relaxation, from the SLS equations
        return E_INF / (1 - NU ** 2) * eps0 * (1 + E_1 / E_INF * np.exp(-t / TAU)) * W * B

    af = scheme.alpha_f
    rel = []
    for _ in range(100):  # 5 τ
        t0 = dyn.t
        dyn.step()
        expected = (1 - af) * force(dyn.t) + af * force(t0)  # the α-level balance
        rel.append(abs(dyn.reaction_on(top) - expected) / expected)
    assert max(rel) < 1e-3, max(rel)
    # it relaxed: from E_0 ε_0 towards E_∞ ε_0 (Kelvin-Voigt would stay at E ε_0)
    assert dyn.reaction_on(top) < 1.03 * force(np.inf) < 0.3 * force(0.0)
    assert dyn.factorizations == 1
    print(f"relaxation rho_inf={rho_inf}: max rel error {max(rel):.2e}")


@pytest.mark.parametrize("rho_inf", [0.0, 0.9])
def test_creep_under_step_stress(block, rho_inf):
    V = compat.vector_space(block.mesh, 1)
    sigma0 = 200.0
    E0 = E_INF + E_1
    tau_c = TAU * E0 / E_INF
    tissue = Zener(E=E_INF, nu=NU, E1=E_1, tau=TAU, rho=0.0, thickness=B)  # quasi-static
    scheme = GeneralizedAlpha(rho_inf, tau_c / 100)
    dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), scheme,
                            prescribed=uniaxial_bcs(V, block.facet_tags))
    F0 = top_traction_vector(V, block.facet_tags, (0.0, sigma0), B)
    dyn.loads.append(lambda t, f: f.__iadd__(F0))
    # the step: at t = 0+ the instantaneous response (modulus E_0), ε_v = 0
    dyn.set_state(u=uniaxial_field(V, sigma0 * (1 - NU ** 2) / E0))
    X = V.tabulate_dof_coordinates()[:, 1]
    top = np.isclose(X, H)

    def strain(t):  # SLS creep, uniaxial plane strain
        return sigma0 * (1 - NU ** 2) / E_INF * (1 - E_1 / E0 * np.exp(-t / tau_c))

    rel = []
    for _ in range(400):  # 4 τ_c
        dyn.step()
        eps = dyn.u.x.array.reshape(-1, 2)[top, 1].mean() / H
        rel.append(abs(eps - strain(dyn.t)) / strain(dyn.t))
    assert max(rel) < 1e-3, max(rel)
    assert dyn.factorizations == 1
    print(f"creep rho_inf={rho_inf}: max rel error {max(rel):.2e}")

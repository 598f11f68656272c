"""Kelvin-Voigt creep of the FE block under a constant top traction.

With ν_vis = ν the viscous form is the elastic one scaled by c/E, so C = (c/E) K. When
inertia is negligible the semi-discrete equations are K((c/E) u̇ + u) = F, whose solution
from rest under a load switched on at t = 0 is, node by node,

    u(t) = u∞ (1 - exp(-t E / c)),   K u∞ = F,

with u∞ the static solution. The test runs :class:`TissueDynamics` with a tiny density
(inertia time scales ~1e-4 of c/E), the load applied at t = 0 with a consistent initial
acceleration, and compares all nodal displacements with the formula at t = c/E and 3c/E
(issue bar: relative error ≤ 1e-3).

Choices: ρ∞ = 1 (trapezoidal) and Δt = τ/100 with τ = c/E, which puts the O(Δt²) error
near 1e-5. ρ∞ < 1 is *not* usable here: with the load switched on at t = 0 the consistent
initial acceleration a₀ = M⁻¹F is huge on the stiff, over-damped modes (it scales as 1/ρ),
and generalized-α with α_m ≠ α_f weights a₀ and a₁ differently in the displacement update,
so an O(Δt² a₀) error enters u (measured on this mesh: 26 % at t = τ with ρ = 1000 kg/m³
and ρ∞ = 0.5, 2.5e5 with ρ = 1e-3). With ρ∞ = 1 the weights match and the error is 5e-6.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import solve_linear, top_traction_vector

TRACTION = (0.0, -200.0)  # Pa, top edge: a compressive load of 0.16 N over 80 mm x 10 mm


def static_solution(V, tissue, facet_tags, bottom):
    """u∞ from K u = F by plain DOLFINx assembly and LU (independent of TissueDynamics)."""
    msh = V.mesh
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    t = fem.Constant(msh, np.array(TRACTION, dtype=compat.ScalarType))
    bc = fem.dirichletbc(np.zeros(2, dtype=compat.ScalarType),
                         fem.locate_dofs_topological(V, 1, bottom), V)
    uh = fem.Function(V)
    solve_linear(tissue.stiffness(u, w, ufl.dx(domain=msh)),
                 tissue.thickness * ufl.inner(t, w) * ds(TAGS["top"]), [bc], uh)
    return uh.x.array.copy()


def run_creep(tm, tissue, rho_inf=1.0, steps_per_tau=100, t_checks=(1.0, 3.0)):
    """Creep run from rest under TRACTION switched on at t = 0.

    Returns:
        ({t/τ: (max-norm relative nodal error, u_h, u_exact)}, u∞, V, bottom facets).
    """
    V = compat.vector_space(tm.mesh)
    bottom = tm.facet_tags.find(TAGS["bottom"])
    tau = tissue.c / tissue.E
    dt = tau / steps_per_tau
    u_inf = static_solution(V, tissue, tm.facet_tags, bottom)

    # The load hook adds the assembled traction vector, switched on at t = 0.
    fa = top_traction_vector(V, tm.facet_tags, TRACTION, tissue.thickness)

    def hook(t, f):
        f += fa  # constant for every t ≥ 0, including the t = 0 of initialize_acceleration

    dyn = TissueDynamics(V, tissue, bottom, GeneralizedAlpha(rho_inf, dt))
    dyn.loads.append(hook)
    dyn.initialize_acceleration(0.0)
    out = {}
    targets = {round(tc * steps_per_tau): tc for tc in t_checks}
    for n in range(1, max(targets) + 1):
        dyn.step()
        if n in targets:
            exact = u_inf * (1.0 - np.exp(-dyn.t / tau))
            err = np.abs(dyn.u.x.array - exact).max() / np.abs(exact).max()
            out[targets[n]] = (err, dyn.u.x.array.copy(), exact)
    return out, u_inf, V, bottom


@pytest.fixture(scope="module")
def block():
    """The gmsh block at h = 5 mm (about 300 nodes)."""
    return build_tissue_mesh(BlockGeometry(h=0.005), comm=MPI.COMM_SELF)


@pytest.mark.parametrize("rho", [1e-3, 1000.0], ids=["rho=1e-3", "rho=1000"])
@pytest.mark.parametrize("c", [20e3, 5e3], ids=["tau=1s", "tau=0.25s"])
def test_creep_follows_exponential(block, c, rho):
    """u(t) = u∞(1 - e^{-tE/c}) to ≤ 1e-3 relative (max over nodes) at t = c/E and 3c/E.

    ρ = 1000 kg/m³ (the tissue's) is included: the lowest elastic period, ~0.1 s, is
    far below τ and over-damped, so inertia is negligible at this level there too.
    """
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=c, nu_vis=0.35, rho=rho)
    out, u_inf, V, bottom = run_creep(block, tissue)
    for tc, (err, _, _) in sorted(out.items()):
        print(f"creep c={c:g} rho={rho:g}: relative nodal error at t = {tc:g} c/E: {err:.2e}")
        assert err <= 1e-3
    # u∞ is also the static state TissueDynamics.equilibrate finds.
    dyn = TissueDynamics(V, tissue, bottom, GeneralizedAlpha(1.0, 1.0))
    fa = top_traction_vector(V, block.facet_tags, TRACTION, tissue.thickness)

    def hook(t, f):
        f += fa

    dyn.loads.append(hook)
    dyn.equilibrate()
    assert np.abs(dyn.u.x.array - u_inf).max() <= 1e-10 * np.abs(u_inf).max()


@pytest.mark.slow
def test_creep_check_can_fail(block):
    """With ν_vis ≠ ν, C is not proportional to K and the nodal shape drifts in time."""
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=20e3, nu_vis=0.0, rho=1e-3)
    out, *_ = run_creep(block, tissue, t_checks=(1.0,))
    assert out[1.0][0] > 1e-2

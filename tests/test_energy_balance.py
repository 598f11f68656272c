"""Energy balance of a damped, forced FE run (issue 2).

The block (bottom fixed) is loaded by a top traction ramped linearly over t_r, then held;
:class:`TissueDynamics` integrates it with ρ∞ = 1. The balance

    W_ext(t) = K(t) + U(t) + D(t),   K = ½ vᵀMv,  U = ½ uᵀKu,  D = ∫₀ᵗ u̇ᵀC u̇ dt,
    W_ext = ∫₀ᵗ F(t)·u̇ dt,

must hold within 1e-3 relative for the terms recomputed independently (the quadrature of
the powers in time is the error there). The library's ``energy`` dict satisfies the discrete
identity of the trapezoidal rule exactly (Δu = Δt (v_n + v_{n+1})/2), which is checked to
1e-10 of the work, separately; the independent check recomputes every term:
K and U from u, v with separately assembled forms (a stress law written out in conftest,
not the library's), and the power of the traction and of the viscous stress assembled as
scalar forms each step and integrated in time by the trapezoidal rule.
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

from conftest import FULL, assemble, lame_pair, stress, top_traction_vector

TRACTION = np.array([150.0, -500.0])  # Pa, oblique, so both directions work

#: (c Pa·s, ramp s, end time s, Δt s): the paper's strongly damped tissue, and a lightly
#: damped one (τ = c/E = 25 ms, ζ ≈ 0.7 on the lowest mode) in which inertia matters.
CASES = {
    "paper": (20e3, 0.5, 1.0, 2e-3),
    "dynamic": (500.0, 0.05, 0.4, 5e-4),
}


def ramp(t: float, t_r: float) -> float:
    return min(t / t_r, 1.0)


class IndependentEnergies:
    """Kinetic, strain energy and the powers of the loads and of viscosity, as UFL forms."""

    def __init__(self, tm, tissue: KelvinVoigt, u: fem.Function, v: fem.Function):
        msh = tm.mesh
        b, rho = tissue.thickness, tissue.rho
        lam, mu = lame_pair(tissue.E, tissue.nu, tissue.plane)
        lam_v, mu_v = lame_pair(tissue.c, tissue.nu_vis, tissue.plane)
        eps = lambda w: ufl.sym(ufl.grad(w))  # noqa: E731
        dx = ufl.dx(domain=msh)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=tm.facet_tags)
        self.traction = fem.Constant(msh, np.zeros(2, dtype=compat.ScalarType))
        self.kinetic = fem.form(0.5 * rho * b * ufl.inner(v, v) * dx)
        self.strain = fem.form(0.5 * b * ufl.inner(stress(u, lam, mu), eps(u)) * dx)
        self.p_visc = fem.form(b * ufl.inner(stress(v, lam_v, mu_v), eps(v)) * dx)
        self.p_ext = fem.form(b * ufl.inner(self.traction, v) * ds(TAGS["top"]))

    def powers(self, load_factor: float) -> tuple[float, float]:
        """(external power, dissipation rate) for the current u, v, W."""
        self.traction.value[:] = load_factor * TRACTION
        return assemble(self.p_ext), assemble(self.p_visc)


@pytest.fixture(scope="module")
def block():
    return build_tissue_mesh(BlockGeometry(h=0.005), comm=MPI.COMM_SELF)


@pytest.mark.parametrize("case", sorted(CASES))
def test_energy_balance(block, case):
    """W = K + U + D: to 1e-10 in the library's sums, within 1e-3 recomputed independently."""
    c, t_r, t_end, dt = CASES[case]
    if FULL:
        dt /= 2.0
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=c, nu_vis=0.35, rho=1000.0)
    V = compat.vector_space(block.mesh)
    dyn = TissueDynamics(V, tissue, block.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(1.0, dt))
    fa = top_traction_vector(V, block.facet_tags, TRACTION, tissue.thickness)

    def hook(t, f):
        f += ramp(t, t_r) * fa

    dyn.loads.append(hook)
    ind = IndependentEnergies(block, tissue, dyn.u, dyn.v)

    work = diss = 0.0
    p_old = ind.powers(0.0)
    worst_lib = worst_ind = k_max = late = 0.0
    while dyn.t < t_end - 0.5 * dt:
        dyn.step()
        p_new = ind.powers(ramp(dyn.t, t_r))
        work += 0.5 * dt * (p_old[0] + p_new[0])
        diss += 0.5 * dt * (p_old[1] + p_new[1])
        p_old = p_new
        kin, strain = assemble(ind.kinetic), assemble(ind.strain)
        e = dyn.energy
        # K and U are state functions: the library's must match to rounding.
        assert abs(e["kinetic"] - kin) <= 1e-10 * (kin + strain)
        assert abs(e["strain"] - strain) <= 1e-10 * (kin + strain)
        # Absolute imbalances; scaled by the final work below (W grows from 0, so a
        # pointwise ratio would only measure the first steps' round-off).
        worst_ind = max(worst_ind, abs(work - (kin + strain + diss)))
        worst_lib = max(worst_lib, abs(e["external_work"] - (e["kinetic"] + e["strain"] + e["dissipated"])))
        if dyn.t >= t_r:
            late = max(late, abs(work - (kin + strain + diss)) / work)
        k_max = max(k_max, kin)

    e = dyn.energy
    worst_ind /= work
    worst_lib /= work
    k_max /= work
    print(f"{case}: W={work:.4e} K={kin:.3e} U={strain:.4e} D={diss:.4e} J; "
          f"balance error independent {worst_ind:.2e} (after the ramp, pointwise {late:.2e}), "
          f"library {worst_lib:.2e}; "
          f"library vs independent: W {abs(e['external_work'] - work) / work:.2e}, "
          f"D {abs(e['dissipated'] - diss) / diss:.2e}; max K / final W {k_max:.2e}")
    assert diss > 0.1 * work, "the run must dissipate"
    assert worst_ind <= 1e-3
    assert late <= 1e-3
    assert worst_lib <= 1e-10  # the discrete identity, round-off only
    assert abs(e["external_work"] - work) <= 1e-3 * work
    assert abs(e["dissipated"] - diss) <= 1e-3 * work
    if case == "dynamic":
        assert k_max > 1e-2, "inertia must take part in the balance"

"""Bottom reaction of the fixed support.

Static: with a uniform traction t on the top edge, global equilibrium of the block says
the support force on the tissue is R = -t · W · b (b the thickness), whatever the mesh.
The reaction of :meth:`TissueDynamics.equilibrate` (residual of the constrained rows)
must equal it to 1e-10 relative, and equal minus the sum of the assembled load vector.

Dynamic: rigid translations are in the kernels of K and C, so summing the equations of
motion over all nodes leaves R(t) = ∫ ρ b a dx - F(t), both at the generalized-α level;
the test checks the step's reaction against that independent momentum balance.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import W, assemble, top_traction_vector
from test_reaction_time import assembled_matrices, fixed_rows_sum

TRACTION = np.array([120.0, -450.0])  # Pa on the top edge (shear and compression)


@pytest.mark.parametrize("plane", ["strain", "stress"])
@pytest.mark.parametrize("degree", [1, 2])
def test_static_reaction_balances_load(distorted_mesh, degree, plane):
    """R = -t W b to 1e-10 relative, both components, P1 and P2, on distorted meshes."""
    tm = distorted_mesh
    V = compat.vector_space(tm.mesh, degree)
    tissue = KelvinVoigt(E=20e3, nu=0.35, plane=plane)
    dyn = TissueDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(1.0, 1e-3))
    fa = top_traction_vector(V, tm.facet_tags, TRACTION, tissue.thickness)

    def hook(t, f):
        f += fa

    dyn.loads.append(hook)
    dyn.equilibrate()

    analytic = TRACTION * W * tissue.thickness  # N: traction x top length x thickness
    n = dyn.n_owned
    assembled = fa[:n].reshape(-1, 2).sum(axis=0)
    scale = np.linalg.norm(analytic)
    err_analytic = np.abs(dyn.reaction + analytic).max() / scale
    err_assembled = np.abs(dyn.reaction + assembled).max() / scale
    print(f"P{degree} plane {plane}: reaction {dyn.reaction} N, load {analytic} N, "
          f"rel. error {err_analytic:.2e} (vs assembled {err_assembled:.2e})")
    assert np.abs(assembled - analytic).max() <= 1e-12 * scale  # the load itself is exact
    assert err_analytic <= 1e-10
    assert err_assembled <= 1e-10
    # Not trivially zero-vs-zero: the block did deform.
    assert np.abs(dyn.u.x.array).max() > 1e-4


@pytest.mark.slow
def test_dynamic_reaction_is_momentum_balance(coarse_block):
    """During a ramped-load run with ρ∞ = 0.8 (α_m ≠ α_f), the support's force at the α
    level (the fixed rows of the assembled matrices) is R = ∫ρ b a_α dx - F(t_α)."""
    tm = coarse_block
    V = compat.vector_space(tm.mesh)
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=200.0, rho=1000.0)  # light damping: inertia shows
    scheme = GeneralizedAlpha(0.8, 1e-3)
    dyn = TissueDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), scheme)
    fa = top_traction_vector(V, tm.facet_tags, TRACTION, tissue.thickness)
    t_r = 0.05

    def hook(t, f):
        f += min(t / t_r, 1.0) * fa

    dyn.loads.append(hook)
    a_old = dyn.a.x.array.copy()
    a_alpha = dyn.a.copy()
    total_inertia = tissue.rho * tissue.thickness * a_alpha  # a UFL expression of a_α
    forms = [total_inertia[k] * ufl.dx(domain=tm.mesh) for k in range(2)]
    worst, peak_inertia = 0.0, 0.0
    mats = assembled_matrices(dyn)
    for _ in range(150):
        t_alpha = scheme.t_alpha(dyn.t)
        u0, v0 = dyn.u.x.array.copy(), dyn.v.x.array.copy()
        dyn.step()
        a_alpha.x.array[:] = scheme.mid(dyn.a.x.array, a_old, scheme.alpha_m)
        a_old[:] = dyn.a.x.array
        inertia = np.array([assemble(f) for f in forms])
        load = min(t_alpha / t_r, 1.0) * TRACTION * W * tissue.thickness
        af = scheme.alpha_f  # the support's force at the α level (the dynamics reports t_{n+1})
        reaction = fixed_rows_sum(dyn, mats, scheme.mid(dyn.u.x.array, u0, af),
                                  scheme.mid(dyn.v.x.array, v0, af), a_alpha.x.array, dyn.f, dyn.f_con)
        worst = max(worst, np.abs(reaction - (inertia - load)).max())
        peak_inertia = max(peak_inertia, np.abs(inertia).max())
    scale = np.linalg.norm(TRACTION * W * tissue.thickness)
    print(f"dynamic reaction vs momentum balance: max error {worst / scale:.2e} of the load; "
          f"peak inertia force {peak_inertia / scale:.2f} of the load")
    assert peak_inertia > 0.05 * scale, "inertia must matter for this check to bite"
    assert worst <= 1e-10 * scale

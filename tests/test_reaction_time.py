"""The bottom force is the one at the time it is stamped with.

``TissueDynamics.reaction`` after the step to t_{n+1} must be the fixed rows of
M a + C v + K u - f evaluated with the state at t_{n+1}, summed per direction, against a
direct evaluation with the full matrices assembled here from the tissue's forms (not the
dynamics' carried products), on a ramped top traction with ρ∞ = 0.5 (α_f = 1/3: the
α-level residual lags t_{n+1} by Δt/3).
"""
from __future__ import annotations

import numpy as np
import pytest

from dolfinx import fem

from conftest import top_traction_vector
from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.tissue import KelvinVoigt

TRACTION = np.array([300.0, -800.0])  # Pa on the top edge


def assembled_matrices(dyn):
    """M, C, K of the dynamics' forms, assembled here without boundary conditions."""
    return {k: compat.assemble_matrix(fem.form(dyn.forms[k])) for k in "MCK"}


def fixed_rows_sum(dyn, mats, u, v, a, f, f_con) -> np.ndarray:
    """Σ over the fixed dofs, per direction, of M a + C v + K u - f - f_con (owned rows)."""
    n = dyn.n_owned
    out = np.zeros(dyn.bs)
    res = np.zeros(n)
    for key, x in (("M", a), ("C", v), ("K", u)):
        X = mats[key].createVecRight()
        X.array[:] = x[:n]
        Y = mats[key].createVecLeft()
        mats[key].mult(X, Y)
        res += Y.array
    res -= f[:n] + f_con[:n]
    own = dyn.fixed_blocks[dyn.fixed_blocks < n // dyn.bs]
    for d in range(dyn.bs):
        out[d] = res[dyn.bs * own + d].sum()
    return out


@pytest.mark.parametrize("rho_inf", [0.5, 0.9])
def test_reaction_is_the_state_at_t_n_plus_1(coarse_block, rho_inf):
    tm = coarse_block
    V = compat.vector_space(tm.mesh)
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=200.0, nu_vis=0.3, rho=1000.0)  # C ≠ κ K: both products
    scheme = GeneralizedAlpha(rho_inf, 1e-3)
    dyn = TissueDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), scheme)
    fa = top_traction_vector(V, tm.facet_tags, TRACTION, tissue.thickness)
    t_r = 0.05
    dyn.loads.append(lambda t, f: f.__iadd__(min(t / t_r, 1.0) * fa))
    mats = assembled_matrices(dyn)
    worst = lag = 0.0
    scale = np.linalg.norm(TRACTION) * 0.08 * tissue.thickness
    for _ in range(80):  # the ramp and beyond
        u0, v0, a0 = (x.x.array.copy() for x in (dyn.u, dyn.v, dyn.a))
        dyn.step()
        u, v, a = (x.x.array for x in (dyn.u, dyn.v, dyn.a))
        direct = fixed_rows_sum(dyn, mats, u, v, a, dyn.f, dyn.f_con)
        worst = max(worst, np.abs(dyn.reaction - direct).max() / np.abs(direct).max())
        # the α-level residual, to show that the test tells the two apart
        mid = lambda new, old, al: (1 - al) * new + al * old  # noqa: E731
        af, am = scheme.alpha_f, scheme.alpha_m
        alpha = fixed_rows_sum(dyn, mats, mid(u, u0, af), mid(v, v0, af), mid(a, a0, am), dyn.f, dyn.f_con)
        lag = max(lag, np.abs(alpha - direct).max() / scale)
    print(f"ρ∞ = {rho_inf}: reaction vs direct t_(n+1) evaluation {worst:.1e}; α-level one off by "
          f"{lag:.1e} of the load")
    assert worst <= 1e-12
    assert lag > 1e-4  # the α-level residual is measurably another force


def test_reaction_in_the_simulation_is_t_n_plus_1():
    """The same in the simulation (friction, shaft constraint, the fused update of the
    serial direct solver), on a few steps of the fast scene."""
    from needle_dolfinx import scene as sc
    from needle_dolfinx.simulation import Simulation
    sim = Simulation.from_scene(sc.load("fast.toml", ["time.t_end=0.6", "output.interval=0"]))
    mats = assembled_matrices(sim.dyn)
    worst, seen = 0.0, 0
    for _ in range(sim.n_steps):
        if not sim.step():
            continue
        d = sim.dyn
        direct = fixed_rows_sum(d, mats, d.u.x.array, d.v.x.array, d.a.x.array, d.f, d.f_con)
        if np.abs(direct).max() > 0:
            worst = max(worst, np.abs(d.reaction - direct).max() / np.abs(direct).max())
            seen += 1
    assert seen > 50
    assert worst <= 1e-12, worst


@pytest.mark.parametrize("rho_inf", [0.5, 0.9])
def test_newton_integrator_reaction_is_the_state_at_t_n_plus_1(coarse_block, rho_inf):
    """NonlinearDynamics (here on a bilinear tissue, so that the direct evaluation is the
    assembled M a + C v + K u - f) reports the bottom reaction at t_{n+1} too."""
    import ufl
    from needle_dolfinx.dynamics import NonlinearDynamics
    tm = coarse_block
    V = compat.vector_space(tm.mesh)
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=200.0, nu_vis=0.3, rho=1000.0)
    scheme = GeneralizedAlpha(rho_inf, 1e-3)
    dyn = NonlinearDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), scheme)
    fa = top_traction_vector(V, tm.facet_tags, TRACTION, tissue.thickness)
    t_r = 0.05
    dyn.loads.append(lambda t, f: f.__iadd__(min(t / t_r, 1.0) * fa))
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.dx(domain=tm.mesh)
    mats = {k: compat.assemble_matrix(fem.form(form(p, w, dx)))
            for k, form in (("M", tissue.mass), ("C", tissue.damping), ("K", tissue.stiffness))}
    worst = 0.0
    for _ in range(60):
        dyn.step()
        u, v, a = (x.x.array for x in (dyn.u, dyn.v, dyn.a))
        direct = fixed_rows_sum(dyn, mats, u, v, a, dyn.f, dyn.f_con)
        worst = max(worst, np.abs(dyn.reaction - direct).max() / np.abs(direct).max())
    assert worst <= 1e-10, worst

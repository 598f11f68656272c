"""Generalized-α (Chung & Hulbert 1993) on a single mode, and energy conservation in FE.

The single-mode problem ü + 2ζω u̇ + ω² u = f(t) is stepped with the library's own
formulas (``matrix_coefficients``, ``known_parts``, ``update``, ``t_alpha``), exactly as
:meth:`TissueDynamics.step` combines them, and compared with the closed-form oscillator
solution. The bars:

- second order: observed order ≥ 1.95 in Δt for ρ∞ ∈ {0, 0.5, 1};
- spectral radius of the amplification matrix → ρ∞ as Δt → ∞, within 1e-6;
- ρ∞ = 1, c = 0: total energy conserved to 1e-8 relative over 1000 steps, on the single
  mode and on a small FE run of :class:`TissueDynamics`.
"""
from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
import ufl

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import assemble, lame_pair, top_traction_vector

OMEGA = 2.0 * np.pi  # rad/s: period 1 s
T_END = 2.0  # two periods


# -- the single mode ------------------------------------------------------------------------
def step_mode(scheme: GeneralizedAlpha, omega: float, zeta: float, state, t: float, force=None):
    """One generalized-α step of ü + 2ζω u̇ + ω² u = f(t), unit mass.

    The same sequence as ``TissueDynamics.step``: loads at t_{n+1-α_f}, increment from
    the effective stiffness, Newmark updates.
    """
    u, v, a = state
    m, c, k = 1.0, 2.0 * zeta * omega, omega * omega
    cm, cc, ck = scheme.matrix_coefficients
    f = force(scheme.t_alpha(t)) if force is not None else 0.0
    x_m, x_c = scheme.known_parts(v, a)
    du = (f - m * x_m - c * x_c - k * u) / (cm * m + cc * c + ck * k)
    v1, a1 = scheme.update(du, v, a)
    return np.array([u + du, v1, a1])


def exact_free(t, omega, zeta, u0=1.0, v0=0.0):
    """Closed-form free vibration of the under-damped oscillator (ζ < 1): (u, v)."""
    wd = omega * np.sqrt(1.0 - zeta * zeta)
    s = zeta * omega
    B = (v0 + s * u0) / wd
    e = np.exp(-s * t)
    u = e * (u0 * np.cos(wd * t) + B * np.sin(wd * t))
    v = e * ((-s * u0 + wd * B) * np.cos(wd * t) + (-s * B - wd * u0) * np.sin(wd * t))
    return u, v


def forced_problem(omega, zeta, Om=1.7 * np.pi, F0=3.0):
    """f = F0 sin(Ω t), u(0) = u̇(0) = 0: the exact (u, v) as a function of t.

    Particular solution X sin(Ωt) + Y cos(Ωt) plus the free response that cancels its
    initial values.
    """
    den = (omega ** 2 - Om ** 2) ** 2 + (2 * zeta * omega * Om) ** 2
    X = F0 * (omega ** 2 - Om ** 2) / den
    Y = -F0 * 2 * zeta * omega * Om / den

    def exact(t):
        uf, vf = exact_free(t, omega, zeta, u0=-Y, v0=-X * Om)
        return (X * np.sin(Om * t) + Y * np.cos(Om * t) + uf,
                X * Om * np.cos(Om * t) - Y * Om * np.sin(Om * t) + vf)

    return (lambda t: F0 * np.sin(Om * t)), exact


def max_error(rho_inf, n_steps, zeta, forced):
    """Max over the steps of |u - u*| + |v - v*|/ω on [0, T_END]."""
    scheme = GeneralizedAlpha(rho_inf, T_END / n_steps)
    if forced:
        force, exact = forced_problem(OMEGA, zeta)
        state = np.array([0.0, 0.0, force(0.0)])  # a0 = f(0) - c v0 - k u0
    else:
        force, exact = None, (lambda t: exact_free(t, OMEGA, zeta))
        state = np.array([1.0, 0.0, -OMEGA ** 2])  # consistent a0 = -ω² u0
    err, t = 0.0, 0.0
    for _ in range(n_steps):
        state = step_mode(scheme, OMEGA, zeta, state, t, force)
        t += scheme.dt
        ue, ve = exact(t)
        err = max(err, abs(state[0] - ue) + abs(state[1] - ve) / OMEGA)
    return err


@pytest.mark.parametrize("forced", [False, True], ids=["free", "forced"])
@pytest.mark.parametrize("zeta", [0.0, 0.05])
@pytest.mark.parametrize("rho_inf", [0.0, 0.5, 1.0])
def test_second_order(rho_inf, zeta, forced):
    """Error order in Δt ≥ 1.95 between Δt = T/200 ... T/1600 (ωΔt = 0.063 ... 0.008)."""
    steps = [200, 400, 800, 1600]
    errs = np.array([max_error(rho_inf, n, zeta, forced) for n in steps])
    orders = np.log2(errs[:-1] / errs[1:])
    print(f"rho_inf={rho_inf} zeta={zeta} forced={forced}: errors {errs}, orders {orders}")
    assert orders.min() >= 1.95
    assert errs[-1] < 1e-3  # and the errors themselves are small, not just shrinking


def test_order_check_can_fail():
    """Loads evaluated at t_{n+1} instead of t_{n+1-α_f} (ρ∞ = 1) drop the order to 1."""

    class LateLoads(GeneralizedAlpha):
        def t_alpha(self, t_n):
            return t_n + self.dt

    def err(n):
        scheme = LateLoads(1.0, T_END / n)
        force, exact = forced_problem(OMEGA, 0.05)
        state, t, e = np.array([0.0, 0.0, 0.0]), 0.0, 0.0
        for _ in range(n):
            state = step_mode(scheme, OMEGA, 0.05, state, t, force)
            t += scheme.dt
            e = max(e, abs(state[0] - exact(t)[0]))
        return e

    assert np.log2(err(200) / err(400)) < 1.5


# -- amplification matrix -------------------------------------------------------------------
def test_amplification_matrix_matches_stepping():
    """amplification_matrix(ω, ζ) applied to a state equals one step of the mode."""
    for rho_inf in (0.0, 0.3, 1.0):
        scheme = GeneralizedAlpha(rho_inf, 0.01)
        A = scheme.amplification_matrix(OMEGA, 0.1)
        state = np.array([0.3, -1.2, 2.5])
        np.testing.assert_allclose(A @ state, step_mode(scheme, OMEGA, 0.1, state, 0.0),
                                   rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("rho_inf", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_spectral_radius_at_infinite_step(rho_inf):
    """ρ(A) → ρ∞ as ωΔt → ∞, within 1e-6.

    The optimal parameters make the three roots coincide at -ρ∞ in the limit, so A is
    nearly defective there: its eigenvalues move like (ωΔt)^(-2/3) (measured: ρ∞ + 8e-5
    at ωΔt = 1e6 for ρ∞ = 0.5) and, in double precision, carry a rounding error of
    ε^(1/3) ≈ 6e-6. The matrix is therefore built by the library's formulas in 50-digit
    mpmath arithmetic at ωΔt = 1e12, where the limit is reached to ~1e-8.
    """
    mp.mp.dps = 50
    try:
        scheme = GeneralizedAlpha(mp.mpf(rho_inf), mp.mpf(1))
        A = scheme.amplification_matrix(mp.mpf(10) ** 12)
        eig = mp.eig(mp.matrix(A.tolist()), left=False, right=False)
        radius = float(max(abs(e) for e in eig))
        A6 = scheme.amplification_matrix(mp.mpf(10) ** 6)
        radius6 = float(max(abs(e) for e in mp.eig(mp.matrix(A6.tolist()), left=False, right=False)))
    finally:
        mp.mp.dps = 15
    print(f"rho_inf={rho_inf}: spectral radius {radius!r} at wdt=1e12, {radius6!r} at 1e6")
    assert abs(radius - rho_inf) <= 1e-6
    # The double-precision matrix is the same one (to rounding) at a moderate ωΔt.
    Af = GeneralizedAlpha(rho_inf, 1.0).amplification_matrix(1e3)
    Am = np.array(GeneralizedAlpha(mp.mpf(rho_inf), mp.mpf(1)).amplification_matrix(mp.mpf(1000)),
                  dtype=float)
    np.testing.assert_allclose(Af, Am, rtol=1e-12, atol=1e-12 * np.abs(Am).max())
    if rho_inf == 1.0:
        # Not defective (|λ| = 1, distinct roots): plain double precision suffices.
        r = np.abs(np.linalg.eigvals(GeneralizedAlpha(1.0, 1.0).amplification_matrix(1e6))).max()
        assert abs(r - 1.0) <= 1e-6


def test_radius_below_one_is_dissipative():
    """For ρ∞ < 1 high modes are damped, ρ∞ = 1 keeps every mode (|λ| = 1 at all ωΔt)."""
    for wdt in (0.1, 1.0, 10.0, 100.0):
        r1 = np.abs(np.linalg.eigvals(GeneralizedAlpha(1.0, 1.0).amplification_matrix(wdt))).max()
        r5 = np.abs(np.linalg.eigvals(GeneralizedAlpha(0.5, 1.0).amplification_matrix(wdt))).max()
        assert abs(r1 - 1.0) < 1e-6
        assert r5 < 1.0


# -- energy conservation --------------------------------------------------------------------
def test_single_mode_energy_conserved():
    """ρ∞ = 1, ζ = 0: ½u̇² + ½ω²u² constant to 1e-8 relative over 1000 steps (ωΔt = 0.3)."""
    scheme = GeneralizedAlpha(1.0, 0.3 / OMEGA)
    state = np.array([1.0, 0.4, -OMEGA ** 2])
    energy = lambda s: 0.5 * s[1] ** 2 + 0.5 * OMEGA ** 2 * s[0] ** 2  # noqa: E731
    e0, drift, t = energy(state), 0.0, 0.0
    for _ in range(1000):
        state = step_mode(scheme, OMEGA, 0.0, state, t)
        t += scheme.dt
        drift = max(drift, abs(energy(state) - e0) / e0)
    print(f"single mode energy drift over 1000 steps: {drift:.2e}")
    assert drift <= 1e-8
    # ρ∞ = 0.9 would lose energy visibly: the check is not vacuous.
    scheme, state = GeneralizedAlpha(0.9, 0.3 / OMEGA), np.array([1.0, 0.4, -OMEGA ** 2])
    for _ in range(1000):
        state = step_mode(scheme, OMEGA, 0.0, state, 0.0)
    assert abs(energy(state) - e0) / e0 > 1e-3


class Undamped(KelvinVoigt):
    """Kelvin-Voigt with c = 0.

    ``KelvinVoigt(c=0)`` gives a damping form that UFL simplifies to an empty form, which
    DOLFINx cannot assemble; a zero-valued ``fem.Constant`` keeps the form bilinear.
    """

    def damping(self, v, w, dx):
        zero = fem.Constant(v.ufl_function_space().mesh, compat.ScalarType(0.0))
        return zero * ufl.inner(ufl.grad(v), ufl.grad(w)) * dx


def test_fe_energy_conserved(coarse_block):
    """TissueDynamics, ρ∞ = 1, c = 0: release from a static deflection, 1000 steps.

    The total energy ½vᵀMv + ½uᵀKu, recomputed from u and v with separately assembled
    forms, stays at the initial strain energy to 1e-8 relative.
    """
    tm = coarse_block
    msh = tm.mesh
    V = compat.vector_space(msh)
    tissue = Undamped(E=20e3, nu=0.35, c=0.0, rho=1000.0)
    dt = 2e-3  # ~50 steps per lowest period (~0.1 s); ρ∞ = 1 conserves at any ωΔt anyway
    dyn = TissueDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(1.0, dt))
    fa = top_traction_vector(V, tm.facet_tags, (300.0, -500.0), tissue.thickness)

    def hook(t, f):
        f += fa

    dyn.loads.append(hook)
    dyn.equilibrate()
    dyn.loads.clear()  # the load is removed at t = 0: free vibration from the deflection
    dyn.initialize_acceleration()

    u, v = dyn.u, dyn.v
    lam, mu = lame_pair(20e3, 0.35)
    eps = lambda w: ufl.sym(ufl.grad(w))  # noqa: E731
    b = tissue.thickness
    strain_form = fem.form(0.5 * b * (lam * ufl.tr(eps(u)) ** 2 + 2 * mu * ufl.inner(eps(u), eps(u)))
                           * ufl.dx)
    kinetic_form = fem.form(0.5 * b * 1000.0 * ufl.inner(v, v) * ufl.dx)
    total = lambda: assemble(strain_form) + assemble(kinetic_form)  # noqa: E731

    e0 = total()
    assert e0 > 0.0
    drift, kmax = 0.0, 0.0
    for _ in range(1000):
        dyn.step()
        e = total()
        drift = max(drift, abs(e - e0) / e0)
        kmax = max(kmax, assemble(kinetic_form) / e0)
    lib = dyn.energy["kinetic"] + dyn.energy["strain"]
    print(f"FE energy drift over 1000 steps: {drift:.2e} (max kinetic share {kmax:.2f}); "
          f"library total vs independent {abs(lib - e) / e0:.2e}")
    assert kmax > 0.3, "the block must actually vibrate"
    assert drift <= 1e-8
    assert abs(lib - e) <= 1e-10 * e0
    assert abs(dyn.energy["dissipated"]) <= 1e-12 * e0  # c = 0: nothing dissipated

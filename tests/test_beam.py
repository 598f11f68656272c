"""The needle beam against closed forms: cantilevers, the elastica, a Winkler foundation,
3D bending about two axes and torsion, the first natural frequency and the energy.

Every reference is written out here from the textbook (Timoshenko & Gere; Bisshopp &
Drucker 1945 by shooting on θ'' = (P/EI) cos θ; Hetényi 1946), never taken from the code
under test. The axes are oblique and the loads unequal, so that a swapped sign, axis or
stiffness shows.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from conftest import FULL

from needle_dolfinx.beam.banded import Band
from needle_dolfinx.beam.beam2d import Beam2D
from needle_dolfinx.beam.beam3d import Beam3D
from needle_dolfinx.beam.loads import DistributedLoad, PointLoad
from needle_dolfinx.beam.needle_beam import BeamDidNotConverge, NeedleBeam
from needle_dolfinx.beam.rotations import expm
from needle_dolfinx.beam.section import BeamSection, tube
from needle_dolfinx.beam.winkler import CutPath, WinklerBed
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha

#: a 0.5 mm nitinol tube (0.2 mm bore), 100 mm long
SECTION = tube(75e9, 0.5e-3, 0.2e-3, density=6450.0)
L = 0.1
AXIS_2D = np.array([np.cos(-1.1), np.sin(-1.1)])  # 63° below +x
AXIS_3D = np.array([1.0, 2.0, -2.0]) / 3.0


def beam2d(n=10, corotational=True, section=SECTION, axis=AXIS_2D, length=L):
    return Beam2D(length, n, section, origin=(0.013, 0.021), axis=axis, corotational=corotational)


def lateral(nb, s, normal):
    """The offset of stations s from the straight needle along ``normal``."""
    b = nb.beam
    return (b.position(nb.state.q, s) - b.X[0] - np.outer(s, b.axis)) @ normal


# -- statics, small deflections -------------------------------------------------------------
@pytest.mark.parametrize("corotational", [True, False])
def test_cantilever_tip_load(corotational):
    """δ = PL³/3EI and θ = PL²/2EI within 1e-6, on an oblique needle."""
    b = beam2d(corotational=corotational)
    nb = NeedleBeam(b)
    P = 5e-6  # δ/L = 7e-5: the corotational element's own nonlinearity is ~1e-9
    nb.solve_static([PointLoad(L, P * b.normal)])
    EI = SECTION.EI
    assert nb.tip_deflection(b.normal) == pytest.approx(P * L ** 3 / (3 * EI), rel=1e-6)
    assert nb.tip_angle(b.normal) == pytest.approx(P * L ** 2 / (2 * EI), rel=1e-6)


@pytest.mark.parametrize("corotational", [True, False])
def test_point_load_between_nodes_and_the_centerline_there(corotational):
    """A load at a station inside an element (its consistent nodal loads) and the
    centerline read between nodes: y(s) = P s²(3a - s)/6EI for s <= a, P a²(3s - a)/6EI
    beyond, and the slope y'(s) = P s(2a - s)/2EI, P a²/2EI, within 1e-6 outside the loaded
    element (the cubic there is exact) and 1e-2 inside it (its shear jumps at a)."""
    b = beam2d(n=7, corotational=corotational)
    nb = NeedleBeam(b)
    P, a, EI = 1e-5, 0.037, SECTION.EI  # a in element 2 ([0.0286, 0.0429]), at ξ = 0.59
    nb.solve_static([PointLoad(a, P * b.normal)])
    scale, slope_scale = P * a ** 2 * (3 * L - a) / (6 * EI), P * a ** 2 / (2 * EI)
    for s, tol in ((np.array([0.0, 0.0111, 0.0222, 0.05, 0.0777, L]), 1e-6), (np.array([0.03, a, 0.042]), 1e-2)):
        y = np.where(s <= a, P * s ** 2 * (3 * a - s), P * a ** 2 * (3 * s - a)) / (6 * EI)
        slope = np.where(s <= a, P * s * (2 * a - s), P * a ** 2) / (2 * EI)
        assert np.abs(lateral(nb, s, b.normal) - y).max() <= tol * scale
        t = b.direction(nb.state.q, s)
        assert np.abs(np.arctan2(t @ b.normal, t @ b.axis) - slope).max() <= tol * slope_scale


def test_distributed_load():
    """δ = qL⁴/8EI under a uniform load."""
    b = beam2d(n=8)
    nb = NeedleBeam(b)
    q = 1e-4  # N/m: δ/L = 5.6e-5
    nb.solve_static([DistributedLoad(q * b.normal)])
    assert nb.tip_deflection(b.normal) == pytest.approx(q * L ** 4 / (8 * SECTION.EI), rel=1e-6)


# -- large deflection --------------------------------------------------------------------------
def elastica(alpha: float) -> tuple[float, float, float]:
    """A cantilever of unit length under a tip load P normal to its base axis, α = PL²/EI:
    (x_tip, y_tip, θ_tip) by shooting on EI θ'' = P cos θ, θ(0) = 0, θ'(1) = 0 (the load
    pointing to -y)."""
    def shoot(k0):
        return solve_ivp(lambda s, y: [y[1], alpha * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])],
                         (0.0, 1.0), [0.0, k0, 0.0, 0.0], rtol=1e-12, atol=1e-14)
    k0 = brentq(lambda k: shoot(k).y[1, -1], -1.5 * alpha, 0.0, xtol=1e-14)
    y = shoot(k0).y[:, -1]
    return y[2], y[3], y[0]


@pytest.mark.parametrize("alpha", [2.0, 3.0])
def test_elastica_bisshopp_drucker(alpha):
    """Tip position within 1e-3 L of the elastica at tip rotations of 45° and 56°."""
    x_ref, y_ref, th_ref = elastica(alpha)
    assert 40.0 < -np.degrees(th_ref) < 60.0
    b = beam2d(n=20)
    nb = NeedleBeam(b)
    P = alpha * SECTION.EI / L ** 2
    for frac in np.linspace(0.2, 1.0, 5):  # the load in steps
        nb.solve_static([PointLoad(L, -frac * P * b.normal)])
    rel = nb.tip_position() - b.X[0]
    assert abs(rel @ b.axis - L * x_ref) <= 1e-3 * L
    assert abs(rel @ b.normal - L * y_ref) <= 1e-3 * L
    assert nb.tip_angle(b.normal) == pytest.approx(th_ref, abs=2e-3)


# -- Winkler foundation ----------------------------------------------------------------------------
def test_winkler_foundation_hetenyi():
    """A needle on an elastic foundation k with a tip load P: Hetényi's semi-infinite beam,
    w(x) = (2Pβ/k) e^{-βx} cos βx and w'(0) = 2Pβ²/k (x from the loaded end,
    β = (k/4EI)^¼), within 1 % of w(0); βL = 10, so the clamped base adds e^{-10}."""
    EI = SECTION.EI
    k = 4 * EI * (10.0 / L) ** 4  # β L = 10
    beta = (k / (4 * EI)) ** 0.25
    assert beta * L == pytest.approx(10.0)
    b = beam2d(n=40)
    nb = NeedleBeam(b)
    bed = WinklerBed(CutPath.straight(b.X[0], b.axis, L), k)
    P = 0.01
    nb.solve_static([bed, PointLoad(L, P * b.normal)])
    s = np.linspace(0.0, L, 81)
    x = L - s
    w_ref = 2 * P * beta / k * np.exp(-beta * x) * np.cos(beta * x)
    w0 = 2 * P * beta / k
    assert np.abs(lateral(nb, s, b.normal) - w_ref).max() <= 1e-2 * w0
    assert nb.tip_angle(b.normal) == pytest.approx(2 * P * beta ** 2 / k, rel=1e-2)
    assert np.linalg.norm(bed.force + P * b.normal) <= 1e-2 * P  # the bed carries the load


# -- 3D -------------------------------------------------------------------------------------------------
def test_3d_cantilever_bent_about_two_axes():
    """A section with EI_z ≠ EI_y under unequal loads along e_2 and e_3: δ_2 = F_2 L³/3EI_z,
    δ_3 = F_3 L³/3EI_y within 1e-6 (a swap of the axes or the stiffnesses gives 2.5x)."""
    sec = BeamSection(EA=SECTION.EA, EI_z=SECTION.EI, EI_y=2.5 * SECTION.EI, GJ=0.8 * SECTION.EI)
    b = Beam3D(L, 8, sec, origin=(0.01, -0.02, 0.03), axis=AXIS_3D)
    nb = NeedleBeam(b)
    F2, F3 = 3e-6, 1e-5
    nb.solve_static([PointLoad(L, F2 * b.normal + F3 * b.binormal)])
    assert nb.tip_deflection(b.normal) == pytest.approx(F2 * L ** 3 / (3 * sec.EI_z), rel=1e-6)
    assert nb.tip_deflection(b.binormal) == pytest.approx(F3 * L ** 3 / (3 * sec.EI_y), rel=1e-6)
    assert nb.tip_angle(b.normal) == pytest.approx(F2 * L ** 2 / (2 * sec.EI_z), rel=1e-6)
    assert nb.tip_angle(b.binormal) == pytest.approx(F3 * L ** 2 / (2 * sec.EI_y), rel=1e-6)


def test_3d_point_load_between_nodes():
    """Unequal loads along e_2 and e_3 at a station inside an element of a section with
    EI_z ≠ EI_y: the tip deflects by F a²(3L - a)/6EI about each axis within 1e-6."""
    sec = BeamSection(EA=SECTION.EA, EI_z=SECTION.EI, EI_y=2.5 * SECTION.EI, GJ=0.8 * SECTION.EI)
    b = Beam3D(L, 7, sec, origin=(0.01, -0.02, 0.03), axis=AXIS_3D)
    nb = NeedleBeam(b)
    F2, F3, a = 2e-5, -3e-5, 0.037
    nb.solve_static([PointLoad(a, F2 * b.normal + F3 * b.binormal)])
    shape = a ** 2 * (3 * L - a) / 6
    assert nb.tip_deflection(b.normal) == pytest.approx(F2 * shape / sec.EI_z, rel=1e-6)
    assert nb.tip_deflection(b.binormal) == pytest.approx(F3 * shape / sec.EI_y, rel=1e-6)


def test_3d_torsion():
    """A tip torque T about the axis twists the tip by TL/GJ and bends nothing."""
    sec = BeamSection(EA=SECTION.EA, EI_z=SECTION.EI, EI_y=2.5 * SECTION.EI, GJ=0.8 * SECTION.EI)
    b = Beam3D(L, 6, sec, origin=(0.01, -0.02, 0.03), axis=AXIS_3D)
    nb = NeedleBeam(b)
    T = 1e-3

    def torque(beam, q, t, K=None):
        f = np.zeros(beam.ndof)
        f[-3:] = T * beam.axis
        return f
    nb.solve_static([torque])
    R_tip = expm(nb.state.q[-3:]) @ b.R0
    assert np.arctan2(R_tip[:, 1] @ b.binormal, R_tip[:, 1] @ b.normal) == pytest.approx(T * L / sec.GJ, rel=1e-6)
    assert np.linalg.norm(nb.tip_position() - b.X[-1]) <= 1e-12 * L


def test_3d_large_deflection_in_an_oblique_plane_is_the_planar_elastica():
    """A round needle loaded at the tip along b = 0.6 e_2 + 0.8 e_3 (a plane through the axis
    that is neither section axis) bends in that plane as the 2D elastica, with no twist and
    nothing out of the plane."""
    alpha = 2.0
    x_ref, y_ref, th_ref = elastica(alpha)
    b = Beam3D(L, 20, SECTION, origin=(0.01, -0.02, 0.03), axis=AXIS_3D)
    nb = NeedleBeam(b)
    d = 0.6 * b.normal + 0.8 * b.binormal
    out = np.cross(b.axis, d)
    P = alpha * SECTION.EI / L ** 2
    for frac in np.linspace(0.2, 1.0, 5):
        nb.solve_static([PointLoad(L, -frac * P * d)])
    rel = nb.tip_position() - b.X[0]
    assert abs(rel @ b.axis - L * x_ref) <= 1e-3 * L
    assert abs(rel @ d - L * y_ref) <= 1e-3 * L
    # the corotational frames' own out-of-plane share falls as h⁴: 2.4e-8, 1.5e-9, 9.4e-11 L
    # at 10, 20, 40 elements
    assert abs(rel @ out) <= 1e-8 * L
    psi = nb.state.q[-3:]
    assert abs(psi @ d) <= 1e-7 and abs(psi @ b.axis) <= 1e-7  # a rotation about `out` only
    assert np.linalg.norm(psi) == pytest.approx(-th_ref, abs=2e-3)


# -- dynamics ---------------------------------------------------------------------------------------------
def free_vibration(b, steps, rho_inf=1.0, mass="consistent", per_period=200):
    """Release a tip-loaded cantilever: (time, tip deflection, total energy, period T_1)."""
    sec = b.section
    omega = 1.8751040687 ** 2 * np.sqrt(sec.EI_z / (sec.rho_A * b.length ** 4))
    T1 = 2 * np.pi / omega
    nb = NeedleBeam(b, GeneralizedAlpha(rho_inf, T1 / per_period), mass=mass)
    nb.solve_static([PointLoad(b.length, 1e-4 * b.normal)])
    nb.initialize()
    y, E = [nb.tip_deflection(b.normal)], [nb.strain_energy() + nb.kinetic_energy()]
    for _ in range(steps):
        nb.step()
        y.append(nb.tip_deflection(b.normal))
        E.append(nb.strain_energy() + nb.kinetic_energy())
    return nb.scheme.dt * np.arange(steps + 1), np.array(y), np.array(E), T1


@pytest.mark.slow
@pytest.mark.parametrize("mass", ["consistent", "lumped"])
def test_first_natural_frequency(mass):
    """The period of the free vibration (upward zero crossings over 10 periods) against
    2π / (1.875² √(EI/ρAL⁴)) within 0.3 % (the bar is 1 %; measured -0.04 % consistent,
    +0.13 % lumped, and 1.4 % less mass in one entry of the element's matrix moves it 0.7 %)."""
    t, y, _, T1 = free_vibration(beam2d(n=20), 2000, mass=mass)
    i = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    tc = t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])
    assert len(tc) >= 9
    assert (tc[-1] - tc[0]) / (len(tc) - 1) == pytest.approx(T1, rel=3e-3)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_energy_conserved_by_the_trapezoidal_rule(dim):
    """ρ∞ = 1: kinetic + strain energy constant to 1e-6 over 1000 steps; ρ∞ = 0.8 dissipates
    1e-3 of it over 300 steps. (3D: 300 steps in the reduced form, 5 s of its 17 s under a
    load of 12 on 2 cores; 1000 under NEEDLE_FULL.)"""
    b = beam2d(n=10) if dim == 2 else Beam3D(L, 6, SECTION, axis=AXIS_3D)
    _, _, E, _ = free_vibration(b, 1000 if dim == 2 or FULL else 300, per_period=100)
    assert np.abs(E - E[0]).max() <= 1e-6 * E[0]
    _, _, E, _ = free_vibration(b, 300, rho_inf=0.8, per_period=100)
    assert E[-1] < (1.0 - 1e-3) * E[0]


def test_snapshot_and_restore_retry_a_step_exactly():
    """Steps after a restore repeat bit for bit; a failed Newton leaves the state."""
    b = beam2d(n=10)
    nb = NeedleBeam(b, GeneralizedAlpha(0.9, 1e-4))
    load = PointLoad(0.07, lambda t: np.array([1e-3 * np.sin(300 * t), 2e-4]))
    nb.initialize([load])
    for k in range(3):
        nb.set_base(b.X[0] + 1e-4 * k * b.axis, 1e-3 * k)
        nb.step([load])
    snap = nb.snapshot()
    runs = []
    for retry in (False, True):  # on from the snapshot, then again from its restore
        if retry:
            nb.restore(snap)
        for k in range(3, 6):
            nb.set_base(b.X[0] + 1e-4 * k * b.axis, 1e-3 * k)
            nb.step([load])
        runs.append(np.concatenate([nb.state.q, nb.state.v, nb.state.a, [nb.state.t]]))
    assert np.array_equal(runs[0], runs[1])
    before = nb.snapshot()[0]
    nb.max_iterations = 1
    with pytest.raises(BeamDidNotConverge):
        nb.step([PointLoad(L, [10.0, 10.0])])
    assert np.array_equal(nb.state.q, before.q) and nb.state.t == before.t


def test_compiled_step_is_the_numpy_step():
    """The undamped step's residual and matrix in one compiled pass give the numpy path's
    states to round-off over 20 steps under a moving base and a moving load."""
    states = []
    for fused in (True, False):
        b = beam2d(n=9)
        nb = NeedleBeam(b, GeneralizedAlpha(0.8, 2e-4))
        nb._fused = fused
        load = PointLoad(0.061, lambda t: np.array([3e-3 * np.sin(900 * t), -1e-3]))
        nb.initialize([load])
        for k in range(20):
            nb.set_base(b.X[0] + 2e-4 * k * b.axis, 2e-3 * k)
            nb.step([load])
        states.append(np.concatenate([nb.state.q, nb.state.v * 2e-4]))
    assert np.abs(states[0] - states[1]).max() <= 1e-12 * np.abs(states[1]).max()


def test_stage_drives_the_base_and_feels_the_load():
    """A rigid motion of the base (a translation and a 40° turn) carries the unloaded needle
    rigidly; with a tip load the stage's force is minus the load and its moment about the
    base is the load's."""
    b = beam2d(n=10)
    nb = NeedleBeam(b)
    shift, turn = np.array([0.004, -0.03]), np.radians(40.0)
    nb.set_base(b.X[0] + shift, turn)
    nb.solve_static()
    c, s = np.cos(turn), np.sin(turn)
    Rm = np.array([[c, -s], [s, c]])
    expected = b.X[0] + shift + (b.X - b.X[0]) @ Rm.T
    assert np.abs(b.node_positions(nb.state.q) - expected).max() <= 1e-12 * L
    F = np.array([2e-3, -1e-3])
    nb.solve_static([PointLoad(L, F)])
    stage = nb.base_force()
    arm = nb.tip_position() - (b.X[0] + shift)
    assert np.allclose(stage[:2], -F, rtol=0, atol=1e-9 * np.linalg.norm(F))
    assert stage[2] == pytest.approx(-(arm[0] * F[1] - arm[1] * F[0]), rel=1e-8)


# -- the pieces -----------------------------------------------------------------------------------------
def test_tangent_is_the_derivative_of_the_internal_force():
    """K_T against central differences of f_int at a large, random state (2D: the compiled
    loop and its numpy twin; 3D: the force against the energy's gradient)."""
    rng = np.random.default_rng(7)
    b = Beam2D(L, 5, BeamSection(EA=50.0, EI_z=2e-4), axis=AXIS_2D)
    q = rng.normal(size=b.ndof) * 1e-3
    q[2::3] = rng.normal(size=b.n_nodes) * 0.4
    f, K = b.internal_force(q, tangent=True)
    f_np, K_np = b.internal_force_numpy(q, tangent=True)
    assert np.allclose(f, f_np, rtol=0, atol=1e-13 * np.abs(f).max())
    assert np.allclose(K, K_np, rtol=0, atol=1e-13 * np.abs(K).max())
    h = 1e-7
    fd = np.stack([(b.internal_force(q + h * e)[0] - b.internal_force(q - h * e)[0]) / (2 * h)
                   for e in np.eye(b.ndof)], axis=1)
    assert np.abs(b.band.dense(K) - fd).max() <= 1e-6 * np.abs(fd).max()
    b3 = Beam3D(L, 3, BeamSection(EA=50.0, EI_z=2e-4, EI_y=3e-4, GJ=1e-4), axis=AXIS_3D)
    q3 = rng.normal(size=b3.ndof) * 1e-3
    q3[3::6] = q3[4::6] = q3[5::6] = 0.0
    q3.reshape(-1, 6)[:, 3:] = rng.normal(size=(b3.n_nodes, 3)) * 0.3
    grad = np.array([(b3.strain_energy(q3 + h * e) - b3.strain_energy(q3 - h * e)) / (2 * h)
                     for e in np.eye(b3.ndof)])
    f3 = b3.internal_force(q3)[0]
    assert np.abs(f3 - grad).max() <= 1e-6 * np.abs(grad).max()


def test_band_solve_of_the_free_dofs():
    """The banded LU of the free block (the base's rows and columns dropped) against a dense solve."""
    rng = np.random.default_rng(3)
    band = Band(5, 3)
    Ke = rng.normal(size=(4, 6, 6))
    Ke = Ke @ np.swapaxes(Ke, 1, 2) + 6 * np.eye(6)
    ab = band.assemble(Ke)
    A = band.dense(ab)
    rhs = rng.normal(size=12)
    x = band.solve(band.factor(ab, 3), rhs)
    assert np.allclose(A[3:, 3:] @ x, rhs, rtol=0, atol=1e-12)
    assert np.allclose(band.matvec(ab, np.arange(15.0)), A @ np.arange(15.0))

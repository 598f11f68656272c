"""The Coulomb stick-slip solve (a box-constrained QP) against an independent solver.

min ½ fᵀ W f + w0ᵀ f, |f_k| <= c_k is solved by the active-set loop of
:func:`needle_dolfinx.lcm.stick_slip.solve_stick_slip`; here scipy's bounded least squares
(BVLS) on the equivalent problem ‖Lᵀ f + L⁻¹ w0‖² (W = L Lᵀ) gives the reference, and the
optimality conditions are checked directly: v = w0 + W f, v_k = 0 where |f_k| < c_k, and
f_k = -c_k sgn v_k where v_k ≠ 0.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from needle_dolfinx.lcm import stick_slip
from needle_dolfinx.lcm.stick_slip import solve_stick_slip
from needle_dolfinx.physics.friction import KarnoppLaw, SignLaw, TanhLaw


def _problem(seed: int, R: int):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((R, R))
    W = B @ B.T + 0.1 * R * np.eye(R)
    w0 = rng.standard_normal(R) * 3.0
    length = rng.uniform(0.1, 1.0, R)
    return W, w0, length


def _reference(W, w0, bound):
    L = np.linalg.cholesky(W)
    sol = lsq_linear(L.T, -np.linalg.solve(L, w0), bounds=(-bound, bound), method="bvls", tol=1e-15)
    return sol.x


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), R=st.integers(1, 25), warm=st.booleans())
def test_box_qp_matches_bvls_and_its_optimality_conditions(seed, R, warm):
    W, w0, length = _problem(seed, R)
    law = SignLaw(K=1.0)
    stuck = np.random.default_rng(seed + 1).choice([-1.0, 0.0, 1.0], R) if warm else None
    f, v, state, it = solve_stick_slip(law, w0, W, length, stuck)
    bound = length * law.K
    np.testing.assert_allclose(f, _reference(W, w0, bound), rtol=1e-7, atol=1e-9 * bound.max())
    np.testing.assert_allclose(v, w0 + W @ f, rtol=1e-10, atol=1e-12)
    inside = np.abs(f) < bound * (1 - 1e-9)
    assert np.abs(v[inside]).max(initial=0.0) <= 1e-9 * np.abs(w0).max()
    slide = ~inside
    assert np.all(f[slide] * v[slide] <= 1e-12)  # friction opposes the relative velocity
    assert np.array_equal(state == 0.0, inside)


@pytest.mark.skipif(not hasattr(stick_slip._box_active_set, "py_func"), reason="not compiled")
def test_compiled_and_interpreted_active_set_agree():
    W, w0, length = _problem(3, 12)
    length[4] = 0.0
    runs = []
    for fn in (stick_slip._box_active_set, stick_slip._box_active_set.py_func):
        state = np.full(12, np.nan)
        f, v, it, none = fn(w0, W, length, state, 40)
        assert none[4] and none.sum() == 1
        runs.append((f, v, it, state))
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=1e-12, atol=1e-14)
    assert runs[0][2] == runs[1][2]
    assert np.array_equal(runs[0][3], runs[1][3])
    assert runs[0][0][4] == 0.0  # a region of no length carries no force


@pytest.mark.parametrize("R", [3, 25])
def test_the_bvls_fallback_gives_the_same_solution(R):
    """max_iter = 0 sends the solve straight to the fallback used when the active set cycles."""
    W, w0, length = _problem(11, R)
    f, v, state, it = stick_slip._solve_box(w0, W, length, None, 0)
    assert it == 1
    np.testing.assert_allclose(f, _reference(W, w0, length), rtol=1e-7, atol=1e-9 * length.max())
    np.testing.assert_allclose(v, w0 + W @ f, rtol=1e-10, atol=1e-12)
    assert np.array_equal(state == 0.0, np.abs(f) < length * (1 - 1e-9))


@pytest.mark.parametrize("seed", range(8))
def test_short_regions_get_their_friction(seed):
    """Regions 1e-4 as long as the others still carry their share (a sliver cell at a vertex)."""
    R = 12
    W, w0, length = _problem(100 + seed, R)
    short = np.random.default_rng(seed).choice(R, 3, replace=False)
    length[short] *= 1e-4
    f, v, state, it = solve_stick_slip(SignLaw(K=1.0), w0, W, length)
    ref = _reference(W, w0, length)
    assert np.abs(ref[short]).max() > 0.5 * length[short].min()  # the short ones do carry force
    np.testing.assert_allclose(f, ref, rtol=1e-7, atol=1e-9 * length[short].min())
    inside = np.abs(f) < length * (1 - 1e-9)
    assert np.abs(v[inside]).max(initial=0.0) <= 1e-9 * np.abs(w0).max()


def _one_region(hold: float, W: float = 2.0):
    """One region of unit length whose holding force (v* = 0) is ``hold``: w0 = -W hold."""
    return np.array([-W * hold]), np.array([[W]]), np.array([1.0])


@pytest.mark.parametrize("hold", [45.0, -45.0])
def test_karnopp_static_level_holds_and_kinetic_level_slides(hold):
    """C < |hold| < D: a region at rest sticks (f = hold, v* = 0); a sliding one slides at C."""
    law = KarnoppLaw(C=40.0, b=0.0, D=50.0)
    w0, W, length = _one_region(hold)
    f, v, state, _ = solve_stick_slip(law, w0, W, length, np.array([0.0]))  # stuck last step
    assert f[0] == pytest.approx(hold, rel=1e-12) and abs(v[0]) <= 1e-12 * abs(w0[0])
    assert state[0] == 0.0
    s = -np.sign(hold)  # the direction it slides in, against the force
    f, v, state, _ = solve_stick_slip(law, w0, W, length, np.array([s]))  # sliding last step
    assert f[0] == pytest.approx(-40.0 * s, rel=1e-12)
    assert v[0] * s > 0 and v[0] == pytest.approx(w0[0] + W[0, 0] * f[0], rel=1e-12)
    # above D even a region at rest breaks away, and slides at C
    w0, W, length = _one_region(1.2 * 50.0 * np.sign(hold))
    f, v, state, _ = solve_stick_slip(law, w0, W, length, np.array([0.0]))
    assert abs(f[0]) <= 50.0 and v[0] != 0.0


def test_tanh_inverse_is_the_law_inverted():
    law = TanhLaw(K=3.0, v_s=2e-3)
    q = np.linspace(-2.9, 2.9, 23)
    v, dv = law.inverse(q)
    np.testing.assert_allclose(law(v), q, rtol=1e-12, atol=1e-12)
    h = 1e-6
    fd = (law.inverse(q + h)[0] - law.inverse(q - h)[0]) / (2 * h)
    np.testing.assert_allclose(dv, fd, rtol=1e-6)
    nz = q != 0
    assert np.all(v[nz] * q[nz] < 0)  # q opposes v*


@pytest.mark.parametrize("seed", range(4))
def test_tanh_implicit_solve_lies_on_the_law(seed):
    """f_k = l_k q(v*_k) with v* = w0 + W f, checked on the solve's output."""
    W, w0, length = _problem(200 + seed, 10)
    law = TanhLaw(K=1.0, v_s=0.5)
    f, v, state, it = solve_stick_slip(law, w0 * 1e-1, W, length)
    np.testing.assert_allclose(v, w0 * 1e-1 + W @ f, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(f, length * law(v), rtol=1e-8, atol=1e-12)


def _sliding_problem(R: int, seed: int = 7, speed: float = 0.013):
    """R coupled regions sliding at ``speed`` (13 v_s: a needle driven through the tissue):
    each force within ~2e^{-2 speed/v_s} of its bound l_k K (13 v_s: 1e-11; 30 v_s: below
    the solve's clip at 1e-12, where the forces are pinned)."""
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((R, R)) * 1e-4
    W = B @ B.T + 1e-4 * np.eye(R)  # m/(N s)
    length = rng.uniform(1e-4, 5e-4, R)
    law = TanhLaw(K=30.0, v_s=1e-3)
    f_sat = -length * law.K  # sliding forwards: the friction opposes it
    w0 = speed - W @ f_sat  # the velocity with friction
    return law, w0, W, length


def _scalar_reference(law, w0: float, W: float, length: float) -> float:
    """R = 1: v = w0 + W f(v), f(v) = -l K tanh(v/v_s), monotone in v (brentq), f(v)."""
    from scipy.optimize import brentq

    def g(v):
        return v - w0 + W * length * law.K * np.tanh(v / law.v_s)
    v = brentq(g, -abs(w0) - 1.0, abs(w0) + 1.0, xtol=1e-16, rtol=1e-15, maxiter=500)
    return float(-length * law.K * np.tanh(v / law.v_s))


@pytest.mark.parametrize("speed", [0.013, 0.03])
@pytest.mark.parametrize("R", [1, 12, 70])
def test_tanh_solve_of_sliding_regions_converges(R, speed):
    """Forces a hair from their bounds: the solve ends in at most 12 iterations (it ran to
    its 40-iteration cap while it tested the velocity residual alone, which the rounding
    of v*(f/l) near the bound keeps ~1e-8 m/s) and lies on the law; R = 1 against a
    scalar root of the law's own form."""
    law, w0, W, length = _sliding_problem(R, speed=speed)
    f, v, state, it = solve_stick_slip(law, w0, W, length)
    bound = length * law.K
    assert it <= 12, it
    np.testing.assert_allclose(v, w0 + W @ f, rtol=1e-13, atol=1e-16)
    # the forces are clipped 1e-12 inside their bounds (the law's inverse is finite there)
    np.testing.assert_allclose(f, length * law(v), rtol=0, atol=2e-12 * bound.max())
    assert np.all(np.abs(f) < bound) and np.all(1.0 - np.abs(f) / bound < 1e-9)
    if R == 1:
        ref = _scalar_reference(law, float(w0[0]), float(W[0, 0]), float(length[0]))
        assert abs(f[0] - ref) <= 2e-12 * bound[0], (f[0], ref)


def test_tanh_solve_starts_from_the_last_state():
    """The returned state (the forces as fractions of their bounds) warm-starts the next
    call: a slightly changed problem ends in at most 3 iterations, at the cold start's
    forces to 1e-12 of the bound."""
    law, w0, W, length = _sliding_problem(40)
    _, _, state, _ = solve_stick_slip(law, w0, W, length)
    np.testing.assert_allclose(state, -1.0, atol=1e-9)  # sliding forwards: at -l K
    w1 = w0 * (1.0 + 1e-3)
    cold = solve_stick_slip(law, w1, W, length)
    warm = solve_stick_slip(law, w1, W, length, state)
    assert warm[3] <= 3 < cold[3], (warm[3], cold[3])
    np.testing.assert_allclose(warm[0], cold[0], rtol=0, atol=1e-12 * (length * law.K).max())

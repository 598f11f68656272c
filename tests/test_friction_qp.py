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
from needle_dolfinx.physics.friction import SignLaw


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

"""The compiled per-step loops against their numpy twins, and the friction matrix kept
between chain changes against a fresh one.

The numpy twins are written in array form, independently of the loops; both must give the
same numbers to round-off on random data (including ghost entries beyond the owned ones).
"""
import numpy as np
import pytest
import scipy.sparse

from needle_dolfinx.numerics import kernels

needs_jit = pytest.mark.skipif(not kernels.JIT, reason="numba not available: only the twins run")


class _Product:
    """A SparseProduct stand-in: A = A_s ⊗ I_bs."""

    def __init__(self, Ms, bs=2):
        self.Ms, self.bs = Ms, bs

    def scalar_block(self, bs):
        return self.Ms if bs == self.bs else None

    def __call__(self, x, out):
        n = self.bs * self.Ms.shape[0]
        out.reshape(-1, self.bs)[:] = self.Ms @ x[:n].reshape(-1, self.bs)
        return out


@pytest.fixture(params=[2, 3], ids=["2d", "3d"])  # two or three components per node
def data(request):
    rng = np.random.default_rng(7)
    nb, ghosts = 400, 6
    n = request.param * nb
    Ms = scipy.sparse.random(nb, nb, density=0.02, random_state=3, format="csr") + scipy.sparse.eye(nb)
    Ms = (Ms + Ms.T).tocsr()
    arrays = {k: rng.standard_normal(n + ghosts) for k in ("u", "v", "a", "du", "f")}
    return rng, n, _Product(Ms, request.param), arrays


@pytest.mark.slow
@needs_jit
def test_rhs_loop_matches_numpy(data):
    rng, n, _, arr = data
    S = rng.standard_normal((8, n))
    w = rng.standard_normal(5)
    fixed = np.array([0, 3, 17, n - 1])
    b1, b2 = np.zeros(n), np.zeros(n)
    kernels.rhs(b1, arr["f"], S, w, fixed)
    kernels.rhs_numpy(b2, arr["f"], S, w, fixed)
    assert np.abs(b1[fixed]).max() == 0.0
    np.testing.assert_allclose(b1, b2, rtol=1e-13, atol=1e-13)
    # and the formula itself, on a free dof
    i = 5
    assert b1[i] == pytest.approx(arr["f"][i] - w @ S[:5, i], rel=1e-13)


@pytest.mark.slow
@needs_jit
@pytest.mark.parametrize("given,kappa", [(7, 0.3), (7, 0.0), (6, -1.0)])
def test_increments_loop_matches_numpy(data, given, kappa, monkeypatch):
    rng, n, M, arr = data
    r = rng.standard_normal(n)
    S1 = rng.standard_normal((8, n))
    S2 = S1.copy()
    kernels.increments_numpy(M, arr["du"], r.copy(), 0.7, 1.9, given, kappa, S2)

    def twin(*args):
        raise AssertionError("the numpy twin ran instead of the compiled loop")

    monkeypatch.setattr(kernels, "increments_numpy", twin)  # the loop itself must do it
    kernels.increments(M, arr["du"], r.copy(), 0.7, 1.9, given, kappa, S1)
    np.testing.assert_allclose(S1, S2, rtol=1e-12, atol=1e-12)
    # M Δu is the Kronecker product's
    full = scipy.sparse.kron(M.Ms, scipy.sparse.identity(M.bs)) @ arr["du"][:n]
    np.testing.assert_allclose(S1[5], full, rtol=1e-12, atol=1e-12)


@needs_jit
def test_newmark_loop_matches_numpy(data):
    rng, n, _, arr = data
    S = rng.standard_normal((8, n))
    c = rng.standard_normal(8)
    uv, ua, vv, va, av, aa, g0, g1 = c
    st1 = {k: arr[k].copy() for k in ("u", "v", "a")}
    st2 = {k: arr[k].copy() for k in ("u", "v", "a")}
    N1, N2 = S.copy(), S.copy()
    s1 = kernels.newmark(st1["u"], st1["v"], st1["a"], arr["du"], arr["f"], N1, c)
    s2 = kernels.newmark_numpy(st2["u"], st2["v"], st2["a"], arr["du"], arr["f"], N2, c)
    for k in st1:  # ghosts included
        np.testing.assert_allclose(st1[k], st2[k], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(N1, N2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s1, s2, rtol=1e-10)
    # the products' layout: M v_{n+1} = v_v M v_n + a_v M a_n + u_v M Δu, K u += K Δu
    assert N1[0, 3] == pytest.approx(vv * S[0, 3] + av * S[1, 3] + uv * S[5, 3], rel=1e-12)
    assert N1[4, 3] == pytest.approx(S[4, 3] + S[7, 3], rel=1e-12)
    # the coefficient layout: a_{n+1} = u_a Δu + v_a v + a_a a
    i = n + 2  # a ghost entry
    a1 = ua * arr["du"][i] + va * arr["v"][i] + aa * arr["a"][i]
    assert st1["a"][i] == pytest.approx(a1, rel=1e-12)
    assert st1["v"][i] == pytest.approx(arr["v"][i] + g0 * arr["a"][i] + g1 * a1, rel=1e-12)


@needs_jit
@pytest.mark.parametrize("kappa", [0.3, 0.0])
def test_fused_update_matches_products_then_update(data, kappa):
    """One pass (M Δu on the fly, K Δu from the solve) = increments, then the update."""
    rng, n, M, arr = data
    S = rng.standard_normal((8, n))
    c = rng.standard_normal(8)
    r = rng.standard_normal(n)
    st1 = {k: arr[k].copy() for k in ("u", "v", "a")}
    st2 = {k: arr[k].copy() for k in ("u", "v", "a")}
    S1, S2 = S.copy(), S.copy()
    w = rng.standard_normal(5)
    r1 = r.copy()
    s1 = kernels.newmark_given_k(M, st1["u"], st1["v"], st1["a"], arr["du"], arr["f"], r1, S1, c,
                                 0.7, 1.9, kappa, w)
    assert s1 is not None  # the one pass ran (it declines only without a compiled loop)
    kernels.increments_numpy(M, arr["du"], r.copy(), 0.7, 1.9, 7, kappa, S2)
    s2 = kernels.newmark_numpy(st2["u"], st2["v"], st2["a"], arr["du"], arr["f"], S2, c)
    np.testing.assert_allclose(S1[:5], S2[:5], rtol=1e-11, atol=1e-11)
    # the next right-hand side's state part, left in r
    b = np.zeros(n)
    kernels.rhs_numpy(b, np.zeros(0), S2, w, np.zeros(0, dtype=np.int64))
    np.testing.assert_allclose(r1, b, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(s1, s2, rtol=1e-10)
    for k in st1:
        np.testing.assert_allclose(st1[k], st2[k], rtol=1e-12, atol=1e-12)


def test_friction_matrix_kept_between_changes_equals_a_fresh_one():
    """After a run, W as kept column by column equals W built from scratch."""
    from needle_dolfinx.scene import from_dict
    from needle_dolfinx.simulation import Simulation

    sc = from_dict({"mesh": {"width": 0.04, "height": 0.04, "x_contact": 0.02, "h": 4e-3},
                    "motion": {"speed": 0.02, "t_insert": 0.5, "t_hold": 0.1, "t_retract": 0.2,
                               "t_rest": 0.0},
                    "time": {"dt": 5e-3, "t_end": 0.45}, "output": {"interval": 0.0, "figures": False}})
    sim = Simulation.from_scene(sc)
    for _ in range(sim.n_steps):
        sim.step()
    loc = sim.lcm.local
    assert loc._R >= 3
    y = loc.friction.rows()[1].ravel() * loc._moves_f
    W = loc._friction_matrix(y).copy()
    R, inv_f = loc._R, loc._inv_f
    QY = (loc._Q[:, inv_f] * y).reshape(len(loc._T), R, 12).sum(axis=2)
    fresh = loc.c_1 * (QY[inv_f] * y[:, None]).reshape(R, 12, R).sum(axis=1)
    np.testing.assert_allclose(W, 0.5 * (fresh + fresh.T), rtol=1e-9, atol=1e-12 * np.abs(fresh).max())


def test_max_block_norm_is_the_largest_node_norm():
    x = np.zeros(40)
    x[14], x[15] = 3.0, -4.0  # node 7: |x| = 5
    x[2] = -4.5
    assert kernels.max_block_norm(x, 2) == pytest.approx(5.0, rel=1e-15)
    assert kernels.max_block_norm(np.zeros(0), 2) == 0.0

"""The LCM load split (eqs. 15-17) and the friction laws, checked against geometry by hand."""
from types import SimpleNamespace

import numpy as np
import pytest

from needle_dolfinx.geometry.needle import MotionPhase, Needle
from needle_dolfinx.lcm.friction_loads import ExplicitFriction, FrictionLoads
from needle_dolfinx.physics.friction import KarnoppLaw, SignLaw, TanhLaw, make_law


def _line_segment_crossing(o, n, xa, xb):
    """s in [0, 1] where the line o + t n meets the segment xa-xb (Cramer's rule)."""
    M = np.column_stack([n, xa - xb])
    t, s = np.linalg.solve(M, xa - o)
    return s


# One triangle P_i P_j P_m (counterclockwise) with a needle crossing it in three ways.
X = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 1.0], [2.0, 2.0]]) * 1e-3
CASES = {
    # node-edge (Fig. 6a): through P_m = block 2, crossing P_iP_j
    "node-edge": (np.array([0.3e-3, 1.0e-3]), np.array([0.1, -1.0])),
    # double-edge (Fig. 6b): crossing P_jP_m (ratio 0.75) and P_mP_i (0.22), cutting off P_m
    "double-edge": (np.array([0.0, 0.8e-3]), np.array([1.0, -0.1])),
}


def _fake_chain(ends_nodes, ends_weights):
    return SimpleNamespace(nodes=np.array([ends_nodes]), weights=np.array([ends_weights]))


def _add_all(f, dofs, values):
    np.add.at(f, dofs, values)


def _add_owned(n_owned_blocks):
    def add(f, dofs, values):
        own = dofs // 2 < n_owned_blocks
        np.add.at(f, dofs[own], values[own])
    return add


def _segment(case):
    o, n = CASES[case]
    n = n / np.linalg.norm(n)
    if case == "node-edge":
        s = _line_segment_crossing(o, n, X[0], X[1])
        return n, [[2, 0, 1], [0, 1, 2]], [[1.0, 0.0, 0.0], [1 - s, s, 0.0]]
    sb = _line_segment_crossing(o, n, X[1], X[2])  # beta on P_jP_m
    sc = _line_segment_crossing(o, n, X[2], X[0])  # chi on P_mP_i
    return n, [[1, 2, 0], [2, 0, 1]], [[1 - sb, sb, 0.0], [1 - sc, sc, 0.0]]


def _tip_segment():
    """LR_T: from a point on P_iP_j to a tip inside, with barycentric weights."""
    n = np.array([0.0, 1.0])
    s = 0.4
    lam = np.array([0.2, 0.3, 0.5])
    return n, [[0, 1, 2], [0, 1, 2]], [[1 - s, s, 0.0], list(lam)]


@pytest.mark.parametrize("case", ["node-edge", "double-edge", "tip"])
@pytest.mark.parametrize("v_rel", [0.004, -0.02])
def test_split_preserves_resultant_and_moment(case, v_rel):
    n, nodes, weights = _tip_segment() if case == "tip" else _segment(case)
    needle = Needle(origin=np.zeros(2), angle_deg=90.0, phases=[MotionPhase(0.01, 1.0)])
    needle.n = n  # the axis of this hand-made case
    u = np.zeros(2 * len(X))
    v = np.tile(n * (0.01 + v_rel), len(X))  # tissue moving along the axis
    law = SignLaw(K=37.0)
    loads = FrictionLoads(_fake_chain(nodes, weights), needle, law, X, SimpleNamespace(u=u, v=v), _add_all)
    f = np.zeros(2 * len(X))
    ExplicitFriction(loads)(0.5, f)
    F = f.reshape(-1, 2)
    ends = np.einsum("ek,ekd->ed", np.array(weights), X[np.array(nodes)])
    length = np.linalg.norm(ends[1] - ends[0])
    f_k = -37.0 * np.sign(v_rel) * length  # eq. 15 with eq. 18, force on the tissue
    assert np.allclose(loads.forces, [f_k], rtol=1e-12, atol=0)
    assert np.allclose(loads.v_star, [v_rel], rtol=1e-12)
    # resultant
    assert np.allclose(F.sum(axis=0), f_k * n, rtol=1e-12, atol=1e-12 * abs(f_k))
    # first moment: sum F_i (x) x_i equals f_k n (x) centre of the segment
    centre = ends.mean(axis=0)
    moment = np.einsum("id,ie->de", F, X)
    assert np.allclose(moment, np.outer(f_k * n, centre), rtol=1e-12, atol=1e-12 * abs(f_k) * 1e-3)


@pytest.mark.parametrize("case", ["node-edge", "double-edge", "tip"])
def test_split_on_deformed_nodes_uses_current_positions(case):
    """l_k from x = X + u (eq. 11), with u as large as the segment itself."""
    n, nodes, weights = _tip_segment() if case == "tip" else _segment(case)
    needle = Needle(origin=np.zeros(2), phases=[MotionPhase(0.01, 1.0)])
    needle.n = n
    u = np.random.default_rng(0).normal(scale=3e-4, size=2 * len(X))
    v = np.zeros(2 * len(X))  # tissue at rest, needle inserting: v* = -0.01 m/s
    loads = FrictionLoads(_fake_chain(nodes, weights), needle, SignLaw(K=2.0), X, SimpleNamespace(u=u, v=v),
                          _add_all)
    f = np.zeros(2 * len(X))
    ExplicitFriction(loads)(0.5, f)
    ends = {}
    for name, pos in (("current", X + u.reshape(-1, 2)), ("reference", X)):
        e = np.einsum("ek,ekd->ed", np.array(weights), pos[np.array(nodes)])
        ends[name] = np.linalg.norm(e[1] - e[0])
    assert ends["current"] > 1e-5
    assert abs(ends["current"] - ends["reference"]) > 0.1 * ends["current"]  # the case tells them apart
    assert loads.lengths[0] == pytest.approx(ends["current"], rel=1e-14)
    assert loads.forces[0] == pytest.approx(2.0 * ends["current"], rel=1e-14)  # q = +K for v* < 0
    assert f.reshape(-1, 2).sum(axis=0) @ n == pytest.approx(2.0 * ends["current"], rel=1e-12)


@pytest.mark.parametrize("case", ["node-edge", "double-edge", "tip"])
def test_relative_velocity_of_a_linear_field_is_its_midpoint_value(case):
    """With v = A x + c, each end's weights give n·v at that end (eqs. 12, 14), so
    v* = n·v(segment midpoint) - n·v_needle (eq. 13)."""
    n, nodes, weights = _tip_segment() if case == "tip" else _segment(case)
    needle = Needle(origin=np.zeros(2), phases=[MotionPhase(0.01, 1.0)])
    needle.n = n
    A = np.array([[3.0, -7.0], [5.0, 2.0]])  # 1/s
    c = np.array([0.004, -0.002])  # m/s
    v = (X @ A.T + c).ravel()
    loads = FrictionLoads(_fake_chain(nodes, weights), needle, SignLaw(K=1.0), X,
                          SimpleNamespace(u=np.zeros(2 * len(X)), v=v), _add_all)
    ExplicitFriction(loads)(0.5, np.zeros(2 * len(X)))
    ends = np.einsum("ek,ekd->ed", np.array(weights), X[np.array(nodes)])
    mid = ends.mean(axis=0)
    expected = n @ (A @ mid + c) - 0.01
    assert abs(loads.v_star[0] - expected) <= 1e-12 * 0.01, (loads.v_star[0], expected)
    # the rows g_k of the implicit path give the same v* = g_k·v - n·v_needle
    idx, val = loads.rows()
    assert val[0] @ v[idx[0]] - 0.01 == pytest.approx(expected, rel=0, abs=1e-12 * 0.01)


def test_owned_only():
    n, nodes, weights = _segment("node-edge")
    needle = Needle(origin=np.zeros(2), phases=[MotionPhase(0.01, 1.0)])
    needle.n = n
    loads = FrictionLoads(_fake_chain(nodes, weights), needle, SignLaw(K=1.0), X,
                          SimpleNamespace(u=np.zeros(8), v=np.zeros(8)), _add_owned(2))
    f = np.zeros(8)
    ExplicitFriction(loads)(0.5, f)
    assert np.all(f[4:] == 0.0) and np.any(f[:4] != 0.0)


def test_laws_oppose_relative_velocity():
    v = np.array([-1e-2, -1e-5, 0.0, 1e-5, 1e-2])
    for law in (SignLaw(K=2.0), TanhLaw(K=2.0, v_s=1e-4), KarnoppLaw(C=1.0, D=2.0, dv=1e-4)):
        q = law(v)
        assert np.all(q * v <= 0), law.name
        assert q[2] == 0.0, law.name
    assert SignLaw(K=2.0)(v)[0] == 2.0
    assert TanhLaw(K=2.0, v_s=1e-4)(np.array([1.0]))[0] == pytest.approx(-2.0, rel=1e-12)
    k = KarnoppLaw(C=1.0, b=10.0, D=2.0, dv=1e-4)
    assert k(np.array([1e-2]))[0] == pytest.approx(-(1.0 + 10.0 * 1e-2))  # sliding branch
    assert k(np.array([0.5e-4]))[0] == pytest.approx(-1.0)  # stick branch, half-way to D
    with pytest.raises(ValueError, match="friction.law"):
        make_law("coulomb")


def test_needle_motion():
    nd = Needle(origin=np.array([0.04, 0.08]), angle_deg=60.0)
    assert nd.n == pytest.approx([0.5, -np.sqrt(3) / 2])
    assert nd.normal @ nd.n == pytest.approx(0.0, abs=1e-15)
    assert nd.depth(1.0) == pytest.approx(0.013)
    assert nd.depth(3.0) == pytest.approx(0.026)
    assert nd.depth(5.0) == pytest.approx(0.013)
    assert nd.depth(7.0) == pytest.approx(0.0, abs=1e-15)
    assert nd.speed(1.0) == 0.013 and nd.speed(3.0) == 0.0 and nd.speed(5.0) == -0.013
    assert nd.tip(2.0) == pytest.approx(nd.origin + 0.026 * nd.n)

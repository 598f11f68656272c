"""The shaft constraints near a mesh vertex: a needle passing ε h from a vertex
crosses the edges out of it at points ε h apart, whose constraint rows are nearly
dependent. The elimination (local_system.ConstraintBasis) must not turn round-off in
A^{-1} (another factorization, another process count) into differences in the forces, and
a new point must be held where the trace froze it (shaft_constraint.ShaftConstraint)."""
import numpy as np
import pytest

from needle_dolfinx.geometry.tip import EdgePoint
from needle_dolfinx.lcm.local_system import ConstraintBasis
from needle_dolfinx.lcm.shaft_constraint import ShaftConstraint

H = 2e-3  # element size, m
NORMAL = np.array([1.0, 0.0])  # n⊥ of a vertical needle


def star(eps: float):
    """A vertex V (block 0) and its six neighbours at 0°, 60°, ..., 300° on a circle of
    radius H, around (0.04, 0.05) m like a vertex in the paper's block; a vertical needle
    passes eps H to the right of V.

    Returns:
        (X (7, 2), the needle line's origin, its crossing points in order: the rim edge
        60°-120°, the spokes to 60°, 0° and 300° (eps H, eps H/2 and eps H from V: two
        sliver cells between them), the rim edge 240°-300°).
    """
    c = np.array([0.04, 0.05])
    ang = np.deg2rad(60.0 * np.arange(6))
    X = np.vstack([c, c + H * np.column_stack([np.cos(ang), np.sin(ang)])])
    delta = eps * H
    origin = c + np.array([delta, H])
    points = [EdgePoint(3, 2, (0.5 * H + delta) / H),  # rim 120° -> 60°
              EdgePoint(0, 2, 2.0 * delta / H), EdgePoint(0, 1, delta / H),
              EdgePoint(0, 6, 2.0 * delta / H),
              EdgePoint(5, 6, (0.5 * H + delta) / H)]  # rim 240° -> 300°
    return X, origin, points


def effective_matrix(X: np.ndarray) -> np.ndarray:
    """An SPD matrix like c_M M + c_K K on the star: springs on its 12 edges plus mass."""
    n = 2 * len(X)
    A = 0.05 * np.eye(n)
    edges = [(0, k) for k in range(1, 7)] + [(k, k % 6 + 1) for k in range(1, 7)]
    for a, b in edges:
        t = (X[b] - X[a]) / np.linalg.norm(X[b] - X[a])
        k = np.outer(t, t) + 0.3 * np.eye(2)
        for i, j, sgn in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            A[2 * i:2 * i + 2, 2 * j:2 * j + 2] += sgn * k
    return A


def constraint_columns(con: ShaftConstraint, n: int) -> np.ndarray:
    """G_c with the rows as columns on all dofs, as LocalSystem.refresh builds it on T."""
    Yc = np.zeros((n, len(con)))
    np.add.at(Yc, (con.idx.ravel(), np.repeat(np.arange(len(con)), 4)), con.val.ravel())
    return Yc


def perturbed(Ainv: np.ndarray, rel: float, seed: int = 0) -> np.ndarray:
    """A^{-1} with a symmetric relative perturbation, as another factorization gives it."""
    E = np.random.default_rng(seed).standard_normal(Ainv.shape)
    return Ainv + rel * np.abs(Ainv).max() * 0.5 * (E + E.T)


def naive_Q(Ainv: np.ndarray, Yc: np.ndarray) -> np.ndarray:
    """Q eliminated on the rows themselves (the elimination ConstraintBasis replaces)."""
    AY = Ainv @ Yc
    return Ainv - AY @ np.linalg.solve(Yc.T @ AY, AY.T)


def system(eps: float):
    X, origin, points = star(eps)
    con = ShaftConstraint(NORMAL, origin, X, fixed_dofs=np.zeros(0, dtype=int))
    con.set_points(points)
    A = effective_matrix(X)
    return con, np.linalg.inv(A), constraint_columns(con, A.shape[0])


@pytest.mark.parametrize("eps", [1e-4, 1e-5])
def test_near_vertex_elimination_is_insensitive_to_round_off(eps):
    con, Ainv, Yc = system(eps)
    assert len(con) == 5
    s = np.linalg.svd(Yc, compute_uv=False)
    assert s[-1] / s[0] < 2 * eps  # the rows are nearly dependent
    a, b = ConstraintBasis(Ainv, Yc), ConstraintBasis(perturbed(Ainv, 1e-13), Yc)
    assert a.rank == 5
    assert np.linalg.cond(a.U.T @ a.AU) < 1e3  # the Schur matrix on the basis
    assert np.abs(a.Q - b.Q).max() <= 1e-12 * np.abs(a.Q).max()
    # the forces that meet G_c^T Δu = r, r from some displacement: the same, and they meet it
    r = Yc.T @ np.random.default_rng(1).standard_normal(Yc.shape[0]) * 1e-6
    fa, fb = (cb.U @ cb.solve(cb.rhs(r)) for cb in (a, b))
    assert np.abs(fa - fb).max() <= 1e-11 * np.abs(fa).max()
    assert np.abs(Yc.T @ (Ainv @ fa) - r).max() <= 1e-12 * np.abs(r).max()
    # the multipliers of the rows themselves are large (~1/ε) and cancel in G_c μ
    mu = a.multipliers(a.solve(a.rhs(r)))
    assert np.abs(Yc @ mu - fa).max() <= 1e-14 / eps * np.abs(fa).max()


def test_points_closer_than_the_rank_tolerance_count_as_one():
    """ε = 1e-9 < RANK_TOL: the points 1e-9 H apart are one constraint. Kept apart, the
    targets' rounding (1e-17 m) over ε drives the forces (the h = 0.5 mm paper scene: a
    lateral bottom force 1e4 times the mesh's own)."""
    con, Ainv, Yc = system(1e-9)
    rng = np.random.default_rng(4)
    r = Yc.T @ rng.standard_normal(Yc.shape[0]) * 1e-6
    dr = 1e-17 * rng.standard_normal(r.size)  # the rounding of the targets, m
    merged, apart = ConstraintBasis(Ainv, Yc), ConstraintBasis(Ainv, Yc, rank_tol=1e-12)
    assert merged.rank == 3 and apart.rank == 5

    def forces(cb, rhs):
        return cb.U @ cb.solve(cb.rhs(rhs))

    f, g = forces(merged, r), forces(apart, r)
    assert np.abs(forces(merged, r + dr) - f).max() <= 1e-8 * np.abs(f).max()
    assert np.abs(forces(apart, r + dr) - g).max() > 1e-4 * np.abs(g).max()
    # every constraint still holds, to the points' distance
    assert np.abs(Yc.T @ (Ainv @ f) - r).max() <= 1e-7 * np.abs(r).max()


def test_the_elimination_on_the_rows_is_not():
    """The test above can fail: eliminating on the rows loses ~1/ε² of the digits."""
    _, Ainv, Yc = system(1e-4)
    qa, qb = naive_Q(Ainv, Yc), naive_Q(perturbed(Ainv, 1e-13), Yc)
    assert np.abs(qa - qb).max() > 1e-9 * np.abs(qa).max()  # 7.6e-9; on the basis: 1.6e-13


def test_rows_dependent_on_the_free_dofs_are_dropped():
    """Two points on edges from V to fixed vertices: both rows are V's alone, one constraint."""
    X, origin, _ = star(1e-4)
    fixed = np.array([2, 3, 4, 5])  # blocks 1 and 2
    con = ShaftConstraint(NORMAL, origin, X, fixed_dofs=fixed)
    con.set_points([EdgePoint(0, 1, 1e-4), EdgePoint(0, 2, 2e-4)])
    A = effective_matrix(X)
    A[fixed] = 0.0
    A[:, fixed] = 0.0
    A[fixed, fixed] = 1.0
    Ainv = np.linalg.inv(A)
    Yc = constraint_columns(con, A.shape[0])
    cb = ConstraintBasis(Ainv, Yc)
    assert len(con) == 2 and cb.rank == 1
    r = Yc.T @ np.random.default_rng(3).standard_normal(Yc.shape[0]) * 1e-6  # consistent
    du = Ainv @ (cb.U @ cb.solve(cb.rhs(r)))
    assert np.abs(Yc.T @ du - r).max() <= 1e-12 * np.abs(r).max()


def spread_and_line_columns(rng, dim: int):
    """G_c on T (|T| = dim x 72 nodes) as the spread shaft and the line mix it: 40 nodes
    with their own rows (dim - 1 orthogonal normals each, of lengths 0.5-2), a chain of 30 edge rows over
    the next 31 nodes (neighbours share a node), two rows on the last node 1e-9 apart in
    angle (one constraint) and a row that is zero (a node fixed in every direction), in a
    shuffled order."""
    n_nodes = 72
    cols = []
    for i in range(40):  # a node's own rows: an orthogonal frame's dim - 1 vectors, scaled
        frame = np.linalg.qr(rng.standard_normal((dim, dim)))[0]
        for j in range(dim - 1):
            c = np.zeros(dim * n_nodes)
            c[dim * i:dim * i + dim] = rng.uniform(0.5, 2.0) * frame[:, j]
            cols.append(c)
    n = np.array([0.8, 0.6, 0.0][:dim])
    for e in range(30):  # edge points: weights on nodes 40 + e and 41 + e
        c = np.zeros(dim * n_nodes)
        s = rng.uniform(0.1, 0.9)
        c[dim * (40 + e):dim * (41 + e)] = (1 - s) * n
        c[dim * (41 + e):dim * (42 + e)] = s * n
        cols.append(c)
    for ang in (0.3, 0.3 + 1e-9):  # two rows on the last node, nearly parallel
        c = np.zeros(dim * n_nodes)
        c[dim * 71:dim * 71 + 2] = [np.cos(ang), np.sin(ang)]
        cols.append(c)
    cols.append(np.zeros(dim * n_nodes))  # a fixed node's row
    Yc = np.column_stack(cols)
    return Yc[:, rng.permutation(Yc.shape[1])]


@pytest.mark.parametrize("dim", [2, 3])
def test_the_basis_by_blocks_is_the_svd(dim):
    """orthonormal_basis on blocks against one dense SVD of G_c (numpy's): the same span
    (projector U U^T), the same singular values, G_c rebuilt; and ConstraintBasis' Q and the
    constraint forces against the textbook elimination on that SVD's basis."""
    from needle_dolfinx.lcm.local_system import DENSE_BELOW, RANK_TOL, orthonormal_basis
    rng = np.random.default_rng(7 + dim)
    Yc = spread_and_line_columns(rng, dim)
    assert Yc.shape[1] >= DENSE_BELOW  # the block path
    U0, s0, Vt0 = np.linalg.svd(Yc, full_matrices=False)
    keep = s0 > RANK_TOL * s0.max()
    U0, s0, Vt0 = U0[:, keep], s0[keep], Vt0[keep]
    U, sig, Vt = orthonormal_basis(Yc)
    assert len(sig) == len(s0) == Yc.shape[1] - 2  # the zero row and one of the parallel pair gone
    assert np.abs(np.sort(sig) - np.sort(s0)).max() <= 1e-13
    assert np.abs(U.T @ U - np.eye(len(sig))).max() <= 1e-13
    assert np.abs(U @ U.T - U0 @ U0.T).max() <= 1e-13
    assert np.abs((U * sig) @ Vt - (U0 * s0) @ Vt0).max() <= 1e-13
    M = rng.standard_normal((Yc.shape[0],) * 2)
    Ainv = M @ M.T / Yc.shape[0] + np.eye(Yc.shape[0])
    cb = ConstraintBasis(Ainv, Yc)
    AU0 = Ainv @ U0
    Q0 = Ainv - AU0 @ np.linalg.solve(U0.T @ AU0, AU0.T)
    assert np.abs(cb.Q - Q0).max() <= 1e-12 * np.abs(Q0).max()
    r = Yc.T @ rng.standard_normal(Yc.shape[0])  # consistent targets
    f = cb.U @ cb.initial(r)
    f0 = U0 @ np.linalg.solve(U0.T @ AU0, (Vt0 / s0[:, None]) @ r)
    assert np.abs(f - f0).max() <= 1e-12 * np.abs(f0).max()
    c = rng.standard_normal(Yc.shape[0])
    g, g0 = cb.U @ cb.response(c), U0 @ np.linalg.solve(U0.T @ AU0, AU0.T @ c)
    assert np.abs(g - g0).max() <= 1e-12 * np.abs(g0).max()


def test_new_points_are_held_where_they_were_frozen():
    X, origin, points = star(1e-4)
    con = ShaftConstraint(NORMAL, origin, X, fixed_dofs=np.zeros(0, dtype=int))
    u = np.random.default_rng(2).standard_normal(2 * len(X)) * 1e-5
    u[0::2] *= 1e-12  # across the (vertical) needle: on its line to round-off, as the trace leaves them
    con.set_points(points[:3], u)
    # the held targets make the frozen state meet the constraints exactly, as the solve sums it
    assert np.array_equal((con.val * u[con.idx]).sum(axis=1), con.d)
    # the residual is the distance from the needle line (not where the point was frozen)
    x = X + u.reshape(-1, 2)
    dist = [NORMAL @ ((1 - p.s) * x[p.a] + p.s * x[p.b] - origin) for p in points[:3]]
    assert np.allclose(con.residual(u), dist, rtol=0.0, atol=1e-16)  # 1e-16: ulp of X
    # a point added later gets its own target; the others keep theirs
    d_old = con.d.copy()
    u2 = u.copy()
    u2[1::2] += 1e-6  # along the needle
    con.set_points(points, u2)
    assert np.array_equal(con.d[:3], d_old)
    assert np.array_equal(con.d[3:], (con.val[3:] * u2[con.idx[3:]]).sum(axis=1))
    assert not con.pulled.any()
    # a new point frozen off the line (N_C slid sideways before a puncture) is held on it
    off = ShaftConstraint(NORMAL, origin, X, fixed_dofs=np.zeros(0, dtype=int))
    off.set_points(points[:2], u)
    u3 = u.copy()
    u3[0::2] += 1e-6
    off.set_points(points, u3)
    assert np.array_equal(off.d[:2], con.d[:2]) and not off.pulled[:2].any()
    assert np.array_equal(off.d[2:], off.d_line[2:]) and off.pulled[2:].all()
    # without a displacement: the line's own form
    ref = ShaftConstraint(NORMAL, origin, X, fixed_dofs=np.zeros(0, dtype=int))
    ref.set_points(points)
    assert np.array_equal(ref.d, ref.d_line)


def short_paper_scene(kind: str):
    """The paper's scene up to just past the first vertex the needle passes near (1.4e-4 h
    at t = 0.448 s), held and withdrawn: 1400 steps."""
    from needle_dolfinx.scene import from_dict
    return from_dict({"motion": {"t_insert": 0.6, "t_hold": 0.1, "t_retract": 0.6, "t_rest": 0.1},
                      "time": {"t_end": 1.4}, "solver": {"kind": kind},
                      "output": {"interval": 0.0, "figures": False}})


@pytest.mark.slow
def test_two_factorizations_give_the_same_run_near_a_vertex():
    """PETSc's Cholesky against MUMPS, serial: the proxy of the serial-vs-MPI parity.
    Measured (of each column's range): bottom_force_x 2.5e-12 and friction_nc 1.2e-12
    apart (the other columns below 1e-13); with the constraints eliminated on their rows
    instead of on ConstraintBasis, 1.1e-8 and 3.6e-9 (the notes of lcm/local_system.py)."""
    from needle_dolfinx.simulation import Simulation
    runs = []
    for kind in ("petsc-cholesky", "mumps"):
        sim = Simulation.from_scene(short_paper_scene(kind))
        runs.append([sim.observables(sim.step()) for _ in range(sim.n_steps)])
    a, b = runs
    worst = {}
    for key in a[0]:
        x, y = np.array([r[key] for r in a], float), np.array([r[key] for r in b], float)
        scale = np.abs(x).max()
        worst[key] = np.abs(x - y).max() / scale if scale > 0 and key != "constraint_residual" else 0.0
    assert max(r["constraint_residual"] for r in a + b) <= 1e-14
    assert max(worst.values()) <= 1e-10, worst

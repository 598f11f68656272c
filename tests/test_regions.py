"""Ratio vectors (eq. 10), contact lengths (eq. 11) and the LR_array chain (eq. 8).

Expected values come from hand-built meshes and from an independent clipping of the
needle segment against every triangle (Liang-Barsky on the three half-planes), never from
the code under test.
"""
from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needle_dolfinx.geometry.regions import EdgePoint, RegionChain, ratio_vector
from needle_dolfinx.geometry.tip import barycentric, trace
from needle_dolfinx.geometry.topology import CellTopology

W = H = 0.08
XC = 0.04


# ---------------------------------------------------------------------- meshes
def grid(N: int, diag: str) -> CellTopology:
    """W x H grid of N x N squares; diag 'right' splits along (0,0)-(1,1), 'left' the other."""
    xs = np.linspace(0.0, W, N + 1)
    X = np.array([[a, b] for b in xs for a in xs])
    cells = []
    for j in range(N):
        for i in range(N):
            v = j * (N + 1) + i
            if diag == "right":
                cells += [[v, v + 1, v + N + 2], [v, v + N + 2, v + N + 1]]
            else:
                cells += [[v, v + 1, v + N + 1], [v + 1, v + N + 2, v + N + 1]]
    return CellTopology.from_arrays(np.array(cells), X)


# The fan mesh: square [0,1] x [0,1] around E = (0.5, 0.5), N_C = M = (0.5, 1), and one
# more row of squares below, so that a vertical needle runs along M-E, E-F, F-K.
FAN_X = np.array([
    [0.0, 1.0],   # 0 A
    [0.5, 1.0],   # 1 M (N_C)
    [1.0, 1.0],   # 2 B
    [0.5, 0.5],   # 3 E
    [0.0, 0.0],   # 4 D
    [0.5, 0.0],   # 5 F
    [1.0, 0.0],   # 6 C
    [0.0, -1.0],  # 7 G
    [0.5, -1.0],  # 8 K
    [1.0, -1.0],  # 9 L
])
A, M, B, E, D, F, C, G, K, L = range(10)
FAN_CELLS = np.array([
    [D, F, E],  # 0 T1
    [F, C, E],  # 1 T2
    [C, B, E],  # 2 T3
    [B, M, E],  # 3 T4
    [M, A, E],  # 4 T5
    [A, D, E],  # 5 T6
    [G, K, F], [G, F, D], [K, L, C], [K, C, F],
])


def fan() -> CellTopology:
    return CellTopology.from_arrays(FAN_CELLS, FAN_X)


def _gmsh_topology(distort: bool) -> CellTopology:
    dolfinx = pytest.importorskip("dolfinx")  # noqa: F841

    from needle_dolfinx import compat
    from needle_dolfinx.geometry.tissue_mesh import BlockGeometry, build_tissue_mesh
    geom = BlockGeometry(width=W, height=H, x_contact=XC, h=0.004, h_path=0.001, theta_deg=60)
    msh = build_tissue_mesh(geom).mesh
    topo = CellTopology.from_space(compat.vector_space(msh))
    if not distort:
        return topo
    X = topo.X.copy()
    e = np.concatenate([topo.cells[:, [0, 1]], topo.cells[:, [1, 2]], topo.cells[:, [2, 0]]])
    le = np.linalg.norm(X[e[:, 0]] - X[e[:, 1]], axis=1)
    hv = np.full(len(X), np.inf)
    np.minimum.at(hv, e[:, 0], le)
    np.minimum.at(hv, e[:, 1], le)
    inner = (X[:, 0] > 1e-12) & (X[:, 0] < W - 1e-12) & (X[:, 1] > 1e-12) & (X[:, 1] < H - 1e-12)
    rng = np.random.default_rng(7)
    ang = rng.uniform(0, 2 * np.pi, len(X))
    r = 0.25 * hv * rng.uniform(0, 1, len(X))
    X[inner] += (r[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))[inner]
    return CellTopology.from_arrays(topo.cells, X)


_MESHES = {}


def mesh(name: str) -> CellTopology:
    """Meshes built once per module (a cache, as function fixtures don't mix with @given)."""
    if name not in _MESHES:
        _MESHES[name] = {
            "grid_right": lambda: grid(8, "right"),
            "grid_left": lambda: grid(8, "left"),
            "gmsh": lambda: _gmsh_topology(False),
            "gmsh_distorted": lambda: _gmsh_topology(True),
        }[name]()
    return _MESHES[name]


def nc_of(topo: CellTopology) -> int:
    return int(np.argmin(np.hypot(topo.X[:, 0] - XC, topo.X[:, 1] - H)))


def axis(theta_deg: float) -> np.ndarray:
    th = np.radians(theta_deg)
    return np.array([np.cos(th), -np.sin(th)])


def t_exit(theta_deg: float) -> float:
    """Where the line from (XC, H) leaves the W x H block (by hand geometry)."""
    th = np.radians(theta_deg)
    t = H / np.sin(th)
    if np.cos(th) > 1e-12:
        t = min(t, (W - XC) / np.cos(th))
    return t


# ---------------------------------------------------------------------- independent checks
def clip_segment(X, cells, o, n, t0, t1):
    """(t_lo, t_hi) of the segment o + t n, t in [t0, t1], inside each closed triangle."""
    P = X[cells]  # (nc, 3, 2)
    lo = np.full(len(cells), t0)
    hi = np.full(len(cells), t1)
    for e in range(3):
        a, b = P[:, e], P[:, (e + 1) % 3]
        Ed = b - a
        # inside: cross(E, p - a) >= 0, p = o + t n  ->  c0 + t c1 >= 0
        c0 = Ed[:, 0] * (o[1] - a[:, 1]) - Ed[:, 1] * (o[0] - a[:, 0])
        c1 = Ed[:, 0] * n[1] - Ed[:, 1] * n[0]
        slack = 1e-12 * np.hypot(Ed[:, 0], Ed[:, 1]) * W  # on-the-edge counts as inside
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = -(c0 + slack) / c1
        pos, neg = c1 > 0, c1 < 0
        lo[pos] = np.maximum(lo[pos], tt[pos])
        hi[neg] = np.minimum(hi[neg], tt[neg])
        par = c1 == 0
        out = par & (c0 < -slack)
        lo[out], hi[out] = np.inf, -np.inf
    return lo, hi


def ratio_points(X, cell, ratios):
    """Points encoded by a ratio vector on the cell's edges (eq. 11)."""
    P = X[cell]
    return [(1 - r) * P[e] + r * P[(e + 1) % 3] for e, r in enumerate(ratios) if r >= 0]


def line_dist(p, o, n):
    d = p - o
    return abs(n[0] * d[1] - n[1] * d[0])


def check_shaft_ratios(topo, X, ch, o, n):
    """Eq. 10 invariants; the shaft regions' ratio points lie on the line in X."""
    r = ch.ratios
    assert np.all(((r >= 0) & (r <= 1)) | (r == -1)), r
    cnt = np.sum(r >= 0, axis=1)
    assert np.all(cnt[:-1] == 2) and cnt[-1] == 1, r  # LR_T: its entry only
    for lr, rr in zip(ch.regions, r):
        assert np.array_equal(lr.ratios, rr)
    P = X[topo.cells[ch.cells]]  # (R, 3, 2)
    Q = (1 - r)[..., None] * P + r[..., None] * P[:, [1, 2, 0]]  # the point on each edge
    mask = r >= 0
    mask[-1] = False
    d = Q[mask] - o
    assert np.all(np.abs(n[0] * d[:, 1] - n[1] * d[:, 0]) < 1e-12 * W)


# ---------------------------------------------------------------------- ratio vector
def test_ratio_vector_by_hand():
    cell = [10, 11, 12]  # P_i, P_j, P_m
    # Fig. 6b double-edge: on P_jP_m at 0.25 (written backwards on 12 -> 11) and P_mP_i
    assert ratio_vector(cell, EdgePoint(12, 11, 0.75), EdgePoint(12, 10, 0.4)).tolist() == \
        [-1, 0.25, 0.4]
    # Fig. 6a node-edge: vertex P_i (ratio 0 on its outgoing edge P_iP_j), exit on P_jP_m
    assert ratio_vector(cell, EdgePoint(10, 12, 0.0), EdgePoint(11, 12, 0.3)).tolist() == \
        [0.0, 0.3, -1]
    # along edge P_iP_j: vertex P_i then vertex P_j (P_j written as s = 1 on 10 -> 11)
    assert ratio_vector(cell, EdgePoint(10, 11, 0.0), EdgePoint(10, 11, 1.0)).tolist() == \
        [0.0, 0.0, -1]
    assert ratio_vector(cell, EdgePoint(11, 12, 0.5), None).tolist() == [-1, 0.5, -1]
    with pytest.raises(ValueError):
        ratio_vector(cell, EdgePoint(10, 11, 0.2), EdgePoint(11, 10, 0.1))


# ---------------------------------------------------------------------- hand meshes
def test_fan_vertical_along_edges_and_through_vertex():
    topo = fan()
    o, n = FAN_X[M], np.array([0.0, -1.0])
    ch = RegionChain(topo, o, n, M)
    assert ch.update(topo.X, 1.8)  # tip at (0.5, -0.8)
    # The needle runs along M-E, E-F, F-K; each stretch lies on the edge between two
    # cells and either may hold it. Expected (cell, ratios) worked out by hand.
    first = {3: [-1, 0, 0], 4: [0, -1, 0]}  # T4 (B,M,E): M on M->E, E on E->B; T5 (M,A,E)
    second = {1: [0, -1, 0], 0: [-1, 0, 0]}  # T2 (F,C,E): E on E->F, F on F->C; T1 (D,F,E)
    third = {9: [-1, -1, 0], 6: [-1, -1, 0]}  # LR_T: K,C,F (F on F->K) or G,K,F (F on F->G)
    regs = ch.regions
    assert len(regs) == 3
    for lr, exp in zip(regs, (first, second, third)):
        assert lr.cell in exp
        cell = topo.cells[lr.cell].tolist()
        assert sorted(cell) == sorted(FAN_CELLS[lr.cell].tolist())
        # the ratio vector is in the cell's counterclockwise order; map it to FAN_CELLS'
        # order (all FAN cells are counterclockwise, so it is a rotation)
        k = cell.index(FAN_CELLS[lr.cell][0])
        rot = [lr.ratios[(k + i) % 3] for i in range(3)]
        assert rot == exp[lr.cell]
    assert np.allclose(ch.contact_lengths(topo.X, o + 1.8 * n), [0.5, 0.5, 0.8], rtol=1e-15)
    # LR_T's length runs to the tip given, not to where the last update put it
    assert np.allclose(ch.contact_lengths(topo.X, o + 1.7 * n), [0.5, 0.5, 0.7], rtol=1e-15)
    # retract past F and E: back to the first region, then out
    assert ch.update(topo.X, 0.7) and len(ch) == 2
    assert ch.update(topo.X, 0.3) and len(ch) == 1
    assert not ch.update(topo.X, 0.0) and len(ch) == 1  # tip exactly at N_C: still in
    assert ch.update(topo.X, -1e-9) and len(ch) == 0


def test_trace_through_a_vertex_strictly():
    """45 deg on the 'right' grid: corner to corner of each square, across its diagonal."""
    topo = mesh("grid_right")
    h = W / 8
    nc = nc_of(topo)
    o, n = topo.X[nc], axis(45)
    depth = 2.75 * h * np.sqrt(2)  # 5.5 half-diagonals: the tip inside the 6th cell
    xs = trace(topo, topo.X, o, n, 0.0, -1, depth, start_vertex=nc)
    assert len(xs) == 6
    for i, cr in enumerate(xs):
        # entries alternate: a vertex on the line, the midpoint of a square's diagonal
        assert np.allclose(cr.entry.position(topo.X), o + n * (i * h * np.sqrt(2) / 2), atol=1e-15)
        if i % 2 == 0:
            assert cr.entry.s == 0.0
        else:
            assert cr.entry.s == pytest.approx(0.5, abs=1e-14)
        assert cr.t_in == pytest.approx(i * h * np.sqrt(2) / 2, abs=1e-15)
        assert cr.t_out == pytest.approx((i + 1) * h * np.sqrt(2) / 2, rel=1e-13)
        assert np.allclose(cr.exit.position(topo.X), o + n * cr.t_out, atol=1e-15)
    ch = RegionChain(topo, o, n, nc)
    ch.update(topo.X, depth)
    assert ch.cells.tolist() == [cr.cell for cr in xs]
    for lr in ch.regions[:-1]:
        assert sorted(r for r in lr.ratios if r >= 0) == pytest.approx([0.0, 0.5], abs=1e-14)
    assert np.allclose(ch.contact_lengths(topo.X, o + depth * n),
                       [h * np.sqrt(2) / 2] * 5 + [h * np.sqrt(2) / 4], rtol=1e-12)


@pytest.mark.parametrize("name,theta,length", [
    ("grid_left", 45, np.sqrt(2) * W / 8),  # along the diagonal edges
    ("grid_right", 90, W / 8),  # along the vertical edges
    ("grid_left", 90, W / 8),
])
def test_along_edges(name, theta, length):
    topo = mesh(name)
    nc = nc_of(topo)
    o, n = topo.X[nc], axis(theta)
    ch = RegionChain(topo, o, n, nc)
    depth = 3.5 * length  # 45 deg: the line leaves the block after 4 diagonals
    ch.update(topo.X, depth)
    assert len(ch) == 4
    for lr in ch.regions[:-1]:
        assert sorted(lr.ratios.tolist()) == [-1.0, 0.0, 0.0]
    assert np.allclose(ch.contact_lengths(topo.X, o + depth * n), [length] * 3 + [length / 2],
                       rtol=1e-12)


# ---------------------------------------------------------------------- ratios, general
@pytest.mark.parametrize("name", ["grid_right", "grid_left", "gmsh", "gmsh_distorted"])
@pytest.mark.parametrize("theta", [90, 60, 45])
@pytest.mark.parametrize("steps", [1, 97])
def test_ratios_reproduce_the_line(name, theta, steps):
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], axis(theta)
    depth = 0.9 * t_exit(theta)
    ch = RegionChain(topo, o, n, nc)
    for t in np.linspace(-1e-3, depth, steps + 1)[1:]:
        ch.update(X, t)
    check_shaft_ratios(topo, X, ch, o, n)
    # the ends of the regions' stretches, from the ratios, tile [0, depth] in order
    tip = o + depth * n
    ends = [ratio_points(X, topo.cells[lr.cell], lr.ratios) for lr in ch.regions[:-1]]
    lens = [np.linalg.norm(p[1] - p[0]) for p in ends]
    entry_T = ch.regions[-1].entry.position(X)
    assert sum(lens) + np.linalg.norm(tip - entry_T) == pytest.approx(depth, rel=1e-12)
    assert np.allclose(ch.contact_lengths(X, tip)[:-1], lens, rtol=1e-12, atol=1e-15)
    # the cells against an independent clip of the segment with every triangle
    lo, hi = clip_segment(X, topo.cells, o, n, 0.0, depth)
    crossed = set(np.nonzero(hi - lo > 1e-9 * W)[0].tolist())
    ok = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    with np.errstate(invalid="ignore"):  # inf - inf for cells the line misses
        mid = o[None] + 0.5 * np.where(ok, lo + hi, 0.0)[:, None] * n[None]
    lam = np.full((topo.num_cells, 3), -1.0)
    lam[ok] = barycentric(X, topo.cells, np.nonzero(ok)[0], mid[ok])
    interior = set(np.nonzero(ok & (hi - lo > 1e-9 * W) & (lam.min(1) > 1e-9))[0].tolist())
    cells = ch.cells.tolist()
    assert set(cells) <= crossed
    assert interior <= set(cells)
    assert sum(hi[c] - lo[c] for c in cells) == pytest.approx(depth, rel=1e-9)


def test_leaving_the_mesh_raises_one_line():
    topo = mesh("grid_right")
    nc = nc_of(topo)
    ch = RegionChain(topo, topo.X[nc], axis(60), nc)
    ch.update(topo.X, 0.5 * t_exit(60))
    with pytest.raises(ValueError) as err:
        ch.update(topo.X, 1.01 * t_exit(60))
    assert "leaves" in str(err.value) and "\n" not in str(err.value)
    ch2 = RegionChain(topo, topo.X[nc], np.array([0.0, 1.0]), nc)  # pointing out
    with pytest.raises(ValueError):
        ch2.update(topo.X, 0.01)


# ---------------------------------------------------------------------- frozen ratios
def test_ratios_frozen_and_lengths_follow_deformation():
    topo = mesh("gmsh")
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], axis(60)
    ch = RegionChain(topo, o, n, nc)
    for t in np.linspace(0.0, 0.02, 50):
        ch.update(X, t)
    R0 = len(ch)
    frozen = ch.ratios[:-1].copy()
    cells0 = ch.cells.copy()
    # a small smooth displacement: nodes leave the line, the tip cell stays the same
    u = 0.05 * topo.h_min * np.stack([np.sin(40 * X[:, 1]), np.cos(30 * X[:, 0])], 1)
    x = X + u
    ch.update(x, 0.02)
    assert len(ch) == R0 and np.array_equal(ch.cells, cells0)
    assert np.array_equal(ch.ratios[:-1], frozen)
    # eq. 11 by hand from the frozen ratios and the current coordinates
    tip = o + 0.02 * n
    lens = [np.linalg.norm(np.subtract(*ratio_points(x, topo.cells[c], r)))
            for c, r in zip(cells0[:-1], frozen)]
    got = ch.contact_lengths(x, tip)
    assert np.allclose(got[:-1], lens, rtol=1e-12)
    assert not np.allclose(got[:-1], ch.contact_lengths(X, tip)[:-1], rtol=1e-6)
    # further insertion in the deformed state: the new ends come from the CURRENT
    # coordinates, on the parallel to the axis through LR_T's entry point as it is now
    a = ch.regions[-1].entry.position(x)
    ch.update(x, 0.03)
    assert len(ch) > R0
    assert np.array_equal(ch.ratios[:R0 - 1], frozen)
    for lr in ch.regions[R0 - 1:-1]:
        assert line_dist(lr.exit.position(x), a, n) < 1e-12 * W
    for lr in ch.regions[R0:]:
        assert line_dist(lr.entry.position(x), a, n) < 1e-12 * W
    assert line_dist(a, o, n) > 1e-3 * topo.h_min  # (so the test tells the lines apart)


@pytest.mark.parametrize("name", ["grid_left", "gmsh"])
def test_chain_follows_tissue_moved_sideways(name):
    """Nodes drifted off the needle (no shaft constraint): the chain goes on from LR_T.

    Translating the tissue sideways by δ after a first insertion must give the same
    regions as inserting into the translated tissue on the translated line from the start,
    though the fixed needle line now misses the tip cell's corner at N_C.
    """
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], axis(45)
    ch = RegionChain(topo, o, n, nc)
    ch.update(X, 0.1 * topo.h_min)  # LR_T entered at the vertex N_C
    assert len(ch) == 1
    shift = 0.3 * topo.h_min * np.array([-n[1], n[0]])  # sideways
    x = X + shift
    for t in np.linspace(0.1 * topo.h_min, 0.03, 40):
        ch.update(x, t)
    ref = RegionChain(topo, o + shift, n, nc)
    for t in np.linspace(0.1 * topo.h_min, 0.03, 40):
        ref.update(x, t)
    assert ch.cells.tolist() == ref.cells.tolist()
    assert np.allclose(ch.ratios, ref.ratios, atol=1e-12)
    for lr in ch.regions[:-1]:
        assert line_dist(lr.exit.position(x), o + shift, n) < 1e-12 * W


# ---------------------------------------------------------------------- chain invariants
def _positions(X, eps):
    a, b, s = (np.array(v) for v in zip(*eps))
    return (1 - s)[:, None] * X[a.astype(int)] + s[:, None] * X[b.astype(int)]


def check_chain(topo, X, ch, o, n, nc, t):
    R = len(ch)
    if t < 0:
        assert R == 0
        return
    if t > 0:
        assert R > 0
    if R == 0:
        return
    cells = ch.cells
    assert len(set(cells.tolist())) == R  # no cell twice
    assert nc in topo.cells[cells[0]]
    regs = ch.regions
    entries = _positions(X, [lr.entry for lr in regs])
    assert np.array_equal(entries[0], X[nc])
    tip = o + t * n
    if R > 1:
        exits = _positions(X, [lr.exit for lr in regs[:-1]])
        assert np.allclose(exits, entries[1:], rtol=0, atol=1e-15)  # shared points
        # ... on the boundary of both cells: a connected chain
        for cs in (cells[:-1], cells[1:]):
            lam = barycentric(X, topo.cells, cs, entries[1:])
            assert np.all(lam.min(1) > -1e-9) and np.all(lam.min(1) < 1e-9)
    else:
        exits = np.zeros((0, 2))
    assert barycentric(X, topo.cells, cells[-1], tip).min() > -1e-9  # LR_T holds the tip
    # load arrays: ends reproduce entry, exit and tip; nodes are the cell's
    nodes, w = ch.nodes, ch.weights
    assert nodes.shape == (R, 2, 3) and w.shape == (R, 2, 3)
    assert np.allclose(w.sum(-1), 1.0, atol=1e-12)
    own = topo.cells[cells]  # (R, 3)
    assert np.all((nodes[..., None] == own[:, None, None, :]).any(-1))
    ends = np.einsum("rek,rekd->red", w, X[nodes])
    assert np.allclose(ends[:, 0], entries, rtol=0, atol=1e-15)
    assert np.allclose(ends[:-1, 1], exits, rtol=0, atol=1e-15)
    assert np.allclose(ends[-1, 1], tip, rtol=0, atol=1e-15)
    check_shaft_ratios(topo, X, ch, o, n)
    lens = ch.contact_lengths(X, tip)
    assert abs(lens.sum() - t) <= 1e-12 * t + 1e-17


_moves = st.lists(st.one_of(st.just(0.0), st.floats(0.0, 3.0), st.floats(-3.0, 0.0),
                            st.floats(5.0, 25.0)), min_size=1, max_size=30)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["grid_right", "grid_left", "gmsh", "gmsh_distorted"])
@pytest.mark.parametrize("theta", [90, 60, 45])
@given(moves=_moves)
@settings(max_examples=60, deadline=None)
def test_chain_invariants(name, theta, moves):
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], axis(theta)
    ch = RegionChain(topo, o, n, nc)
    step = 0.5 * (W / 8 if name.startswith("grid") else 0.002)
    t_hi = 0.95 * t_exit(theta)
    t = -step
    ch.update(X, t)
    assert len(ch) == 0
    prev_cells, prev_ratios = [], np.zeros((0, 3))
    for m in moves + [-1e9]:  # ... and finally all the way out
        t = float(np.clip(t + m * step, -step, t_hi))
        changed = ch.update(X, t)
        check_chain(topo, X, ch, o, n, nc, t)
        cells = ch.cells.tolist()
        assert changed == (cells != prev_cells)
        # shaft regions that stayed shaft regions kept their ratios exactly
        k = min(len(prev_cells), len(cells)) - 1
        if k > 0:
            assert cells[:k] == prev_cells[:k]
            assert np.array_equal(ch.ratios[:k], prev_ratios[:k])
        prev_cells, prev_ratios = cells, ch.ratios.copy()
    assert len(ch) == 0  # withdrawn


def test_reinsertion_reproduces_the_chain():
    topo = mesh("gmsh_distorted")
    nc = nc_of(topo)
    o, n = topo.X[nc], axis(60)
    ch = RegionChain(topo, o, n, nc)
    ch.update(topo.X, 0.03)
    cells, ratios = ch.cells.copy(), ch.ratios.copy()
    ch.update(topo.X, -0.001)
    assert len(ch) == 0
    ch.update(topo.X, 0.03)
    assert np.array_equal(ch.cells, cells) and np.allclose(ch.ratios, ratios, atol=1e-15)


def test_bending_path_back_across_the_tip_regions_entry_edge():
    """A bending needle's tip (``follow``) crosses a grid diagonal at a small angle and then,
    still ahead of that crossing along its tangent, ends on the diagonal's other side, in
    the previous region's cell: the tip region there has zero length, so it is dropped and
    the previous region holds the tip again (expected by hand: the upper-left triangle of
    the square below N_C, one region from N_C to the tip); the next step crosses again."""
    topo = mesh("grid_right")
    X = topo.X
    nc = nc_of(topo)
    ch = RegionChain(topo, X[nc], axis(90.0), nc)
    down = np.array([0.0, -1.0])
    upper_left = [c for c in range(len(topo.cells)) if set(topo.cells[c]) == {
        int(np.argmin(np.hypot(X[:, 0] - a, X[:, 1] - b))) for a, b in ((0.04, 0.07), (0.05, 0.08), (0.04, 0.08))}]
    p1 = np.array([0.045, 0.0745])  # just past the diagonal y - 0.07 = x - 0.04
    ch.follow(X, p1, down)
    assert len(ch) == 2 and ch.cells[0] == upper_left[0]
    q = ch.regions[-1].entry.position(X)  # where the chord crossed the diagonal, by hand:
    assert np.allclose(q, [0.04 + 0.005 / 1.05, 0.07 + 0.005 / 1.05], rtol=0, atol=1e-15)
    p2 = q + np.array([-0.003, -0.0029])  # ahead of q along -y, above the diagonal
    assert (q - p2) @ down < 0.0 and (p2[1] - 0.07) > (p2[0] - 0.04)
    refolds = ch.num_refolds
    assert ch.follow(X, p2, down)
    assert ch.cells.tolist() == upper_left and ch.num_refolds == refolds + 1
    assert ch.regions[0].entry.key == ("v", nc)
    assert barycentric(X, topo.cells, ch.cells[-1], p2).min() > -1e-12
    assert ch.contact_lengths(X, p2) == pytest.approx([np.linalg.norm(p2 - X[nc])], rel=1e-14)
    p3 = p2 + np.array([0.0, -0.001])  # on down: across the diagonal again
    ch.follow(X, p3, down)
    assert len(ch) == 2 and ch.cells[0] == upper_left[0]
    assert barycentric(X, topo.cells, ch.cells[-1], p3).min() > -1e-12
    assert ch.contact_lengths(X, p3).sum() == pytest.approx(np.linalg.norm(p3 - X[nc]), rel=1e-12)

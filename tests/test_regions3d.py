"""The needle line's trace through tetrahedra and the 3D region chain (eqs. 8, 11).

Expected values come from hand geometry (a structured box whose edges the needle runs
along) and from an independent clipping of the needle segment against every tetrahedron
(Liang-Barsky on its four half-spaces), never from the code under test.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.geometry.tip import barycentric
from needle_dolfinx.geometry.tip3d import MeshPoint, trace3d
from needle_dolfinx.geometry.topology import CellTopology
from needle_dolfinx.geometry.tissue_box import BoxGeometry, needle_axis

L = 0.08
GEOM_V = BoxGeometry(h=0.012, h_path=0.003)
GEOM_O = BoxGeometry(h=0.012, h_path=0.003, theta_deg=30.0, phi_deg=30.0)


# ---------------------------------------------------------------------- meshes
def kuhn_box(N: int) -> CellTopology:
    """L^3 box of N^3 cubes, each split into the 6 tetrahedra around its main diagonal."""
    xs = np.linspace(0.0, L, N + 1)
    X = np.array([[a, b, c] for c in xs for b in xs for a in xs])

    def vid(i, j, k):
        return i + (N + 1) * (j + (N + 1) * k)

    cells = []
    perms = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
    for k in range(N):
        for j in range(N):
            for i in range(N):
                for p in perms:
                    v = [i, j, k]
                    path = [vid(*v)]
                    for ax in p:
                        v[ax] += 1
                        path.append(vid(*v))
                    cells.append(path)
    return CellTopology.from_arrays(np.array(cells), X)


def _gmsh_topology(geom: BoxGeometry, distort: bool) -> CellTopology:
    pytest.importorskip("dolfinx")
    from mpi4py import MPI

    from needle_dolfinx import compat
    from needle_dolfinx.geometry.tissue_box import build_tissue_box
    msh = build_tissue_box(geom, comm=MPI.COMM_SELF).mesh
    topo = CellTopology.from_space(compat.vector_space(msh))
    if not distort:
        return topo
    X = topo.X.copy()
    ii, jj = np.triu_indices(4, 1)
    e = np.concatenate([topo.cells[:, [i, j]] for i, j in zip(ii, jj)])
    le = np.linalg.norm(X[e[:, 0]] - X[e[:, 1]], axis=1)
    hv = np.full(len(X), np.inf)
    np.minimum.at(hv, e[:, 0], le)
    np.minimum.at(hv, e[:, 1], le)
    inner = np.all((X > 1e-12) & (X < L - 1e-12), axis=1)
    rng = np.random.default_rng(7)
    d = rng.normal(size=X.shape)
    d *= (0.2 * hv * rng.uniform(0, 1, len(X)) / np.linalg.norm(d, axis=1))[:, None]
    X[inner] += d[inner]
    return CellTopology.from_arrays(topo.cells, X)


_MESHES = {}


def mesh(name: str) -> CellTopology:
    """Meshes built once per module (a cache, as function fixtures don't mix with @given)."""
    if name not in _MESHES:
        _MESHES[name] = {
            "kuhn": lambda: kuhn_box(6),
            "gmsh_vertical": lambda: _gmsh_topology(GEOM_V, True),
            "gmsh_oblique": lambda: _gmsh_topology(GEOM_O, True),
        }[name]()
    return _MESHES[name]


def nc_of(topo: CellTopology) -> int:
    return int(np.argmin(np.linalg.norm(topo.X - [0.04, 0.04, L], axis=1)))


def t_exit(o: np.ndarray, n: np.ndarray) -> float:
    """Where the line from o leaves the L^3 box (by hand geometry)."""
    t = np.inf
    for k in range(3):
        if n[k] > 1e-15:
            t = min(t, (L - o[k]) / n[k])
        elif n[k] < -1e-15:
            t = min(t, -o[k] / n[k])
    return t


# ---------------------------------------------------------------------- independent checks
def clip_segment(X, cells, o, n, t0, t1):
    """(t_lo, t_hi) of the segment o + t n, t in [t0, t1], inside each closed tetrahedron."""
    P = X[cells]  # (nc, 4, 3)
    lo = np.full(len(cells), float(t0))
    hi = np.full(len(cells), float(t1))
    for f in range(4):
        others = [k for k in range(4) if k != f]
        a, b, c = P[:, others[0]], P[:, others[1]], P[:, others[2]]
        nrm = np.cross(b - a, c - a)
        # orient the normal towards vertex f (inside)
        sgn = np.sign(np.einsum("ij,ij->i", nrm, P[:, f] - a))
        nrm *= sgn[:, None]
        c0 = np.einsum("ij,ij->i", nrm, o - a)  # inside: c0 + t c1 >= 0
        c1 = nrm @ n
        slack = 1e-12 * np.linalg.norm(nrm, axis=1) * L
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = -(c0 + slack) / c1
        pos, neg = c1 > 0, c1 < 0
        lo[pos] = np.maximum(lo[pos], tt[pos])
        hi[neg] = np.minimum(hi[neg], tt[neg])
        out = (c1 == 0) & (c0 < -slack)
        lo[out], hi[out] = np.inf, -np.inf
    return lo, hi


def _dist_to_line(p, o, n):
    r = np.atleast_2d(p) - o
    return np.linalg.norm(r - np.outer(r @ n, n), axis=1)


def check_chain(topo, x, ch, o, n, nc, t):
    """Structural invariants of the chain in the configuration ``x``."""
    R = len(ch)
    if R == 0:
        return
    cells = ch.cells
    assert len(set(cells.tolist())) == R  # no cell twice
    assert nc in topo.cells[cells[0]]
    regs = ch.regions
    assert regs[0].entry == MeshPoint((nc,), (1.0,))
    for lr in regs:
        for p in (lr.entry, lr.exit):
            if p is None:
                continue
            assert list(p.blocks) == sorted(p.blocks) and 1 <= len(p.blocks) <= 3
            assert set(p.blocks) <= set(topo.cells[lr.cell].tolist())
            assert all(w > 0.0 for w in p.weights) and abs(sum(p.weights) - 1.0) < 1e-14
    # every entry point is the previous region's exit: the same point, the same key
    for a, b in zip(regs[:-1], regs[1:]):
        assert a.exit == b.entry and a.exit.key == b.entry.key
    entries = np.array([lr.entry.position(x) for lr in regs])
    if R > 1:
        for cs in (cells[:-1], cells[1:]):  # on the boundary of both cells
            lam = barycentric(x, topo.cells, cs, entries[1:])
            assert np.all(lam.min(1) > -1e-9) and np.all(lam.min(1) < 1e-9)
    # load arrays: ends reproduce entries, exits and the tip
    nodes, w = ch.nodes, ch.weights
    assert nodes.shape == (R, 2, 4) and w.shape == (R, 2, 4)
    assert np.array_equal(nodes[:, 0], topo.cells[cells])
    assert np.array_equal(nodes[:, 1], topo.cells[cells])
    assert np.allclose(w.sum(-1), 1.0, atol=1e-12)
    ends = np.einsum("rek,rekd->red", w, x[nodes])
    assert np.allclose(ends[:, 0], entries, rtol=0, atol=1e-15)
    if R > 1:
        exits = np.array([lr.exit.position(x) for lr in regs[:-1]])
        assert np.allclose(ends[:-1, 1], exits, rtol=0, atol=1e-15)
    assert np.allclose(ends[-1, 1], o + t * n, rtol=0, atol=1e-15)  # tip weights, current


def check_on_line_and_travel(topo, X, ch, o, n, nc, t):
    """In the undeformed mesh: the points are on the line and the lengths sum to the travel."""
    if len(ch) == 0:
        return
    pts = [lr.entry.position(X) for lr in ch.regions]
    assert _dist_to_line(np.array(pts), o, n).max() < 1e-12 * L
    lens = ch.contact_lengths(X, o + t * n)
    assert lens.sum() == pytest.approx(t, rel=1e-12, abs=1e-17)
    if t == 0.0:  # the tip at N_C: one region, no travel to compare cells with
        assert len(ch) == 1
        return
    # the cells against the independent clip of the segment with every tetrahedron
    lo, hi = clip_segment(X, topo.cells, o, n, 0.0, t)
    cells = ch.cells.tolist()
    thr = 1e-9 * min(t, L)  # a positive length, also for a tip just below N_C
    crossed = set(np.nonzero(hi - lo > thr)[0].tolist())
    assert set(cells) <= crossed
    ok = np.isfinite(lo) & np.isfinite(hi) & (hi - lo > thr)
    with np.errstate(invalid="ignore"):  # inf - inf for cells the line misses
        mid = o[None] + 0.5 * np.where(ok, lo + hi, 0.0)[:, None] * n[None]
    lam = np.full((topo.num_cells, 4), -1.0)
    lam[ok] = barycentric(X, topo.cells, np.nonzero(ok)[0], mid[ok])
    interior = set(np.nonzero(ok & (lam.min(1) > 1e-9))[0].tolist())
    assert interior <= set(cells)
    assert sum(hi[c] - lo[c] for c in cells) == pytest.approx(t, rel=1e-9)


# ---------------------------------------------------------------------- hand cases
def test_vertical_along_edges_of_a_structured_box():
    """A vertical needle from a grid vertex runs along vertical edges: vertex to vertex."""
    topo = mesh("kuhn")
    nc = nc_of(topo)
    h = L / 6
    o, n = topo.X[nc], np.array([0.0, 0.0, -1.0])
    ch = RegionChain(topo, o, n, nc)
    assert ch.update(topo.X, 2.5 * h)
    assert len(ch) == 3
    for i, lr in enumerate(ch.regions):
        assert lr.entry.kind == "vertex"
        assert np.allclose(lr.entry.position(topo.X), o + i * h * n, atol=1e-15)
    assert np.allclose(ch.contact_lengths(topo.X, o + 2.5 * h * n), [h, h, 0.5 * h], rtol=1e-12)
    assert not ch.update(topo.X, 2.6 * h)
    assert ch.update(topo.X, 1.5 * h) and len(ch) == 2
    assert ch.update(topo.X, 0.5 * h) and len(ch) == 1
    assert not ch.update(topo.X, 0.0) and len(ch) == 1  # tip exactly at N_C: still in
    assert ch.update(topo.X, -1e-9) and len(ch) == 0


def test_diagonal_through_edges_and_faces():
    """Along a cube's main diagonal (an edge of all six tetrahedra) and across faces."""
    topo = mesh("kuhn")
    nc = nc_of(topo)
    h = L / 6
    # the main diagonals of the Kuhn cubes run +x +y +z; from the top vertex go -x -y -z
    n = -np.ones(3) / np.sqrt(3.0)
    o = topo.X[nc]
    xs = trace3d(topo, topo.X, o, n, 0.0, -1, 2.5 * np.sqrt(3) * h, start_vertex=nc)
    assert [c.entry.kind for c in xs] == ["vertex"] * 3
    assert np.allclose([c.t_out for c in xs], np.sqrt(3) * h * np.arange(1, 4), rtol=1e-12)
    # an oblique line through the middle of a face of the grid: face crossings only
    n2 = needle_axis(20.0, 10.0)
    o2 = topo.X[nc]
    ch = RegionChain(topo, o2, n2, nc)
    ch.update(topo.X, 0.03)
    kinds = [p.kind for p in ch.entry_points]
    assert kinds[0] == "vertex" and "face" in kinds
    check_chain(topo, topo.X, ch, o2, n2, nc, 0.03)
    check_on_line_and_travel(topo, topo.X, ch, o2, n2, nc, 0.03)


def test_leaving_the_mesh_raises_one_line():
    topo = mesh("kuhn")
    nc = nc_of(topo)
    n = needle_axis(40.0, 0.0)
    ch = RegionChain(topo, topo.X[nc], n, nc)
    te = t_exit(topo.X[nc], n)
    ch.update(topo.X, 0.5 * te)
    with pytest.raises(ValueError) as err:
        ch.update(topo.X, 1.01 * te)
    assert "leaves" in str(err.value) and "\n" not in str(err.value)
    up = RegionChain(topo, topo.X[nc], np.array([0.0, 0.0, 1.0]), nc)  # pointing out
    with pytest.raises(ValueError):
        up.update(topo.X, 0.01)


@pytest.mark.parametrize("name", ["gmsh_vertical", "gmsh_oblique", "kuhn"])
@pytest.mark.parametrize("steps", [1, 101])
def test_lengths_sum_to_the_travel(name, steps):
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    n = GEOM_O.axis if name == "gmsh_oblique" else (needle_axis(25.0, 60.0) if name == "kuhn"
                                                   else GEOM_V.axis)
    o = X[nc]
    depth = 0.9 * t_exit(o, n)
    ch = RegionChain(topo, o, n, nc)
    for t in np.linspace(-1e-3, depth, steps + 1)[1:]:
        ch.update(X, t)
    check_chain(topo, X, ch, o, n, nc, depth)
    check_on_line_and_travel(topo, X, ch, o, n, nc, depth)


def test_weights_frozen_and_lengths_follow_deformation():
    topo = mesh("gmsh_oblique")
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], GEOM_O.axis
    ch = RegionChain(topo, o, n, nc)
    for t in np.linspace(0.0, 0.02, 40):
        ch.update(X, t)
    R0 = len(ch)
    frozen = ch.weights[:-1].copy()
    pts = ch.entry_points
    u = 0.05 * topo.h_min * np.stack([np.sin(40 * X[:, 1]), np.cos(30 * X[:, 0]),
                                      np.sin(25 * X[:, 2])], 1)
    x = X + u
    ch.update(x, 0.02)
    assert len(ch) == R0 and ch.entry_points == pts
    assert np.array_equal(ch.weights[:-1], frozen)
    # eq. 11 by hand from the frozen points and the current coordinates
    ends = [(lr.entry.position(x), lr.exit.position(x)) for lr in ch.regions[:-1]]
    got = ch.contact_lengths(x, o + 0.02 * n)
    assert np.allclose(got[:-1], [np.linalg.norm(b - a) for a, b in ends], rtol=1e-12)
    assert not np.allclose(got[:-1], ch.contact_lengths(X, o + 0.02 * n)[:-1], rtol=1e-6)
    # further insertion in the deformed state: the new points are on the parallel to the
    # axis through LR_T's entry point as it is now
    a = ch.regions[-1].entry.position(x)
    ch.update(x, 0.03)
    assert len(ch) > R0
    assert np.array_equal(ch.weights[:R0 - 1], frozen)
    new = np.array([lr.entry.position(x) for lr in ch.regions[R0:]])
    assert _dist_to_line(new, a, n).max() < 1e-12 * L
    assert _dist_to_line(a, o, n)[0] > 1e-3 * topo.h_min  # (so the test tells the lines apart)


# ---------------------------------------------------------------------- chain invariants
_STEPS = st.one_of(st.just(0.0), st.floats(0.0, 3.0), st.floats(-3.0, 0.0), st.floats(5.0, 25.0))
_MOVE = st.one_of(st.tuples(st.just("move"), _STEPS),
                  st.tuples(st.just("shake"), st.integers(0, 2**31 - 1)))
_MOVES = st.lists(_MOVE, min_size=4, max_size=25)


def smooth_displacement(X, amplitude, seed):
    """A random smooth displacement field: three random Fourier modes per component with
    wavelengths of 20-80 mm, largest nodal value ``amplitude`` (tissue moves smoothly;
    independent noise per node would rotate the faces along the needle at random)."""
    rng = np.random.default_rng(seed)
    u = np.zeros_like(X)
    for d in range(3):
        for _ in range(3):
            k = rng.uniform(2 * np.pi / 0.08, 2 * np.pi / 0.02, 3) * rng.choice([-1, 1], 3)
            u[:, d] += rng.uniform(-1, 1) * np.sin(X @ k + rng.uniform(0, 2 * np.pi))
    return amplitude * u / np.abs(u).max()


def _run_moves(name, n, moves, shake):
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    o = X[nc]
    ch = RegionChain(topo, o, n, nc)
    step = 0.0015
    t_hi = 0.9 * t_exit(o, n)
    t = -step
    x = X
    ch.update(x, t)
    assert len(ch) == 0
    prev_pts, prev_w, prev_cells = [], np.zeros((0, 2, 4)), []
    for kind, val in moves + [("move", -1e9)]:  # ... and finally all the way out
        if kind == "shake":
            if not shake:
                continue
            x = X + smooth_displacement(X, 0.02 * topo.h_min, val)
        else:
            t = float(np.clip(t + val * step, -step, t_hi))
        a = ch.regions[-1].entry.position(x) if len(ch) else x[nc]
        R_before = len(ch)
        refolds_before = ch.num_refolds
        changed = ch.update(x, t)
        check_chain(topo, x, ch, o, n, nc, t)
        if x is X:
            check_on_line_and_travel(topo, X, ch, o, n, nc, max(t, 0.0))
        pts = ch.entry_points
        assert changed == (pts != prev_pts or ch.cells.tolist() != prev_cells)
        # regions that stayed shaft regions kept their points and weights exactly (each
        # refold re-traces the last shaft region: one fewer)
        refolds = ch.num_refolds - refolds_before
        k = min(len(prev_pts), len(pts)) - 1 - refolds
        if k > 0:
            assert pts[:k] == prev_pts[:k] and ch.cells.tolist()[:k] == prev_cells[:k]
            assert np.array_equal(ch.weights[:k], prev_w[:k])
        # the points found by this update lie on the parallel to n through LR_T's entry
        if len(ch) > R_before and R_before > 0 and ch.num_refolds == refolds_before:
            new = np.array([lr.entry.position(x) for lr in ch.regions[R_before:]])
            assert _dist_to_line(new, a, n).max() < 1e-12 * L
        prev_pts, prev_w, prev_cells = pts, ch.weights.copy(), ch.cells.tolist()
    assert len(ch) == 0  # withdrawn


@pytest.mark.parametrize("name,axis", [("gmsh_vertical", GEOM_V.axis),
                                       ("gmsh_oblique", GEOM_O.axis),
                                       ("kuhn", np.array([0.0, 0.0, -1.0])),
                                       ("kuhn", needle_axis(30.0, 30.0))])
@given(moves=_MOVES)
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.data_too_large, HealthCheck.too_slow])
def test_chain_invariants(name, axis, moves):
    """Insert, hold and retract in the undeformed mesh: every invariant, and the lengths
    sum to the travel to 1e-12."""
    _run_moves(name, axis, moves, shake=False)


@pytest.mark.parametrize("name,axis", [("gmsh_vertical", GEOM_V.axis),
                                       ("gmsh_oblique", GEOM_O.axis),
                                       ("kuhn", np.array([0.0, 0.0, -1.0])),
                                       ("kuhn", needle_axis(45.0, 0.0))])
@given(moves=_MOVES)
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.data_too_large, HealthCheck.too_slow])
def test_chain_invariants_with_node_motion(name, axis, moves):
    """The same with random small node displacements between the moves."""
    _run_moves(name, axis, moves, shake=True)


def test_reinsertion_reproduces_the_chain():
    topo = mesh("gmsh_oblique")
    nc = nc_of(topo)
    o, n = topo.X[nc], GEOM_O.axis
    ch = RegionChain(topo, o, n, nc)
    ch.update(topo.X, 0.03)
    cells, pts = ch.cells.copy(), ch.entry_points
    ch.update(topo.X, -0.001)
    assert len(ch) == 0
    ch.update(topo.X, 0.03)
    assert np.array_equal(ch.cells, cells) and ch.entry_points == pts


# ---------------------------------------------------------------------- degenerate motion
def test_tip_region_moves_around_its_entry_edge():
    """A 45° line through the midpoint of a grid diagonal (an edge): after the tissue
    moves, the parallel through that frozen edge point only touches LR_T's cell there and
    goes on through another cell of the edge's star, which becomes LR_T (same entry)."""
    topo = mesh("kuhn")
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], needle_axis(45.0, 0.0)
    ch = RegionChain(topo, o, n, nc)
    ch.update(X, 0.0105)
    entry = ch.regions[-1].entry
    assert entry.kind == "edge" and entry.weights == pytest.approx((0.5, 0.5), abs=1e-14)
    before = ch.cells.tolist()
    x = X + smooth_displacement(X, 0.02 * topo.h_min, 1)
    assert ch.update(x, 0.0105)  # the cells changed
    assert ch.cells.tolist()[0] == before[0] and ch.cells.tolist()[1] != before[1]
    assert ch.regions[-1].entry == entry and ch.num_refolds == 0
    check_chain(topo, x, ch, o, n, nc, 0.0105)


def test_refold_drops_the_tip_region():
    """A vertical line passing near a vertex through thin fans of cells: the tissue moves
    so that the faces at LR_T's entry turn past the axis and the line beyond that entry
    goes back into the previous region's cell. LR_T is dropped as on retraction and the
    previous region traced again; the chain stays consistent."""
    topo = mesh("kuhn")
    X = topo.X
    nc = nc_of(topo)
    o, n = X[nc], np.array([0.0, 0.0, -1.0])
    ch = RegionChain(topo, o, n, nc)
    x = X + smooth_displacement(X, 0.02 * topo.h_min, 0)
    ch.update(x, 0.03)
    cells = ch.cells.tolist()
    x = X + smooth_displacement(X, 0.02 * topo.h_min, 2)
    assert ch.update(x, 0.03)
    assert ch.num_refolds == 1
    assert ch.cells.tolist()[-1] == cells[-2]  # the previous region holds the tip again
    assert ch.cells.tolist()[:-1] == cells[:-2]
    check_chain(topo, x, ch, o, n, nc, 0.03)


@pytest.mark.parametrize("name", ["gmsh_oblique", "kuhn"])
def test_points_have_the_same_key_from_every_cell(name):
    """Each crossing point, found anew from every cell that holds it (a fresh line each
    time, nothing cached in common), is the same MeshPoint: the key does not depend on the
    cell that names it."""
    from needle_dolfinx.geometry.tip3d import _Line3
    topo = mesh(name)
    X = topo.X
    nc = nc_of(topo)
    rng = np.random.default_rng(11)
    n_checked = {"vertex": 0, "edge": 0, "face": 0}
    # on the structured box also the axes along its edges (vertices) and its face
    # diagonals (edge midpoints)
    special = [np.array([0.0, 0.0, -1.0]), needle_axis(45.0, 0.0), needle_axis(45.0, 90.0)]
    for i in range(20):
        n = needle_axis(rng.uniform(0, 40), rng.uniform(0, 360))
        if name == "kuhn" and i < len(special):
            n = special[i]
        xs = trace3d(topo, X, X[nc], n, 0.0, -1, 0.5 * t_exit(X[nc], n), start_vertex=nc)
        for cr in xs[1:]:
            p = cr.entry
            holders = [c for c in range(topo.num_cells)
                       if set(p.blocks) <= set(topo.cells[c].tolist())]
            assert cr.cell in holders
            for c in holders:
                line = _Line3(X, X[nc], n, 1e-10 * topo.h_min)
                feats = [q for _, q in line.features(topo.cells[c].tolist())]
                assert p in feats, (p, c)
                assert any(q.key == p.key for q in feats)
            n_checked[p.kind] += 1
    print(n_checked)
    assert n_checked["face"] > 50
    if name == "kuhn":
        assert n_checked["vertex"] >= 3 and n_checked["edge"] >= 3


@given(st.floats(0.0, 89.0), st.floats(-180.0, 180.0))
@settings(max_examples=100, deadline=None)
def test_normal_basis_is_orthonormal(theta, phi):
    from needle_dolfinx.geometry.tip3d import normal_basis
    n = needle_axis(theta, phi)
    e1, e2 = (np.array(e) for e in normal_basis(*n))
    B = np.stack([e1, e2, n])
    assert np.allclose(B @ B.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(B) == pytest.approx(1.0, abs=1e-14)

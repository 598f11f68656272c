"""One geometry code path for triangles and tetrahedra: the same assertions in 2D and 3D.

The topology, the eq. 7 locator and the region chain take their dimension from the cells.
Each test here runs the same checks on a structured triangle grid and a structured
tetrahedral (Kuhn) box, through the dimension-free interface only. Expected values come
from the mesh construction (which vertices a facet has, how many facets lie on the
boundary), from the vectorized eq. 7 (``barycentric``, checked against DOLFINx in
test_tip_location.py and test_tip3d.py) and from the needle's travel, never from the
walk or the chain under test.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from needle_dolfinx.geometry import tip
from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.geometry.tip import EdgePoint, bary1, barycentric, locate
from needle_dolfinx.geometry.topology import FACETS, CellTopology, signed_volumes
from test_regions import grid
from test_regions3d import kuhn_box

N2, N3 = 8, 4  # squares a side of the grid, cubes a side of the box
L = 0.08  # both meshes span [0, L]^d


def structured(dim: int) -> CellTopology:
    return grid(N2, "right") if dim == 2 else kuhn_box(N3)


def shuffled(dim: int, seed: int = 0) -> CellTopology:
    """The structured mesh with every cell's vertices in random order (orientation mixed)."""
    topo = structured(dim)
    rng = np.random.default_rng(seed)
    cells = np.array([rng.permutation(c) for c in topo.cells])
    return CellTopology.from_arrays(cells, topo.X)


def top_centre_vertex(topo: CellTopology) -> int:
    """N_C: the vertex at the centre of the top side (y = L in 2D, z = L in 3D)."""
    target = np.full(topo.dim, L / 2)
    target[-1] = L
    return int(np.argmin(np.linalg.norm(topo.X - target, axis=1)))


def axis(dim: int, tilt_deg: float) -> np.ndarray:
    """Unit axis into the tissue, ``tilt_deg`` from the downward vertical (3D: azimuth 30°)."""
    t = np.radians(tilt_deg)
    if dim == 2:
        return np.array([np.sin(t), -np.cos(t)])
    p = np.radians(30.0)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), -np.cos(t)])


# ---------------------------------------------------------------------- topology
@pytest.mark.parametrize("dim", [2, 3])
def test_facet_neighbours_share_the_facet(dim):
    """Across facet k the neighbour holds exactly that facet's vertices and points back;
    the boundary facets are those of the square / cube's sides; cells come out positive."""
    topo = shuffled(dim)
    assert topo.dim == dim and topo.cells.shape[1] == dim + 1
    assert np.all(signed_volumes(topo.X, topo.cells) > 0)
    F = FACETS[dim]
    for k in range(dim + 1):  # the facet opposite vertex k does not hold it
        assert k not in F[topo.opposite[k]]
    boundary = 0
    for c, cell in enumerate(topo.cells):
        for k in range(dim + 1):
            facet = set(cell[F[k]].tolist())
            nb = topo.neighbors[c, k]
            if nb < 0:
                boundary += 1
                continue
            assert facet <= set(topo.cells[nb].tolist())
            assert len(set(cell.tolist()) & set(topo.cells[nb].tolist())) == dim
            back = [j for j in range(dim + 1) if set(topo.cells[nb][F[j]].tolist()) == facet]
            assert len(back) == 1 and topo.neighbors[nb, back[0]] == c
    # 2D: 4 N boundary edges; 3D: 6 sides of N^2 squares, 2 triangles each
    assert boundary == (4 * N2 if dim == 2 else 12 * N3 ** 2)
    assert topo.h_min == pytest.approx(L / (N2 if dim == 2 else N3), rel=1e-12)


# ---------------------------------------------------------------------- eq. 7
@pytest.mark.parametrize("dim", [2, 3])
def test_walk_finds_every_point_without_the_global_search(dim, monkeypatch):
    """Walks from random cells reach random interior points and mesh vertices without
    the fallback (the meshes are convex), with eq. 7's coordinates of the vectorized form."""
    topo = shuffled(dim, seed=1)

    def boom(*args, **kwargs):
        raise AssertionError("the walk fell back to the global search")

    monkeypatch.setattr(tip, "locate_global", boom)
    rng = np.random.default_rng(2)
    pts = np.vstack([rng.uniform(1e-6, L - 1e-6, size=(400, dim)), topo.X[::7]])
    starts = rng.integers(0, topo.num_cells, len(pts))
    for p, s in zip(pts, starts):
        c, lam = locate(topo, topo.X, p, int(s))
        assert c >= 0 and lam.min() >= -1e-10
        ref = barycentric(topo.X, topo.cells, c, p)
        assert np.allclose(lam, ref, rtol=0, atol=1e-12)
        assert np.allclose(bary1(topo.X, topo.cell_list[c], p.tolist()), ref, rtol=0, atol=1e-12)
        assert np.allclose(lam @ topo.X[topo.cells[c]], p, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------- crossing points
def test_edge_point_is_a_facet_point_of_two_weights():
    """A 2D crossing (a, b, s) has the blocks, weights and key of a facet point: the same
    point however its edge is named, a vertex by itself."""
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    p = EdgePoint(1, 3, 0.25)
    assert p.blocks == (1, 3) and p.weights == (0.75, 0.25)
    assert p.key == EdgePoint(3, 1, 0.75).key
    assert p.key != EdgePoint(1, 3, 0.75).key
    assert EdgePoint(2, 0, 0.0).key == EdgePoint(1, 2, 1.0).key == ("v", 2)
    assert np.array_equal(p.position_list(X), p.position(X)) and p.position_list(X) == [1.0, 0.25]


# ---------------------------------------------------------------------- the chain
_MOVES = st.lists(st.one_of(st.floats(0.0, 3.0), st.floats(-3.0, 0.0), st.floats(4.0, 20.0)),
                  min_size=3, max_size=20)


def check_chain(topo: CellTopology, ch: RegionChain, o, n, t: float) -> None:
    """The invariants of LR_array through the dimension-free interface (X undeformed)."""
    X, d = topo.X, topo.dim
    R = len(ch)
    if t < 0.0 or (t == 0.0 and R == 0):  # exactly at N_C a chain keeps its first region
        assert R == 0
        return
    assert R > 0 and len(set(ch.cells.tolist())) == R
    nodes, w = ch.nodes, ch.weights
    assert nodes.shape == (R, 2, d + 1) and w.shape == (R, 2, d + 1)
    assert np.array_equal(nodes[:, 0], topo.cells[ch.cells])  # the cell's own vertices
    assert np.all(w >= -1e-12) and np.allclose(w.sum(-1), 1.0, rtol=0, atol=1e-12)
    ends = np.einsum("rek,rekd->red", w, X[nodes])
    regs = ch.regions
    for r, lr in enumerate(regs):
        # a frozen end's weights sit on its own blocks only (d or fewer: a facet, or less)
        for e, p in enumerate([lr.entry] if lr.exit is None else [lr.entry, lr.exit]):
            on = {int(b) for b, wb in zip(nodes[r, e], w[r, e]) if wb != 0.0}
            assert on <= set(p.blocks) and len(p.blocks) <= d
            assert np.allclose(ends[r, e], p.position(X), rtol=0, atol=1e-15)
        if r + 1 < R:
            assert lr.exit.key == regs[r + 1].entry.key  # a connected chain
    tip_p = o + t * n
    assert np.allclose(ends[-1, 1], tip_p, rtol=0, atol=1e-15)
    assert np.allclose(w[-1, 1], barycentric(X, topo.cells, ch.cells[-1], tip_p), rtol=0, atol=1e-12)
    # every end on the needle line, and the lengths add up to the travel (eq. 11)
    rel = ends.reshape(-1, d) - o
    assert np.abs(rel - np.outer(rel @ n, n)).max() < 1e-12 * L
    # (plus the round-off of differences of positions ~L: a few ulp of 0.08 m)
    assert abs(ch.contact_lengths(X, tip_p).sum() - t) <= 1e-12 * t + 1e-16


@pytest.mark.parametrize("dim, tilt", [(2, 0.0), (2, 30.0), (3, 0.0), (3, 30.0)])
@given(moves=_MOVES)
@example(moves=[0.0, 1.0, -1.0])  # back exactly to N_C: the first region kept
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_same_chain_invariants_in_both_dimensions(dim, tilt, moves):
    """Insertion, hold and retraction along vertical and oblique axes: one chain class,
    the same invariants in 2D and 3D; withdrawn, the chain is empty, and inserting again
    to the same depth in one trace gives the same cells and, to round-off, weights (the
    steps traced from each LR_T's entry, the one trace from N_C)."""
    topo = structured(dim)
    nc = top_centre_vertex(topo)
    o, n = topo.X[nc], axis(dim, tilt)
    ch = RegionChain(topo, o, n, nc)
    assert ch.dim == dim
    step = 0.3 * topo.h_min
    t_hi = 0.45 * L
    t = 0.0
    for m in moves:
        t = float(np.clip(t + m * step, -step, t_hi))
        before = (ch.cells.tolist(), [r.entry for r in ch.regions])
        changed = ch.update(topo.X, t)
        assert changed == ((ch.cells.tolist(), [r.entry for r in ch.regions]) != before)
        check_chain(topo, ch, o, n, t)
    cells, w = ch.cells.copy(), ch.weights.copy()
    ch.update(topo.X, -step)
    assert len(ch) == 0
    if t > 0.0:
        ch.update(topo.X, t)
        assert np.array_equal(ch.cells, cells)
        assert np.allclose(ch.weights, w, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_ratio_vectors_are_2d_only(dim):
    """eq. 10's ratio vector exists on triangles; a 3D chain says so in one line."""
    topo = structured(dim)
    nc = top_centre_vertex(topo)
    ch = RegionChain(topo, topo.X[nc], axis(dim, 30.0), nc)
    ch.update(topo.X, 0.2 * L)
    assert len(ch) > 1
    if dim == 2:
        assert ch.ratios.shape == (len(ch), 3)
        assert all(lr.ratios is not None for lr in ch.regions)
    else:
        with pytest.raises(AttributeError, match="triangles only"):
            ch.ratios  # noqa: B018
        assert all(lr.ratios is None for lr in ch.regions)

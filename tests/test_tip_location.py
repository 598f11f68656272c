"""Tip location (eq. 7) against DOLFINx's own cell collision and a brute-force search.

Meshes: the tissue block from ``geo/tissue_block.geo`` (unstructured, graded along the
needle path) with its interior vertices randomly displaced (a distorted mesh), and a
structured ``create_rectangle`` mesh, both through ``CellTopology.from_space``.
"""
from __future__ import annotations


import numpy as np
import pytest

dolfinx = pytest.importorskip("dolfinx")
gmsh = pytest.importorskip("gmsh")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from mpi4py import MPI  # noqa: E402

from needle_dolfinx import compat  # noqa: E402
from needle_dolfinx.geometry.tissue_mesh import BlockGeometry, build_tissue_mesh  # noqa: E402
from needle_dolfinx.geometry.tip import (barycentric, locate, locate_global)  # noqa: E402
from needle_dolfinx.geometry.topology import CellTopology  # noqa: E402

W = H = 0.08


def _gmsh_block(h=0.004, h_path=0.001, theta=60.0):
    geom = BlockGeometry(width=W, height=H, x_contact=0.04, h=h, h_path=h_path, theta_deg=theta)
    return build_tissue_mesh(geom).mesh


def _distort(msh, frac=0.25, seed=0):
    """Move every interior vertex by up to ``frac`` of its shortest edge, in place."""
    x = msh.geometry.x
    cells = compat.geometry_dofmap(msh)
    e = np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]])
    le = np.linalg.norm(x[e[:, 0], :2] - x[e[:, 1], :2], axis=1)
    hv = np.full(len(x), np.inf)
    np.minimum.at(hv, e[:, 0], le)
    np.minimum.at(hv, e[:, 1], le)
    tol = 1e-12
    interior = ((x[:, 0] > tol) & (x[:, 0] < W - tol) & (x[:, 1] > tol) & (x[:, 1] < H - tol))
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi, len(x))
    r = frac * hv * rng.uniform(0, 1, len(x))
    x[interior, 0] += (r * np.cos(ang))[interior]
    x[interior, 1] += (r * np.sin(ang))[interior]


class Case:
    """A DOLFINx mesh with its P1 space, topology and bounding-box tree."""

    def __init__(self, msh):
        self.msh = msh
        self.V = compat.vector_space(msh)
        self.topo = CellTopology.from_space(self.V)
        self.tree = compat.bb_tree(msh, msh.topology.dim)

    def dolfinx_cells(self, pts):
        p3 = np.zeros((len(pts), 3))
        p3[:, :2] = pts
        hits = compat.colliding_cells(self.msh, self.tree, p3)
        return [set(hits.links(i).tolist()) for i in range(len(pts))]

    def agrees(self, c, lam, p, ref):
        """``c`` is among DOLFINx's colliding cells ``ref`` for point ``p``.

        DOLFINx 0.5.2 accepts a cell when its GJK distance to the point is below 1e-10;
        for a point on an edge within ~1e-7 (relative) of a vertex that distance comes
        out as ~3e-10 (seen: squared 8.7e-20 for all five cells around the vertex, and
        4.4e-20 for a point exactly on a cell's edge), so DOLFINx drops some, or all, of
        the cells sharing the point. Then ``c`` must still be a tie: ``p`` on its
        boundary, and DOLFINx's own distance from ``p`` to ``c`` below 1e-8 of the block.
        """
        if c in ref:
            return True
        p3 = np.array([[p[0], p[1], 0.0]])
        d2 = compat.squared_distance(self.msh, 2, np.array([c]), p3)[0]
        return bool(abs(lam.min()) < 1e-12 and d2 < (1e-8 * W) ** 2)


_CASES = {}


def _case(name):
    """Meshes built once per module (a cache, as function fixtures don't mix with @given)."""
    if name not in _CASES:
        if name == "gmsh":
            msh = _gmsh_block()
            _distort(msh)
        else:
            msh = dolfinx.mesh.create_rectangle(
                MPI.COMM_WORLD, [np.zeros(2), np.array([W, H])], [16, 16],
                cell_type=dolfinx.mesh.CellType.triangle)
        _CASES[name] = Case(msh)
    return _CASES[name]


def _signed_area2(x, cells):
    a, b, c = x[cells[:, 0]], x[cells[:, 1]], x[cells[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


# ---------------------------------------------------------------------- topology
@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_topology_from_space(name):
    case = _case(name)
    topo, msh = case.topo, case.msh
    # counterclockwise and the same vertex sets as DOLFINx's cells
    assert np.all(_signed_area2(topo.X, topo.cells) > 0)
    dm = compat.dofmap_array(case.V)
    assert np.array_equal(np.sort(dm, axis=1), np.sort(topo.cells, axis=1))
    assert np.allclose(topo.X, case.V.tabulate_dof_coordinates()[:, :2])
    # neighbours: across edge e lies a cell with the same two vertices; boundary edges
    # are DOLFINx's exterior facets
    for c in range(topo.num_cells):
        for e in range(3):
            nb = topo.neighbors[c, e]
            ed = {topo.cells[c, e], topo.cells[c, (e + 1) % 3]}
            if nb >= 0:
                assert ed <= set(topo.cells[nb].tolist()) and nb != c
                assert c in topo.neighbors[nb]
    msh.topology.create_connectivity(1, 2)
    f2c = msh.topology.connectivity(1, 2)
    n_ext = sum(1 for f in range(msh.topology.index_map(1).size_local) if len(f2c.links(f)) == 1)
    assert int(np.sum(topo.neighbors < 0)) == n_ext
    # star of a vertex = the cells that contain it
    for v in range(0, topo.num_blocks, 7):
        around = np.nonzero(np.any(topo.cells == v, axis=1))[0]
        assert sorted(topo.star(v).tolist()) == around.tolist()
    e = topo.X[topo.cells[:, [1, 2, 0]]] - topo.X[topo.cells]
    assert topo.h_min == pytest.approx(np.sqrt((e ** 2).sum(-1)).min(), rel=1e-14)


def test_from_arrays_orients_and_connects():
    X = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    topo = CellTopology.from_arrays(np.array([[0, 2, 1], [0, 2, 3]]), X)  # first is clockwise
    assert topo.cells[0].tolist() == [0, 1, 2] and topo.cells[1].tolist() == [0, 2, 3]
    # edge 1 of cell 0 is 1-2 (boundary); edge 2 is 2-0, shared with cell 1 (its edge 0)
    assert topo.neighbors.tolist() == [[-1, -1, 1], [0, -1, -1]]
    assert sorted(topo.star(0).tolist()) == [0, 1] and topo.star(1).tolist() == [0]


# ---------------------------------------------------------------------- eq. 7
@given(st.integers(0, 10**6), st.floats(0, 1), st.floats(0, 1))
@settings(max_examples=200, deadline=None)
def test_barycentric_reproduces_construction(ci, u, v):
    topo = _case("rect").topo
    c = ci % topo.num_cells
    lam = np.array([1 - u, u * (1 - v), u * v])  # a point built from known coordinates
    p = lam @ topo.X[topo.cells[c]]
    assert np.allclose(barycentric(topo.X, topo.cells, c, p), lam, atol=1e-12)


# ---------------------------------------------------------------------- vs DOLFINx
@pytest.mark.slow
@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_random_points_agree_with_dolfinx(name):
    case = _case(name)
    topo, x = case.topo, case.topo.X
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.05 * W, -0.05 * H], [1.05 * W, 1.05 * H], size=(10_000, 2))
    ref = case.dolfinx_cells(pts)
    prev = 0
    n_out = 0
    for p, r in zip(pts, ref):
        c, lam = locate(topo, x, p, prev)  # walk from the previous answer
        if not r:
            assert c == -1 and lam is None
            n_out += 1
            continue
        assert c in r
        assert lam.min() >= -1e-10 and np.allclose(lam @ x[topo.cells[c]], p, atol=1e-15)
        prev = c
    assert 500 < n_out < 2000  # the frame around the block is ~10% of the box


@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_every_vertex_agrees_with_dolfinx(name):
    case = _case(name)
    topo, x = case.topo, case.topo.X
    ref = case.dolfinx_cells(x)
    rng = np.random.default_rng(2)
    starts = rng.integers(0, topo.num_cells, len(x))
    for v, (r, s) in enumerate(zip(ref, starts)):
        c, lam = locate(topo, x, x[v], int(s))
        assert case.agrees(c, lam, x[v], r)
        assert v in topo.cells[c]
        assert lam.max() == pytest.approx(1.0, abs=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_edge_interior_points_agree_with_dolfinx_strictly(name):
    """Away from vertices DOLFINx's collision is exact enough to be the reference as is."""
    case = _case(name)
    topo, x = case.topo, case.topo.X
    rng = np.random.default_rng(5)
    c0 = np.repeat(np.arange(topo.num_cells), 3)
    e = np.tile([0, 1, 2], topo.num_cells)
    s = rng.uniform(0.01, 0.99, len(c0))
    s[::2] = 0.5
    a, b = topo.cells[c0, e], topo.cells[c0, (e + 1) % 3]
    pts = (1 - s)[:, None] * x[a] + s[:, None] * x[b]
    ref = case.dolfinx_cells(pts)
    starts = rng.integers(0, topo.num_cells, len(pts))
    for p, r, st_, ci in zip(pts, ref, starts, c0):
        c, lam = locate(topo, x, p, int(st_))
        assert c in r
        assert ci in r  # the cell the point was built on
        assert abs(lam.min()) < 1e-12  # on an edge of the returned cell too


@st.composite
def _edge_points(draw):
    ci = draw(st.integers(0, 10**6))
    e = draw(st.integers(0, 2))
    s = draw(st.one_of(st.just(0.0), st.just(1.0), st.just(0.5), st.floats(0, 1)))
    start = draw(st.integers(0, 10**6))
    return ci, e, s, start


@pytest.mark.parametrize("name", ["gmsh", "rect"])
@given(_edge_points())
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_edge_and_vertex_points_agree_with_dolfinx(name, ep):
    case = _case(name)
    topo, x = case.topo, case.topo.X
    ci, e, s, start = ep
    c0 = ci % topo.num_cells
    a, b = topo.cells[c0, e], topo.cells[c0, (e + 1) % 3]
    p = (1 - s) * x[a] + s * x[b]
    r = case.dolfinx_cells(p[None])[0]
    c, lam = locate(topo, x, p, start % topo.num_cells)
    assert case.agrees(c, lam, p, r)
    assert c in topo.star(a) or c in topo.star(b)
    cg, lamg = locate_global(topo, x, p)
    assert case.agrees(cg, lamg, p, r)


@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_walk_needs_no_global_search_inside(name, monkeypatch):
    """Both blocks are convex: a walk to an interior point never needs the fallback."""
    import needle_dolfinx.geometry.tip as tip

    def boom(*args, **kwargs):
        raise AssertionError("walk fell back to the global search")

    monkeypatch.setattr(tip, "locate_global", boom)
    topo = _case(name).topo
    rng = np.random.default_rng(4)
    pts = rng.uniform([1e-6, 1e-6], [W - 1e-6, H - 1e-6], size=(2000, 2))
    prev = 0
    for p in pts:
        prev, lam = tip.locate(topo, topo.X, p, prev)
        assert lam.min() >= -1e-10


class _CountingList(list):
    """A list that counts its item reads: the cells a walk looks at."""

    reads = 0

    def __getitem__(self, i):
        self.reads += 1
        return super().__getitem__(i)


@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_walk_steps_across_the_edge_opposite_the_most_negative_coordinate(name):
    """From a cell, a point just beyond its edge e (inside the neighbour across e) is found
    in that neighbour after looking at exactly those two cells."""
    import copy
    topo = copy.copy(_case(name).topo)
    x = topo.X
    rng = np.random.default_rng(7)
    tried = 0
    for c in rng.choice(topo.num_cells, 60, replace=False):
        for e in range(3):
            nb = int(topo.neighbors[c, e])
            if nb < 0:
                continue
            a, b = x[topo.cells[c, e]], x[topo.cells[c, (e + 1) % 3]]
            mid = 0.5 * (a + b)
            inward = x[topo.cells[nb]].mean(axis=0) - mid  # towards the neighbour's centre
            p = mid + 0.05 * inward
            topo.cell_list = _CountingList(_case(name).topo.cell_list)
            cell, lam = locate(topo, x, p, int(c))
            assert cell == nb and lam.min() >= 0
            assert topo.cell_list.reads == 2, (c, e, topo.cell_list.reads)
            tried += 1
    assert tried > 100


def test_outside_points():
    topo = _case("rect").topo
    for p in ([-1e-3, 0.04], [0.04, H + 1e-9], [2 * W, 2 * H]):
        assert locate(topo, topo.X, np.array(p), 5) == (-1, None)
        assert locate_global(topo, topo.X, np.array(p)) == (-1, None)


# ---------------------------------------------------------------------- deformed state
def _brute_force(x, cells, pts, tol):
    """Cells containing each point, from an independent 2x2 solve per cell."""
    a = x[cells[:, 0]]
    T = np.stack([x[cells[:, 1]] - a, x[cells[:, 2]] - a], axis=2)  # (nc, 2, 2)
    Tinv = np.linalg.inv(T)
    out = []
    for k in range(0, len(pts), 250):
        P = pts[k:k + 250]
        l12 = np.einsum("cij,pcj->pci", Tinv, P[:, None, :] - a[None])  # (np, nc, 2)
        lmin = np.minimum(1 - l12.sum(-1), l12.min(-1))
        out.extend(set(np.nonzero(row >= -tol)[0].tolist()) for row in lmin)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gmsh", "rect"])
def test_deformed_configuration_brute_force(name):
    topo = _case(name).topo
    X = topo.X
    # smooth displacement up to 0.6 mm: large against the fine cells near the path
    u = 0.006 * np.stack([np.sin(np.pi * X[:, 0] / W) * np.sin(np.pi * X[:, 1] / H),
                          0.5 * np.sin(2 * np.pi * X[:, 0] / W) * X[:, 1] / H], axis=1)
    x = X + u
    assert np.all(_signed_area2(x, topo.cells) > 0)  # still a valid mesh
    assert np.abs(u).max() > topo.h_min  # moves vertices by more than a cell
    rng = np.random.default_rng(3)
    pts = rng.uniform(x.min(0) - 0.002, x.max(0) + 0.002, size=(3000, 2))
    # plus points exactly on deformed edges and vertices
    cs = rng.integers(0, topo.num_cells, 300)
    s = rng.uniform(0, 1, 300)
    s[:100] = 0.0
    pe = (1 - s)[:, None] * x[topo.cells[cs, 0]] + s[:, None] * x[topo.cells[cs, 1]]
    pts = np.vstack([pts, pe])
    loose = _brute_force(x, topo.cells, pts, 1e-9)
    strict = _brute_force(x, topo.cells, pts, -1e-9)  # clearly inside
    prev = 0
    for p, lo, st_ in zip(pts, loose, strict):
        c, lam = locate(topo, x, p, prev)
        if c == -1:
            assert not st_
        else:
            assert c in lo
            assert np.allclose(lam @ x[topo.cells[c]], p, atol=1e-15)
            prev = c
        if not lo:
            assert c == -1

"""Tetrahedral topology and tip location by signed volumes (3D eq. 7) against DOLFINx.

Meshes: the 3D tissue box from ``geo/tissue_box.geo`` (unstructured, graded along an
oblique path) with its interior vertices randomly displaced, and a structured
``create_box`` mesh, both through ``CellTopology.from_space``. The reference is DOLFINx's
own collision search (bounding-box tree + GJK) and, in the deformed state, an independent
3x3 solve per cell.
"""
from __future__ import annotations

import numpy as np
import pytest

dolfinx = pytest.importorskip("dolfinx")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from mpi4py import MPI  # noqa: E402

from needle_dolfinx import compat  # noqa: E402
from needle_dolfinx.geometry.topology import CellTopology, signed_volumes  # noqa: E402
from needle_dolfinx.geometry.tip import barycentric, locate, locate_global  # noqa: E402
from needle_dolfinx.geometry.tissue_box import BoxGeometry, build_tissue_box  # noqa: E402

L = 0.08


def _distort(msh, frac=0.2, seed=0):
    """Move every interior vertex by up to ``frac`` of its shortest edge, in place."""
    x = msh.geometry.x
    cells = compat.geometry_dofmap(msh)
    ii, jj = np.triu_indices(4, 1)
    e = np.concatenate([cells[:, [i, j]] for i, j in zip(ii, jj)])
    le = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    hv = np.full(len(x), np.inf)
    np.minimum.at(hv, e[:, 0], le)
    np.minimum.at(hv, e[:, 1], le)
    interior = np.all((x > 1e-12) & (x < L - 1e-12), axis=1)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(len(x), 3))
    d *= (frac * hv * rng.uniform(0, 1, len(x)) / np.linalg.norm(d, axis=1))[:, None]
    x[interior] += d[interior]


class Case:
    """A DOLFINx mesh with its P1 space, topology and bounding-box tree."""

    def __init__(self, msh):
        self.msh = msh
        self.V = compat.vector_space(msh)
        self.topo = CellTopology.from_space(self.V)
        self.tree = compat.bb_tree(msh, 3)

    def dolfinx_cells(self, pts):
        hits = compat.colliding_cells(self.msh, self.tree, np.ascontiguousarray(pts, dtype=float))
        return [set(hits.links(i).tolist()) for i in range(len(pts))]

    def agrees(self, c, lam, p, ref):
        """``c`` is among DOLFINx's colliding cells for ``p``, or a tie DOLFINx dropped.

        DOLFINx 0.5.2 accepts a cell when its GJK distance to the point is below 1e-10
        (absolute); for points on faces, edges or vertices that distance comes out at
        round-off level and may exceed it, so DOLFINx can drop cells sharing the point.
        Then ``c`` must be a tie: ``p`` on its boundary (|min λ| <= 1e-12) and DOLFINx's
        own distance from ``p`` to ``c`` below 1e-8 of the box.
        """
        if c in ref:
            return True
        d2 = compat.squared_distance(self.msh, 3, np.array([c]), np.asarray(p, float)[None])[0]
        return bool(abs(lam.min()) < 1e-12 and d2 < (1e-8 * L) ** 2)


_CASES = {}


def _case(name):
    if name not in _CASES:
        if name == "gmsh":
            geom = BoxGeometry(h=0.012, h_path=0.003, theta_deg=30.0, phi_deg=30.0)
            msh = build_tissue_box(geom, comm=MPI.COMM_SELF).mesh
            _distort(msh)
        else:
            msh = dolfinx.mesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.full(3, L)], [6, 6, 6])
        _CASES[name] = Case(msh)
    return _CASES[name]


# ---------------------------------------------------------------------- topology
@pytest.mark.parametrize("name", ["gmsh", "box"])
def test_topology_from_space(name):
    case = _case(name)
    topo, msh = case.topo, case.msh
    assert np.all(signed_volumes(topo.X, topo.cells) > 0)  # positively oriented
    dm = compat.dofmap_array(case.V)
    assert np.array_equal(np.sort(dm, axis=1), np.sort(topo.cells, axis=1))
    assert np.allclose(topo.X, case.V.tabulate_dof_coordinates())
    # across face f lies a cell with the three other vertices, and it points back
    for c in range(topo.num_cells):
        for f in range(4):
            nb = topo.neighbors[c, f]
            face = set(topo.cells[c].tolist()) - {topo.cells[c, f]}
            if nb >= 0:
                assert face <= set(topo.cells[nb].tolist()) and nb != c
                assert c in topo.neighbors[nb]
    msh.topology.create_connectivity(2, 3)
    f2c = msh.topology.connectivity(2, 3)
    n_ext = sum(1 for f in range(msh.topology.index_map(2).size_local) if len(f2c.links(f)) == 1)
    assert int(np.sum(topo.neighbors < 0)) == n_ext
    for v in range(0, topo.num_blocks, 5):
        around = np.nonzero(np.any(topo.cells == v, axis=1))[0]
        assert sorted(topo.star(v).tolist()) == around.tolist()
    ii, jj = np.triu_indices(4, 1)
    e = topo.X[topo.cells[:, jj]] - topo.X[topo.cells[:, ii]]
    assert topo.h_min == pytest.approx(np.sqrt((e ** 2).sum(-1)).min(), rel=1e-14)


def test_from_arrays_orients_and_connects():
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
    # cell 0 is negatively oriented as given; cell 1 shares the face (1, 2, 3)
    topo = CellTopology.from_arrays(np.array([[0, 2, 1, 3], [1, 2, 3, 4]]), X)
    assert topo.cells[0].tolist() == [0, 2, 3, 1]
    assert np.all(signed_volumes(X, topo.cells) > 0)
    # face opposite vertex 0 of cell 0 is (2, 3, 1): shared with cell 1, opposite its 4
    assert topo.neighbors[0].tolist() == [1, -1, -1, -1]
    k4 = topo.cells[1].tolist().index(4)
    assert topo.neighbors[1, k4] == 0 and int(np.sum(topo.neighbors[1] >= 0)) == 1
    assert sorted(topo.edge_star_list(1, 3)) == [0, 1] and topo.edge_star_list(0, 4) == []
    with pytest.raises(ValueError):
        CellTopology.from_arrays(np.array([[0, 1, 2, 2]]), X)


# ---------------------------------------------------------------------- eq. 7 in 3D
@given(st.integers(0, 10**6), st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
@settings(max_examples=200, deadline=None)
def test_barycentric_reproduces_construction(ci, w):
    topo = _case("gmsh").topo
    c = ci % topo.num_cells
    lam = np.asarray(w) + 1e-3
    lam /= lam.sum()
    p = lam @ topo.X[topo.cells[c]]
    assert np.allclose(barycentric(topo.X, topo.cells, c, p), lam, atol=1e-12)
    got, lam_w = locate(topo, topo.X, p, (ci * 7919) % topo.num_cells)
    assert np.allclose(lam_w @ topo.X[topo.cells[got]], p, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------- vs DOLFINx
@pytest.mark.slow
@pytest.mark.parametrize("name", ["gmsh", "box"])
def test_random_points_agree_with_dolfinx(name):
    """1e4 random points in a frame around the box: the walk's cell is DOLFINx's."""
    case = _case(name)
    topo, x = case.topo, case.topo.X
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.03 * L, 1.03 * L, size=(10_000, 3))
    ref = case.dolfinx_cells(pts)
    prev, n_out = 0, 0
    for p, r in zip(pts, ref):
        c, lam = locate(topo, x, p, prev)
        if not r:
            assert c == -1 and lam is None
            n_out += 1
            continue
        assert c in r
        assert lam.min() >= -1e-10
        assert np.allclose(lam @ x[topo.cells[c]], p, rtol=0, atol=1e-15)
        prev = c
    assert 1000 < n_out < 2500  # the frame is ~1 - 1/1.06^3 = 16 % of the sampled volume


@pytest.mark.parametrize("name", ["gmsh", "box"])
def test_vertices_agree_with_dolfinx(name):
    case = _case(name)
    topo, x = case.topo, case.topo.X
    ref = case.dolfinx_cells(x)
    starts = np.random.default_rng(2).integers(0, topo.num_cells, len(x))
    for v, (r, s) in enumerate(zip(ref, starts)):
        c, lam = locate(topo, x, x[v], int(s))
        assert case.agrees(c, lam, x[v], r)
        assert v in topo.cells[c]
        assert lam.max() == pytest.approx(1.0, abs=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gmsh", "box"])
@pytest.mark.parametrize("kind", ["face", "edge"])
def test_face_and_edge_points_agree_with_dolfinx(name, kind):
    """Points inside faces (three weights) and edges (two): the answer holds the point,
    on its boundary, and agrees with DOLFINx."""
    case = _case(name)
    topo, x = case.topo, case.topo.X
    rng = np.random.default_rng(5)
    cs = rng.integers(0, topo.num_cells, 1500)
    k = 3 if kind == "face" else 2
    w = rng.uniform(0.05, 1.0, size=(len(cs), k))
    w /= w.sum(1, keepdims=True)
    pick = np.argsort(rng.uniform(size=(len(cs), 4)), axis=1)[:, :k]  # k local vertices
    verts = np.take_along_axis(topo.cells[cs], pick, axis=1)
    pts = np.einsum("pk,pkd->pd", w, x[verts])
    ref = case.dolfinx_cells(pts)
    starts = rng.integers(0, topo.num_cells, len(pts))
    for p, r, s, c0, vv in zip(pts, ref, starts, cs, verts):
        c, lam = locate(topo, x, p, int(s))
        assert case.agrees(c, lam, p, r)
        assert set(vv.tolist()) <= set(topo.cells[c].tolist())  # a cell sharing the face/edge
        assert abs(lam.min()) < 1e-12
        cg, lamg = locate_global(topo, x, p)
        assert case.agrees(cg, lamg, p, r)


@pytest.mark.parametrize("name", ["gmsh", "box"])
def test_walk_needs_no_global_search_inside(name, monkeypatch):
    """The boxes are convex: a walk to an interior point never needs the fallback."""
    import needle_dolfinx.geometry.tip as tip

    def boom(*args, **kwargs):
        raise AssertionError("walk fell back to the global search")

    monkeypatch.setattr(tip, "locate_global", boom)
    topo = _case(name).topo
    pts = np.random.default_rng(4).uniform(1e-6, L - 1e-6, size=(2000, 3))
    prev = 0
    for p in pts:
        prev, lam = tip.locate(topo, topo.X, p, prev)
        assert lam.min() >= -1e-10


def test_outside_points():
    topo = _case("box").topo
    for p in ([-1e-3, 0.04, 0.04], [0.04, 0.04, L + 1e-9], [2 * L, 2 * L, 2 * L]):
        assert locate(topo, topo.X, np.array(p), 5) == (-1, None)
        assert locate_global(topo, topo.X, np.array(p)) == (-1, None)


def _brute_force(x, cells, pts, tol):
    """Cells containing each point, from an independent 3x3 solve per cell."""
    a = x[cells[:, 0]]
    T = np.stack([x[cells[:, k]] - a for k in (1, 2, 3)], axis=2)  # (nc, 3, 3)
    Tinv = np.linalg.inv(T)
    out = []
    for k in range(0, len(pts), 100):
        P = pts[k:k + 100]
        l123 = np.einsum("cij,pcj->pci", Tinv, P[:, None, :] - a[None])
        lmin = np.minimum(1 - l123.sum(-1), l123.min(-1))
        out.extend(set(np.nonzero(row >= -tol)[0].tolist()) for row in lmin)
    return out


@pytest.mark.slow
def test_deformed_configuration_brute_force():
    topo = _case("gmsh").topo
    X = topo.X
    s = np.sin(np.pi * X / L)
    u = 0.004 * np.stack([s[:, 0] * s[:, 1] * s[:, 2], 0.5 * s[:, 2] * X[:, 0] / L,
                          -0.7 * s[:, 0] * s[:, 1]], axis=1)
    x = X + u
    assert np.all(signed_volumes(x, topo.cells) > 0)
    assert np.abs(u).max() > topo.h_min
    rng = np.random.default_rng(3)
    pts = rng.uniform(x.min(0) - 0.002, x.max(0) + 0.002, size=(1500, 3))
    loose = _brute_force(x, topo.cells, pts, 1e-9)
    strict = _brute_force(x, topo.cells, pts, -1e-9)
    prev = 0
    for p, lo, st_ in zip(pts, loose, strict):
        c, lam = locate(topo, x, p, prev)
        if c == -1:
            assert not st_
        else:
            assert c in lo
            assert np.allclose(lam @ x[topo.cells[c]], p, rtol=0, atol=1e-15)
            prev = c
        if not lo:
            assert c == -1

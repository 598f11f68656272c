"""A user's own loads and probes: a traction on a segment, point values, extra vertices.

Expected values come from the geometry alone: the nodal forces of a uniform traction on
straight P1 facets are t b L/2 at each end of each facet (L its length), their sum t b
times the segment's length, and a static block under a uniform top traction is held by a
bottom reaction equal and opposite to the total load.
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.probes import PointProbe
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.loads import Traction, segment_facets
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import H, W

#: The loaded segment of the top edge, m (its ends made mesh vertices) and the probes.
X0, X1 = 0.0137, 0.0511
PROBES = [(0.0219, 0.0433), (0.0617, 0.0123)]
B = 0.01  # thickness, m
T = np.array([120.0, -300.0])  # traction, N/m²


@pytest.fixture(scope="module")
def block():
    geom = BlockGeometry(h=0.01, points=((X0, H), (X1, H)) + tuple(PROBES))
    return build_tissue_mesh(geom, comm=MPI.COMM_SELF)


def _vertex_distance(msh, p) -> float:
    return float(np.hypot(*(msh.geometry.x[:, :2] - np.asarray(p)).T).min())


def test_extra_points_are_mesh_vertices(block):
    for p in [(X0, H), (X1, H)] + PROBES:
        assert _vertex_distance(block.mesh, p) <= 1e-14, p
    plain = build_tissue_mesh(BlockGeometry(h=0.01), comm=MPI.COMM_SELF)
    assert min(_vertex_distance(plain.mesh, p) for p in PROBES) > 1e-4  # not there by chance


def test_extra_point_outside_the_block_is_refused():
    with pytest.raises(ValueError, match="outside the block"):
        build_tissue_mesh(BlockGeometry(h=0.02, points=((0.1, 0.02),)), comm=MPI.COMM_SELF)


def test_traction_nodal_forces_by_hand(block):
    msh = block.mesh
    V = compat.vector_space(msh)
    facets = segment_facets(msh, (X0, H), (X1, H))
    tr = Traction(V, facets, T, thickness=B)
    f = np.zeros(V.dofmap.index_map.size_local * 2)
    tr(0.0, f)
    # by hand: each facet gives t b L / 2 to each of its two vertices' dofs
    msh.topology.create_connectivity(1, 0)
    f2v = msh.topology.connectivity(1, 0)
    c2v = compat.geometry_dofmap(msh)
    dofs = compat.dofmap_array(V)
    msh.topology.create_connectivity(2, 0)
    vert_to_dof = {}
    cells_v = msh.topology.connectivity(2, 0)
    for c in range(len(c2v)):
        for k, v in enumerate(cells_v.links(c)):
            vert_to_dof[int(v)] = int(dofs[c][k])
    vert_x = {}
    for c in range(len(c2v)):
        for k, v in enumerate(cells_v.links(c)):
            vert_x[int(v)] = msh.geometry.x[c2v[c][k], :2]
    expected = np.zeros_like(f)
    total_length = 0.0
    for fc in facets:
        a, b = f2v.links(fc)
        L = float(np.hypot(*(vert_x[a] - vert_x[b])))
        total_length += L
        for v in (a, b):
            expected[2 * vert_to_dof[v]:2 * vert_to_dof[v] + 2] += 0.5 * T * B * L
    assert total_length == pytest.approx(X1 - X0, rel=1e-12)
    np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(f.reshape(-1, 2).sum(axis=0), T * B * (X1 - X0), rtol=1e-12)


def test_traction_needs_the_thickness(block):
    V = compat.vector_space(block.mesh)
    facets = block.facet_tags.find(TAGS["top"])
    with pytest.raises(TypeError):
        Traction(V, facets, T)  # type: ignore[call-arg]  # the thickness is not optional
    with pytest.raises(ValueError, match="thickness"):
        Traction(V, facets, T, thickness=0.0)


def test_static_block_under_top_traction(block):
    """The support holds the whole load: bottom reaction = -t b W; a time-dependent value."""
    msh = block.mesh
    V = compat.vector_space(msh)
    tissue = KelvinVoigt(E=2e4, nu=0.35, c=2e4, nu_vis=0.35, rho=1000.0, thickness=B)
    dyn = TissueDynamics(V, tissue, block.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(1.0, 1e-3))
    tr = Traction(V, block.facet_tags.find(TAGS["top"]), lambda t: t * T, thickness=tissue.thickness)
    dyn.loads.append(tr)
    u_static = dyn.solve_static(2.0)
    assert np.abs(dyn.u.x.array).max() == 0.0  # the state is left as it was
    dyn.equilibrate(2.0)
    np.testing.assert_allclose(dyn.u.x.array, u_static, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dyn.reaction, -2.0 * T * B * W, rtol=1e-9)


def test_point_probe_matches_a_linear_field(block):
    from dolfinx import fem
    msh = block.mesh
    V = compat.vector_space(msh)
    u = fem.Function(V)
    G = np.array([[1.0e-3, -2.0e-3], [0.5e-3, 3.0e-3]])
    u.interpolate(lambda x: G @ x[:2] + np.array([[1e-4], [-2e-4]]))
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, W, 20), rng.uniform(0, H, 20)])
    got = PointProbe(msh, pts)(u)
    want = pts @ G.T + np.array([1e-4, -2e-4])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-17)
    with pytest.raises(ValueError, match="outside the mesh"):
        PointProbe(msh, [(W + 0.01, 0.5 * H)])


def test_extra_points_in_the_layered_block():
    """On the left edge, on an interface and inside a layer: vertices, layers intact."""
    from needle_dolfinx.geometry.layered_mesh import build_layered_mesh
    pts = ((0.0, 0.05), (0.033, H - 0.012), (0.047, 0.071))
    plain = build_layered_mesh(BlockGeometry(h=0.01), (0.002, 0.012), comm=MPI.COMM_SELF)
    lm = build_layered_mesh(BlockGeometry(h=0.01, points=pts), (0.002, 0.012), comm=MPI.COMM_SELF)
    for p in pts:
        assert _vertex_distance(lm.mesh, p) <= 1e-14, p
    assert set(np.unique(lm.cell_tags.values)) == set(np.unique(plain.cell_tags.values))
    assert set(np.unique(lm.facet_tags.values)) == set(np.unique(plain.facet_tags.values))
    # every tagged edge still covers the block's perimeter
    import ufl
    from dolfinx import fem
    ds = ufl.Measure("ds", domain=lm.mesh, subdomain_data=lm.facet_tags)
    perimeter = sum(fem.assemble_scalar(fem.form(1.0 * ds(k))) for k in (1, 2, 3, 4))
    assert perimeter == pytest.approx(2 * (W + H), rel=1e-12)


def test_point_probe_of_a_piecewise_linear_field_by_barycentric_coordinates(block):
    """A P1 field that is not one plane: the value must come from the cell holding the point
    (found here by brute force), as the barycentric mean of its vertex values."""
    from dolfinx import fem
    msh = block.mesh
    V = compat.vector_space(msh)
    u = fem.Function(V)
    u.interpolate(lambda x: np.vstack([np.sin(60 * x[0]) * x[1], np.cos(50 * x[1]) + x[0] ** 2]))
    X = msh.geometry.x[:, :2]
    cells = compat.geometry_dofmap(msh)
    dofs = compat.dofmap_array(V)
    vals = u.x.array.reshape(-1, 2)
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(0, W, 15), rng.uniform(0, H, 15)])
    want = []
    for p in pts:
        for c in range(len(cells)):
            a, b, d = X[cells[c]]
            T = np.column_stack([b - a, d - a])
            lam = np.linalg.solve(T, p - a)
            bary = np.array([1 - lam.sum(), lam[0], lam[1]])
            if bary.min() >= -1e-12:
                want.append(bary @ vals[dofs[c]])
                break
    np.testing.assert_allclose(PointProbe(msh, pts)(u), np.array(want), rtol=1e-10, atol=1e-14)

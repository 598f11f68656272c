"""Where the needle axis crosses a deformed layer interface (``InterfaceContact.crossing``),
against the line-segment (2D) and line-triangle (3D) intersections written out here.

The shipped scenes put a mesh vertex where the axis crosses an interface with a puncture
force, so the crossing is read at that vertex there; these cases have none at it:
- 2D: the interface nodes 1.3 mm apart, the axis at angles on both sides of 90°, the two
  nodes bracketing it moved by different displacements: the crossing is s with
  o + s n = (1 - w) x_a + w x_b.
- 3D: a grid of triangles (each square split along alternating diagonals), every node
  moved, the axis tilted in all four quadrants of azimuth: the crossing is s of the
  Möller-Trumbore intersection with the one deformed triangle the line passes through.
"""
from __future__ import annotations

import numpy as np
import pytest

from asym import axis, axis2d
from needle_dolfinx.geometry.needle import Needle, TableMotion
from needle_dolfinx.lcm.needle_force import InterfaceContact, interface_blocks

DEPTH = 0.01


@pytest.mark.parametrize("angle", [70.0, 84.0, 97.0, 125.0])
def test_2d_crossing_between_two_nodes(angle):
    needle = Needle(np.array([0.021, 0.04]), angle_deg=angle, radius=0.5e-3,
                    motion=TableMotion([0.0, 1.0], [0.0, 0.02]))
    o, n = needle.origin, needle.n
    assert np.allclose(n, axis2d(angle))
    p = o + DEPTH / -n[1] * n
    xs = p[0] + 0.37e-3 + 1.3e-3 * np.arange(-4, 5)  # no node at p
    X = np.vstack([np.column_stack([xs, np.full(xs.size, o[1] - DEPTH)]),
                   np.column_stack([xs, np.full(xs.size, o[1] - DEPTH + 2e-3)])])  # a row above
    blocks, edge = interface_blocks(X, o, n, DEPTH, 0.5e-3, 1e-12)
    assert len(edge) == 2 and X[edge[0], 0] < p[0] < X[edge[1], 0]
    rng = np.random.default_rng(int(angle))
    u = np.zeros(X.size)
    u.reshape(-1, 2)[:] = rng.uniform(-0.2e-3, 0.2e-3, (len(X), 2))
    ic = InterfaceContact(blocks, edge, X, needle, 1.0, DEPTH)
    xa, xb = X[edge] + u.reshape(-1, 2)[edge]
    # o + s n = xa + w (xb - xa): two equations in (s, w)
    s, w = np.linalg.solve(np.column_stack([n, xa - xb]), xa - o)
    assert 0 < w < 1
    assert ic.crossing(u) == pytest.approx(s, rel=1e-12, abs=1e-15)
    assert abs(s - DEPTH / -n[1]) > 1e-5  # the deformation moved the crossing


def _grid(c, spacing, k):
    """(k+1)^2 nodes around c (2,) and the triangles of the k x k squares."""
    g = spacing * (np.arange(k + 1) - k / 2)
    xs, ys = np.meshgrid(c[0] + g, c[1] + g, indexing="ij")
    nodes = np.column_stack([xs.ravel(), ys.ravel()])
    idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
    tris = []
    for i in range(k):
        for j in range(k):
            a, b, cc, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            tris += [[a, b, cc], [a, cc, d]] if (i + j) % 2 else [[a, b, d], [b, cc, d]]
    return nodes, np.sort(np.array(tris), axis=1)


def _line_triangle(o, n, T):
    """Möller-Trumbore: the line o + s n against each triangle T (nt, 3, 3): (s, inside)."""
    e1, e2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    pv = np.cross(n, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    tv = o - T[:, 0]
    b1 = np.einsum("ij,ij->i", tv, pv) / det
    qv = np.cross(tv, e1)
    b2 = (qv @ n) / det
    s = np.einsum("ij,ij->i", e2, qv) / det
    return s, (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)


@pytest.mark.parametrize("tilt,azimuth", [(12.0, 35.0), (25.0, 140.0), (33.0, 230.0), (18.0, 310.0)])
def test_3d_crossing_of_a_deformed_grid_of_triangles(tilt, azimuth):
    o = np.array([0.019, 0.0205, 0.042])
    needle = Needle(o, angle_deg=tilt, azimuth_deg=azimuth, radius=1.0e-3,
                    motion=TableMotion([0.0, 1.0], [0.0, 0.02]))
    n = needle.n
    assert np.allclose(n, axis(tilt, azimuth))
    p = o + DEPTH / -n[2] * n
    nodes, tris = _grid(p[:2] + [0.41e-3, -0.29e-3], 1.5e-3, 4)
    X = np.column_stack([nodes, np.full(len(nodes), o[2] - DEPTH)])
    rng = np.random.default_rng(int(azimuth))
    u = rng.uniform(-0.25e-3, 0.25e-3, X.shape).ravel()
    blocks, edge = interface_blocks(X, o, n, DEPTH, 1.0e-3, 1e-12)  # Delaunay of the nodes
    assert len(edge) == 3
    ic = InterfaceContact(blocks, edge, X, needle, 1.0, DEPTH, triangles=tris)
    s, inside = _line_triangle(o, n, X[tris] + u.reshape(-1, 3)[tris])
    assert inside.sum() == 1
    got = ic.crossing(u)
    assert got == pytest.approx(float(s[inside][0]), rel=1e-12, abs=1e-15)
    assert abs(got - DEPTH / -n[2]) > 1e-5  # the deformation moved the crossing


@pytest.mark.parametrize("angle", [70.0, 115.0])
def test_2d_mesh_vertex_where_the_axis_crosses_a_punctured_interface(angle):
    """The layered block has a vertex at N_C + d / sin θ n on each interface with a puncture
    force (its footprint's centre, as N_C is on the surface), none on the others; angles on
    both sides of 90° (cot θ changes sign)."""
    from asym import asym_block, contact_point
    from needle_dolfinx import Simulation
    scene = asym_block(needle={"angle_deg": angle}, mesh={"h": 0.006, "h_path": 0.002},
                       layers={"depths": [0.006, 0.014], "puncture_force": [0.0, 0.0, 0.2]},
                       time={"t_end": 0.01})
    X = Simulation.from_scene(scene).V.tabulate_dof_coordinates()[:, :2]
    n = axis2d(angle)
    for d, vertex in ((0.006, False), (0.014, True)):
        p = contact_point(scene) + d / -n[1] * n
        near = float(np.linalg.norm(X - p, axis=1).min())
        assert (near < 1e-12) if vertex else (near > 1e-5), (d, near)

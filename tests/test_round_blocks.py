"""The round blocks: the axisymmetric r-z half-plane (geo/axisym_block.geo) and the 3D
cylinder (geo/tissue_cylinder.geo).

- Half-plane: N_C = (0, H) and the shaft's top (A, H) are vertices; every facet tag lies on
  its side (bottom y = 0, right x = R, top y = H, axis x = 0) and has its length; the
  volume of revolution ∫ 2πr dA = π R² H to 1e-12; the edges along the shaft line are
  about h_path, the far ones about h.
- Cylinder: N_C = (0, 0, H) a vertex; bottom, top and side where they must be; volume and
  areas against π R² H, π R², 2π R H within the inscribed polygon's (h/R)²; refinement.
- The scene keys: a tilted axisymmetric needle, a bevel, layers, a needle radius past the
  block are refused with one line naming the key.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem

from conftest import assemble
from needle_dolfinx import compat
from needle_dolfinx import scene as sc
from needle_dolfinx.geometry.axisym_mesh import TAGS, AxisymGeometry, build_axisym_mesh
from needle_dolfinx.geometry.tissue_box import CYLINDER_TAGS, CylinderGeometry, build_tissue_cylinder


def _facet_vertices(msh, facets):
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, 0)
    f2v = msh.topology.connectivity(fdim, 0)
    return np.unique(np.concatenate([f2v.links(f) for f in facets]))


def _edges(msh):
    x = msh.geometry.x
    c = compat.geometry_dofmap(msh)
    k = c.shape[1]
    ii, jj = np.triu_indices(k, 1)
    e = np.concatenate([c[:, [i, j]] for i, j in zip(ii, jj)])
    return np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1), 0.5 * (x[e[:, 0]] + x[e[:, 1]])


def test_half_plane():
    R, H, A = 0.03, 0.05, 0.7e-3
    tm = build_axisym_mesh(AxisymGeometry(radius=R, height=H, needle_radius=A, h=0.003, h_path=0.0005,
                                          path_depth=0.02), MPI.COMM_SELF)
    msh = tm.mesh
    x = msh.geometry.x
    for p in ([0.0, H], [A, H]):
        assert np.linalg.norm(x[:, :2] - p, axis=1).min() == 0.0, p
    r = ufl.SpatialCoordinate(msh)[0]
    assert assemble(2 * math.pi * r * ufl.dx(domain=msh)) == pytest.approx(math.pi * R * R * H, rel=1e-12)
    one = fem.Constant(msh, compat.ScalarType(1.0))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tm.facet_tags)
    for name, k, val, length in (("bottom", 1, 0.0, R), ("top", 1, H, R), ("axis", 0, 0.0, H), ("right", 0, R, H)):
        assert assemble(one * ds(TAGS[name])) == pytest.approx(length, rel=1e-12), name
        verts = _facet_vertices(msh, tm.facet_tags.find(TAGS[name]))
        assert np.allclose(x[verts, k], val, atol=1e-15), name
    le, mid = _edges(msh)
    along = (np.abs(mid[:, 0] - A) < 0.002) & (mid[:, 1] > H - 0.02)
    far = (mid[:, 0] > 0.02) & (mid[:, 1] < 0.02)
    assert le[along].mean() < 1.3 * 0.0005 and le[far].mean() > 0.6 * 0.003, (le[along].mean(), le[far].mean())


def test_cylinder():
    R, H, h = 0.03, 0.05, 0.006
    tb = build_tissue_cylinder(CylinderGeometry(radius=R, height=H, h=h, h_path=0.002, path_depth=0.02),
                               MPI.COMM_SELF)
    msh = tb.mesh
    x = msh.geometry.x
    assert np.linalg.norm(x - [0.0, 0.0, H], axis=1).min() == 0.0
    assert np.hypot(x[:, 0], x[:, 1]).max() <= R * (1 + 1e-12)
    one = fem.Constant(msh, compat.ScalarType(1.0))
    poly = (h / R) ** 2  # the inscribed polygon's relative defect, to its order
    assert assemble(one * ufl.dx(domain=msh)) == pytest.approx(math.pi * R * R * H, rel=poly)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tb.facet_tags)
    for name, area in (("bottom", math.pi * R * R), ("top", math.pi * R * R), ("side", 2 * math.pi * R * H)):
        assert assemble(one * ds(CYLINDER_TAGS[name])) == pytest.approx(area, rel=poly), name
    for name, ok in (("bottom", lambda p: np.abs(p[:, 2]) < 1e-12), ("top", lambda p: np.abs(p[:, 2] - H) < 1e-12),
                     ("side", lambda p: np.abs(np.hypot(p[:, 0], p[:, 1]) - R) < 1e-9 * R)):
        assert ok(x[_facet_vertices(msh, tb.facet_tags.find(CYLINDER_TAGS[name]))]).all(), name
    le, mid = _edges(msh)
    near = np.hypot(mid[:, 0], mid[:, 1]) < 0.001
    assert le[near & (mid[:, 2] > H - 0.02)].mean() < 1.5 * 0.002


@pytest.mark.parametrize("over, key", [
    (["needle.angle_deg=80"], "needle.angle_deg"),
    (["needle.angle_deg=100"], "needle.angle_deg"),
    (["needle.tilt_deg=10"], "needle.tilt_deg"),
    (["motion.t_insert=6.2"], "motion.t_insert"),  # 78.6 mm deep: within one h of the 80 mm bottom
    (["needle.tip=bevel"], "needle.tip"),
    (["layers.depths=[0.01]"], "layers.depths"),
    (["needle.radius=0.039"], "needle.radius"),
    (["lcm.probe=[0.01, 0.02, 0.03]"], "lcm.probe"),
])
def test_axisymmetric_scene_refusals(over, key):
    with pytest.raises(sc.SceneError, match=key.replace(".", r"\.")) as e:
        sc.load("paper_axisym.toml", over)
    assert "\n" not in str(e.value)


def test_cylinder_scene_refusals():
    with pytest.raises(sc.SceneError, match=r"needle\.tilt_deg"):
        sc.load("paper3d_cylinder.toml", ["needle.tilt_deg=60", "motion.speed=0.03"])
    with pytest.raises(sc.SceneError, match=r"layers\.depths"):
        sc.load("paper3d_cylinder.toml", ["layers.depths=[0.01]"])
    with pytest.raises(sc.SceneError, match=r"motion\.t_insert = 5\.9: .* bottom"):  # 74.7 mm, h = 6 mm
        sc.load("paper3d_cylinder.toml", ["motion.t_insert=5.9"])
    sc.load("paper3d_cylinder.toml", ["motion.t_insert=5.5"])  # 69.5 mm: 10.5 mm above the bottom
    with pytest.raises(sc.SceneError, match=r"mesh\.shape"):
        sc.load("paper3d_cylinder.toml", ["mesh.shape=sphere"])
    # mesh.depth and the contact point are unused by the cylinder: any value in range passes
    assert sc.load("paper3d_cylinder.toml", ["mesh.x_contact=0.0", "mesh.depth=0.01"])["mesh"]["shape"] == "cylinder"


@pytest.mark.parametrize("name", ["paper_axisym.toml", "paper3d_cylinder.toml"])
def test_a_motion_past_the_bottom_is_refused(name):
    """A motion object 79 mm deep in an 80 mm block: one line naming the motion."""
    from needle_dolfinx import TableMotion
    with pytest.raises(sc.SceneError, match=r"^motion: the motion's deepest tip depth 0\.079 m") as e:
        sc.from_dict({}, base=sc.load(name), motion=TableMotion([0.0, 1.0], [0.0, 0.079]))
    assert "\n" not in str(e.value)
    sc.from_dict({}, base=sc.load(name), motion=TableMotion([0.0, 1.0], [0.0, 0.06]))

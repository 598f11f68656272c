"""The 3D tissue box from geo/tissue_box.geo: N_C a vertex, faces, layers, refinement."""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_box import TAGS, BoxGeometry, build_tissue_box, needle_axis

from conftest import assemble

L = 0.08


def _edges(msh):
    x = msh.geometry.x
    c = compat.geometry_dofmap(msh)
    ii, jj = np.triu_indices(4, 1)
    e = np.concatenate([c[:, [i, j]] for i, j in zip(ii, jj)])
    return np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1), 0.5 * (x[e[:, 0]] + x[e[:, 1]])


def _dist_to_segment(p, o, n, length):
    t = np.clip((p - o) @ n, 0.0, length)
    return np.linalg.norm(p - o - t[:, None] * n, axis=1)


@pytest.mark.parametrize("theta,phi", [(0.0, 0.0), (30.0, 30.0)])
def test_box_faces_vertex_and_refinement(theta, phi):
    geom = BoxGeometry(h=0.008, h_path=0.002, theta_deg=theta, phi_deg=phi,
                       x_contact=0.035, y_contact=0.045)
    tb = build_tissue_box(geom, comm=MPI.COMM_SELF)
    msh = tb.mesh
    x = msh.geometry.x
    assert msh.topology.dim == 3 and msh.geometry.dim == 3
    # N_C is a mesh vertex, exactly
    assert np.linalg.norm(x - [0.035, 0.045, L], axis=1).min() == 0.0
    assert np.all(x >= -1e-15) and np.all(x <= L + 1e-15)
    one = fem.Constant(msh, compat.ScalarType(1.0))
    assert assemble(one * ufl.dx(domain=msh)) == pytest.approx(L ** 3, rel=1e-12)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tb.facet_tags)
    where = {"bottom": (2, 0.0), "top": (2, L), "left": (0, 0.0), "right": (0, L),
             "front": (1, 0.0), "back": (1, L)}
    for name, (k, val) in where.items():
        assert assemble(one * ds(TAGS[name])) == pytest.approx(L ** 2, rel=1e-12), name
        facets = tb.facet_tags.find(TAGS[name])
        msh.topology.create_connectivity(2, 0)
        f2v = msh.topology.connectivity(2, 0)
        verts = np.unique(np.concatenate([f2v.links(f) for f in facets]))
        # vertex ids equal geometry node ids for a P1 mesh from gmsh in DOLFINx 0.5
        assert np.allclose(msh.geometry.x[verts, k], val, atol=1e-15), name
    # refinement: edges near the path are ~h_path, far ones ~h
    le, mid = _edges(msh)
    d = _dist_to_segment(mid, geom.contact_point, needle_axis(theta, phi), 0.04)
    near, far = le[d < 0.001].mean(), le[d > 0.02].mean()
    print(f"theta {theta}: {msh.topology.index_map(3).size_local} tets, mean edge near the "
          f"path {near:.4f} m, far {far:.4f} m")
    assert near < 1.6 * geom.h_path and far > 0.7 * geom.h


def test_layered_box_cell_tags():
    geom = BoxGeometry(h=0.012, h_path=0.003, depths=(0.004, 0.02))
    tb = build_tissue_box(geom, comm=MPI.COMM_SELF)
    msh, ct = tb.mesh, tb.cell_tags
    assert tb.layer_tags == (11, 12, 13)
    cz = msh.geometry.x[compat.geometry_dofmap(msh)][:, :, 2]
    tops = [L, L - 0.004, L - 0.02]
    bots = [L - 0.004, L - 0.02, 0.0]
    n_cells = msh.topology.index_map(3).size_local
    found = 0
    for tag, top, bot in zip(tb.layer_tags, tops, bots):
        cells = ct.find(tag)
        found += len(cells)
        assert len(cells) > 0
        # every vertex of a layer's cell lies in the layer: the mesh conforms
        assert np.all(cz[cells] <= top + 1e-12) and np.all(cz[cells] >= bot - 1e-12)
        dx = ufl.Measure("dx", domain=msh, subdomain_data=ct)
        vol = assemble(fem.Constant(msh, compat.ScalarType(1.0)) * dx(tag))
        assert vol == pytest.approx(L * L * (top - bot), rel=1e-12)
    assert found == n_cells


def test_box_vertex_where_the_axis_crosses_an_interface():
    """The point where the tilted axis crosses interface 1 is a mesh vertex (points=(1,)),
    interface 0's crossing is not (a default box carries neither), and the layers still
    conform."""
    kw = dict(h=0.012, h_path=0.003, depths=(0.004, 0.02), theta_deg=20.0, phi_deg=40.0)
    geom = BoxGeometry(points=(1,), **kw)
    o, n = geom.contact_point, geom.axis
    p0, p1 = o + 0.004 / -n[2] * n, o + 0.02 / -n[2] * n
    x = build_tissue_box(geom, comm=MPI.COMM_SELF).mesh.geometry.x
    assert np.linalg.norm(x - p1, axis=1).min() < 1e-12
    assert np.linalg.norm(x - p0, axis=1).min() > 1e-5
    x = build_tissue_box(BoxGeometry(**kw), comm=MPI.COMM_SELF).mesh.geometry.x
    assert np.linalg.norm(x - p1, axis=1).min() > 1e-5
    with pytest.raises(ValueError) as err:
        BoxGeometry(points=(2,), **kw)
    assert "\n" not in str(err.value) and "interface 2" in str(err.value)


def test_gmsh_parameters_do_not_leak():
    """gmsh keeps -setnumber values within a process: a default box after a moved N_C
    must have N_C back at the centre of the top face."""
    build_tissue_box(BoxGeometry(h=0.02, x_contact=0.02, y_contact=0.06), comm=MPI.COMM_SELF)
    x = build_tissue_box(BoxGeometry(h=0.02), comm=MPI.COMM_SELF).mesh.geometry.x
    assert np.linalg.norm(x - [0.04, 0.04, L], axis=1).min() == 0.0


@pytest.mark.parametrize("kwargs", [dict(h=0.0), dict(h=0.01, h_path=0.02), dict(theta_deg=90.0),
                                    dict(x_contact=0.09), dict(depths=(0.03, 0.01)),
                                    dict(depths=(0.1,))])
def test_bad_parameters_one_line(kwargs):
    with pytest.raises(ValueError) as err:
        BoxGeometry(**kwargs)
    assert "\n" not in str(err.value)


def test_layers_of_the_box_for_the_layered_tissue():
    """physics.layered reads the box's layer tags as it reads the 2D block's."""
    from needle_dolfinx.physics.layered import Layers, cell_layers
    geom = BoxGeometry(h=0.016, depths=(0.004, 0.02))
    tb = build_tissue_box(geom, comm=MPI.COMM_SELF)
    lay = cell_layers(tb, Layers(depths=geom.depths))
    zc = tb.mesh.geometry.x[compat.geometry_dofmap(tb.mesh)][:, :, 2].mean(axis=1)
    expect = np.where(zc > L - 0.004, 0, np.where(zc > L - 0.02, 1, 2))
    assert np.array_equal(lay, expect)
    assert set(lay.tolist()) == {0, 1, 2}

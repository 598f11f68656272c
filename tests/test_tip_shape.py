"""The tip's shape (needle.tip = flat | cone | bevel) on the footprint contact before puncture.

- The heights z(l) of the tip surface above the apex against the formulas written out here:
  a 2D wedge and a bevel on either side, a 3D cone and a bevel at an azimuth, on a tilted
  axis too.
- A cone (2D wedge, 80°) and a bevel (2D, the apex on the -x side; 3D at azimuth 30°) held
  quasi-statically in the surface: the needle force equals the reaction of a plain DOLFINx
  static solve with each node in contact prescribed at the tip surface over it,
  u_y = -(d - z_i), to 1e-8; every footprint node is at or above the tip surface (Signorini,
  1e-12 m) with a pushing force where it touches; more than one node and fewer than all
  touch, and the force differs from a flat tip's.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import ufl
from petsc4py import PETSc

from dolfinx import fem, mesh as dmesh

from conftest import lame_pair, solve_linear
from needle_dolfinx import Simulation, TableMotion
from needle_dolfinx import scene as sc
from needle_dolfinx.geometry.tip_shape import TipShape
from needle_dolfinx.geometry.tissue_mesh import TAGS

FAST = ["output.interval=0", "output.figures=false"]


def test_heights_against_the_formulas():
    n2 = np.array([0.0, -1.0])
    c2 = np.array([0.04, 0.08])
    X = np.array([[0.0395, 0.08], [0.04, 0.08], [0.0403, 0.08], [0.0405, 0.08]])
    s = X[:, 0] - 0.04
    cot60, cot20 = 1 / math.tan(math.radians(60)), 1 / math.tan(math.radians(20))
    np.testing.assert_allclose(TipShape("cone", 60.0).heights(X, c2, n2, 5e-4), np.abs(s) * cot60, atol=1e-15)
    np.testing.assert_allclose(TipShape("flat").heights(X, c2, n2, 5e-4), 0.0, atol=0)
    # 2D bevel: azimuth 0 puts the apex on the side of n rotated by +90° (+x here), 180 on -x
    np.testing.assert_allclose(TipShape("bevel", 20.0, 0.0).heights(X, c2, n2, 5e-4), (5e-4 - s) * cot20,
                               atol=1e-15)
    np.testing.assert_allclose(TipShape("bevel", 20.0, 180.0).heights(X, c2, n2, 5e-4), (5e-4 + s) * cot20,
                               atol=1e-15)
    with pytest.raises(ValueError, match="0 or 180"):
        TipShape("bevel", 20.0, 90.0).heights(X, c2, n2, 5e-4)
    # 3D, tilted axis: the lateral offset is the part of X - c normal to n
    th, ph = math.radians(25.0), math.radians(-40.0)
    n3 = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])
    c3 = np.array([0.01, 0.02, 0.03])
    rng = np.random.default_rng(1)
    Y = c3 + rng.uniform(-4e-4, 4e-4, (7, 3))
    lat = [(y - c3) - ((y - c3) @ n3) * n3 for y in Y]
    np.testing.assert_allclose(TipShape("cone", 35.0).heights(Y, c3, n3, 5e-4),
                               [np.linalg.norm(v) / math.tan(math.radians(35.0)) for v in lat], atol=1e-15)
    e = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0)), 0.0])
    e_b = (e - (e @ n3) * n3) / np.linalg.norm(e - (e @ n3) * n3)
    np.testing.assert_allclose(TipShape("bevel", 20.0, 30.0).heights(Y, c3, n3, 5e-4),
                               [(5e-4 - v @ e_b) * cot20 for v in lat], atol=1e-15)
    with pytest.raises(ValueError, match="angle_deg"):
        TipShape("cone", 90.0)


def test_scene_keys_are_checked():
    with pytest.raises(sc.SceneError, match="needle.tip"):
        sc.load(None, ["needle.tip=round"])
    with pytest.raises(sc.SceneError, match="needle.tip_angle_deg"):
        sc.load(None, ["needle.tip=cone", "needle.tip_angle_deg=90"])
    with pytest.raises(sc.SceneError, match="needle.bevel_azimuth_deg"):
        sc.load(None, ["needle.tip=bevel", "needle.bevel_azimuth_deg=45"])
    assert sc.load(None, ["needle.tip=bevel", "needle.bevel_azimuth_deg=-180"])["needle"]["tip"] == "bevel"
    assert sc.load(None, ["mesh.dim=3", "needle.tip=bevel", "needle.bevel_azimuth_deg=45"])


def dirichlet_reaction(sim, targets: dict) -> float:
    """The axial reaction of the nodes held at u_y = -target (2D) or u_z = -target (3D)
    (a vertical needle, n = -e_y or -e_z), bottom fixed, in a plain DOLFINx static solve on
    the simulation's mesh (2D with the thickness and the plane's Lamé pair)."""
    msh = sim.tissue_mesh.mesh
    dim = msh.topology.dim
    t = sim.scene["tissue"]
    lam, mu = lame_pair(t["E"], t["nu"], t["plane"]) if dim == 2 else lame_pair(t["E"], t["nu"])
    th = t["thickness"] if dim == 2 else 1.0

    def sigma(w):
        g = ufl.grad(w)
        return lam * ufl.tr(g) * ufl.Identity(dim) + mu * (g + g.T)

    V = fem.VectorFunctionSpace(msh, ("Lagrange", 1))
    bottom = sim.tissue_mesh.facet_tags.find(TAGS["bottom"])
    zero = np.zeros(dim, dtype=PETSc.ScalarType)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V, dim - 1, bottom), V)]
    held = []
    for p, value in targets.items():
        verts = dmesh.locate_entities(msh, 0, lambda x, p=p: np.all(np.isclose(x[:dim].T, p, atol=1e-10), axis=1))
        d = fem.locate_dofs_topological(V.sub(dim - 1), 0, verts)
        assert len(d) == 1
        bcs.append(fem.dirichletbc(PETSc.ScalarType(-value), d, V.sub(dim - 1)))
        held.append(d)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    uh = fem.Function(V)
    solve_linear(th * ufl.inner(sigma(u), ufl.sym(ufl.grad(w))) * ufl.dx,
                 ufl.inner(fem.Constant(msh, zero), w) * ufl.dx, bcs, uh)
    r = fem.petsc.assemble_vector(fem.form(th * ufl.inner(sigma(uh), ufl.sym(ufl.grad(w))) * ufl.dx))
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return -float(r.array[np.concatenate(held)].sum())


@functools.lru_cache(maxsize=None)
def flat_force() -> float:
    return float(held_indentation(())[1][-1])


def held_indentation(overrides):
    """0.4 mm into the surface in 1 s, held 3 s (c/E = 0.1 s: 30 relaxation times), a 1 mm
    needle off the block's centre, the footprint resolved (h_path = 0.25 mm)."""
    motion = TableMotion([0.0, 1.0, 4.0], [0.0, 0.9e-3, 0.9e-3], offset=-0.5e-3)
    scene = sc.load("fast.toml", FAST + ["time.t_end=4.0", "time.dt=0.01", "tissue.c=2e3", "puncture.force=100",
                                         "friction.law=none", "needle.radius=1e-3", "mesh.h_path=0.25e-3",
                                         "mesh.x_contact=0.031"] + list(overrides))
    sim = Simulation.from_scene(scene, motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    return sim, np.array([r["needle_force"] for r in rows])


@pytest.mark.slow
@pytest.mark.parametrize("shape, z", [
    (["needle.tip=cone", "needle.tip_angle_deg=80"], lambda s: np.abs(s) / math.tan(math.radians(80))),
    (["needle.tip=bevel", "needle.tip_angle_deg=75", "needle.bevel_azimuth_deg=180"],
     lambda s: (1e-3 + s) / math.tan(math.radians(75)))])
def test_shaped_tip_against_a_dirichlet_solve(shape, z):
    sim, f = held_indentation(shape)
    ct = sim.lcm.contact
    X = sim.band.X[ct.blocks]
    s = X[:, 0] - 0.031
    zi = z(s)  # the tip surface's height over each footprint node, written out
    d = 0.4e-3
    u = sim.lcm.refresh_state().u.reshape(-1, 2)[ct.blocks]
    gap = -u[:, 1] - (d - zi)  # (x_i - o)·n - (d - z_i) with n = -y, the nodes on the surface
    touching = ct.lam > 0
    assert 2 <= touching.sum() < len(ct.blocks), ct.lam
    assert gap.min() >= -1e-12 and np.abs(gap[touching]).max() <= 1e-12, gap
    ref = dirichlet_reaction(sim, {tuple(X[i]): d - zi[i] for i in np.flatnonzero(touching)})
    assert abs(f[-1] - ref) <= 1e-8 * abs(ref), (f[-1], ref)
    assert f[-1] < 0.9 * flat_force()


@pytest.mark.slow
def test_3d_bevel_against_a_dirichlet_solve():
    """A 3 mm bevel of 85° with its apex at azimuth 30°, 0.4 mm into the top face of
    test_lcm3d's box (N_C off the centre), held quasi-statically."""
    from test_lcm3d import small_scene
    motion = TableMotion([0.0, 1.0, 3.0], [0.0, 0.9e-3, 0.9e-3], offset=-0.5e-3)
    scene = small_scene(needle={"radius": 3e-3, "depth0": -0.5e-3, "tip": "bevel", "tip_angle_deg": 85.0,
                                "bevel_azimuth_deg": 30.0},
                        mesh={"h_path": 0.001, "x_contact": 0.018, "y_contact": 0.021},
                        tissue={"c": 2e3}, puncture={"force": 100.0}, friction={"law": "none"},
                        time={"dt": 0.01, "t_end": 3.0})
    sim = Simulation.from_scene(scene, motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    f = rows[-1]["needle_force"]
    ct = sim.lcm.contact
    X = sim.band.X[ct.blocks]
    lat = X[:, :2] - [0.018, 0.021]
    e_b = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    zi = (3e-3 - lat @ e_b) / math.tan(math.radians(85.0))
    d = 0.4e-3
    u = sim.lcm.refresh_state().u.reshape(-1, 3)[ct.blocks]
    gap = -u[:, 2] - (d - zi)
    touching = ct.lam > 0
    assert 2 <= touching.sum() < len(ct.blocks), ct.lam
    assert (lat[touching] @ e_b).mean() > (lat[~touching] @ e_b).mean() + 1e-3  # the apex's side
    assert gap.min() >= -1e-12 and np.abs(gap[touching]).max() <= 1e-12, gap
    ref = dirichlet_reaction(sim, {tuple(X[i]): d - zi[i] for i in np.flatnonzero(touching)})
    assert abs(f - ref) <= 1e-8 * abs(ref), (f, ref)
    assert abs(f - rows[-1]["bottom_force_z"]) <= 1e-6 * abs(f)

"""The tip's shape (needle.tip = flat | cone | bevel) on the footprint contact before puncture.

- The heights z(l) of the tip surface above the apex against the formulas written out here:
  a 2D wedge and a bevel on either side, a 3D cone and a bevel at an azimuth, on a tilted
  axis too.
- A cone (2D wedge, 80°) and a bevel (2D, the apex on the -x side; 3D at azimuths 30° and
  -120° on a 40 x 36 x 32 mm box, N_C off its centre) held quasi-statically in the surface:
  the contact forces equal a plain static KKT solve's with each node in contact held on the
  tip's surface (the wedge along n, u_y = -(d - z_i); the bevel on its face's plane along its
  normal ν) to 1e-7; every footprint node is at or above the surface (Signorini, 1e-12 m)
  with a pushing force where it touches; more than one node and fewer than all touch. The
  bevel pushes the needle towards its apex, |F_lat| / F_axial = cot β; a cone gives no
  lateral force (<= 1e-9 of the axial).
"""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import ufl

from dolfinx import fem

from conftest import lame_pair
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


def held_reaction(sim, X: np.ndarray, nu: np.ndarray, g0: np.ndarray) -> np.ndarray:
    """λ_i, the force on the tissue along ν at each node X_i of a plain static solve (bottom
    fixed) with ν·u_i = -g0_i there: the KKT system [[K, G], [G^T, 0]] of a DOLFINx
    stiffness (2D with the thickness and the plane's Lamé pair), solved by SciPy; ν = n is
    the Dirichlet problem u_n = -g0."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    msh = sim.tissue_mesh.mesh
    dim = msh.topology.dim
    t = sim.scene["tissue"]
    lam, mu = lame_pair(t["E"], t["nu"], t["plane"]) if dim == 2 else lame_pair(t["E"], t["nu"])
    th = t["thickness"] if dim == 2 else 1.0
    V = fem.VectorFunctionSpace(msh, ("Lagrange", 1))
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    g = ufl.grad(u)
    K = fem.petsc.assemble_matrix(fem.form(th * ufl.inner(lam * ufl.tr(g) * ufl.Identity(dim) + mu * (g + g.T),
                                                          ufl.sym(ufl.grad(w))) * ufl.dx))
    K.assemble()
    K = sp.csr_matrix(K.getValuesCSR()[::-1])
    n_dof = K.shape[0]
    bottom = fem.locate_dofs_topological(V, dim - 1, sim.tissue_mesh.facet_tags.find(TAGS["bottom"]))
    free = np.setdiff1d(np.arange(n_dof), (dim * bottom[:, None] + np.arange(dim)).ravel())
    coords = V.tabulate_dof_coordinates()[:, :dim]
    G = np.zeros((n_dof, len(X)))
    for i, x in enumerate(X):
        blk = int(np.argmin(np.linalg.norm(coords - x, axis=1)))
        assert np.linalg.norm(coords[blk] - x) < 1e-12
        G[dim * blk + np.arange(dim), i] = nu
    Gf = sp.csr_matrix(G[free])
    kkt = sp.bmat([[K[free][:, free], Gf], [Gf.T, None]], format="csc")
    sol = spla.spsolve(kkt, np.concatenate([np.zeros(len(free)), -np.asarray(g0)]))
    return -sol[len(free):]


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
    return sim, np.array([r["needle_force"] for r in rows]), np.array([r["needle_force_lateral"] for r in rows])


@pytest.mark.slow
@pytest.mark.parametrize("shape, z, nu", [
    (["needle.tip=cone", "needle.tip_angle_deg=80"], lambda s: np.abs(s) / math.tan(math.radians(80)),
     np.array([0.0, -1.0])),
    # the apex at -x: the face's normal sin β n - cos β e_b with e_b = -x, n = -y
    (["needle.tip=bevel", "needle.tip_angle_deg=75", "needle.bevel_azimuth_deg=180"],
     lambda s: (1e-3 + s) / math.tan(math.radians(75)),
     np.array([math.cos(math.radians(75)), -math.sin(math.radians(75))]))])
def test_shaped_tip_against_a_held_solve(shape, z, nu):
    sim, f, lateral = held_indentation(shape)
    ct = sim.lcm.contact
    X = sim.band.X[ct.blocks]
    s = X[:, 0] - 0.031
    d = 0.4e-3
    # the tip's surface through the apex (0.031 - 1e-3 for the bevel, 0.031 for the wedge)
    # at depth d: ν·(x_i - a) for the bevel's plane, (x_i - o)·n - (d - z_i) for the wedge
    u = sim.lcm.refresh_state().u.reshape(-1, 2)[ct.blocks]
    if "needle.tip=bevel" in shape:
        apex = np.array([0.031 - 1e-3, 0.08 - d])
        gap = (X + u - apex) @ nu
        gap0 = (X - apex) @ nu
    else:
        gap = -u[:, 1] - (d - z(s))
        gap0 = -(d - z(s))
    touching = ct.lam > 0
    assert 2 <= touching.sum() < len(ct.blocks), ct.lam
    assert gap.min() >= -1e-12 and np.abs(gap[touching]).max() <= 1e-12, gap
    ref = held_reaction(sim, X[touching], nu, gap0[touching])
    np.testing.assert_allclose(ct.lam[touching], ref, rtol=1e-7, atol=1e-9 * ref.max())
    axial = -ref.sum() * nu[1]  # n = -y
    assert abs(f[-1] - axial) <= 1e-8 * abs(axial), (f[-1], axial)
    assert f[-1] < 0.9 * flat_force()
    # the needle's lateral force (along its normal, +x for n = -y): the face's push
    np.testing.assert_allclose(lateral[-1], ref.sum() * -nu[0], rtol=1e-8, atol=1e-12 * axial)


def indent_3d(needle: dict):
    """0.4 mm into the top face of a 40 x 36 x 32 mm box, N_C off its centre, a 3 mm needle
    held quasi-statically."""
    from test_lcm3d import small_scene
    motion = TableMotion([0.0, 1.0, 3.0], [0.0, 0.9e-3, 0.9e-3], offset=-0.5e-3)
    scene = small_scene(needle={"radius": 3e-3, "depth0": -0.5e-3, **needle},
                        mesh={"h_path": 0.001, "x_contact": 0.018, "y_contact": 0.021, "depth": 0.036,
                              "height": 0.032},
                        tissue={"c": 2e3}, puncture={"force": 100.0}, friction={"law": "none"},
                        time={"dt": 0.01, "t_end": 3.0})
    sim = Simulation.from_scene(scene, motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    return sim, rows[-1]


@pytest.mark.slow
@pytest.mark.parametrize("azimuth", [30.0, -120.0])
def test_3d_bevel_pushes_the_needle_towards_its_apex(azimuth):
    """An 85° bevel, its apex at the azimuth: the contact holds the footprint nodes on the
    face's plane along its normal ν = sin β n - cos β e_b (a KKT solve's forces to 1e-7),
    and the needle's lateral force points to the apex, |F_lat| / F_axial = cot β."""
    beta = 85.0
    sim, row = indent_3d({"tip": "bevel", "tip_angle_deg": beta, "bevel_azimuth_deg": azimuth})
    f = row["needle_force"]
    ct = sim.lcm.contact
    X = sim.band.X[ct.blocks]
    e_b = np.array([math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth)), 0.0])
    n = np.array([0.0, 0.0, -1.0])
    nu = math.sin(math.radians(beta)) * n - math.cos(math.radians(beta)) * e_b
    d = 0.4e-3
    apex = np.array([0.018, 0.021, 0.032]) + d * n + 3e-3 * e_b
    u = sim.lcm.refresh_state().u.reshape(-1, 3)[ct.blocks]
    gap = (X + u - apex) @ nu
    touching = ct.lam > 0
    assert 2 <= touching.sum() < len(ct.blocks), ct.lam
    lat = X[touching, :2] - [0.018, 0.021]
    assert (lat @ e_b[:2]).mean() > ((X[~touching, :2] - [0.018, 0.021]) @ e_b[:2]).mean() + 1e-3  # the apex's side
    assert gap.min() >= -1e-12 and np.abs(gap[touching]).max() <= 1e-12, gap
    ref = held_reaction(sim, X[touching], nu, ((X - apex) @ nu)[touching])
    np.testing.assert_allclose(ct.lam[touching], ref, rtol=1e-7, atol=1e-9 * ref.max())
    axial = ref.sum() * math.sin(math.radians(beta))
    assert abs(f - axial) <= 1e-8 * axial, (f, axial)
    assert abs(f - row["bottom_force_z"]) <= 1e-6 * abs(f)
    F_lat = sim.lcm.contact.lateral  # on the needle
    np.testing.assert_allclose(F_lat / np.linalg.norm(F_lat), e_b, atol=1e-9)
    assert abs(np.linalg.norm(F_lat) / f - 1.0 / math.tan(math.radians(beta))) <= 1e-9
    assert abs(row["needle_force_lateral"] - np.linalg.norm(F_lat)) <= 1e-12 * f


@pytest.mark.slow
def test_3d_cone_has_no_lateral_force():
    """An 80° cone on the same off-centre footprint: no lateral force on the needle (<= 1e-9
    of the axial) while several nodes around the apex touch."""
    sim, row = indent_3d({"tip": "cone", "tip_angle_deg": 80.0})
    assert (sim.lcm.contact.lam > 0).sum() >= 3 and row["needle_force"] > 1e-3
    assert abs(row["needle_force_lateral"]) <= 1e-9 * row["needle_force"]
    assert np.linalg.norm(sim.lcm.contact.lateral) <= 1e-9 * row["needle_force"]



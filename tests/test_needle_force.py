"""The needle force (contact before puncture, cutting, friction) against independent results.

- Indentation before puncture: the needle force after a slow indentation and a long hold
  equals the reaction of the same footprint displacement prescribed as a Dirichlet
  condition in a plain DOLFINx static solve on the same mesh (forms written out here), to
  1e-8 relative; and the bottom force (global equilibrium) to 1e-6.
- Puncture at exactly the first step whose contact force reaches puncture.force; the force
  drops after it; no contact force after it.
- friction.law = 'none': the needle force is cutting.force at every step of the insertion
  after puncture (1e-12) and 0 while holding and retracting; with friction the needle force
  is the sum of its parts (1e-12) and the bottom force in the quasi-static hold (1 %).
- Layered cutting: the force switches at the step the tip crosses the interface;
  re-advancing through the cut path adds none.
- 3D interface puncture: the footprint and the triangle around the axis on a grid, the
  crossing of a deformed triangle against the line-plane intersection (1e-12); a held
  indentation of the interface equals the bottom force (1e-6) with the gaps >= -1e-12 and
  the tip region above it; a tilted needle punctures at the first step reaching the force.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from petsc4py import PETSc

from dolfinx import fem, mesh as dmesh

from conftest import held_reaction_3d, lame_pair, solve_linear, stress
from needle_dolfinx import Simulation, TableMotion
from needle_dolfinx import scene as sc
from needle_dolfinx.geometry.needle import Needle
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.lcm.needle_force import InterfaceContact, interface_blocks

FAST = ["output.interval=0", "output.figures=false"]


def run(overrides, motion=None, base="fast.toml"):
    sim = Simulation.from_scene(sc.load(base, FAST + overrides), motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    return sim, {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


@pytest.fixture(scope="module")
def blunt_no_friction():
    return run(["time.t_end=5.0", "puncture.force=1.5", "cutting.force=0.1", "friction.law=none"])


def test_puncture_at_the_first_step_reaching_the_force(blunt_no_friction):
    sim, R = blunt_no_friction
    fc = R["contact_force"]
    k = int(np.flatnonzero(R["punctured"])[0])
    assert fc[k] >= 1.5 and (fc[:k] < 1.5).all()
    assert k == int(np.flatnonzero(fc >= 1.5)[0])
    assert fc[:k].max() > 0.5  # the surface was indented before
    assert (fc[k + 1:] == 0).all() and (R["n_regions"][:k + 1] == 0).all()
    assert R["needle_force"][k + 1] < 0.5 * R["needle_force"][k]  # the drop
    assert (R["punctured"][k:] == 1).all()


def test_no_friction_needle_force_is_the_cutting_force(blunt_no_friction):
    sim, R = blunt_no_friction
    k = int(np.flatnonzero(R["punctured"])[0])
    t = R["t"]
    insert = (np.arange(t.size) > k) & (t <= 2.0 + 1e-9)
    after = t > 2.0 + 1e-9
    assert insert.sum() > 100
    np.testing.assert_allclose(R["needle_force"][insert], 0.1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(R["cutting_force"][insert], 0.1, rtol=0, atol=1e-12)
    assert (R["needle_force"][after] == 0).all() and (R["cutting_force"][after] == 0).all()


def test_with_friction_the_needle_force_is_its_parts_and_the_bottom_force():
    sim, R = run(["time.t_end=4.0", "puncture.force=1.5", "cutting.force=0.1"])
    parts = R["contact_force"] + R["cutting_force"] + R["friction_total"]
    np.testing.assert_allclose(R["needle_force"], parts, rtol=0, atol=1e-12)
    assert R["friction_total"].max() > 0.5 and R["cutting_force"].max() == 0.1
    hold = (R["t"] > 3.0) & (R["t"] < 3.99)  # the tissue sticks to the held needle and creeps: quasi-static
    rel = np.abs(R["needle_force"][hold] - R["bottom_force_y"][hold]) / np.abs(R["needle_force"][hold])
    assert rel.max() < 0.01, rel.max()
    assert R["needle_force_lateral"][R["n_regions"] > 0].any()


def test_cutting_per_layer_and_no_cutting_in_a_cut_path():
    # in 9 mm, back to 4 mm, in again to 14 mm: the interface at 6 mm
    motion = TableMotion([0.0, 1.0, 1.5, 2.5, 3.0], [0.0, 0.011, 0.006, 0.016, 0.016], offset=-2e-3)
    sim, R = run(["time.t_end=3.0", "layers.depths=[0.006]", "layers.cutting_force=[0.1, 0.3]",
                  "friction.law=none"], motion=motion)
    d, fc = R["tip_depth"], R["cutting_force"]
    first = R["t"] <= 1.0 + 1e-9
    inside = first & (d > 0) & (R["n_regions"] > 0)
    assert (fc[inside & (d < 0.006)] == 0.1).all() and (fc[inside & (d >= 0.006)] == 0.3).all()
    j = int(np.flatnonzero(d >= 0.006)[0])
    assert fc[j] == 0.3 and fc[j - 1] == 0.1  # switches at the crossing step
    again = (R["t"] > 1.5 + 1e-9) & (R["t"] <= 2.5 + 1e-9)
    assert (fc[again & (d <= 0.009 + 1e-12)] == 0).all()  # through the cut path
    assert (fc[again & (d > 0.009 + 1e-9)] == 0.3).all()
    assert (fc[(R["t"] > 1.0 + 1e-9) & (R["t"] <= 1.5)] == 0).all()  # retracting
    np.testing.assert_allclose(R["needle_force"], fc, rtol=0, atol=1e-12)


def static_indentation_reaction(sim, depth: float) -> float:
    """The axial reaction of the footprint nodes in contact held at the tip (Dirichlet),
    bottom fixed, in a plain DOLFINx static solve on the simulation's mesh."""
    msh = sim.tissue_mesh.mesh
    t = sim.scene["tissue"]
    lam, mu = lame_pair(t["E"], t["nu"], t["plane"])
    V = fem.VectorFunctionSpace(msh, ("Lagrange", 1))
    ct = sim.lcm.contact
    pts = sim.band.X[ct.blocks[ct.lam > 0]]
    assert len(pts) >= 1

    def near(x):
        return np.any([np.isclose(x[0], p[0], atol=1e-10) & np.isclose(x[1], p[1], atol=1e-10)
                       for p in pts], axis=0)

    verts = dmesh.locate_entities(msh, 0, near)
    fdim = msh.topology.dim - 1
    bottom = sim.tissue_mesh.facet_tags.find(TAGS["bottom"])
    zero = np.zeros(2, dtype=PETSc.ScalarType)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V, fdim, bottom), V)]
    n = sim.needle.n
    assert abs(n[0]) < 1e-15  # vertical: the axial component is -y
    ydofs = fem.locate_dofs_topological(V.sub(1), 0, verts)
    bcs.append(fem.dirichletbc(PETSc.ScalarType(-depth), ydofs, V.sub(1)))
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    th = t["thickness"]
    a = th * ufl.inner(stress(u, lam, mu), ufl.sym(ufl.grad(w))) * ufl.dx
    L = ufl.inner(fem.Constant(msh, zero), w) * ufl.dx
    uh = fem.Function(V)
    solve_linear(a, L, bcs, uh)
    r = fem.petsc.assemble_vector(fem.form(th * ufl.inner(stress(uh, lam, mu), ufl.sym(ufl.grad(w))) * ufl.dx))
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    arr = r.array
    n_own = V.dofmap.index_map.size_local
    owned = ydofs[ydofs < n_own * 2]
    f_y = msh.comm.allreduce(float(arr[owned].sum()))
    return -f_y  # the needle pushes along n = -y


def test_indentation_against_a_dirichlet_solve():
    # 0.4 mm into the surface in 1 s, held 3 s; c/E = 0.1 s, so the hold is 30 relaxation times
    motion = TableMotion([0.0, 1.0, 4.0], [0.0, 0.9e-3, 0.9e-3], offset=-0.5e-3)
    sim, R = run(["time.t_end=4.0", "time.dt=0.01", "tissue.c=2e3", "puncture.force=100",
                  "friction.law=none", "needle.radius=1e-3", "mesh.h_path=0.5e-3"], motion=motion)
    assert R["punctured"].max() == 0 and len(sim.lcm.contact.blocks) >= 3
    f = R["needle_force"][-1]
    ref = static_indentation_reaction(sim, 0.4e-3)
    assert f > 0.01
    assert abs(f - ref) <= 1e-8 * abs(ref), (f, ref)
    assert abs(f - R["bottom_force_y"][-1]) <= 1e-6 * abs(f)
    np.testing.assert_allclose(R["needle_force"], R["contact_force"], rtol=0, atol=0)


def test_cutting_load_is_split_by_the_tip_weights():
    """F_c n on the tip element's nodes: the resultant is F_c n and its first moment puts
    it at the tip (eqs. 16-17's split of a segment end), whatever the tip's cell."""
    sim = Simulation.from_scene(sc.load("fast.toml", FAST + ["cutting.force=0.25", "time.t_end=1.0"]))
    sim.run()
    t1 = sim.dyn.t + sim.scheme.dt  # the next step's contact detection places the tip
    sim.lcm.detect_contact(t1)
    cut, chain = sim.lcm.cutting, sim.chain
    assert len(chain) > 2 and cut.force == 0.25
    f = np.zeros(sim.dyn.f.size)
    cut(sim.dyn.t, f)
    n_own = sim.dyn.n_owned
    X = sim.V.tabulate_dof_coordinates()[:n_own // 2, :2]
    u = sim.dyn.u.x.array[:n_own].reshape(-1, 2)
    F = f[:n_own].reshape(-1, 2)
    np.testing.assert_allclose(F.sum(axis=0), 0.25 * sim.needle.n, rtol=0, atol=1e-15)
    moment = (F[:, 1] * (X + u)[:, 0] - F[:, 0] * (X + u)[:, 1]).sum()
    tip = sim.needle.tip(t1)  # in the configuration the weights were computed in (u_n)
    assert abs(moment - (0.25 * sim.needle.n[1] * tip[0] - 0.25 * sim.needle.n[0] * tip[1])) < 1e-14
    assert np.count_nonzero(np.abs(F).sum(axis=1)) == 3


def test_needle_work_before_puncture_is_the_work_on_the_tissue():
    """Before puncture the needle's work ∫F v dt goes into the tissue through the contact:
    it equals the tissue's external work (to the time discretization of the two sums)."""
    motion = TableMotion([0.0, 1.0, 3.0], [0.0, 1.5e-3, 1.5e-3], offset=-0.5e-3)
    sim, R = run(["time.t_end=3.0", "time.dt=0.005", "puncture.force=100", "friction.law=none"],
                 motion=motion)
    w_needle, w_tissue = R["needle_work"][-1], R["external_work"][-1]
    assert w_tissue > 1e-6
    assert abs(w_needle - w_tissue) <= 1e-2 * w_tissue, (w_needle, w_tissue)
    assert R["cutting_work"].max() == 0
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    assert abs(w_tissue - stored) <= 1e-3 * w_tissue


def test_lcp_against_enumeration_of_active_sets():
    """solve_lcp against the one active set (of all 2^k) whose solution is complementary."""
    import itertools
    from needle_dolfinx.lcm.needle_force import solve_lcp
    rng = np.random.default_rng(3)
    for _ in range(200):
        k = int(rng.integers(1, 6))
        B = rng.standard_normal((k, k))
        P = B @ B.T + 0.1 * np.eye(k)
        g0 = rng.standard_normal(k)
        found = []
        for mask in itertools.product([0, 1], repeat=k):
            A = np.flatnonzero(mask)
            lam = np.zeros(k)
            if A.size:
                lam[A] = np.linalg.solve(P[np.ix_(A, A)], -g0[A])
            g = g0 + P @ lam
            if (lam >= -1e-12).all() and (g >= -1e-12).all() and abs(lam @ g) < 1e-10:
                found.append(lam)
        assert len(found) >= 1
        np.testing.assert_allclose(solve_lcp(P, g0), found[0], rtol=0, atol=1e-10)


def test_oblique_needle_forces_balance_the_bottom_force():
    """θ = 60°: in the quasi-static hold the support's force balances the needle's force on
    the tissue, needle_force n (axial) - needle_force_lateral n⊥ (the shaft constraint's)."""
    sim, R = run(["time.t_end=3.0", "needle.angle_deg=60", "mesh.x_contact=0.03"])
    hold = (R["t"] > 2.5) & (R["t"] < 2.99)
    n, nrm = sim.needle.n, sim.needle.normal
    assert np.abs(R["needle_force_lateral"][hold]).min() > 0.05  # the lateral part is large
    for d in range(2):
        on_tissue = R["needle_force"] * n[d] - R["needle_force_lateral"] * nrm[d]
        err = np.abs(R[f"bottom_force_{'xy'[d]}"][hold] + on_tissue[hold]).max()
        assert err < 1e-6 * np.abs(R["needle_force"][hold]).max(), (d, err)


# -- puncture at a layer interface ---------------------------------------------------------
#: skin 6 mm over a deeper layer: cutting 0.1 N then 0.05 N; the path refined to 0.5 mm
LAYERED = ["layers.depths=[0.006]", "layers.cutting_force=[0.1, 0.05]", "mesh.h_path=0.5e-3"]


def tip_cell_depth(sim) -> float:
    """The reference depth below the top of the tip region's deepest vertex, m."""
    blocks = sim.chain.nodes[-1, 1]
    return float(sim.scene["mesh"]["height"] - sim.band.X[blocks, 1].min())


@pytest.mark.slow
def test_interface_indentation_holds_the_bottom_force():
    # 1 mm into the interface (6 mm deep) and held 2.5 s (25 relaxation times of c/E = 0.1 s)
    motion = TableMotion([0.0, 1.0, 3.5], [0.0, 0.0075, 0.0075], offset=-0.5e-3)
    sim, R = run(["time.t_end=3.5", "tissue.c=2e3", "friction.law=none", "layers.puncture_force=[0, 100]"]
                 + LAYERED, motion=motion)
    ic = sim.lcm.interfaces[0]
    assert len(ic.blocks) >= 3 and ic.engaged and not ic.punctured
    # a mesh vertex where the axis crosses the interface, as N_C on the surface
    assert len(ic.edge) == 1 and np.allclose(sim.band.X[ic.edge[0]], [0.04, 0.074], rtol=0, atol=1e-12)
    f = R["needle_force"]
    assert f[-1] > 0.05
    hold = R["t"] > 3.0
    assert (np.abs(f[hold] - R["bottom_force_y"][hold]) <= 1e-6 * f[-1]).all()
    # the active set: forces push, no node penetrates, complementarity, in the final state
    g = ic.axial(sim.lcm.refresh_state().u) - sim.needle.depth(sim.dyn.t)
    assert (ic.lam >= 0).all() and ic.lam.sum() == pytest.approx(f[-1], rel=1e-12)
    assert (g >= -1e-15).all() and np.abs(ic.lam * g).max() < 1e-15 * f[-1]
    # the tip's region stays in the upper layer; nothing is cut while the tip indents
    assert tip_cell_depth(sim) <= 0.006 + 1e-9
    held = R["contact_force"] > 0
    assert held.sum() > 100 and (R["cutting_force"][held] == 0).all()
    assert set(R["cutting_force"][~held]) <= {0.0, 0.1}


@pytest.fixture(scope="module")
def interface_puncture():
    # in at 13 mm/s to 5.5 mm, then at 1 mm/s into the interface; back to 4 mm, in again to
    # 9 mm. c/E = 0.1 s: the viscous jump at the first touch (~ k c/E v) is small against
    # the puncture force; cutting 0.02 N above, 0.01 N below (the force drops at puncture)
    motion = TableMotion([0.0, 0.5, 2.5, 3.0, 3.5], [0.0, 0.006, 0.008, 0.0045, 0.0095], offset=-0.5e-3)
    return run(["time.t_end=3.5", "friction.law=none", "tissue.c=2e3", "layers.depths=[0.006]",
                "layers.cutting_force=[0.02, 0.01]", "layers.puncture_force=[0, 0.05]", "mesh.h_path=0.5e-3"],
               motion=motion)


@pytest.mark.slow
def test_interface_puncture_at_the_first_step_reaching_its_force(interface_puncture):
    sim, R = interface_puncture
    fc, cut, nf = R["contact_force"], R["cutting_force"], R["needle_force"]
    k = int(np.flatnonzero(fc >= 0.05)[0])
    assert sim.lcm.interfaces[0].punctured and (fc[:k] < 0.05).all()
    first = int(np.flatnonzero(fc > 0)[0])
    assert k - first >= 20 and fc[first] < 0.6 * 0.05  # indented from well below the threshold
    assert (fc[k + 1:] == 0).all()  # released, and never again (the re-advance)
    assert nf[k + 1] < 0.5 * nf[k]  # the drop
    np.testing.assert_allclose(nf, fc + cut, rtol=0, atol=1e-12)
    # cutting: the upper layer's force until the tip touches, none while it indents, the
    # next layer's from the step after puncture, none through the cut path on the re-advance
    assert set(cut[:first]) == {0.0, 0.02} and cut[first - 1] == 0.02
    assert (cut[first:k + 1] == 0).all() and cut[k + 1] == 0.01
    d, t = R["tip_depth"], R["t"]
    deepest = d[t <= 2.5 + 1e-9].max()
    again = t > 3.0 + 1e-9
    assert (cut[again & (d <= deepest + 1e-12)] == 0).all() and (cut[again & (d > deepest + 1e-9)] == 0.01).all()
    assert (again & (d > deepest + 1e-9)).sum() > 10


def test_interface_puncture_ledger_closes(interface_puncture):
    sim, R = interface_puncture
    w = R["external_work"][-1]
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    assert R["cutting_work"][-1] > 0 and w > 0 and abs(w - stored) <= 1e-3 * w, (w, stored)


@pytest.mark.slow
def test_interface_puncture_with_friction():
    # the paper's 13 mm/s with friction: the rows, the friction and the contact in one system
    sim, R = run(["time.t_end=1.0", "layers.puncture_force=[0, 0.4]"] + LAYERED)
    fc, cut = R["contact_force"], R["cutting_force"]
    k = int(np.flatnonzero(fc >= 0.4)[0])
    assert (fc[:k] < 0.4).all() and fc[k - 1] > 0 and (fc[k + 1:] == 0).all()
    np.testing.assert_allclose(R["needle_force"], fc + cut + R["friction_total"], rtol=0, atol=1e-12)
    assert (cut[fc > 0] == 0).all() and cut[k + 1] == 0.05 and R["friction_total"][k + 1] > 0.1
    w = R["external_work"][-1]
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    assert abs(w - stored) <= 1e-3 * w, (w, stored)


# -- 3D: the blunt tip on the top face, cutting at the tip tetrahedron ---------------------
def box(**sections):
    """test_lcm3d's 40 mm box (h = 10 mm, 2 mm along the path), a 2 mm needle (the
    footprint: N_C and a neighbour), c/E = 0.1 s."""
    from test_lcm3d import small_scene
    base = {"needle": {"radius": 2e-3, "depth0": -0.5e-3}, "mesh": {"h_path": 0.002}, "tissue": {"c": 2e3}}
    for sec, vals in sections.items():
        base.setdefault(sec, {}).update(vals)
    return small_scene(**base)


def run3d(scene, motion):
    sim = Simulation.from_scene(scene, motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    return sim, {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


def static_indentation_reaction_3d(sim, depth: float) -> float:
    """The axial reaction of the footprint nodes in contact held at the tip (Dirichlet, -z),
    bottom fixed, in a plain DOLFINx static solve on the simulation's box."""
    ct = sim.lcm.contact
    pts = sim.band.X[ct.blocks[ct.lam > 0]]
    assert len(pts) >= 1 and np.allclose(sim.needle.n, [0, 0, -1])
    return held_reaction_3d(sim, pts, depth, atol=1e-10)


def test_3d_indentation_against_a_dirichlet_solve():
    # 0.4 mm into the top face in 1 s, held 2 s (20 relaxation times)
    motion = TableMotion([0.0, 1.0, 3.0], [0.0, 0.9e-3, 0.9e-3], offset=-0.5e-3)
    sim, R = run3d(box(puncture={"force": 100.0}, friction={"law": "none"},
                       time={"dt": 0.01, "t_end": 3.0}), motion)
    assert R["punctured"].max() == 0 and len(sim.lcm.contact.blocks) >= 2
    assert (sim.lcm.contact.lam > 0).sum() >= 2
    f = R["needle_force"][-1]
    ref = static_indentation_reaction_3d(sim, 0.4e-3)
    assert f > 0.01
    assert abs(f - ref) <= 1e-8 * abs(ref), (f, ref)
    assert abs(f - R["bottom_force_z"][-1]) <= 1e-6 * abs(f)
    np.testing.assert_allclose(R["needle_force"], R["contact_force"], rtol=0, atol=0)


@pytest.fixture(scope="module")
def puncture3d():
    # 1.5 mm/s to 1 mm below the surface, 5 mm/s to 6 mm, held 0.3 s, back 3 mm. dt = 2.5 ms:
    # the ledger's time discretization error is 1.1e-3 at 5 ms with a sharp needle and no
    # cutting as with them (5.7e-4 at 2.5 ms, 2.2e-4 at 1 ms)
    motion = TableMotion([0.0, 1.0, 2.0, 2.3, 2.6], [0.0, 1.5e-3, 6.5e-3, 6.5e-3, 3.5e-3], offset=-0.5e-3)
    return run3d(box(puncture={"force": 0.07}, cutting={"force": 0.05}, time={"t_end": 2.6, "dt": 2.5e-3}),
                 motion)


@pytest.mark.slow
def test_3d_puncture_at_the_first_step_reaching_the_force(puncture3d):
    sim, R = puncture3d
    fc, cut, nf = R["contact_force"], R["cutting_force"], R["needle_force"]
    k = int(np.flatnonzero(fc >= 0.07)[0])
    first = int(np.flatnonzero(fc > 0)[0])
    assert (fc[:k] < 0.07).all() and k - first >= 20 and (R["n_regions"][:k + 1] == 0).all()
    assert (fc[k + 1:] == 0).all() and (R["punctured"][k:] == 1).all() and R["punctured"][k - 1] == 0
    assert nf[k + 1] < nf[k]  # the drop
    np.testing.assert_allclose(nf, fc + cut + R["friction_total"], rtol=0, atol=1e-12)
    t = R["t"]
    assert (cut[k + 1:][t[k + 1:] <= 2.0 + 1e-9] == 0.05).all() and (cut[t > 2.0 + 1e-9] == 0).all()
    assert R["friction_total"][t <= 2.0 + 1e-9].max() > 0.05


def test_3d_puncture_ledger_closes(puncture3d):
    sim, R = puncture3d
    w = R["external_work"][-1]
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    assert R["cutting_work"][-1] > 0 and w > 0 and abs(w - stored) <= 1e-3 * w, (w, stored)


def test_3d_cutting_load_is_split_by_the_tip_weights():
    """F_c n on the tip tetrahedron's 4 nodes: the resultant is F_c n, its moment that of
    F_c n at the tip."""
    motion = TableMotion([0.0, 1.0], [0.0, 6.5e-3], offset=-0.5e-3)
    sim = Simulation.from_scene(box(cutting={"force": 0.25}, time={"t_end": 0.8}), motion=motion)
    sim.run()
    t1 = sim.dyn.t + sim.scheme.dt
    sim.lcm.detect_contact(t1)
    cut = sim.lcm.cutting
    assert len(sim.chain) > 1 and cut.force == 0.25
    f = np.zeros(sim.dyn.f.size)
    cut(sim.dyn.t, f)
    n_own = sim.dyn.n_owned
    X = sim.V.tabulate_dof_coordinates()[:n_own // 3]
    x = X + sim.dyn.u.x.array[:n_own].reshape(-1, 3)
    F = f[:n_own].reshape(-1, 3)
    np.testing.assert_allclose(F.sum(axis=0), 0.25 * sim.needle.n, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.cross(x, F).sum(axis=0), np.cross(sim.needle.tip(t1), 0.25 * sim.needle.n),
                               rtol=0, atol=1e-14)
    assert np.count_nonzero(np.abs(F).sum(axis=1)) == 4


def test_3d_scene_takes_puncture_and_interface_puncture():
    s = box(puncture={"force": 0.1}, cutting={"force": 0.05})
    assert s["puncture"]["force"] == 0.1 and s["cutting"]["force"] == 0.05
    s = box(layers={"depths": [0.01], "puncture_force": [0.0, 0.2]})
    assert s["layers"]["puncture_force"] == [0.0, 0.2]


# -- 3D: puncture at a layer interface -------------------------------------------------------
def test_3d_interface_blocks_and_crossing():
    """A tilted axis through a horizontal interface of a 2 x 2 grid of squares (split into
    triangles): the footprint, the triangle that brackets the axis, and the crossing of the
    deformed triangle against the line-plane intersection."""
    needle = Needle(np.zeros(3), angle_deg=10.0, azimuth_deg=30.0, radius=1.5e-3,
                    motion=TableMotion([0.0, 1.0], [0.0, 0.02]))
    o, n, depth = needle.origin, needle.n, 0.01
    p = o + depth / np.cos(np.radians(10.0)) * n
    c = p[:2] + [0.3e-3, -0.2e-3]  # p off the grid's nodes, 0.36 mm from its centre
    xs, ys = np.meshgrid(c[0] + np.array([-2e-3, 0.0, 2e-3]), c[1] + np.array([-2e-3, 0.0, 2e-3]))
    on = np.column_stack([xs.ravel(), ys.ravel(), np.full(9, -depth)])
    X = np.vstack([on + [0.0, 0.0, 2e-3], on])  # a layer of nodes above, never in the footprint
    blocks, edge = interface_blocks(X, o, n, depth, 1.5e-3, 1e-12)
    under = 9 + np.flatnonzero(np.hypot(on[:, 0] - p[0], on[:, 1] - p[1]) <= 1.5e-3)
    assert under.tolist() == [13]  # the centre node only
    assert len(edge) == 3 and 13 in edge and set(blocks) == set(under) | set(edge)
    # p lies in the triangle: its barycentric weights in the reference plane are in [0, 1]
    T = X[edge, :2]
    w = np.linalg.solve(np.vstack([T.T, np.ones(3)]), np.append(p[:2], 1.0))
    assert (w >= -1e-12).all()
    # the deformed triangle: each corner moved by a different (large) displacement
    rng = np.random.default_rng(3)
    u = np.zeros(X.size)
    u.reshape(-1, 3)[edge] = rng.uniform(-0.3e-3, 0.3e-3, (3, 3))
    ic = InterfaceContact(blocks, edge, X, needle, 1.0, depth)
    x = X[edge] + u.reshape(-1, 3)[edge]
    normal = np.cross(x[1] - x[0], x[2] - x[0])
    s_ref = float((x[0] - o) @ normal / (n @ normal))
    assert ic.crossing(u) == pytest.approx(s_ref, rel=1e-12)
    assert abs(s_ref - depth / np.cos(np.radians(10.0))) > 1e-5  # the deformation moved the crossing
    # a node at p: the one node
    X2 = np.vstack([X, p])
    blocks2, edge2 = interface_blocks(X2, o, n, depth, 1.5e-3, 1e-12)
    assert edge2.tolist() == [len(X)] and len(X) in blocks2


def tip_cell_depth_3d(sim) -> float:
    """The reference depth below the top of the tip region's deepest vertex, m."""
    blocks = sim.chain.nodes[-1, 1]
    return float(sim.scene["mesh"]["height"] - sim.band.X[blocks, 2].min())


def test_3d_interface_indentation_holds_the_bottom_force():
    # 1.5 mm into the interface (6 mm deep) in 1 s and held 1 s (10 relaxation times of c/E)
    motion = TableMotion([0.0, 1.0, 2.0], [0.0, 0.0075, 0.0075], offset=-0.5e-3)
    sim, R = run3d(box(layers={"depths": [0.006], "puncture_force": [0.0, 100.0], "cutting_force": [0.1, 0.05]},
                       friction={"law": "none"}, time={"t_end": 2.0}), motion)
    ic = sim.lcm.interfaces[0]
    assert len(ic.blocks) >= 2 and ic.engaged and not ic.punctured
    # a mesh vertex where the axis crosses the interface, as N_C on the surface
    assert len(ic.edge) == 1 and np.allclose(sim.band.X[ic.edge[0]], [0.02, 0.02, 0.034], rtol=0, atol=1e-12)
    f = R["needle_force"]
    assert f[-1] > 0.05
    hold = R["t"] > 1.7  # the last 3 relaxation times
    assert (np.abs(f[hold] - R["bottom_force_z"][hold]) <= 1e-6 * f[-1]).all()
    g = ic.axial(sim.lcm.refresh_state().u) - sim.needle.depth(sim.dyn.t)
    assert (ic.lam >= 0).all() and ic.lam.sum() == pytest.approx(f[-1], rel=1e-12)
    assert (g >= -1e-12).all() and np.abs(ic.lam * g).max() < 1e-12 * f[-1]
    # the tip's region stays in the upper layer; nothing is cut while the tip indents
    assert tip_cell_depth_3d(sim) <= 0.006 + 1e-9
    held = R["contact_force"] > 0
    assert held.sum() > 50 and (R["cutting_force"][held] == 0).all()
    assert set(R["cutting_force"][~held]) <= {0.0, 0.1}


@pytest.mark.slow
def test_3d_interface_puncture_at_the_first_step_reaching_its_force():
    # a tilted needle: in at 11 mm/s to 5.5 mm, then at 3 mm/s through the interface (6 mm deep)
    motion = TableMotion([0.0, 0.5, 1.5, 2.0], [0.0, 0.0055, 0.0085, 0.0095], offset=-0.5e-3)
    sim, R = run3d(box(layers={"depths": [0.006], "puncture_force": [0.0, 0.06], "cutting_force": [0.02, 0.01]},
                       needle={"tilt_deg": 15.0, "azimuth_deg": 30.0},
                       friction={"law": "none"}, time={"t_end": 2.0}), motion)
    ic = sim.lcm.interfaces[0]
    p = sim.needle.origin + 0.006 / -sim.needle.n[2] * sim.needle.n
    assert len(ic.edge) == 1 and np.linalg.norm(sim.band.X[ic.edge[0]] - p) < 1e-12 and len(ic.blocks) >= 3
    fc, cut, nf = R["contact_force"], R["cutting_force"], R["needle_force"]
    assert (fc >= 0.06).any() and ic.puncture_step is not None
    k = int(np.flatnonzero(fc >= 0.06)[0])
    first = int(np.flatnonzero(fc > 0)[0])
    assert ic.punctured and (fc[:k] < 0.06).all() and k - first >= 10 and fc[first] < 0.6 * 0.06
    assert (fc[k + 1:] == 0).all() and nf[k + 1] < 0.5 * nf[k]  # released, and the drop
    np.testing.assert_allclose(nf, fc + cut + R["friction_total"], rtol=0, atol=1e-12)
    # cutting: the upper layer's until the tip touches, none while it indents, then the
    # lower layer's once the tip is below the interface
    assert set(cut[:first]) == {0.0, 0.02} and (cut[first:k + 1] == 0).all()
    z = R["tip_depth"] * -sim.needle.n[2]
    assert (cut[k + 1:][z[k + 1:] > 0.006 + 1e-9] == 0.01).all() and (z[k + 1:] > 0.0061).sum() > 50

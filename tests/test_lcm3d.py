"""The Local Constraint Method in 3D, in full runs: geometry in stiff tissue, friction signs,
relaxation after withdrawal, the per-step momentum balance, the shaft constraint in both
normal directions, and the lateral symmetry of a vertical needle through a symmetric box.

The scenes are small boxes (40 mm cube, 10 mm cells, 3 mm along the path) so that each run
takes a second or two; the same code runs paper3d.toml."""
import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

import needle_dolfinx as nd
from needle_dolfinx import compat
from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import COLUMNS, COLUMNS_3D, Simulation

from conftest import merged, run_rows


def small_scene(**sections):
    """A quick 3D scene: 40 mm cube, fast insertion (15 mm), coarse mesh refined along the
    path; the tip starts and ends 2 mm above the surface."""
    base = {
        "mesh": {"dim": 3, "width": 0.04, "depth": 0.04, "height": 0.04, "x_contact": 0.02,
                 "y_contact": 0.02, "h": 0.01, "h_path": 0.003},
        "needle": {"depth0": -2e-3},
        "motion": {"speed": 0.05, "t_insert": 0.3, "t_hold": 0.1, "t_retract": 0.3, "t_rest": 0.3},
        "time": {"dt": 5e-3, "t_end": 1.0, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    }
    return from_dict(merged(base, sections))


AXES = {"vertical": (0.0, 0.0), "oblique": (30.0, 30.0)}


def test_columns_have_the_z_force():
    sim = Simulation.from_scene(small_scene(time={"t_end": 0.01}))
    assert sim.dim == 3 and sim.columns == COLUMNS_3D
    assert list(sim.observables(False)) == list(COLUMNS_3D)
    assert COLUMNS_3D.index("bottom_force_z") == COLUMNS.index("bottom_force_y") + 1


@pytest.mark.parametrize("axis", AXES)
def test_contact_length_equals_travel_in_stiff_tissue(axis):
    tilt, azimuth = AXES[axis]
    sc = small_scene(tissue={"E": 20e12, "c": 2e3}, needle={"tilt_deg": tilt, "azimuth_deg": azimuth},
                     motion={"speed": 0.04, "t_insert": 0.5, "t_hold": 0.0, "t_retract": 0.0,
                             "t_rest": 0.0}, time={"t_end": 0.5})
    sim = Simulation.from_scene(sc)
    depths, lengths, l_c, regions = [], [], [], []

    def check(sim, solved):
        if len(sim.chain):
            depths.append(sim.needle.depth(sim.dyn.t))
            lengths.append(sim.chain.contact_lengths(sim.current_coordinates(),
                                                     sim.needle.tip(sim.dyn.t)).sum())
            row = sim.observables(solved)
            l_c.append(row["contact_length"])
            regions.append(row["regions_length"])

    run_rows(sim, check)
    depths = np.array(depths)
    inside = depths > 1e-6  # the step that starts the chain has the tip at N_C (travel 0)
    assert len(sim.chain) >= 5 and inside.sum() > 50  # the needle crossed several tetrahedra
    for got in (lengths, l_c, regions):  # the chain's, the column's, the friction's lengths
        rel = np.abs(np.array(got)[inside] - depths[inside]) / depths[inside]
        assert rel.max() < 1e-6, rel.max()


@pytest.mark.parametrize("law, implicit", [("sign", True), ("tanh", False)])
def test_friction_signs(law, implicit):
    sc = small_scene(friction={"law": law, "v_s": 0.05, "implicit": implicit},
                     needle={"tilt_deg": 30.0, "azimuth_deg": 30.0})
    rows = run_rows(Simulation.from_scene(sc))
    t = np.array([r["t"] for r in rows])
    f = np.array([r["friction_total"] for r in rows])
    fz = np.array([r["bottom_force_z"] for r in rows])
    insert = (t > 0.05) & (t < 0.3)
    retract = (t > 0.45) & (t < 0.65)
    assert np.all(f[insert] > 0), "friction must drag the tissue inwards while inserting"
    assert np.all(f[retract] < 0), "friction must flip sign on retraction"
    # the support holds the tissue against the friction: up (z) while inserting
    assert np.all(fz[(t > 0.1) & (t < 0.3)] > 0)
    after = t > 0.75
    assert np.all(np.array([r["n_regions"] for r in rows])[after] == 0)
    assert np.all(f[after] == 0.0), "no friction after withdrawal"


def test_returns_to_rest():
    # Kelvin-Voigt with ν_vis = ν relaxes as exp(-t E/c), c/E = 1 s: 8 relaxation times.
    sc = small_scene(motion={"t_rest": 8.0}, time={"t_end": 8.7, "dt": 2e-2},
                     solver={"rest_tol": 1e-6})
    sim = Simulation.from_scene(sc)
    run_rows(sim)
    um, vm = sim.dyn.max_norms()
    assert um < 1e-6 and vm < 1e-6, (um, vm)
    assert sim.skipped > 0  # once at rest, no solve is done


@pytest.mark.slow
@pytest.mark.parametrize("implicit", [True, False])
@pytest.mark.parametrize("law", ["sign", "tanh", "karnopp"])
def test_momentum_balance_every_step(law, implicit):
    """Σ_direction (M a_α) = bottom reaction at the α level + friction + constraint forces,
    every step, in each of the three directions; and the reported bottom reaction is the
    support force at t_{n+1}. Both reactions are evaluated here from matrices assembled by
    the test (the fixed rows of M a + C v + K u - f), not taken from the dynamics."""
    sc = small_scene(friction={"law": law, "implicit": implicit},
                     needle={"tilt_deg": 30.0, "azimuth_deg": 30.0},
                     time={"t_end": 0.6})
    sim = Simulation.from_scene(sc)
    msh = sim.V.mesh
    p, w = ufl.TrialFunction(sim.V), ufl.TestFunction(sim.V)
    dx = ufl.dx(domain=msh)
    M, C, K = (compat.assemble_matrix(fem.form(form(p, w, dx)))
               for form in (sim.tissue.mass, sim.tissue.damping, sim.tissue.stiffness))
    n = sim.dyn.n_owned
    blocks = sim.dyn.fixed_blocks
    fixed = [3 * blocks + d for d in range(3)]  # the bottom's dofs, by direction

    def rows(A, x):
        y = A.createVecLeft()
        xv = A.createVecRight()
        xv.array[:] = x[:n]
        A.mult(xv, y)
        return y.array.copy()

    mass_d = []
    for d in range(3):
        e = np.zeros(n)
        e[d::3] = 1.0
        mass_d.append(rows(M, e))  # M 1_d (M symmetric): the inertia summed per direction is (M 1_d)·a
    am, af = sim.scheme.alpha_m, sim.scheme.alpha_f
    worst, worst_r, solved = [], [], 0
    for _ in range(sim.n_steps):
        u0, v0, a0 = (x.x.array.copy() for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        if not sim.step():
            continue
        solved += 1
        u1, v1, a1 = (x.x.array.copy() for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        mid = lambda new, old, al: (1 - al) * new + al * old  # noqa: E731
        r_alpha = rows(M, mid(a1, a0, am)) + rows(C, mid(v1, v0, af)) + rows(K, mid(u1, u0, af)) - sim.dyn.f[:n]
        r_new = rows(M, a1) + rows(C, v1) + rows(K, u1)
        a_alpha = mid(a1, a0, am)[:n]
        for d in range(3):
            # C and K annihilate rigid translations: summing every row of the α-level
            # equation leaves Σ (M a_α)_d = Σ F_d + Σ F_con,d + R_α,d (R: support on tissue).
            inertia = mass_d[d] @ a_alpha
            friction = sim.dyn.f[d:n:3].sum()
            constraint = sim.dyn.f_con[d::3].sum()
            reaction = r_alpha[fixed[d]].sum()
            scale = max(np.abs(mass_d[d] * a_alpha).sum(), np.abs(sim.dyn.f).sum(),
                        np.abs(sim.dyn.f_con).sum(), abs(reaction))
            worst.append(abs(inertia - (friction + constraint + reaction)) / scale)
            r1 = r_new[fixed[d]].sum()
            worst_r.append(abs(sim.dyn.reaction[d] - r1) / max(np.abs(r_new[fixed[d]]).sum(), 1e-300))
    assert solved > 50
    assert max(worst) < 1e-8, max(worst)
    assert max(worst_r) < 1e-8, max(worst_r)


def distance_of_shaft_points_from_line(shaft_constraint: bool) -> tuple[float, int]:
    """Run the oblique scene; the largest distance of a frozen crossing point from the
    needle line (from the current nodes and the frozen weights) and how many were seen."""
    sim = Simulation.from_scene(small_scene(needle={"tilt_deg": 30.0, "azimuth_deg": 30.0},
                                            lcm={"shaft_constraint": shaft_constraint}))
    worst, seen = 0.0, 0
    o, n = sim.needle.origin, sim.needle.n
    for _ in range(sim.n_steps):
        sim.step()
        x = sim.current_coordinates()
        for p in sim.chain.entry_points:
            c = sum(w * x[b] for b, w in zip(p.blocks, p.weights)) - o
            worst = max(worst, float(np.linalg.norm(c - (c @ n) * n)))  # both normal directions
            seen += 1
    return worst, seen


def test_shaft_constraint_residual_oblique():
    worst, seen = distance_of_shaft_points_from_line(True)
    assert seen > 50
    assert worst <= 1e-9, worst


def test_without_constraint_points_drift_off_the_line():
    """The constraint test above can fail: without it the points leave the line."""
    worst, _ = distance_of_shaft_points_from_line(False)
    assert worst > 1e-7


# -- symmetry ----------------------------------------------------------------------------
def mirrored_box(W: float, H: float, n: int, nz: int):
    """A box [0, W]^2 x [0, H] of tetrahedra symmetric under x -> W - x and y -> W - y:
    DOLFINx's box on one quadrant, reflected into the other three (shared nodes merged)."""
    q = mesh.create_box(MPI.COMM_SELF, [np.array([0.5 * W, 0.5 * W, 0.0]), np.array([W, W, H])],
                        [n, n, nz], mesh.CellType.tetrahedron)
    xq = q.geometry.x.copy()
    cq = q.geometry.dofmap.array.reshape(-1, 4)
    xs, cs = [], []
    for sx in (1.0, -1.0):
        for sy in (1.0, -1.0):
            x = xq.copy()
            x[:, 0] = 0.5 * W + sx * (x[:, 0] - 0.5 * W)
            x[:, 1] = 0.5 * W + sy * (x[:, 1] - 0.5 * W)
            cs.append(cq + sum(len(a) for a in xs))
            xs.append(x)
    x, cells = np.concatenate(xs), np.concatenate(cs)
    key = np.round(x / (1e-9 * W)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    domain = ufl.Mesh(ufl.VectorElement("Lagrange", ufl.tetrahedron, 1))
    return mesh.create_mesh(MPI.COMM_WORLD, inv.ravel()[cells].astype(np.int64), x[first], domain)


@pytest.mark.slow
def test_lateral_bottom_forces_vanish_for_a_vertical_needle_through_the_centre():
    W = H = 0.04
    msh = mirrored_box(W, H, 4, 16)
    V = compat.vector_space(msh)
    bottom = mesh.locate_entities_boundary(msh, 2, lambda x: np.isclose(x[2], 0.0))
    tissue = nd.KelvinVoigt(E=20e3, nu=0.35, c=20e3, nu_vis=0.35, rho=1000.0)
    dyn = nd.TissueDynamics(V, tissue, bottom, nd.GeneralizedAlpha(0.9, 5e-3))
    o = np.array([0.5 * W, 0.5 * W, H])
    needle = nd.Needle(o, angle_deg=0.0, motion=nd.PhasedMotion(
        [nd.MotionPhase(0.05, 0.3), nd.MotionPhase(0.0, 0.1), nd.MotionPhase(-0.05, 0.3)], -2e-3))
    band = nd.needle_band(V, needle, 0.005, H)
    chain = nd.RegionChain(band.topo, needle.origin, needle.n, band.nearest_block(o))
    assert np.linalg.norm(band.X[chain.nc_block] - o) < 1e-12  # N_C is the centre vertex
    lcm = nd.LocalConstraintMethod(dyn, band, chain, needle)
    lcm.add_friction(nd.SignLaw(K=50.0), implicit=True)
    lcm.add_shaft_constraint()
    lcm.finalize()
    rows = run_rows(nd.Simulation(dyn, needle, lcm, t_end=0.7))
    fx, fy, fz = (np.array([r[f"bottom_force_{c}"] for r in rows]) for c in "xyz")
    assert max(r["n_regions"] for r in rows) >= 4
    assert np.abs(fz).max() > 0.1  # 15 mm of friction at 50 N/m is 0.75 N
    lateral = max(np.abs(fx).max(), np.abs(fy).max())
    assert lateral < 1e-6 * np.abs(fz).max(), lateral / np.abs(fz).max()


# -- scenes and the bench part -------------------------------------------------------------
@pytest.mark.parametrize("sets, key", [
    ({"needle": {"tilt_deg": 60.0}, "motion": {"t_insert": 5.0, "t_retract": 5.0}},
     "needle.tilt_deg"),  # the path leaves the box
    ({"needle": {"tilt_deg": 90.0}}, "needle.tilt_deg"),
    ({"mesh": {"y_contact": 0.09}}, "mesh.y_contact"),
    ({"lcm": {"probe": [0.04, 0.07]}}, "lcm.probe"),  # 3D needs [x, y, z]
    ({"lcm": {"probe": [0.04, 0.04, 0.09]}}, "lcm.probe"),
])
def test_bad_3d_scene_is_one_line_naming_the_key(sets, key):
    data = merged({"mesh": {"dim": 3}}, sets)
    with pytest.raises(nd.SceneError) as err:
        from_dict(data)
    msg = str(err.value)
    assert key in msg and "\n" not in msg, msg


def test_shipped_3d_scenes():
    for name, tilt, azimuth in (("paper3d.toml", 0.0, 0.0), ("oblique3d.toml", 30.0, 30.0)):
        sc = nd.load_scene(name)
        assert sc["mesh"]["dim"] == 3
        assert (sc["needle"]["tilt_deg"], sc["needle"]["azimuth_deg"]) == (tilt, azimuth)
    n = nd.Needle(np.zeros(3), angle_deg=30.0, azimuth_deg=30.0).n
    c = np.cos(np.radians(30.0))
    assert np.allclose(n, [0.5 * c, 0.25, -c], atol=1e-15)  # (sin θ cos φ, sin θ sin φ, -cos θ)


def test_bench_3d_case_names():
    """The keys that scripts read from bench.json["3d"] (a tiny run)."""
    from benchmarks.bench3d import case
    res = case(["mesh.width=0.04", "mesh.depth=0.04", "mesh.height=0.04", "mesh.x_contact=0.02",
                "mesh.y_contact=0.02", "mesh.h=0.012", "mesh.h_path=0.004", "motion.speed=0.05",
                "motion.t_insert=0.3", "motion.t_retract=0.3", "time.dt=0.005"], t_end=0.2)
    for key in ("steps_per_second", "tetrahedra", "dofs", "ratio_step_to_bare_solve", "factorizations"):
        assert key in res, key
    assert res["factorizations"] == 1 and res["tetrahedra"] > 100 and res["steps"] == 40
    assert res["ratio_step_to_bare_solve"] > 0.0 and res["steps_per_second"] > 0.0

"""Every tissue model and every motion through the 3D builder (``mesh.dim = 3``).

Each check runs the scene's objects as ``Simulation.from_scene`` (or the builder's own
pieces, :mod:`needle_dolfinx.simulation.builder`) makes them on a coarse box, against a reference
written out here:

- layers: the interface where the scene puts it (the cells' tags against their vertices'
  heights, the DG0 moduli by hand), a two-layer column under a top pressure against the
  series springs of the two layers (exact with ν = 0), and the shaft friction of a needle
  in stiff tissue as K_i times the length in each layer;
- Zener: creep under a step stress and relaxation under a step strain of a box column
  against the standard linear solid's curves (ν = 0: uniaxial, whatever the sides do);
- neo-Hookean: at small strain the Kelvin-Voigt run to O(strain) (the gap shrinking with
  the strain), and the momentum balance of every Newton step from a residual assembled
  here with the neo-Hookean stress written out again;
- P2: a needle run on quadratic tetrahedra, its crossing points on the needle line;
- TableMotion: a table of the phases' corners gives the phases' columns; a table that goes
  deeper refines its own path; a motion that leaves the box is refused.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.simulation import builder
from needle_dolfinx.dynamics import NonlinearDynamics, TissueDynamics, prescribe
from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.geometry.tissue_box import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.layered import LayeredKelvinVoigt
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.zener import Zener
from needle_dolfinx.scene import SceneError, from_dict
from needle_dolfinx.simulation import Simulation

L = 0.04  # box edge, m


def small_scene(**sections):
    """A quick 3D scene: 40 mm cube, 10 mm cells, 3 mm along the path, fast insertion
    (15 mm); the tip starts 2 mm above the surface."""
    base = {
        "mesh": {"dim": 3, "width": L, "depth": L, "height": L, "x_contact": L / 2,
                 "y_contact": L / 2, "h": 0.01, "h_path": 0.003},
        "needle": {"depth0": -2e-3},
        "motion": {"speed": 0.05, "t_insert": 0.3, "t_hold": 0.1, "t_retract": 0.3, "t_rest": 0.3},
        "time": {"dt": 5e-3, "t_end": 1.0, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    }
    for sec, vals in sections.items():
        base.setdefault(sec, {}).update(vals)
    return from_dict(base)


def builder_parts(scene):
    """The 3D mesh, space and tissue exactly as the builder makes them for ``scene``."""
    tm = builder.build_mesh(scene, builder.box_geometry(scene), MPI.COMM_WORLD)
    V = compat.vector_space(tm.mesh, scene["mesh"]["degree"])
    return tm, V, builder.build_tissue(scene, tm)


def top_pressure(V, facet_tags, p: float) -> np.ndarray:
    """Nodal forces (N) of a uniform downward pressure p (Pa) on the top face, assembled
    here from ∫_top t·w ds, t = (0, 0, -p)."""
    msh = V.mesh
    w = ufl.TestFunction(V)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    t = fem.Constant(msh, np.array([0.0, 0.0, -p], dtype=compat.ScalarType))
    vec = compat.assemble_vector(fem.form(ufl.inner(t, w) * ds(TAGS["top"])))
    out = np.zeros((V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts) * 3)
    out[:vec.array.size] = vec.array
    vec.destroy()
    return out


def run_rows(sim, each=None):
    rows = []
    for _ in range(sim.n_steps):
        solved = sim.step()
        if each is not None:
            each(sim, solved)
        rows.append(sim.observables(solved))
    return {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


# -- layers --------------------------------------------------------------------------------
D1 = 0.012             # interface depth below the top, m
E_LAY = (40e3, 10e3)   # top and bottom layer moduli, Pa
K_LAY = (80.0, 30.0)   # friction per unit length in each layer, N/m (eq. 18)


def layered_scene(**sections):
    lay = {"depths": [D1], "E": list(E_LAY), "c": list(E_LAY), "K": list(K_LAY)}
    lay.update(sections.pop("layers", {}))
    return small_scene(layers=lay, **sections)


def test_layer_interface_where_the_scene_puts_it():
    scene = layered_scene(tissue={"nu": 0.0})
    tm, V, tissue = builder_parts(scene)
    assert isinstance(tissue, LayeredKelvinVoigt)
    msh = tm.mesh
    x = msh.geometry.x
    cells = compat.geometry_dofmap(msh)
    z_if = L - D1
    tol = 1e-9 * L
    layer_cells = [tm.cell_tags.find(tag) for tag in tm.layer_tags]
    assert len(layer_cells) == 2 and all(c.size > 0 for c in layer_cells)
    n_cells = msh.topology.index_map(3).size_local + msh.topology.index_map(3).num_ghosts
    assert sum(c.size for c in layer_cells) == n_cells  # every cell in one layer
    z = x[cells, 2]
    assert np.all(z[layer_cells[0]] >= z_if - tol)   # the top layer above the interface
    assert np.all(z[layer_cells[1]] <= z_if + tol)   # the bottom one below it
    # the mesh conforms: vertices on the interface plane, faces of both layers on it
    assert np.sum(np.abs(x[:, 2] - z_if) < tol) >= 9
    # the modulus field is the layer's value on each layer's cells
    E = tissue.E
    dofs = compat.dofmap_array(E.function_space)[:, 0]
    for c, value in zip(layer_cells, E_LAY):
        np.testing.assert_array_equal(E.x.array[dofs[c]], value)


def test_two_layer_column_is_two_springs_in_series():
    """A top pressure p on the two-layer box fixed at its bottom, ν = 0: σ_zz = -p in both
    layers, so u_z(z) = -p (z / E_1) below the interface and -p (z_i / E_1 + (z - z_i) / E_0)
    above it, u_x = u_y = 0, at every node (P1 is exact for the piecewise-linear field)."""
    scene = layered_scene(tissue={"nu": 0.0, "nu_vis": 0.0})
    sim = Simulation.from_scene(scene)
    dyn = sim.dyn
    assert isinstance(dyn, TissueDynamics)
    p = 500.0
    F = top_pressure(sim.V, sim.tissue_mesh.facet_tags, p)
    dyn.loads.append(lambda t, f: f.__iadd__(F))
    dyn.equilibrate()
    z = sim.V.tabulate_dof_coordinates()[:, 2]
    z_if = L - D1
    expected = -p * (np.minimum(z, z_if) / E_LAY[1] + np.maximum(z - z_if, 0.0) / E_LAY[0])
    u = dyn.u.x.array.reshape(-1, 3)
    scale = np.abs(expected).max()
    err_z = np.abs(u[:, 2] - expected).max() / scale
    err_xy = np.abs(u[:, :2]).max() / scale
    assert err_z < 1e-10 and err_xy < 1e-10, (err_z, err_xy)
    # the layers matter: one modulus everywhere would be off by far more
    assert np.abs(-p * z / E_LAY[1] - expected).max() > 0.1 * scale
    # and the support holds the load: the z reaction is the pressure on the top face
    assert abs(dyn.reaction[2] - p * L * L) < 1e-9 * p * L * L, dyn.reaction


def test_layered_friction_is_per_layer_in_stiff_tissue():
    """In very stiff tissue the tissue does not move, every region slides at the needle's
    speed and the sign law gives K_i per unit length in layer i: the shaft friction is
    K_0 min(d, d_1) + K_1 max(d - d_1, 0) at tip depth d."""
    scene = layered_scene(tissue={"E": 20e12, "c": 2e3},
                          layers={"E": [20e12, 10e12], "c": [2e3, 1e3]},
                          friction={"law": "sign", "implicit": False},
                          motion={"speed": 0.05, "t_insert": 0.5, "t_hold": 0.0, "t_retract": 0.0,
                                  "t_rest": 0.0}, time={"t_end": 0.5})
    rows = run_rows(Simulation.from_scene(scene))
    d = rows["tip_depth"]
    inside = d > 1e-4
    expected = K_LAY[0] * np.minimum(d, D1) + K_LAY[1] * np.maximum(d - D1, 0.0)
    assert d.max() > D1 + 0.005  # the tip went well into the second layer
    rel = np.abs(rows["friction_total"][inside] - expected[inside]) / expected[inside]
    assert rel.max() < 1e-6, rel.max()


def test_shipped_layered3d_scene():
    """layered3d.toml (coarsened): three layers where the scene puts them, the layered
    forms and friction, and a needle that crosses the skin into the fat."""
    import needle_dolfinx as nd
    from needle_dolfinx.physics.layered import LayeredFrictionLaw
    scene = nd.load_scene("layered3d.toml", ["mesh.h=0.016", "mesh.h_path=0.004", "time.dt=0.02",
                                             "time.t_end=0.6", "output.interval=0"])
    assert scene["mesh"]["dim"] == 3 and scene["needle"]["tilt_deg"] == 20.0
    sim = Simulation.from_scene(scene)
    tm = sim.tissue_mesh
    assert len(tm.layer_tags) == 3 and isinstance(sim.tissue, LayeredKelvinVoigt)
    assert isinstance(sim.friction.law, LayeredFrictionLaw)
    z = tm.mesh.geometry.x[compat.geometry_dofmap(tm.mesh), 2]
    H = scene["mesh"]["height"]
    bounds = [H, H - 0.002, H - 0.012, 0.0]
    for i, tag in enumerate(tm.layer_tags):
        c = tm.cell_tags.find(tag)
        assert c.size > 0
        assert np.all(z[c] <= bounds[i] + 1e-9) and np.all(z[c] >= bounds[i + 1] - 1e-9)
    rows = run_rows(sim)
    assert rows["tip_depth"].max() > 0.002 and rows["friction_total"][-1] > 0
    assert set(sim.friction.law.region_layers()) == {0, 1}  # skin and fat


# -- Zener ---------------------------------------------------------------------------------
E_INF, E_1, TAU = 10e3, 30e3, 0.2


def zener_scene():
    return small_scene(tissue={"model": "zener", "E": E_INF, "E1": E_1, "tau": TAU, "nu": 0.0,
                               "rho": 1e-3}, mesh={"h_path": 0.0})


@pytest.mark.slow
def test_zener_box_creeps_as_the_standard_linear_solid():
    """A step pressure σ_0 on the top of the box column, ν = 0 (uniaxial): the strain creeps
    as σ_0/E_∞ [1 - (E_1/E_0) e^{-t/τ_c}], τ_c = τ E_0/E_∞, E_0 = E_∞ + E_1 (nearly
    massless tissue: ρ = 1e-3 kg/m^3, so the response is quasi-static)."""
    scene = zener_scene()
    tm, V, tissue = builder_parts(scene)
    assert isinstance(tissue, Zener)
    E0 = E_INF + E_1
    tau_c = TAU * E0 / E_INF
    scheme = GeneralizedAlpha(0.0, tau_c / 100)
    dyn = builder.build_dynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), scheme)
    assert isinstance(dyn, NonlinearDynamics)
    sigma0 = 200.0
    F = top_pressure(V, tm.facet_tags, sigma0)
    dyn.loads.append(lambda t, f: f.__iadd__(F))
    z = V.tabulate_dof_coordinates()[:, 2]
    u0 = np.zeros((len(z), 3))
    u0[:, 2] = -sigma0 / E0 * z  # the instantaneous response, ε_v = 0
    dyn.set_state(u=u0.ravel())
    top = np.isclose(z, L)

    def strain(t):
        return sigma0 / E_INF * (1 - E_1 / E0 * np.exp(-t / tau_c))

    rel = []
    for _ in range(300):  # 3 τ_c
        dyn.step()
        eps = -dyn.u.x.array.reshape(-1, 3)[top, 2].mean() / L
        rel.append(abs(eps - strain(dyn.t)) / strain(dyn.t))
    assert max(rel) < 1e-3, max(rel)
    assert strain(dyn.t) > 2.5 * strain(0.0)  # it crept (Kelvin-Voigt's start would be 0)
    assert dyn.factorizations == 1


def test_zener_box_relaxes_as_the_standard_linear_solid():
    """The top held at δ = ε_0 H from t = 0, ν = 0: the top force relaxes as
    E_∞ ε_0 (1 + (E_1/E_∞) e^{-t/τ}) L², compared at the α level of the balance."""
    scene = zener_scene()
    tm, V, tissue = builder_parts(scene)
    eps0 = 1e-3
    scheme = GeneralizedAlpha(0.0, TAU / 20)
    top_facets = tm.facet_tags.find(TAGS["top"])
    bcs = [prescribe(V, 2, facets=top_facets, value=-eps0 * L)]
    dyn = NonlinearDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), scheme, prescribed=bcs)
    z = V.tabulate_dof_coordinates()[:, 2]
    u0 = np.zeros((len(z), 3))
    u0[:, 2] = -eps0 * z
    dyn.set_state(u=u0.ravel())

    def force(t):
        return E_INF * eps0 * (1 + E_1 / E_INF * np.exp(-t / TAU)) * L * L

    af = scheme.alpha_f
    rel = []
    for _ in range(100):  # 5 τ
        t0 = dyn.t
        dyn.step()
        expected = (1 - af) * force(dyn.t) + af * force(t0)
        rel.append(abs(-dyn.reaction_on(bcs[0].dofs) - expected) / expected)
    assert max(rel) < 1e-3, max(rel)
    assert -dyn.reaction_on(bcs[0].dofs) < 1.03 * force(np.inf) < 0.3 * force(0.0)  # it relaxed


def test_zener_on_p2_is_refused_before_any_work():
    """ε_v lives per cell (DG0): exact for P1 only, so P2 is refused in one line."""
    with pytest.raises(SceneError, match="mesh.degree") as err:
        small_scene(tissue={"model": "zener"}, mesh={"degree": 2})
    assert "\n" not in str(err.value)


def test_zener_needle_run_3d():
    """The LCM in Zener tissue: one factorization, friction on insertion, nothing after."""
    scene = small_scene(tissue={"model": "zener", "E": E_INF, "E1": E_1, "tau": TAU})
    sim = Simulation.from_scene(scene)
    rows = run_rows(sim)
    t, f = rows["t"], rows["friction_total"]
    assert np.all(f[(t > 0.05) & (t < 0.3)] > 0) and np.all(f[(t > 0.45) & (t < 0.65)] < 0)
    assert np.all(f[t > 0.75] == 0.0)
    assert sim.dyn.factorizations == 1


# -- neo-Hookean ---------------------------------------------------------------------------
def nh_first_piola(u, v, E, nu, c, nu_vis):
    """P + P_v of the compressible neo-Hookean solid with spatial Kelvin-Voigt viscosity,
    written out: P = μ (F - F⁻ᵀ) + λ ln J F⁻ᵀ, P_v = J σ_v F⁻ᵀ, σ_v = λ_v tr d I + 2 μ_v d,
    d = sym(∇v F⁻¹)."""
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    lv, mv = c * nu_vis / ((1 + nu_vis) * (1 - 2 * nu_vis)), c / (2 * (1 + nu_vis))
    F = ufl.Identity(3) + ufl.grad(u)
    Fit = ufl.inv(F).T
    J = ufl.det(F)
    d = ufl.sym(ufl.grad(v) * ufl.inv(F))
    sig_v = lv * ufl.tr(d) * ufl.Identity(3) + 2 * mv * d
    return mu * (F - Fit) + lam * ufl.ln(J) * Fit + J * sig_v * Fit


def stiff_scene(model: str, E: float):
    return small_scene(tissue={"model": model, "E": E, "c": E},
                       motion={"t_hold": 0.0, "t_retract": 0.0, "t_rest": 0.0}, time={"t_end": 0.3})


def final_displacement(model: str, E: float) -> np.ndarray:
    sim = Simulation.from_scene(stiff_scene(model, E))
    run_rows(sim)
    return sim.dyn.u.x.array.copy(), sim


@pytest.mark.slow
def test_neo_hookean_at_small_strain_is_kelvin_voigt_3d():
    """The same insertion in neo-Hookean and in Kelvin-Voigt tissue of the same (E, ν, c,
    ν_vis): the displacement fields differ by O(strain), so ten times stiffer tissue (ten
    times less strain, the same friction) brings them about ten times closer."""
    gaps, strains = [], []
    for E in (2e6, 2e7):
        u_kv, sim = final_displacement("kelvin-voigt", E)
        u_nh, sim_nh = final_displacement("neo-hookean", E)
        assert isinstance(sim_nh.dyn, NonlinearDynamics) and isinstance(sim_nh.tissue, NeoHookean)
        assert isinstance(sim.dyn, TissueDynamics)
        gaps.append(np.abs(u_nh - u_kv).max() / np.abs(u_kv).max())
        g = fem.Function(sim.V)
        g.x.array[:] = u_kv
        Q = fem.TensorFunctionSpace(sim.V.mesh, ("DG", 0))
        grad = fem.Function(Q)
        grad.interpolate(fem.Expression(ufl.grad(g), Q.element.interpolation_points()))
        strains.append(np.abs(grad.x.array).max())
    print(f"neo-Hookean vs Kelvin-Voigt: gaps {gaps}, max |grad u| {strains}")
    assert gaps[0] < 5 * strains[0], (gaps, strains)
    assert gaps[1] < 0.2 * gaps[0], gaps


@pytest.mark.slow
def test_neo_hookean_momentum_balance_every_step_3d():
    """Σ_direction (M a_α) = friction + constraint forces + bottom reaction at the α level,
    every step, in each direction; the free rows of the residual equal the constraint
    forces; and the reported bottom reaction is the support force at t_{n+1}. The residual
    is assembled here from the neo-Hookean stress written out again (nh_first_piola)."""
    # the balance of each converged step, checked far below its bar (1e-8 of the step's forces)
    sc = small_scene(tissue={"model": "neo-hookean"}, needle={"tilt_deg": 30.0, "azimuth_deg": 30.0},
                     time={"t_end": 0.5}, solver={"newton_rtol": 1e-10})
    sim = Simulation.from_scene(sc)
    tp = sc["tissue"]
    msh, V = sim.V.mesh, sim.V
    w = ufl.TestFunction(V)
    ua, va = fem.Function(V), fem.Function(V)
    dx = ufl.dx(domain=msh)
    f_int = fem.form(ufl.inner(nh_first_piola(ua, va, tp["E"], tp["nu"], tp["c"], tp["nu_vis"]),
                               ufl.grad(w)) * dx)
    p = ufl.TrialFunction(V)
    M = compat.assemble_matrix(fem.form(tp["rho"] * ufl.inner(p, w) * dx))
    n = sim.dyn.n_owned
    fixed = [3 * sim.dyn.fixed_blocks + d for d in range(3)]
    free = np.ones(n, dtype=bool)
    for d in range(3):
        free[fixed[d]] = False

    def internal(u, v):
        ua.x.array[:], va.x.array[:] = u, v
        vec = compat.assemble_vector(f_int)
        out = vec.array[:n].copy()
        vec.destroy()
        return out

    def mass(a):
        x, y = M.createVecRight(), M.createVecLeft()
        x.array[:] = a[:n]
        M.mult(x, y)
        return y.array.copy()

    am, af = sim.scheme.alpha_m, sim.scheme.alpha_f
    worst, worst_free, worst_r, solved = [], [], [], 0
    mid = lambda new, old, al: (1 - al) * new + al * old  # noqa: E731
    for _ in range(sim.n_steps):
        u0, v0, a0 = (x.x.array.copy() for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        if not sim.step():
            continue
        solved += 1
        u1, v1, a1 = (x.x.array.copy() for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        ma = mass(mid(a1, a0, am))
        f = sim.dyn.f[:n]
        r_alpha = ma + internal(mid(u1, u0, af), mid(v1, v0, af)) - f
        r_new = mass(a1) + internal(u1, v1) - f
        scale = max(np.abs(ma).sum(), np.abs(f).sum(), np.abs(sim.dyn.f_con[:n]).sum(),
                    np.abs(r_alpha[~free]).sum())
        worst_free.append(np.abs(r_alpha[free] - sim.dyn.f_con[:n][free]).max() / scale)
        for d in range(3):
            inertia = ma[d::3].sum()
            reaction = r_alpha[fixed[d]].sum()
            worst.append(abs(inertia - (f[d::3].sum() + sim.dyn.f_con[d:n:3].sum() + reaction)) / scale)
            worst_r.append(abs(sim.dyn.reaction[d] - r_new[fixed[d]].sum())
                           / max(np.abs(r_new[fixed[d]]).sum(), 1e-300))
    assert solved > 50 and sim.dyn.newton_iterations > solved  # Newton iterated
    assert max(worst) < 1e-8, max(worst)
    assert max(worst_free) < 1e-8, max(worst_free)
    assert max(worst_r) < 1e-8, max(worst_r)


# -- P2 ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_p2_needle_run_keeps_the_crossings_on_the_line_3d():
    """Quadratic tetrahedra through the builder: the oblique needle run goes in and out,
    and every frozen crossing point (current nodes and frozen weights) stays on the needle
    line to 1e-9 m in both normal directions."""
    sim = Simulation.from_scene(small_scene(mesh={"degree": 2}, needle={"tilt_deg": 30.0, "azimuth_deg": 30.0}))
    assert sim.V.ufl_element().degree() == 2
    o, n = sim.needle.origin, sim.needle.n
    worst, seen, most = 0.0, 0, 0
    for _ in range(sim.n_steps):
        sim.step()
        x = sim.current_coordinates()
        most = max(most, len(sim.chain))
        for pt in sim.chain.entry_points:
            c = sum(wt * x[b] for b, wt in zip(pt.blocks, pt.weights)) - o
            worst = max(worst, float(np.linalg.norm(c - (c @ n) * n)))
            seen += 1
    assert seen > 50 and most >= 5
    assert worst <= 1e-9, worst
    assert len(sim.chain) == 0  # withdrawn


# -- TableMotion ---------------------------------------------------------------------------
#: paper3d's phases: 13 mm/s in for 2 s, hold 2 s, out for 2 s, rest 2 s (corners, s and m)
PAPER_CORNERS = ([0.0, 2.0, 4.0, 6.0, 8.0], [0.0, 0.026, 0.026, 0.0, 0.0])


def paper3d_coarse(**motion):
    """paper3d.toml's motion and tissue on a coarse box (16 mm cells, 4 mm along the path),
    up to the start of the retraction."""
    return from_dict({"mesh": {"dim": 3, "h": 0.016, "h_path": 0.004},
                      "time": {"dt": 0.02, "t_end": 4.6},
                      "motion": motion, "output": {"interval": 0.0, "figures": False}})


def write_table(path, corners):
    """The corners in µs and in the stage's position (mm, counted upwards)."""
    t, d = corners
    path.write_text("time_us,pz_mm\n" + "".join(f"{a * 1e6!r},{-b * 1e3!r}\n" for a, b in zip(t, d)))
    return path


@pytest.mark.slow
def test_table_of_the_phases_gives_the_phases_columns_3d(tmp_path):
    table = write_table(tmp_path / "stage.csv", PAPER_CORNERS)
    phased = Simulation.from_scene(paper3d_coarse())
    tabled = Simulation.from_scene(paper3d_coarse(table=str(table), table_columns="t=time_us*1e-6,depth=-pz_mm*1e-3"))
    assert isinstance(tabled.needle.motion, TableMotion)
    assert tabled.dofs == phased.dofs
    a, b = run_rows(phased), run_rows(tabled)
    assert a["n_regions"].max() >= 5 and a["friction_total"].max() > 0.5  # the needle went in
    for k in a:
        if k == "constraint_residual":  # round-off in both runs (1e-17 m)
            assert max(a[k].max(), b[k].max()) < 1e-15
            continue
        scale = max(np.abs(a[k]).max(), 1e-300)
        assert np.abs(a[k] - b[k]).max() <= 1e-10 * scale, k
    # the check can tell: a table 10 % slower gives other columns
    slow = TableMotion([0.0, 2.2, 4.0], [0.0, 0.026, 0.026], offset=-2e-3)
    c = run_rows(Simulation.from_scene(paper3d_coarse(), motion=slow))
    assert np.abs(c["tip_depth"] - a["tip_depth"]).max() > 1e-3


def cells_along(tm, geom, s0: float, s1: float, r: float) -> int:
    """Tetrahedra whose centroid lies within r of the needle axis between depths s0 and s1."""
    x = tm.mesh.geometry.x
    cent = x[compat.geometry_dofmap(tm.mesh)].mean(axis=1) - geom.contact_point
    s = cent @ geom.axis
    dist = np.linalg.norm(cent - np.outer(s, geom.axis), axis=1)
    return int(np.sum((s > s0) & (s < s1) & (dist < r)))


def test_deeper_table_refines_its_own_path(tmp_path):
    """A table reaching 50 mm (the phases reach 24 mm) has its path refined down to its
    deepest tip: 1.2 times its travel from the start (52 mm), and between 30 and 50 mm
    deep the mesh has the path's small cells (measured 20 tetrahedra near the axis against
    the phases' path's 4)."""
    table = write_table(tmp_path / "deep.csv", ([0.0, 4.0], [0.0, 0.052]))
    scene = paper3d_coarse(table=str(table), table_columns="t=time_us*1e-6,depth=-pz_mm*1e-3")
    sim = Simulation.from_scene(scene)
    geom = builder.box_geometry(scene, sim.needle.motion)
    assert abs(geom.path_depth - 1.2 * 0.052) < 1e-12
    assert sim.tissue_mesh.geometry.path_depth == geom.path_depth  # the simulation's mesh
    phases = builder.box_geometry(scene)
    deep, shallow = (cells_along(builder.build_mesh(scene, g, MPI.COMM_WORLD), g, 0.03, 0.05, 0.005)
                     for g in (geom, phases))
    assert deep >= 3 * shallow, (deep, shallow)


def test_motion_leaving_the_box_is_refused_3d():
    scene = paper3d_coarse()
    scene["needle"]["tilt_deg"] = 60.0  # through the side at x = 80 mm beyond 46 mm of travel
    with pytest.raises(ValueError, match="leaves the tissue.*box"):
        Simulation.from_scene(scene, motion=TableMotion([0.0, 4.0], [0.0, 0.05], offset=-2e-3))


def test_oblique_table_inside_the_box_is_accepted(tmp_path):
    """A tilted table that stays in the box (the tip at z = 9.5 mm, x = 66 mm) is taken;
    one a little deeper, out through the bottom, is refused on the tilted axis."""
    table = write_table(tmp_path / "ok.csv", ([0.0, 6.0], [0.0, 0.077]))
    base = {"mesh": {"dim": 3, "h": 0.008, "h_path": 0.004}, "needle": {"tilt_deg": 20.0},
            "motion": {"table": str(table), "table_columns": "t=time_us*1e-6,depth=-pz_mm*1e-3"},
            "time": {"dt": 0.02, "t_end": 6.0}}
    from_dict(base)
    write_table(tmp_path / "ok.csv", ([0.0, 6.0], [0.0, 0.082]))
    with pytest.raises(SceneError, match="tilt_deg"):
        from_dict(base)

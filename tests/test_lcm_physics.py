"""The Local Constraint Method in full runs: geometry in stiff tissue, friction signs,
relaxation after withdrawal, the per-step force balance and the shaft constraint."""
import numpy as np
import pytest
import ufl
from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.scene import from_dict
from conftest import merged, run_rows
from test_reaction_time import assembled_matrices, fixed_rows_sum
from needle_dolfinx.simulation import Simulation


def small_scene(**sections):
    """A quick scene: 40 x 40 mm block, fast insertion, coarse mesh; the tip starts and
    ends 2 mm above the surface, so that withdrawal is complete even if the tissue surface
    is lifted by the retracting needle."""
    base = {
        "needle": {"depth0": -2e-3},
        "mesh": {"width": 0.04, "height": 0.04, "x_contact": 0.02, "h": 4e-3},
        "motion": {"speed": 0.05, "t_insert": 0.3, "t_hold": 0.1, "t_retract": 0.3, "t_rest": 0.3},
        "time": {"dt": 5e-3, "t_end": 1.0, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    }
    return from_dict(merged(base, sections))


@pytest.mark.parametrize("angle", [90.0, 60.0, 45.0])
@pytest.mark.parametrize("h, h_path, degree", [(4e-3, 0.0, 1), (3e-3, 1.5e-3, 1), (4e-3, 0.0, 2)])
def test_region_lengths_sum_to_depth_in_stiff_tissue(angle, h, h_path, degree):
    sc = small_scene(tissue={"E": 20e12, "c": 2e3}, needle={"angle_deg": angle},
                     mesh={"h": h, "h_path": h_path, "degree": degree},
                     motion={"speed": 0.04, "t_insert": 0.5, "t_hold": 0.0, "t_retract": 0.0,
                             "t_rest": 0.0}, time={"t_end": 0.5})
    sim = Simulation.from_scene(sc)
    depths, lengths = [], []

    def check(sim, solved):
        if len(sim.chain):
            depths.append(sim.needle.depth(sim.dyn.t))
            lengths.append(sim.chain.contact_lengths(sim.current_coordinates(),
                                                     sim.needle.tip(sim.dyn.t)).sum())

    run_rows(sim, check)
    depths, lengths = np.array(depths), np.array(lengths)
    assert len(sim.chain) >= 5  # the needle crossed several elements
    rel = np.abs(lengths - depths) / depths
    assert rel.max() < 1e-6, rel.max()


@pytest.mark.parametrize("law, implicit", [("sign", True), ("sign", False), ("tanh", False)])
def test_friction_signs(law, implicit):
    # tanh with a wide velocity scale: smooth, no stick, so the sign is clean everywhere
    sc = small_scene(friction={"law": law, "v_s": 0.05, "implicit": implicit})
    rows = run_rows(Simulation.from_scene(sc))
    t = np.array([r["t"] for r in rows])
    f = np.array([r["friction_total"] for r in rows])
    insert = (t > 0.05) & (t < 0.3)
    retract = (t > 0.45) & (t < 0.65)
    assert np.all(f[insert] > 0), "friction must drag the tissue inwards while inserting"
    if law == "tanh" or implicit:
        assert np.all(f[retract] < 0), "friction must flip sign on retraction"
    else:
        # eq. 18 chatters where the tissue sticks to the needle (paper §V.A, Fig. 10d):
        # the sign flips on retraction on average, and for good near the end of it.
        assert f[retract].mean() < 0 and np.all(f[(t > 0.6) & (t < 0.64)] < 0)
    after = t > 0.75
    assert np.all(np.array([r["n_regions"] for r in rows])[after] == 0)
    assert np.all(f[after] == 0.0), "no friction after withdrawal"


def test_returns_to_rest():
    # Kelvin-Voigt with ν_vis = ν relaxes as exp(-t E/c), c/E = 1 s: 8 relaxation times.
    sc = small_scene(motion={"t_rest": 8.0}, time={"t_end": 8.7, "dt": 1e-2},
                     solver={"rest_tol": 1e-6})
    sim = Simulation.from_scene(sc)
    run_rows(sim)
    um, vm = sim.dyn.max_norms()
    assert um < 1e-6 and vm < 1e-6, (um, vm)
    assert sim.skipped > 0  # once at rest, no solve is done


@pytest.mark.slow
@pytest.mark.parametrize("implicit, degree", [(True, 1), (False, 1), (True, 2)])
@pytest.mark.parametrize("law", ["sign", "tanh", "karnopp"])
def test_force_balance_every_step(law, implicit, degree):
    """Σ_direction (M a_α) = bottom reaction (at the α level) + friction + constraint forces,
    every step."""
    sc = small_scene(friction={"law": law, "implicit": implicit}, needle={"angle_deg": 60.0},
                     mesh={"degree": degree})
    sim = Simulation.from_scene(sc)
    msh = sim.V.mesh
    p, w = ufl.TrialFunction(sim.V), ufl.TestFunction(sim.V)
    M = compat.assemble_matrix(fem.form(sim.tissue.mass(p, w, ufl.dx(domain=msh))))
    ones = [M.createVecRight() for _ in range(2)]
    for d, e in enumerate(ones):
        e.array[d::2] = 1.0
    mass_x = [M.createVecRight() for _ in range(2)]
    for e, me in zip(ones, mass_x):
        M.mult(e, me)  # M 1_d (M symmetric): the inertia summed per direction is (M 1_d)·a
    am, af = sim.scheme.alpha_m, sim.scheme.alpha_f
    mats = assembled_matrices(sim.dyn)
    worst = []
    for _ in range(sim.n_steps):
        u0, v0, a0 = (x.x.array.copy() for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        if not sim.step():
            continue
        u, v, a = (x.x.array for x in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        a_alpha = (1 - am) * a + am * a0
        # the support's force at the α level, where the step balances the forces (the
        # dynamics reports the one at t_{n+1}: tests/test_reaction_time.py)
        r_alpha = fixed_rows_sum(sim.dyn, mats, (1 - af) * u + af * u0, (1 - af) * v + af * v0, a_alpha,
                                 sim.dyn.f, sim.dyn.f_con)
        for d in range(2):
            # C and K annihilate rigid translations, so summing every row of the α-level
            # equation leaves Σ (M a_α)_d = Σ F_d + Σ F_con,d + R_d (R: support on tissue).
            inertia = mass_x[d].array @ a_alpha
            friction = sim.dyn.f[d::2].sum()
            constraint = sim.dyn.f_con[d::2].sum()
            reaction = r_alpha[d]
            # relative to the size of the terms summed, not of their (small) sum
            scale = max(np.abs(mass_x[d].array * a_alpha[:mass_x[d].array.size]).sum(),
                        np.abs(sim.dyn.f).sum(), np.abs(sim.dyn.f_con).sum(), abs(reaction))
            worst.append(abs(inertia - (friction + constraint + reaction)) / scale)
    assert max(worst) < 1e-8, max(worst)


def distance_of_shaft_points_from_line(shaft_constraint: bool) -> tuple[float, int]:
    """Run the 60° scene; the largest distance of a frozen crossing point from the needle
    line (computed here from the current nodes and the ratios) and how many were seen."""
    sim = Simulation.from_scene(small_scene(needle={"angle_deg": 60.0}, lcm={"shaft_constraint": shaft_constraint}))
    worst, seen = 0.0, 0
    for _ in range(sim.n_steps):
        sim.step()
        x = sim.current_coordinates()
        for p in sim.chain.entry_points:
            c = (1 - p.s) * x[p.a] + p.s * x[p.b]
            worst = max(worst, abs(sim.needle.normal @ (c - sim.needle.origin)))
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


def test_implicit_sign_law_sticks_during_hold_without_chatter():
    """During the hold the tissue sticks to the needle: the implicit stick-slip solve holds
    v* = 0 with a steady force; the paper's explicit evaluation flips sign step by step."""
    results = {}
    for implicit in (True, False):
        rows = run_rows(Simulation.from_scene(small_scene(friction={"implicit": implicit})))
        t = np.array([r["t"] for r in rows])
        hold = (t > 0.33) & (t < 0.4)
        f = np.array([r["friction_total"] for r in rows])[hold]
        v = np.array([r["rel_velocity_probe"] for r in rows])[hold]
        results[implicit] = (f, v)
    f, v = results[True]
    # stick holds each region's mean relative velocity at 0; the probe node N_C itself
    # moves a little (1e-8 m/s here, against mm/s for the explicit law)
    assert np.all(f > 0) and np.abs(v).max() < 1e-6
    assert np.ptp(f) < 0.01 * f.mean()
    f_exp, v_exp = results[False]
    assert (np.diff(np.sign(f_exp)) != 0).sum() > 5  # the explicit law chatters
    assert np.abs(v_exp).max() > 1e-4

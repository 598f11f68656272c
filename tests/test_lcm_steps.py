"""The LCM quantities of every step, each checked against its own definition.

Each test runs a small scene step by step and recomputes one quantity from what the paper
defines it by, at the state it is defined at:

- contact lengths (eq. 11) from the current positions x = X + u at t_n;
- the implicit and explicit relative velocities (eqs. 12-14) agree on the same state, with
  the needle speed taken at t_{n+1} (the row right after a phase switch already has it);
- Karnopp's sliding level C while the needle inserts;
- the ``friction_nc``, ``friction_total`` and ``rel_velocity_probe`` columns from the
  load vector and the velocity field;
- the at-rest skip needs both u and v at rest.
"""
import numpy as np
import pytest

from needle_dolfinx.simulation import Simulation

from test_lcm_physics import small_scene


def _nodal(sim, block):
    """Local dofs (2,) of a band block."""
    return sim.band.local_dofs(np.array([2 * block, 2 * block + 1]))


def _steps(sim, each):
    """Run the scene; ``each(sim, x_n, t_n, solved, row)`` after every step, with the
    current coordinates x_n at the start of the step."""
    for _ in range(sim.n_steps):
        x_n = sim.current_coordinates().copy()
        t_n = sim.dyn.t
        solved = sim.step()
        each(sim, x_n, t_n, solved, sim.observables(solved))


@pytest.mark.parametrize("implicit", [True, False])
def test_loads_use_the_contact_lengths_of_the_current_positions(implicit):
    """l_k of the loads = the chain's eq. 11 lengths at x_n = X + u_n (soft, fast: u ~ l)."""
    sim = Simulation.from_scene(small_scene(friction={"implicit": implicit}, tissue={"E": 2e3, "c": 2e3}))
    worst, moved, seen = [0.0], [0.0], [0]

    def each(sim, x_n, t_n, solved, row):
        if not len(sim.chain):
            return
        tip = sim.needle.tip(t_n + sim.scheme.dt)  # LR_T ends at the tip of t_{n+1}
        l_cur = sim.chain.contact_lengths(x_n, tip)
        l_ref = sim.chain.contact_lengths(sim.X, tip)
        worst[0] = max(worst[0], np.abs(sim.friction.lengths - l_cur).max())
        moved[0] = max(moved[0], np.abs(l_ref - l_cur).max())
        seen[0] += 1

    _steps(sim, each)
    print(f"lengths: |loads - eq. 11 at x_n| <= {worst[0]:.1e} m, reference differs by {moved[0]:.1e} m")
    assert seen[0] > 100
    assert moved[0] > 1e-5, "the case must tell current from reference lengths"
    assert worst[0] <= 1e-15, worst[0]


def test_implicit_and_explicit_relative_velocities_agree():
    """The implicit solve's v*_k equals eqs. 12-14 evaluated explicitly on v_{n+1}, with the
    needle speed at t_{n+1}, at every step (phase switches included)."""
    sc = small_scene(needle={"angle_deg": 60.0},
                     motion={"t_insert": 0.3025, "t_hold": 0.1})  # switches inside steps
    sim = Simulation.from_scene(sc)
    worst, seen = [0.0], [0]

    def each(sim, x_n, t_n, solved, row):
        fr = sim.friction
        if not len(sim.chain) or not solved:
            return
        v_implicit = fr.v_star.copy()
        fr.nodal(sim.dyn.t)  # explicit eqs. 12-14 on the refreshed state at t_{n+1}
        worst[0] = max(worst[0], np.abs(fr.v_star - v_implicit).max())
        seen[0] += 1

    _steps(sim, each)
    print(f"v*: implicit - explicit <= {worst[0]:.1e} m/s over {seen[0]} steps")
    assert seen[0] > 100
    assert worst[0] <= 1e-12 * sc["motion"]["speed"], worst[0]


def test_first_row_after_a_switch_has_the_new_friction_sign():
    """Retraction starting inside a step: that step's row already pulls the tissue out."""
    sc = small_scene(motion={"t_insert": 0.3025, "t_hold": 0.1})
    sim = Simulation.from_scene(sc)
    rows = []
    _steps(sim, lambda sim, x_n, t_n, solved, row: rows.append(row))
    t = np.array([r["t"] for r in rows])
    f = np.array([r["friction_total"] for r in rows])
    t_switch = 0.4025
    k = int(np.searchsorted(t, t_switch))  # first row past the switch
    print(f"switch: f = {f[k - 1]:.3e} N then {f[k]:.3e} N")
    assert t[k - 1] < t_switch < t[k]
    assert f[k - 1] > 0, "holding: the needle still holds the tissue in"
    assert f[k] < 0, f"first row of the retraction: {f[k]}"


def test_karnopp_sliding_regions_carry_the_kinetic_level():
    """While the needle inserts, every sliding region carries |f_k| = C l_k, a sticking
    one at most D l_k."""
    C, D = 30.0, 60.0
    sim = Simulation.from_scene(small_scene(friction={"law": "karnopp", "C": C, "D": D, "b": 0.0}))
    speed = sim.scene["motion"]["speed"]
    worst, n_slide, n_stick = [0.0], [0], [0]

    def each(sim, x_n, t_n, solved, row):
        if not len(sim.chain) or not 0.05 < sim.dyn.t < 0.3:
            return
        fr = sim.friction
        slide = np.abs(fr.v_star) > 1e-9 * speed
        q = np.abs(fr.forces) / fr.lengths
        worst[0] = max(worst[0], np.abs(q[slide] - C).max(initial=0.0) / C)
        assert np.all(q[~slide] <= D * (1 + 1e-9))
        n_slide[0] += slide.sum()
        n_stick[0] += (~slide).sum()

    _steps(sim, each)
    print(f"karnopp: {n_slide[0]} sliding, {n_stick[0]} sticking, |q/C - 1| <= {worst[0]:.1e}")
    assert n_slide[0] > 100
    assert worst[0] <= 1e-9, worst[0]


@pytest.mark.parametrize("implicit", [True, False])
def test_friction_columns_are_the_load_vector(implicit):
    """friction_nc = n·(loads at N_C's dofs), friction_total = n·(sum of all loads), every step."""
    sim = Simulation.from_scene(small_scene(friction={"implicit": implicit}, needle={"angle_deg": 60.0}))
    n = sim.needle.n
    nc = _nodal(sim, sim.nc_block)
    err_nc, err_tot, big = [0.0], [0.0], [0.0]

    def each(sim, x_n, t_n, solved, row):
        f = sim.dyn.f[:sim.dyn.n_owned]
        total = f[0::2].sum() * n[0] + f[1::2].sum() * n[1]
        err_nc[0] = max(err_nc[0], abs(row["friction_nc"] - f[nc] @ n))
        err_tot[0] = max(err_tot[0], abs(row["friction_total"] - total) / max(abs(total), 1e-300))
        big[0] = max(big[0], abs(f[nc] @ n))

    _steps(sim, each)
    print(f"friction_nc err {err_nc[0]:.1e} N (max {big[0]:.2e} N), friction_total rel err {err_tot[0]:.1e}")
    assert big[0] > 1e-3, "N_C must carry friction in this scene"
    assert err_nc[0] <= 1e-15, err_nc[0]
    assert err_tot[0] <= 1e-12, err_tot[0]


def test_probe_relative_velocity_while_inserting():
    """rel_velocity_probe = n·v(N_C) - speed: in [-speed, 0) while the needle drags the
    tissue in (the tissue follows, slower than the needle)."""
    sim = Simulation.from_scene(small_scene())
    speed = sim.scene["motion"]["speed"]
    n = sim.needle.n
    dofs = _nodal(sim, sim.probe_block)
    vals, err = [], [0.0]

    def each(sim, x_n, t_n, solved, row):
        v = sim.dyn.v.x.array[dofs] @ n - sim.needle.speed(sim.dyn.t)
        err[0] = max(err[0], abs(row["rel_velocity_probe"] - v))
        if 0.05 < sim.dyn.t < 0.3:
            vals.append(row["rel_velocity_probe"])

    _steps(sim, each)
    vals = np.array(vals)
    print(f"probe: err {err[0]:.1e}, insertion range [{vals.min():.3e}, {vals.max():.3e}] m/s")
    assert err[0] <= 1e-15, err[0]
    assert len(vals) > 40
    assert np.all(vals >= -speed) and np.all(vals < 0), (vals.min(), vals.max())


@pytest.mark.parametrize("norms, solves", [((1.0, 0.0), True), ((0.0, 1.0), True), ((0.0, 0.0), False)])
def test_at_rest_skip_needs_u_and_v_at_rest(norms, solves):
    """Out of contact the step is skipped only if both max|u| and max|v| are below rest_tol."""
    sim = Simulation.from_scene(small_scene())
    assert sim.needle.depth(sim.scheme.dt) < 0  # the tip is above the surface: no contact
    sim.dyn.max_norms = lambda: norms
    assert sim.step() is solves
    assert sim.skipped == (0 if solves else 1)

"""The energy ledger of the flexible needle's coupled step, in the tissue's (lab) frame.

A 20° bevel with friction and a cutting force goes into the crossed block, is held and
pulled out, under ρ∞ = 1 (the trapezoidal rule: Δu = Δt v_½, every load at the step's
midpoint). Summed over the run,

    W_stage + W_jump + W_guide = ΔK_t + ΔU_t + D_t + ΔK_b + ΔU_b + D_f + D_c + D_r,

the stage's work on the base (its force × its travel), the kinetic energy the stage gives
the needle where its speed jumps (the beam's dofs are in the stage's frame), the guide
sleeve's work; the tissue's kinetic and strain energy and viscous dissipation Δt v_½ᵀC v_½
(UFL forms, the stress law of conftest); the needle's kinetic energy ½ VᵀMV, V = v + ḋ n,
and strain energy (the consistent mass and the corotational element's energy written out
here); friction's -Σ f_k δ_k, δ_k the step's slip along t_k (the tissue's mean end
displacement less the needle's at the region's stations: v*_k Δt of eqs. 12-13 at the
midpoint, where the library's v* is the velocity at t_{n+1}), the cutting pair's -F·(Δx of the bevel's
face - Δu of the tissue ahead that takes -F), the shaft rows' -Σ μ_k Δg_k with
Δg_k = n⊥_k·(ΔC_k - Δx_b(s_k)) (eq. 6: their targets move with the needle, so they work).
The misfit must be below 1e-3 of the largest term. The tissue's own balance (its loads'
work on Δu = its energy change) is checked to 1e-8, and ``external_work`` against it (it
holds the rows' reactions' work: docs/design.md, "Flexible needle", "The energy ledger").
"""
from __future__ import annotations

import numpy as np
import ufl
from dolfinx import fem

from conftest import FULL, assemble, lame_pair, stress
from flexible import insertion

#: (depth, hold s, retract s, Δt s): the reduced run; NEEDLE_FULL: the longer one.
RUN = (4e-3, 0.1, 0.2, 2e-3) if FULL else (1.5e-3, 0.02, 0.06, 4e-3)


def beam_mass(beam) -> np.ndarray:
    """The consistent mass of the 2D Euler-Bernoulli elements (axial linear, lateral
    Hermite, rotary ρI), dense, in the reference axes."""
    sec, l = beam.section, beam.l0
    rA, rI = sec.rho_A, sec.rho_I
    ax = rA * l / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
    lat = rA * l / 420.0 * np.array([[156.0, 22 * l, 54.0, -13 * l], [22 * l, 4 * l * l, 13 * l, -3 * l * l],
                                     [54.0, 13 * l, 156.0, -22 * l], [-13 * l, -3 * l * l, -22 * l, 4 * l * l]])
    lat += rI / (30.0 * l) * np.array([[36.0, 3 * l, -36.0, 3 * l], [3 * l, 4 * l * l, -3 * l, -l * l],
                                       [-36.0, -3 * l, 36.0, -3 * l], [3 * l, -l * l, -3 * l, 4 * l * l]])
    a = np.asarray(beam.axis, dtype=float)
    nrm = np.array([-a[1], a[0]])
    me = np.zeros((6, 6))
    iu, iw = [0, 3], [1, 2, 4, 5]
    me[np.ix_(iu, iu)], me[np.ix_(iw, iw)] = ax, lat
    T = np.zeros((6, 6))
    for k in (0, 3):
        T[k, k:k + 2], T[k + 1, k:k + 2], T[k + 2, k + 2] = a, nrm, 1.0
    me = T.T @ me @ T
    M = np.zeros((beam.ndof, beam.ndof))
    for e in range(beam.n_elements):
        M[3 * e:3 * e + 6, 3 * e:3 * e + 6] += me
    return M


def beam_strain(beam, q: np.ndarray) -> float:
    """Σ_e EA/(2 l_0) (l - l_0)² + (2 EI/l_0)(θ̄_1² + θ̄_1 θ̄_2 + θ̄_2²), θ̄_i the nodes'
    rotations less the chord's (the corotational Euler-Bernoulli element)."""
    sec, l0 = beam.section, beam.l0
    Q = q.reshape(-1, 3)
    d = np.diff(beam.X, axis=0) + np.diff(Q[:, :2], axis=0)
    l = np.hypot(d[:, 0], d[:, 1])
    turn = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(beam.axis[1], beam.axis[0])
    th1 = np.angle(np.exp(1j * (Q[:-1, 2] - turn)))
    th2 = np.angle(np.exp(1j * (Q[1:, 2] - turn)))
    return float(np.sum(0.5 * sec.EA / l0 * (l - l0) ** 2 + 2.0 * sec.EI / l0 * (th1 * th1 + th1 * th2 + th2 * th2)))


class Ledger:
    """The run's terms, accumulated step by step (J)."""

    def __init__(self, sim):
        self.sim = sim
        dyn, nd = sim.dyn, sim.needle
        tissue, msh = dyn.tissue, dyn.V.mesh
        b = tissue.thickness
        lam, mu = lame_pair(tissue.E, tissue.nu, tissue.plane)
        lam_v, mu_v = lame_pair(tissue.c, tissue.nu_vis, tissue.plane)
        eps = lambda w: ufl.sym(ufl.grad(w))  # noqa: E731
        dx = ufl.dx(domain=msh)
        self.v_half = fem.Function(dyn.V)
        self.kinetic = fem.form(0.5 * tissue.rho * b * ufl.inner(dyn.v, dyn.v) * dx)
        self.strain = fem.form(0.5 * b * ufl.inner(stress(dyn.u, lam, mu), eps(dyn.u)) * dx)
        self.viscous = fem.form(b * ufl.inner(stress(self.v_half, lam_v, mu_v), eps(self.v_half)) * dx)
        beam = nd.elements
        self.M = beam_mass(beam)
        self.N = np.zeros(beam.ndof)  # the stage's frame moving along n: every node's translation
        self.N.reshape(-1, 3)[:, :2] = nd.n
        self.terms = dict.fromkeys(["stage", "jump", "guide", "K_t", "U_t", "D_t", "K_b", "U_b", "D_f", "D_c",
                                    "D_r"], 0.0)
        self.cut_axial = 0.0  # D_c's share of the axial part of F (the cutting force's)
        self.end_velocity = 0.0  # -Σ f_k v*_k Δt with the library's v* (at t_{n+1})
        self.tissue_work = 0.0  # Σ Δu·(the LCM's loads on the tissue)
        self.rows_tissue = 0.0  # Σ Δu·(the rows' share of them)
        self.rate = nd.speed(0.0)  # the frame's speed in the last step
        self.guide_n = np.zeros(beam.ndof)
        self._v_n = nd.beam.state.v.copy()
        self.start = self.energies(self.rate)

    def energies(self, rate: float) -> tuple[float, float, float, float]:
        """(K_t, U_t, K_b, U_b) of the state, the needle's velocity v + rate n."""
        nb = self.sim.needle.beam
        V = nb.state.v + rate * self.N
        return (assemble(self.kinetic), assemble(self.strain), 0.5 * V @ self.M @ V,
                beam_strain(nb.beam, nb.state.q))

    def step(self) -> None:
        sim = self.sim
        dyn, nd, lcm = sim.dyn, sim.needle, sim.lcm
        loc, nb, band = lcm.local, nd.beam, lcm.band
        beam, dt, af = nd.elements, sim.scheme.dt, sim.scheme.alpha_f
        u0, v0 = dyn.u.x.array.copy(), dyn.v.x.array.copy()
        q0, t0 = nb.state.q.copy(), dyn.t
        F_n, Fa_n = loc._bevel_n.copy(), loc._bevel_ax_n.copy()
        sim.step()
        t1 = dyn.t
        q1 = nb.state.q
        travel = nd.depth(t1) - nd.depth(t0)
        rate = travel / dt
        T = self.terms
        # the stage's speed jumps at t_n: the kinetic energy it gives the needle there
        T["jump"] += 0.5 * (rate * rate - self.rate * self.rate) * (self.N @ self.M @ self.N) \
            + (rate - self.rate) * (self.N @ self.M @ self._v_n)
        self.rate = rate
        du = dyn.u.x.array - u0
        self.v_half.x.array[:] = 0.5 * (v0 + dyn.v.x.array)
        T["D_t"] += dt * assemble(self.viscous)
        dx_lab = q1 - q0 + travel * self.N
        T["stage"] += float(loc.stage_force[:2] @ nd.n) * travel
        g1 = nd.guide(beam, q1, t1, None)
        T["guide"] += ((1 - af) * g1 + af * self.guide_n) @ dx_lab
        self.guide_n = g1
        if loc.tissue_load.size:
            dofs = loc.tissue_load_dofs
            du_T = band.gather_dofs(du, dofs)
            self.tissue_work += du_T @ loc.tissue_load
            self.rows_tissue += du_T @ loc.con_T
            # friction: f_k (the α level) times the step's slip along t_k, the mean of the
            # region's ends in the tissue less the needle's at its two stations (eqs. 12-13
            # with the midpoint velocity Δ/Δt)
            fr, ch = loc.friction, lcm.chain
            du_n = band.gather_dofs(du, (2 * ch.nodes[..., None] + np.arange(2)).ravel()).reshape(
                *ch.nodes.shape, 2)
            tissue_end = np.einsum("rek,rekd->rd", ch.weights, du_n) / 2.0
            ends = loc._s_ends.ravel()
            needle_end = (nd.stations(q1, ends, t1)[1] - nd.stations(q0, ends, t0)[1]).reshape(-1, 2, 2).mean(axis=1)
            slip = np.einsum("rd,rd->r", loc._dirs, tissue_end - needle_end)
            T["D_f"] -= float(fr.forces @ slip)
            self.end_velocity -= dt * float(fr.forces @ fr.v_star)
            # the rows: μ_k times the increment of n⊥_k·(C_k - x_b(s_k)), the needle's
            # material station s_k of the step
            ci = loc._ci
            du_c = band.gather_dofs(du, ci.ravel()).reshape(ci.shape)
            s_k = loc._s_pts[loc._rows_of]
            dxb = nd.stations(q1, s_k, t1)[1] - nd.stations(q0, s_k, t0)[1]
            dg = (loc.shaft.val * du_c).sum(axis=1) - np.einsum("md,md->m", loc.shaft.row_normals, dxb)
            T["D_r"] -= float(loc.mu @ dg)
            # the cutting pair: the bevel's force at the midpoint on its face's stations,
            # its opposite on the tissue ahead (weights over the blocks ahead of the tip)
            F = (1 - af) * nd.bevel.force + af * F_n
            if F.any():
                st, share = nd.bevel.stations, nd.bevel.shares
                dx_face = share @ (nd.stations(q1, st, t1)[1] - nd.stations(q0, st, t0)[1])
                blocks = loc._ahead_blocks
                du_a = band.gather_dofs(du, (2 * blocks[:, None] + np.arange(2)).ravel()).reshape(-1, 2)
                T["D_c"] -= float(F @ (dx_face - loc._ahead_w @ du_a))
                axial = (1 - af) * nd.bevel.axial + af * Fa_n
                self.cut_axial -= float(axial @ (dx_face - loc._ahead_w @ du_a))
        self._v_n = nb.state.v.copy()

    def close(self) -> dict:
        end = self.energies(self.rate)
        for key, a, b in zip(["K_t", "U_t", "K_b", "U_b"], self.start, end):
            self.terms[key] = b - a
        return self.terms


def test_energy_ledger():
    """The coupled step's ledger closes to 1e-3 of its largest term over insert, hold, out."""
    depth, hold, retract, dt = RUN
    sim = insertion(depth, dt=dt, width=0.02, height=0.03, rho_inf=1.0, hold=hold, retract=retract)
    led = Ledger(sim)
    ext0 = sim.dyn.energy["external_work"]
    for _ in range(sim.n_steps):
        led.step()
    T = led.close()
    e = sim.dyn.energy
    nb = sim.needle.beam
    # the state functions against the library's own (the mass, the element energy)
    assert abs(nb.strain_energy() - beam_strain(nb.beam, nb.state.q)) <= 1e-10 * nb.strain_energy()
    tissue = T["K_t"] + T["U_t"] + T["D_t"]
    supplied = T["stage"] + T["jump"] + T["guide"]
    spent = tissue + T["K_b"] + T["U_b"] + T["D_f"] + T["D_c"] + T["D_r"]
    largest = max(abs(v) for v in T.values())
    print("ledger (J): " + ", ".join(f"{k} {v:.4e}" for k, v in T.items())
          + f"; misfit {supplied - spent:.3e} = {(supplied - spent) / largest:.2e} of the largest; tissue "
          f"{tissue:.6e}, its loads' work {led.tissue_work:.6e}, external_work {e['external_work'] - ext0:.6e}, "
          f"the rows' on it {led.rows_tissue:.4e}; friction with v* at t_n+1 {led.end_velocity:.4e}; "
          f"D_c of the axial force {led.cut_axial:.4e}")
    # the tissue's balance under the trapezoidal rule: exact but for round-off
    assert abs(led.tissue_work - tissue) <= 1e-8 * tissue
    # external_work holds the rows' work too (their reactions, f_con)
    assert abs(e["external_work"] - ext0 - tissue) <= 1e-8 * tissue
    assert abs(e["dissipated"] - T["D_t"]) <= 1e-8 * T["D_t"]
    assert abs(supplied - spent) <= 1e-3 * largest
    # every term takes part
    assert T["D_f"] > 1e-2 * largest and abs(T["D_c"]) > 1e-2 * largest and T["U_b"] > 1e-4 * largest
    assert abs(T["D_r"]) > 1e-3 * largest and sim.needle.depth(sim.dyn.t) < depth - 1e-4

"""A mutation check of the physics and numerics: does the test suite catch each listed bug?

Each mutant is one realistic change to the core (a sign, a weight, an index, a level, a
bound), named by its file, an exact snippet that occurs once in that file and its
replacement, with the tests that must catch it. For each mutant the tool

1. checks that the file is unchanged in git and that the snippet occurs exactly once (a
   snippet that is missing or ambiguous is an ERROR, never counted as killed: re-point it
   after a refactoring);
2. writes the mutated file, runs ``pytest -x -q`` on the listed tests (reduced forms, in
   this worktree), and restores the file in a ``finally`` (content and modification time),
   then checks ``git diff --quiet`` on it;
3. counts the mutant killed if pytest fails (or times out), a survivor if it passes.

Equivalent mutants (the change cannot alter any result) are listed with the reason and not
run (``--equivalent`` runs them too, to see them survive). The last line printed is
``mutants: K of N killed (E equivalent)``; the exit code is 0 only if every non-equivalent
mutant was killed and no snippet was in error.

Usage::

    python tools/mutants.py            # all (make mutants)
    python tools/mutants.py --list     # names, files, tests
    python tools/mutants.py NAME ...   # only these (substring match), e.g. karnopp
    python tools/mutants.py -v NAME    # show pytest's output of each run
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Mutant", "MUTANTS", "main"]

ROOT = Path(__file__).resolve().parents[1]
PKG = "needle_dolfinx/"


@dataclass(frozen=True)
class Mutant:
    """One single change of the core.

    Attributes:
        name: short unique name.
        file: path relative to the repository root.
        snippet: exact text that occurs once in ``file``.
        replacement: what it becomes.
        tests: pytest files or node ids that must catch it.
        equivalent: why no test can catch it (then it is not run by default), or None.
    """

    name: str
    file: str
    snippet: str
    replacement: str
    tests: tuple[str, ...] = field(default_factory=tuple)
    equivalent: str | None = None


def M(name, file, snippet, replacement, *tests, equivalent=None) -> Mutant:
    return Mutant(name, PKG + file, snippet, replacement, tuple(f"tests/{t}" for t in tests), equivalent)


GA = "numerics/generalized_alpha.py"
TISSUE = "physics/tissue.py"
TIP = "geometry/tip.py"
REGIONS = "geometry/regions.py"
LOADS = "lcm/friction_loads.py"
LOCAL = "lcm/local_system.py"
LAWS = "physics/friction.py"
SHAFT = "lcm/shaft_constraint.py"
NEEDLE = "geometry/needle.py"
SIM = "simulation/loop.py"
OBS = "simulation/observables.py"
DYN = "dynamics/linear.py"
QP = "lcm/stick_slip.py"
LCM = "lcm/method.py"
KERNELS = "numerics/kernels.py"
CLI_VALUES = "test_cli.py::test_columns_hold_their_own_quantities"
B2 = "beam/beam2d.py"
B3 = "beam/beam3d.py"
NF = "lcm/needle_force.py"
REC = "inputs/recording.py"
STAT = "calibration/statistics.py"
SAMP = "calibration/sampling.py"
BOX = "geometry/tissue_box.py"
TIP3D = "geometry/tip3d.py"
SCHEMA = "scene/schema.py"
COLS = "test_columns_independent.py"
KIN = "physics/kinematics.py"
HYPER = "physics/hyperelastic.py"
TSHAPE = "geometry/tip_shape.py"
POOLS = "calibration/pools.py"
TSHAPE_T = "test_tip_shape.py::test_heights_against_the_formulas"
BEVEL3D = "test_tip_shape.py::test_3d_bevel_pushes_the_needle_towards_its_apex"

MUTANTS: list[Mutant] = [
    # -- generalized-α parameters (Chung & Hulbert) ------------------------------------------
    M("ga-alpha_m", GA, "return (2.0 * self.rho_inf - 1.0) / (self.rho_inf + 1.0)",
      "return (2.0 * self.rho_inf - 1.0) / (self.rho_inf + 2.0)", "test_generalized_alpha.py"),
    M("ga-alpha_f", GA, "return self.rho_inf / (self.rho_inf + 1.0)",
      "return self.rho_inf / (self.rho_inf + 2.0)", "test_generalized_alpha.py"),
    M("ga-gamma", GA, "return 0.5 - self.alpha_m + self.alpha_f",
      "return 0.5 + self.alpha_m - self.alpha_f", "test_generalized_alpha.py"),
    M("ga-beta", GA, "return 0.25 * (1.0 - self.alpha_m + self.alpha_f) ** 2",
      "return 0.25 * (1.0 + self.alpha_m - self.alpha_f) ** 2", "test_generalized_alpha.py"),
    M("ga-load-time", GA, "return t_n + (1.0 - self.alpha_f) * self.dt",
      "return t_n + self.alpha_f * self.dt", "test_generalized_alpha.py"),
    M("ga-newmark-v", GA, "v_new = v + dt * ((1.0 - g) * a + g * a_new)",
      "v_new = v + dt * (g * a + (1.0 - g) * a_new)", "test_generalized_alpha.py"),
    M("ga-c_C", GA, "(1.0 - self.alpha_f) * g / (b * dt),", "(1.0 - self.alpha_f) / (b * dt),",
      "test_generalized_alpha.py", "test_energy_balance.py"),
    # -- the Lamé pairs and plane stress (eq. 3) ---------------------------------------------
    M("lame-lambda", TISSUE, "lam = modulus * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson))",
      "lam = modulus * poisson / ((1.0 + poisson) * (1.0 - poisson))", "test_tissue_matrices.py"),
    M("lame-mu", TISSUE, "mu = modulus / (2.0 * (1.0 + poisson))", "mu = modulus / (1.0 + poisson)",
      "test_tissue_matrices.py"),
    M("viscous-pair-nu", TISSUE, "self._lame_for(w, self.c, self.nu_vis)", "self._lame_for(w, self.c, self.nu)",
      "test_tissue_matrices.py"),
    M("viscous-pair-modulus", TISSUE, "self._lame_for(w, self.c, self.nu_vis)", "self._lame_for(w, self.E, self.nu_vis)",
      "test_tissue_matrices.py"),
    M("plane-stress", TISSUE, "else 2.0 * lam * mu / den", "else lam * mu / den",
      "test_tissue_matrices.py"),
    M("damping-ratio", TISSUE, "return self.c / self.E", "return self.E / self.c",
      "test_energy_balance.py",
      equivalent="the dynamics uses κ only after checking C = κ K on the assembled matrices; a wrong κ "
                 "fails that check and the general product C Δu is taken"),
    # -- eq. 7: signed areas and the walk ------------------------------------------------------
    M("eq7-scalar-sign", TIP, "lm = ax * by - ay * bx", "lm = ay * bx - ax * by", "test_tip_location.py"),
    M("eq7-vector-sign", TIP, "- d[..., [1, 2, 0], 1] * d[..., [2, 0, 1], 0]",
      "+ d[..., [1, 2, 0], 1] * d[..., [2, 0, 1], 0]", "test_tip_location.py"),
    M("walk-edge", TIP, "nxt = nl[c][opp[k]]", "nxt = nl[c][k]", "test_tip_location.py"),
    M("walk-most-negative", TIP, "k = min(range(dim + 1), key=lam.__getitem__)",
      "k = max(range(dim + 1), key=lam.__getitem__)", "test_tip_location.py"),
    # -- ratio vectors and end weights (eqs. 10-11) --------------------------------------------
    M("ratio-reversed-edge", REGIONS, "return [(kb, 1.0 - float(ep.s))]", "return [(kb, float(ep.s))]",
      "test_regions.py"),
    M("end-weights", REGIONS, "w[cell.index(b)] = wb", "w[(cell.index(b) + 1) % len(cell)] = wb",
      "test_regions.py"),
    M("tip-weights", REGIONS, "self._bary(x, self.topo.cell_list[regs[-1].cell], tip)",
      "self._bary(x, self.topo.cell_list[regs[-1].cell], tip)[::-1]", "test_lcm_steps.py"),
    M("backward-late", REGIONS, "behind = self._axial(p_entry) > t_tip",
      "behind = self._axial(p_entry) > t_tip + 1e-3", "test_regions.py"),
    # -- contact lengths (eq. 11) --------------------------------------------------------------
    M("lengths-reference", LOADS, "dx += w * (X[b, 0] + u[dim * b])\n                dy += w * (X[b, 1] + u[dim * b + 1])",
      "dx += w * X[b, 0]\n                dy += w * X[b, 1]", "test_friction_loads.py", "test_lcm_steps.py"),
    # -- relative velocities (eqs. 12-14) ------------------------------------------------------
    M("v-entry-weights", LOADS, 'v_end = np.einsum("rek,rek->re", weights, vel)',
      'v_end = np.einsum("rk,rek->re", weights[:, 0], vel)', "test_friction_loads.py", "test_lcm_steps.py"),
    M("v-needle-sign", LOADS, "self.v_star = v_end.mean(axis=1) - self.needle.speed(t)",
      "self.v_star = v_end.mean(axis=1) + self.needle.speed(t)", "test_friction_loads.py"),
    M("rows-entry-weights", LOADS, "val[k, nv * dim * e + dim * i + d] = 0.5 * weights[k, e, i] * n[d]",
      "val[k, nv * dim * e + dim * i + d] = 0.5 * weights[k, 0, i] * n[d]", "test_friction_loads.py",
      "test_lcm_steps.py"),
    M("w0-needle-sign", LOCAL, "w0[k] = acc - speed", "w0[k] = acc + speed", "test_lcm_physics.py"),
    M("w0-speed-lag", LOCAL, "self.friction.needle.speed(dyn.t + dyn.scheme.dt), self._ge)",
      "self.friction.needle.speed(dyn.t), self._ge)", "test_lcm_steps.py"),
    M("w0-no-acceleration", LOCAL, "(k_v * v[T[t]] + k_a * a[T[t]]) * y_full[e]", "(k_v * v[T[t]]) * y_full[e]",
      "test_lcm_steps.py"),
    M("c1-index", LOCAL, "self.c_1 = dyn.scheme.update(1.0, 0.0, 0.0)[0]",
      "self.c_1 = dyn.scheme.update(1.0, 0.0, 0.0)[1]", "test_lcm_steps.py"),
    M("W-without-c1", LOCAL, "W[j, k] = c_1 * acc", "W[j, k] = acc", "test_lcm_steps.py"),
    M("probe-sign", OBS, '"rel_velocity_probe": v_axial - needle.speed(d.t),',
      '"rel_velocity_probe": v_axial + needle.speed(d.t),', "test_lcm_steps.py"),
    # -- load split (eqs. 15-17) ---------------------------------------------------------------
    M("split-no-half", LOADS, "values = 0.5 * self.forces[:, None, None] * weights",
      "values = self.forces[:, None, None] * weights", "test_friction_loads.py"),
    M("split-ends-swapped", LOADS, "values = 0.5 * self.forces[:, None, None] * weights",
      "values = 0.5 * self.forces[:, None, None] * weights[:, ::-1]", "test_friction_loads.py"),
    M("friction-nc-doubled", LOADS, "acc += 0.5 * forces[k] * weights[k, e, i]",
      "acc += forces[k] * weights[k, e, i]", "test_lcm_steps.py"),
    # -- friction laws: signs and levels -------------------------------------------------------
    M("sign-law-sign", LAWS, "return -self.K * np.sign(v_star)", "return self.K * np.sign(v_star)",
      "test_friction_loads.py"),
    M("sign-law-slip", LAWS, "return -self.K * s", "return self.K * s", "test_lcm_physics.py",
      equivalent="SignLaw is Coulomb: its implicit solve is the box QP, which never calls slip()"),
    M("tanh-law-sign", LAWS, "return -self.K * np.tanh(v_star / self.v_s)",
      "return self.K * np.tanh(v_star / self.v_s)", "test_friction_loads.py"),
    M("tanh-inverse", LAWS, "return self.v_s * np.arctanh(r), -self.v_s", "return -self.v_s * np.arctanh(r), -self.v_s",
      "test_friction_qp.py"),
    M("tanh-inverse-slope", LAWS, "(self.K * (1.0 - r * r))", "(self.K * (1.0 + r * r))",
      "test_friction_qp.py"),
    M("karnopp-levels-swapped", QP, "level = np.where(prev == 0.0, law.D, law.C)",
      "level = np.where(prev == 0.0, law.C, law.D)", "test_friction_qp.py", "test_lcm_steps.py"),
    M("karnopp-explicit-stick", LAWS, "stick = -self.D * v / self.dv", "stick = -self.C * v / self.dv",
      "test_friction_loads.py"),
    M("karnopp-explicit-slide", LAWS, "slide = -(self.C * np.sign(v) + self.b * v)",
      "slide = -(self.D * np.sign(v) + self.b * v)", "test_friction_loads.py"),
    # -- the smooth (tanh) solve: its stop and its warm start ----------------------------------
    M("smooth-cold-start", QP, "    if start is not None:", "    if False:", "test_friction_qp.py"),
    M("smooth-pinned-limits", QP, "limit = np.where((np.abs(step) > 0) & ~pinned,", "limit = np.where((np.abs(step) > 0),",
      "test_friction_qp.py"),
    M("smooth-damped-stop", QP, "if alpha == 1.0 and moved <= tol * bound.max():", "if moved <= 1e-4 * bound.max():",
      "test_friction_qp.py"),
    # -- the box QP: signs and bounds ----------------------------------------------------------
    M("qp-complementarity-sign", QP, "z = f[k] - (0.0 if state[k] == 0.0 else gamma[k] * v[k])",
      "z = f[k] + (0.0 if state[k] == 0.0 else gamma[k] * v[k])", "test_friction_qp.py"),
    M("qp-lower-bound", QP, "(-1.0 if z < -bound[k] else 0.0)", "(-1.0 if z < bound[k] else 0.0)",
      "test_friction_qp.py"),
    M("qp-inner-sign", QP, "rhs = -(w0[inner] + W[inner] @ f)", "rhs = (w0[inner] + W[inner] @ f)",
      "test_friction_qp.py"),
    M("qp-short-regions", QP, "none = bound <= 1e-12 * bound.max()", "none = bound <= 1e-2 * bound.max()",
      "test_friction_qp.py"),
    M("qp-coulomb-bound", QP, "return _solve_box(w0, W, length * law.stick, stuck, max_iter)",
      "return _solve_box(w0, W, 0.5 * length * law.stick, stuck, max_iter)", "test_friction_qp.py"),
    M("qp-warm-start", QP, "state[k] = 1.0 if w0[k] < 0.0 else -1.0", "state[k] = -1.0 if w0[k] < 0.0 else 1.0",
      "test_friction_qp.py",
      equivalent="only the first guess of the active set: the QP's solution is unique and the loop "
                 "(or its BVLS fallback) reaches it from any start"),
    # -- shaft constraint (eq. 6) --------------------------------------------------------------
    M("shaft-along-axis", LCM, "ShaftConstraint(self.needle.normals,", "ShaftConstraint(self.needle.n,",
      "test_lcm_physics.py"),
    M("shaft-weights-swapped", SHAFT, "g = np.concatenate([w * normal for w in weights])",
      "g = np.concatenate([w * normal for w in weights[::-1]])", "test_lcm_physics.py"),
    M("shaft-one-normal-3d", SHAFT, "for j, normal in enumerate(self.normals if normals is None else normals[p_i]):",
      "for j, normal in enumerate(self.normals[:1] if normals is None else normals[p_i]):", "test_lcm3d.py"),
    M("lengths-no-z-3d", LOADS, "out[k] = np.sqrt(dx * dx + dy * dy + dz * dz)",
      "out[k] = np.sqrt(dx * dx + dy * dy)", "test_lcm3d.py"),
    M("shaft-gap-sign", LOCAL, "acc -= val[k, j] * u[ci[k, j]]", "acc += val[k, j] * u[ci[k, j]]",
      "test_lcm_physics.py"),
    M("needle-normal-sign", NEEDLE, "return np.array([[-n[1], n[0]]])",
      "return np.array([[n[1], -n[0]]])", "test_lcm_physics.py",
      equivalent="eq. 6 with -n⊥: every row g and target d change sign together, the same constraints; "
                 "the other uses (distances from the line) take the absolute value"),
    # -- bottom reaction ---------------------------------------------------------------------
    M("reaction-constraint-sign", KERNELS, "- f[i] - f_con[i])", "- f[i] + f_con[i])", "test_lcm_physics.py",
      equivalent="f_con is zero on the fixed rows: the constraint forces act only on dofs that move"),
    M("reaction-stiffness-row", KERNELS, "+ w_new[2] * S[4, i]", "+ w_new[2] * S[3, i]", "test_reaction_time.py",
      "test_lcm_physics.py"),
    M("reaction-old-mass", KERNELS, "+ w_old[0] * old[0, j]", "- w_old[0] * old[0, j]", "test_reaction_time.py",
      equivalent="the reaction is reported at t_{n+1}: the weights of the old state are zero"),
    M("reaction-weights", DYN, "self._w_new = np.ones(3)", "self._w_new = np.array([1.0, 1.0, 0.0])",
      "test_reaction_time.py", "test_lcm_physics.py"),
    # -- energies ------------------------------------------------------------------------------
    M("energy-dissipation-trapezoid", DYN, "0.5 * (diss_old + diss_new)", "diss_new", "test_energy_balance.py"),
    M("energy-kinetic-half", DYN, "0.5 * kin, 0.5 * strain", "kin, 0.5 * strain", "test_energy_balance.py"),
    # -- initial acceleration and the at-rest skip ---------------------------------------------
    M("a0-without-damping", DYN, "f[:self.n_owned] - self.Cv - self.Ku, self.a",
      "f[:self.n_owned] - self.Ku, self.a", "test_tissue_matrices.py"),
    M("at-rest-or", SIM, "return um < tol and vm < tol", "return um < tol or vm < tol", "test_lcm_steps.py"),
    M("skip-in-contact", SIM, "if len(self.chain) == 0 and not self.lcm.engaged and self.at_rest():",
      "if self.at_rest():",
      "test_lcm_physics.py"),
    # -- the needle's motion -------------------------------------------------------------------
    M("axis-upwards", NEEDLE, "self.n = np.array([math.cos(th), -math.sin(th)])",
      "self.n = np.array([math.cos(th), math.sin(th)])", "test_friction_loads.py"),
    M("depth-from-zero", NEEDLE, "return float(self._d[k] + self._v[k] * (t - self._t[k]))",
      "return float(self._d[k] + self._v[k] * t)", "test_friction_loads.py"),
    M("speed-next-phase", NEEDLE, "else float(self._v[k])", "else float(self._v[k + 1])", "test_friction_loads.py"),
    M("retract-inwards", NEEDLE, "MotionPhase(-speed, t_retract)", "MotionPhase(speed, t_retract)",
      "test_friction_loads.py"),
    # -- scene validation ----------------------------------------------------------------------
    M("validate-nu-closed", "scene/schema.py", "\"nu\": Param(0.35, float, Range(-1.0, 0.5, True, True),",
      "\"nu\": Param(0.35, float, Range(-1.0, 0.5, True, False),", "test_scene_validation.py"),
    M("validate-positive", "scene/schema.py", "_pos = Range(0.0, math.inf, lo_open=True)", "_pos = Range(0.0, math.inf, lo_open=False)",
      "test_scene_validation.py"),
    M("validate-dt-t_end", "scene/schema.py", "if t.dt >= t.t_end:", "if t.dt > t.t_end:",
      "test_scene_validation.py"),
    # -- output columns ------------------------------------------------------------------------
    M("columns-friction-swapped", OBS,
      '"friction_total": f_total,\n           "friction_nc": fr.at_node(nc_block) if fr is not None else 0.0,',
      '"friction_nc": f_total,\n           "friction_total": fr.at_node(nc_block) if fr is not None else 0.0,',
      "test_lcm_steps.py"),
    M("columns-energies-swapped", OBS, '"kinetic_energy": e["kinetic"], "strain_energy": e["strain"],',
      '"kinetic_energy": e["strain"], "strain_energy": e["kinetic"],', CLI_VALUES),
    M("columns-bottom-swapped", OBS,
      '"bottom_force_x": float(d.reaction[0]), "bottom_force_y": float(d.reaction[1])}',
      '"bottom_force_x": float(d.reaction[1]), "bottom_force_y": float(d.reaction[0])}', CLI_VALUES),
    M("csv-precision", "output/guard.py", 'return f"{float(v):.10g}"', 'return f"{float(v):.5g}"', CLI_VALUES),
    M("contact-length-side", OBS, "dx * n[0] + dy * n[1] > 0 else 0.0", "dx * n[0] + dy * n[1] < 0 else 0.0",
      "test_cli.py::test_contact_length_shape"),
    # -- MPI: each force added once, by its owner ---------------------------------------------
    M("mpi-band-owner", "geometry/band.py", "self.owned = (self.local >= 0) & (self.local < self.n_owned_blocks)",
      "self.owned = self.local >= 0", "test_mpi.py"),
    M("mpi-band-add-ghosts", "geometry/band.py", "own = self.owned[blocks]", "own = self.local[blocks] >= 0",
      "test_mpi.py",
      equivalent="loads added on ghost entries are never read: the right-hand side, the work and the "
                 "reaction take the owned entries of the load array only"),
    M("mpi-local-owner", LOCAL, "self._own = (loc >= 0) & (loc < self.dyn.n_owned)", "self._own = loc >= 0",
      "test_mpi.py"),
    # -- the needle beam (needle_dolfinx/beam/) ---------------------------------------------------
    M("beam-bending-coupling", B2, "M1, M2 = kb * (4.0 * t1 + 2.0 * t2), kb * (2.0 * t1 + 4.0 * t2)",
      "M1, M2 = kb * (4.0 * t1 + 3.0 * t2), kb * (3.0 * t1 + 4.0 * t2)", "test_beam.py::test_cantilever_tip_load"),
    M("beam-geometric-stiffness", B2, "+ gN * z[i] * z[j] + gM", "+ gM",
      "test_beam.py::test_tangent_is_the_derivative_of_the_internal_force"),
    M("beam-no-corotation", B2, "alpha = np.arctan2(c0 * s - s0 * c, c0 * c + s0 * s)  # β - β_0\n    t1",
      "alpha = 0.0 * np.arctan2(c0 * s - s0 * c, c0 * c + s0 * s)\n    t1",
      "test_beam.py::test_elastica_bisshopp_drucker"),
    M("beam-station-rotation-column", B2, "J[m, 0, 2], J[m, 1, 2] = -H2 * s, H2 * c",
      "J[m, 0, 2], J[m, 1, 2] = H2 * s, -H2 * c", "test_beam.py::test_point_load_between_nodes_and_the_centerline_there"),
    M("beam-station-position", B2, "x[m, 0] = X[e, 0] + Q[e, 0] + xi * dx - w * s",
      "x[m, 0] = X[e, 0] + Q[e, 0] + xi * dx + w * s",
      "test_beam.py::test_point_load_between_nodes_and_the_centerline_there"),
    M("beam-station-tangent", B2, "tx, ty = dx - wx * s, dy + wx * c", "tx, ty = dx + wx * s, dy - wx * c",
      "test_beam.py::test_cantilever_tip_load"),
    M("beam-consistent-mass", "beam/hermite.py", "[[156.0, 22 * l, 54.0, -13 * l]", "[[150.0, 22 * l, 54.0, -13 * l]",
      "test_beam.py::test_first_natural_frequency"),
    M("beam-lumped-mass", B2, "lat = np.diag([0.5 * sec.rho_A * l,", "lat = np.diag([0.6 * sec.rho_A * l,",
      "test_beam.py::test_first_natural_frequency"),
    M("beam-alpha-level-forces", "beam/needle_beam.py",
      "R[i] = (1.0 - af) * (f_ext[i] - f_int[i]) + af * (f_ext_n[i] - f_int_n[i]) - acc",
      "R[i] = (f_ext[i] - f_int[i]) - acc", "test_beam.py::test_energy_conserved_by_the_trapezoidal_rule"),
    M("beam-alpha-level-forces-numpy", "beam/needle_beam.py",
      "R = (1.0 - af) * (f_ext - f_int) + af * (st.f_ext - st.f_int) - inertia", "R = (f_ext - f_int) - inertia",
      "test_beam.py::test_compiled_step_is_the_numpy_step"),
    M("beam-restore", "beam/needle_beam.py", "st, base = snap\n        self.state = BeamState(st.q.copy(), st.v.copy(), st.a.copy()",
      "st, base = snap\n        self.state = BeamState(st.q.copy(), st.v.copy(), 0.0 * st.a", "test_beam.py::test_snapshot_and_restore_retry_a_step_exactly"),
    M("beam-stage-force-sign", "beam/needle_beam.py", "return -self.residual[:self.k].copy()",
      "return self.residual[:self.k].copy()", "test_beam.py::test_stage_drives_the_base_and_feels_the_load"),
    M("beam-3d-axes-swapped", B3, "ky, kz, kt = EI_y / l0, EI_z / l0, GJ / l0", "ky, kz, kt = EI_z / l0, EI_y / l0, GJ / l0",
      "test_beam.py::test_3d_cantilever_bent_about_two_axes"),
    M("beam-3d-frame-twist", B3, "F2 = N * e1[k] - (S2 / l) * e2[k] + ((S1 + eta * S0) / l) * e3[k]",
      "F2 = N * e1[k] - (S2 / l) * e2[k] + (S1 / l) * e3[k]", "test_beam.py::test_tangent_is_the_derivative_of_the_internal_force"),
    M("beam-3d-rotation-jacobian", B3, "_mv(J, w, tmp, True)", "_mv(J, w, tmp, False)",
      "test_beam.py::test_tangent_is_the_derivative_of_the_internal_force"),
    M("beam-3d-station-lever", B3, "J[:, :, 3:6] = -H2[:, None, None] * (E1 @ jacobian(Q[e, 3:]))",
      "J[:, :, 3:6] = H2[:, None, None] * (E1 @ jacobian(Q[e, 3:]))", "test_beam.py::test_3d_point_load_between_nodes"),
    M("beam-winkler-weight", "beam/winkler.py", "self._quad = (key, s, self.modulus * w,", "self._quad = (key, s, 0.9 * self.modulus * w,",
      "test_beam.py::test_winkler_foundation_hetenyi"),
    M("beam-bevel-lateral", "beam/bevel.py", "else 1.0 / math.tan(math.radians(bevel_deg))",
      "else math.tan(math.radians(bevel_deg))", "test_beam_steering.py::test_curvature_settles_to_the_closed_form"),
    M("beam-bevel-cone", "beam/bevel.py", "self.lateral_ratio = 0.0 if bevel_deg == 90.0",
      "self.lateral_ratio = 1e-3 if bevel_deg == 90.0", "test_beam_steering.py::test_symmetric_tip_goes_straight"),
    M("beam-bevel-azimuth", "beam/bevel.py", "lat = self.lateral_ratio * math.cos(phi)",
      "lat = self.lateral_ratio * math.cos(0.5 * phi)", "test_beam_steering.py::test_bevel_turned_180_degrees_mirrors_the_path"),
    M("beam-duty-cycle", "beam/bevel.py", "return 360.0 * min(phase / duty, 1.0) % 360.0",
      "return 180.0 * min(phase / duty, 1.0) % 360.0", "test_beam_steering.py::test_spinning_at_full_duty_cycle_goes_straight"),
    M("beam-coupling-row-sign", "beam/coupling.py", 'return dofs, -np.einsum("md,mdk->mk"',
      'return dofs, np.einsum("md,mdk->mk"', "test_beam_coupling.py"),
    M("beam-steering-slide", "beam/steering.py", "bed.offset = sigma_end + step - L", "bed.offset = sigma_end - L",
      "test_beam_steering.py::test_curvature_settles_to_the_closed_form",
      equivalent="a bed on the newest stretch too is another O(Δ) discretization of the same steady state: "
                 "κ over the closed form 0.993, 0.998, 0.999 at Δ = 1, 0.5, 0.25 mm, against 1.007, 1.001, "
                 "0.9995 (measured)"),
    # -- the needle force: footprint, complementarity, cutting, interface crossing -------------
    M("nf-footprint-y-from-x", NF, "dist = np.hypot(X[:, 0] - o[0], X[:, 1] - o[1])",
      "dist = np.hypot(X[:, 0] - o[0], X[:, 1] - o[0])", "test_asym_footprint.py"),
    M("nf-lcp-drop-largest", NF, "active[A[np.argmin(lam[A])]] = False", "active[A[np.argmax(lam[A])]] = False",
      "test_needle_force.py::test_lcp_against_enumeration_of_active_sets"),
    M("nf-cut-entry-weights", NF, "nodes, w = self.chain.nodes[-1, 1], self.chain.weights[-1, 1]",
      "nodes, w = self.chain.nodes[-1, 1], self.chain.weights[-1, 0]",
      "test_needle_force.py::test_3d_cutting_load_is_split_by_the_tip_weights"),
    M("nf-puncture-step-late", NF, "self.punctured, self.puncture_step = True, int(step)",
      "self.punctured, self.puncture_step = True, int(step) + 1", "test_puncture_line.py"),
    M("nf-crossing-nearest-triangle", NF, "t = int(np.argmax(w.min(axis=1)))", "t = int(np.argmin(w.min(axis=1)))",
      "test_crossing_reference.py"),
    M("nf-crossing-2d-weight", NF, "w1 = lat[0] / (lat[0] - lat[1]) if", "w1 = lat[1] / (lat[0] - lat[1]) if",
      "test_crossing_reference.py"),
    M("nf-interface-footprint-x-only", NF, "dist = np.hypot(lat[:, 0], lat[:, 1])",
      "dist = np.hypot(lat[:, 0], lat[:, 0])", "test_needle_force.py::test_3d_interface_blocks_and_crossing"),
    M("shaft-held-off-the-line", SHAFT, "d.append(d_line[-1] if off else held_at)", "d.append(held_at)",
      "test_puncture_line.py"),
    M("shaft-pull-work-uncounted", LOCAL, "f_T = pull if f_T is None else f_T + pull\n            con_T = con_T - pull",
      "pass", "test_puncture_line.py"),
    M("needle-3d-axis-y-cos", NEEDLE, "math.sin(th) * math.sin(ph), -math.cos(th)])",
      "math.sin(th) * math.cos(ph), -math.cos(th)])", "test_crossing_reference.py"),
    M("interface-vertex-tan-for-cot", "simulation/builder.py", "float(d) * np.cos(th) / np.sin(th)",
      "float(d) * np.sin(th) / np.cos(th)", "test_crossing_reference.py"),
    # -- recording: tare, denoised stage path, noise level ---------------------------------------
    M("rec-tare-rising-only", REC, "s = math.copysign(1.0, f[ic] - base)", "s = 1.0", "test_recording_edges.py"),
    M("rec-dp-one-interior-sample", REC, "if b - a < 2:", "if b - a < 3:", "test_recording_edges.py"),
    M("rec-noise-wrong-neighbour", REC, "w = (t[2:] - t[1:-1]) / (t[2:] - t[:-2])",
      "w = (t[1:-1] - t[:-2]) / (t[2:] - t[:-2])", "test_recording_edges.py"),
    # -- calibration: the statistics of fit.json and compare.json, the release ---------------------
    M("stat-r2-uncentred", STAT, "sst = float(((m - m.mean()) ** 2).sum())", "sst = float((m ** 2).sum())",
      "test_statistics_closed_form.py"),
    M("stat-nrmse-range", STAT, "peak = float(np.max(np.abs(m)))", "peak = float(np.max(m) - np.min(m))",
      "test_statistics_closed_form.py"),
    M("stat-variance-dof", STAT, "s2 = ssr / max(n - k, 1)", "s2 = ssr / n", "test_statistics_closed_form.py"),
    M("stat-aic-bic", STAT, "return m2lnl + 2.0 * k, m2lnl + k * math.log(n)",
      "return m2lnl + k, m2lnl + 2.0 * k * math.log(n)", "test_statistics_closed_form.py"),
    M("stat-bic-log", STAT, "return m2lnl + 2.0 * k, m2lnl + k * math.log(n)",
      "return m2lnl + 2.0 * k, m2lnl + k * math.log10(n)", "test_statistics_closed_form.py"),
    M("stat-tare-variance", STAT, "np.outer(g, g) * s2 / offset_samples", "np.outer(g, g) * s2",
      "test_statistics_closed_form.py"),
    M("release-weight-late", "lcm/puncture_timing.py",
      "w = 1.0 if rise <= 0 else (float(thr) - contact[n - 1]) / rise",
      "w = 1.0 if rise <= 0 else (float(thr) - contact[n]) / rise",
      "test_fitting.py::test_puncture_release_located_within_its_step"),
    M("samp-window-smaller-interval", SAMP, "half = 0.5 * np.maximum(left, right)", "half = 0.5 * np.minimum(left, right)",
      "test_sampling.py"),
    M("samp-trapezoid-right", SAMP, "np.cumsum(0.5 * (col[1:] + col[:-1]) * dt, axis=0)",
      "np.cumsum(col[1:] * dt, axis=0)", "test_sampling.py"),
    M("samp-partial-interval", SAMP, "out = cum[j] + d * (col[j] + 0.5 * slope[j] * d)", "out = cum[j] + d * col[j]",
      "test_sampling.py"),
    # -- 3D geometry: the box and the line trace -------------------------------------------------
    M("box-yc-from-xc", BOX, '("YC", geom.yc)', '("YC", geom.xc)', "test_box_geometry_asym.py"),
    M("box-travel-width-for-depth", BOX, "hi = np.array([self.width, self.depth, self.height])",
      "hi = np.array([self.width, self.width, self.height])", "test_box_geometry_asym.py"),
    M("box-axis-y-cos", BOX, "math.sin(th) * math.sin(ph), -math.cos(th)])",
      "math.sin(th) * math.cos(ph), -math.cos(th)])", "test_box_geometry_asym.py"),
    M("box-geo-nc-swapped", "geo/tissue_box.geo", "Point(pc) = {XC, YC, H, h};", "Point(pc) = {YC, XC, H, h};",
      "test_tissue_box.py::test_box_faces_vertex_and_refinement"),
    M("tip3d-position-y-from-x", TIP3D, "py += w * xb[1]", "py += w * xb[0]", "test_regions3d.py"),
    M("tip3d-e2-component", TIP3D, "nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0]]",
      "nx * e1[2] - nz * e1[0], nx * e1[1] - ny * e1[0]]", "test_regions3d.py"),
    M("tip3d-q2-on-e1", TIP3D, "q2 = rx * e2[0] + ry * e2[1] + rz * e2[2]", "q2 = rx * e2[0] + ry * e2[1] + rz * e1[2]",
      "test_tip3d.py", "test_regions3d.py"),
    # -- the columns in 3D and the needle's lateral force and work ---------------------------------
    M("obs3d-contact-nc-sign", OBS, "r = o + depth * n - X[b] - u[3 * b:3 * b + 3]",
      "r = o + depth * n - X[b] + u[3 * b:3 * b + 3]", COLS),
    M("obs2d-contact-nc-sign", OBS, "dx = o[0] + depth * n[0] - X[b, 0] - u[2 * b]",
      "dx = o[0] + depth * n[0] - X[b, 0] + u[2 * b]", COLS),
    M("obs3d-bottom-yz-swapped", OBS, 'out["bottom_force_z"] = float(d.reaction[2])',
      'out["bottom_force_y"], out["bottom_force_z"] = float(d.reaction[2]), float(d.reaction[1])', COLS),
    M("obs3d-friction-at-probe", OBS, '"friction_nc": fr.at_node(nc_block) if fr is not None else 0.0,',
      '"friction_nc": fr.at_node(probe_block) if fr is not None else 0.0,', COLS),
    M("obs3d-lateral-with-axial", LCM, "return float(np.linalg.norm(res - (res @ n) * n))",
      "return float(np.linalg.norm(res))", COLS,
      equivalent="the shaft rows are n⊥ times the points' weights: their forces have no axial part, "
                 "so the resultant's norm is its lateral norm"),
    M("obs3d-lateral-components-mod-2", LCM, "res = -np.bincount(local.con_dofs % 3, weights=local.con_T, minlength=3)",
      "res = -np.bincount(local.con_dofs % 2, weights=local.con_T, minlength=3)", COLS),
    M("obs2d-lateral-sign", LCM, "return -float(local.con_T @ nrm[local.con_dofs % 2])",
      "return float(local.con_T @ nrm[local.con_dofs % 2])", COLS),
    M("needle-work-without-cutting", SIM, "f_needle = (self.lcm.contact_force() + self.lcm.cutting_force()",
      "f_needle = (self.lcm.contact_force()", COLS),
    # -- scene checks by direction -----------------------------------------------------------------
    M("scene-left-wall-is-right", SCHEMA, "room.append(m.x_contact / -c)",
      "room.append((m.width - m.x_contact) / -c)", "test_scene_directions.py"),
    M("scene-gap-height-for-width", SCHEMA, "gap = min(tip[0], m.width - tip[0], tip[1])",
      "gap = min(tip[0], m.height - tip[0], tip[1])", "test_scene_directions.py"),
    M("scene-box-y-cos", SCHEMA, "m.y_contact + depth_in * math.sin(th) * math.sin(ph)",
      "m.y_contact + depth_in * math.sin(th) * math.cos(ph)", "test_scene_directions.py"),
    M("scene-box-width-for-depth", SCHEMA, "margin <= tip[1] <= m.depth - margin",
      "margin <= tip[1] <= m.width - margin", "test_scene_directions.py"),
    M("scene-box-h-without-depth", SCHEMA, "if m.h >= min(m.width, m.height, m.depth):",
      "if m.h >= min(m.width, m.height):", "test_scene_directions.py"),
    M("scene-probe-y-from-x", SCHEMA, "r = (point[0] - c[0], point[1] - c[1], point[2] - m.height)",
      "r = (point[0] - c[0], point[1] - c[0], point[2] - m.height)", "test_scene_directions.py"),
    M("scene-table-height-for-width", "scene/motion_table.py", 'margin <= tip[0] <= ms["width"] - margin',
      'margin <= tip[0] <= ms["height"] - margin', "test_scene_directions.py"),
    # -- kinematic settings and the hyperelastic forms --------------------------------------
    M("axisym-hoop", KIN, "[0.0, u[0] / r, 0.0],", "[0.0, 0.0 * u[0] / r, 0.0],", "test_axisymmetric_forms.py"),
    M("axisym-weight", KIN, "return 2.0 * math.pi * radius(field)", "return radius(field)",
      "test_axisymmetric_forms.py"),
    M("axisym-shear-order", KIN, "return ufl.as_tensor([[g[0, 0], 0.0, g[0, 1]],",
      "return ufl.as_tensor([[g[0, 0], 0.0, g[1, 0]],", "test_axisymmetric_forms.py"),
    M("bulk-modulus", HYPER, "return mu, lam + 2.0 * mu / 3.0", "return mu, lam + mu / 3.0",
      "test_hyperelastic.py::test_tangent_at_rest_is_linear_elasticity"),
    M("deviator-projection", HYPER, "S_iso = j23 * (Sbar - ufl.inner(Sbar, C) / 3.0 * Cinv)",
      "S_iso = j23 * (Sbar - ufl.inner(Sbar, C) / 2.0 * Cinv)", "test_hyperelastic.py::test_uniaxial_stretch_with_free_sides"),
    M("ogden-symmetric-q", HYPER, "+ Cbar[a, b] * Cbar[b, a]", "+ Cbar[a, b] ** 2",
      "test_hyperelastic.py::test_ogden_stress_is_the_energy_derivative",
      equivalent="the energy is read as a function of F alone (stored_energy, ∂Ψ/∂F): C̄_ab² = C̄_ab C̄_ba "
                 "for C̄ = J^{-2/3} FᵀF; no form differentiates it by C̄ since the stresses are written out "
                 "(ogden-planar-shear is the derivative's unsymmetric pair)"),
    M("ogden-series", HYPER, "beta * (beta - 1.0) * m2 * q", "beta * (beta + 1.0) * m2 * q",
      "test_hyperelastic.py::test_ogden_stress_is_the_energy_derivative"),
    # the planar Ogden stress written out (_planar_stress): the shear pair as ∂(C_ab²) alone,
    # the series' f'' coefficient, the deviator's ⅓, the hoop's 1/C_33, f_2 without f_3
    M("ogden-planar-shear", HYPER, "T[a][b], T[b][a] = 2.0 * G_q * C[b, a], 2.0 * G_q * C[a, b]",
      "T[a][b], T[b][a] = 4.0 * G_q * C[a, b], 0.0 * G_q", "test_hyperelastic.py::test_sheared_homogeneous_state"),
    M("ogden-planar-series", HYPER, "ufl.conditional(small, beta * b1 * f1 * inv * inv",
      "ufl.conditional(small, beta * (beta + 1.0) * f1 * inv * inv",
      "test_hyperelastic.py::test_small_strain_force_is_linear_elasticity"),
    M("ogden-planar-deviator", HYPER, "- (2.0 * beta / 3.0) * (g + f3) * Cinv",
      "- (2.0 * beta / 2.0) * (g + f3) * Cinv",
      "test_hyperelastic.py::test_uniaxial_stretch_with_free_sides"),
    M("ogden-planar-hoop", HYPER, "T[h][h] = 2.0 * beta * f3 * inv_h", "T[h][h] = 2.0 * beta * f3",
      "test_hyperelastic.py::test_ogden_stress_is_the_energy_derivative"),
    M("ogden-planar-f2", HYPER, "f2 = k / (e1 * e3)", "f2 = k / e1",
      "test_hyperelastic.py::test_ogden_stress_is_the_energy_derivative"),
    # the 3D Ogden stress written out (_cubic_stress): sin θ_j's sign, the deviator of D²
    M("ogden-cubic-sin", HYPER, "cj, sj = ct * cp + st * sp, st * cp - ct * sp",
      "cj, sj = ct * cp + st * sp, st * cp + ct * sp", "test_hyperelastic.py::test_sheared_homogeneous_state"),
    M("ogden-cubic-dev", HYPER, "dr = (DD - ufl.tr(DD) / 3.0 * I)", "dr = (DD - ufl.tr(DD) / 2.0 * I)",
      "test_hyperelastic.py::test_ogden_stress_is_the_energy_derivative"),
    M("ogden-cubic", HYPER, "J2 = 0.5 * ufl.inner(D, D) + 3.0 * EPS_STRETCH ** 2",
      "J2 = ufl.inner(D, D) + 3.0 * EPS_STRETCH ** 2", "test_hyperelastic.py::test_uniaxial_stretch_with_free_sides"),
    M("vw-c1", HYPER, "return mu / c2 * (ufl.exp(c2 * (I1 - 3.0)) - 1.0) - 0.5 * mu * (I2 - 3.0)",
      "return mu * c2 * (ufl.exp(c2 * (I1 - 3.0)) - 1.0) - 0.5 * mu * (I2 - 3.0)",
      "test_hyperelastic.py::test_tangent_at_rest_is_linear_elasticity"),
    M("prony-decay", HYPER, "out.append((self.coef_item(field, \"prony_g\", i), ex, (1.0 - ex) / x))",
      "out.append((self.coef_item(field, \"prony_g\", i), ex, 1.0))",
      "test_hyperelastic.py::test_relaxation_after_a_step_stretch"),
    M("prony-history", HYPER, "history = history + ex * Q - g * gam * self._S", "history = history + Q - g * gam * self._S",
      "test_hyperelastic.py::test_relaxation_after_a_step_stretch"),
    M("alpha-level-stress", HYPER, "return (1.0 - kin.alpha_f) * P_new + kin.alpha_f * self._P",
      "return P_new", "test_hyperelastic.py::test_small_loads_move_as_kelvin_voigt"),
    # the constitutive rule (physics/kinematics.py, physics/neo_hookean.py)
    M("rule-axisymmetric-one-point", KIN, "return None if k == 1 and not axisymmetric else 2 * k",
      "return None if k == 1 else 2 * k", "test_quadrature_rules.py"),
    M("nh-estimated-rule", "physics/neo_hookean.py", "* kinematics.constitutive_rule(dx, w, self.plane))", "* dx)",
      "test_quadrature_rules.py"),
    # the neo-Hookean stresses written out (physics/neo_hookean.py)
    M("nh-volumetric-sign", "physics/neo_hookean.py", "(lam * ufl.ln(J) - mu) / J * ufl.cofac(F)",
      "(lam * ufl.ln(J) + mu) / J * ufl.cofac(F)", "test_neo_hookean.py::test_uniaxial_large_stretch_with_free_sides"),
    M("nh-cofactor-transposed", "physics/neo_hookean.py", "(lam * ufl.ln(J) - mu) / J * ufl.cofac(F)",
      "(lam * ufl.ln(J) - mu) / J * ufl.cofac(F).T",
      "test_neo_hookean.py::test_written_out_stresses_are_the_textbook_ones"),
    M("nh-viscous-order", "physics/neo_hookean.py", "return sig * cof", "return cof * sig",
      "test_neo_hookean.py::test_written_out_stresses_are_the_textbook_ones"),
    M("packed-du", "compat.py", "arr[:, self._cols] = buf", "arr[:, self._cols] = 0.0 * buf",
      "test_modified_newton.py"),
    M("start-force-level", HYPER, "P = P - (1.0 - kin.alpha_f) * F * decay", "P = P - kin.alpha_f * F * decay",
      "test_hyperelastic.py::test_start_force_is_the_residual_at_zero_increment"),
    M("set-state-committed", "dynamics/nonlinear.py", "self._committed = False  # the internal variables",
      "self._committed = True  # the internal variables",
      "test_hyperelastic.py::test_first_residual_after_set_state_is_assembled"),
    M("inertia-rate", "dynamics/nonlinear.py", "self._assemble_packed() + m_x + c_m * m_du - f_h",
      "self._assemble_packed() + m_x - f_h", "test_hyperelastic.py::test_small_loads_move_as_kelvin_voigt"),
    M("kept-products-stale", "dynamics/nonlinear.py", "self._mva = (m_v1, m_a1)", "self._mva = (m_v, m_a)",
      "test_modified_newton.py::test_the_kept_mass_products_are_fresh_ones"),
    M("kept-inertia-level", "dynamics/nonlinear.py", "self.inertia_alpha = s.mid(m_a1, m_a, s.alpha_m)",
      "self.inertia_alpha = s.mid(m_a1, m_a, s.alpha_f)",
      "test_modified_newton.py::test_the_kept_mass_products_are_fresh_ones"),
    M("kept-products-set-state", "dynamics/nonlinear.py",
      "the new u\n        self._mva = None", "the new u\n        pass",
      "test_modified_newton.py::test_the_kept_mass_products_are_fresh_ones"),
    M("predict-rate", "dynamics/nonlinear.py", "h[-1] * h[-1] <= tol * ref * h[-2]", "h[-1] <= tol * ref * 1e4",
      "test_modified_newton.py::test_a_step_ended_on_the_contraction_rate_is_converged"),
    # -- the tip's shape: heights, the bevel's face normal and apex; the fit's pools ----------------
    M("tip-bevel-face-side", TSHAPE, "return np.maximum(radius - lat @ e_b, 0.0) * cot",
      "return np.maximum(radius + lat @ e_b, 0.0) * cot", TSHAPE_T),
    M("tip-cone-tan-for-cot", TSHAPE, "cot = 1.0 / math.tan(math.radians(self.angle_deg))",
      "cot = math.tan(math.radians(self.angle_deg))", TSHAPE_T),
    M("tip-2d-apex-side", TSHAPE, "return side * np.array([-n[1], n[0]])", "return side * np.array([n[1], -n[0]])",
      TSHAPE_T),
    M("tip-3d-azimuth-y-cos", TSHAPE, "e = np.array([math.cos(ph), math.sin(ph), 0.0])",
      "e = np.array([math.cos(ph), math.cos(ph), 0.0])", TSHAPE_T),
    M("tip-bevel-normal-apex-side", TSHAPE, "nu = math.sin(b) * n - math.cos(b) * self.apex_direction(n)",
      "nu = math.sin(b) * n + math.cos(b) * self.apex_direction(n)", BEVEL3D),
    M("tip-bevel-normal-sin-cos", TSHAPE, "nu = math.sin(b) * n - math.cos(b) * self.apex_direction(n)",
      "nu = math.cos(b) * n - math.sin(b) * self.apex_direction(n)", BEVEL3D),
    M("nf-bevel-apex-opposite", NF, "+ needle.radius * shape.apex_direction(n)",
      "- needle.radius * shape.apex_direction(n)", BEVEL3D),
    M("pool-mpi-batch-reversed", POOLS, "out += list(ex.map(_mpi_run, tasks[i:i + step]))",
      "out += list(ex.map(_mpi_run, tasks[i:i + step]))[::-1]",
      "test_fit_pools.py::test_fit_on_an_mpi_pool_equals_the_fit_here"),
    M("pool-processes-reversed", POOLS, "return list(ex.map(_worker_run, [(name, dict(p), n) for p in points]))",
      "return list(ex.map(_worker_run, [(name, dict(p), n) for p in points]))[::-1]",
      "test_fitting.py::test_runs_in_worker_processes_equal_the_runs_here"),
    M("pool-nonfinite-accepted", POOLS, "if not np.all(np.isfinite(f)):", "if not np.all(~np.isnan(f)):",
      "test_fit_pools.py::test_a_run_that_returns_a_bad_force_is_a_failure_not_a_result"),
    M("pointwise-fill-order", "compat.py", "slice(None) if ordered else dofs", "slice(None) if True else dofs",
      "test_hyperelastic.py::test_relaxation_after_a_step_stretch",
      equivalent="the DG0 and quadrature spaces' dofmaps are the cells' order on every mesh built here "
                 "(checked on rectangles for DG0 and quadrature degrees 2, 4): the scatter is a fallback"),
    M("axial-signed-spans", LOADS, "s[k] = abs(_along(nodes, weights, X, u, n, k, 1) - _along(nodes, weights, X, u, n, k, 0))",
      "s[k] = _along(nodes, weights, X, u, n, k, 1) - _along(nodes, weights, X, u, n, k, 0)",
      "test_contact_length.py::test_lengths_on_a_zigzag_chain_against_the_closed_form"),
    M("axial-length-from-first-exit", LOADS, "- _along(nodes, weights, X, u, n, 0, 0)",
      "- _along(nodes, weights, X, u, n, 0, 1)",
      "test_contact_length.py::test_lengths_on_a_zigzag_chain_against_the_closed_form"),
    M("axisym-mesh-with-depth0", "simulation/builder.py",
      "h=ms.h, h_path=ms.h_path, path_depth=1.2 * travel(scene, motion))",
      "h=ms.h, h_path=ms.h_path, path_depth=1.2 * (travel(scene, motion) - scene.needle.depth0))",
      "test_contact_length.py::test_the_axisymmetric_mesh_does_not_move_with_depth0"),
    M("commit-energy-volumetric", HYPER, "0.5 * kappa * lnJ * lnJ + psi_iso", "kappa * lnJ * lnJ + psi_iso",
      "test_hyperelastic.py::test_relaxation_after_a_step_stretch[ogden-strain]"),
    M("anderson-off", "dynamics/nonlinear.py", "mix = adaptive and depth > 0", "mix = adaptive and depth > 99",
      "test_modified_newton.py::test_kept_factorization_gives_the_newton_columns"),
    M("anderson-mix-sign", "dynamics/nonlinear.py", "g -= gj * (plain - g_j)", "g += gj * (plain - g_j)",
      "test_modified_newton.py::test_anderson_mixing_solves_an_affine_fixed_point"),
    M("anderson-cramer", "dynamics/nonlinear.py", "(rhs[0] * A[1][1] - rhs[1] * A[0][1]) / det",
      "(rhs[0] * A[1][1] + rhs[1] * A[0][1]) / det",
      "test_modified_newton.py::test_anderson_mixing_solves_an_affine_fixed_point"),
    M("anderson-general-solve", "dynamics/nonlinear.py", "return list(np.linalg.solve(G, np.array(rhs)))",
      "return list(np.linalg.solve(G.T * 0.5 + np.diag(np.diag(G)) * 0.5, np.array(rhs)))",
      "test_modified_newton.py::test_anderson_mixing_solves_an_affine_fixed_point"),
    M("stall-not-smoothed", "simulation/loop.py", 'return fr is not None and fr.law.name == "sign" and self.lcm.implicit',
      "return False", "test_stalled_steps.py::test_a_stalled_sign_law_step_is_solved_with_the_tanh_law"),
    M("smoothed-law-kept", "lcm/local_system.py", "            fr.law = kept\n", "",
      "test_stalled_steps.py::test_a_stalled_sign_law_step_is_solved_with_the_tanh_law"),
    M("smoothed-state-left-as-fractions", "lcm/local_system.py",
      "self._state[cells] = np.where(np.abs(fr.v_star) > law.v_s, np.sign(fr.forces), 0.0)", "pass",
      "test_stalled_steps.py::test_a_stalled_sign_law_step_is_solved_with_the_tanh_law"),
    M("stop-recorded-only-at-the-close", "simulation/runner.py",
      '        self.record_stop("interrupted", f"interrupted by {signals.signal_name(e)}", any_rank=False)\n', "",
      "test_stop_path.py::test_a_stop_whose_closing_outlasts_the_grace_is_recorded_interrupted"),
    M("step-not-a-stop-section", "simulation/loop.py", "    @stops.deferring\n    def step(self)", "    def step(self)",
      "test_signals.py::test_a_stop_inside_a_step_waits_for_its_end"),
]


def _git_clean(path: Path) -> bool:
    return subprocess.run(["git", "diff", "--quiet", "--", str(path)], cwd=ROOT).returncode == 0


def _run(m: Mutant, timeout: float, verbose: bool) -> str:
    """Apply, test, restore. Returns 'killed', 'survived' or 'ERROR: ...'."""
    path = ROOT / m.file
    if not path.is_file():
        return f"ERROR: {m.file} not found"
    if not _git_clean(path):
        return f"ERROR: {m.file} has uncommitted changes (the tool restores files to their committed state)"
    original = path.read_bytes()
    text = original.decode()
    count = text.count(m.snippet)
    if count != 1:
        return f"ERROR: snippet {'not found' if count == 0 else f'found {count} times'} in {m.file}: {m.snippet!r}"
    missing = [t for t in m.tests if not (ROOT / t.split("::")[0]).is_file()]
    if missing or not m.tests:
        return f"ERROR: test files missing: {missing or 'none listed'}"
    st = os.stat(path)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")  # no stale .pyc of a mutant
    env.pop("NEEDLE_FULL", None)  # the reduced forms of the slow tests
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *m.tests]
    try:
        path.write_text(text.replace(m.snippet, m.replacement))
        try:
            proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return "killed"  # a hang is caught (the suite's own timeouts would fail it)
    finally:
        path.write_bytes(original)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    if not _git_clean(path):
        raise SystemExit(f"mutants: {m.file} was not restored; stop (git diff shows the change)")
    if verbose:
        print(proc.stdout[-4000:], proc.stderr[-2000:], sep="\n")
    if proc.returncode == 0:
        return "survived"
    if proc.returncode in (1, 2):  # tests failed (1) or interrupted by an error (2)
        return "killed"
    return f"ERROR: pytest exit {proc.returncode}: {proc.stdout[-500:]}{proc.stderr[-500:]}"


def _per_module(todo: list[Mutant], killed: set, equivalent: list[Mutant]) -> dict:
    """{file: (killed, run, equivalent)} of the mutants run, by the file they change."""
    out: dict = {}
    eq = {m.name for m in equivalent}
    for m in todo:
        k, n_run, e = out.get(m.file, (0, 0, 0))
        if m.name in eq:
            out[m.file] = (k, n_run, e + 1)
        else:
            out[m.file] = (k + (m.name in killed), n_run + 1, e)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="run only mutants whose name contains one of these")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--equivalent", action="store_true", help="run the equivalent mutants too")
    ap.add_argument("--timeout", type=float, default=900.0, help="per mutant, s")
    ap.add_argument("-v", "--verbose", action="store_true", help="show pytest's output")
    args = ap.parse_args(argv)
    names = [m.name for m in MUTANTS]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SystemExit(f"mutants: duplicate names {sorted(dup)}")
    todo = [m for m in MUTANTS if not args.names or any(s in m.name for s in args.names)]
    if args.list:
        for m in todo:
            eq = f"  [equivalent: {m.equivalent}]" if m.equivalent else ""
            print(f"{m.name:30s} {m.file:40s} {' '.join(m.tests)}{eq}")
        return 0
    t_start = time.perf_counter()
    killed, survivors, errors, equivalent = 0, [], [], []
    killed_names: set = set()
    n = 0
    for m in todo:
        if m.equivalent and not args.equivalent:
            equivalent.append(m)
            print(f"  equivalent  {m.name}: {m.equivalent}", flush=True)
            continue
        t0 = time.perf_counter()
        result = _run(m, args.timeout, args.verbose)
        dt = time.perf_counter() - t0
        print(f"  {result.split(':')[0]:10s}  {m.name} ({m.file}, {dt:.0f} s)"
              + (f"\n      {result}" if result.startswith("ERROR") else ""), flush=True)
        if m.equivalent:
            equivalent.append(m)
            continue
        n += 1
        if result == "killed":
            killed += 1
            killed_names.add(m.name)
        elif result == "survived":
            survivors.append(m)
        else:
            errors.append((m, result))
    wall = time.perf_counter() - t_start
    for module, (k, n_run, e) in sorted(_per_module(todo, killed_names, equivalent).items()):
        print(f"  {module:36s} {k} of {n_run} killed ({e} equivalent)")
    for m in survivors:
        print(f"SURVIVED {m.name}: {m.file}: {m.snippet!r} -> {m.replacement!r} (tests: {' '.join(m.tests)})")
    for m, err in errors:
        print(f"ERROR {m.name}: {err}")
    print(f"wall time {wall:.0f} s")
    print(f"mutants: {killed} of {n} killed ({len(equivalent)} equivalent)")
    return 0 if killed == n else 1


if __name__ == "__main__":
    sys.exit(main())

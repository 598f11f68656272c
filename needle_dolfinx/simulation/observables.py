"""What a run records at each step: one row of :data:`COLUMNS` (2D) or :data:`COLUMNS_3D` (SI units).

More in docs/design.md, "Module notes", `needle_dolfinx.simulation.observables`.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["COLUMNS", "COLUMNS_3D", "BEAM_COLUMNS", "columns", "row"]

#: The columns of a time-series row, in order (SI units).
COLUMNS = ("t", "tip_depth", "contact_length", "n_regions", "friction_total", "friction_nc",
           "rel_velocity_probe", "bottom_force_x", "bottom_force_y", "kinetic_energy",
           "strain_energy", "dissipated_energy", "external_work", "regions_length",
           "constraint_residual", "solved",
           "needle_force", "contact_force", "cutting_force", "needle_force_lateral", "punctured",
           "needle_work", "cutting_work")
#: The columns in 3D: the bottom force has its z component (y is then across, z up).
COLUMNS_3D = COLUMNS[:9] + ("bottom_force_z",) + COLUMNS[9:]
#: The flexible needle's columns (needle.model = 'beam'), after the others: the tip's
#: position, its signed offset from the stage's straight line along b and its angle, m, rad.
BEAM_COLUMNS = ("tip_x", "tip_y", "tip_deflection", "tip_angle")


def columns(dim: int, flexible: bool = False) -> tuple:
    """The row's columns: :data:`COLUMNS` (2D) or :data:`COLUMNS_3D`, then :data:`BEAM_COLUMNS`
    (with ``tip_z`` in 3D) for a flexible needle."""
    base = COLUMNS if dim == 2 else COLUMNS_3D
    if not flexible:
        return base
    return base + (BEAM_COLUMNS if dim == 2 else BEAM_COLUMNS[:2] + ("tip_z",) + BEAM_COLUMNS[2:])


def row(dyn, needle, lcm, nc_block: int, probe_block: int, solved: bool, needle_work: float = 0.0) -> dict:
    """The time-series row of the current state.

    Args:
        dyn: the tissue integrator (time, energies, bottom reaction).
        needle: the needle (axis, motion).
        lcm: the LCM (band coordinates and state, chain, friction, shaft rows).
        nc_block: band block of N_C.
        probe_block: band block whose relative velocity is recorded (eq. 13).
        solved: whether the step was solved (not skipped at rest).
        needle_work: ∫ F v dt of the needle force so far, J (kept by the time loop).

    Returns:
        {column: value} for every name of :func:`columns` (dim, ``lcm.flexible``).
    """
    d, n = dyn, needle.n
    st = lcm.refresh_state()
    depth = needle.depth(d.t)
    l_c, v_axial = _tip_and_probe(lcm, needle, st.u, st.v, depth, nc_block, probe_block)
    fr = lcm.friction
    f_total = float(fr.forces.sum()) if fr is not None else 0.0
    e = d.energy
    f_contact, f_cut = lcm.contact_force(), lcm.cutting_force()
    out = {"t": d.t, "tip_depth": depth, "contact_length": l_c,
           "n_regions": len(lcm.chain),
           "friction_total": f_total,
           "friction_nc": fr.at_node(nc_block) if fr is not None else 0.0,  # the loads of the step just taken
           "rel_velocity_probe": v_axial - needle.speed(d.t),
           "bottom_force_x": float(d.reaction[0]), "bottom_force_y": float(d.reaction[1])}
    if len(n) == 3:  # in the columns' order (COLUMNS_3D)
        out["bottom_force_z"] = float(d.reaction[2])
    out.update({
           "kinetic_energy": e["kinetic"], "strain_energy": e["strain"],
           "dissipated_energy": e["dissipated"], "external_work": e["external_work"],
           "regions_length": float(fr.lengths.sum()) if fr is not None else 0.0,
           "constraint_residual": lcm.max_residual(), "solved": int(solved),
           # the tissue's axial force on the needle, positive resisting insertion
           "needle_force": f_contact + f_cut + f_total, "contact_force": f_contact,
           "cutting_force": f_cut, "needle_force_lateral": lcm.lateral_force(),
           "punctured": int(lcm.punctured), "needle_work": needle_work,
           "cutting_work": lcm.cutting.work if lcm.cutting is not None else 0.0})
    if lcm.flexible:
        tip = needle.tip_position()
        out.update(zip(("tip_x", "tip_y", "tip_z"), (float(c) for c in tip)))
        out["tip_deflection"], out["tip_angle"] = float(needle.tip_deflection()), float(needle.tip_angle())
    return out


def _tip_and_probe(lcm, needle, u, v, depth: float, b: int, p: int) -> tuple[float, float]:
    """(contact length l_c, Fig. 10a: |tip - N_C| while the tip is past N_C in the tissue;
    the probe's velocity along the axis), from the band's u and v."""
    n, o, X = needle.n, needle.origin, lcm.band.X
    inside = len(lcm.chain) > 0
    if len(n) == 2:  # scalar arithmetic: a 2D row costs a few µs
        dx = o[0] + depth * n[0] - X[b, 0] - u[2 * b]  # tip - N_C (current)
        dy = o[1] + depth * n[1] - X[b, 1] - u[2 * b + 1]
        l_c = math.hypot(dx, dy) if inside and dx * n[0] + dy * n[1] > 0 else 0.0
        return l_c, float(v[2 * p] * n[0] + v[2 * p + 1] * n[1])
    r = o + depth * n - X[b] - u[3 * b:3 * b + 3]
    l_c = float(np.sqrt(r @ r)) if inside and r @ n > 0 else 0.0
    return l_c, float(v[3 * p:3 * p + 3] @ n)

"""What a run records at each step: one row of :data:`COLUMNS` (2D) or :data:`COLUMNS_3D` (SI units).

The rows are what ``timeseries.csv`` holds (:mod:`needle_dolfinx.output`) and what
``Simulation.run(on_step=...)`` hands over. The friction columns are those of the step
just taken; ``contact_length`` is the paper's l_c of Fig. 10a, the distance from N_C to the
tip while the tip is past N_C along the needle. ``needle_force`` is the tissue's axial force
on the needle (positive resisting insertion), the sum of ``contact_force`` (the blunt tip's
footprint before puncture), ``cutting_force`` and ``friction_total``
(:mod:`needle_dolfinx.lcm.needle_force`).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["COLUMNS", "COLUMNS_3D", "row"]

#: The columns of a time-series row, in order (SI units).
COLUMNS = ("t", "tip_depth", "contact_length", "n_regions", "friction_total", "friction_nc",
           "rel_velocity_probe", "bottom_force_x", "bottom_force_y", "kinetic_energy",
           "strain_energy", "dissipated_energy", "external_work", "regions_length",
           "constraint_residual", "solved",
           "needle_force", "contact_force", "cutting_force", "needle_force_lateral", "punctured",
           "needle_work", "cutting_work")
#: The columns in 3D: the bottom force has its z component (y is then across, z up).
COLUMNS_3D = COLUMNS[:9] + ("bottom_force_z",) + COLUMNS[9:]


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
        {column: value} for every name of :data:`COLUMNS` (2D) or :data:`COLUMNS_3D` (3D).
    """
    if lcm.band.dim == 3:
        return _row_3d(dyn, needle, lcm, nc_block, probe_block, solved, needle_work)
    d, n = dyn, needle.n
    st = lcm.refresh_state()
    u, v = st.u, st.v
    X = lcm.band.X
    b, p = nc_block, probe_block
    inside = len(lcm.chain) > 0
    depth, o = needle.depth(d.t), needle.origin
    dx = o[0] + depth * n[0] - X[b, 0] - u[2 * b]  # tip - N_C (current)
    dy = o[1] + depth * n[1] - X[b, 1] - u[2 * b + 1]
    l_c = math.hypot(dx, dy) if inside and dx * n[0] + dy * n[1] > 0 else 0.0  # Fig. 10a
    fr = lcm.friction
    f_total = float(fr.forces.sum()) if fr is not None else 0.0
    f_nc = fr.at_node(b) if fr is not None else 0.0  # the loads of the step just taken
    vprobe = v[2 * p] * n[0] + v[2 * p + 1] * n[1] - needle.speed(d.t)
    e = d.energy
    f_contact, f_cut = lcm.contact_force(), lcm.cutting_force()
    return {"t": d.t, "tip_depth": depth, "contact_length": l_c,
            "n_regions": len(lcm.chain),
            "friction_total": f_total, "friction_nc": f_nc, "rel_velocity_probe": float(vprobe),
            "bottom_force_x": float(d.reaction[0]), "bottom_force_y": float(d.reaction[1]),
            "kinetic_energy": e["kinetic"], "strain_energy": e["strain"],
            "dissipated_energy": e["dissipated"], "external_work": e["external_work"],
            "regions_length": float(fr.lengths.sum()) if fr is not None else 0.0,
            "constraint_residual": lcm.max_residual(), "solved": int(solved),
            # the tissue's axial force on the needle, positive resisting insertion
            "needle_force": f_contact + f_cut + f_total, "contact_force": f_contact,
            "cutting_force": f_cut, "needle_force_lateral": lcm.lateral_force(),
            "punctured": int(lcm.punctured), "needle_work": needle_work,
            "cutting_work": lcm.cutting.work if lcm.cutting is not None else 0.0}


def _row_3d(dyn, needle, lcm, nc_block: int, probe_block: int, solved: bool,
            needle_work: float = 0.0) -> dict:
    """:func:`row` in 3D: the same quantities with three components (the lateral force is
    the magnitude of the shaft constraint's resultant normal to the axis)."""
    d, n = dyn, needle.n
    st = lcm.refresh_state()
    u, v = st.u, st.v
    b, p = nc_block, probe_block
    depth, o = needle.depth(d.t), needle.origin
    r = o + depth * n - lcm.band.X[b] - u[3 * b:3 * b + 3]  # tip - N_C (current)
    l_c = float(np.sqrt(r @ r)) if len(lcm.chain) > 0 and r @ n > 0 else 0.0  # Fig. 10a
    fr = lcm.friction
    e = d.energy
    f_total = float(fr.forces.sum()) if fr is not None else 0.0
    f_contact, f_cut = lcm.contact_force(), lcm.cutting_force()
    return {"t": d.t, "tip_depth": depth, "contact_length": l_c,
            "n_regions": len(lcm.chain),
            "friction_total": f_total,
            "friction_nc": fr.at_node(b) if fr is not None else 0.0,
            "rel_velocity_probe": float(v[3 * p:3 * p + 3] @ n) - needle.speed(d.t),
            "bottom_force_x": float(d.reaction[0]),
            "bottom_force_y": float(d.reaction[1]),
            "bottom_force_z": float(d.reaction[2]),
            "kinetic_energy": e["kinetic"],
            "strain_energy": e["strain"],
            "dissipated_energy": e["dissipated"], "external_work": e["external_work"],
            "regions_length": float(fr.lengths.sum()) if fr is not None else 0.0,
            "constraint_residual": lcm.max_residual(), "solved": int(solved),
            "needle_force": f_contact + f_cut + f_total, "contact_force": f_contact,
            "cutting_force": f_cut, "needle_force_lateral": lcm.lateral_force(),
            "punctured": int(lcm.punctured), "needle_work": needle_work,
            "cutting_work": lcm.cutting.work if lcm.cutting is not None else 0.0}

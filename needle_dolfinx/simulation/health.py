"""Run-time checks that turn a run whose result means nothing into a divergence.

More in docs/design.md, "Module notes", `needle_dolfinx.simulation.health`.
"""
from __future__ import annotations

import re

import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.beam.beam_needle import BeamNeedle
from needle_dolfinx.dynamics import NewtonStall
from needle_dolfinx.geometry.needle import PhasedMotion, TableMotion

__all__ = ["CHECK_EVERY", "OFF_BAND", "U_MAX", "V_MAX", "needle_speed", "meaningless", "lost_needle",
           "newton_failed", "singular", "motion_not_finite"]

#: Steps between two checks of :func:`meaningless` (it costs a pass over the nodes and,
#: under MPI, a reduction).
CHECK_EVERY = 10
#: Largest displacement of a node, in units of the block's smaller side.
U_MAX = 1.0
#: Largest node speed, in needle speeds (the motion's largest, :func:`needle_speed`).
V_MAX = 1000.0


def _where(sim) -> str:
    """The step just taken (a state found meaningless after it)."""
    return f"step {sim.dyn.steps} (t = {sim.dyn.t:.6g} s)"


def _attempted(sim) -> str:
    """The step that failed: the one after the last taken."""
    return f"step {sim.dyn.steps + 1} (t = {sim.dyn.t + sim.scheme.dt:.6g} s)"


#: The step an integrator's own message starts with (dropped: the line names it once).
_STEP_PREFIX = re.compile(r"^step \d+ \(t = [^)]*\): ")


#: The likely cause named for each of the needle's forces on the tissue; the largest the
#: scene can apply is blamed (:func:`_cause`).
CAUSES = {
    "friction": "a friction force too large for the tissue's stiffness (friction.K against tissue.E)",
    "cutting": "a cutting force too large for the tissue's stiffness (cutting.force or layers.cutting_force "
               "against tissue.E)",
    "contact": "a puncture force too large for the tissue's stiffness (puncture.force or "
               "layers.puncture_force against tissue.E)",
}


def _cause(sim) -> str:
    fr = sim.friction
    if fr is not None and not sim.lcm.implicit:
        return (f"the friction law '{fr.law.name}' evaluated explicitly with time.dt = {sim.scheme.dt:g} s "
                f"(try friction.implicit = true or a smaller time.dt)")
    forces = _force_scales(sim) if sim.scene is not None else {
        "friction": float(np.abs(fr.forces).sum()) if fr is not None else 0.0,
        "cutting": abs(sim.lcm.cutting_force()), "contact": abs(sim.lcm.contact_force())}
    finite = {k: v for k, v in forces.items() if np.isfinite(v)}
    return CAUSES[max(finite, key=finite.__getitem__) if finite and max(finite.values()) > 0 else "friction"]


def _force_scales(sim) -> dict:
    """The largest force of each kind the scene can put on the tissue, N: friction (its
    law's force per length over the needle's deepest depth; per layer with [layers]), the
    cutting force and the puncture force (a blow-up shows steps after the force that caused
    it, so the scene's values are compared, not the forces at the failing step)."""
    sc = sim.scene
    f, lay = sc["friction"], sc.get("layers", {})
    per_length = {"sign": f["K"], "tanh": f["K"], "karnopp": max(f["C"], f["D"]),
                  "none": 0.0}[f["law"]]
    per_length = max([per_length] + list(lay.get("K") or [])) * max([1.0] + list(lay.get("friction_scale") or []))
    depth = max(float(sim.needle.max_depth), 0.0)
    return {"friction": per_length * depth,
            "cutting": max([sc["cutting"]["force"]] + list(lay.get("cutting_force") or [])),
            "contact": max([sc["puncture"]["force"]] + list(lay.get("puncture_force") or []))}


def needle_speed(motion, t_end: float) -> float:
    """The largest |speed| of a needle motion up to ``t_end``, m/s (at least 1e-6): its
    phases' or its table's segments' exactly, another motion object's sampled at 1001 times."""
    if isinstance(motion, PhasedMotion):
        speed = max((abs(p.velocity) for p in motion.phases), default=0.0)
    elif isinstance(motion, TableMotion):
        slopes = np.diff(motion.depths) / np.diff(motion.times)
        speed = float(np.abs(slopes[motion.times[:-1] < t_end]).max(initial=0.0))
    else:
        speed = max(abs(motion.speed(t)) for t in np.linspace(0.0, t_end, 1001))
    return max(float(speed), 1e-6)


def _scales(sim) -> tuple[float, float]:
    """(the block's smaller side, m; the needle's largest speed, m/s). The side is the
    scene's, or for a simulation built from objects the mesh's extent; the speed is the
    motion's that drives the needle (a table or a motion object given to the builder
    replaces the scene's phases, so motion.speed may not be the needle's)."""
    speed = needle_speed(sim.needle.motion, sim.t_end)
    if sim.scene is not None:
        m = sim.scene["mesh"]
        return min(m["width"], m["height"]), speed
    x = sim.V.mesh.geometry.x[:, :2]
    lo, hi = x.min(axis=0), x.max(axis=0)
    if sim.comm.size > 1:
        lo, hi = sim.comm.allreduce(lo, op=MPI.MIN), sim.comm.allreduce(hi, op=MPI.MAX)
    return float((hi - lo).min()), speed


def meaningless(sim) -> str | None:
    """Why the current state means nothing, or None (collective: every rank calls it).

    Args:
        sim: the simulation after a step.

    Returns:
        One line naming the step, what is wrong and the likely cause; None if the state
        is within :data:`U_MAX` block sizes and :data:`V_MAX` needle speeds.
    """
    size, speed = _scales(sim)
    um, vm = sim.dyn.max_norms()
    if um > U_MAX * size:
        return (f"{_where(sim)}: a node moved {um:.3g} m, more than the block ({size:g} m); "
                f"likely cause: {_cause(sim)}")
    if vm > V_MAX * speed:
        return (f"{_where(sim)}: a node moves at {vm:.3g} m/s, {vm / speed:.3g} times the needle's "
                f"speed; likely cause: {_cause(sim)}")
    return None


#: The fraction of the band's half-width beyond which a bending needle whose line leaves
#: the band is said to have left it (its tip that far off the straight line), rather than
#: the tissue to have moved off the line.
OFF_BAND = 0.5


def lost_needle(sim, err: Exception) -> str:
    """The line for a needle line that left the tissue's band mesh during the run: for a
    flexible needle whose tip is over :data:`OFF_BAND` of the band's half-width off the
    straight line, the band too narrow for the path it bends along."""
    off, width = _tip_offset(sim), sim.lcm.band.width
    if off is not None and off > OFF_BAND * width:
        return (f"{_attempted(sim)}: the bending needle's path left the band the LCM tracks ({err}): its "
                f"tip is {off * 1e3:.3g} mm off the straight line, the band's half-width "
                f"{width * 1e3:.3g} mm; likely cause: lcm.band_width too narrow for the path "
                f"(widen it, and mesh.h_path over it)")
    return (f"{_attempted(sim)}: the tissue moved off the needle line ({err}); likely cause: "
            f"{_cause(sim)}, or a needle too close to the surface (needle.angle_deg = "
            f"{sim.needle.angle_deg:g})")


def _tip_offset(sim) -> float | None:
    """A flexible needle's tip distance from the straight line the stage holds, m (None:
    a rigid needle, which is on that line)."""
    nd = sim.needle
    if not isinstance(nd, BeamNeedle):
        return None
    rel = nd.tip_position() - nd.origin
    return float(np.linalg.norm(rel - (rel @ nd.n) * nd.n))


def folded_cells(V, disp: np.ndarray) -> int:
    """Cells that the displacement ``disp`` (local array, owned + ghosts) folds,
    det(I + ∇u) <= 0 on the cell's vertices (the P1 part of any degree), summed over the
    processes."""
    msh = V.mesh
    tdim, bs = msh.topology.dim, V.dofmap.index_map_bs
    dofs = compat.dofmap_array(V)[:, :tdim + 1]
    cells = msh.topology.index_map(tdim).size_local
    X = msh.geometry.x[compat.geometry_dofmap(msh)[:cells, :tdim + 1], :tdim]
    U = disp.reshape(-1, bs)[dofs[:cells], :tdim]
    D0, D1 = X[:, 1:] - X[:, :1], (X + U)[:, 1:] - (X + U)[:, :1]
    folded = int(np.count_nonzero(np.linalg.det(D1) * np.sign(np.linalg.det(D0)) <= 0.0))
    return int(msh.comm.allreduce(folded, op=MPI.SUM))


def _just_punctured(sim) -> bool:
    ct = sim.lcm.contact
    return ct is not None and ct.puncture_step is not None and sim.dyn.steps - ct.puncture_step <= 1


def newton_failed(sim, err: Exception, iterate: np.ndarray | None = None, smoothed: float | None = None) -> str:
    """The line for a Newton iteration that did not converge (``iterate``: the failed
    iterate's displacement, to count the cells it folds; ``smoothed``: the v_s of the tanh
    law the stalled step was tried again with, if it was)."""
    folded = folded_cells(sim.dyn.V, iterate) if iterate is not None else 0
    indefinite = isinstance(err, np.linalg.LinAlgError)  # the needle's local system's Cholesky
    where = f"{_attempted(sim)}: " + (f"Newton stopped ({err})" if indefinite else _STEP_PREFIX.sub("", str(err)))
    punctured = _just_punctured(sim)
    if folded or indefinite or punctured:
        what = [f"its iterate folds {folded} cell{'s' * (folded != 1)} (det F <= 0)"] if folded else []
        what += ["the tissue's tangent at an iterate is not positive definite"] if indefinite else []
        after = (" in the step after the puncture, which releases in one step the tissue the tip held "
                 "compressed" if punctured else "")
        dt = ("a smaller time.dt does not help (the released state fails at Δt/4 too); " if after
              else "try a smaller time.dt, or ")
        return (f"{where}; {' and '.join(what) or 'the iterations diverged'}{after}: a nonlinear tissue "
                f"cannot follow it; {dt}a linear tissue model (kelvin-voigt, zener) runs such a scene")
    law = sim.scene["friction"]["law"] if sim.scene is not None else None
    if smoothed is not None:
        return (f"{where}; likely cause: a region of the needle switching between stick and slip at every "
                f"iteration (friction.law = '{law}'), and the step tried again with the tanh law (v_s = "
                f"{smoothed:g} m/s) did not converge either: try friction.law = \"tanh\" for the whole run; "
                f"or {_cause(sim)}")
    if law in ("sign", "karnopp") and isinstance(err, NewtonStall):
        # measured: paper_axisym.toml in Ogden tissue stalls so at any Δt, and runs through with tanh
        return (f"{where}; likely cause: a region of the needle switching between stick and slip at every "
                f"iteration (friction.law = '{law}'), which a smaller time.dt does not cure: the smooth "
                f"friction.law = \"tanh\" avoids it; or {_cause(sim)}")
    return f"{where}; likely cause: a step too large for the nonlinear tissue (try a smaller time.dt) or {_cause(sim)}"


def singular(sim, err: Exception) -> str:
    """The line for a local system (the regions' dense Schur matrix) that is not positive
    definite: its columns are solves with the tissue's factorized matrix, which have lost
    every digit when that matrix is ill-conditioned."""
    t = sim.scene["tissue"] if sim.scene is not None else {}
    nu, nu_vis = t.get("nu"), t.get("nu_vis")
    return (f"{_attempted(sim)}: the local system of the needle's regions is singular ({err}); likely "
            f"cause: an ill-conditioned tissue matrix (tissue.nu = {nu!r}, tissue.nu_vis = "
            f"{nu_vis!r}: near 0.5 or -1 the stiffness has no digits left; or tissue.E against "
            f"tissue.rho * mesh.h^2 / time.dt^2), or {_cause(sim)}")


def motion_not_finite(sim, t: float, depth: float) -> str:
    """The line for a needle motion whose depth at ``t`` is not a finite number."""
    return (f"step {sim.dyn.steps + 1} (t = {t:.6g} s): the needle's motion gives the tip depth {depth!r}, "
            f"not a finite number; likely cause: the motion object ({type(sim.needle.motion).__name__}) "
            f"returns NaN or an infinity")

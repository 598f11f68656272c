"""Numerical stability stress tests: the small scene over wide ranges of its parameters.

For every case and friction law: the run must stay finite; the tissue's energy
K + U must stay below the external work W (the rest is dissipated, D >= 0); the friction
chatter during the hold, max |F_{n+1} - 2 F_n + F_{n-1}| / (2 K l_c), is measured: the
second difference ignores a smooth change of the force and is 2 for a full sign flip every
step, 0 for a steady stick force.
"""
from __future__ import annotations

import numpy as np

from benchmarks.common import small_scene
from needle_dolfinx.simulation import DivergenceError, Simulation

LAWS = ("sign", "tanh", "karnopp")


def cases(reduced: bool = False) -> list[tuple[str, dict]]:
    """(label, overrides) pairs; ``reduced`` keeps the extremes only."""
    out = []
    for dt in ((1e-3, 50e-3) if reduced else (1e-3, 5e-3, 20e-3, 50e-3)):
        out.append((f"dt={dt * 1e3:g}ms", {"time": {"dt": dt}}))
    for r in ((0.0, 1.0) if reduced else (0.0, 0.5, 0.9, 1.0)):
        out.append((f"rho_inf={r:g}", {"time": {"rho_inf": r}}))
    for nu in ((0.49,) if reduced else (0.45, 0.49)):
        out.append((f"nu={nu:g}", {"tissue": {"nu": nu, "nu_vis": nu}}))
        # the locking remedy: P2 (tests/test_locking.py shows that P1 locks there)
        out.append((f"nu={nu:g},P2", {"tissue": {"nu": nu, "nu_vis": nu}, "mesh": {"degree": 2}}))
    for E in ((1e3, 1e6) if reduced else (1e3, 2e4, 1e6)):
        out.append((f"E={E:g}Pa", {"tissue": {"E": E}}))
    for v in ((0.2,) if reduced else (1e-3, 0.02, 0.2)):
        t_in = 0.01 / v
        out.append((f"speed={v * 1e3:g}mm/s", {"motion": {"speed": v, "t_insert": t_in, "t_retract": t_in},
                                             "time": {"t_end": 2 * t_in + 1.0, "dt": min(5e-3, t_in / 20)}}))
    for a in ((30.0,) if reduced else (30.0, 45.0, 60.0, 90.0)):
        out.append((f"angle={a:g}deg", {"needle": {"angle_deg": a}}))
    for K in ((0.5, 500.0) if reduced else (0.5, 5.0, 50.0, 500.0)):
        out.append((f"K={K:g}N/m", {"friction": {"K": K, "C": 0.8 * K, "D": K}}))
    return out


def _merge(a: dict, b: dict) -> dict:
    out = {k: dict(v) for k, v in a.items()}
    for k, v in b.items():
        out.setdefault(k, {}).update(v)
    return out


def run_case(overrides: dict, law: str, implicit: bool = True) -> dict:
    """One stress run; returns its metrics."""
    sc = small_scene(**_merge(overrides, {"friction": {"law": law, "implicit": implicit}}))
    sim = Simulation.from_scene(sc)
    m = sc["motion"]
    t_hold = (m["t_insert"] + 0.02, m["t_insert"] + m["t_hold"] - 0.02)
    K = {"sign": sc["friction"]["K"], "tanh": sc["friction"]["K"], "karnopp": sc["friction"]["D"]}[law]
    energy_excess, f_hold, lc_hold, status = -np.inf, [], [], "ok"
    w_max = 0.0
    try:
        for _ in range(sim.n_steps):
            solved = sim.step()
            r = sim.observables(solved)
            e = sim.dyn.energy
            w_max = max(w_max, abs(e["external_work"]))
            energy_excess = max(energy_excess, e["kinetic"] + e["strain"] - e["external_work"])
            if t_hold[0] < r["t"] < t_hold[1]:
                f_hold.append(r["friction_total"])
                lc_hold.append(r["regions_length"])
    except DivergenceError as err:
        status = f"diverged: {err}"
    u_max, v_max = sim.dyn.max_norms()
    finite = bool(np.isfinite(u_max) and np.isfinite(v_max))
    chatter = 0.0
    if len(f_hold) > 2 and np.mean(lc_hold) > 0:
        chatter = float(np.abs(np.diff(f_hold, 2)).max() / (2.0 * K * np.mean(lc_hold)))
    return {"law": law, "implicit": implicit, "status": status, "finite": finite,
            "energy_excess_rel": energy_excess / w_max if w_max > 0 else 0.0,
            "chatter": chatter, "u_end": u_max, "steps": sim.n_steps, "skipped": sim.skipped}


def stability(reduced: bool = False, progress=None) -> list[dict]:
    """Every case for every law (implicit), plus the explicit laws on the default case."""
    out = []
    for label, ov in cases(reduced):
        for law in LAWS:
            res = run_case(ov, law)
            res["case"] = label
            out.append(res)
            if progress:
                progress()
    for law in LAWS:
        res = run_case({}, law, implicit=False)
        res["case"] = "default, explicit friction"
        out.append(res)
    return out

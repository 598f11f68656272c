"""Work-precision: error of the paper scene against a fine reference versus wall time.

Errors, relative, against the reference run (stated in bench.json):
- bottom_force_y(t) and friction_total(t): L2 in time over the whole run, the reference
  interpolated linearly at the coarse run's times;
- the same away from the motion's switches (``*_smooth``: ±25 ms around contact, end of
  insertion, end of hold and the tip leaving the tissue left out). At a switch the
  friction jumps (Coulomb: the tissue sticks the moment the needle stops), and a jump J
  sampled every Δt adds ~ J (Δt / T)^{1/2} to the L2 error whatever the solution's accuracy:
  with the jumps of the paper scene, ~1 % at Δt = 1 ms. Away from them the errors show
  how the solution converges;
- displacement at t = 2 s (end of insertion): discrete L2 over a 60 x 60 grid of points.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import grid_points, paper_scene, timed_run
from needle_dolfinx.plotting import phase_times
from needle_dolfinx.simulation import Simulation


def _run(h: float, dt: float, t_end: float, points: np.ndarray, t_sample: float) -> dict:
    sim = Simulation.from_scene(paper_scene(mesh={"h": h}, time={"dt": dt, "t_end": t_end}))
    res = timed_run(sim, keep_rows=True, sample_at=t_sample, points=points)
    rows = res["rows"]
    return {"t": np.array([r["t"] for r in rows]),
            "bottom_force_y": np.array([r["bottom_force_y"] for r in rows]),
            "friction_total": np.array([r["friction_total"] for r in rows]),
            "u": res["u_sample"], "wall_s": res["wall_s"], "dofs": sim.dofs}


#: Half-width of the windows left out around the switches for the ``*_smooth`` errors, s.
SWITCH_WINDOW = 0.025


def _l2_time(t, f, t_ref, f_ref, keep=None) -> float:
    ref = np.interp(t, t_ref, f_ref)
    w = np.ones_like(t) if keep is None else keep.astype(float)
    den = np.trapz(w * ref ** 2, t)
    return float(np.sqrt(np.trapz(w * (f - ref) ** 2, t) / den)) if den > 0 else float("nan")


def _away_from_switches(t: np.ndarray) -> np.ndarray:
    scene = paper_scene()
    ph = phase_times(scene["motion"], scene["needle"]["depth0"])
    switches = [ph[k] for k in ("contact", "insert", "hold", "out")]
    return np.all([np.abs(t - ts) > SWITCH_WINDOW for ts in switches], axis=0)


def _rate(x, e) -> float:
    x, e = np.asarray(x, float), np.asarray(e, float)
    ok = np.isfinite(e) & (e > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(e[ok]), 1)[0])


def reference(h_ref: float, dt_ref: float, t_end: float, t_sample: float = 2.0,
              cache: Path | None = None) -> dict:
    """The fine run, read from ``cache`` (an .npz) if it holds this very reference."""
    key = np.array([h_ref, dt_ref, t_end, t_sample])
    if cache is not None and Path(cache).is_file():
        with np.load(cache) as z:
            if np.array_equal(z["key"], key):
                return {k: (z[k] if z[k].ndim else z[k].item()) for k in z.files if k != "key"}
    ref = _run(h_ref, dt_ref, t_end, grid_points(0.08, 0.08), t_sample)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        from needle_dolfinx.output import replacing
        with replacing(Path(cache)) as tmp:
            np.savez(tmp, key=key, **ref)
    return ref


def work_precision(hs, dts, h_ref: float, dt_ref: float, t_end: float = 8.0,
                   t_sample: float = 2.0, progress=None, cache: Path | None = None) -> dict:
    """The error table, the reference (cached in ``cache`` if given) and the observed rates."""
    points = grid_points(0.08, 0.08)
    ref = reference(h_ref, dt_ref, t_end, t_sample, cache)
    table = []
    for h in hs:
        for dt in dts:
            r = _run(h, dt, t_end, points, t_sample)
            du = r["u"] - ref["u"]
            row = {"h": h, "dt": dt, "dofs": r["dofs"], "wall_s": r["wall_s"],
                   "err_u_t2": float(np.sqrt((du ** 2).sum() / (ref["u"] ** 2).sum()))}
            keep = _away_from_switches(r["t"])
            for key in ("bottom_force_y", "friction_total"):
                row[f"err_{key}"] = _l2_time(r["t"], r[key], ref["t"], ref[key])
                row[f"err_{key}_smooth"] = _l2_time(r["t"], r[key], ref["t"], ref[key], keep)
            table.append(row)
            if progress:
                progress()
    rates = {}
    for key in ("err_bottom_force_y", "err_friction_total", "err_bottom_force_y_smooth",
                "err_friction_total_smooth", "err_u_t2"):
        dt_min, h_min = min(dts), min(hs)
        rh = [(e["h"], e[key]) for e in table if e["dt"] == dt_min]
        rt = [(e["dt"], e[key]) for e in table if e["h"] == h_min]
        rates[key] = {"in_h_at_smallest_dt": _rate(*zip(*rh)) if len(rh) > 1 else None,
                      "in_dt_at_smallest_h": _rate(*zip(*rt)) if len(rt) > 1 else None}
    return {"reference": {"h": h_ref, "dt": dt_ref, "dofs": ref["dofs"], "wall_s": ref["wall_s"],
                          "kind": "fine run (not Richardson)"},
            "switch_window_s": SWITCH_WINDOW,
            "t_end": t_end, "table": table, "observed_rates": rates}

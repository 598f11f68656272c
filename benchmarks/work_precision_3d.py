"""Work-precision of the 3D scene: error against a fine reference versus wall time.

``paper3d.toml`` (field output off) on a grid of mesh sizes along the path (``mesh.h_path``;
``mesh.h`` far from it as the scene has it) and time steps, each run to ``t_end``, against a
fine run (smaller ``h_path`` and Δt, stated in the result). Errors, relative, as in 2D
(:mod:`benchmarks.work_precision`):

- ``needle_force(t)``, ``bottom_force_z(t)`` and ``friction_total(t)``: L2 in time, the
  reference interpolated linearly at the coarse run's times;
- the same away from the motion's switches (``*_smooth``: ±25 ms around contact and the
  end of insertion (and the later switches if ``t_end`` reaches them) left out, where a
  Coulomb jump sampled every Δt adds an error of its own);
- displacement at ``t_sample`` (default: the end of insertion) at probe points in the
  needle's axis plane around the path (:func:`probe_points`): discrete L2.
"""
from __future__ import annotations

import time

import numpy as np

from benchmarks.work_precision import SWITCH_WINDOW, _l2_time, _rate
from needle_dolfinx import compat
from needle_dolfinx.plotting import phase_times
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation

__all__ = ["KEYS", "probe_points", "work_precision_3d"]

#: The time series whose errors are reported.
KEYS = ("needle_force", "bottom_force_z", "friction_total")


def _scene(h_path: float, dt: float, t_end: float):
    return load("paper3d.toml", [f"mesh.h_path={h_path!r}", f"time.dt={dt!r}", f"time.t_end={t_end!r}",
                                 "output.interval=0", "output.figures=false"])


def probe_points(scene, n: int = 6) -> np.ndarray:
    """(n*n, 3) points of the plane x = x_contact (the vertical needle's axis plane, z up)
    within ±10 mm of the axis and 2-30 mm below the top face, where the tissue moves most."""
    m = scene["mesh"]
    ys = m["y_contact"] + np.linspace(-0.01, 0.01, n)
    zs = m["height"] - np.linspace(0.002, 0.03, n)
    Y, Z = np.meshgrid(ys, zs)
    return np.column_stack([np.full(Y.size, m["x_contact"]), Y.ravel(), Z.ravel()])


def _sample(sim: Simulation, pts: np.ndarray) -> np.ndarray:
    msh = sim.V.mesh
    tree = compat.bb_tree(msh, msh.topology.dim)
    hits = compat.colliding_cells(msh, tree, pts)
    cells = np.array([hits.links(i)[0] for i in range(len(pts))], dtype=np.int32)
    return sim.dyn.u.eval(pts, cells)


def _run_sampled(h_path: float, dt: float, t_end: float, t_sample: float) -> dict:
    """One run; u at the probe points when the run passes ``t_sample``."""
    scene = _scene(h_path, dt, t_end)
    sim = Simulation.from_scene(scene)
    pts = probe_points(scene)
    rows, u = [], None
    t0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(sim.n_steps):
        rows.append(sim.observables(sim.step()))
        if u is None and sim.dyn.t >= t_sample - 1e-12:
            t1, c1 = time.perf_counter(), time.thread_time()
            u = _sample(sim, pts)
            t0 += time.perf_counter() - t1  # the sampling is not the run's work
            c0 += time.thread_time() - c1
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    out = {"t": np.array([r["t"] for r in rows]), "wall_s": wall, "cpu_s": cpu, "dofs": sim.dofs,
           "tetrahedra": int(sim.V.mesh.topology.index_map(3).size_global), "u": u}
    for key in KEYS:
        out[key] = np.array([r[key] for r in rows])
    return out


def _away_from_switches(t: np.ndarray, scene) -> np.ndarray:
    ph = phase_times(scene["motion"], scene["needle"]["depth0"])
    switches = [ph[k] for k in ("contact", "insert", "hold", "out") if k in ph]
    return np.all([np.abs(t - ts) > SWITCH_WINDOW for ts in switches], axis=0)


def work_precision_3d(h_paths, dts, h_ref: float, dt_ref: float, t_end: float = 2.5,
                      t_sample: float = 2.0, progress=None) -> dict:
    """The error table of paper3d.toml against a fine run, and the observed rates.

    Args:
        h_paths: mesh sizes along the needle path, m.
        dts: time steps, s.
        h_ref, dt_ref: the reference run's.
        t_end: end of every run, s (2.5 s: the insertion and the start of the hold).
        t_sample: time of the displacement sample, s.
    """
    scene = _scene(h_ref, dt_ref, t_end)
    ref = _run_sampled(h_ref, dt_ref, t_end, t_sample)
    table = []
    for h in h_paths:
        for dt in dts:
            r = _run_sampled(h, dt, t_end, t_sample)
            du = r["u"] - ref["u"]
            row = {"h_path": h, "dt": dt, "dofs": r["dofs"], "tetrahedra": r["tetrahedra"],
                   "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
                   "err_u": float(np.sqrt((du ** 2).sum() / (ref["u"] ** 2).sum()))}
            keep = _away_from_switches(r["t"], scene)
            for key in KEYS:
                row[f"err_{key}"] = _l2_time(r["t"], r[key], ref["t"], ref[key])
                row[f"err_{key}_smooth"] = _l2_time(r["t"], r[key], ref["t"], ref[key], keep)
            table.append(row)
            if progress:
                progress()
    rates = {}
    for key in [f"err_{k}" for k in KEYS] + [f"err_{k}_smooth" for k in KEYS] + ["err_u"]:
        dt_min, h_min = min(dts), min(h_paths)
        rh = [(e["h_path"], e[key]) for e in table if e["dt"] == dt_min]
        rt = [(e["dt"], e[key]) for e in table if e["h_path"] == h_min]
        rates[key] = {"in_h_path_at_smallest_dt": _rate(*zip(*rh)) if len(rh) > 1 else None,
                      "in_dt_at_smallest_h_path": _rate(*zip(*rt)) if len(rt) > 1 else None}
    return {"scene": "paper3d.toml",
            "reference": {"h_path": h_ref, "dt": dt_ref, "dofs": ref["dofs"], "tetrahedra": ref["tetrahedra"],
                          "wall_s": ref["wall_s"], "cpu_s": ref["cpu_s"], "kind": "fine run (not Richardson)"},
            "switch_window_s": SWITCH_WINDOW, "t_end": t_end, "t_sample": t_sample,
            "probe_points": len(probe_points(scene)), "table": table, "observed_rates": rates}


def plot(wp: dict, path) -> None:
    """The work-precision figure: error against the run's CPU time per Δt (on a shared
    machine its wall time measures the other processes too), labels h_path in mm."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [(f"err_{k}", t) for k, t in zip(KEYS, ("needle force", "bottom force $F_z(t)$", "total friction"))]
    keys.append(("err_u", f"displacement at t = {wp['t_sample']:g} s"))
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 4))
    for ax, (key, title) in zip(axes, keys):
        for i, dt in enumerate(sorted({e["dt"] for e in wp["table"]})):
            rows = sorted((e for e in wp["table"] if e["dt"] == dt), key=lambda e: e["cpu_s"])
            ax.loglog([e["cpu_s"] for e in rows], [e[key] for e in rows], "o-", color=f"C{i}",
                      label=f"Δt = {dt * 1e3:g} ms")
            if key + "_smooth" in rows[0]:
                ax.loglog([e["cpu_s"] for e in rows], [e[key + "_smooth"] for e in rows], "s--",
                          color=f"C{i}", ms=3, alpha=0.7, label="away from switches" if i == 0 else None)
            for e in rows:
                ax.annotate(f"{e['h_path'] * 1e3:g}", (e["cpu_s"], e[key]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("CPU time of the run (s)")
        ax.set_ylabel("relative L2 error")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    ref = wp["reference"]
    fig.suptitle(f"Work-precision, paper3d.toml to t = {wp['t_end']:g} s (labels: h_path in mm; reference "
                 f"h_path = {ref['h_path'] * 1e3:g} mm, Δt = {ref['dt'] * 1e3:g} ms, {ref['tetrahedra']} tets)")
    fig.tight_layout()
    from needle_dolfinx.output import replacing
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)

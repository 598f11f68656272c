"""``needle-dolfinx bench``: measure speed and accuracy, write bench.json and plots.

Run from a source checkout (the CLI finds this folder). ``--quick`` runs a reduced grid
in a few minutes and fills the same keys as the full run.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

import per_step as ps
import solvers as sv
import stability as st
import work_precision as wp

import dolfinx
import needle_dolfinx

#: What each mode measures.
PLANS = {
    "quick": {"per_step_h": 1e-3, "per_step_t_end": 2.5, "solver_hs": (4e-3, 2e-3, 1e-3),
              "wp_hs": (4e-3, 2e-3), "wp_dts": (4e-3, 2e-3), "wp_ref": (1e-3, 1e-3), "wp_t_end": 4.0,
              "stability_reduced": True},
    "full": {"per_step_h": 1e-3, "per_step_t_end": None, "solver_hs": (4e-3, 2e-3, 1e-3, 0.5e-3),
             "wp_hs": (4e-3, 2e-3, 1e-3, 0.5e-3), "wp_dts": (4e-3, 2e-3, 1e-3, 0.5e-3),
             "wp_ref": (0.25e-3, 0.25e-3), "wp_t_end": 8.0, "stability_reduced": False},
}


def _machine() -> dict:
    return {"python": platform.python_version(), "platform": platform.platform(),
            "processor": platform.processor(), "cores": os.cpu_count(),
            "needle_dolfinx": needle_dolfinx.__version__, "dolfinx": dolfinx.__version__}


def run(out: Path, quick: bool = False, progress=None) -> dict:
    """Run the benchmarks into ``out`` (bench.json and PNGs); returns the results."""
    plan = PLANS["quick" if quick else "full"]
    out.mkdir(parents=True, exist_ok=True)
    tick = progress or (lambda *a: None)
    res: dict = {"mode": "quick" if quick else "full", "machine": _machine(), "plan": plan}
    t0 = time.perf_counter()

    tick("per-step cost, h = 1 mm")
    res["per_step"] = ps.per_step(plan["per_step_h"], t_end=plan["per_step_t_end"])
    res["per_step_h2mm"] = ps.per_step(2e-3, t_end=plan["per_step_t_end"])
    tick("paper scene, h = 2 mm, dt = 1 ms")
    res["paper_scene"] = ps.paper_rate(2e-3, 1e-3)
    res["factorizations"] = res["paper_scene"]["factorizations"]
    res["skipped_steps"] = res["paper_scene"]["skipped_steps"]
    tick("solvers")
    res["solvers"] = sv.solver_table(plan["solver_hs"])
    tick("work-precision")
    h_ref, dt_ref = plan["wp_ref"]
    res["work_precision"] = wp.work_precision(plan["wp_hs"], plan["wp_dts"], h_ref, dt_ref,
                                              t_end=plan["wp_t_end"])
    tick("stability")
    stab = st.stability(reduced=plan["stability_reduced"])
    res["stability"] = {
        "runs": stab,
        "all_finite": all(r["finite"] and r["status"] == "ok" for r in stab),
        "max_energy_excess_rel": max(r["energy_excess_rel"] for r in stab),
        "max_chatter_implicit": max(r["chatter"] for r in stab if r["implicit"]),
        "max_chatter_explicit": max(r["chatter"] for r in stab if not r["implicit"]),
    }
    res["wall_s"] = time.perf_counter() - t0
    (out / "bench.json").write_text(json.dumps(res, indent=1, default=float))
    plots(res, out)
    return res


def plots(res: dict, out: Path) -> None:
    """work_precision.png, per_step.png, solvers.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wpres = res["work_precision"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, key, title in zip(axes, ("err_bottom_force_y", "err_friction_total", "err_u_t2"),
                              ("bottom force $F_y(t)$", "total friction $F(t)$", "displacement at t = 2 s")):
        for dt in sorted({e["dt"] for e in wpres["table"]}):
            rows = sorted((e for e in wpres["table"] if e["dt"] == dt), key=lambda e: e["wall_s"])
            ax.loglog([e["wall_s"] for e in rows], [e[key] for e in rows], "o-", label=f"Δt = {dt * 1e3:g} ms")
            for e in rows:
                ax.annotate(f"{e['h'] * 1e3:g}", (e["wall_s"], e[key]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("relative L2 error")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    ref = wpres["reference"]
    fig.suptitle(f"Work-precision, paper scene (labels: h in mm; reference h = {ref['h'] * 1e3:g} mm, "
                 f"Δt = {ref['dt'] * 1e3:g} ms)")
    fig.tight_layout()
    fig.savefig(out / "work_precision.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for i, key in enumerate(("per_step_h2mm", "per_step")):
        p = res[key]
        bottom = 0.0
        for part, color in zip(("lcm", "rhs", "solve", "update", "output"),
                               ("C3", "C1", "C0", "C2", "C7")):
            val = p["median_parts_s"][part] * 1e3
            ax.bar(i, val, bottom=bottom, color=color, label=part if i == 0 else None)
            bottom += val
        ax.plot([i - 0.4, i + 0.4], [p["bare_solve_s"] * 1e3] * 2, "k--",
                label="bare solve" if i == 0 else None)
    ax.set_xticks([0, 1], [f"h = 2 mm\n{res['per_step_h2mm']['dofs']} dofs",
                           f"h = 1 mm\n{res['per_step']['dofs']} dofs"])
    ax.set_ylabel("median time per step (ms)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "per_step.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for kind in sorted({r["kind"] for r in res["solvers"]}):
        rows = [r for r in res["solvers"] if r["kind"] == kind]
        ax.loglog([r["dofs"] for r in rows], [r["solve_s"] * 1e3 for r in rows], "o-", label=kind)
    ax.set_xlabel("dofs")
    ax.set_ylabel("solve time (ms)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "solvers.png", dpi=120)
    plt.close(fig)

"""``needle-dolfinx bench``: measure speed and accuracy, write bench.json and plots.

Run from a source checkout (the CLI finds this folder). ``--quick`` runs a reduced grid
in a few minutes and fills the same keys as the full run.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import bench3d as b3
from benchmarks import needle_force as nf
from benchmarks import parity as pa
from benchmarks import per_step as ps
from benchmarks import solvers as sv
from benchmarks import stability as st
from benchmarks import work_precision as wp
from benchmarks import work_precision_3d as wp3
from benchmarks.common import mpi_env

import dolfinx
import needle_dolfinx

#: What each mode measures.
PLANS = {
    "quick": {"per_step_h": 1e-3, "per_step_t_end": 2.5, "per_step_h05mm": False, "solver_hs": (4e-3, 2e-3, 1e-3),
              "wp_hs": (4e-3, 2e-3), "wp_dts": (4e-3, 2e-3), "wp_ref": (1e-3, 1e-3), "wp_t_end": 4.0,
              "stability_reduced": True, "scaling_hs": (1e-3, 0.5e-3), "scaling_t_end": 0.3,
              "parity_scenes": ("fast.toml",), "parity_ranks": (2,),
              "wp3_h_paths": (3e-3, 2e-3), "wp3_dts": (4e-3, 2e-3), "wp3_ref": (1.5e-3, 1e-3), "wp3_t_end": 2.5},
    "full": {"per_step_h": 1e-3, "per_step_t_end": None, "per_step_h05mm": True,
             "solver_hs": (4e-3, 2e-3, 1e-3, 0.5e-3),
             "wp_hs": (4e-3, 2e-3, 1e-3, 0.5e-3), "wp_dts": (4e-3, 2e-3, 1e-3, 0.5e-3),
             "wp_ref": (0.25e-3, 0.25e-3), "wp_t_end": 8.0, "stability_reduced": False,
             "scaling_hs": (0.5e-3, 0.25e-3), "scaling_t_end": 0.4,
             "parity_scenes": ("paper.toml", "oblique.toml"), "parity_ranks": (2, 3),
             "wp3_h_paths": (3e-3, 2e-3, 1.5e-3), "wp3_dts": (4e-3, 2e-3, 1e-3), "wp3_ref": (1e-3, 0.5e-3),
             "wp3_t_end": 2.5},
}


def _machine() -> dict:
    return {"python": platform.python_version(), "platform": platform.platform(),
            "processor": platform.processor(), "cores": os.cpu_count(),
            "needle_dolfinx": needle_dolfinx.__version__, "dolfinx": dolfinx.__version__}


def _per_step(plan: dict, out: Path) -> dict:
    res = {"per_step": ps.per_step(plan["per_step_h"], t_end=plan["per_step_t_end"]),
           "per_step_h2mm": ps.per_step(2e-3, t_end=plan["per_step_t_end"])}
    if plan["per_step_h05mm"]:
        res["per_step_h05mm"] = ps.per_step(0.5e-3, t_end=plan["per_step_t_end"])
    return res


def _paper_scene(plan: dict, out: Path) -> dict:
    pp = ps.paper_rate(2e-3, 1e-3)
    return {"paper_scene": pp, "factorizations": pp["factorizations"], "skipped_steps": pp["skipped_steps"]}


def _solvers(plan: dict, out: Path) -> dict:
    return {"solvers": sv.solver_table(plan["solver_hs"])}


def _work_precision(plan: dict, out: Path) -> dict:
    h_ref, dt_ref = plan["wp_ref"]
    return {"work_precision": wp.work_precision(plan["wp_hs"], plan["wp_dts"], h_ref, dt_ref,
                                                t_end=plan["wp_t_end"], cache=out / "wp_reference.npz")}


def _stability(plan: dict, out: Path) -> dict:
    stab = st.stability(reduced=plan["stability_reduced"])
    return {"stability": {
        "runs": stab,
        "all_finite": all(r["finite"] and r["status"] == "ok" for r in stab),
        "max_energy_excess_rel": max(r["energy_excess_rel"] for r in stab),
        "max_chatter_implicit": max(r["chatter"] for r in stab if r["implicit"]),
        "max_chatter_explicit": max(r["chatter"] for r in stab if not r["implicit"]),
    }}


def _scaling(plan: dict, out: Path) -> dict:
    return {"scaling": scaling(plan["scaling_hs"], plan["scaling_t_end"])}


def _parity(plan: dict, out: Path) -> dict:
    return {"parity": pa.parity(plan["parity_scenes"], plan["parity_ranks"])}


def _3d(plan: dict, out: Path) -> dict:
    return {"3d": b3.bench3d(quick=plan is PLANS["quick"])}


def _work_precision_3d(plan: dict, out: Path) -> dict:
    h_ref, dt_ref = plan["wp3_ref"]
    return {"work_precision_3d": wp3.work_precision_3d(plan["wp3_h_paths"], plan["wp3_dts"], h_ref, dt_ref,
                                                       t_end=plan["wp3_t_end"])}


def _needle_force(plan: dict, out: Path) -> dict:
    return {"needle_force": {"per_step_cost": nf.per_step_cost(1e-3), "skipped_in_air": nf.skipped_in_air()}}


#: The parts of a bench run, in order; ``--only`` picks some of them.
SECTIONS = {"per_step": _per_step, "paper_scene": _paper_scene, "solvers": _solvers,
            "work_precision": _work_precision, "stability": _stability, "scaling": _scaling,
            "parity": _parity, "3d": _3d, "work_precision_3d": _work_precision_3d,
            "needle_force": _needle_force}


def parse_only(text: str | None) -> list[str] | None:
    """The parts named by ``--only`` (comma-separated), or None for all of them.

    Raises:
        ValueError: an empty list or an unknown part (one line).
    """
    if text is None:
        return None
    only = [p.strip() for p in text.split(",") if p.strip()]
    if not only:
        raise ValueError(f"--only {text!r}: names no part; choose from {', '.join(SECTIONS)}")
    unknown = [p for p in only if p not in SECTIONS]
    if unknown:
        raise ValueError(f"--only: unknown part {unknown[0]!r}; choose from {', '.join(SECTIONS)}")
    return only


#: The files bench writes into its folder (``--overwrite`` replaces these only; the
#: reference cache wp_reference.npz stays for the next run).
FILES = ("bench.json", "work_precision.png", "work_precision_3d.png", "per_step.png", "solvers.png")


def check_out(out: Path, overwrite: bool = False, only: bool = False) -> None:
    """The results-folder guard of every command on ``--out``, creating nothing (one line,
    :class:`~needle_dolfinx.output.OutputError`); ``only`` updates a folder of ours."""
    from needle_dolfinx import output
    output.check_out_dir(out, overwrite=overwrite or only, files=FILES)


def run(out: Path, quick: bool = False, progress=None, only: list[str] | None = None,
        overwrite: bool = False) -> dict:
    """Run the benchmarks into ``out`` (bench.json and PNGs); returns the results.

    With ``only``, just those sections run, and their keys replace the ones in an existing
    ``out/bench.json`` of the same mode (so a long full run can be done in parts). The
    folder is claimed as every command's (:func:`needle_dolfinx.output.claim`).
    """
    from needle_dolfinx import output
    with output.claim(out, files=FILES, overwrite=overwrite or bool(only), clear=not only):
        return _run(out, quick, progress, only)


def _write_json(path: Path, res: dict) -> None:
    from needle_dolfinx import output
    output.write_file(path, json.dumps({**res, "versions": output.marker()}, indent=1, default=float))


def _run(out: Path, quick: bool, progress, only: list[str] | None) -> dict:
    mode = "quick" if quick else "full"
    plan = PLANS[mode]
    tick = progress or (lambda *a: None)
    res: dict = {}
    path = out / "bench.json"
    if only and path.is_file():
        old = json.loads(path.read_text())
        if old.get("mode") == mode:
            res = old
    res.update({"mode": mode, "machine": _machine(), "plan": plan})
    timings = res.setdefault("section_wall_s", {})
    for name in only or list(SECTIONS):
        tick(name.replace("_", " "))
        t0 = time.perf_counter()
        res.update(SECTIONS[name](plan, out))
        timings[name] = time.perf_counter() - t0
        _write_json(path, res)  # kept if a later part fails
    res["wall_s"] = sum(timings.values())
    _write_json(path, res)
    plots(res, out)
    return res


def _savefig(fig, path: Path) -> None:
    from needle_dolfinx.output import replacing
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=120)


def _mpirun(ranks: int, h: float, solver: str, t_end: float) -> dict | None:
    """benchmarks/scaling.py on ``ranks`` processes; None if mpirun is missing."""
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        return None
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "s.json"
        cmd = [mpirun, "--allow-run-as-root", "-n", str(ranks), sys.executable,
               "-m", "benchmarks.scaling", str(out), repr(h), solver, repr(t_end)]
        res = subprocess.run(cmd, capture_output=True, text=True, env=mpi_env())
        if res.returncode != 0:
            raise RuntimeError(f"scaling run failed ({' '.join(cmd[3:])}): {res.stderr[-2000:]}")
        return json.loads(out.read_text())


def scaling(hs, t_end: float) -> dict:
    """Strong scaling (MUMPS, 1 and 2 processes) and MUMPS against CG + GAMG at the largest mesh."""
    table = []
    for h in hs:
        for ranks in (1, 2):
            r = _mpirun(ranks, h, "mumps", t_end)
            if r is not None:
                table.append({k: v for k, v in r.items() if k != "series"})
    out = {"t_end": t_end, "strong": table}
    h = min(hs)
    direct, iterative = _mpirun(2, h, "mumps", t_end), _mpirun(2, h, "cg-gamg", t_end)
    if direct and iterative:
        a, b = np.array(direct["series"]), np.array(iterative["series"])
        rel = {name: float(np.abs(a[:, k] - b[:, k]).max() / max(np.abs(a[:, k]).max(), 1e-300))
               for k, name in ((1, "bottom_force_y"), (2, "friction_total"))}
        out["direct_vs_iterative"] = {
            "h": h, "ranks": 2, "dofs": direct["dofs"],
            "mumps_median_step_s": direct["median_step_s"], "cg_gamg_median_step_s": iterative["median_step_s"],
            "cg_gamg_rtol": 1e-10, "max_rel_difference": rel}
    return out


def plots(res: dict, out: Path) -> None:
    """work_precision.png, work_precision_3d.png, per_step.png, solvers.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "work_precision" in res:
        _plot_work_precision(res["work_precision"], out, plt)
    if "work_precision_3d" in res:
        wp3.plot(res["work_precision_3d"], out / "work_precision_3d.png")
    if "per_step" in res and "per_step_h2mm" in res:
        _plot_per_step(res, out, plt)
    if "solvers" in res:
        _plot_solvers(res["solvers"], out, plt)


def _plot_work_precision(wpres: dict, out: Path, plt) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, key, title in zip(axes, ("err_bottom_force_y", "err_friction_total", "err_u_t2"),
                              ("bottom force $F_y(t)$", "total friction $F(t)$", "displacement at t = 2 s")):
        for i, dt in enumerate(sorted({e["dt"] for e in wpres["table"]})):
            rows = sorted((e for e in wpres["table"] if e["dt"] == dt), key=lambda e: e["wall_s"])
            ax.loglog([e["wall_s"] for e in rows], [e[key] for e in rows], "o-", color=f"C{i}",
                      label=f"Δt = {dt * 1e3:g} ms")
            if key + "_smooth" in rows[0]:  # dashed: away from the motion's switches
                ax.loglog([e["wall_s"] for e in rows], [e[key + "_smooth"] for e in rows], "s--",
                          color=f"C{i}", ms=3, alpha=0.7,
                          label="away from switches" if i == 0 else None)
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
    _savefig(fig, out / "work_precision.png")
    plt.close(fig)


def _plot_per_step(res: dict, out: Path, plt) -> None:
    """Each step's parts, as a fraction of the bare solve (the per-step ratio), per mesh."""
    keys = [k for k in ("per_step_h2mm", "per_step", "per_step_h05mm") if k in res]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, key in enumerate(keys):
        p = res[key]
        bottom = 0.0
        for part, color in zip(("lcm", "rhs", "solve", "update", "output"),
                               ("C3", "C1", "C0", "C2", "C7")):
            val = p["median_parts_s"][part] / p["bare_solve_s"]
            ax.bar(i, val, bottom=bottom, color=color, label=part if i == 0 else None)
            bottom += val
        ax.annotate(f"{p['ratio_step_to_bare_solve']:.2f}", (i, bottom), ha="center",
                    xytext=(0, 3), textcoords="offset points", fontsize=8)
    ax.axhline(1.0, color="k", ls="--", lw=1, label="bare solve")
    ax.axhline(1.5, color="k", ls=":", lw=1, label="target 1.5")
    ax.set_xticks(range(len(keys)), [f"h = {res[k]['h'] * 1e3:g} mm\n{res[k]['dofs']} dofs\n"
                                     f"bare solve {res[k]['bare_solve_s'] * 1e3:.2f} ms" for k in keys])
    ax.set_ylabel("median step / bare solve")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _savefig(fig, out / "per_step.png")
    plt.close(fig)


def _plot_solvers(solvers: list, out: Path, plt) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    for kind in sorted({r["kind"] for r in solvers}):
        rows = [r for r in solvers if r["kind"] == kind]
        ax.loglog([r["dofs"] for r in rows], [r["solve_s"] * 1e3 for r in rows], "o-", label=kind)
    ax.set_xlabel("dofs")
    ax.set_ylabel("solve time (ms)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _savefig(fig, out / "solvers.png")
    plt.close(fig)

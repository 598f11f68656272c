"""The needle force against h_path with the shaft on the needle's radius (needle.shaft = 'radius').

`python -m benchmarks.shaft_radius [--only 2d,2dh,3d,axisym,twins,tube,tube2] [--out bench]`: the needle
force at fixed times for h_path halved (2D: the paper's block, the tip from 0.1 mm above the
surface to 6.4 mm deep, the spread shaft on four meshes, and with mesh.h halved with h_path;
3D: the shortened cylinder of tests/test_axisymmetric.py, with the line shaft on the same
meshes beside it; the axisymmetric twin on the same scene), the relative changes and observed
orders; the shortened twins (axisymmetric against the 3D cylinder, per phase) with their CPU
seconds; and the twins with the cylinder's tube on h_path halved and on the ratio √2, with the
3D orders pointwise and in the max norm, and on a second halved series of four meshes (1.41 to
0.177 mm). docs/design.md, "The shaft over the needle's radius",
holds the tables.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from benchmarks.axisym import _at, again_axisym, convergence, run_scene

__all__ = ["table", "twins", "orders", "SHORT"]

#: The paper's block, the tip starting 0.1 mm above the surface, 0.5 s in (6.4 mm deep).
BLOCK_2D = ["needle.depth0=-0.0001", "time.t_end=0.5"]
#: tests/test_axisymmetric.py's shortened insert-hold-retract (0.6, 0.3, 0.3 s at 13 mm/s,
#: the tip 5.8 mm deep) in a block of radius 20 mm and height 30 mm.
SHORT = ["mesh.width=0.02", "mesh.height=0.03", "motion.t_insert=0.6", "motion.t_hold=0.3",
         "motion.t_retract=0.3", "motion.t_rest=0.0", "time.t_end=1.2", "time.dt=0.002"]
#: The times of SHORT's convergence tables: inserting, held, retracting twice.
TIMES = (0.3, 0.75, 0.9, 1.05)
#: The phases of SHORT (s): insertion, hold, the switch to retraction (its first 50 ms),
#: the rest of the retraction.
PHASES = {"insertion": (0.0, 0.6), "hold": (0.6, 0.9), "switch": (0.9, 0.95), "retraction": (0.95, 1.2)}


def table(scene: str, h_paths, times, overrides=(), shafts=("radius", "line")) -> dict:
    """The needle force at ``times`` for each h_path and shaft (benchmarks.axisym.convergence:
    F, relative changes between successive meshes, observed orders, dofs and CPU s)."""
    return {shaft or "default": convergence(h_paths, times, scene, list(overrides)
                                            + ([f"needle.shaft={shaft}"] if shaft else []))
            for shaft in shafts}


def _phase_devs(a: dict, c: dict, dt: float, ka: str, kc: str) -> dict:
    """The largest |a - c| over each phase relative to the largest |c| over the run."""
    t = dt * np.arange(1, len(c[kc]) + 1)
    scale = np.abs(c[kc]).max()
    return {ph: float(np.abs(a[ka] - c[kc])[(t > lo + 1e-12) & (t <= hi + 1e-12)].max() / scale)
            for ph, (lo, hi) in PHASES.items()}


def twins(axi_h_path: float = 0.25e-3, cyl=(("radius", 0.5e-3), ("line", 1.5e-3)), h3d: float = 0.004) -> dict:
    """SHORT as paper_axisym.toml against paper3d_cylinder.toml: per phase the largest
    difference of the needle force and of the bottom force relative to the 3D run's largest
    |force|, the max-norm change of the needle force from the shaft's previous mesh, and the CPU
    seconds of the runs one after the other (the axisymmetric run again at the end)."""
    axi = run_scene("paper_axisym.toml", SHORT + [f"mesh.h_path={axi_h_path}"])
    out: dict = {"axisym": {"h_path": axi_h_path, "dofs": axi["dofs"], "run_cpu": axi["run_cpu"]}, "cylinder": []}
    last: dict = {}  # each shaft's previous series: the max-norm change between its meshes
    for shaft, hp in cyl:
        c = run_scene("paper3d_cylinder.toml", SHORT + [f"mesh.h={h3d}", f"mesh.h_path={hp}", f"needle.shaft={shaft}"])
        row = {"shaft": shaft, "h_path": hp, "dofs": c["dofs"], "cells": c["cells"], "run_cpu": c["run_cpu"],
               "F": {f"{t:g}": _at(c["cols"], c["dt"], t) for t in TIMES},
               "F_axisym": {f"{t:g}": _at(axi["cols"], axi["dt"], t) for t in TIMES},
               "needle": _phase_devs(axi["cols"], c["cols"], c["dt"], "needle_force", "needle_force"),
               "bottom": _phase_devs(axi["cols"], c["cols"], c["dt"], "bottom_force_y", "bottom_force_z")}
        F = c["cols"]["needle_force"]
        row["series"] = F.tolist()
        if shaft in last:
            row["max_change"] = float(np.abs(last[shaft] - F).max() / np.abs(F).max())
        last[shaft] = F
        out["cylinder"].append(row)
        print(f"twins 3D {shaft} h_path = {hp:g}: {c['cells']} tets, {c['run_cpu']:.1f} s CPU; "
              + ", ".join(f"F({t}) = {v:.6f}" for t, v in row["F"].items()) + "; needle "
              + ", ".join(f"{k} {v:.2%}" for k, v in row["needle"].items()) + "; bottom "
              + ", ".join(f"{k} {v:.2%}" for k, v in row["bottom"].items()), flush=True)
    return again_axisym(out, axi, axi_h_path, SHORT)


def orders(rows: list, h_paths, times=TIMES) -> dict:
    """The 3D needle force on the meshes ``h_paths`` (a geometric series, picked from the
    twins' cylinder rows): pointwise at ``times`` and in the max norm over the run (max_t |F_1 -
    F_2| over max |F_2|), the relative changes between successive meshes and the observed
    orders log_q(|ΔF_1| / |ΔF_2|), q the series' ratio."""
    pick = [next(r for r in rows if abs(r["h_path"] - hp) <= 1e-9) for hp in h_paths]
    q = h_paths[0] / h_paths[1]
    out: dict = {"h_path": list(h_paths), "ratio": q, "at": {}}
    for t in times:
        F = np.array([r["F"][f"{t:g}"] for r in pick])
        d = np.abs(np.diff(F))
        out["at"][f"{t:g}"] = {"F": F.tolist(), "rel_change": (d / np.abs(F[1:])).tolist(),
                               "orders": [math.log(a / b, q) for a, b in zip(d, d[1:])]}
    series = [np.array(r["series"]) for r in pick]
    mx = [float(np.abs(a - b).max() / np.abs(b).max()) for a, b in zip(series, series[1:])]
    out["max_change"] = mx
    out["max_orders"] = [math.log(a / b, q) for a, b in zip(mx, mx[1:])]
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default="2d,2dh,3d,axisym,twins,tube,tube2", help="comma-separated parts")
    p.add_argument("--out", default="bench", help="folder of shaft_radius.json")
    args = p.parse_args(argv)
    only, res = args.only.split(","), {}
    if "2d" in only:
        res["2d"] = table("paper.toml", (0.5e-3, 0.25e-3, 0.125e-3, 0.0625e-3), (0.2, 0.35, 0.5), BLOCK_2D,
                          shafts=("radius",))
    if "2dh" in only:  # mesh.h halved with h_path: the far field's error above the set's noise
        res["2dh"] = {"h": [2e-3, 1e-3, 0.5e-3],
                      "radius": convergence((0.5e-3, 0.25e-3, 0.125e-3), (0.2, 0.35, 0.5), "paper.toml",
                                            BLOCK_2D + ["needle.shaft=radius"], hs=(2e-3, 1e-3, 0.5e-3))}
    if "3d" in only:
        res["3d"] = table("paper3d_cylinder.toml", (0.5e-3, 0.25e-3), (0.1, 0.2, 0.3),
                          SHORT[:-2] + ["mesh.h=0.004", "needle.depth0=-0.0001", "time.t_end=0.3", "time.dt=0.002"])
    if "axisym" in only:
        res["axisym"] = table("paper_axisym.toml", (1e-3, 0.5e-3, 0.25e-3, 0.125e-3), TIMES,
                              SHORT, shafts=("",))
    if "twins" in only:
        res["twins"] = twins(cyl=(("radius", 0.5e-3), ("radius", 0.35355e-3), ("radius", 0.25e-3),
                                  ("line", 0.5e-3), ("line", 0.25e-3)))
    if "tube" in only:  # the cylinder's tube: h_path halved, and on the ratio √2
        hps = (1e-3, 0.5e-3, 0.35355e-3, 0.25e-3)
        tw = twins(cyl=tuple(("radius", hp) for hp in hps))
        res["tube"] = {"twins": tw, "halved": orders(tw["cylinder"], (1e-3, 0.5e-3, 0.25e-3)),
                       "sqrt2": orders(tw["cylinder"], (0.5e-3, 0.35355e-3, 0.25e-3))}
    if "tube2" in only:  # the tube on a second halved series, h_path = 2 r / 2^(k + 1/2): four meshes
        hps = (1.41421e-3, 0.70711e-3, 0.35355e-3, 0.17678e-3)
        tw = twins(cyl=tuple(("radius", hp) for hp in hps))
        res["tube2"] = {"twins": tw, "halved": orders(tw["cylinder"], hps)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shaft_radius.json").write_text(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()

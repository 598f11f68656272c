"""The axisymmetric model: Sneddon's punches and the needle force against mesh size, and the
axisymmetric scene against its 3D cylinder twin (forces and CPU seconds side by side).

- :func:`staircase`: a punch held at a staircase of depths on a block of radius and height
  320 a, quasi-static (c = 0, ρ = 1e-3 kg/m³, 5 steps of ramp and 5 of hold a depth);
  tests/test_axisymmetric.py checks it against Sneddon's closed forms.
- :func:`sneddon`: the flat punch's and the cone's relative errors against h_path.
- :func:`convergence`: paper_axisym.toml's needle force at given times against h_path
  (observed orders, the last change).
- :func:`twins`: paper_axisym.toml against paper3d_cylinder.toml: the needle and bottom
  forces over insert-hold-retract and each run's CPU seconds, the runs one after the other.

    .venv/bin/python -m benchmarks.axisym [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from needle_dolfinx import Simulation, TableMotion
from needle_dolfinx import scene as sc

__all__ = ["staircase", "sneddon", "convergence", "twins", "run_scene", "again_axisym"]

FAST = ["output.interval=0", "output.figures=false"]


def staircase(tip: str, depths, h_path: float, radius: float = 0.01, R: float | None = None, h: float = 0.05,
              alpha_deg: float = 70.0, E: float = 20e3, nu: float = 0.35):
    """A punch of radius a pushed to each depth in 5 steps and held 5 (Δt = 10 ms, ρ∞ = 0: the
    unresolved modes of the nearly massless block die in one step, α_f = 0 stamps the force
    at t_{n+1}).

    Args:
        tip: needle.tip ("flat" or "cone").
        depths: the depths, m, increasing.
        h_path: the element size under the footprint and along the shaft, m.
        radius: a, the needle radius, m.
        R: the block's radius and height, m (default 320 a).
        h: the far element size, m.
        alpha_deg: the cone's semi-vertical angle, degrees.
        E, nu: the tissue's modulus, Pa, and Poisson ratio.

    Returns:
        (sim, d, F, r_out): the simulation; the tip depth, the needle force (N) and the
        radius of the outermost footprint node in contact (m) at the end of each hold.
    """
    R = 320 * radius if R is None else R
    over = FAST + ["mesh.dim=axisymmetric", f"mesh.width={R}", f"mesh.height={R}", f"mesh.h={h}",
                   f"mesh.h_path={h_path}", f"needle.radius={radius}", f"needle.tip={tip}",
                   f"needle.tip_angle_deg={alpha_deg}", f"tissue.E={E}", f"tissue.nu={nu}", "tissue.c=0",
                   "tissue.rho=1e-3", "puncture.force=1e9", "friction.law=none", "time.dt=0.01",
                   f"time.t_end={0.1 * len(depths):.10g}", "needle.depth0=0", "time.rho_inf=0.0"]
    t, d = [0.0], [0.0]
    for k, x in enumerate(depths):
        t += [0.1 * k + 0.05, 0.1 * (k + 1)]
        d += [x, x]
    sim = Simulation.from_scene(sc.load(None, over), motion=TableMotion(t, d))
    rows: list = []
    r_out: list = []

    def keep(row):
        rows.append(row)
        if len(rows) % 10 == 0:
            ct = sim.lcm.contact
            r_out.append(float(sim.band.X[ct.blocks[ct.lam > 0], 0].max()))

    sim.run(on_step=keep)
    ends = [10 * (k + 1) - 1 for k in range(len(depths))]
    return (sim, np.array([rows[i]["tip_depth"] for i in ends]), np.array([rows[i]["needle_force"] for i in ends]),
            np.array(r_out))


def sneddon(fractions=(8, 16, 32, 64), radius: float = 0.01, blocks=(320,)) -> list[dict]:
    """Relative errors of the flat punch (F = 2 a E* δ at δ = 0.02, 0.05, 0.1 a) and of the
    70° cone (F = (2/π) E* tan α δ² at δ = 0.1 to 0.4 a) for h_path = a / fraction and each
    block size (in units of a)."""
    E, nu, alpha = 20e3, 0.35, 70.0
    Es = E / (1 - nu * nu)
    out = []
    for size in blocks:
        for k in fractions:
            hp = radius / k
            sim, d, F, _ = staircase("flat", [0.02 * radius, 0.05 * radius, 0.1 * radius], hp, radius, size * radius)
            flat = F / (2 * radius * Es * d) - 1
            _, d, F, _ = staircase("cone", [0.1 * radius, 0.2 * radius, 0.3 * radius, 0.4 * radius], hp, radius,
                                   size * radius)
            cone = F / (2 / math.pi * Es * math.tan(math.radians(alpha)) * d ** 2) - 1
            out.append({"block_over_a": size, "a_over_h_path": k, "dofs": sim.dofs,
                        "flat_rel_err": flat.tolist(), "cone_rel_err": cone.tolist()})
            print(f"sneddon R = {size} a, h_path = a/{k}: {sim.dofs} dofs, flat {flat.max():+.4%}, "
                  f"cone {cone.min():+.4%} .. {cone.max():+.4%}", flush=True)
    return out


def run_scene(name: str, overrides=()) -> dict:
    """A shipped scene without output: its columns as arrays, the CPU and wall seconds of
    the build and of the run, dofs and cells."""
    c0, w0 = time.process_time(), time.perf_counter()
    sim = Simulation.from_scene(sc.load(name, FAST + list(overrides)))
    c1, w1 = time.process_time(), time.perf_counter()
    rows: list = []
    sim.run(on_step=rows.append)
    c2, w2 = time.process_time(), time.perf_counter()
    cols = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}
    cells = sim.tissue_mesh.mesh.topology.index_map(sim.tissue_mesh.mesh.topology.dim).size_global
    return {"cols": cols, "build_cpu": c1 - c0, "run_cpu": c2 - c1, "build_wall": w1 - w0, "run_wall": w2 - w1,
            "dofs": sim.dofs, "cells": cells, "dt": sim.scheme.dt}


def _at(cols: dict, dt: float, t: float, key: str = "needle_force") -> float:
    return float(cols[key][int(round(t / dt)) - 1])


def convergence(h_paths=(1e-3, 0.5e-3, 0.25e-3, 0.125e-3), times=(1.0, 2.0, 3.0, 5.0), scene="paper_axisym.toml",
                overrides=(), hs=None) -> dict:
    """The needle force at ``times`` for each h_path (each halving the last; with ``hs``,
    mesh.h of each mesh beside it): the relative changes between successive meshes and the
    observed orders log2(|F_1 - F_2| / |F_2 - F_3|); also the whole run's L2 difference of the
    needle force to the finest mesh, and the max-norm change of the time series between
    successive meshes with its orders."""
    runs = []
    for k, hp in enumerate(h_paths):
        r = run_scene(scene, list(overrides) + [f"mesh.h_path={hp}"] + ([f"mesh.h={hs[k]}"] if hs else []))
        runs.append(r)
        print(f"convergence h_path = {hp:g}: {r['dofs']} dofs, {r['run_cpu']:.1f} s CPU, "
              + ", ".join(f"F({t:g}) = {_at(r['cols'], r['dt'], t):.6f}" for t in times), flush=True)
    table = {}
    for t in times:
        F = np.array([_at(r["cols"], r["dt"], t) for r in runs])
        ch = np.abs(np.diff(F)) / np.abs(F[1:])
        orders = [math.log2(abs(F[i] - F[i + 1]) / abs(F[i + 1] - F[i + 2])) for i in range(len(F) - 2)]
        table[f"{t:g}"] = {"F": F.tolist(), "rel_change": ch.tolist(), "orders": orders}
    ref = runs[-1]["cols"]["needle_force"]
    l2 = [float(np.linalg.norm(r["cols"]["needle_force"] - ref) / np.linalg.norm(ref)) for r in runs[:-1]]
    # the time series' max-norm change between successive meshes, relative to the finer's max |F|
    series = [r["cols"]["needle_force"] for r in runs]
    mx = [float(np.abs(a - b).max() / np.abs(b).max()) for a, b in zip(series, series[1:])]
    return {"h_path": list(h_paths), "dofs": [r["dofs"] for r in runs], "run_cpu": [r["run_cpu"] for r in runs],
            "at": table, "l2_to_finest": l2, "max_change": mx,
            "max_orders": [math.log2(a / b) for a, b in zip(mx, mx[1:])]}


def twins(axi_h_path: float = 0.5e-3, cyl_h_paths=(2e-3, 1.5e-3, 1e-3), overrides=()) -> dict:
    """paper_axisym.toml against paper3d_cylinder.toml: for each cylinder mesh the largest
    difference of the needle force and of the bottom force over the run relative to the
    largest |force|, the differences at t = 2 s (end of insertion) and 3 s (hold), and the
    CPU seconds; the axisymmetric run again after the 3D ones (the same load)."""
    axi = run_scene("paper_axisym.toml", list(overrides) + [f"mesh.h_path={axi_h_path}"])
    out = {"axisym": {"h_path": axi_h_path, "dofs": axi["dofs"], "cells": axi["cells"], "run_cpu": axi["run_cpu"],
                      "build_cpu": axi["build_cpu"]}, "cylinder": []}
    a = axi["cols"]
    for hp in cyl_h_paths:
        cyl = run_scene("paper3d_cylinder.toml", list(overrides) + [f"mesh.h_path={hp}"])
        c = cyl["cols"]
        row = {"h_path": hp, "dofs": cyl["dofs"], "cells": cyl["cells"], "run_cpu": cyl["run_cpu"],
               "build_cpu": cyl["build_cpu"]}
        for key, ka, kc in (("needle", "needle_force", "needle_force"), ("bottom", "bottom_force_y", "bottom_force_z")):
            scale = np.abs(c[kc]).max()
            row[f"{key}_max_rel"] = float(np.abs(a[ka] - c[kc]).max() / scale)
            for t in (2.0, 3.0):
                row[f"{key}_rel_{t:g}s"] = float(_at(a, axi["dt"], t, ka) / _at(c, cyl["dt"], t, kc) - 1)
        out["cylinder"].append(row)
        print(f"twins cylinder h_path = {hp:g}: {cyl['cells']} tets, {cyl['run_cpu']:.1f} s CPU; "
              + ", ".join(f"{k} {v:+.4f}" for k, v in row.items() if "rel" in k), flush=True)
    return again_axisym(out, axi, axi_h_path, overrides)


def again_axisym(out: dict, axi: dict, h_path: float, overrides=()) -> dict:
    """The axisymmetric run of the twins once more after the 3D ones (the same load): its
    CPU seconds into ``out["axisym"]["run_cpu_again"]``; returns ``out``."""
    again = run_scene("paper_axisym.toml", list(overrides) + [f"mesh.h_path={h_path}"])
    out["axisym"]["run_cpu_again"] = again["run_cpu"]
    print(f"twins axisym h_path = {h_path:g}: {axi['dofs']} dofs, {axi['run_cpu']:.1f} / "
          f"{again['run_cpu']:.1f} s CPU", flush=True)
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a shortened scene (t_end = 3 s) and fewer meshes")
    p.add_argument("--only", default="sneddon,convergence,twins", help="comma-separated parts")
    p.add_argument("--out", default="bench", help="folder of axisym.json")
    args = p.parse_args(argv)
    only = args.only.split(",")
    res: dict = {}
    quick = ["time.t_end=3.0"] if args.quick else []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if "sneddon" in only:
        res["sneddon"] = sneddon((16, 32) if args.quick else (8, 16, 32, 64), blocks=(320,) if args.quick
                                 else (320, 640))
    if "convergence" in only:
        res["convergence"] = convergence(overrides=quick, times=(1.0, 2.0, 3.0) if args.quick else (1.0, 2.0, 3.0, 5.0))
    if "twins" in only:
        res["twins"] = twins(overrides=quick)
    (out / "axisym.json").write_text(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()

"""A hyperelastic run against the linear one on the same mesh, side by side in one process.

Kelvin-Voigt (TissueDynamics) and the nonlinear tissue models run the same scene in turn,
repeated alternately; each run's CPU seconds are split into the residual assemblies, the
back substitutions, the LCM's corrections, the refactorizations, the commit of the internal
variables, the bottom reaction, the stored energy, the mass products and the rest, with the
Newton iterations, factorizations, the steps ended on the contraction rate and the residual
assemblies. Run: ``python -m benchmarks.nonlinear_ratio SCENE
[KEY=VALUE ...] [--models kv,neo-hookean,ogden@kept_rtol=None] [--reps 2]``.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from needle_dolfinx import compat
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation

_MODEL = {"kv": "kelvin-voigt", "neo-hookean": "neo-hookean", "ogden": "ogden", "vw": "veronda-westmann"}
_PARTS = {"residual": "_assemble_packed", "start": "_assemble_start", "solve": "_solve", "refactor": "_refactor",
          "reaction": "_assemble", "energy": "_stored", "mass": "_product"}


def _timed(obj, name: str, acc: dict, key: str, calls: dict) -> None:
    """Wrap the bound method ``obj.name`` to add its CPU seconds into ``acc[key]`` and
    count its calls in ``calls[key]``."""
    inner = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            acc[key] += time.process_time() - t0
            calls[key] += 1
    setattr(obj, name, wrapper)


def one_run(scene: str, sets: list[str], model: str, rows: bool = False) -> dict:
    """One run of ``scene`` in tissue ``model`` ("ogden" or "ogden@kept_rtol=None,..." with
    NewtonOptions for the nonlinear forms): CPU seconds, parts, iterations."""
    name, _, opts = model.partition("@")
    sc = load(scene, [f'tissue.model="{_MODEL[name]}"', "output.interval=0", "output.figures=false"] + sets)
    sim = Simulation.from_scene(sc)
    d = sim.dyn
    for kv in filter(None, opts.split(",")):
        key, val = kv.split("=")
        setattr(d.newton, key, None if val == "None" else float(val))
    acc = dict.fromkeys(list(_PARTS) + ["commit", "lcm"], 0.0)
    calls = dict.fromkeys(acc, 0)
    for key, name in _PARTS.items():
        if hasattr(d, name):
            _timed(d, name, acc, key, calls)
    if hasattr(d.tissue, "commit"):  # the internal variables' update, once a step
        _timed(d.tissue, "commit", acc, "commit", calls)
    _timed(sim.lcm.local, "correct", acc, "lcm", calls) if hasattr(sim.lcm, "local") else None
    out: list[dict] = []
    t0 = time.process_time()
    sim.run(on_step=out.append if rows else None)
    cpu = time.process_time() - t0
    res = {"model": model, "cpu_s": cpu, "steps": d.steps, "dofs": sim.dofs,
           "iterations": getattr(d, "newton_iterations", d.steps), "factorizations": d.factorizations,
           "predicted": getattr(d, "predicted", 0), "calls": calls,
           "parts_s": acc, "other_s": cpu - sum(acc.values())}
    if rows:
        res["rows"] = out
    return res


def ratios(scene: str, sets: list[str], models: list[str], reps: int = 2) -> dict:
    """Alternate the models ``reps`` times after a short warm-up of each (the JIT); the
    ratios are to the median of the first model's runs."""
    dt = load(scene, sets).time.dt
    for m in dict.fromkeys(models):  # the numba kernels of the LCM compile at the first contact
        one_run(scene, sets + [f"time.t_end={150 * dt!r}"], m)
    runs: dict[str, list[dict]] = {m: [] for m in models}
    for _ in range(reps):
        for m in models:
            runs[m].append(one_run(scene, sets, m))
            r = runs[m][-1]
            print(f"{m:12s} {r['cpu_s']:8.2f} s  {r['iterations']:6d} it  {r['factorizations']:4d} fact  "
                  f"{r['predicted']:5d} pred  {r['calls']['residual']:6d} res  "
                  + "  ".join(f"{k} {v:.2f}" for k, v in r["parts_s"].items()) + f"  other {r['other_s']:.2f}",
                  flush=True)
    kv = float(np.median([r["cpu_s"] for r in runs[models[0]]]))  # list it twice to interleave it
    return {"scene": scene, "sets": sets, "load": os.getloadavg(), "runs": runs,
            "ratio": {m: [r["cpu_s"] / kv for r in runs[m]] for m in runs}}


def main() -> None:
    compat.silence_jit()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("sets", nargs="*")
    ap.add_argument("--models", default="kv,neo-hookean,ogden")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--json")
    a = ap.parse_args()
    res = ratios(a.scene, a.sets, a.models.split(","), a.reps)
    print("load", res["load"])
    for m, r in res["ratio"].items():
        print(f"{m:12s} ratio " + " ".join(f"{x:.2f}" for x in r), f"(median {np.median(r):.2f})")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1, default=float)


if __name__ == "__main__":
    main()

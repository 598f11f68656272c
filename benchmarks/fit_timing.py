"""Cost of ``fit`` on a 30 s, 3000-sample recording with 5 parameters (the README's figures).

    python -m benchmarks.fit_timing [--quick] [--jobs N] [--out DIR] [--scene SCENE.toml]
                                    [--bench docs/bench.json]

The recording is synthetic: the puncture scene's own needle force
(``needle_dolfinx.calibration.simulator.DEFAULT_FORCE``) under a measured-like motion (0.5 s at rest
with the tip 10 mm above the surface, 12 s in at 2 mm/s through the puncture, 5 s held,
12 s out, 0.5 s at rest), sampled at ~100 Hz irregular times, 2 % noise and an offset,
written in µs, mm and mN. The fit of ``tissue.E, tissue.c, friction.K, puncture.force,
cutting.force`` starts 30-40 % off the truth. Writes ``timing.json`` (n_simulations,
rounds, wall and CPU time of the fit and of its worker processes, the load average, the
fit's status, values and errors) into the fit's folder and prints a summary line;
``--bench FILE`` also stores them in that bench.json under ``fit`` → ``quick`` or ``full``.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

import numpy as np

__all__ = ["PARAMS", "START", "PARAMS7", "START7", "SETS7", "motion", "main"]

PARAMS = "tissue.E,tissue.c,friction.K,puncture.force,cutting.force"
#: The starts as factors of the truth: 30-40 % off.
START = {"tissue.E": 1.35, "tissue.c": 0.7, "friction.K": 1.3, "puncture.force": 0.65, "cutting.force": 1.4}


#: ``--seven``: the 7 keys of a Zener fit of a real recording (the real-recording goal in docs/design.md), from
#: 30-40 % off (needle.depth0 1 mm off), on the scene with a Zener tissue.
PARAMS7 = "tissue.E,tissue.E1,tissue.tau,friction.K,puncture.force,cutting.force,needle.depth0=-0.02:0"
START7 = {"tissue.E": 1.35, "tissue.E1": 0.7, "tissue.tau": 1.3, "friction.K": 1.3, "puncture.force": 0.65,
          "cutting.force": 1.4, "needle.depth0": 0.9}
SETS7 = ['tissue.model="zener"', "tissue.E1=15000.0", "tissue.tau=0.5"]


def motion(rng: np.random.Generator, n: int = 3000, span: float = 30.0):
    """n irregular sample times over ``span`` s (~100 Hz) and the stage displacement, m."""
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, n - 1)) * span / (n - 1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t * (span / t[-1])
    v = 2e-3
    d = np.interp(t, [0, 0.5, 12.5, 17.5, 29.5, 30], [0, 0, 12 * v, 12 * v, 0, 0])
    return t, d


def _cpu() -> float:
    """CPU time of this process and its waited-for children (the fit's workers), s."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv=None) -> dict:
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import simulator
    from needle_dolfinx.calibration import fit_recording
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--scene", default="puncture.toml")
    ap.add_argument("--out", default="results/fit-timing")
    ap.add_argument("--bench", default=None, help="a bench.json to store the figures in (under 'fit')")
    ap.add_argument("--seven", action="store_true", help="the 7 Zener keys (PARAMS7) instead of PARAMS")
    args = ap.parse_args(argv)
    from needle_dolfinx.calibration.pools import mpi_pool_workers, petsc_on_self
    if mpi_pool_workers():
        petsc_on_self()
    params, starts, sets = (PARAMS7, START7, SETS7) if args.seven else (PARAMS, START, [])
    out = Path(args.out + ("-seven" if args.seven else "") + ("-quick" if args.quick else ""))
    rng = np.random.default_rng(30)
    t, d = motion(rng)
    truth = sc.load(args.scene, sets)
    c0, w0 = time.process_time(), time.perf_counter()
    f = simulator.SceneModel(truth, t, d).simulate({})
    one_run = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
    meas = f + 0.03 + 0.02 * np.abs(f).max() * rng.standard_normal(t.size)
    out.mkdir(parents=True, exist_ok=True)
    rec = out.parent / f"{out.name}.csv"
    with open(rec, "w") as fh:
        fh.write("time,pz,fz\n")
        for i in range(t.size):
            fh.write(f"{t[i] * 1e6:.3f},{d[i] * 1e3:.6f},{-meas[i] * 1e3:.6f}\n")
    start = sc.load(args.scene, sets + [f"{k}={truth.get_value(k) * s!r}" for k, s in starts.items()])
    load0 = os.getloadavg()
    cpu0, wall0 = _cpu(), time.perf_counter()
    res, folder = fit_recording(rec, "t=time*1e-6,depth=pz*1e-3,force=-fz*1e-3", start, params,
                                simulator.scene_factory(), out=out, quick=args.quick, jobs=args.jobs,
                                overwrite=True)
    cpu, wall = _cpu() - cpu0, time.perf_counter() - wall0
    keys = [k.split("=")[0] for k in params.split(",")]
    tv = {k: truth.get_value(k) for k in keys}
    info = {"quick": args.quick, "scene": args.scene, "n_samples": int(t.size), "duration_s": 30.0,
            "n_parameters": len(keys), "params": params, "truth": tv, "one_fine_run": one_run,
            "status": res.status, "n_simulations": res.n_simulations, "n_failed": res.n_failed,
            "rounds": res.optimizer.get("rounds"), "jobs": res.optimizer.get("jobs"),
            "wall_s": wall, "cpu_s": cpu, "load_before": load0, "load_after": os.getloadavg(),
            "fitted": res.params, "std_errors": res.std_errors,
            "error_rel": {k: res.params[k] / tv[k] - 1 for k in keys},
            "error_in_se": {k: (res.params[k] - tv[k]) / res.std_errors[k] for k in keys},
            "nrmse": res.nrmse, "resolution": res.resolution, "timing": res.timing,
            "untouched": res.untouched, "warnings": res.warnings}
    (folder / "timing.json").write_text(json.dumps(info, indent=1))
    if args.bench:
        bench = Path(args.bench)
        data = json.loads(bench.read_text()) if bench.is_file() else {}
        data.setdefault("fit", {})["quick" if args.quick else "full"] = info
        bench.write_text(json.dumps(data, indent=1) + "\n")
    print(json.dumps({k: info[k] for k in ("quick", "status", "n_simulations", "rounds", "wall_s", "cpu_s",
                                           "load_before", "load_after", "nrmse", "error_rel")}))
    return info


if __name__ == "__main__":
    main()

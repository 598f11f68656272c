"""Wall time of ``fit`` on a 30 s, 3000-sample recording with 5 parameters (the README's figures).

    python -m benchmarks.fit_timing [--quick] [--jobs N] [--out DIR] [--scene SCENE.toml]

The recording is synthetic: the scene's own force (``needle_dolfinx.fitting.DEFAULT_FORCE``)
under a measured-like motion (2 s at rest 2 mm above the surface, 10 s in at 2 mm/s, 5 s
held, 10 s out, 3 s at rest), sampled at ~100 Hz irregular times, 2 % noise and an offset,
written in µs, mm and mN. The fit starts 30-40 % off the truth. Writes ``timing.json``
(n_simulations, rounds, wall, the fit's status and errors) beside the fit's folder.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

PARAMS = "tissue.E,tissue.c,friction.K,tissue.nu=0.05:0.49,needle.depth0=-0.006:0"
START = {"tissue.E": 1.35, "tissue.c": 0.7, "friction.K": 1.3, "tissue.nu": 1.3, "needle.depth0": 1.4}


def motion(rng: np.random.Generator, n: int = 3000, span: float = 30.0):
    """~n irregular sample times over ``span`` s and the stage displacement, m."""
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, n - 1)) * span / (n - 1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t * (span / t[-1])
    v = 2e-3
    d = np.interp(t, [0, 2, 12, 17, 27, 30], [0, 0, 10 * v, 10 * v, 0, 0])
    return t, d


def main(argv=None) -> dict:
    from needle_dolfinx import fitting, scene as sc
    from needle_dolfinx.calibration import fit_recording
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--scene", default="paper.toml")
    ap.add_argument("--out", default="results/fit-timing")
    args = ap.parse_args(argv)
    out = Path(args.out + ("-quick" if args.quick else ""))
    rng = np.random.default_rng(30)
    t, d = motion(rng)
    truth = sc.load(args.scene)
    t0 = time.perf_counter()
    f = fitting.SceneModel(truth, t, d).simulate({})
    one_run = time.perf_counter() - t0
    meas = f + 0.03 + 0.02 * np.abs(f).max() * rng.standard_normal(t.size)
    out.mkdir(parents=True, exist_ok=True)
    rec = out.parent / f"{out.name}.csv"
    with open(rec, "w") as fh:
        fh.write("time,pz,fz\n")
        for i in range(t.size):
            fh.write(f"{t[i] * 1e6:.3f},{d[i] * 1e3:.6f},{-meas[i] * 1e3:.6f}\n")
    start = sc.load(args.scene, [f"{k}={truth.get_value(k) * s!r}" for k, s in START.items()])
    res, folder = fit_recording(rec, "t=time*1e-6,depth=pz*1e-3,force=-fz*1e-3", start, PARAMS,
                                fitting.scene_factory(), out=out, quick=args.quick, jobs=args.jobs,
                                overwrite=True)
    info = {"quick": args.quick, "scene": args.scene, "n_samples": int(t.size), "duration_s": 30.0,
            "n_parameters": 5, "params": PARAMS, "truth": {k.split("=")[0]: truth.get_value(k.split("=")[0])
                                                         for k in PARAMS.split(",")},
            "one_fine_run_s": one_run, "status": res.status, "n_simulations": res.n_simulations,
            "n_failed": res.n_failed, "rounds": res.optimizer.get("rounds"), "jobs": res.optimizer.get("jobs"),
            "wall_s": res.wall_s, "fitted": res.params, "std_errors": res.std_errors, "nrmse": res.nrmse,
            "resolution": res.resolution}
    (folder / "timing.json").write_text(json.dumps(info, indent=1))
    print(json.dumps({k: info[k] for k in ("quick", "status", "n_simulations", "rounds", "wall_s",
                                           "one_fine_run_s", "nrmse")}))
    return info


if __name__ == "__main__":
    main()

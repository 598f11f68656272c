"""One Jacobian's forward runs in this process against an mpi4py.futures pool, side by side.

    mpirun -n 3 --bind-to none python -m mpi4py.futures -m benchmarks.fit_pools [--pairs N]
        [--keys K,...] [--scene SCENE.toml] [--coarse]

(``--bind-to none``: with one rank more than cores, Open MPI's default binding puts two
workers on one core.)

The model is the simulator driven by the fit_timing recording's motion (30 s, 3000
samples); the runs are a central-difference Jacobian's (each key moved by ±1e-3 of its
value, two runs a key). Each pair times them once in this process (a serial pool) and once
on the MPI pool (its workers, one rank each), alternating which goes first, after one run
on every worker and here (the JIT and the engines warm). Prints the wall time of each, the
median ratio, the largest difference between the forces of the two (round-off: 0) and the
load average before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

__all__ = ["main"]

KEYS = "tissue.E,tissue.c,friction.K,puncture.force,cutting.force,needle.depth0"


def main(argv=None) -> dict:
    from needle_dolfinx.calibration.pools import Pool, mpi_pool_workers, petsc_on_self
    petsc_on_self()
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration.simulator import SceneModel
    from benchmarks.fit_timing import motion
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--keys", default=KEYS)
    ap.add_argument("--scene", default="puncture.toml")
    ap.add_argument("--coarse", action="store_true", help="the --quick search model (h, Δt doubled)")
    args = ap.parse_args(argv)
    workers = mpi_pool_workers()
    if workers < 1:
        raise SystemExit("run it as: mpirun -n 3 --bind-to none python -m mpi4py.futures -m benchmarks.fit_pools")
    t, d = motion(np.random.default_rng(30))
    scene = sc.load(args.scene)
    model = SceneModel(scene, t, d, coarse=args.coarse)
    keys = args.keys.split(",")
    base = {k: scene.get_value(k) for k in keys}
    points = [base] + [{**base, k: base[k] + s * 1e-3 * abs(base[k])} for k in keys for s in (1, -1)]
    serial, pool = Pool({"m": model}, 1), Pool({"m": model}, workers)
    serial.run("m", [base], t.size)
    pool.run("m", [base] * workers, t.size)
    load0 = os.getloadavg()
    rows = []
    for i in range(args.pairs):
        timed = {}
        for name, p in ((("serial", serial), ("mpi", pool)) if i % 2 == 0 else (("mpi", pool), ("serial", serial))):
            w0 = time.perf_counter()
            out = p.run("m", points[1:], t.size)
            timed[name] = (time.perf_counter() - w0, [f for f, _, _ in out])
        diff = max(float(np.max(np.abs(a - b))) for a, b in zip(timed["serial"][1], timed["mpi"][1]))
        rows.append({"serial_s": timed["serial"][0], "mpi_s": timed["mpi"][0], "max_abs_diff_N": diff})
    pool.close()
    med = {k: float(np.median([r[k] for r in rows])) for k in ("serial_s", "mpi_s")}
    info = {"scene": args.scene, "coarse": args.coarse, "keys": keys, "runs_per_jacobian": len(points) - 1,
            "workers": workers, "cores": len(os.sched_getaffinity(0)), "n_steps": model.resolution["n_steps"],
            "pairs": rows, "median": med, "ratio_serial_to_mpi": med["serial_s"] / med["mpi_s"],
            "load_before": load0, "load_after": os.getloadavg()}
    print(json.dumps(info, indent=1))
    return info


if __name__ == "__main__":
    main()

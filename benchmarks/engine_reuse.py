"""Per-run cost of a fit's forward run, built anew against the engine's reuse, side by side.

    python -m benchmarks.engine_reuse [--pairs N] [--scene SCENE.toml] [--set KEY=VALUE ...]

Two models of one recording (the fit_timing motion: 30 s, ~100 Hz): one builds every run's
simulation anew (``SceneModel(reuse=False)``), the other reuses its engine's mesh,
integrator and band. Each pair runs both at the same new parameter values (E and friction
K moved by a few per cent, as a Jacobian's runs do), alternating which goes first, and
checks they agree to round-off. Prints (and returns) the wall and CPU time per run of
each, their medians, the ratio, and the load average before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

__all__ = ["main"]


def _timed(model, params):
    w0, c0 = time.perf_counter(), time.process_time()
    f = model.simulate(params)
    return f, time.perf_counter() - w0, time.process_time() - c0


def main(argv=None) -> dict:
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration.simulator import SceneModel
    from benchmarks.fit_timing import motion
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--scene", default="puncture.toml")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--coarse", action="store_true", help="the --quick search model (h, Δt doubled)")
    args = ap.parse_args(argv)
    t, d = motion(np.random.default_rng(30))
    scene = sc.load(args.scene, args.sets)
    fresh = SceneModel(scene, t, d, coarse=args.coarse, reuse=False)
    reused = SceneModel(scene, t, d, coarse=args.coarse, reuse=True)
    for m in (fresh, reused):  # the JIT and numba caches warm, the engine built
        m.simulate({})
    E, K = scene.get_value("tissue.E"), scene.get_value("friction.K")
    load0 = os.getloadavg()
    rows = []
    for i in range(args.pairs):
        p = {"tissue.E": E * (1 + 0.01 * (i + 1)), "friction.K": K * (1 - 0.01 * (i + 1))}
        order = (fresh, reused) if i % 2 == 0 else (reused, fresh)
        out = {id(m): _timed(m, p) for m in order}
        (ff, fw, fc), (rf, rw, rc) = out[id(fresh)], out[id(reused)]
        rows.append({"fresh_wall_s": fw, "fresh_cpu_s": fc, "reused_wall_s": rw, "reused_cpu_s": rc,
                     "max_rel_diff": float(np.max(np.abs(rf - ff)) / max(np.max(np.abs(ff)), 1e-300))})
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    info = {"scene": args.scene, "sets": args.sets, "coarse": args.coarse, "n_steps": reused.resolution["n_steps"],
            "pairs": rows, "median": med, "cpu_ratio_fresh_to_reused": med["fresh_cpu_s"] / med["reused_cpu_s"],
            "wall_ratio_fresh_to_reused": med["fresh_wall_s"] / med["reused_wall_s"],
            "engine": reused.engine.counts if reused.engine is not None else None,
            "load_before": load0, "load_after": os.getloadavg()}
    print(json.dumps({k: v for k, v in info.items() if k != "pairs"}, indent=1))
    return info


if __name__ == "__main__":
    main()

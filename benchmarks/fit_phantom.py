"""Cost and accuracy of the 7-key Zener fit of a synthetic phantom recording (axisymmetric, cone tip).

    python -m benchmarks.fit_phantom [--quick] [--jobs N] [--out DIR] [--coarse-keys K,K]
                                     [--mapping N] [--smoothing F,F] [--forward] [--central-smoothed] [--no-check]
                                     [--diff-step H] [--polish N]

The recording is made by ``phantom_axisym.toml`` itself: its needle force under the
scene's own motion (2 mm/s, 25 mm in, 5 s held, out: 30 s), 3000 irregular samples
(~100 Hz), 2 % noise and an offset, written in µs, mm and N (the force's sign flipped).
The fit of :data:`PARAMS` starts 30-40 % off the truth (needle.depth0 0.5 mm off).
Writes ``timing.json`` (runs per stage, per Jacobian, the mapping's, wall and CPU time,
the load, the values, errors and deviations in standard errors) into the fit's folder
and prints a summary line. The options are the levers of docs/design.md, "A 7-key fit
in minutes".
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from benchmarks.fit_timing import _cpu

__all__ = ["SCENE", "PARAMS", "START", "COLUMNS", "recording", "main"]

SCENE = "phantom_axisym.toml"
#: The Zener fit of a real recording: the tissue's three moduli and time, the friction,
#: the puncture and cutting forces, the tip's height above the surface at the first sample.
PARAMS = "tissue.E,tissue.E1,tissue.tau,friction.K,puncture.force,cutting.force,needle.depth0=-0.01:0"
#: The starts as factors of the truth.
START = {"tissue.E": 1.35, "tissue.E1": 0.7, "tissue.tau": 1.3, "friction.K": 1.3, "puncture.force": 0.65,
         "cutting.force": 1.4, "needle.depth0": 0.75}
#: The recording's columns: µs, mm, N (the load cell's sign flipped).
COLUMNS = "t=time*1e-6,depth=pz*1e-3,force=-fz"


def motion(scene, rng: np.random.Generator, n: int = 3000):
    """n irregular sample times (~100 Hz) over the scene's motion and the stage's displacement, m."""
    m = scene.motion
    ends = np.cumsum([0.0, m.t_insert, m.t_hold, m.t_retract, m.t_rest])
    span = float(ends[-1])
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, n - 1)) * span / (n - 1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t * (span / t[-1])
    top = m.speed * m.t_insert
    d = np.interp(t, ends, [0.0, top, top, top - m.speed * m.t_retract, top - m.speed * m.t_retract])
    return t, d


def recording(path: Path, seed: int = 30, noise: float = 0.02, offset: float = 0.03, sets=()) -> dict:
    """Write the synthetic recording of the scene (``sets`` applied) to ``path``.

    Returns:
        {"truth": key -> value, "one_run": {"wall_s", "cpu_s"}, "peak_N"}.
    """
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import simulator
    rng = np.random.default_rng(seed)
    truth = sc.load(SCENE, list(sets))
    t, d = motion(truth, rng)
    c0, w0 = time.process_time(), time.perf_counter()
    f = simulator.SceneModel(truth, t, d).simulate({})
    one = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
    meas = f + offset + noise * np.abs(f).max() * rng.standard_normal(t.size)
    with open(path, "w") as fh:
        fh.write("time,pz,fz\n")
        for i in range(t.size):
            fh.write(f"{t[i] * 1e6:.3f},{d[i] * 1e3:.6f},{-meas[i]:.6f}\n")
    keys = [k.split("=")[0] for k in PARAMS.split(",")]
    return {"truth": {k: truth.get_value(k) for k in keys}, "one_run": one, "peak_N": float(np.abs(f).max())}


def main(argv=None) -> dict:
    from needle_dolfinx import scene as sc
    from needle_dolfinx.calibration import fit_recording, simulator
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="results/fit-phantom")
    ap.add_argument("--seed", type=int, default=30)
    ap.add_argument("--coarse-keys", default=None, help="what --quick coarsens (default: the simulator's)")
    ap.add_argument("--coarsen", type=float, default=2.0)
    ap.add_argument("--mapping", type=int, default=None)
    ap.add_argument("--smoothing", default=None, help="the continuation widths as fractions of the span")
    ap.add_argument("--forward", action="store_true", help="forward differences")
    ap.add_argument("--no-check", action="store_true", help="no Jacobian check")
    ap.add_argument("--central-smoothed", action="store_true", help="central differences in the smoothed stages")
    ap.add_argument("--linear-mapping", action="store_true", help="the mapping's linearized extraction")
    ap.add_argument("--diff-step", type=float, default=None, help="the finite differences' relative step")
    ap.add_argument("--polish", type=int, default=None, help="--quick: the final model's Jacobians after the mapping")
    args = ap.parse_args(argv)
    from needle_dolfinx.calibration.pools import mpi_pool_workers, petsc_on_self
    if mpi_pool_workers():
        petsc_on_self()
    out = Path(args.out + ("-quick" if args.quick else ""))
    out.mkdir(parents=True, exist_ok=True)
    rec = out.parent / f"{out.name}.csv"
    made = recording(rec, args.seed)
    truth = made["truth"]
    start = sc.load(SCENE, [f"{k}={truth[k] * s!r}" for k, s in START.items()])
    options: dict = {}
    if args.mapping is not None:
        options["mapping"] = args.mapping
    if args.smoothing is not None:
        span = 30.0
        options["smoothing"] = tuple(float(x) * span for x in args.smoothing.split(",") if x)
    if args.forward:
        options["central"] = False
    if args.no_check:
        options["check_jacobian"] = False
    if args.central_smoothed:
        options["central_smoothed"] = True
    if args.linear_mapping:
        options["mapping_kind"] = "linear"
    if args.diff_step is not None:
        options["diff_step"] = args.diff_step
    if args.polish is not None:
        options["polish"] = args.polish
    keys_c = tuple(args.coarse_keys.split(",")) if args.coarse_keys else None
    factory = simulator.scene_factory(coarsen=args.coarsen, coarse_keys=keys_c)
    load0 = os.getloadavg()
    cpu0, wall0 = _cpu(), time.perf_counter()
    res, folder = fit_recording(rec, COLUMNS, start, PARAMS, factory, out=out, quick=args.quick, jobs=args.jobs,
                                overwrite=True, **options)
    cpu, wall = _cpu() - cpu0, time.perf_counter() - wall0
    keys = list(truth)
    opt = res.optimizer
    info = {"quick": args.quick, "argv": list(argv) if argv is not None else None, "options": {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()},
            "coarse_keys": keys_c, "coarsen": args.coarsen, "jobs": args.jobs, "truth": truth,
            "one_fine_run": made["one_run"], "peak_N": made["peak_N"], "status": res.status,
            "n_simulations": res.n_simulations, "rounds": opt.get("rounds"),
            "stages": [{k: s[k] for k in ("width_s", "nfev", "n_simulations")} for s in opt.get("stages", [])],
            "mapping": {k: v for k, v in res.resolution.get("mapping", {}).items() if k != "history"},
            "polish": res.resolution.get("polish"), "errors_from": res.resolution.get("errors"),
            "wall_s": wall, "cpu_s": cpu, "load_before": load0, "load_after": os.getloadavg(),
            "fitted": res.params, "std_errors": res.std_errors, "nrmse": res.nrmse,
            "error_rel": {k: res.params[k] / truth[k] - 1 for k in keys},
            "error_in_se": {k: (res.params[k] - truth[k]) / res.std_errors[k] for k in keys},
            "timing": res.timing, "untouched": res.untouched, "warnings": res.warnings,
            "jacobian_check": res.jacobian_check}
    (folder / "timing.json").write_text(json.dumps(info, indent=1))
    print(json.dumps({k: info[k] for k in ("quick", "status", "n_simulations", "rounds", "stages", "mapping", "polish",
                                           "wall_s", "cpu_s", "load_before", "load_after", "nrmse",
                                           "error_in_se", "timing")}))
    return info


if __name__ == "__main__":
    main()

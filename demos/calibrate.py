# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Calibrating the puncture scene against a measured force curve
#
# `needle-dolfinx fit` drives a scene with a recording's displacement and adjusts scene
# keys until the simulated needle force matches the measured one (bounded least squares,
# every forward run a full simulation); `needle-dolfinx compare` checks a fitted scene on a
# recording it was not fitted to. Here the "measurements" are synthetic: the puncture
# scene's own needle force (`puncture.toml`: a blunt needle indents the surface, punctures
# it at `puncture.force`, cuts and rubs its way in, is held and pulled out) under a
# measured-like motion, sampled at irregular ~100 Hz times, written in µs, mm and mN with
# the force's sign flipped, with 2 % noise and an offset, as a load cell and a linear stage
# would give them.
#
# Run as a script (`python demos/calibrate.py`, results in `results/calibrate/`) or as a
# notebook (`jupytext --to notebook demos/calibrate.py`). By default the scene runs at
# `puncture.toml`'s resolution over a 31 s trial and four keys are fitted (some minutes);
# `NEEDLE_DEMO_FAST=1`: a coarse mesh and Δt, a 12 s trial starting 2 mm above the surface,
# two keys. The fits here run in this process (`jobs=1`); with `jobs > 1` (the CLI's
# `--jobs`, default the core count) the forward runs go to worker processes, and a script
# must then keep its work under `if __name__ == "__main__":`.

# +
import json
import os
import tomllib
from pathlib import Path

import numpy as np

from needle_dolfinx import scene as sc
from needle_dolfinx.calibration import simulator
from needle_dolfinx.calibration import compare_recording, fit_recording

FAST = bool(os.environ.get("NEEDLE_DEMO_FAST"))
OUT = Path("results") / "calibrate"
OUT.mkdir(parents=True, exist_ok=True)
# the coarse model of the fast form: 8 mm elements, 1 mm along the path, 20 ms steps
BASE = ["mesh.h=0.008", "mesh.h_path=0.001", "time.dt=0.02", "needle.depth0=-0.002"] if FAST else []
SPAN = 12.0 if FAST else 31.0  # s
KEYS = ["tissue.E", "puncture.force"] if FAST else ["tissue.E", "tissue.c", "friction.K", "puncture.force"]
OFF = {"tissue.E": 1.4, "tissue.c": 0.65, "friction.K": 1.35, "puncture.force": 0.7}  # the starts / truth


def trial(seed):
    """Irregular ~100 Hz sample times, s, and the stage's displacement, m: in at 2 mm/s for
    40 % of the trial (through the puncture), held 15 %, out to the start."""
    rng = np.random.default_rng(seed)
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, int(100 * SPAN))) / 100.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= SPAN]
    ti = 0.4 * SPAN
    return rng, t, np.interp(t, [0, ti, ti + 0.15 * SPAN, 0.95 * SPAN, SPAN], [0, 0.002 * ti, 0.002 * ti, 0, 0])


def record(path, scene, seed, noise=0.02, offset=0.04):
    """Write a synthetic recording of ``scene`` (µs, mm, mN, sign flipped)."""
    rng, t, d = trial(seed)
    f = simulator.SceneModel(scene, t, d).simulate({})
    meas = f + offset + noise * np.abs(f).max() * rng.standard_normal(t.size)
    with open(path, "w") as fh:
        fh.write("time_us,stage_mm,fz_mN\n")
        for i in range(t.size):
            fh.write(f"{t[i] * 1e6:.1f},{d[i] * 1e3:.5f},{-meas[i] * 1e3:.4f}\n")
    return path


COLUMNS = "t=time_us*1e-6,depth=stage_mm*1e-3,force=-fz_mN*1e-3"
truth = sc.load("puncture.toml", BASE)
rec1 = record(OUT / "trial1.csv", truth, seed=1)
# -

# ## Fit
#
# The scene to fit starts 30-40 % off the truth in every fitted key; `--params` names the
# keys (with optional bounds). The equivalent command line (fast form):
#
# ```sh
# needle-dolfinx fit trial1.csv --columns "t=time_us*1e-6,depth=stage_mm*1e-3,force=-fz_mN*1e-3" \
#     --scene puncture.toml --set tissue.E=28000.0 --set puncture.force=0.21 \
#     --params tissue.E,puncture.force
# ```
#
# The fit first matches the curves averaged over wide windows (the puncture far from the
# measured one leaves the plain residual no slope towards it), then the curves themselves.

# +
start = sc.load("puncture.toml", BASE + [f"{k}={truth.get_value(k) * OFF[k]!r}" for k in KEYS])
res, folder = fit_recording(rec1, COLUMNS, start, ",".join(KEYS), simulator.scene_factory(),
                            out=OUT / "fit", overwrite=True, jobs=1)
for k, v in res.params.items():
    print(f"{k:15s} {v:10.5g} ± {res.std_errors[k]:.2g}   (truth {truth.get_value(k):g}, "
          f"start {res.start[k]:g})")
print(f"{res.status}; NRMSE {res.nrmse:.4f}; {res.n_simulations} simulations in {res.wall_s:.1f} s")
# -

# fit.png: the measured and simulated force against time and against displacement,
# the residuals beneath.
#
# ![fit](results/calibrate/fit/fit.png)

# ## Compare on a second trial
#
# The fitted scene (fitted.toml) driven by another recording (other sample times, noise
# and offset): its NRMSE is the noise level.

# +
rec2 = record(OUT / "trial2.csv", truth, seed=2, offset=-0.02)
fitted = sc.from_dict(tomllib.loads((folder / "fitted.toml").read_text()))
metrics, cfolder = compare_recording(fitted, rec2, COLUMNS, simulator.scene_factory(), out=OUT / "compare",
                                     overwrite=True)
print(f"second trial: NRMSE {metrics['nrmse']:.4f}, R² {metrics['r2']:.4f}, "
      f"puncture time error {metrics['puncture_time_error_s']} s")
# -

# ## Which tissue model? Kelvin–Voigt against Zener by AIC
#
# A Zener (standard linear solid) tissue relaxes in the hold as a Kelvin–Voigt one cannot:
# fitting the same recording with the Zener form (E, E1) and with Kelvin–Voigt (E, c), the
# smaller AIC picks the model the data support (each fit's AIC counts its parameters; here
# both have two). The recording is of a short friction-only scene (`fast.toml` on a
# 40 x 30 mm block: in 15 mm, held 0.5 s, partly out); both fits take forward differences
# of 1 % (`diff_step=1e-2`): through the stick–slip friction the simulated force is rough
# in the moduli on the 0.1 % scale.

# +
BLOCK = ["mesh.width=0.04", "mesh.height=0.03", "mesh.x_contact=0.02"]
ZENER = ['tissue.model="zener"', "tissue.tau=0.3"]


def short_trial(seed):
    """3 s at ~100 Hz: 0.2 s at rest 2 mm above the surface, 15 mm in, held, 7 mm out."""
    rng = np.random.default_rng(seed)
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, 300)) / 100.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= 3.0]
    return rng, t, np.interp(t, [0, 0.2, 1.7, 2.2, 3.0], [0, 0, 0.015, 0.015, 0.008])


rng, t3, d3 = short_trial(10)
f3 = simulator.SceneModel(sc.load("fast.toml", BLOCK + ZENER + ["tissue.E1=30000.0"]), t3, d3).simulate({})
m3 = f3 + 0.05 + 0.02 * np.abs(f3).max() * rng.standard_normal(t3.size)
rec3 = OUT / "zener.csv"
with open(rec3, "w") as fh:
    fh.write("time_us,stage_mm,fz_mN\n")
    for i in range(t3.size):
        fh.write(f"{t3[i] * 1e6:.1f},{d3[i] * 1e3:.5f},{-m3[i] * 1e3:.4f}\n")
fits = {}
for name, extra, params in [("zener", ZENER + ["tissue.E=18000.0", "tissue.E1=27000.0"], "tissue.E,tissue.E1"),
                            ("kelvin-voigt", ["tissue.E=20000.0"], "tissue.E,tissue.c")]:
    r, _ = fit_recording(rec3, COLUMNS, sc.load("fast.toml", BLOCK + extra), params, simulator.scene_factory(),
                         out=OUT / f"fit-{name}", overwrite=True, jobs=1, smoothing=(), diff_step=1e-2)
    fits[name] = r
    print(f"{name:13s} AIC {r.aic:9.1f}  NRMSE {r.nrmse:.4f}  {r.params}")
print("lower AIC:", min(fits, key=lambda n: fits[n].aic))
(OUT / "summary.json").write_text(json.dumps(
    {"fast": FAST, "truth": {k: truth.get_value(k) for k in KEYS}, "fit": res.as_dict()["params"],
     "std_errors": res.as_dict()["std_errors"], "fit_nrmse": res.nrmse, "compare_nrmse": metrics["nrmse"],
     "aic": {n: r.aic for n, r in fits.items()}, "zener": fits["zener"].params,
     "zener_nrmse": fits["zener"].nrmse}, indent=1))

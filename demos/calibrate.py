# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Calibrating a scene against a measured force curve
#
# `needle-dolfinx fit` drives a scene with a recording's displacement and adjusts scene
# keys until the simulated force matches the measured one (bounded least squares, every
# forward run a full simulation); `needle-dolfinx compare` checks a fitted scene on a
# recording it was not fitted to. Here the "measurements" are synthetic: the simulator's
# own force under a measured-like motion, sampled at irregular ~100 Hz times, written in
# µs, mm and mN with the force's sign flipped, with 2 % noise and an offset, as a load cell
# and a linear stage would give them. The scene is the coarse friction-only `fast.toml` on
# a small block (its needle force is the friction along the shaft); the puncture scene is
# fitted the same way (tests/test_fitting.py).
#
# Run as a script (`python demos/calibrate.py`, results in `results/calibrate/`) or as a
# notebook (`jupytext --to notebook demos/calibrate.py`). `NEEDLE_DEMO_FAST=1`: a smaller
# block and fewer forward runs. The fits here run in this process (`jobs=1`); with
# `jobs > 1` (the CLI's `--jobs`, default the core count) the forward runs go to worker
# processes, and a script must then keep its work under `if __name__ == "__main__":`.

# +
import json
import os
from pathlib import Path

import numpy as np

from needle_dolfinx import fitting, scene as sc
from needle_dolfinx.calibration import compare_recording, fit_recording

FAST = bool(os.environ.get("NEEDLE_DEMO_FAST"))
OUT = Path("results") / "calibrate"
OUT.mkdir(parents=True, exist_ok=True)
BLOCK = ["mesh.width=0.04", "mesh.height=0.03", "mesh.x_contact=0.02"]
SPAN = 3.0 if FAST else 6.0  # s


def trial(seed):
    """Irregular ~100 Hz sample times, s, and the stage's displacement, m: at rest, in,
    held, partly out."""
    rng = np.random.default_rng(seed)
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, int(100 * SPAN))) / 100.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= SPAN]
    k = SPAN / 3.0
    return rng, t, np.interp(t, [0, 0.2 * k, 1.7 * k, 2.2 * k, 3.0 * k], [0, 0, 0.015, 0.015, 0.008])


def record(path, scene, seed, noise=0.02, offset=0.05):
    """Write a synthetic recording of ``scene`` (µs, mm, mN, sign flipped)."""
    rng, t, d = trial(seed)
    f = fitting.SceneModel(scene, t, d).simulate({})
    meas = f + offset + noise * np.abs(f).max() * rng.standard_normal(t.size)
    with open(path, "w") as fh:
        fh.write("time_us,stage_mm,fz_mN\n")
        for i in range(t.size):
            fh.write(f"{t[i] * 1e6:.1f},{d[i] * 1e3:.5f},{-meas[i] * 1e3:.4f}\n")
    return path


COLUMNS = "t=time_us*1e-6,depth=stage_mm*1e-3,force=-fz_mN*1e-3"
truth = sc.load("fast.toml", BLOCK + ([] if FAST else ["time.dt=0.002"]))
rec1 = record(OUT / "trial1.csv", truth, seed=1)
# -

# ## Fit
#
# The scene to fit starts 40 % off in E and 34 % off in K; `--params` names the keys (with
# optional bounds). The equivalent command line:
#
# ```sh
# needle-dolfinx fit trial1.csv --columns "t=time_us*1e-6,depth=stage_mm*1e-3,force=-fz_mN*1e-3" \
#     --scene fast.toml --set tissue.E=28000.0 --set friction.K=33.0 --params tissue.E=1e3:1e6,friction.K
# ```

# +
start = sc.load("fast.toml", BLOCK + ([] if FAST else ["time.dt=0.002"]) + ["tissue.E=28000.0", "friction.K=33.0"])
res, folder = fit_recording(rec1, COLUMNS, start, "tissue.E=1e3:1e6,friction.K", fitting.scene_factory(),
                            out=OUT / "fit", overwrite=True, jobs=1, smoothing=() if FAST else None)
for k, v in res.params.items():
    print(f"{k:12s} {v:10.5g} ± {res.std_errors[k]:.2g}   (truth {truth.get_value(k):g})")
print(f"{res.status}; NRMSE {res.nrmse:.4f}; {res.n_simulations} simulations in {res.wall_s:.1f} s")
# -

# fit.png: the measured and simulated force against time and against displacement,
# the residuals beneath.
#
# ![fit](results/calibrate/fit/fit.png)

# ## Compare on a second trial
#
# The fitted scene (fitted.toml) driven by another recording: its NRMSE is the noise level.

# +
import tomllib  # noqa: E402

rec2 = record(OUT / "trial2.csv", truth, seed=2, offset=-0.02)
fitted = sc.from_dict(tomllib.loads((folder / "fitted.toml").read_text()))
metrics, cfolder = compare_recording(fitted, rec2, COLUMNS, fitting.scene_factory(), out=OUT / "compare",
                                     overwrite=True)
print(f"second trial: NRMSE {metrics['nrmse']:.4f}, R² {metrics['r2']:.4f}")
# -

# ## Which tissue model? Kelvin–Voigt against Zener by AIC
#
# A Zener (standard linear solid) tissue relaxes during the hold; fitting the same
# recording with the Zener form and with Kelvin–Voigt, the smaller AIC picks the model
# the data support (each fit's AIC counts its parameters). Both fits take forward
# differences of 1 % (`diff_step=1e-2`) rather than the default 0.1 %: through the
# stick–slip friction the simulated force is rough in E on the 0.1 % scale (measured: with
# 1e-3 the Zener fit stopped at its start, E and E1 within 0.4 % of it).

# +
zener = sc.load("fast.toml", BLOCK + ["tissue.model=\"zener\"", "tissue.E1=30000.0", "tissue.tau=0.3"])
rec3 = record(OUT / "zener.csv", zener, seed=3)
fits = {}
for name, scene_, params in [
        ("zener", sc.load("fast.toml", BLOCK + ["tissue.model=\"zener\"", "tissue.E1=20000.0",
                                                "tissue.tau=0.3", "tissue.E=15000.0"]),
         "tissue.E,tissue.E1"),
        ("kelvin-voigt", sc.load("fast.toml", BLOCK + ["tissue.E=15000.0"]), "tissue.E,tissue.c")]:
    r, _ = fit_recording(rec3, COLUMNS, scene_, params, fitting.scene_factory(), out=OUT / f"fit-{name}",
                         overwrite=True, jobs=1, smoothing=(), diff_step=1e-2)
    fits[name] = r
    print(f"{name:13s} AIC {r.aic:9.1f}  NRMSE {r.nrmse:.4f}  {r.params}")
print("lower AIC:", min(fits, key=lambda n: fits[n].aic))
(OUT / "summary.json").write_text(json.dumps(
    {"fit": res.as_dict()["params"], "compare_nrmse": metrics["nrmse"],
     "aic": {n: r.aic for n, r in fits.items()}, "zener": fits["zener"].params,
     "zener_nrmse": fits["zener"].nrmse}, indent=1))

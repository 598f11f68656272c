"""The phantom scene (axisymmetric, cone tip, Zener tissue): a fit of its own noisy recording
recovers the truth set here within 3 standard errors; ``compare`` under ``mpirun -n 2``
equals the one-process run; ``fit --models`` with a ``-prony`` form plans and runs.

Recordings are written as a load cell's file: µs, mm and N columns, the force's sign
flipped, ~100 Hz irregular times, 2 % noise and an offset.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import FULL

from needle_dolfinx import scene as sc
from needle_dolfinx.calibration import compare_recording, fit_recording, simulator

REPO = Path(__file__).resolve().parents[1]
SCENE = "phantom_axisym.toml"
COLUMNS = "t=time*1e-6,depth=pz*1e-3,force=-fz"
#: The truth of every recording here, set in the test (the scene's own values, spelled out).
TRUTH = {"tissue.E": 100e3, "tissue.E1": 60e3, "tissue.tau": 1.0, "friction.K": 50.0, "puncture.force": 1.0,
         "cutting.force": 0.1, "needle.depth0": -0.002}


def write_recording(path: Path, ends, depths, n: int, seed: int, sets=(), noise=0.02, offset=0.03):
    """A recording of the truth driven by the stage path (ends, s; depths, m): (truth scene, force)."""
    rng = np.random.default_rng(seed)
    span = float(ends[-1])
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, n - 1)) * span / (n - 1)
    t = np.concatenate([[0.0], np.cumsum(dt)]) * 1.0
    t *= span / t[-1]
    d = np.interp(t, ends, depths)
    truth = sc.load(SCENE, [f"{k}={v!r}" for k, v in TRUTH.items()] + list(sets))
    f = simulator.SceneModel(truth, t, d).simulate({})
    meas = f + offset + noise * np.abs(f).max() * rng.standard_normal(n)
    rows = [f"{t[i] * 1e6:.3f},{d[i] * 1e3:.6f},{-meas[i]:.6f}" for i in range(n)]
    path.write_text("time,pz,fz\n" + "\n".join(rows) + "\n")
    return truth, f


def check_within(res, keys, factor=3.0):
    """Each key's truth within ``factor`` standard errors of the fit."""
    assert res.status == "converged", res.message
    for k in keys:
        v, se = TRUTH[k], res.std_errors[k]
        assert 0 < se < 0.1 * abs(v), (k, res.params[k], v, se)
        assert abs(res.params[k] - v) < factor * se, (k, res.params[k], v, se, (res.params[k] - v) / se)
    assert 0.015 < res.nrmse < 0.025, res.nrmse  # the 2 % noise


#: The 7-key fit's starts as factors of the truth (needle.depth0: 0.5 mm off).
START7 = {"tissue.E": 1.35, "tissue.E1": 0.7, "tissue.tau": 1.3, "friction.K": 1.3, "puncture.force": 0.65,
          "cutting.force": 1.4, "needle.depth0": 0.75}


@pytest.mark.slow
def test_phantom_fit_recovers_the_truth(tmp_path):
    if FULL:  # the 30 s recording of the whole motion, the 7 keys by --quick
        ends, depths, n, sets = [0, 12.5, 17.5, 30.0], [0, 0.025, 0.025, 0.0], 3000, []
        keys = list(START7)
        quick, options = True, {}
    else:  # reduced: 7 s (the puncture at ~4 s, 1 s of friction, a partial retraction), 3 keys, Δt = 40 ms
        ends, depths, n, sets = [0, 5.0, 5.5, 7.0], [0, 0.010, 0.010, 0.007], 700, ["time.dt=0.04"]
        keys = ["tissue.E", "friction.K", "puncture.force"]
        quick, options = False, {"smoothing": (0.7,)}
    truth, f = write_recording(tmp_path / "r.csv", ends, depths, n, seed=30, sets=sets)
    assert f.max() > 0.9 and f.min() < -0.2  # an indentation to the puncture, the shaft's drag out
    start = sets + [f"{k}={TRUTH[k] * START7[k]!r}" for k in keys]
    spec = ",".join(k + ("=-0.01:0" if k == "needle.depth0" else "") for k in keys)
    res, _ = fit_recording(tmp_path / "r.csv", COLUMNS, sc.load(SCENE, start), spec, simulator.scene_factory(),
                           out=tmp_path / "fit", jobs=2, figure=False, quick=quick, **options)
    print("phantom fit:", res.n_simulations, "runs", {k: (res.params[k] - TRUTH[k]) / res.std_errors[k] for k in keys})
    check_within(res, keys)


def _mpirun() -> list[str] | None:
    exe = shutil.which("mpirun")
    return None if exe is None else [exe, "--allow-run-as-root", "--oversubscribe", "-n", "2"]


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(_mpirun() is None, reason="no mpirun")
def test_compare_under_mpirun_equals_one_process(tmp_path):
    # 3 s: 1 s in air, 2 s of indentation by the cone, a hold and a partial retraction
    write_recording(tmp_path / "r.csv", [0, 2.0, 2.5, 3.0], [0, 0.004, 0.004, 0.003], 300, seed=5)
    one, _ = compare_recording(sc.load(SCENE), tmp_path / "r.csv", COLUMNS, simulator.scene_factory(),
                               out=tmp_path / "one", figure=False)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "OPAL_"))}
    p = subprocess.run(_mpirun() + [sys.executable, "-m", "needle_dolfinx", "compare", SCENE, "r.csv",
                                    "--columns", COLUMNS, "--out", "two"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr
    assert sum("rmse " in ln for ln in p.stdout.splitlines()) == 1, p.stdout  # rank 0 alone says it
    two = json.loads((tmp_path / "two" / "compare.json").read_text())
    assert json.loads((tmp_path / "one" / "compare.json").read_text())["ranks"] == 1
    assert two["ranks"] == 2  # the one simulation ran over both ranks
    assert (tmp_path / "two" / "compare.png").is_file()
    assert 0.015 < one["nrmse"] < 0.025, one  # the truth against its own recording: the 2 % noise
    for k in ("rmse_N", "peak_force_simulated_N", "puncture_time_simulated_s"):
        a, b = one[k], two[k]
        assert (a is None and b is None) or abs(a - b) <= 1e-9 * max(1.0, abs(a)), (k, a, b)


class Planned(Exception):
    """Raised by a stand-in fit: the model's scene and keys were seen."""


def test_models_plan_a_prony_term_on_a_scene_without_one(tmp_path):
    # a loaded scene holds prony_g = [] (elastic): the -prony form gets its one term
    from needle_dolfinx.calibration.models import fit_models
    seen = []

    def fit_one(paths, columns, scene, spec, out):
        seen.append((scene["tissue"]["model"], list(scene["tissue"]["prony_g"]), list(scene["tissue"]["prony_tau"]),
                     spec))
        raise Planned  # the plan is what is checked, not a fit

    with pytest.raises(Planned):
        fit_models(["r.csv"], COLUMNS, sc.load(SCENE), "tissue.E", "ogden-prony", fit_one, out=tmp_path / "m")
    assert seen == [("ogden", [0.5], [1.0], "tissue.E,tissue.ogden_alpha,tissue.prony_g[0],tissue.prony_tau[0]")]


@pytest.mark.slow
def test_an_ogden_prony_run_whose_tip_touches_at_a_step(tmp_path):
    # the tip reaches the surface exactly at t = 1 s, a step: that step's Newton starts from
    # the rest state with nothing loading it (its residual rounding alone); the run goes on
    t = np.linspace(0.0, 2.0, 101)
    d = np.interp(t, [0, 2.0], [0, 0.004])
    s = sc.load(SCENE, ['tissue.model="ogden"', "tissue.prony_g=[0.5]", "tissue.prony_tau=[1.0]"])
    f = simulator.SceneModel(s, t, d).simulate({})
    assert np.all(np.abs(f[t < 0.95]) < 1e-9) and f[-1] > 0.05, (f[t < 0.95].max(), f[-5:])
    assert np.all(np.diff(f[t > 1.1]) > 0)  # the cone indents the tissue deeper and deeper

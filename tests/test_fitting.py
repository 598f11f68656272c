"""The simulator as a calibration's forward model, and the ``fit``/``compare`` commands.

A short friction-only scene (a 40 x 30 mm block, 4 mm elements, 4 ms steps) driven by a
measured insert-hold-retract displacement; the synthetic recordings are the simulator's own
force in other units (µs, mm, mN, the sign flipped) with noise and an offset. The expected
values are the truth the recordings were made with, the scene's own phases run without the
model, and global equilibrium (the bottom's reaction against the friction in a hold).
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest

from conftest import FULL, reaped
from needle_dolfinx import cli, scene as sc
from needle_dolfinx.calibration import simulator
from needle_dolfinx.lcm import puncture_timing
from needle_dolfinx.calibration import (ForwardRuns, ParamsError, apply_params, compare_recording,
                                        fit_recording, parse_params)
from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.simulation import Simulation

SHORT = ["mesh.width=0.04", "mesh.height=0.03", "mesh.x_contact=0.02"]
TRUTH = {"tissue.E": 20000.0, "friction.K": 50.0}
COLUMNS = "t=time*1e-6,depth=pz*1e-3,force=-fz*1e-3"


def short_scene(extra=()):
    return sc.load("fast.toml", SHORT + list(extra))


def measured_motion(rng, rate=100.0):
    """Irregular ~100 Hz sample times (s) and the stage displacement (m): 0.2 s at rest
    with the tip 2 mm above the surface, 15 mm in over 1.5 s, hold 0.5 s, 7 mm out."""
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, int(3.0 * rate))) / rate
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= 3.0]
    return t, np.interp(t, [0, 0.2, 1.7, 2.2, 3.0], [0, 0, 0.015, 0.015, 0.008])


def write_recording(path, t, d, f, rng, noise=0.02, offset=0.05):
    """µs, mm and mN with the sign flipped; ``noise`` relative to the peak force, N offset."""
    meas = f + offset + noise * np.abs(f).max() * rng.standard_normal(f.size)
    with open(path, "w") as fh:
        fh.write("time,pz,fz\n")
        for i in range(t.size):
            fh.write(f"{(t[i] + 0.5) * 1e6:.3f},{(d[i] + 0.004) * 1e3:.6f},{-meas[i] * 1e3:.6f}\n")


@pytest.fixture(scope="module")
def truth():
    rng = np.random.default_rng(3)
    t, d = measured_motion(rng)
    model = simulator.SceneModel(short_scene(), t, d)
    return t, d, model.simulate({}), model


@pytest.mark.slow
def test_table_of_the_phases_equals_the_phases():
    s = short_scene(["time.t_end=1.2", "motion.t_insert=0.6", "motion.t_hold=0.2", "motion.t_retract=0.3"])
    rows = []
    Simulation.from_scene(s).run(on_step=rows.append)
    t_ref = np.array([r["t"] for r in rows])
    f_ref = np.array([r["friction_total"] for r in rows])
    v = s["motion"]["speed"]
    t_tab = np.array([0.0, 0.6, 0.8, 1.1, 1.2])
    d_tab = np.array([0.0, 0.6 * v, 0.6 * v, 0.3 * v, 0.3 * v])
    model = simulator.SceneModel(s, t_tab, d_tab)
    t, d, f = model.series({})
    assert t[0] == 0.0 and f[0] == 0.0
    np.testing.assert_allclose(t[1:], t_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, np.interp(t, t_tab, d_tab), rtol=0, atol=1e-12)
    assert np.abs(f_ref).max() > 0.1
    np.testing.assert_allclose(f[1:], f_ref, rtol=0, atol=1e-10 * np.abs(f_ref).max())


@pytest.mark.slow
def test_force_sampled_at_the_measured_times_and_the_bottom_force(truth):
    t, d, f, model = truth
    ts, ds, fs = model.series({})
    assert ts[-1] >= t[-1] and model.resolution["n_steps"] == round(ts[-1] / 0.004)
    # each sample reads the curve's mean over a window centred on it, half the larger
    # neighbouring interval either side (quadrature of the step curve, densely)
    h = np.diff(t)
    half = 0.5 * np.maximum(np.concatenate([h[:1], h]), np.concatenate([h, h[-1:]]))
    for i in range(0, t.size, 37):
        x = np.linspace(t[i] - half[i], t[i] + half[i], 20_001)
        assert f[i] == pytest.approx(np.trapz(np.interp(x, ts, fs), x) / (2 * half[i]), abs=1e-7)
    # away from the kinks (the hold, the reversal: the friction switches within a step) the
    # window means are the values at the samples
    assert np.median(np.abs(f - np.interp(t, ts, fs))) < 1e-3 * np.abs(fs).max()
    assert np.all(f[t < 0.2] == 0.0) and f.max() > 0.3  # in air, then resisting insertion
    assert f[(t > 2.3)].max() < 0  # retracting: the tissue pulls the needle
    # the bottom's reaction along the axis is the friction in a quasi-static hold
    bottom = simulator.SceneModel(short_scene(), t, d, force="bottom_force").simulate({})
    # (the samples after the hold's last step are interpolated with the first retraction
    # step, where the friction has already switched: left out)
    hold = (t > 2.0) & (t < 2.19)
    np.testing.assert_allclose(bottom[hold], f[hold], rtol=0.01)


@pytest.mark.slow
def test_bottom_force_along_the_axis_in_3d():
    # a tilted needle in a coarse 3D box: the bottom's reaction along the axis, -(R · n),
    # takes all three components (z is up in 3D)
    scene = sc.from_dict({"mesh": {"dim": 3, "h": 0.016, "h_path": 0.004}, "time": {"dt": 0.02},
                          "needle": {"tilt_deg": 20.0}, "output": {"interval": 0.0, "figures": False}})
    t = np.linspace(0.0, 1.0, 51)
    d = 0.013 * t
    ts, _, fs = simulator.SceneModel(scene, t, d, force="bottom_force").series({})
    rows = []
    sim = Simulation.from_scene(simulator.SceneModel(scene, t, d).run_scene({}),
                                motion=TableMotion(t, d, offset=scene["needle"]["depth0"]))
    sim.run(on_step=rows.append)
    n = np.asarray(sim.needle.n, float)
    assert n.size == 3 and abs(n[2]) > 0.9 and abs(n[0]) > 0.3  # 20° off the vertical
    ref = [-(r["bottom_force_x"] * n[0] + r["bottom_force_y"] * n[1] + r["bottom_force_z"] * n[2]) for r in rows]
    assert max(abs(x) for x in ref) > 1e-3
    np.testing.assert_allclose(fs[1:], ref, rtol=0, atol=1e-12)


def test_coarse_model_resolution():
    t = np.linspace(0.0, 1.0, 11)
    m = simulator.SceneModel(short_scene(["mesh.h_path=0.002"]), t, 0.01 * t, coarse=True)
    s = m.run_scene({"tissue.E": 3e4})
    assert (s["mesh"]["h"], s["mesh"]["h_path"], s["time"]["dt"]) == (0.008, 0.004, 0.008)
    assert s["tissue"]["E"] == 3e4 and s["output"]["interval"] == 0.0
    assert m.resolution["coarse"] is True and m.resolution["mesh.h"] == 0.008
    assert s["time"]["t_end"] == pytest.approx(1.0)


def forbidden(*args, **kwargs):
    raise AssertionError("a simulation was built before the inputs were checked")


@pytest.mark.parametrize("disp, span, words", [
    (0.05, 1.0, ["the recording's deepest displacement", "out of the block"]),
    (0.001, 1.0, ["never brings the tip into the tissue"]),
    # 2 m/s: 8 mm a 4 ms step, more than one element (mesh.h = 4 mm, no refined path)
    (0.02, 0.01, ["recording moves the needle at up to 2 m/s", "time.dt <= 0.002"]),
])
def test_bad_motion_refused_before_any_simulation(monkeypatch, disp, span, words):
    monkeypatch.setattr(Simulation, "from_scene", forbidden)
    t = np.linspace(0.0, span, 11)
    with pytest.raises(sc.SceneError) as e:
        simulator.SceneModel(short_scene(), t, disp * t / span)
    assert "\n" not in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


def test_the_step_check_judges_the_recording_speed_not_the_scene_speed(monkeypatch):
    # the scene's own motion.speed (2 m/s: 8 mm a step, refused on its own) plays no part:
    # a recording at 10 mm/s is accepted; the scene keeps its phases (no rewrite) and is
    # checked with the recording's motion, the one it runs
    monkeypatch.setattr(Simulation, "from_scene", forbidden)
    scene = {sec: dict(keys) for sec, keys in short_scene().items()}
    scene["motion"]["speed"] = 2.0
    t = np.linspace(0.0, 1.0, 11)
    m = simulator.SceneModel(scene, t, 0.01 * t)
    s = m.run_scene({})
    assert s["motion"]["speed"] == 2.0 and isinstance(s.checked_motion, TableMotion)
    assert np.max(np.abs(np.diff(s.checked_motion.depths) / np.diff(s.checked_motion.times))) == pytest.approx(0.01)


@pytest.mark.slow
def test_runs_in_worker_processes_equal_the_runs_here(truth):
    t, d, f, model = truth
    points = [{"tissue.E": 2.5e4}, {"friction.K": 40.0}]
    here = [model.simulate(p) for p in points]
    with ForwardRuns(model, t.size, jobs=2) as runs:
        there = runs.run(points + [{"tissue.E": -1.0}])
    for a, b in zip(here, there):
        np.testing.assert_array_equal(a, b)
    assert there[2] is None and runs.n_failed == 1 and "tissue.E" in runs.failures[0]


@pytest.mark.slow
def test_fit_recovers_the_truth_from_its_own_noisy_recording(truth, tmp_path):
    t, d, f, _ = truth
    path = tmp_path / "trial.csv"
    write_recording(path, t, d, f, np.random.default_rng(4))
    start = short_scene(["tissue.E=28000.0", "friction.K=33.0"])  # +40 %, -34 %
    res, folder = fit_recording(path, COLUMNS, start, "tissue.E=1e3:1e6,friction.K", simulator.scene_factory(),
                                out=tmp_path / "fit", jobs=1, smoothing=())
    assert res.status == "converged", res.message
    for k, v in TRUTH.items():
        assert abs(res.params[k] / v - 1) < 0.03, (k, res.params[k])
        assert abs(res.params[k] - v) < 3 * res.std_errors[k], (k, res.params[k], res.std_errors[k])
    assert 0.015 < res.nrmse < 0.025  # the 2 % noise
    data = json.loads((folder / "fit.json").read_text())
    assert data["resolution"]["final"]["force"] == "needle_force"
    assert data["recording"]["tare"]["offset_N"] == pytest.approx(0.05, abs=0.01)
    fitted = tomllib.loads((folder / "fitted.toml").read_text())
    assert fitted["tissue"]["E"] == pytest.approx(res.params["tissue.E"])


def run_cli(args, cwd):
    return subprocess.run([sys.executable, "-m", "needle_dolfinx.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_cli_fit_quick_then_compare(truth, tmp_path):
    t, d, f, _ = truth
    write_recording(tmp_path / "a.csv", t, d, f, np.random.default_rng(5))
    sets = [a for s in SHORT + ["tissue.E=26000.0"] for a in ("--set", s)]
    r = run_cli(["fit", "a.csv", "--columns", COLUMNS, "--scene", "fast.toml", *sets,
                 "--params", "tissue.E", "--quick", "--jobs", "1", "--diff-step", "2e-3"], tmp_path)
    assert r.returncode == 0, r.stderr
    folder = tmp_path / "results" / "fit-a"
    assert json.loads((folder / "fit.json").read_text())["optimizer"]["diff_step"] == 2e-3
    assert all(line.startswith("needle-dolfinx: warning: ") for line in r.stderr.splitlines()), r.stderr
    data = json.loads((folder / "fit.json").read_text())
    res = data["resolution"]
    assert res["quick"] and res["search"]["mesh.h"] == 0.008 and res["final"]["mesh.h"] == 0.004
    assert res["search"]["time.dt"] == 0.008 and res["final"]["time.dt"] == 0.004
    # the coarse search is not the fine model: within 10 % of the truth
    assert abs(data["params"]["tissue.E"] / 2e4 - 1) < 0.1, data["params"]
    assert "tissue.E =" in r.stdout and "simulations" in r.stdout
    # compare the truth on a second trial: the noise level
    rng = np.random.default_rng(6)
    t2, d2 = measured_motion(rng)
    f2 = simulator.SceneModel(short_scene(), t2, d2).simulate({})
    write_recording(tmp_path / "b.csv", t2, d2, f2, rng, offset=-0.02)
    truth_scene = tmp_path / "truth.toml"
    truth_scene.write_text(sc.dumps(short_scene()))
    r = run_cli(["compare", "truth.toml", "b.csv", "--columns", COLUMNS, "--out", "cmp"], tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert 0.015 < m["nrmse"] < 0.025, m["nrmse"]
    assert (tmp_path / "cmp" / "compare.png").is_file()
    # the folder is refused now, before any simulation
    r = run_cli(["compare", "truth.toml", "b.csv", "--columns", COLUMNS, "--out", "cmp"], tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--overwrite" in r.stderr


@pytest.mark.slow
def test_cli_fit_stopped_by_ctrl_c_keeps_the_best_point(truth, tmp_path):
    # fit.json says "running" with the best point while the fit runs; Ctrl-C (SIGINT to
    # the whole process group: the fit and its workers) ends it with that point in
    # fit.json and fitted.toml, exit code 130, one line
    t, d, f, _ = truth
    write_recording(tmp_path / "a.csv", t, d, f, np.random.default_rng(5))
    sets = [a for s in SHORT + ["tissue.E=26000.0", "friction.K=35.0"] for a in ("--set", s)]
    out = tmp_path / "fit"
    cmd = [sys.executable, "-m", "needle_dolfinx", "fit", "a.csv", "--columns", COLUMNS, "--scene", "fast.toml",
           *sets, "--params", "tissue.E,friction.K", "--jobs", "2", "--out", str(out)]

    def running() -> dict:
        try:
            data = json.loads((out / "fit.json").read_text())
        except (OSError, ValueError):
            return {}
        return data if data.get("status") == "running" else {}
    with reaped(subprocess.Popen(cmd, cwd=tmp_path, text=True, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, start_new_session=True)) as p:
        t0 = time.monotonic()
        while running().get("n_simulations", 0) < 6:
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 240, "no running fit.json"
            time.sleep(0.05)
        seen = running()
        assert seen["params"].keys() == {"tissue.E", "friction.K"} and seen["rmse_N"] > 0
        os.killpg(p.pid, signal.SIGINT)
        t1 = time.monotonic()
        _, err = p.communicate(timeout=60)
        stop_s = time.monotonic() - t1
    assert p.returncode == 130, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: warning: fit interrupted by SIGINT"), err
    assert stop_s < 5.0, stop_s  # the workers are ended, not waited for
    data = json.loads((out / "fit.json").read_text())
    assert data["status"] == "interrupted" and data["n_simulations"] >= seen["n_simulations"]
    assert data["rmse_N"] <= seen["rmse_N"] and all(v is None for v in data["std_errors"].values())
    fitted = tomllib.loads((out / "fitted.toml").read_text())
    assert fitted["tissue"]["E"] == data["params"]["tissue.E"]
    assert fitted["friction"]["K"] == data["params"]["friction.K"]
    rows = np.loadtxt(out / "fit_timeseries.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == t.size and np.sqrt(np.mean(rows[:, 4] ** 2)) == pytest.approx(data["rmse_N"])


@pytest.mark.parametrize("case, words", [
    (["--params", "tissue.X"], ["tissue.X", "unknown key"]),
    (["--params", "tissue.E", "--models", "kv,maxwell"], ["--models 'maxwell'", "zener"]),
    (["--params", "tissue.E", "--models", "zener-prony"], ["--models 'zener-prony'", "ogden-prony"]),
    (["--params", "tissue.model"], ["tissue.model", "not a number"]),
    (["--params", "tissue.E,time.t_end"], ["time.t_end", "set by the recording"]),
    (["--params", "motion.speed"], ["motion.speed", "set by the recording"]),
    (["--params", "tissue.E=5e4:1e3"], ["tissue.E", "lower bound must be below"]),
    (["--params", "tissue.E=3e4:1e5"], ["tissue.E", "outside its bounds"]),
    (["--params", "tissue.E", "--columns", "t=time*1e-6,depth=pz*1e-3,force=fx"], ["'fx'"]),
    (["--params", "tissue.E", "--set", "tissue.E=-1"], ["tissue.E"]),
    (["--params", "tissue.E", "--simulated-force", "stress"], ["--simulated-force", "friction_total"]),
    (["--params", "tissue.E", "--jobs", "0"], ["--jobs"]),
    (["--params", "tissue.E", "--diff-step", "0"], ["--diff-step", "(0, 1)"]),
    (["--params", "tissue.E", "--diff-step", "nan"], ["--diff-step"]),
    (["--params", "tissue.E", "--motion-tolerance=-1e-6"], ["--motion-tolerance", ">= 0"]),
    (["--params", "tissue.E", "--motion-tolerance", "nan"], ["--motion-tolerance"]),
    (["--params", "tissue.E", "--set", "needle.depth0=-0.02"], ["never brings the tip"]),
    (["--params", "tissue.E", "--rec", "nan"], ["NaN"]),
    (["--params", "tissue.E", "--rec", "time"], ["strictly increasing"]),
])
def test_cli_bad_input_one_line_exit_2_before_any_simulation(monkeypatch, tmp_path, capsys, case, words):
    monkeypatch.setattr(Simulation, "from_scene", forbidden)
    monkeypatch.chdir(tmp_path)
    t = np.linspace(0.0, 1.0, 21)
    lines = ["time,pz,fz"] + [f"{x * 1e6},{10 * x},{x}" for x in t]
    args = list(case)
    if "--rec" in args:
        kind = args.pop(args.index("--rec") + 1)
        args.remove("--rec")
        lines[5] = f"{t[4] * 1e6},nan,1" if kind == "nan" else f"1.0,{lines[5].split(',')[1]},1"
    (tmp_path / "r.csv").write_text("\n".join(lines) + "\n")
    if "--columns" not in args:
        args += ["--columns", COLUMNS]
    code = cli.main(["fit", "r.csv", "--scene", "fast.toml", *[a for s in SHORT for a in ("--set", s)], *args])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("needle-dolfinx: error:"), err
    assert all(w in err for w in words), err
    assert not (tmp_path / "results").exists()


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: two parameters through the continuation stages")
def test_full_fit_with_the_continuation_stages(truth, tmp_path):
    t, d, f, _ = truth
    path = tmp_path / "trial.csv"
    write_recording(path, t, d, f, np.random.default_rng(7))
    start = short_scene(["tissue.E=12000.0", "friction.K=70.0"])  # -40 %, +40 %
    res, _ = fit_recording(path, COLUMNS, start, "tissue.E,friction.K", simulator.scene_factory(),
                           out=tmp_path / "fit", jobs=2)
    for k, v in TRUTH.items():
        assert abs(res.params[k] / v - 1) < 0.03 and abs(res.params[k] - v) < 3 * res.std_errors[k]
    assert not math.isnan(res.aic)


def test_puncture_release_located_within_its_step():
    # an event-driven stand-in of the simulator: the contact force ramps at k N/s, the step
    # n reaching F_p is flagged punctured and the contact is released in step n + 1; after
    # it the force relaxes as g(t - t_n)
    dt, k, tc = 0.004, 50.0, 0.1

    def g(tau):
        return 0.3 + 0.4 * np.exp(-tau / 0.05)

    def stepped(fp):
        t = dt * np.arange(200)
        c = k * np.maximum(0.0, t - tc)
        n = int(np.flatnonzero(c >= fp)[0])
        f = c.copy()
        f[n + 1:] = g(t[n + 1:] - t[n])
        c[n + 1:] = 0.0
        return t, f, c, (np.arange(t.size) >= n).astype(float)

    def exact(ts, fp):
        # released at the crossing t* = tc + F_p / k itself, the drop over one step
        t_star = tc + fp / k
        x = np.clip((ts - t_star) / dt, 0.0, 1.0)
        drop = fp + (g(dt) - fp) * x * x * (3.0 - 2.0 * x)  # a smooth step over one step
        return np.where(ts < t_star, k * np.maximum(0.0, ts - tc),
                        np.where(ts < t_star + dt, drop, g(ts - t_star)))

    ts = np.sort(np.random.default_rng(0).uniform(0.0, 0.7, 300))
    err_raw, err, jump = 0.0, 0.0, 0.0
    prev = None
    for fp in np.linspace(1.0, 1.0 + 3 * k * dt, 301):  # the crossing through 3 steps
        t, f, c, p = stepped(fp)
        t2, f2 = puncture_timing.release_within_step(t, f, c, p, fp)
        assert np.all(np.diff(t2) > 0)
        assert f2.max() < fp + 1e-5  # the curve reaches the threshold, not the step's overshoot
        err_raw = max(err_raw, np.abs(np.interp(ts, t, f) - exact(ts, fp)).max())
        sampled = np.interp(ts, t2, f2)
        err = max(err, np.abs(sampled - exact(ts, fp)).max())
        if prev is not None:  # continuous in F_p at every sample: no jump as the drop passes one
            jump = max(jump, np.abs(sampled - prev).max())
        prev = sampled
    assert err_raw > 0.5  # whole steps: up to the drop (0.7 N and more)
    assert err < 0.03, err  # within the step: O(Δt |dF/dt|) after it
    # F_p moves by 0.002 N (t* by 40 µs) per trial: a sample in the one-step drop moves by
    # at most 1.5 × 0.7 N × 40 µs / 4 ms; a vertical drop would jump by the whole 0.7 N
    assert jump < 0.02, jump
    t, f, c, p = stepped(1.0)
    assert puncture_timing.release_within_step(t, f, c, 0 * p, 1.0)[1] is f  # no puncture: unchanged


def test_two_punctures_each_released_within_its_step():
    # the stand-in above with a second contact (a layer interface): after the first release
    # the force relaxes as g; from tc2 a second contact ramps at k2 N/s on top of it until
    # F_2, released in the next step to h(t - t_n2). Both thresholds swept through steps at
    # once: each drop starts at its own crossing, no sample jumps
    dt, k, tc, k2, tc2 = 0.004, 50.0, 0.1, 30.0, 0.4

    def g(tau):
        return 0.3 + 0.4 * np.exp(-tau / 0.05)

    def h(tau):
        return 0.2 + 0.5 * np.exp(-tau / 0.05)

    def stepped(f1, f2):
        t = dt * np.arange(300)
        c1 = k * np.maximum(0.0, t - tc)
        n1 = int(np.flatnonzero(c1 >= f1)[0])
        c2 = k2 * np.maximum(0.0, t - tc2)
        n2 = int(np.flatnonzero(c2 >= f2)[0])
        f = np.where(t <= t[n1], c1, g(t - t[n1]) + c2)
        f[n2 + 1:] = h(t[n2 + 1:] - t[n2])
        c = np.where(t <= t[n1], c1, np.where(t <= t[n2], c2, 0.0))
        return t, f, c, (t >= t[n1]).astype(float) + (t >= t[n2])

    def exact(ts, f1, f2):
        s1, s2 = tc + f1 / k, tc2 + f2 / k2
        x1, x2 = np.clip((ts - s1) / dt, 0.0, 1.0), np.clip((ts - s2) / dt, 0.0, 1.0)
        c2 = k2 * np.maximum(0.0, ts - tc2)
        d1 = f1 + (g(dt) + k2 * max(0.0, s1 + dt - tc2) - f1) * x1 * x1 * (3.0 - 2.0 * x1)
        d2 = g(s2 - s1) + f2 + (h(dt) - g(s2 - s1) - f2) * x2 * x2 * (3.0 - 2.0 * x2)
        return np.select([ts < s1, ts < s1 + dt, ts < s2, ts < s2 + dt],
                         [k * np.maximum(0.0, ts - tc), d1, g(ts - s1) + c2, d2], h(ts - s2))

    ts = np.sort(np.random.default_rng(1).uniform(0.0, 1.0, 400))
    err, jump, prev = 0.0, 0.0, None
    for f1, f2 in zip(np.linspace(1.0, 1.0 + 3 * k * dt, 151), np.linspace(3.0, 3.0 + 3 * k2 * dt, 151)):
        t, f, c, p = stepped(f1, f2)
        t2, f2s = puncture_timing.release_within_step(t, f, c, p, [f1, f2])
        assert np.all(np.diff(t2) > 0)
        sampled = np.interp(ts, t2, f2s)
        err = max(err, np.abs(sampled - exact(ts, f1, f2)).max())
        if prev is not None:
            jump = max(jump, np.abs(sampled - prev).max())
        prev = sampled
    assert err < 0.04, err
    # per trial t1* moves 80 µs and t2* 133 µs: a sample in a drop moves by at most
    # 1.5 × (its size, < 3.3 N) × 133 µs / 4 ms; a whole-step drop would jump by all of it
    assert jump < 0.17, jump


@pytest.mark.slow
def test_the_surface_and_an_interface_puncture_each_located_in_the_series():
    # a blunt tip punctures the surface at 0.03 N, then a layer interface 6 mm down at
    # 0.05 N: the series has each drop starting at its own crossing, found here on the
    # simulator's own rows (the contact force between the two steps around each threshold)
    extra = ["mesh.width=0.04", "mesh.height=0.03", "mesh.x_contact=0.02", "mesh.h_path=0.5e-3",
             "layers.depths=[0.006]", "layers.cutting_force=[0.02, 0.01]",
             "layers.puncture_force=[0.03, 0.05]", "friction.law=none", "tissue.c=2e3"]
    t = np.linspace(0.0, 3.0, 301)
    d = np.interp(t, [0.0, 3.0], [0.0, 0.009])  # 3 mm/s from 0.5 mm above
    scene = sc.load("fast.toml", extra + ["needle.depth0=-0.0005"])
    t2, _, f2 = simulator.SceneModel(scene, t, d).series({})
    rows = []
    Simulation.from_scene(simulator.SceneModel(scene, t, d).run_scene({}),
                          motion=TableMotion(t, d, offset=-0.0005)).run(on_step=rows.append)
    ts = np.array([0.0] + [r["t"] for r in rows])
    fc = np.array([0.0] + [r["contact_force"] for r in rows])
    found = []
    for lo, thr in [(0, 0.03), (None, 0.05)]:
        start = lo if lo is not None else found[-1][0] + 2
        k = start + int(np.flatnonzero(fc[start:] >= thr)[0])
        t_star = ts[k - 1] + (thr - fc[k - 1]) / (fc[k] - fc[k - 1]) * (ts[k] - ts[k - 1])
        found.append((k, t_star))
        assert np.isclose(t2, t_star, rtol=0, atol=1e-12).any(), (thr, t_star)
    assert found[1][0] > found[0][0] + 20  # two punctures, well apart
    assert np.all(np.diff(t2) > 0) and f2.max() < 0.05 + 0.02 + 1e-9


LAYERED_PUNCTURE = ["mesh.width=0.04", "mesh.height=0.03", "mesh.x_contact=0.02", "mesh.h_path=0.5e-3",
                    "layers.depths=[0.006]", "layers.cutting_force=[0.02, 0.01]",
                    "layers.puncture_force=[0.03, 0.05]", "friction.law=none", "tissue.c=2e3"]


def test_a_list_element_as_a_fitted_key():
    scene = sc.load("fast.toml", LAYERED_PUNCTURE)
    (p,) = parse_params("layers.puncture_force[1]=0.01:0.5", scene)
    assert (p.key, p.start, p.lower, p.upper, p.scaling) == ("layers.puncture_force[1]", 0.05, 0.01, 0.5, "log")
    new = apply_params(scene, {"layers.puncture_force[1]": 0.07})
    assert new["layers"]["puncture_force"] == [0.03, 0.07] and scene["layers"]["puncture_force"] == [0.03, 0.05]
    assert sc.from_dict(new).get_value("layers.puncture_force[1]") == 0.07
    for spec, words in [("layers.puncture_force[2]", ["has 2 value(s)"]),
                        ("tissue.E[0]", ["tissue.E is not a list"]),
                        ("layers.puncture_force[x]", ["section.key[i]"])]:
        with pytest.raises(ParamsError) as e:
            parse_params(spec, scene)
        assert "\n" not in str(e.value) and all(w in str(e.value) for w in words), str(e.value)


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: make test has a list element's key in "
                    "test_a_list_element_as_a_fitted_key and the interface's puncture in the series")
@pytest.mark.parametrize("both", [pytest.param(False, id="puncture"), pytest.param(True, id="puncture-cutting")])
def test_fit_of_an_interface_puncture_force(tmp_path, both):
    # the blunt needle through the surface and an interface 6 mm down (puncture at 0.08 N)
    # at 1.5 mm/s, held, pulled back; the interface's puncture force (a list element) from
    # 30 % off, and with the cutting force its cutting force from 40 % off: each within 3 %
    # and 3 standard errors
    rng = np.random.default_rng(21)
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, 800)) / 100.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= 7.0]
    d = np.interp(t, [0.0, 5.5, 6.0, 7.0], [0.0, 0.00825, 0.00825, 0.006])
    layered = [x.replace("0.05]", "0.08]") for x in LAYERED_PUNCTURE] + ["needle.depth0=-0.0005"]
    truth = sc.load("fast.toml", layered)
    f = simulator.SceneModel(truth, t, d).simulate({})
    write_recording(tmp_path / "l.csv", t, d, f, rng, offset=0.01)
    start = sc.load("fast.toml", layered + ["layers.puncture_force=[0.03, 0.056]",
                                            f"layers.cutting_force=[0.02, {0.014 if both else 0.01}]"])
    keys = "layers.puncture_force[1]=0.01:0.5" + (",layers.cutting_force[1]=0.001:0.1" if both else "")
    res, _ = fit_recording(tmp_path / "l.csv", COLUMNS, start, keys, simulator.scene_factory(), out=tmp_path / "fit",
                           jobs=2, figure=False)
    assert res.status == "converged", res.message
    for k, v in [("layers.puncture_force[1]", 0.08), ("layers.cutting_force[1]", 0.01)][:2 if both else 1]:
        se = res.std_errors[k]
        assert abs(res.params[k] / v - 1) < 0.03 and abs(res.params[k] - v) < 3 * se, (k, res.params[k], se)
    fitted = tomllib.loads((tmp_path / "fit" / "fitted.toml").read_text())
    assert fitted["layers"]["puncture_force"] == [0.03, pytest.approx(res.params["layers.puncture_force[1]"])]


# -- the needle force of the puncture scene ----------------------------------------------------
PUNCTURE_COARSE = ["mesh.h=0.008", "mesh.h_path=0.001", "time.dt=0.02"]


def puncture_recording(path, extra, rng, span, noise=0.02, offset=0.04):
    """The puncture scene's own needle force (µs, mm, mN, sign flipped): ~100 Hz irregular
    times, in at 2 mm/s from 10 mm above the surface, held, out; 2 % noise, an offset."""
    dt = (1.0 + 0.3 * rng.uniform(-1, 1, int(100 * span))) / 100.0
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= span]
    ti = 0.4 * span
    d = np.interp(t, [0, ti, ti + 0.15 * span, 0.95 * span, span], [0, 0.002 * ti, 0.002 * ti, 0.0, 0.0])
    truth = sc.load("puncture.toml", extra)
    f = simulator.SceneModel(truth, t, d).simulate({})
    write_recording(path, t, d, f, rng, noise=noise, offset=offset)
    return truth, f


KEYS4 = ["tissue.E", "tissue.c", "friction.K", "puncture.force"]
FACTORS4 = [1.4, 0.65, 1.35, 0.6]  # the starts: 35-40 % off


def check_recovery(res, truth, keys=KEYS4):
    """Each parameter within 3 % of the truth, and the truth within 3 standard errors."""
    assert res.status == "converged", res.message
    for k in keys:
        v, se = truth.get_value(k), res.std_errors[k]
        assert abs(res.params[k] / v - 1) < 0.03, (k, res.params[k], v)
        assert 0 < se < 0.03 * v and abs(res.params[k] - v) < 3 * se, (k, res.params[k], v, se)
    assert 0.015 < res.nrmse < 0.025  # the 2 % noise


@pytest.mark.slow
def test_puncture_fit_recovers_four_parameters(tmp_path):
    # reduced form: the coarse resolution, a 12 s trial from 2 mm above (the puncture at
    # ~2.5 s, then 2.3 s of cutting, a hold and the retraction); the full form below
    near = PUNCTURE_COARSE + ["needle.depth0=-0.002"]
    truth, f = puncture_recording(tmp_path / "p.csv", near, np.random.default_rng(8), 12.0)
    assert f.max() > 0.25 and f.min() < -0.05
    start = sc.load("puncture.toml", near + [f"{k}={truth.get_value(k) * s!r}" for k, s in zip(KEYS4, FACTORS4)])
    res, folder = fit_recording(tmp_path / "p.csv", COLUMNS, start, ",".join(KEYS4), simulator.scene_factory(),
                                out=tmp_path / "fit", jobs=2, figure=False)
    check_recovery(res, truth)
    # the truth compared on its own recording: the noise level, the puncture in place
    m, _ = compare_recording(truth, tmp_path / "p.csv", COLUMNS, simulator.scene_factory(), out=tmp_path / "cmp",
                             figure=False)
    assert 0.015 < m["nrmse"] < 0.025 and abs(m["puncture_time_error_s"]) < 0.05, m


@pytest.mark.slow
def test_compare_with_a_noisy_stage_position(tmp_path):
    # the reduced recovery recording with 3 µm of noise on the stage's position (a good
    # linear stage): driven by the denoised path, the truth compares at the force noise;
    # driven by the rows as measured, the velocity noise (0.4 mm/s between samples) triples it
    near = PUNCTURE_COARSE + ["needle.depth0=-0.002"]
    truth, _ = puncture_recording(tmp_path / "p.csv", near, np.random.default_rng(8), 12.0)
    rng = np.random.default_rng(1)
    lines = (tmp_path / "p.csv").read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    (tmp_path / "n.csv").write_text("\n".join([lines[0]] + [f"{a},{float(b) + 3e-3 * rng.standard_normal():.6f},{c}"
                                                           for a, b, c in rows]) + "\n")
    m, folder = compare_recording(truth, tmp_path / "n.csv", COLUMNS, simulator.scene_factory(), out=tmp_path / "cmp",
                                  figure=False)
    motion = json.loads((folder / "compare.json").read_text())["recording"]["motion"]
    assert abs(motion["noise_m"] / 3e-6 - 1) < 0.15 and motion["rows"] < 20, motion
    assert 0.015 < m["nrmse"] < 0.025, m["nrmse"]
    raw, _ = compare_recording(truth, tmp_path / "n.csv", COLUMNS, simulator.scene_factory(), out=tmp_path / "raw",
                               figure=False, motion_tolerance=0.0)
    assert raw["nrmse"] > 0.05, raw["nrmse"]


@pytest.mark.slow
@pytest.mark.parametrize("keys", [pytest.param(["tissue.E", "puncture.force"], id="two"),
                                  pytest.param(KEYS4, id="four", marks=pytest.mark.skipif(
                                      not FULL, reason="NEEDLE_FULL=1: the four keys with the start"))])
def test_puncture_fit_with_the_surface_position_unknown(tmp_path, keys):
    # the recording of the reduced test above, the needle's start fitted too: the tip's
    # height above the surface is rarely known to better than a millimetre; from 0.5 mm off.
    # In make test the start with the modulus and the puncture force (the keys whose effect
    # it shifts in time), the others at their truth
    near = PUNCTURE_COARSE + ["needle.depth0=-0.002"]
    truth, _ = puncture_recording(tmp_path / "p.csv", near, np.random.default_rng(8), 12.0)
    start = sc.load("puncture.toml", PUNCTURE_COARSE + ["needle.depth0=-0.0025"]
                    + [f"{k}={truth.get_value(k) * s!r}" for k, s in zip(KEYS4, FACTORS4) if k in keys])
    res, _ = fit_recording(tmp_path / "p.csv", COLUMNS, start, ",".join(keys) + ",needle.depth0=-0.005:0",
                           simulator.scene_factory(), out=tmp_path / "fit", jobs=2, figure=False)
    check_recovery(res, truth, keys)
    v, se = res.params["needle.depth0"], res.std_errors["needle.depth0"]
    assert abs(v + 0.002) < 3 * se and se < 2e-5, (v, se)  # within 3 errors, the errors ~µm


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: 4 parameters of the puncture scene at its resolution")
def test_puncture_fit_recovers_four_parameters_full(tmp_path):
    truth, _ = puncture_recording(tmp_path / "p.csv", [], np.random.default_rng(9), 31.0)
    start = sc.load("puncture.toml", [f"{k}={truth.get_value(k) * s!r}" for k, s in zip(KEYS4, FACTORS4)])
    # no bounds: with a first trust region sized by |z0| = 14 instead of 1, the first stage
    # takes puncture.force to 5.5e-10 N, below the first contact step's force (slope 0)
    res, _ = fit_recording(tmp_path / "p.csv", COLUMNS, start, ",".join(KEYS4), simulator.scene_factory(),
                           out=tmp_path / "fit", jobs=2)
    check_recovery(res, truth)


@pytest.mark.slow
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: make test has the selection in test_fit_models.py and the "
                    "calibrate demo")
def test_model_selection_zener_data_prefer_the_zener_fit(tmp_path):
    # a Zener tissue relaxes in the hold; fitted with two parameters each, the Zener form
    # has the smaller residual and, with equal k, the smaller AIC and BIC
    zener = ['tissue.model="zener"', "tissue.tau=0.3"]
    rng = np.random.default_rng(10)
    t, d = measured_motion(rng)
    f = simulator.SceneModel(short_scene(zener + ["tissue.E1=30000.0"]), t, d).simulate({})
    write_recording(tmp_path / "z.csv", t, d, f, rng)
    fits = {}
    # the selection, not the search, is under test: the Zener fit starts 10 % off, the
    # Kelvin-Voigt one at the Zener truth's E
    for name, extra, params in [("zener", zener + ["tissue.E=18000.0", "tissue.E1=27000.0"], "tissue.E,tissue.E1"),
                                ("kelvin-voigt", ["tissue.E=20000.0"], "tissue.E,tissue.c")]:
        # forward differences of 1 %: the stick-slip friction makes the force rough in the
        # moduli on the 0.1 % scale
        fits[name], _ = fit_recording(tmp_path / "z.csv", COLUMNS, short_scene(extra), params,
                                      simulator.scene_factory(), out=tmp_path / name, jobs=1,
                                      smoothing=(), diff_step=1e-2, figure=False)
    z, kv = fits["zener"], fits["kelvin-voigt"]
    assert z.status == "converged" and kv.status != "failed", (z.message, kv.message)
    assert 0.015 < z.nrmse < 0.025, z.nrmse  # the 2 % noise
    assert z.aic < kv.aic - 10 and z.bic < kv.bic - 10, (z.aic, kv.aic)

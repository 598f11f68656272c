"""The ``needle-dolfinx`` command end to end, as a user runs it (subprocesses).

- the fast scene runs through the CLI and its curves have the paper's shapes (§V.A,
  Fig. 10): l_c rises during insertion more slowly than the needle (the tissue is dragged
  along), stays during the hold, falls to 0 on retraction; the friction changes sign when
  the retraction starts; the bottom force decays towards 0 after withdrawal;
- the results folder: CSV columns, scene.toml as run, XDMF of u and v, run.json;
- every bad input gives exit 2, one line on stderr naming the key, and no results folder;
- ``plot DIR`` redraws both figures; an interrupted run keeps its rows and says so.
"""
from __future__ import annotations

import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.plotting import phase_times, read_timeseries

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
_SCRIPT = Path(sys.executable).parent / "needle-dolfinx"
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "needle_dolfinx.cli"]

#: The columns the results folder promises (the CSV may have more).
ISSUE_COLUMNS = ["t", "tip_depth", "contact_length", "n_regions", "friction_total", "friction_nc",
                 "rel_velocity_probe", "bottom_force_x", "bottom_force_y", "kinetic_energy",
                 "strain_energy", "dissipated_energy", "external_work"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


#: every test here runs the command line (its module fixtures run the fast scene)
pytestmark = pytest.mark.slow


def cli(*args, cwd, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, **kw)


def fresh_jit(folder: Path) -> None:
    """Make DOLFINx compile into an empty cache in ``folder`` (its JIT talks most then)."""
    (folder / "dolfinx_jit_parameters.json").write_text(json.dumps({"cache_dir": str(folder / "jit")}))


# -- the fast scene, once ------------------------------------------------------------------
@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("fast")
    fresh_jit(work)
    proc = cli("run", FAST, "--out", "out", "--quiet", cwd=work, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = work / "out"
    return {"out": out, "proc": proc, "ts": read_timeseries(out / "timeseries.csv"),
            "scene": sc.load(FAST)}


def test_fast_run_is_quiet(fast_run):
    # --quiet and not a TTY: no progress bar, no JIT noise, no log lines
    assert fast_run["proc"].stderr == "", fast_run["proc"].stderr
    assert fast_run["proc"].stdout == ""


def test_results_folder(fast_run):
    out = fast_run["out"]
    for name in ("timeseries.csv", "scene.toml", "fields.xdmf", "fields.h5", "run.json", "snapshots.npz",
                 "fig9_snapshots.png", "fig10.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:len(ISSUE_COLUMNS)] == ISSUE_COLUMNS
    # the scene as run: every key present, and the same scene as the file
    written = tomllib.loads((out / "scene.toml").read_text())
    assert {s: set(k) for s, k in written.items()} == {s: set(k) for s, k in sc.SCHEMA.items()}
    assert sc.from_dict(written) == fast_run["scene"]
    # ParaView series of u and v at the output interval, from t = 0 to t_end
    s = fast_run["scene"]
    n_out = int(round(s["time"]["t_end"] / s["output"]["interval"])) + 1
    xdmf = (out / "fields.xdmf").read_text()
    assert xdmf.count('<Attribute Name="u"') == n_out and xdmf.count('<Attribute Name="v"') == n_out
    # one CSV row per step plus t = 0
    ts = fast_run["ts"]
    n_steps = int(round(s["time"]["t_end"] / s["time"]["dt"]))
    assert len(ts["t"]) == n_steps + 1 and ts["t"][0] == 0.0
    assert ts["t"][-1] == pytest.approx(s["time"]["t_end"])


def test_run_json(fast_run):
    info = json.loads((fast_run["out"] / "run.json").read_text())
    assert info["status"] == "completed" and info["error"] is None
    s = fast_run["scene"]
    assert info["steps"] == int(round(s["time"]["t_end"] / s["time"]["dt"]))
    assert info["solved_steps"] + info["skipped_steps"] == info["steps"]
    assert info["skipped_steps"] > 0  # before contact and at rest at the end
    assert info["dofs"] > 500 and info["factorizations"] >= 1
    assert info["versions"]["dolfinx"].startswith("0.") and info["versions"]["needle_dolfinx"]
    assert 0 < info["wall_time"] < 300 and info["t_reached"] == pytest.approx(s["time"]["t_end"])
    assert info["scene"] == "fast" and Path(info["scene_file"]).resolve() == FAST


def _windows(fast_run):
    s, ts = fast_run["scene"], fast_run["ts"]
    p = phase_times(s["motion"], s["needle"]["depth0"])
    return s, ts, ts["t"], p, s["time"]["dt"]


def test_contact_length_shape(fast_run):
    s, ts, t, p, dt = _windows(fast_run)
    lc = ts["contact_length"]
    speed = s["motion"]["speed"]
    assert np.all(lc[t < p["contact"] - dt] == 0.0)
    ins = (t > p["contact"] + 0.2) & (t < p["insert"] - 0.05)
    slope = np.polyfit(t[ins], lc[ins], 1)[0]
    # rises, but slower than the needle: N_C is dragged down with it
    assert 0.5 * speed < slope < 0.95 * speed, f"dl_c/dt = {slope * 1e3:.2f} mm/s"
    assert np.all(np.diff(lc[ins]) > -1e-7)
    # stays during the hold
    l_in = lc[np.searchsorted(t, p["insert"] - dt / 2)]
    hold = (t > p["insert"]) & (t < p["hold"])
    assert l_in > 0.6 * speed * (p["insert"] - p["contact"])
    assert np.abs(lc[hold] - l_in).max() < 0.1 * l_in
    # falls to 0 on retraction, and stays 0
    ret = (t > p["hold"] + 0.05) & (t < p["retract"])
    assert np.all(np.diff(lc[ret]) < 1e-7)
    zero = np.nonzero((lc > 0) | (ts["n_regions"] > 0))[0][-1] + 1
    assert zero < len(t) and t[zero] < p["rest"] - 1.0, "the needle never left the tissue"
    assert np.all(lc[zero:] == 0.0) and np.all(ts["n_regions"][zero:] == 0)


def test_friction_changes_sign_when_retraction_starts(fast_run):
    s, ts, t, p, dt = _windows(fast_run)
    f = ts["friction_total"]
    inserting = (t > p["contact"] + 2 * dt) & (t < p["insert"] - dt / 2)
    assert np.all(f[inserting] > 0), "friction drags the tissue inwards while inserting"
    t_out = t[np.nonzero(ts["n_regions"] > 0)[0][-1]]
    retracting = (t > p["hold"] + 2 * dt) & (t < min(p["retract"], t_out) - dt / 2)
    assert retracting.sum() > 100
    assert np.all(f[retracting] < 0), "friction drags the tissue outwards while retracting"
    k = np.searchsorted(t, p["hold"] - dt / 2)
    assert f[k - 1] > 0 and f[k + 2] < 0
    assert np.all(f[t > t_out + dt / 2] == 0.0)


def test_columns_hold_their_own_quantities(fast_run):
    """Each column read against what it means: the prescribed tip depth, the probe's
    relative velocity, the hold's static balance of support and friction, the energies."""
    s, ts, t, p, dt = _windows(fast_run)
    m, d0 = s["motion"], s["needle"]["depth0"]
    speed = m["speed"]
    t_in, t_hold = m["t_insert"], m["t_insert"] + m["t_hold"]
    depth = d0 + speed * (np.minimum(t, t_in) - np.clip(t - t_hold, 0.0, m["t_retract"]))
    assert np.abs(ts["tip_depth"] - depth).max() <= 1e-9
    inserting = (t > p["contact"] + 0.1) & (t < t_in - dt / 2)
    v = ts["rel_velocity_probe"][inserting]
    assert np.all(v >= -speed) and np.all(v < 0)  # N_C follows the needle, slower
    f, f_nc = ts["friction_total"][inserting], ts["friction_nc"][inserting]
    assert np.all(0 < f_nc) and np.all(f_nc < f)  # N_C holds a share of the total
    # hold, vertical needle: the support carries the friction (constraint forces are
    # horizontal), the tissue sticks to the needle and barely moves
    hold = (t > t_in + 0.5) & (t < t_hold - dt / 2)
    np.testing.assert_allclose(ts["bottom_force_y"][hold], ts["friction_total"][hold], rtol=1e-6)
    assert np.abs(ts["bottom_force_x"][hold]).max() < 1e-2 * ts["friction_total"][hold].min()
    assert np.abs(ts["rel_velocity_probe"][hold]).max() < 1e-6 * speed
    assert np.all(ts["kinetic_energy"][hold] < 1e-6 * ts["strain_energy"][hold])
    diss, work = ts["dissipated_energy"], ts["external_work"]
    assert np.all(np.diff(diss) >= -1e-15) and diss[-1] > 0
    balance = work - ts["kinetic_energy"] - ts["strain_energy"] - diss
    assert np.abs(balance).max() < 1e-2 * work.max()
    assert np.all(ts["regions_length"][ts["n_regions"] == 0] == 0.0)
    assert np.all(ts["constraint_residual"] < 1e-12)
    assert np.all(ts["solved"][ts["n_regions"] > 0] == 1)
    # the CSV keeps the digits: ~10 significant ones for a force, not a rounded few
    lines = (fast_run["out"] / "timeseries.csv").read_text().splitlines()
    col = lines[0].split(",").index("friction_total")
    digits = [len(x.split("e")[0].lstrip("-").replace(".", "").strip("0"))
              for x in (line.split(",")[col] for line in lines[1:]) if float(x) != 0.0]
    assert np.median(digits) >= 9, np.median(digits)


def test_bottom_force_decays_after_withdrawal(fast_run):
    s, ts, t, p, dt = _windows(fast_run)
    fy = ts["bottom_force_y"]
    peak = np.abs(fy).max()
    assert peak > 0.1  # N: the friction loads reach the support
    t_out = t[np.nonzero(ts["n_regions"] > 0)[0][-1]]
    after = t > t_out
    assert after.sum() > 50
    assert abs(fy[-1]) < 0.02 * peak, (fy[-1], peak)
    tail = np.abs(fy[after])
    assert tail[-len(tail) // 4:].max() < tail[:len(tail) // 4].max() + 1e-12


def test_snapshots_are_the_moments_of_fig9(fast_run):
    with np.load(fast_run["out"] / "snapshots.npz") as z:
        labels, times, U, X, tri = z["labels"], z["times"], z["U"], z["X"], z["triangles"]
        tips = z["tips"]
    assert list(labels) == ["before contact", "at contact", "insertion", "hold", "retraction",
                            "after separation"]
    s, ts, t, p, dt = _windows(fast_run)
    assert np.all(np.diff(times) > 0)
    assert times[0] == 0.0 and times[1] == pytest.approx(p["contact"], abs=dt)
    assert p["contact"] < times[2] < p["insert"] < times[3] < p["hold"] < times[4] < p["retract"]
    assert U.shape == (6, len(X), 2) and tri.max() == len(X) - 1
    assert np.abs(U[0]).max() == 0.0 and np.abs(U[2]).max() > 1e-4
    assert tips[2][1] < s["mesh"]["height"] < tips[0][1]  # inside at (c), above at (a)
    k = np.searchsorted(t, times[5] - dt / 2)
    assert ts["n_regions"][k] == 0  # (f) is after the separation


# -- plot ----------------------------------------------------------------------------------
def _valid_png(path: Path) -> tuple:
    import matplotlib.image as mpimg
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 500
    assert img[..., :3].std() > 0.05  # not blank
    return img.shape


def test_plot_redraws_both_figures(fast_run, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(fast_run["out"], folder)
    for name in ("fig9_snapshots.png", "fig10.png"):
        (folder / name).unlink()
    proc = cli("plot", folder, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("fig9_snapshots.png", "fig10.png"):
        _valid_png(folder / name)
    assert all(line.startswith("needle-dolfinx: ") for line in proc.stderr.splitlines())


def test_plot_bad_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    for target in ("nowhere", "empty"):
        proc = cli("plot", target, cwd=tmp_path)
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("needle-dolfinx: error: ")
        assert "Traceback" not in proc.stderr


# -- bad input -----------------------------------------------------------------------------
#: name -> (extra args, files to create {name: text}, words the message must contain)
BAD_CLI = {
    "unknown key": (["--set", "tissue.young=1"], {}, ["tissue.young", "unknown key"]),
    "unknown key in file": (["bad.toml"], {"bad.toml": "[tissue]\nyoung = 1e4\n"}, ["tissue.young"]),
    "wrong type": (["--set", 'tissue.E="stiff"'], {}, ["tissue.E", "expected float"]),
    "wrong type in file": (["bad.toml"], {"bad.toml": "[time]\ndt = 'small'\n"}, ["time.dt", "expected float"]),
    "E = 0": (["--set", "tissue.E=0"], {}, ["tissue.E", "[1e-3, 1e15] Pa"]),
    "E < 0": (["--set", "tissue.E=-1"], {}, ["tissue.E", "[1e-3, 1e15] Pa"]),
    "nu = 0.5": (["--set", "tissue.nu=0.5"], {}, ["tissue.nu", "(-1, 0.5)"]),
    "nu < -1": (["--set", "tissue.nu=-1.5"], {}, ["tissue.nu", "(-1, 0.5)"]),
    "nu_vis": (["--set", "tissue.nu_vis=0.6"], {}, ["tissue.nu_vis", "(-1, 0.5)"]),
    "dt = 0": (["--set", "time.dt=0"], {}, ["time.dt", ">= 1e-9 s"]),
    "dt < 0": (["--set", "time.dt=-0.001"], {}, ["time.dt", ">= 1e-9 s"]),
    "path misses the tissue": (["--set", "needle.angle_deg=5", "--set", "mesh.x_contact=0.07"], {},
                               ["motion.t_insert", "past the block's side", "needle.angle_deg = 5.0"]),
    "needle never reaches": (["--set", "needle.depth0=-0.03"], {}, ["motion.t_insert", "never reaches"]),
    "h larger than the tissue": (["--set", "mesh.h=0.2"], {}, ["mesh.h", "block size"]),
    "withdraws past the entry": (["--set", "motion.t_retract=3"], {}, ["motion.t_retract", "withdraws"]),
    "missing scene file": (["nosuch.toml"], {}, ["nosuch.toml", "not found"]),
    "scene not TOML": (["bad.toml"], {"bad.toml": "[tissue\n"}, ["not valid TOML"]),
    "bad --set no =": (["--set", "tissue.E"], {}, ["--set", "section.key=value"]),
    "bad --set no section": (["--set", "E=2"], {}, ["--set", "section.key=value"]),
    "bad --set no value": (["--set"], {}, ["--set"]),
    "unknown option": (["--fast"], {}, ["--fast"]),
    "out is a file": (["--out", "taken"], {"taken": "mine"}, ["--out", "not a directory"]),
    "out not a results folder": (["--out", "mine"], {"mine/notes.txt": "keep me"},
                                 ["--out", "not a results folder"]),
}


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Every bad-input case, started at once (each in its own empty folder)."""
    procs = {}
    for name, (args, files, _) in BAD_CLI.items():
        cwd = tmp_path_factory.mktemp("bad")
        for fname, text in files.items():
            (cwd / fname).parent.mkdir(parents=True, exist_ok=True)
            (cwd / fname).write_text(text)
        before = sorted(p.relative_to(cwd) for p in cwd.rglob("*"))
        p = subprocess.Popen(CLI + ["run"] + args, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        procs[name] = (p, cwd, before)
    done = {}
    for name, (p, cwd, before) in procs.items():
        out, err = p.communicate(timeout=120)
        after = sorted(q.relative_to(cwd) for q in cwd.rglob("*"))
        done[name] = (p.returncode, out, err, before, after)
    return done


@pytest.mark.parametrize("case", sorted(BAD_CLI))
def test_bad_input_exit_2_one_line_no_folder(bad_runs, case):
    rc, out, err, before, after = bad_runs[case]
    words = BAD_CLI[case][2]
    assert rc == 2, (rc, err)
    assert err.count("\n") == 1 and err.endswith("\n"), repr(err)
    assert err.startswith("needle-dolfinx: error: "), err
    assert "Traceback" not in err and out == ""
    for w in words:
        assert w in err, f"{w!r} not in {err!r}"
    assert after == before, f"files created: {set(after) - set(before)}"


def test_help_and_module_entry(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "needle_dolfinx.cli", "run", "--help"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "--set" in proc.stdout and "--out" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "needle_dolfinx.cli", "--help"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "run" in proc.stdout and "plot" in proc.stdout


# -- interrupts and the progress bar ---------------------------------------------------------
def _rows(csv: Path) -> int:
    try:
        return max(0, len(csv.read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupted_run_keeps_rows(tmp_path, sig):
    """The paper scene (no scene given, default --out) stopped after 300 steps.

    The hold is made 1000 s long (10^6 steps), so that the run cannot end on its own before
    the signal however fast the machine; the rows come at any speed, so the wait for them
    is long (a slow, loaded machine) and ends as soon as they are there.
    """
    n_steps = 1_006_000
    p = subprocess.Popen(CLI + ["run", "--set", "motion.t_hold=1000.0", "--set", "time.t_end=1006.0"],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = tmp_path / "results" / "paper"
    csv = out / "timeseries.csv"
    t0 = time.monotonic()
    while _rows(csv) < 300 and p.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()[1]
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert all(line.startswith("needle-dolfinx: ") for line in stderr.splitlines()), stderr
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "interrupted"
    lines = csv.read_text().splitlines()
    n = len(lines[0].split(","))
    assert len(lines) - 1 >= 300 and all(len(line.split(",")) == n for line in lines)
    ts = read_timeseries(csv)
    assert 0 < info["steps"] < n_steps and info["t_reached"] >= ts["t"][-1] - 1e-3 > 0.2
    assert not (out / "fig10.png").exists()  # no figures on an interrupt...
    proc = cli("plot", out, cwd=tmp_path)  # ...but they can be drawn from what is there
    assert proc.returncode == 0, proc.stderr
    _valid_png(out / "fig10.png")


def test_progress_bar_only_on_a_tty(tmp_path):
    """On a terminal the run shows a tqdm bar on stderr; --quiet hides it."""
    outputs = {}
    for quiet in (False, True):
        master, slave = pty.openpty()
        args = ["run", FAST, "--out", f"out{int(quiet)}", "--set", "time.t_end=0.8", "--set", "output.figures=false",
                "--set", "output.interval=0"] + (["--quiet"] if quiet else [])
        p = subprocess.Popen(CLI + [str(a) for a in args], cwd=tmp_path, stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=slave)
        os.close(slave)
        chunks = []
        while True:
            r, _, _ = select.select([master], [], [], 1.0)
            if r:
                try:
                    data = os.read(master, 4096)
                except OSError:
                    break
                if not data:
                    break
                chunks.append(data)
            elif p.poll() is not None:
                break
        p.wait(timeout=120)
        os.close(master)
        assert p.returncode == 0
        outputs[quiet] = b"".join(chunks).decode(errors="replace")
    assert "step/s" in outputs[False] and "/200" in outputs[False], outputs[False]
    assert "Warning" not in outputs[False], outputs[False]
    assert outputs[True] == "", outputs[True]


# -- divergence and failures, in-process ------------------------------------------------------
@pytest.mark.parametrize("error", ["diverged", "failed"])
def test_diverged_or_failed_run_keeps_rows(tmp_path, error):
    from needle_dolfinx import run as nd_run
    from needle_dolfinx.simulation import DivergenceError, Simulation
    scene = sc.load(FAST, ["time.t_end=0.4", "output.interval=0.04"])
    sim = Simulation.from_scene(scene)
    step, calls = sim.step, {"n": 0}

    def failing_step():
        calls["n"] += 1
        if calls["n"] > 30:
            if error == "diverged":
                raise DivergenceError("step 31: the solution is not finite")
            raise RuntimeError("boom")
        return step()

    sim.step = failing_step
    out = tmp_path / "out"
    if error == "diverged":
        info = nd_run(scene, out, sim=sim, figures=False)
    else:
        with pytest.raises(RuntimeError, match="boom"):
            nd_run(scene, out, sim=sim, figures=False)
    saved = json.loads((out / "run.json").read_text())
    assert saved["status"] == error and ("not finite" in saved["error"] or "boom" in saved["error"])
    if error == "diverged":
        assert info.status == "diverged"
    ts = read_timeseries(out / "timeseries.csv")
    assert len(ts["t"]) == 31 and ts["t"][-1] == pytest.approx(30 * scene["time"]["dt"])
    assert saved["steps"] == 30
    assert (out / "fields.xdmf").read_text().count('<Attribute Name="u"') == 4  # t = 0, 0.04, 0.08, 0.12


def test_bench_refuses_an_unknown_part(tmp_path):
    res = cli("bench", "--only", "per_step,warp_speed", "--out", tmp_path / "b", cwd=tmp_path)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "warp_speed" in lines[0] and "per_step" in lines[0], res.stderr
    assert not (tmp_path / "b" / "bench.json").exists()

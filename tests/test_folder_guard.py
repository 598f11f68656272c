"""One results-folder guard for every command: a foreign folder is never written (even with
--overwrite), an empty run.lock does not make a folder ours, --overwrite refuses before it
removes anything, odd --out names are one line, and no command follows a planted link.

Commands run in subprocesses with timeouts (run, bench, plot, the --out names) or through
the Python functions the commands call (fit, compare: on the analytic needle curve, so
that the guard is what is tested, not the simulator).
"""
from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import needle_curve
from needle_dolfinx.calibration import ResultsError, compare_recording, fit_recording

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
CLI = [sys.executable, "-m", "needle_dolfinx"]
SHORT = ["--set", "time.t_end=0.08", "--set", "output.figures=false", "--quiet"]
COLUMNS = "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3"
OURS = json.dumps({"status": "completed", "versions": {"needle_dolfinx": "0.1.0"}})


def cli(*args, cwd, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and not p.is_symlink()}


def one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: "), stderr
    return lines[0]


def foreign(path: Path, *names: str) -> dict:
    """A folder of someone else's, holding files named as ours; returns its digest."""
    path.mkdir(parents=True)
    for n in names:
        (path / n).write_text(f"theirs: {n}\n")
    (path / "notes.txt").write_text("my notes\n")
    return digest(path)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "trial.csv"
    needle_curve.write_recording(path, np.random.default_rng(3), noise=0.02, offset=0.1)
    return path


def never(*args, **kwargs):
    raise AssertionError("a forward model was built before the folder was checked")


# -- a foreign folder, through every command, with --overwrite ------------------------------------
@pytest.mark.slow
def test_run_bench_plot_refuse_a_foreign_folder_with_overwrite(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "timeseries.csv").write_text("t\n0\n")  # a source plot accepts before its --out
    cases = {"run": ["run", FAST, "--out", tmp_path / "run", "--overwrite", *SHORT],
             "bench": ["bench", "--quick", "--out", tmp_path / "bench", "--overwrite", "--quiet"],
             "plot": ["plot", src, "--out", tmp_path / "plot", "--overwrite", "--quiet"]}
    names = {"run": ["run.json", "timeseries.csv", "scene.toml"], "bench": ["bench.json", "per_step.png"],
             "plot": ["fig10.png", "fig9_snapshots.png"]}
    for what, args in cases.items():
        before = foreign(tmp_path / what, *names[what])
        proc = cli(*args, cwd=tmp_path)
        assert proc.returncode == 2, (what, proc.stderr)
        line = one_error_line(proc.stderr)
        assert "not a results folder" in line and "even with --overwrite" in line, (what, line)
        assert digest(tmp_path / what) == before, what
        assert not (tmp_path / what / "run.lock").exists(), what


@pytest.mark.parametrize("command", ["fit", "compare"])
def test_fit_and_compare_refuse_a_foreign_folder_with_overwrite(tmp_path, recording, command):
    out = tmp_path / "theirs"
    before = foreign(out, f"{command}.json", f"{command}.png")
    with pytest.raises(ResultsError, match="not a results folder.*even with --overwrite"):
        if command == "fit":
            fit_recording(recording, COLUMNS, needle_curve.SCENE, "contact.k", never, out=out,
                          overwrite=True, jobs=1)
        else:
            compare_recording(needle_curve.SCENE, recording, COLUMNS, never, out=out, overwrite=True)
    assert digest(out) == before and not (out / "run.lock").exists()


def test_an_empty_lock_does_not_make_a_folder_ours(tmp_path):
    out = tmp_path / "theirs"
    before = foreign(out, "timeseries.csv", "scene.toml")
    (out / "run.lock").write_text("")
    proc = cli("run", FAST, "--out", out, "--overwrite", *SHORT, cwd=tmp_path)
    assert proc.returncode == 2
    assert "not a results folder" in one_error_line(proc.stderr)
    assert {k: v for k, v in digest(out).items() if k != "run.lock"} == before


# -- fit and compare take the lock -----------------------------------------------------------------
def test_fit_holds_the_lock_compare_is_refused_meanwhile(tmp_path, recording):
    out = tmp_path / "fit"
    seen = {}

    class Peeking(needle_curve.NeedleCurve):
        def simulate(self, params):  # runs inside the fit, which holds the folder
            if not seen:
                with pytest.raises(ResultsError, match="another run is writing"):
                    compare_recording(needle_curve.SCENE, recording, COLUMNS, needle_curve.factory, out=out,
                                      overwrite=True)
                seen["refused"] = True
            return super().simulate(params)

    def peek(scene, times, displacement, coarse=False):
        return Peeking(times, displacement)
    res, folder = fit_recording(recording, COLUMNS, needle_curve.SCENE, "contact.k", peek, out=out, jobs=1,
                                figure=False)
    assert seen == {"refused": True} and res.status == "converged"
    info = json.loads((folder / "fit.json").read_text())
    assert info["versions"]["needle_dolfinx"] and info["status"] == "converged"
    # a folder of ours now: --overwrite replaces it, without it the refusal names --overwrite
    with pytest.raises(ResultsError, match="earlier run.*--overwrite"):
        fit_recording(recording, COLUMNS, needle_curve.SCENE, "contact.k", never, out=out, jobs=1)


# -- --overwrite checks before it removes ------------------------------------------------------------
def test_overwrite_refuses_before_removing_anything(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(OURS)
    (out / "timeseries.csv").write_text("t\n0\n")
    (out / "fig10.png").mkdir()  # a name the run must replace, which cannot be
    before = digest(out)
    proc = cli("run", FAST, "--out", out, "--overwrite", *SHORT, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr)
    assert "'fig10.png' is a directory" in line and "nothing was removed" in line, line
    assert digest(out) == before


# -- odd --out names ------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", [".", "./", "/", "..", ""])
def test_odd_out_names_are_one_line(tmp_path, name):
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("x")
    proc = cli("run", FAST, "--out", name, *SHORT, cwd=work)
    assert proc.returncode == 2, proc.stderr
    line = one_error_line(proc.stderr)
    assert "Traceback" not in proc.stderr and "..-2" not in line and "'-2'" not in line, line
    if name == "":
        assert "empty path" in line
    else:
        assert "not a results folder" in line
    if name in (".", "./"):
        assert str(tmp_path / "work-2") in line  # a free name beside it, absolute
    assert sorted(p.name for p in work.iterdir()) == ["mine.txt"]


# -- planted links are replaced, never followed -----------------------------------------------------
def plant(folder: Path, target_dir: Path, *names: str) -> dict:
    """Links in ``folder`` named as files a command writes, to files outside it."""
    target_dir.mkdir(exist_ok=True)
    for n in names:
        t = target_dir / f"target-{n}"
        t.write_text(f"outside: {n}\n")
        (folder / n).unlink(missing_ok=True)
        (folder / n).symlink_to(t)
    return digest(target_dir)


def no_links_left(folder: Path, names) -> None:
    for n in names:
        p = folder / n
        assert not p.is_symlink(), n
        assert not p.exists() or p.is_file(), n


@pytest.mark.slow
def test_run_never_follows_a_planted_link(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(OURS)
    names = ["scene.toml", "timeseries.csv", "fields.xdmf", "fields.h5", ".fields.h5", ".fields.xdmf",
             "snapshots.npz", "fig10.png"]
    before = plant(out, tmp_path / "outside", *names)
    proc = cli("run", FAST, "--out", out, "--overwrite", "--set", "time.t_end=0.08", "--set",
               "output.interval=0.04", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert digest(tmp_path / "outside") == before
    no_links_left(out, names)
    assert json.loads((out / "run.json").read_text())["status"] == "completed"


@pytest.mark.slow
def test_a_lock_that_is_a_link_is_refused_and_its_target_never_made(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text(OURS)
    (out / "run.lock").symlink_to(tmp_path / "nologin")
    proc = cli("run", FAST, "--out", out, "--overwrite", *SHORT, cwd=tmp_path)
    assert proc.returncode == 2
    assert "run.lock is a symbolic link" in one_error_line(proc.stderr)
    assert not (tmp_path / "nologin").exists()


@pytest.mark.slow
def test_plot_replaces_a_planted_figure_link_in_place(tmp_path):
    src = tmp_path / "src"
    proc = cli("run", FAST, "--out", src, "--set", "time.t_end=0.08", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    names = ["fig10.png", "fig11.png", "fig9_snapshots.png"]
    before = plant(src, tmp_path / "outside", *names)
    proc = cli("plot", src, "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert digest(tmp_path / "outside") == before
    no_links_left(src, names)
    assert (src / "fig10.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # into a folder of its own: plot.json makes it ours, a second plot there needs --overwrite
    dest = tmp_path / "figs"
    assert cli("plot", src, "--out", dest, "--quiet", cwd=tmp_path).returncode == 0
    assert json.loads((dest / "plot.json").read_text())["versions"]["needle_dolfinx"]
    plant(dest, tmp_path / "outside2", *names)
    before = digest(tmp_path / "outside2")
    again = cli("plot", src, "--out", dest, "--quiet", cwd=tmp_path)
    assert again.returncode == 2 and "--overwrite" in one_error_line(again.stderr)
    assert cli("plot", src, "--out", dest, "--overwrite", "--quiet", cwd=tmp_path).returncode == 0
    assert digest(tmp_path / "outside2") == before
    no_links_left(dest, names)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["fit", "compare"])
def test_fit_and_compare_never_follow_a_planted_link(tmp_path, recording, command):
    out = tmp_path / "out"
    out.mkdir()
    (out / f"{command}.json").write_text(OURS)
    names = (["fit_timeseries.csv", "fit.png", "fitted.toml"] if command == "fit" else ["compare.png"])
    before = plant(out, tmp_path / "outside", *names)
    if command == "fit":
        scene = dict(needle_curve.SCENE)
        fit_recording(recording, COLUMNS, scene, "contact.k", needle_curve.factory, out=out, overwrite=True,
                      jobs=1)
    else:
        compare_recording(needle_curve.SCENE, recording, COLUMNS, needle_curve.factory, out=out,
                          overwrite=True)
    assert digest(tmp_path / "outside") == before
    no_links_left(out, names + [f"{command}.json"])
    assert json.loads((out / f"{command}.json").read_text())["versions"]["needle_dolfinx"]


def test_bench_never_follows_a_planted_link(tmp_path, monkeypatch):
    from benchmarks import run as bench
    out = tmp_path / "bench"
    out.mkdir()
    (out / "bench.json").write_text(OURS)
    names = ["per_step.png", "solvers.png", "work_precision.png"]
    before = plant(out, tmp_path / "outside", *names)
    fake = {"per_step": {"ratio_step_to_bare_solve": 1.5, "h": 1e-3}}
    monkeypatch.setattr(bench, "SECTIONS", {"per_step": lambda plan, o: fake})
    monkeypatch.setattr(bench, "plots", lambda res, o: bench._savefig(_figure(), o / "per_step.png"))
    res = bench.run(out, quick=True, overwrite=True)
    assert res["per_step"] == fake["per_step"]
    assert digest(tmp_path / "outside") == before
    no_links_left(out, names + ["bench.json"])
    assert json.loads((out / "bench.json").read_text())["versions"]["needle_dolfinx"]


def _figure():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    return fig


def test_an_interrupted_figure_leaves_no_empty_file(tmp_path):
    """A stop inside savefig (Ctrl-C while figures are drawn): no 0-byte or partial figure,
    the earlier one intact, no temporary left."""
    from needle_dolfinx import plotting
    path = tmp_path / "fig10.png"
    path.write_bytes(b"the earlier figure")
    fig = _figure()

    def interrupted(target, **kw):
        Path(target).write_bytes(b"\x89PNG half")
        raise KeyboardInterrupt
    fig.savefig = interrupted
    with pytest.raises(KeyboardInterrupt):
        plotting._save(fig, path, "t")
    assert path.read_bytes() == b"the earlier figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig10.png"]

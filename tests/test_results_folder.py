"""Results folders never lose data: a run refuses an existing folder unless told to
replace one of its own, never writes into a folder that is not a results folder, and a
second run into a folder that a run is writing stops at once (its lock).

Every test runs the command line in a subprocess with a timeout, on the fast scene cut
short, and compares the files before and after byte for byte.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FULL, reaped

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
CLI = [sys.executable, "-m", "needle_dolfinx"]
SHORT = ["--set", "time.t_end=0.2", "--set", "output.figures=false", "--quiet"]


def cli(*args, cwd, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def digest(folder: Path) -> dict:
    """name -> sha256 of every file in the folder (the lock file aside)."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and p.name != "run.lock"}


def one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("results")
    proc = cli("run", FAST, "--out", "out", *SHORT, cwd=work)
    assert proc.returncode == 0, proc.stderr
    return work


def test_second_run_is_refused_and_names_overwrite(first_run, tmp_path):
    out = first_run / "out"
    before = digest(out)
    proc = cli("run", FAST, "--out", out, *SHORT, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr)
    assert "--overwrite" in line and "earlier run" in line and f"{out}-2" in line, line
    assert digest(out) == before


def test_default_folder_of_a_copied_scene_is_refused(tmp_path):
    """A copy of a scene that keeps its name goes to the same results/<name>/."""
    copy = tmp_path / "mine.toml"
    copy.write_text(FAST.read_text())
    assert cli("run", copy, *SHORT, cwd=tmp_path).returncode == 0
    before = digest(tmp_path / "results" / "fast")
    proc = cli("run", copy, *SHORT, cwd=tmp_path)
    assert proc.returncode == 2 and "--overwrite" in one_error_line(proc.stderr)
    assert digest(tmp_path / "results" / "fast") == before


def test_overwrite_replaces_only_our_files(first_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(first_run / "out", out)
    first = json.loads((out / "run.json").read_text())
    (out / "notes.txt").write_text("my notes")
    proc = cli("run", FAST, "--out", out, "--overwrite", *SHORT, "--set", "time.t_end=0.1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    second = json.loads((out / "run.json").read_text())
    assert first["t_end"] == 0.2 and second["t_end"] == 0.1
    assert (out / "notes.txt").read_text() == "my notes"
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 1 + 25  # header, t = 0, 0.1 s / 4 ms: the second run's rows only
    assert not (out / ".fields.h5").exists() and not (out / ".fields.xdmf").exists()


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "--overwrite"])
def test_foreign_folder_is_never_written(tmp_path, overwrite):
    """A folder holding a run.json, a timeseries.csv and a scene.toml of someone else's."""
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "run.json").write_text('{"status": "done", "by": "another tool"}')
    (out / "timeseries.csv").write_text("a,b\n1,2\n")
    (out / "scene.toml").write_text("x = 1\n")
    before = digest(out)
    proc = cli("run", FAST, "--out", out, *SHORT, *(["--overwrite"] if overwrite else []), cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr)
    assert "not a results folder" in line and "even with --overwrite" in line, line
    assert digest(out) == before and sorted(p.name for p in out.iterdir()) == sorted(before)


@pytest.mark.skipif(not FULL, reason="test_two_concurrent_runs covers it; NEEDLE_FULL=1")
def test_locked_folder_is_refused_at_once(first_run, tmp_path):
    """A lock held on run.lock (as a running run holds it): the second run stops at once
    without touching the folder, even with --overwrite."""
    out = tmp_path / "out"
    shutil.copytree(first_run / "out", out)
    before = digest(out)
    with open(out / "run.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        t0 = time.monotonic()
        proc = cli("run", FAST, "--out", out, "--overwrite", *SHORT, cwd=tmp_path)
        wall = time.monotonic() - t0
    assert proc.returncode == 2
    assert "another run is writing" in one_error_line(proc.stderr)
    assert digest(out) == before
    assert wall < 30  # no waiting for the lock (a run of this scene takes about as long)


def test_two_concurrent_runs(tmp_path):
    """Two real runs into one folder: the second fails at once; the first, stopped by
    SIGINT after that, recorded its own run only (its t_end, its rows)."""
    out = tmp_path / "out"
    first = subprocess.Popen(CLI + ["run", str(FAST), "--out", str(out), "--quiet", "--set",
                                    "output.figures=false", "--set", "time.t_end=400"], cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(first):
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and first.poll() is None:
            try:
                if json.loads((out / "run.json").read_text())["steps"] >= 1:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)
        assert first.poll() is None, first.communicate()
        second = cli("run", FAST, "--out", out, "--overwrite", *SHORT, cwd=tmp_path)
        assert first.poll() is None  # still running: the refusal was not an earlier-results one
        assert second.returncode == 2
        assert "another run is writing" in one_error_line(second.stderr)
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=60)
    assert first.returncode == 130, err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "interrupted" and info["t_end"] == 400.0
    rows = (out / "timeseries.csv").read_text().splitlines()
    # one row per step (and t = 0); the interrupt may land between a step and its row
    assert rows[1].startswith("0,") and info["steps"] - 1 <= len(rows) - 2 <= info["steps"]
    assert info["steps"] > 0


@pytest.mark.parametrize("where", ["/proc/needle-x/out", "/sys/needle-x", "FILE/out"] if FULL
                         else ["/proc/needle-x/out", "FILE/out"])
def test_unwritable_out_is_one_line(tmp_path, where):
    if where.startswith("FILE"):
        (tmp_path / "FILE").write_text("a file")
    proc = cli("run", FAST, "--out", where, *SHORT, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error_line(proc.stderr)
    assert where.split("/")[1] in line or "FILE" in line, line
    assert not list(tmp_path.glob("**/run.json*"))


def test_python_api_leaves_foreign_files_alone(tmp_path):
    """Through the Python API a folder with files of its own (a demo's figure) is written
    into, but one that holds a file a run writes is refused, even with overwrite."""
    from mpi4py import MPI
    from needle_dolfinx import output
    from needle_dolfinx import scene as sc
    scene = sc.load(FAST)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "figure.png").write_text("not ours")
    folder = output.ResultsFolder(mine, scene, MPI.COMM_SELF)
    folder.write_scene()
    folder.release()
    assert (mine / "figure.png").read_text() == "not ours" and (mine / "scene.toml").is_file()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "timeseries.csv").write_text("a,b\n")
    with pytest.raises(output.OutputError, match="not a results folder"):
        output.ResultsFolder(theirs, scene, MPI.COMM_SELF, overwrite=True)
    assert (theirs / "timeseries.csv").read_text() == "a,b\n" and not (theirs / "run.lock").exists()

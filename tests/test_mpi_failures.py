"""Under ``mpirun -n 2`` one failure stops every rank, with one message and a record.

Each case runs the command line under mpirun with a timeout, so that a hang fails the
test instead of hanging CI; the ranks' fate is read from mpirun's exit status, stderr
(the ``needle-dolfinx:`` lines, mpirun's own banners aside), run.json and the fields.
The reduced form leaves out /sys and SIGTERM to both ranks (NEEDLE_FULL=1 runs them).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FULL
from test_signals import fields_readable, run_json, wait_for

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
MPIRUN = shutil.which("mpirun")
LONG = ["--set", "time.t_end=400", "--set", "output.figures=false", "--quiet"]

pytestmark = [pytest.mark.slow, pytest.mark.mpi, pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed"),
              pytest.mark.skipif(shutil.which("h5dump") is None, reason="hdf5-tools (make setup) missing")]


def _env() -> dict:
    """No MPI variables of this (singleton) process for the nested mpirun."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "OPAL_"))}


def mpirun(args, cwd, **kw) -> subprocess.Popen:
    cmd = [MPIRUN, "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, "-m",
           "needle_dolfinx"] + [str(a) for a in args]
    return subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), start_new_session=True, **kw)


def finish(p: subprocess.Popen, timeout: float) -> str:
    """Wait for mpirun and its ranks; kill the whole session on a hang (and fail)."""
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"mpirun did not end within {timeout} s (a rank hangs)")
    return err


def ours(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("needle-dolfinx:")]


def ranks_of(p: subprocess.Popen) -> list[int]:
    out = subprocess.run(["pgrep", "-s", str(p.pid), "-f", "needle_dolfinx"], capture_output=True,
                         text=True).stdout.split()
    return [int(x) for x in out if int(x) != p.pid]


@pytest.mark.parametrize("where", ["/proc/needle-x/out", "/sys/needle-x"] if FULL else ["/proc/needle-x/out"])
def test_unwritable_out_stops_every_rank(tmp_path, where):
    p = mpirun(["run", FAST, "--out", where, "--quiet"], tmp_path)
    err = finish(p, 120)
    assert p.returncode == 2, err
    lines = ours(err)
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: --out"), err
    assert "Traceback" not in err


@pytest.mark.parametrize("target", ["ranks", "mpirun", "rank 1"] if FULL else ["mpirun", "rank 1"])
def test_sigterm_under_mpi(tmp_path, target):
    """SIGTERM to both ranks, to mpirun (as Ctrl-C to mpirun: it sends SIGTERM to the
    ranks, then SIGKILL), or to one rank only: every rank ends, run.json says interrupted,
    the fields are readable."""
    out = tmp_path / "out"
    p = mpirun(["run", FAST, "--out", out, *LONG, "--set", "output.interval=0.02"], tmp_path)
    try:
        wait_for(lambda: run_json(out).get("steps", 0) >= 1, p)
        wait_for(lambda: (out / "fields.xdmf").is_file(), p)
        pids = ranks_of(p)
        assert len(pids) == 2, pids
        if target == "mpirun":
            p.send_signal(signal.SIGINT)
        else:
            for pid in (pids if target == "ranks" else pids[1:]):
                os.kill(pid, signal.SIGTERM)
        err = finish(p, 60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode != 0
    assert "Traceback" not in err
    assert len([ln for ln in ours(err) if "error" in ln]) <= 1, err
    info = run_json(out)
    assert info["status"] == "interrupted" and "SIG" in info["error"], info
    assert info["steps"] >= 1
    fields_readable(out)


def test_failure_on_one_rank_only(tmp_path):
    """A tissue form that raises on rank 1 only (while rank 0 waits in the assembly): the
    job ends within the agreement timeout, with one message and run.json 'failed'."""
    form = tmp_path / "flaky.py"
    form.write_text(
        "from mpi4py import MPI\n"
        "from needle_dolfinx.physics.tissue import KelvinVoigt\n\n\n"
        "class Flaky(KelvinVoigt):\n"
        "    def stiffness(self, u, w, dx):\n"
        "        if MPI.COMM_WORLD.rank == 1:\n"
        "            raise RuntimeError('only on rank 1')\n"
        "        return super().stiffness(u, w, dx)\n")
    scene = tmp_path / "flaky.toml"
    scene.write_text(FAST.read_text() + '\n[tissue]\nmodel = "flaky.py:Flaky"\n')
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = mpirun(["run", scene, "--out", out, "--allow-code", *LONG], tmp_path)
    err = finish(p, 120)
    wall = time.monotonic() - t0
    assert p.returncode != 0
    lines = ours(err)
    assert len(lines) == 1 and "only on rank 1" in lines[0], err
    info = run_json(out)
    assert info["status"] == "failed" and "only on rank 1" in info["error"], info
    assert wall < 60


def test_full_disk_under_mpi(tmp_path):
    """A results folder on a 300 kB file system: every rank stops at the same step, one
    line, run.json 'failed' naming the disk, the fields readable."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("mounting a small tmpfs needs root")
    try:
        p = mpirun(["run", FAST, "--out", mnt / "out", *LONG], tmp_path)
        err = finish(p, 120)
        assert p.returncode != 0
        assert "Traceback" not in err and "HDF5-DIAG" not in err, err[-2000:]
        lines = ours(err)
        assert len(lines) == 1 and "failed" in lines[0], err
        info = run_json(mnt / "out")
        assert info["status"] == "failed", info
        assert not list((mnt / "out").glob("*.tmp"))
        fields_readable(mnt / "out")
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)

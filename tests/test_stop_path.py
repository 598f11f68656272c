"""One stop path for every command (needle_dolfinx.signals): closed streams only silence
the messages, every stop signal is recorded, a death the process cannot record (kill -9,
a native abort) is recorded by its watchdog, a fit survives a dead worker and its workers
die with it, and under mpirun fit and compare exit alike on every rank.

Every test starts processes with timeouts; the scene is the fast one, cut short.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import needle_curve
from conftest import reaped

#: every test here starts processes (seconds each)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
CLI = [sys.executable, "-m", "needle_dolfinx"]
LONG = ["--set", "time.t_end=400", "--set", "output.figures=false", "--quiet"]
COLUMNS = "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "tests"), os.environ.get("PYTHONPATH", "")]))


def run_json(out: Path, name: str = "run.json") -> dict:
    try:
        return json.loads((out / name).read_text())
    except (OSError, ValueError):
        return {}


def wait_for(cond, timeout: float = 120.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"ended early ({proc.returncode}): {proc.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.05)


def started(out: Path) -> bool:
    return run_json(out).get("steps", 0) >= 1


# -- streams --------------------------------------------------------------------------------------
@pytest.mark.parametrize("fd", [1, 2], ids=[">&-", "2>&-"])
def test_a_closed_stream_only_silences_the_messages(tmp_path, fd):
    out = tmp_path / "out"
    err = tmp_path / "stderr.txt"
    with open(err, "w") as f:
        p = subprocess.run(CLI + ["run", str(FAST), "--out", str(out), "--set", "time.t_end=0.2",
                                  "--set", "output.figures=false"], cwd=tmp_path, timeout=180,
                           stdout=f if fd == 2 else None, stderr=f if fd == 1 else None,
                           preexec_fn=lambda: os.close(fd))
    assert p.returncode == 0, err.read_text()
    assert run_json(out)["status"] == "completed"
    assert "Traceback" not in err.read_text()
    rows = (out / "timeseries.csv").read_text().splitlines()
    n = rows[0].count(",")
    assert len(rows) == 2 + 50 and all(r.count(",") == n for r in rows)  # no message landed in it


# -- every stop signal is recorded ----------------------------------------------------------------
@pytest.mark.parametrize("sig", ["SIGQUIT", "SIGUSR1", "SIGXCPU"])
def test_every_stop_signal_ends_interrupted(tmp_path, sig):
    out = tmp_path / "out"
    p = subprocess.Popen(CLI + ["run", str(FAST), "--out", str(out), *LONG], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(p):
        wait_for(lambda: started(out), proc=p)
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    info = run_json(out)
    assert info["status"] == "interrupted" and sig in info["error"], info
    assert "Traceback" not in err


SLOW_CLOSE = """
import sys, time
import needle_dolfinx.output.folder as folder
from needle_dolfinx import signals
signals.STOP_GRACE = 3.0  # time for the main thread to take the stop, even on a busy machine
real = folder.ResultsFolder.close
def slow(self, *args, **kwargs):  # the fields of a large run, flushed under load
    time.sleep(6.0)
    return real(self, *args, **kwargs)
folder.ResultsFolder.close = slow
from needle_dolfinx.cli import main
sys.argv = ["needle-dolfinx"] + sys.argv[1:]
sys.exit(main())
"""


def test_a_stop_whose_closing_outlasts_the_grace_is_recorded_interrupted(tmp_path):
    """The main thread takes the stop, then closes the folder for longer than
    ``signals.STOP_GRACE``: the watcher ends the process, and run.json says
    ``interrupted``, written by the main thread when it took the stop (not the watcher's
    record, nor the watchdog's ``failed``)."""
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-c", SLOW_CLOSE, "run", str(FAST), "--out", str(out), *LONG],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with reaped(p):
        wait_for(lambda: started(out), proc=p)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    wait_for(lambda: run_json(out).get("status") != "running", timeout=20)
    info = run_json(out)
    assert info["status"] == "interrupted" and info["error"] == "interrupted by SIGTERM", info
    assert info["steps"] >= 1 and info["t_reached"] > 0, info


def _limit_cpu(seconds: int):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_CPU, (seconds, seconds))
    return set_limit


def test_the_cpu_time_limit_does_not_leave_a_running_record(tmp_path):
    """``ulimit -t``: SIGXCPU, then SIGKILL at the same limit: the watchdog records it."""
    out = tmp_path / "out"
    p = subprocess.run(CLI + ["run", str(FAST), "--out", str(out), *LONG], cwd=tmp_path, timeout=180,
                       capture_output=True, text=True, preexec_fn=_limit_cpu(12))
    assert p.returncode != 0
    wait_for(lambda: run_json(out).get("status") not in (None, "running"), timeout=20)
    assert run_json(out)["status"] in ("interrupted", "failed"), run_json(out)


def test_a_native_abort_is_recorded_failed_by_the_watchdog(tmp_path):
    """SIGABRT (glibc's abort inside C code) cannot be handled by Python."""
    out = tmp_path / "out"
    p = subprocess.Popen(CLI + ["run", str(FAST), "--out", str(out), *LONG], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with reaped(p):
        wait_for(lambda: started(out), proc=p)
        p.send_signal(signal.SIGABRT)
        p.communicate(timeout=60)
    assert p.returncode == -signal.SIGABRT
    wait_for(lambda: run_json(out).get("status") != "running", timeout=20)
    info = run_json(out)
    assert info["status"] == "failed" and "watchdog" in info["error"] and info["steps"] >= 1, info


def _mpi_env() -> dict:
    """No MPI variables of this (singleton) process for the nested mpirun."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "OPAL_"))}


def _mpirun() -> list[str] | None:
    exe = shutil.which("mpirun")
    return None if exe is None else [exe, "--allow-run-as-root", "--oversubscribe", "-n", "2"]


@pytest.mark.mpi
@pytest.mark.skipif(_mpirun() is None, reason="no mpirun")
def test_a_native_abort_of_a_rank_under_mpi_is_recorded(tmp_path):
    out = tmp_path / "out"
    # Open MPI's own SIGABRT handler prints a backtrace with calls that are not
    # async-signal-safe: a signal landing inside malloc can hang the rank there (seen once
    # in a CI run). The abort itself, and what the parent records of it, are what is tested.
    env = {**_mpi_env(), "OMPI_MCA_opal_signal": "7,8,11"}
    p = subprocess.Popen(_mpirun() + CLI + ["run", str(FAST), "--out", str(out), *LONG], cwd=tmp_path,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)
    with reaped(p):
        wait_for(lambda: started(out), proc=p, timeout=180)
        ranks = _descendants(p.pid)
        pids = [q for q in ranks if "needle_dolfinx" in _cmdline(q)]
        assert len(pids) == 2, [_cmdline(q) for q in ranks]
        os.kill(max(pids), signal.SIGABRT)  # the second rank started
        p.communicate(timeout=60)
    assert p.returncode != 0
    wait_for(lambda: run_json(out).get("status") != "running", timeout=30)
    assert run_json(out)["status"] == "failed", run_json(out)


@pytest.mark.mpi
@pytest.mark.parametrize("command, words", [
    (["fit", "x.csv", "--params", "tissue.E"], ("runs in one process", "mpirun", "mpi4py.futures")),
    (["compare", "fast.toml", "x.csv"], ("x.csv",)),  # every rank reads the missing file alike
])
def test_mpirun_fit_and_compare_exit_alike_on_every_rank(tmp_path, command, words):
    if _mpirun() is None:
        pytest.skip("no mpirun")
    p = subprocess.run(_mpirun() + CLI + command + ["--columns", "t=a,depth=b,force=c"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120, env=_mpi_env())
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("needle-dolfinx:")]  # mpirun's banner aside
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and all(w in lines[0] for w in words), p.stderr


def test_compare_refuses_an_unusable_out_before_any_work(tmp_path):
    from needle_dolfinx.calibration import ResultsError, compare_recording
    rec = tmp_path / "trial.csv"
    needle_curve.write_recording(rec, np.random.default_rng(3))

    def never(*a, **k):
        raise AssertionError("a forward model was built")
    with pytest.raises(ResultsError, match="/proc/needle-x"):
        compare_recording(needle_curve.SCENE, rec, COLUMNS, never, out="/proc/needle-x")


# -- fit workers --------------------------------------------------------------------------------------
FIT = """
import json, os, sys, time
import numpy as np
import needle_curve
from needle_dolfinx.calibration import fit_recording

class Slow(needle_curve.NeedleCurve):
    def __init__(self, t, d, kill_at, pause):
        super().__init__(t, d)
        self.kill_at, self.pause, self.calls = kill_at, pause, 0
    def simulate(self, p):
        import multiprocessing
        self.calls += 1
        time.sleep(self.pause)
        if multiprocessing.parent_process() is not None and self.calls == self.kill_at:
            os.kill(os.getpid(), 9)
        return super().simulate(p)

def factory(scene, times, displacement, coarse=False):
    return Slow(times, displacement, int(sys.argv[2]), float(sys.argv[3]))

if __name__ == "__main__":
    needle_curve.write_recording("trial.csv", np.random.default_rng(5))
    res, folder = fit_recording("trial.csv", "t=time*1e-6, depth=pz*1e-3, force=-fz*1e-3", needle_curve.SCENE,
                                "contact.k,friction.K", factory, out=sys.argv[1], jobs=2, figure=False)
    print(res.status, res.message)
"""


def test_a_killed_worker_ends_the_fit_failed_with_its_best_point(tmp_path):
    (tmp_path / "fit_script.py").write_text(FIT)
    p = subprocess.run([sys.executable, "fit_script.py", "out", "6", "0.0"], cwd=tmp_path, env=ENV,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    assert p.stdout.startswith("failed") and "process died" in p.stdout, p.stdout
    info = run_json(tmp_path / "out", "fit.json")
    assert info["status"] == "failed" and info["n_simulations"] > 0, info
    assert info["rmse_N"] is not None and np.isfinite(info["rmse_N"])  # the best point, kept


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        q = todo.pop()
        try:
            kids = [int(c) for t in os.listdir(f"/proc/{q}/task")
                    for c in Path(f"/proc/{q}/task/{t}/children").read_text().split()]
        except OSError:
            kids = []
        out += kids
        todo += kids
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_the_workers_die_with_a_killed_fit(tmp_path):
    (tmp_path / "fit_script.py").write_text(FIT)
    p = subprocess.Popen([sys.executable, "fit_script.py", "out", "0", "0.5"], cwd=tmp_path, env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with reaped(p):
        wait_for(lambda: len([q for q in _descendants(p.pid) if "multiprocessing" in _cmdline(q)]) >= 3,
                 proc=p, timeout=120)  # the two workers and the resource tracker
        kids = _descendants(p.pid)
        p.kill()
        p.communicate(timeout=30)
    deadline = time.monotonic() + 20
    while any(_alive(q) for q in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [(_cmdline(q)) for q in kids if _alive(q)]
    wait_for(lambda: run_json(tmp_path / "out", "fit.json").get("status") not in (None, "running"), timeout=20)
    assert run_json(tmp_path / "out", "fit.json")["status"] == "failed"

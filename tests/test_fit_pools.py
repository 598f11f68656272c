"""Where a fit's forward runs go: this process, spawned processes, an mpi4py.futures pool.

The same fit on every pool gives the same numbers (the runs are deterministic, the
optimizer sees them in the same order); a worker keeps its model (and so its engine)
from one run to the next. The MPI pools run under ``mpirun -n 3 python -m
mpi4py.futures`` (one manager, two workers), every process with a timeout.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import FULL
from needle_curve import TRUTH, NeedleCurve, motion
from needle_dolfinx.calibration import fit, parse_params
from needle_dolfinx.calibration.pools import Pool

TESTS = Path(__file__).resolve().parent
KEYS = "contact.k,puncture.force,cutting.force,friction.K"
START = {"contact": {"k": 260.0}, "puncture": {"force": 0.7}, "cutting": {"force": 0.45},
         "friction": {"K": 30.0}, "hold": {"relax": 0.4, "offset": 0.0}}


class CountingModel:
    """Returns [its process id, how many runs this instance has made] (state kept by a worker)."""

    def __init__(self) -> None:
        self.calls = 0

    def simulate(self, p):
        self.calls += 1
        return np.array([float(os.getpid()), float(self.calls)])


def data():
    rng = np.random.default_rng(21)
    t, d = motion(rng, rate=40.0)
    clean = NeedleCurve(t, d).simulate(TRUTH)
    return t, d, clean + 0.02 * np.abs(clean).max() * rng.standard_normal(t.size)


def counted(pool: Pool) -> dict[int, list[int]]:
    seen: dict[int, list[int]] = {}
    for _ in range(3):
        for f, why, _s in pool.run("count", [{}] * 4, 2):
            assert why is None, why
            seen.setdefault(int(f[0]), []).append(int(f[1]))
    return seen


MPI_SCRIPT = """
import json, sys
from needle_dolfinx.calibration.pools import petsc_on_self
petsc_on_self()  # every rank, before PETSc's first import (conftest's)
sys.path.insert(0, {tests!r})
from test_fit_pools import KEYS, START, CountingModel, counted, data
from needle_curve import NeedleCurve
from needle_dolfinx.calibration import fit, parse_params
from needle_dolfinx.calibration.pools import Pool


def main():
    t, d, f = data()
    res = fit(NeedleCurve(t, d), t, f, parse_params(KEYS, START), jobs=2)
    with Pool({{"count": CountingModel()}}, 2) as pool:
        seen = counted(pool)
    json.dump({{"params": res.params, "std_errors": res.std_errors, "n": res.n_simulations,
               "timing": res.timing, "seen": seen, "kind": pool.kind}}, open(sys.argv[1], "w"))


if __name__ == "__main__":
    main()
"""


def mpi_run(tmp_path, args, timeout=240):
    cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "--bind-to", "none", "-n", "3", sys.executable,
           "-m", "mpi4py.futures", *args]
    return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(TESTS)})


@pytest.mark.slow
@pytest.mark.mpi
def test_fit_on_an_mpi_pool_equals_the_fit_here(tmp_path):
    t, d, f = data()
    here = fit(NeedleCurve(t, d), t, f, parse_params(KEYS, START), jobs=1)
    assert here.status == "converged" and here.timing["pool"]["kind"] == "serial"
    script = tmp_path / "mpi_fit.py"
    script.write_text(MPI_SCRIPT.format(tests=str(TESTS)))
    r = mpi_run(tmp_path, [str(script), str(tmp_path / "out.json")])
    assert r.returncode == 0, r.stderr[-2000:]
    there = json.loads((tmp_path / "out.json").read_text())
    assert there["kind"] == "mpi" and there["timing"]["pool"] == {"kind": "mpi", "size": 2}
    assert there["n"] == here.n_simulations
    for k, v in here.params.items():
        assert abs(there["params"][k] - v) <= 1e-9 * abs(v), (k, there["params"][k], v)
        assert there["std_errors"][k] == pytest.approx(here.std_errors[k], rel=1e-9)
    # each worker kept its model: its runs counted 1, 2, 3, ... on one instance
    seen = {int(k): v for k, v in there["seen"].items()}
    assert 1 <= len(seen) <= 2 and sum(len(v) for v in seen.values()) == 12
    assert all(v == list(range(1, len(v) + 1)) for v in seen.values()), seen


@pytest.mark.slow
def test_spawned_workers_keep_their_model_between_runs():
    with Pool({"count": CountingModel()}, 2) as pool:
        assert pool.kind == "processes" and pool.size == 2
        seen = counted(pool)
    assert os.getpid() not in seen and 1 <= len(seen) <= 2
    assert sum(len(v) for v in seen.values()) == 12
    assert all(v == list(range(1, len(v) + 1)) for v in seen.values()), seen
    with Pool({"count": CountingModel()}, 1) as pool:  # serial: this process, one instance
        assert pool.kind == "serial" and counted(pool) == {os.getpid(): list(range(1, 13))}


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(not FULL, reason="NEEDLE_FULL=1: the simulator under mpirun (~30 s idle, 70 s at load 12)")
def test_cli_fit_under_mpirun_equals_jobs_1(tmp_path):
    """The simulator's fit (one key) from the command line on the MPI pool and in one process."""
    from test_fitting import COLUMNS, SHORT, measured_motion, write_recording
    from needle_dolfinx.calibration import simulator
    from needle_dolfinx import scene as sc
    rng = np.random.default_rng(3)
    t, d = measured_motion(rng)
    f = simulator.SceneModel(sc.load("fast.toml", SHORT), t, d).simulate({})
    write_recording(tmp_path / "a.csv", t, d, f, np.random.default_rng(4))
    sets = [a for s in SHORT + ["friction.K=33.0"] for a in ("--set", s)]
    args = ["-m", "needle_dolfinx", "fit", "a.csv", "--columns", COLUMNS, "--scene", "fast.toml", *sets,
            "--params", "friction.K", "-q"]
    one = subprocess.run([sys.executable, *args, "--jobs", "1", "--out", "one"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr[-2000:]
    two = mpi_run(tmp_path, [*args, "--jobs", "2", "--out", "two"], timeout=300)
    assert two.returncode == 0, two.stderr[-2000:]
    a, b = (json.loads((tmp_path / n / "fit.json").read_text()) for n in ("one", "two"))
    assert b["timing"]["pool"] == {"kind": "mpi", "size": 2} and a["timing"]["pool"]["kind"] == "serial"
    assert abs(b["params"]["friction.K"] / a["params"]["friction.K"] - 1) <= 1e-9
    assert abs(a["params"]["friction.K"] / 50.0 - 1) < 0.02  # the truth
    assert b["n_simulations"] == a["n_simulations"] == b["timing"]["n_runs"]


class _Returns:
    """A forward model returning a fixed array (picklable)."""

    def __init__(self, f) -> None:
        self.f = f

    def simulate(self, p):
        return self.f


@pytest.mark.parametrize("f, words", [([1.0, float("nan"), 2.0], "non-finite"), ([1.0, 2.0], "shape (2,)"),
                                      ([1.0, float("inf"), 2.0], "non-finite")])
def test_a_run_that_returns_a_bad_force_is_a_failure_not_a_result(f, words):
    # a NaN or an infinity in a run's force would poison the residual and its Jacobian; a
    # wrong length would be broadcast or misaligned: each is counted as a failed run
    with Pool({"m": _Returns(np.array(f)), "ok": _Returns(np.array([1.0, 2.0, 3.0]))}, jobs=1) as pool:
        (bad,), (good,) = pool.run("m", [{}], 3), pool.run("ok", [{}], 3)
    assert bad[0] is None and words in bad[1], bad
    np.testing.assert_array_equal(good[0], [1.0, 2.0, 3.0])
    assert good[1] is None and len(pool.run_times) == 2

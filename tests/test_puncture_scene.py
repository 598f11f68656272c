"""The shipped puncture scene: every column the same on 1, 2 and 3 processes, the energy
ledger closed, the steps in air skipped.

``make test`` runs puncture.toml to 6.6 s (contact, indentation, puncture at 6.2 s, cutting
and friction); NEEDLE_FULL=1 runs its whole 31 s.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import FULL

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow

MPIRUN = shutil.which("mpirun")
T_END = None if FULL else 6.6


def run_cli(out: Path, ranks: int = 1, scene: str = "puncture.toml", sets=None) -> dict:
    cmd = [sys.executable, "-m", "needle_dolfinx.cli", "run", scene, "--out", str(out),
           "--set", "output.interval=0", "--set", "output.figures=false", "-q"]
    if sets is not None:
        for item in sets:
            cmd += ["--set", item]
    elif T_END is not None:
        cmd += ["--set", f"time.t_end={T_END}"]
    if ranks > 1:
        cmd = [MPIRUN, "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    data = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    return {k: data[k] for k in data.dtype.names}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return run_cli(tmp_path_factory.mktemp("serial") / "r")


def test_puncture_scene_forces_and_ledger(serial):
    R = serial
    k = int(np.flatnonzero(R["punctured"])[0])
    assert R["contact_force"][k] >= 0.3 > R["contact_force"][k - 1]
    assert R["cutting_force"].max() == 0.05
    np.testing.assert_allclose(R["needle_force"],
                               R["contact_force"] + R["cutting_force"] + R["friction_total"],
                               rtol=1e-9, atol=1e-12)  # the CSV keeps 10 digits
    # the ledger: the work of the needle's loads on the tissue = kinetic + strain + dissipated
    w = R["external_work"][-1]
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    assert w > 0 and abs(w - stored) <= 1e-3 * w, (w, stored)
    # no solve while the tip is in air and the tissue at rest
    air = (R["tip_depth"] < -1e-3) & (R["t"] < 4.0)
    assert air.sum() > 300 and (R["solved"][air] == 0).all()


@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
@pytest.mark.parametrize("ranks", [2, 3])
def test_puncture_scene_parallel_parity(serial, tmp_path, ranks):
    par = run_cli(tmp_path / "r", ranks)
    worst = (0.0, "")
    for key, a in serial.items():
        scale = max(np.abs(a).max(), 1e-300)
        err = np.abs(par[key] - a).max()
        assert err <= 1e-8 * scale or (key == "constraint_residual" and err < 1e-14), (key, err, scale)
        if key != "constraint_residual":
            worst = max(worst, (err / scale, key))
    print(f"puncture.toml on {ranks} ranks vs serial: worst column {worst[1]}, {worst[0]:.3g} of its largest value")


#: fast.toml with a 6 mm top layer whose interface the tip indents at 13 mm/s with friction
#: until 0.4 N (puncture at 0.70 s, h_path = 1 mm): the interface rows, the shaft rows and the friction in
#: one local system
INTERFACE = ["time.t_end=0.72", "layers.depths=[0.006]", "layers.cutting_force=[0.1, 0.05]",
             "layers.puncture_force=[0, 0.4]", "mesh.h_path=1e-3"]


@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
def test_interface_puncture_parallel_parity(tmp_path):
    a = run_cli(tmp_path / "s", 1, "fast.toml", INTERFACE)
    b = run_cli(tmp_path / "p", 2, "fast.toml", INTERFACE)
    assert a["contact_force"].max() >= 0.4 and (a["contact_force"] > 0).sum() >= 2
    worst = (0.0, "")
    for key, x in a.items():
        scale = max(np.abs(x).max(), 1e-300)
        err = np.abs(b[key] - x).max()
        assert err <= 1e-8 * scale or (key == "constraint_residual" and err < 1e-14), (key, err, scale)
        if key != "constraint_residual":
            worst = max(worst, (err / scale, key))
    print(f"interface puncture on 2 ranks vs serial: worst column {worst[1]}, {worst[0]:.3g} of its largest value")

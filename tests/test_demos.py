"""Every script in demos/ runs to the end in its reduced form, as a user starts it.

Each demo is run as a subprocess from an empty folder with ``NEEDLE_DEMO_FAST=1`` (the
demos of the needle case then take the coarse scene; the others ignore it) and must exit
0 and leave its results in ``results/<demo name>/``. The needle demos are also checked
for what they promise: the figures, the time series, the run record.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DEMOS = sorted((REPO / "demos").glob("*.py"))

#: Files each of our demos must leave in results/<name>/.
EXPECTED = {
    "insert_hold_retract": ["timeseries.csv", "run.json", "scene.toml", "fields.xdmf", "fig10.png",
                            "fig9_snapshots.png"],
    "oblique_tanh": ["timeseries.csv", "scene.toml", "fig10.png", "fig9_snapshots.png", "friction_laws.png"],
    "needle_3d": ["timeseries.csv", "run.json", "scene.toml", "fields.xdmf", "fig10.png", "fig9_snapshots.png"],
}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_demos_found():
    names = {d.stem for d in DEMOS}
    assert set(EXPECTED) <= names, names


@pytest.mark.parametrize("demo", DEMOS, ids=[d.stem for d in DEMOS])
def test_demo_runs(demo, tmp_path):
    env = dict(os.environ, NEEDLE_DEMO_FAST="1", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(demo)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    out = tmp_path / "results" / demo.stem
    assert out.is_dir() and any(out.iterdir()), f"{demo.name} wrote nothing to {out}"
    for name in EXPECTED.get(demo.stem, []):
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
        if name.endswith(".png"):
            assert f.read_bytes()[:8] == PNG_MAGIC, name
    if demo.stem in EXPECTED:
        # the needle demos log, they do not print
        assert proc.stdout == ""
        assert all(line.startswith("needle-dolfinx: ") for line in proc.stderr.splitlines()), proc.stderr
        rows = (out / "timeseries.csv").read_text().splitlines()
        assert len(rows) > 1000  # the reduced run still goes to the end (2000 steps)
    if demo.stem == "python_api":  # the scene built by hand runs the needle in and out
        import csv
        rows = list(csv.DictReader((out / "timeseries.csv").open()))
        assert len(rows) == 3000
        assert max(abs(float(r["friction_total"])) for r in rows) > 0.1
        assert float(rows[-1]["n_regions"]) == 0.0 and max(float(r["n_regions"]) for r in rows) >= 3
    if demo.stem == "needle_3d":
        head = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
        assert "bottom_force_z" in head
    if demo.stem == "insert_hold_retract":
        info = json.loads((out / "run.json").read_text())
        assert info["status"] == "completed" and info["scene"] == "insert_hold_retract"
        assert "dl_c/dt" in proc.stderr and "left the tissue" in proc.stderr
    if demo.stem == "calibrate":  # the fit recovers the truth; the second trial is at the noise
        summary = json.loads((out / "summary.json").read_text())
        assert summary["fast"] and summary["truth"] == {"tissue.E": 2e4, "puncture.force": 0.3}
        for key, truth in summary["truth"].items():
            assert abs(summary["fit"][key] / truth - 1) < 0.03, (key, summary["fit"][key])
        assert 0.015 < summary["compare_nrmse"] < 0.025
        assert (out / "fit" / "fit.png").read_bytes()[:8] == PNG_MAGIC
        # on Zener data the Zener fit has the lower AIC and fits to the noise
        assert summary["aic"]["zener"] < summary["aic"]["kelvin-voigt"] and summary["zener_nrmse"] < 0.025

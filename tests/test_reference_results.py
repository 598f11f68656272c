"""The shipped scenes against stored reference results, every column.

``tests/data/reference_<scene>.csv.gz`` holds every 10th row (and the last) of the
``timeseries.csv`` that ``needle-dolfinx run <scene>.toml --set output.interval=0 --set
output.figures=false`` wrote with the code of the main branch before the four-tier
restructure (docs/design.md, "Tiers"); the bottom_force columns are those of main once the
reaction was reported at t_{n+1} (the only columns that change made). A restructure that moves code without changing the
arithmetic reproduces each column to round-off; the bar is 1e-9 of the column's largest
|value| (the CSV keeps 10 digits), and an absolute 1e-14 for a column that is zero.

``make test`` runs the scenes to a shortened end time (the stored rows up to it are
compared) and one of them on two processes; NEEDLE_FULL=1 runs them to their end.
"""
from __future__ import annotations

import csv
import gzip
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

DATA = Path(__file__).resolve().parent / "data"
MPIRUN = shutil.which("mpirun")

#: Shortened end times for ``make test``, s: past the insertion (contact, regions, the
#: implicit stick-slip) and into the hold for the paper scene, into retraction.
SHORT = {"paper": 5.0, "oblique": 2.5, "layered": 2.5}

#: Columns that are zero (to round-off) in every reference row are held to this absolute
#: bar, m or N: the shaft-constraint residual is ~1e-17 m, its digits are round-off.
ZERO_BAR = 1e-14
ROUND_OFF_COLUMNS = ("constraint_residual",)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    """Header and values of a (possibly gzip'd) timeseries CSV."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def run_scene(name: str, out: Path, t_end: float | None, ranks: int = 1) -> Path:
    """Run a shipped scene with the CLI into ``out``; return its timeseries.csv."""
    cmd = [sys.executable, "-m", "needle_dolfinx.cli", "run", f"{name}.toml", "--out", str(out),
           "--set", "output.interval=0", "--set", "output.figures=false", "-q"]
    if t_end is not None:
        cmd += ["--set", f"time.t_end={t_end}"]
    if ranks > 1:
        cmd = [MPIRUN, "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return out / "timeseries.csv"


def worst_columns(ref_path: Path, new_path: Path) -> dict[str, float]:
    """Per column: max |new - ref| over the stored rows, relative to max |ref| over all of
    them (absolute for a column that is zero), on the rows both runs reached."""
    head_r, ref = read_csv(ref_path)
    head_n, new = read_csv(new_path)
    assert head_n[:len(head_r)] == head_r, (head_n, head_r)  # columns added later come after
    t_new = new[:, 0]
    rows = ref[ref[:, 0] <= t_new[-1] + 1e-12]
    assert len(rows) > 10
    # the stored rows are every 10th step: find them among the new run's by time
    idx = np.searchsorted(t_new, rows[:, 0] - 1e-12)
    assert np.allclose(t_new[idx], rows[:, 0], rtol=0, atol=1e-12)
    out = {}
    for j, key in enumerate(head_r):
        scale = 0.0 if key in ROUND_OFF_COLUMNS else np.abs(ref[:, j]).max()
        diff = np.abs(new[idx, j] - rows[:, j]).max()
        out[key] = diff / scale if scale > 0.0 else diff
    return out


def check(ref_name: str, csv_path: Path) -> None:
    ref = DATA / f"reference_{ref_name}.csv.gz"
    _, values = read_csv(ref)
    worst = worst_columns(ref, csv_path)
    key = max(worst, key=lambda k: -1.0 if k in ROUND_OFF_COLUMNS else worst[k])
    print(f"{ref_name}: worst column {key} {worst[key]:.2e}; "
          f"constraint_residual {worst['constraint_residual']:.1e} m")
    for j, (key, err) in enumerate(worst.items()):
        zero = key in ROUND_OFF_COLUMNS or np.abs(values[:, j]).max() == 0.0
        assert err <= (ZERO_BAR if zero else 1e-9), (ref_name, key, err)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "oblique", "layered"])
def test_scene_matches_reference(tmp_path, name):
    csv_path = run_scene(name, tmp_path / name, None if FULL else SHORT[name])
    check(name, csv_path)


@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
def test_scene_matches_reference_two_ranks(tmp_path):
    name = "oblique"
    csv_path = run_scene(name, tmp_path / name, None if FULL else 2.0, ranks=2)
    check(name, csv_path)

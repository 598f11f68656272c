"""Serial against ``mpirun -n N``: the same scene through the CLI, every CSV column compared.

The bar: max relative difference ≤ 1e-8 on every column, relative to the
column's largest magnitude in the serial run; columns that are zero (to round-off) must
stay below 1e-14 in absolute value.
"""
from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import mpi_env

#: Columns that are exactly zero in a correct run, compared in absolute value.
ZERO_COLUMNS = ("constraint_residual",)


def _run(scene: str, ranks: int, out: Path, sets: list[str]) -> dict[str, np.ndarray]:
    exe = [sys.executable, "-m", "needle_dolfinx.cli", "run", scene, "--out", str(out), "--quiet",
           "--set", "output.interval=0", "--set", "output.figures=false"]
    for s in sets:
        exe += ["--set", s]
    cmd = exe if ranks == 1 else [shutil.which("mpirun"), "--allow-run-as-root", "--oversubscribe",
                                  "-n", str(ranks)] + exe
    res = subprocess.run(cmd, capture_output=True, text=True, env=mpi_env(oversubscribed=ranks > (os.cpu_count() or 1)))
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[-12:])} failed: {res.stderr[-2000:]}")
    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def differences(ser: dict, par: dict) -> dict:
    """Per column: relative difference (or absolute, for zero columns) and whether it passes."""
    out = {}
    for key, x in ser.items():
        y = par[key]
        if len(x) != len(y):
            out[key] = {"rel": float("inf"), "ok": False}
            continue
        scale = float(np.abs(x).max())
        if key in ZERO_COLUMNS or scale == 0.0:
            d = float(np.abs(y).max())
            out[key] = {"abs": d, "ok": d <= 1e-14}
        else:
            d = float(np.abs(x - y).max() / scale)
            out[key] = {"rel": d, "scale": scale, "ok": d <= 1e-8}
    return out


def parity(scenes=("paper.toml", "oblique.toml"), ranks=(2, 3), sets: list[str] | None = None) -> dict:
    """Run each scene serially and on each number of processes; the column differences."""
    if shutil.which("mpirun") is None:
        return {"skipped": "mpirun not found"}
    sets = sets or []
    table = []
    with tempfile.TemporaryDirectory() as d:
        for scene in scenes:
            ser = _run(scene, 1, Path(d) / f"{scene}-1", sets)
            for n in ranks:
                diff = differences(ser, _run(scene, n, Path(d) / f"{scene}-{n}", sets))
                worst = max((v.get("rel", 0.0) for v in diff.values()), default=0.0)
                table.append({"scene": scene, "ranks": n, "sets": sets, "steps": len(ser["t"]),
                              "max_rel": worst, "all_ok": all(v["ok"] for v in diff.values()),
                              "columns": diff})
    return {"runs": table}


if __name__ == "__main__":
    import json
    print(json.dumps(parity(scenes=sys.argv[1:] or ("paper.toml", "oblique.toml")), indent=1))

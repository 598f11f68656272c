"""The README's "Python API" scripts run as they are: a scene in Python, the same from
objects, a Kelvin–Voigt block under a traction against its creep law (each ≤ 25 lines,
importing nothing but the package's face, mpi4py and the standard library)."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def script(name: str) -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(rf"<!-- api: {name} -->\n```python\n(.*?)```", text, re.S)
    assert m, f"README.md lost its '{name}' script"
    return m.group(1)


def run(code: str, cwd: Path) -> str:
    p = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "INFO" not in p.stderr, p.stderr  # the JIT's chatter silenced by the package
    return p.stdout


@pytest.mark.parametrize("name", ["scene", "objects", "creep"])
def test_scripts_are_short_and_import_only_the_package_face(name):
    code = script(name)
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 25
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            assert all(a.name in ("needle_dolfinx", "math") for a in node.names), ast.dump(node)
        elif isinstance(node, ast.ImportFrom):
            assert node.module == "mpi4py", ast.dump(node)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "nd":
            assert not node.attr.startswith("_"), node.attr


@pytest.mark.slow
def test_the_scene_script_runs_the_table_through_a_shallow_block(tmp_path):
    out = run(script("scene"), tmp_path)
    assert out.split()[:2] == ["completed", "625"], out  # 2.5 s of 4 ms steps
    rows = (tmp_path / "results" / "zener-70" / "timeseries.csv").read_text().splitlines()
    header = rows[0].split(",")
    depth = [float(r.split(",")[header.index("tip_depth")]) for r in rows[1:]]
    assert max(depth) == pytest.approx(0.015, abs=1e-12)  # the table's, not the scene's phases


@pytest.mark.slow
def test_the_objects_script_runs(tmp_path):
    out = run(script("objects"), tmp_path)
    steps, force = out.split()[0], float(out.split()[-2])
    assert steps == "625" and force > 0.0, out  # the friction resists the insertion


@pytest.mark.slow
def test_the_creep_script_is_within_2_percent_of_the_creep_law(tmp_path):
    out = run(script("creep"), tmp_path)
    m = re.search(r"at t = ([\d.]+) s: ([\d.]+), creep law ([\d.]+)", out)
    assert m, out
    t, ratio, law = (float(g) for g in m.groups())
    assert t == pytest.approx(0.05) and abs(ratio / law - 1) < 0.02, out

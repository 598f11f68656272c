"""Values that a run cannot survive are refused before any file is written, with one line
naming the key; what can only fail during the run ends as diverged; the command's smaller
promises (plot, bench, ``python -m needle_dolfinx``, the shipped paper.toml and the README
agree with the code).
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.physics import registry

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
CLI = [sys.executable, "-m", "needle_dolfinx"]


def cli(*args, cwd, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


#: --set values that a run cannot survive (tracebacks, aborts, a mesh of minutes) -> the key named.
CRASHED = {
    "needle.angle_deg=1": "needle.angle_deg", "needle.angle_deg=179": "needle.angle_deg",
    "lcm.probe=[0.001, 0.001]": "lcm.probe", "time.dt=1e-300": "time.dt",
    "tissue.E=1e308": "tissue.E", "tissue.thickness=1e300": "tissue.thickness",
    'tissue.model="math:pi"': "tissue.model", 'tissue.model="os:path"': "tissue.model",
    "mesh.h_path=1e-9": "mesh.h_path", "mesh.h=1e-12": "mesh.h", "mesh.h=2e-5": "mesh.h",
    'scene.name=".."': "scene.name", f"scene.name={'n' * 300}": "scene.name",
    "mesh.h=0.079": "mesh.h",
}


@pytest.mark.slow
def test_crashing_values_are_refused_before_any_file(tmp_path):
    for item, key in CRASHED.items():
        proc = cli("run", FAST, "--set", item, "--quiet", cwd=tmp_path, timeout=60)
        assert proc.returncode == 2, (item, proc.stderr)
        line = one_line(proc.stderr)
        assert line.startswith(f"needle-dolfinx: error: {key}"), (item, line)
    assert list(tmp_path.iterdir()) == [], "a refused run created files"


def test_width_1e_6_with_h_1e_7_is_refused_by_its_size(tmp_path):
    proc = cli("run", FAST, "--set", "mesh.width=1e-6", "--set", "mesh.x_contact=5e-7", "--set", "mesh.h=1e-7",
               cwd=tmp_path, timeout=60)
    assert proc.returncode == 2 and list(tmp_path.iterdir()) == []
    line = one_line(proc.stderr)
    assert "mesh.h" in line or "motion.t_insert" in line, line


def test_cell_estimate_is_close_to_gmsh():
    """The estimate that refuses a mesh before meshing is within 5 % of gmsh's count for a
    uniform mesh and errs on the large side, by at most 30 %, with refinement (measured:
    0.97-1.28 over h = 0.5-4 mm, h_path = 0.1-1 mm, 30 and 90 degrees)."""
    from needle_dolfinx.geometry.tissue_mesh import BlockGeometry, build_tissue_mesh
    for over in (["mesh.h=0.004"], ["mesh.h=0.004", "mesh.h_path=0.001"],
                 ["mesh.h=0.004", "mesh.h_path=0.0004", "needle.angle_deg=30"]):
        s = sc.load(None, over)
        m = s["mesh"]
        geom = BlockGeometry(width=m["width"], height=m["height"], x_contact=m["x_contact"], h=m["h"],
                             h_path=m["h_path"], theta_deg=s["needle"]["angle_deg"],
                             path_depth=1.2 * s["motion"]["speed"] * s["motion"]["t_insert"])
        msh = build_tissue_mesh(geom).mesh
        actual = msh.topology.index_map(2).size_global
        est, _ = sc.estimate_cells(s)
        lo, hi = (0.95, 1.05) if m["h_path"] == 0 else (1.0, 1.3)
        assert lo * actual <= est <= hi * actual, (over, est, actual)


def test_model_file_next_to_the_scene(tmp_path):
    """tissue.model = "form.py:Class" is found next to the scene file, from any folder; a
    form whose constructor raises or that lacks the interface is refused by name."""
    sub = tmp_path / "scenes"
    sub.mkdir()
    (sub / "form.py").write_text(
        "from needle_dolfinx.physics.tissue import KelvinVoigt\n\n\n"
        "class Mine(KelvinVoigt):\n    pass\n\n\n"
        "class Broken(KelvinVoigt):\n"
        "    def __init__(self, **kw):\n        raise ValueError('bad parameters')\n\n\n"
        "class NotAForm:\n    linear = True\n")
    for cls, ok in (("Mine", True), ("Broken", False), ("NotAForm", False)):
        f = sub / f"{cls}.toml"
        f.write_text(f'[tissue]\nmodel = "form.py:{cls}"\n')
        if ok:
            s = sc.load(f, allow_code=True)
            assert s["tissue"]["model"].endswith("form.py:Mine")
            assert registry.model_class(s["tissue"]["model"]).__name__ == "Mine"
        else:
            with pytest.raises(sc.SceneError) as exc:
                sc.load(f, allow_code=True)
            assert str(exc.value).startswith("tissue.model") and "\n" not in str(exc.value)
            assert ("bad parameters" if cls == "Broken" else "lacks") in str(exc.value)


# -- plot ---------------------------------------------------------------------------------
HEADER = ("t,tip_depth,contact_length,n_regions,friction_total,friction_nc,rel_velocity_probe,"
          "bottom_force_x,bottom_force_y")


def _rows(n: int) -> str:
    return "".join(f"{0.1 * k},{0.001 * k},0.001,1,0.1,0.01,0.0,0.0,-0.1\n" for k in range(n))


@pytest.mark.slow
def test_plot_missing_columns_and_truncated_row(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "timeseries.csv").write_text("t,tip_depth\n0,0\n0.1,0.001\n")
    proc = cli("plot", bad, cwd=tmp_path)
    assert proc.returncode == 2
    line = one_line(proc.stderr)
    assert "missing columns" in line and "contact_length" in line, line

    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "timeseries.csv").write_text(HEADER + "\n" + _rows(20) + "2.0,0.002,0.0")  # cut short
    figs = tmp_path / "figs"
    proc = cli("plot", cut, "--out", figs, "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "last row skipped" in one_line(proc.stderr)
    assert (figs / "fig10.png").read_bytes()[:4] == b"\x89PNG" and not (cut / "fig10.png").exists()

    middle = tmp_path / "middle"
    middle.mkdir()
    (middle / "timeseries.csv").write_text(HEADER + "\n" + _rows(3) + "x,y\n" + _rows(3))
    proc = cli("plot", middle, cwd=tmp_path)
    assert proc.returncode == 2 and "row 5" in one_line(proc.stderr)


# -- bench, python -m -----------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("args, words", [(["--only", ""], ["--only", "names no part"]),
                                         (["--only", " , "], ["--only", "names no part"]),
                                         (["--out", "FILE"], ["--out", "not a directory"])])
def test_bench_refusals(tmp_path, args, words):
    (tmp_path / "FILE").write_text("mine")
    proc = cli("bench", *args, cwd=tmp_path, timeout=60)
    assert proc.returncode == 2
    line = one_line(proc.stderr)
    assert all(w in line for w in words), line
    assert (tmp_path / "FILE").read_text() == "mine"


def test_python_m_needle_dolfinx(tmp_path):
    proc = cli("--version", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.startswith("needle-dolfinx "), proc
    proc = cli("run", "--help", cwd=tmp_path)
    assert proc.returncode == 0 and "--overwrite" in proc.stdout and "run.lock" in proc.stdout


# -- the shipped scene and the README agree with the code ------------------------------------
def test_paper_toml_is_the_generated_one(tmp_path):
    generated = sc.write_paper_scene(tmp_path / "paper.toml").read_text()
    assert (sc.SCENES_DIR / "paper.toml").read_text() == generated, \
        "scenes/paper.toml is behind the schema: rerun `python -m needle_dolfinx.scene`"
    assert "'cg-gamg'" in generated and "1 or 2" in generated


def test_readme_status_list_matches_the_code():
    """Every status that run.json can hold is in the README's list, and no other."""
    import inspect
    from needle_dolfinx import signals
    from needle_dolfinx.output import folder
    from needle_dolfinx.simulation import runner
    source = "".join(inspect.getsource(m) for m in (folder, runner, signals))
    code = set(re.findall(r'status(?:: str)? = "([a-z]+)"', source))
    code |= set(re.findall(r'record(?:_stop)?\("([a-z]+)"', source))
    readme = (REPO / "README.md").read_text()
    m = re.search(r"<!-- statuses -->(.*?)<!-- /statuses -->", readme, re.S)
    assert m, "README.md lost its status list"
    listed = set(re.findall(r"`([a-z]+)`", m.group(1)))
    assert code == {"running", "completed", "interrupted", "diverged", "failed"}, code
    assert listed == code, (listed, code)


# -- what can only fail during the run ends as diverged -----------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("implicit, words", [("true", ["moved off the needle line", "friction.K"]),
                                             ("false", ["more than the block", "friction.implicit = true"])])
def test_friction_too_strong_is_diverged(tmp_path, implicit, words):
    """friction.K = 1e6 N/m: implicitly the tissue is dragged off the needle line at
    t = 1.1 s; explicitly it is thrown about (nodes moving thousands of needle speeds), a
    result that means nothing."""
    out = tmp_path / "out"
    proc = cli("run", FAST, "--out", out, "--quiet", "--set", "friction.K=1e6", "--set",
               f"friction.implicit={implicit}", "--set", "output.figures=false", cwd=tmp_path, timeout=300)
    assert proc.returncode == 1, proc.stderr
    line = one_line(proc.stderr)
    assert line.startswith("needle-dolfinx: error: diverged: step "), line
    assert all(w in line for w in words), line
    import json
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "diverged" and info["traceback"] is None
    assert 0 < info["t_reached"] < 1.5


def test_mesh_above_free_memory_is_refused(monkeypatch):
    """Below MAX_CELLS but above what the free memory holds (BYTES_PER_CELL a cell)."""
    s = sc.load(None, ["mesh.h=0.0005"])  # about 6e4 cells, 0.6 GB by the estimate
    sc.check_resources(s)
    from needle_dolfinx import resources
    monkeypatch.setattr(resources, "free_memory", lambda: 1e8)  # 100 MB free: 1e4 cells
    with pytest.raises(sc.SceneError) as exc:
        sc.check_resources(s)
    msg = str(exc.value)
    assert msg.startswith("mesh.h = 0.0005") and "free memory" in msg and "\n" not in msg

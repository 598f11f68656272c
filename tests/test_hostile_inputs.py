"""Input as a hostile or careless user gives it, class by class (README, "Reliability").

Every refusal is one line ``needle-dolfinx: error: ...`` and exit code 2 before any work,
for every command; a scene never runs code without consent; a file is read only if it
is a regular file of bounded size; the state a killed process leaves (the JIT cache) is
recognized by its owner's death. The expected values are the promises themselves (the
exit code, the line, the files left) and, for the thresholds, the numbers written out
here again (the smallest layer, the memory limit).
"""
from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.inputs.recording import RecordingError, read_recording

CLI = [sys.executable, "-m", "needle_dolfinx"]
FAST = sc.SCENES_DIR / "fast.toml"
SPEC = "t=t,depth=d,force=f"
#: A token that must never reach stderr (a file's content, the environment).
#: The size bounds the README states: 1 GiB for a data file, 1 MiB for a scene file.
MAX_DATA_BYTES, MAX_SCENE_BYTES = 2 ** 30, 2 ** 20
SECRET = "needle-secret-token-0f3c9"


def cli(*args, cwd, env=None, timeout=60, limit_as=4 * 2 ** 30) -> subprocess.CompletedProcess:
    """The command in a process with a timeout and an address-space limit (a reader that
    consumed /dev/zero would take the machine's memory within seconds)."""
    return subprocess.run(CLI + [str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (limit_as, limit_as)))


def error_line(proc: subprocess.CompletedProcess) -> str:
    """The one error line of a refused command (exit 2, nothing else on stderr)."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr[-2000:])
    assert lines[0].startswith("needle-dolfinx: error: "), lines[0]
    return lines[0]


def recording(path: Path, n: int = 50) -> Path:
    t = np.linspace(0.0, 2.0, n)
    d = 0.013 * t
    path.write_text("t,d,f\n" + "".join(f"{a:.6g},{b:.6g},{0.1 * b:.6g}\n" for a, b in zip(t, d)))
    return path


# -- 1. a scene is data, not code -----------------------------------------------------------
FORM = """import pathlib
pathlib.Path(__file__).with_name("RAN").write_text("this module was imported")
from needle_dolfinx.physics.tissue import KelvinVoigt


class Mine(KelvinVoigt):
    pass
"""


@pytest.mark.slow
def test_a_scene_naming_code_is_refused_and_its_code_never_runs(tmp_path):
    (tmp_path / "form.py").write_text(FORM)
    scene = tmp_path / "s.toml"
    scene.write_text(FAST.read_text() + '\n[tissue]\nmodel = "form.py:Mine"\n')
    ran = tmp_path / "RAN"
    for args in (["run", scene, "--out", "o"], ["compare", scene, "missing.csv", "--columns", SPEC],
                 ["fit", "missing.csv", "--columns", SPEC, "--scene", scene, "--params", "tissue.E"],
                 ["run", FAST, "--set", 'tissue.model="form.py:Mine"', "--out", "o"]):
        line = error_line(cli(*args, cwd=tmp_path))
        assert "tissue.model" in line and "--allow-code" in line, line
    # with consent, the cheap checks come first: a missing recording, a foreign folder
    (tmp_path / "theirs").mkdir()
    (tmp_path / "theirs" / "notes.txt").write_text("not ours")
    for args, word in ((["compare", scene, "missing.csv", "--columns", SPEC], "not found"),
                       (["fit", "missing.csv", "--columns", SPEC, "--scene", scene, "--params", "tissue.E"],
                        "not found"),
                       (["run", scene, "--out", "theirs"], "never written into")):
        line = error_line(cli(*args, "--allow-code", cwd=tmp_path))
        assert word in line, line
    assert not ran.exists(), "the scene's code ran"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["form.py", "s.toml", "theirs"]
    with pytest.raises(sc.SceneError, match="--allow-code"):
        sc.load(scene)
    with pytest.raises(sc.SceneError, match="--allow-code"):
        sc.from_dict({"tissue": {"model": f"{tmp_path / 'form.py'}:Mine"}})
    assert not ran.exists()
    s = sc.load(scene, allow_code=True)  # consent: imported and checked
    assert ran.exists() and s.allow_code and s["tissue"]["model"].endswith("form.py:Mine")


def test_a_registered_form_needs_no_consent():
    from needle_dolfinx.physics import registry
    from needle_dolfinx.physics.tissue import KelvinVoigt

    @registry.register("hostile-test-form")
    class Registered(KelvinVoigt):
        pass
    try:
        assert sc.load(None, ['tissue.model="hostile-test-form"'])["tissue"]["model"] == "hostile-test-form"
    finally:
        del registry.MODELS["hostile-test-form"]


# -- 2. reading files safely ------------------------------------------------------------------
def _special(tmp_path: Path, kind: str, suffix: str = ".csv") -> Path:
    p = tmp_path / f"{kind}{suffix}"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "directory":
        p.mkdir()
    elif kind == "dev_zero":
        p.symlink_to("/dev/zero")
    elif kind == "environ":
        p.symlink_to("/proc/self/environ")
    elif kind == "binary":
        p.write_bytes(b"t,d,f\n\x00\x01\x02" + SECRET.encode())
    elif kind == "huge":
        with open(p, "wb") as f:
            f.truncate(MAX_DATA_BYTES + 1)  # sparse: no disk used
    return p


KINDS = {"fifo": "FIFO", "directory": "directory", "dev_zero": "character device", "environ": "says 0 bytes",
         "binary": "binary", "huge": "more than"}


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_special_files_as_recording_or_table_are_one_line(tmp_path, kind):
    path = _special(tmp_path, kind)
    env = {**os.environ, "NEEDLE_TEST_SECRET": SECRET}
    commands = [["compare", FAST, path, "--columns", SPEC],  # a recording and a motion table: one reader
                ["run", FAST, "--set", f'motion.table="{path}"', "--out", "o"]]
    for args in commands if kind in ("fifo", "environ") else commands[sorted(KINDS).index(kind) % 2:][:1]:
        proc = cli(*args, cwd=tmp_path, env=env, timeout=30)  # a FIFO must not block
        line = error_line(proc)
        assert KINDS[kind] in line and SECRET not in proc.stderr and len(line) < 400, line
    assert not (tmp_path / "o").exists()


def test_special_files_as_scene_file(tmp_path):
    for kind in ("fifo", "dev_zero", "environ", "directory", "binary"):
        scene = _special(tmp_path, kind, ".toml")
        with pytest.raises(sc.SceneError) as e:
            sc.load(scene)
        assert KINDS[kind] in str(e.value) and "\n" not in str(e.value), str(e.value)
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * MAX_SCENE_BYTES + "\n")
    with pytest.raises(sc.SceneError, match="more than"):
        sc.load(big)


def test_a_header_that_is_not_a_csv_is_echoed_short_and_sanitized(tmp_path):
    p = tmp_path / "junk.csv"
    p.write_text("\x1b[31m" + SECRET * 40 + "\r\x07,b\n1,2\n")
    with pytest.raises(RecordingError) as e:
        read_recording(p, SPEC)
    msg = str(e.value)
    assert len(msg) < 400 and "\x1b" not in msg and "\x07" not in msg and SECRET * 2 not in msg, msg


# -- 3. in-range input that crashes or lies -----------------------------------------------------
@pytest.mark.parametrize("base, depths, smallest", [
    # 3D: the layer thinner than max(0.05 h, 2e-4 (W + D + H)) = max(3e-4, 4.8e-5) m
    ("layered3d.toml", [0.002, 0.07999], 0.05 * 0.006),   # within 10 µm of the bottom: an abort
    ("layered3d.toml", [1e-9, 0.012], 0.05 * 0.006),      # OpenCASCADE error
    ("layered3d.toml", [0.002, 0.0020001], 0.05 * 0.006),  # "No elements in volume 2"
    ("layered.toml", [1e-9, 0.012], 0.05 * 0.004),        # 2D: slivers of aspect ratio 4e6
])
def test_a_layer_thinner_than_the_mesh_allows_is_refused_up_front(base, depths, smallest):
    with pytest.raises(sc.SceneError) as e:
        sc.load(base, [f"layers.depths={depths}"])
    msg = str(e.value)
    assert msg.startswith("layers.depths") and f"smallest allowed {smallest:.4g} m" in msg, msg
    sc.load(base, [f"layers.depths=[{1.01 * smallest!r}, 0.012]"])  # just above it: accepted


def test_nan_in_a_motion_is_refused_at_construction():
    from needle_dolfinx.geometry.needle import Needle, TableMotion
    for t, d, off in (([0, 1, 2], [0, math.nan, 0], 0.0), ([0, math.inf], [0, 1], 0.0), ([0, 1], [0, 1], math.nan)):
        with pytest.raises(ValueError, match="finite"):
            TableMotion(t, d, offset=off)

    class NaNMotion:
        max_depth = 0.01

        def depth(self, t):
            return math.nan

        def speed(self, t):
            return 0.0
    with pytest.raises(ValueError, match="not finite"):
        Needle([0.04, 0.08], motion=NaNMotion())


def test_a_motion_that_turns_nan_mid_run_ends_diverged():
    from needle_dolfinx.simulation import DivergenceError, Simulation

    class LateNaN:
        max_depth = 0.01

        def depth(self, t):
            return -0.002 + 0.013 * t if t < 0.3 else math.nan

        def speed(self, t):
            return 0.013
    sim = Simulation.from_scene(sc.load("fast.toml", ["time.t_end=0.4", "output.interval=0"]), motion=LateNaN())
    with pytest.raises(DivergenceError, match="not a finite number"):
        sim.run()
    assert 0.29 < sim.dyn.t < 0.31


NUMBERS = {
    "E 10**400": ("tissue.E=1" + "0" * 400, "tissue.E"),
    "E of 5000 digits": ("tissue.E=" + "9" * 5000, "--set 'tissue.E'"),
    "3000-deep array": ("layers.E=" + "[" * 3000 + "1" + "]" * 3000, "--set 'layers.E'"),
    "depth 10**400": ("layers.depths=[1" + "0" * 400 + "]", "layers.depths"),
    "probe 10**400": ("lcm.probe=[1" + "0" * 400 + ", 0.05]", "lcm.probe"),
}


@pytest.mark.parametrize("case", sorted(NUMBERS))
def test_numbers_beyond_float_and_int_are_one_line(case, tmp_path):
    item, key = NUMBERS[case]
    with pytest.raises(sc.SceneError) as e:
        sc.load(None, [item])
    assert str(e.value).startswith(key) and "\n" not in str(e.value) and len(str(e.value)) < 400, str(e.value)
    f = tmp_path / "s.toml"  # the same in a scene file
    sec, kv = item.split(".", 1)
    f.write_text(f"[{sec}]\n{kv}\n")
    with pytest.raises(sc.SceneError) as e:
        sc.load(f)
    assert "\n" not in str(e.value) and len(str(e.value)) < 400, str(e.value)


@pytest.mark.slow
def test_numbers_through_the_command_line(tmp_path):
    line = error_line(cli("run", FAST, "--set", "tissue.E=1" + "0" * 400, cwd=tmp_path))
    assert line.startswith("needle-dolfinx: error: tissue.E"), line
    rec = recording(tmp_path / "r.csv")
    big = tmp_path / "big.csv"
    big.write_text("t,d,f\n0,0,0\n1e10,0.01,0\n")
    line = error_line(cli("compare", FAST, big, "--columns", "t=t*1e300,depth=d,force=f", cwd=tmp_path))
    assert "line 3" in line and "not a finite number" in line, line  # 1e10 x 1e300 overflows
    line = error_line(cli("fit", rec, "--columns", SPEC, "--params", "tissue.E=1:1e400", cwd=tmp_path))
    assert "--params tissue.E" in line and "finite" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.csv", "r.csv"]


@pytest.mark.slow
def test_the_memory_check_honours_ulimit_v_for_run_and_compare(tmp_path):
    limit = 1200 * 2 ** 20  # room for 1200 - 700 MiB: 5.2e4 cells at 10 kB; h = 0.4 mm needs ~9e4
    line = error_line(cli("run", "paper.toml", "--set", "mesh.h=0.0004", cwd=tmp_path, limit_as=limit))
    assert line.startswith("needle-dolfinx: error: mesh.h = 0.0004") and "ulimit -v" in line, line
    rec = recording(tmp_path / "r.csv")
    line = error_line(cli("compare", "paper.toml", rec, "--columns", SPEC, "--set", "mesh.h=0.0004",
                          cwd=tmp_path, limit_as=limit))
    assert "mesh.h = 0.0004" in line and "ulimit -v" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


@pytest.mark.slow
def test_a_large_table_is_parsed_once_at_numpy_speed(tmp_path, monkeypatch):
    from needle_dolfinx.inputs import recording as rec_mod
    from needle_dolfinx.scene import motion_table
    from needle_dolfinx.simulation import builder
    n = 200_000
    t = np.arange(n) * (8.0 / n)
    d = np.interp(t, [0, 2, 4, 6, 8], [0, 0.026, 0.026, 0, 0])
    table = tmp_path / "t.csv"
    with open(table, "w") as f:
        f.write("t,depth\n")
        np.savetxt(f, np.column_stack([t, d]), delimiter=",", fmt="%.9g")
    reads = []
    monkeypatch.setattr(motion_table, "read_recording",
                        lambda *a, **k: reads.append(a) or read_recording(*a, **k))

    def line_by_line(*a, **k):
        raise AssertionError("a plain table went through the line-by-line reader")
    monkeypatch.setattr(rec_mod, "_rows_slow", line_by_line)
    s = sc.load("fast.toml", [f'motion.table="{table}"'])
    m = builder.scene_motion(s)  # the build asks again
    assert len(reads) == 1 and m.times.size == n
    np.testing.assert_allclose(m.depths, d + s["needle"]["depth0"], rtol=0, atol=1e-12)


def test_jobs_are_capped_by_the_free_memory(monkeypatch):
    from needle_dolfinx import resources
    from needle_dolfinx.calibration.forward import capped_jobs

    class Model:
        memory_bytes = 2 ** 30
    monkeypatch.setattr(resources, "free_memory", lambda: 4.5 * 2 ** 30)
    assert capped_jobs(3, Model()) == (3, None)
    n, line = capped_jobs(1000, Model())
    assert n == 4 and line.startswith("--jobs 1000: 4 worker(s)") and "\n" not in line


def test_wrong_types_at_the_entry():
    with pytest.raises(TypeError, match="one string"):
        sc.load(None, "time.t_end=2.0")
    with pytest.raises(TypeError):
        sc.load(None, [("time.t_end", 2.0)])
    with pytest.raises(TypeError):
        sc.from_dict([("tissue", {})])
    from needle_dolfinx.calibration.parameters import parse_params
    from needle_dolfinx.inputs.recording import parse_columns
    with pytest.raises(TypeError, match="--params"):
        parse_params(["tissue.E"], sc.defaults())
    with pytest.raises(TypeError, match="--columns"):
        parse_columns(("t=t", "depth=d", "force=f"))
    s = sc.from_dict({"tissue": {"E": np.int64(30000), "nu": np.float32(0.25)},
                      "mesh": {"degree": np.int64(2)}, "friction": {"implicit": np.bool_(False)},
                      "layers": {"depths": np.array([0.01]), "E": (np.int64(1000), 2000.0)}})
    assert (s["tissue"]["E"], s["mesh"]["degree"], s["friction"]["implicit"]) == (30000.0, 2, False)
    assert type(s["tissue"]["E"]) is float and type(s["mesh"]["degree"]) is int
    assert s["layers"]["depths"] == [0.01] and s["layers"]["E"] == [1000, 2000.0]


@pytest.mark.parametrize("comment", [False, True])  # the fast reader and the line-by-line one
def test_rows_with_more_fields_than_the_header_are_refused(tmp_path, comment):
    p = tmp_path / "r.csv"
    p.write_text("t,d,f\n" + ("# decimal commas\n" if comment else "") + "0,5,0,1,0,2\n1,0,-80,37,0,5\n")
    with pytest.raises(RecordingError) as e:
        read_recording(p, SPEC)
    line = 3 if comment else 2
    assert f"line {line}: 6 fields for the header's 3 columns" in str(e.value), str(e.value)


# -- 4. the state left behind ----------------------------------------------------------------
def _claim(cache: Path, timeout: int):
    from ffcx.codegeneration import jit
    import needle_dolfinx.compat  # noqa: F401  (the owner's locks)
    return jit.get_cached_module("libffcx_forms_test", [], cache, timeout)


@pytest.mark.slow
def test_a_claim_whose_owner_died_is_released_a_live_one_waited_for(tmp_path):
    import fcntl
    c = tmp_path / "libffcx_forms_test.c"
    c.write_text("")
    (tmp_path / "libffcx_forms_test.c.owner").write_text("")  # its owner's lock, free: it died
    assert _claim(tmp_path, 1) == (None, None)  # claimed afresh, not a 10 s wait
    assert (tmp_path / "libffcx_forms_test.c.failed").exists() and c.exists()
    from needle_dolfinx import compat
    os.close(compat._JIT_CLAIMS.pop("libffcx_forms_test"))
    # a live owner (another open file, its lock held) compiling past FFCx's timeout, whose
    # compilation then fails (FFCx renames its .c): waited for, then claimed afresh
    import threading
    fd = os.open(tmp_path / "libffcx_forms_test.c.owner", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)

    def fail_later():
        time.sleep(1.6)
        os.replace(c, tmp_path / "libffcx_forms_test.c.failed")
        os.close(fd)

    owner = threading.Thread(target=fail_later)
    t0 = time.monotonic()
    owner.start()
    try:
        assert _claim(tmp_path, 1) == (None, None)  # not FFCx's TimeoutError after 1 s
        assert time.monotonic() - t0 >= 1.5 and c.exists()
        os.close(compat._JIT_CLAIMS.pop("libffcx_forms_test"))
    finally:
        owner.join(timeout=30)


FORM_COMPILE = """import sys
from mpi4py import MPI
import ufl
import needle_dolfinx.compat  # noqa: F401
from dolfinx import fem, mesh
V = fem.FunctionSpace(mesh.create_unit_square(MPI.COMM_SELF, 2, 2), ("Lagrange", 1))
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
fem.form(ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx + 3.25 * u * v * ufl.dx)
print("compiled")
"""


def test_a_stop_never_releases_a_claim_that_a_live_process_compiles(tmp_path):
    import fcntl
    from needle_dolfinx import compat
    c = tmp_path / "libffcx_forms_live.c"
    c.write_text("")
    fd = os.open(tmp_path / "libffcx_forms_live.c.owner", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # another compiler's lock (another open file)
    try:
        assert compat.release_unfinished_jit(0.0, tmp_path) == [] and c.exists()
    finally:
        os.close(fd)
    assert compat.release_unfinished_jit(0.0, tmp_path) == [c]  # its owner gone: released


@pytest.mark.slow
def test_a_built_module_whose_claim_was_renamed_is_loaded(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    (tmp_path / "form.py").write_text(FORM_COMPILE)
    run = lambda: subprocess.run([sys.executable, "form.py"], cwd=tmp_path, env=env,  # noqa: E731
                                 capture_output=True, text=True, timeout=240)
    first = run()
    assert first.returncode == 0, first.stderr[-2000:]
    built = list((tmp_path / "cache" / "fenics").glob("libffcx_forms_*.c.cached"))
    assert len(built) == 1
    claim = built[0].with_suffix("")  # <module>.c
    os.replace(claim, claim.with_suffix(".c.failed"))  # as a cleanup racing its compiler left it
    again = run()
    assert again.returncode == 0 and "compiled" in again.stdout, again.stderr[-2000:]


@pytest.mark.slow
def test_kill_9_inside_the_first_compilation_does_not_block_the_next(tmp_path):
    from conftest import reaped
    (tmp_path / "form.py").write_text(FORM_COMPILE)
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    cache = tmp_path / "cache" / "fenics"
    with reaped(subprocess.Popen([sys.executable, "form.py"], cwd=tmp_path, env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)) as p:
        t0 = time.monotonic()
        while not [c for c in cache.glob("libffcx_forms_*.c") if not c.with_suffix(".c.cached").exists()]:
            assert p.poll() is None and time.monotonic() - t0 < 120, "no compilation seen"
            time.sleep(0.005)
        p.kill()
        p.wait(timeout=30)
    r = subprocess.run([sys.executable, "form.py"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=240)
    assert r.returncode == 0 and "compiled" in r.stdout and "timed out" not in r.stderr, r.stderr[-2000:]


@pytest.mark.parametrize("var, value, word", [("HOME", "/proc/none", "XDG_CACHE_HOME"),
                                              ("XDG_CACHE_HOME", "/proc/none", "XDG_CACHE_HOME"),
                                              ("TMPDIR", "/proc/none", "TMPDIR")])
@pytest.mark.slow
def test_an_unwritable_jit_cache_or_tmpdir_is_one_line_with_the_fix(tmp_path, var, value, word):
    env = {k: v for k, v in os.environ.items() if k != "XDG_CACHE_HOME"}
    env[var] = value
    rec = recording(tmp_path / "r.csv")
    commands = [["run", FAST, "--out", "o"], ["compare", FAST, rec, "--columns", SPEC],
                ["bench", "--only", "per_step", "--out", "b"]]
    for args in commands if var == "TMPDIR" else commands[:1]:  # one check for every command
        line = error_line(cli(*args, cwd=tmp_path, env=env))
        assert f"set {word} to a writable folder" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


# -- 5. messages ---------------------------------------------------------------------------------
def test_a_cutting_force_divergence_names_the_cutting_force():
    from needle_dolfinx.simulation import DivergenceError, Simulation
    sim = Simulation.from_scene(sc.load("fast.toml", ["cutting.force=1e5", "time.t_end=0.4",
                                                      "output.interval=0"]))
    with pytest.raises(DivergenceError) as e:
        sim.run()
    assert "cutting.force" in str(e.value) and "friction.K" not in str(e.value), str(e.value)


def test_fit_and_compare_name_the_users_input_not_internal_keys():
    from needle_dolfinx.calibration.simulator import SceneModel
    t = np.linspace(0.0, 10.0, 101)
    scene = sc.load("fast.toml")
    with pytest.raises(sc.SceneError) as e:
        SceneModel(scene, t, 0.0099 * t)  # 99 mm deep into an 80 mm block
    msg = str(e.value)
    assert msg.startswith("the recording's deepest displacement (0.099 m") and "motion." not in msg, msg
    # the tip 6 mm above the bottom: more than the scene's mesh.h of 4 mm, less than --quick's 8 mm
    SceneModel(scene, t, 0.0076 * t)
    with pytest.raises(sc.SceneError) as e:
        SceneModel(scene, t, 0.0076 * t, coarse=True)
    msg = str(e.value)
    assert msg.startswith("--quick's coarse model (mesh.h 2 times the scene's 0.004)"), msg
    with pytest.raises(sc.SceneError) as e:  # a time scale far too small: no time step follows it
        SceneModel(scene, t * 1e-300, 0.001 * t)
    assert "check the scales of the columns" in str(e.value) and "use time.dt" not in str(e.value)


def test_a_tiny_table_time_scale_gives_no_time_step_advice(tmp_path):
    table = tmp_path / "t.csv"
    table.write_text("t,depth\n0,0\n1,0.02\n2,0\n")
    with pytest.raises(sc.SceneError) as e:
        sc.load("fast.toml", [f'motion.table="{table}"', 'motion.table_columns="t=t*1e-300,depth=depth"',
                              "time.t_end=8.0"])
    msg = str(e.value)
    assert "check the time column's scale in motion.table_columns" in msg and "use time.dt" not in msg, msg


def test_a_huge_value_gives_a_short_line(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(f'[scene]\nname = "{"x" * 500_000}"\n')
    line = error_line(cli("run", f, cwd=tmp_path))
    assert line.startswith("needle-dolfinx: error: scene.name") and len(line) < 500, len(line)
    line = error_line(cli("run", FAST, "--set", "scene.name=" + "y" * 100_000, cwd=tmp_path))
    assert len(line) < 500, len(line)

"""Generated hostile input to every command (run, fit, compare, plot, bench) through the CLI.

Each example is one command in a fresh sandbox folder that also holds a foreign file and
a foreign folder, run as its own process with a timeout (a FIFO that blocks, memory that
runs away, a hang: the example fails). The hostile ingredient is drawn from: file kinds
(a FIFO, /dev/zero, a directory, symbolic links, a sparse file over the size bound,
binary junk, /proc files, text that is not CSV or TOML), numbers at the limits of float
and int (NaN, infinities, subnormals, 10**400, integers beyond Python's digit limit),
deep nesting, NaN/inf in motion tables and recordings, hostile scene names and keys.
Every example must end with:

- exit 0 (a valid input, by chance) or 2, and on stderr at most one line, which for
  exit 2 is ``needle-dolfinx: error: ...`` of at most 500 characters, with no traceback
  and never the environment's content;
- nothing written outside ``--out`` (every other path of the sandbox unchanged).

The promises of the write side (files created without following a planted link, a
foreign folder never written into, ``--out`` values such as ``.`` or ``/``) are in
:func:`test_write_side_promises`; the cases that fail on this branch are marked
``xfail(strict=False)`` with the promise they wait for.
"""
from __future__ import annotations

import hashlib
import os
import resource
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import FULL
from needle_dolfinx import scene as sc

pytestmark = pytest.mark.slow  # every test here starts the command line's processes

CLI = [sys.executable, "-m", "needle_dolfinx"]
FAST = str(sc.SCENES_DIR / "fast.toml")
EXAMPLES = int(os.environ.get("NEEDLE_PROP_EXAMPLES", 200 if FULL else 10))
#: The size bounds the README states: 1 GiB for a data file, 1 MiB for a scene file.
MAX_DATA_BYTES, MAX_SCENE_BYTES = 2 ** 30, 2 ** 20
SECRET = "needle-secret-token-7b21e"
SPEC = "t=t,depth=d,force=f"
#: A short run, when the drawn input is valid by chance (fast.toml: 2 steps, no output).
SHORT = ["--set", "time.t_end=0.008", "--set", "output.interval=0", "--set", "output.figures=false"]

# -- ingredients --------------------------------------------------------------------------------
#: File kinds that are never a usable input, and the ones that are.
BAD_KINDS = ["fifo", "dev_zero", "directory", "link_dev_zero", "link_dangling", "environ", "proc_status",
             "huge", "binary", "empty", "junk", "nan_cell", "inf_cell", "more_fields", "not_increasing"]
KINDS = BAD_KINDS + ["valid"]

NUMBER_TEXT = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "+inf", "5e-324", "-5e-324", "2.2250738585072014e-308",
                     "1.7976931348623157e+308", "-1.7976931348623157e+308", "1e400", "0", "-0.0",
                     "9223372036854775808", "-9223372036854775809", "0x7fffffffffffffff"]),
    st.integers(300, 6000).map(lambda n: "1" + "0" * n),  # beyond float, or beyond the digit limit
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(1, 4000).map(lambda d: "[" * d + "1" + "]" * d),  # nesting
)
#: Numbers that no key accepts (a fit with valid input would run for minutes).
INVALID_NUMBER_TEXT = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "+inf", "1e400", "-1e400"]),
    st.integers(400, 6000).map(lambda n: "1" + "0" * n),
    st.integers(2, 4000).map(lambda d: "[" * d + "1" + "]" * d),
)
NUMERIC_KEYS = ["tissue.E", "tissue.nu", "tissue.rho", "mesh.h", "mesh.width", "time.dt", "time.t_end",
                "motion.speed", "needle.depth0", "friction.K", "layers.depths", "layers.E", "lcm.probe",
                "mesh.degree", "puncture.force"]
NAMES = st.one_of(st.text(max_size=40), st.sampled_from(["..", ".", "/", "a/b", "-rf", "\n", "\x00", "x" * 101]),
                  st.integers(100, 90_000).map(lambda n: "n" * n))


def _write(kind: str, path: Path, text_ok: str, junk: bytes) -> Path:
    """Make ``path`` a file of ``kind`` (``text_ok``: the content of a valid one)."""
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "directory":
        path.mkdir()
    elif kind == "link_dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "link_dangling":
        path.symlink_to(path.parent / "nowhere")
    elif kind == "environ":
        path.symlink_to("/proc/self/environ")
    elif kind == "proc_status":
        path.symlink_to("/proc/self/status")
    elif kind == "huge":
        with open(path, "wb") as f:
            f.truncate(MAX_DATA_BYTES + 1)
    elif kind == "binary":
        path.write_bytes(b"t,d,f\n" + junk + b"\x00" + SECRET.encode())
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "junk":
        path.write_bytes(junk.replace(b"\x00", b"") + SECRET.encode())
    else:
        lines = text_ok.splitlines(keepends=True)
        if kind == "nan_cell":
            lines[2] = lines[2].replace("0.001", "nan", 1)
        elif kind == "inf_cell":
            lines[3] = lines[3].replace("0.002", "-inf", 1)
        elif kind == "more_fields":
            lines[2] = lines[2].rstrip("\n") + ",7\n"
        elif kind == "not_increasing":
            lines[3] = lines[1]
        path.write_text("".join(lines))
    return path


def _recording_text(n: int = 12) -> str:
    rows = "".join(f"{0.01 * i:.3f},{0.001 * i:.3f},{0.01 * i:.3f}\n" for i in range(n))
    return "t,d,f\n" + rows


def _table_text() -> str:
    return "t,d\n0.000,0.000\n0.004,0.001\n0.008,0.002\n0.012,0.003\n"


def _timeseries_text() -> str:
    cols = ["t", "tip_depth", "contact_length", "n_regions", "friction_total", "friction_nc",
            "rel_velocity_probe", "bottom_force_x", "bottom_force_y"]
    rows = "".join(",".join(f"{0.001 * i * (k + 1):.4f}" for k in range(len(cols))) + "\n" for i in range(5))
    return ",".join(cols) + "\n" + rows


#: --out values: a new folder, or one that is not to be written (a file, the foreign folder,
#: a FIFO, /proc, a device): nothing may change then.
OUTS = ["out"] * 4 + ["victim.txt", "theirs", "fifo_out", "/proc/x", "/dev/null"]


@st.composite
def cases(draw):
    """(argv, the files to make: name -> (kind, valid text), the --out that may change (None:
    none), junk bytes)."""
    command = draw(st.sampled_from(["run", "fit", "compare", "plot", "bench"]))
    junk = draw(st.binary(min_size=0, max_size=120))
    made: dict[str, tuple[str, str]] = {}
    out = draw(st.sampled_from(OUTS))
    if out == "fifo_out":
        made[out] = ("fifo", "")
    mine = out if out == "out" else None
    if command == "run":
        what = draw(st.sampled_from(["scene", "table", "set", "name"]))
        if what == "scene":
            made["s.toml"] = (draw(st.sampled_from(BAD_KINDS[:9] + ["junk", "binary"])), "")
            argv = ["run", "s.toml"]
        elif what == "table":
            made["m.csv"] = (draw(st.sampled_from(KINDS)), _table_text())
            argv = ["run", FAST, "--set", 'motion.table_columns="t=t,depth=d"', "--set",
                    'motion.table="{sandbox}/m.csv"']
        elif what == "set":
            argv = ["run", FAST, "--set", f"{draw(st.sampled_from(NUMERIC_KEYS))}={draw(NUMBER_TEXT)}"]
        else:
            argv = ["run", FAST, "--set", f'scene.name={draw(NAMES)!r}'.replace("'", '"')]
        return argv[:2] + SHORT + argv[2:] + ["--out", out, "--quiet"], made, mine, junk
    if command in ("fit", "compare"):
        what = draw(st.sampled_from(["recording", "columns", "set"] + (["params", "jobs"] if command == "fit"
                                                                      else [])))
        kind = draw(st.sampled_from(BAD_KINDS)) if what == "recording" else "valid"
        made["r.csv"] = (kind, _recording_text())
        columns = SPEC
        extra: list[str] = []
        if what == "columns":
            numbers = INVALID_NUMBER_TEXT if command == "fit" else NUMBER_TEXT
            columns = draw(st.one_of(st.text(max_size=60),
                                     numbers.map(lambda x: f"t=t*{x},depth=d,force=f"),
                                     st.sampled_from(["t=t,depth=d", "t=t,depth=d,force=f,t=d", ",,,",
                                                      "t=t*0,depth=d,force=f", "t=t,depth=nope,force=f"])))
        elif what == "set":
            value = draw(INVALID_NUMBER_TEXT if command == "fit" else NUMBER_TEXT)
            extra = ["--set", f"{draw(st.sampled_from(NUMERIC_KEYS))}={value}"]
        elif what == "params":
            extra = ["--params", draw(st.one_of(
                st.text(max_size=40), INVALID_NUMBER_TEXT.map(lambda x: f"tissue.E={x}:"),
                INVALID_NUMBER_TEXT.map(lambda x: f"tissue.E=1:{x}"),
                st.sampled_from(["tissue.model", "mesh.degree", "scene.name", "tissue.E[0]", "layers.E[9]"])))]
        elif what == "jobs":
            extra = ["--jobs", draw(st.sampled_from(["0", "-3", "1e3", "", "x", "nan"]))]
        if command == "fit":
            argv = ["fit", "r.csv", "--columns", columns, "--scene", FAST, "--quiet"]
            if "--params" not in extra:
                argv += ["--params", "tissue.E"]
        else:
            argv = ["compare", FAST, "r.csv", "--columns", columns]
        return argv + extra + ["--out", out], made, mine, junk
    if command == "plot":
        made["res/timeseries.csv"] = (draw(st.sampled_from(KINDS)), _timeseries_text())
        if draw(st.booleans()):
            made["res/scene.toml"] = (draw(st.sampled_from(BAD_KINDS[:9] + ["junk"])), "")
        if draw(st.booleans()):
            made["res/snapshots.npz"] = (draw(st.sampled_from(BAD_KINDS[:9] + ["junk", "binary"])), "")
        return ["plot", "res", "--out", "figs", "--quiet"], made, "figs", junk
    # bench: never a valid run (minutes): a part that does not exist, or an --out that is no folder
    if draw(st.booleans()):
        return ["bench", "--only", draw(st.text(max_size=30).filter(lambda s: s.strip() not in (
            "per_step", "paper_scene", "solvers", "work_precision", "stability", "scaling", "parity", "3d",
            "work_precision_3d", "needle_force") and "," not in s)), "--out", "out", "--quiet"], made, "out", junk
    made["out"] = (draw(st.sampled_from(["fifo", "dev_zero", "junk", "empty", "link_dev_zero"])), "")
    return ["bench", "--only", "per_step", "--out", "out", "--quiet"], made, "out", junk


# -- the sandbox --------------------------------------------------------------------------------
#: The address space of each command, bytes: a run needs under 1 GiB; a reader that
#: consumed /dev/zero would take the shared machine's memory within seconds.
ADDRESS_SPACE = 4 * 2 ** 30


def _bounded() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def _state(root: Path) -> dict:
    """Every path under root: its kind, size, and a digest of a small regular file."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st_ = p.lstat()
            regular = stat.S_ISREG(st_.st_mode)
            digest = (hashlib.sha1(p.read_bytes()).hexdigest() if regular and st_.st_size <= 1 << 20
                      else None)
            out[str(p.relative_to(root))] = (stat.S_IFMT(st_.st_mode), st_.st_size if regular else None,
                                             digest, os.readlink(p) if p.is_symlink() else None)
    return out


def _sandbox() -> Path:
    root = Path(tempfile.mkdtemp(prefix="needle-hostile-"))
    (root / "victim.txt").write_text("a user's file\n")
    (root / "theirs").mkdir()
    (root / "theirs" / "notes.txt").write_text("a user's folder\n")
    return root


def run_case(argv: list[str], made: dict, out: str | None, junk: bytes = b"\x01\xff,;\t\n",
             timeout: float = 120) -> None:
    root = _sandbox()
    try:
        for name, (kind, text) in made.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            _write(kind, root / name, text, junk)
        argv = [a.replace("{sandbox}", str(root)) for a in argv]
        before = _state(root)
        env = {**os.environ, "NEEDLE_TEST_SECRET": SECRET}
        proc = subprocess.run(CLI + argv, cwd=root, capture_output=True, text=True, timeout=timeout, env=env,
                              preexec_fn=_bounded)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode in (0, 2), (argv[:8], proc.returncode, proc.stderr[-3000:])
        assert "Traceback" not in proc.stderr and SECRET not in proc.stderr, proc.stderr[-3000:]
        assert len(lines) <= 1, (argv[:8], proc.stderr[-3000:])
        if proc.returncode == 2:
            assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: "), proc.stderr[-3000:]
            assert len(lines[0]) <= 500, len(lines[0])
        after = _state(root)
        changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
        outside = sorted(p for p in changed if out is None or not (p == out or p.startswith(out + os.sep)))
        assert not outside, (argv[:8], outside)
    finally:
        shutil.rmtree(root, ignore_errors=True)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not FULL,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
@given(case=cases())
def test_hostile_input_to_every_command(case):
    run_case(*case)


@pytest.mark.parametrize("command", ["run", "fit", "compare", "plot", "bench"])
def test_every_command_refuses_a_fifo_without_blocking(command):
    """The one case drawn for every command, whatever the draw: a FIFO where a file is read."""
    made = {"run": {"s.toml": ("fifo", "")}, "fit": {"r.csv": ("fifo", "")}, "compare": {"r.csv": ("fifo", "")},
            "plot": {"res/timeseries.csv": ("valid", _timeseries_text()), "res/scene.toml": ("fifo", "")},
            "bench": {"out": ("fifo", "")}}[command]
    argv = {"run": ["run", "s.toml", "--out", "out"],
            "fit": ["fit", "r.csv", "--columns", SPEC, "--scene", FAST, "--params", "tissue.E", "--out", "out"],
            "compare": ["compare", FAST, "r.csv", "--columns", SPEC, "--out", "out"],
            "plot": ["plot", "res", "--out", "figs"], "bench": ["bench", "--only", "per_step", "--out", "out"]}[command]
    run_case(argv, made, "figs" if command == "plot" else "out", timeout=60)


# -- the write side (the results-folder guard and safe writes of the other branch) ---------------
HOUSE = "the write side: files created without following links, one results-folder guard"


def _planted(root: Path, folder: str, name: str, target: str) -> None:
    (root / folder).mkdir(exist_ok=True)
    (root / folder / name).symlink_to(root / target)


#: case -> (argv, files to make, links to plant (folder, name, target in the sandbox)).
WRITE_CASES = {
    "plot over a planted fig10.png link": (
        ["plot", "res"], {"res/timeseries.csv": ("valid", _timeseries_text())}, [("res", "fig10.png", "victim.txt")]),
    "run --out .": (["run", FAST, *SHORT, "--out", "."], {}, []),
    "run --out /": (["run", FAST, *SHORT, "--out", "/"], {}, []),
    "bench --out /proc/x": (["bench", "--only", "per_step", "--out", "/proc/x"], {}, []),
    "compare --out of 300 characters": (["compare", FAST, "r.csv", "--columns", SPEC, "--out", "o" * 300],
                                        {"r.csv": ("valid", _recording_text())}, []),
}
if FULL:  # each a run of its own
    WRITE_CASES.update({
        "compare --overwrite into a foreign folder with a planted compare.png link": (
            ["compare", FAST, "r.csv", "--columns", SPEC, "--out", "theirs", "--overwrite"],
            {"r.csv": ("valid", _recording_text())}, [("theirs", "compare.png", "victim.txt")]),
        "run with a planted run.lock link": (["run", FAST, *SHORT, "--out", "out"], {},
                                             [("out", "run.lock", "nologin")]),
        "compare --overwrite over a planted compare.png link": (
            ["compare", FAST, "r.csv", "--columns", SPEC, "--out", "out", "--overwrite"],
            {"r.csv": ("valid", _recording_text())}, [("out", "compare.png", "victim.txt")]),
        "compare --overwrite into a foreign folder": (
            ["compare", FAST, "r.csv", "--columns", SPEC, "--out", "theirs", "--overwrite"],
            {"r.csv": ("valid", _recording_text())}, []),
        "run --out ''": (["run", FAST, *SHORT, "--out", ""], {}, []),
        "run --out of 300 characters": (["run", FAST, *SHORT, "--out", "o" * 300], {}, []),
    })
#: Cases that still fail for a write-side reason (none: the guard and the safe writes hold).
WAITING: set[str] = set()


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.xfail(strict=False, reason=HOUSE))
                                  if c in WAITING else c for c in WRITE_CASES])
def test_write_side_promises(case):
    argv, made, links = WRITE_CASES[case]
    root = _sandbox()
    try:
        for name, (kind, text) in made.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            _write(kind, root / name, text, b"")
        for link in links:
            _planted(root, *link)
        victim = (root / "victim.txt").read_bytes()
        theirs = _state(root / "theirs")
        proc = subprocess.run(CLI + argv, cwd=root, capture_output=True, text=True, timeout=180,
                              preexec_fn=_bounded)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "warning" not in ln]
        assert proc.returncode in (0, 2) and "Traceback" not in proc.stderr, proc.stderr[-3000:]
        assert proc.returncode == 0 or len(lines) == 1, proc.stderr[-3000:]
        assert (root / "victim.txt").read_bytes() == victim, "a planted link was followed"
        assert not (root / "nologin").exists(), "a planted link's target was created"
        if "theirs" not in {ln[0] for ln in links}:
            assert _state(root / "theirs") == theirs, "a foreign folder was written into"
        else:
            assert proc.returncode == 2, "a foreign folder was written into"
        assert not (root / "results").exists(), "--out '' wrote the default folder"
    finally:
        shutil.rmtree(root, ignore_errors=True)

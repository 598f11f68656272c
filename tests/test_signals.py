"""Every abnormal stop leaves a truthful run.json and readable fields (serial).

The reduced form (make test) sends SIGHUP mid-run and SIGTERM while meshing (test_cli.py
sends SIGINT and SIGTERM mid-run); NEEDLE_FULL=1 sends each of the three both ways.

A stop at a given point of the set-up (a gate in the import system holds the process at
the first import of a module until the signal is there: the handler's own module
half-imported, before and inside numba's import, inside the first compilations) and a
stop raised inside a finalizer (where Python cannot propagate it) each end with one line
and exit code 130, whatever the timing.

Subprocesses of the command line with timeouts; the tests wait on what run.json says
(the step count it is rewritten with during the run), never on fixed sleeps. "Readable"
is checked with the HDF5 tools (h5dump reads every dataset, h5ls lists them) against
every dataset that fields.xdmf names.
"""
from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FULL, reaped

REPO = Path(__file__).resolve().parents[1]
FAST = REPO / "needle_dolfinx" / "scenes" / "fast.toml"
CLI = [sys.executable, "-m", "needle_dolfinx"]
LONG = ["--set", "time.t_end=400", "--set", "output.figures=false"]


def start(args, cwd, **kw) -> subprocess.Popen:
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("stderr", subprocess.PIPE)
    return subprocess.Popen(CLI + [str(a) for a in args], cwd=cwd, text=True, **kw)


def run_json(out: Path) -> dict:
    try:
        return json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return {}


def wait_for(cond, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Poll ``cond()`` until it holds; fail if the process ends or the time runs out."""
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, f"ended early: {proc.communicate()}"
        assert time.monotonic() - t0 < timeout, "condition not reached"
        time.sleep(0.02)


def fields_readable(out: Path) -> int:
    """Check fields.h5 against fields.xdmf; returns the number of datasets named."""
    refs = re.findall(r"fields\.h5:(/[^<\s]+)", (out / "fields.xdmf").read_text())
    assert refs, "fields.xdmf names no dataset"
    dump = subprocess.run(["h5dump", "-o", os.devnull, str(out / "fields.h5")], capture_output=True,
                          timeout=60)
    assert dump.returncode == 0, dump.stderr[-500:]
    listing = subprocess.run(["h5ls", "-r", str(out / "fields.h5")], capture_output=True, text=True,
                             timeout=60).stdout
    have = {line.split()[0] for line in listing.splitlines() if "Dataset" in line}
    missing = [r for r in refs if r not in have]
    assert not missing, f"fields.xdmf names datasets missing from fields.h5: {missing[:3]}"
    return len(refs)


def csv_rows(out: Path) -> list[str]:
    lines = (out / "timeseries.csv").read_text().splitlines()
    n = len(lines[0].split(","))
    assert all(len(line.split(",")) == n for line in lines[1:-1])
    return lines[1:]


pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("h5dump") is None, reason="hdf5-tools (make setup) missing")]


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"] if FULL else ["SIGHUP"])
def test_stop_signal_mid_run(tmp_path, sig):
    out = tmp_path / "out"
    p = start(["run", FAST, "--out", out, "--quiet", *LONG], tmp_path)
    with reaped(p):
        wait_for(lambda: run_json(out).get("steps", 0) >= 1, p)
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "MPI_Abort" not in err and len(err.splitlines()) <= 1, err
    info = run_json(out)  # (PETSc's own handler would have made SIGHUP an MPI_Abort, exit 59)
    assert info["status"] == "interrupted" and sig in info["error"], info
    assert info["steps"] >= 1 and info["t_reached"] > 0
    assert len(csv_rows(out)) >= info["steps"]  # t = 0 and one row per step, the last may be missing
    fields_readable(out)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"] if FULL else ["SIGTERM"])
def test_stop_signal_while_meshing(tmp_path, sig):
    """A mesh that takes gmsh tens of seconds: the stop is recorded within about a second
    (the watcher thread: the main thread is inside gmsh)."""
    out = tmp_path / "out"
    p = start(["run", FAST, "--out", out, "--quiet", "--set", "mesh.h=1.2e-4"], tmp_path)
    with reaped(p):
        wait_for(lambda: run_json(out).get("status") == "running", p)
        time.sleep(0.5)  # into gmsh (the folder is made just before the mesh)
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=30)
        wall = time.monotonic() - t0
    assert p.returncode == 130, err
    assert wall < 5.0, f"took {wall:.1f} s to stop"
    info = run_json(out)
    assert info["status"] == "interrupted" and sig in info["error"] and info["steps"] == 0
    assert "Traceback" not in err


def test_kill_9_leaves_progress_and_readable_fields(tmp_path):
    """SIGKILL cannot be caught: the run's watchdog marks run.json failed, which still says
    how far the run got (rewritten every few seconds); the fields are readable up to the
    last output."""
    out = tmp_path / "out"
    p = start(["run", FAST, "--out", out, "--quiet", *LONG, "--set", "output.interval=0.004"], tmp_path)
    with reaped(p):
        wait_for(lambda: run_json(out).get("steps", 0) > 1, p)  # the second rewrite
        p.kill()
        p.communicate(timeout=30)
    deadline = time.monotonic() + 20
    while run_json(out)["status"] == "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    info = run_json(out)
    assert info["status"] == "failed" and "watchdog" in info["error"], info  # recorded from outside
    assert info["steps"] > 1 and info["t_reached"] == pytest.approx(info["steps"] * 0.004)  # the progress
    assert len(csv_rows(out)) >= info["steps"]
    assert fields_readable(out) > 2
    # a kill inside a replacement (fields.xdmf every step here, run.json every 2 s) leaves
    # its temporary file beside the complete one; the next run into the folder removes it
    leftover = [p.name for p in out.glob(".*.tmp*")]
    assert all(n.startswith((".fields.xdmf.", ".run.json.", ".snapshots.npz.")) for n in leftover), leftover
    (out / ".run.json.x1y2.tmp.json").write_text("{")  # as a kill inside run.json's replacement leaves
    (out / ".fields.xdmf.x1y2.tmp.xdmf").write_text("<")
    r = subprocess.run(CLI + ["run", str(FAST), "--out", str(out), "--overwrite", "--quiet",
                              "--set", "time.t_end=0.02", "--set", "output.figures=false"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not list(out.glob(".*.tmp*")), list(out.glob(".*.tmp*"))


def test_closed_stderr_does_not_stop_the_run(tmp_path):
    """Messages to a closed pipe (SIGPIPE/EPIPE) are dropped; the run completes."""
    out = tmp_path / "out"
    r, w = os.pipe()
    p = subprocess.Popen(CLI + ["run", str(FAST), "--out", str(out), "--set", "time.t_end=0.4",
                                "--set", "output.figures=false"], cwd=tmp_path, stderr=w,
                         stdout=subprocess.DEVNULL)
    os.close(w)
    os.close(r)  # stderr is now a pipe without a reader
    with reaped(p):
        p.wait(timeout=120)
    assert p.returncode == 0
    assert run_json(out)["status"] == "completed"


def test_sigint_handler_survives_gmsh_and_petsc_leaves_signals(tmp_path):
    """gmsh's import sets SIGINT to the default action and PETSc installs a handler that
    aborts on SIGHUP/SIGPIPE; neither may hold after the package is imported."""
    code = (
        "import signal\n"
        "from needle_dolfinx import cli\n"
        "cli.leave_signals_to_us()\n"
        "h = lambda *a: None\n"
        "signal.signal(signal.SIGINT, h)\n"
        "from needle_dolfinx.geometry import tissue_mesh\n"
        "from petsc4py import PETSc\n"
        "print(signal.getsignal(signal.SIGINT) is h, PETSc.Options().hasName('no_signal_handler'))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert res.stdout.split() == ["True", "True"], res.stderr



def test_an_abort_after_mpi_starts_ends_the_process_without_open_mpis_handler(tmp_path):
    """SIGABRT in a process whose MPI is initialized ends it by the signal's default action:
    Open MPI's own handler (its backtrace, which can hang inside malloc) is not installed
    for it, unless the user asked for it."""
    code = ("import os, signal\n"
            "from needle_dolfinx import cli\n"
            "cli.leave_signals_to_us()\n"
            "from mpi4py import MPI\n"
            "MPI.COMM_WORLD.Barrier()\n"
            "os.kill(os.getpid(), signal.SIGABRT)\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "OPAL_"))}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path, env=env)
    assert res.returncode == -signal.SIGABRT, (res.returncode, res.stderr)
    assert "Process received signal" not in res.stderr, res.stderr
    mine = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path, env={**env, "OMPI_MCA_opal_signal": "6,7,8,11"})
    assert "Process received signal" in mine.stderr, mine.stderr

#: Runs the CLI; the first import of $GATE writes $MARK and waits there for the signal.
GATE = """
import importlib.abc, os, runpy, sys, time
class Gate(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == os.environ["GATE"] and not os.path.exists(os.environ["MARK"]):
            open(os.environ["MARK"], "w").close()
            time.sleep(60)
        return None
sys.meta_path.insert(0, Gate())
sys.argv = ["needle-dolfinx"] + sys.argv[1:]
runpy.run_module("needle_dolfinx", run_name="__main__", alter_sys=True)
"""

#: where the stop lands: output's own import (numpy), just before the compiled kernels,
#: inside numba's import, inside the first compilations (numba's cffi typing)
GATES = ["numpy", "needle_dolfinx.numerics.kernels", "numba.core.config", "pycparser"]


@pytest.mark.parametrize("module", GATES)
def test_stop_signal_at_an_import(tmp_path, module):
    if module != "numpy" and importlib.util.find_spec("numba") is None:
        pytest.skip("numba not installed")
    (tmp_path / "gate.py").write_text(GATE)
    mark, out = tmp_path / "mark", tmp_path / "out"
    env = dict(os.environ, GATE=module, MARK=str(mark))
    p = subprocess.Popen([sys.executable, str(tmp_path / "gate.py"), "run", str(FAST), "--out", str(out),
                          "--quiet", *LONG], cwd=tmp_path, text=True, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with reaped(p):
        wait_for(mark.exists, p)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: ") and "interrupted" in lines[0], err
    if module == "pycparser" or (out / "run.json").exists():  # the folder is made before the compilations
        info = run_json(out)
        assert info["status"] == "interrupted" and "SIGTERM" in info["error"], info


FINALIZER = """
import os, signal, time
from needle_dolfinx import signals
watch = signals.StopWatch()
class Finalized:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.5)  # the handler runs here, where its exception cannot propagate
try:
    Finalized()
    print("past", flush=True)
    for _ in range(5):
        signals.checkpoint()  # as before each step of a run
        time.sleep(0.01)
    print("not stopped")
except signals.Interrupted as e:
    print("stopped by", e.signal_name)
finally:
    watch.done.set()
"""


def test_stop_signal_inside_a_finalizer(tmp_path):
    """Not printed as "Exception ignored ... Traceback" and not lost: raised at the next
    checkpoint (the next step of a run)."""
    res = subprocess.run([sys.executable, "-c", FINALIZER], capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert res.stdout.split("\n")[:2] == ["past", "stopped by SIGTERM"], (res.stdout, res.stderr)
    assert res.returncode == 0 and res.stderr == "", res.stderr


COMPILATION = """
import os, signal, time
import numba.core.event as ev
from needle_dolfinx import signals
from needle_dolfinx.numerics import kernels
signals.STOP_GRACE = 60.0  # the main thread, not the watcher, is under test
watch = signals.StopWatch()
signals.hold_compilations()  # as every command installs it before it builds
class SignalInside(ev.Listener):
    def on_start(self, event):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.3)  # the handler runs here, inside numba's compilation
    def on_end(self, event):
        pass
ev.register("numba:compile", SignalInside())
def twice(x):
    return 2.0 * x
compiled = kernels.jit(twice)
try:
    compiled(1.5)
    print("not stopped")
except signals.Interrupted as e:
    print("stopped by", e.signal_name, "with", len(compiled.overloads), "compiled")
finally:
    watch.close()
print("then", compiled(1.5))
"""


@pytest.mark.skipif(importlib.util.find_spec("numba") is None, reason="numba missing")
def test_stop_signal_inside_a_numba_compilation(tmp_path):
    """Kept until the compilation has ended (an exception inside it can make the garbage
    collector free an LLVM object twice), then raised from the call that compiled."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), NEEDLE_JIT="1")
    (tmp_path / "compile.py").write_text(COMPILATION)  # numba caches only functions of files
    res = subprocess.run([sys.executable, str(tmp_path / "compile.py")], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path, env=env)
    assert res.stdout.split("\n")[:2] == ["stopped by SIGTERM with 1 compiled", "then 3.0"], (res.stdout,
                                                                                             res.stderr)
    assert res.returncode == 0 and res.stderr == "", res.stderr


INSIDE_STEPS = """
import json, os, random, signal, sys, threading
from needle_dolfinx import scene as sc, signals
from needle_dolfinx.simulation import Simulation
signals.STOP_GRACE = 600.0  # the main thread, not the watcher, is under test
sim = Simulation.from_scene(sc.load(sys.argv[1], ["time.t_end=2.0", "friction.law=tanh"]))
for _ in range(150):  # into the tissue: every step then runs the compiled friction solve
    sim.step()
watch = signals.StopWatch()
main = threading.main_thread().ident
real = sim.dyn.step
def signalled():  # SIGUSR1 at a random moment of the solve, the friction's kernels included
    timer = threading.Timer(random.uniform(0.0, float(sys.argv[2])),
                            lambda: signal.pthread_kill(main, signal.SIGUSR1))
    timer.start()
    real()
    timer.join()
sim.dyn.step = signalled
random.seed(int(sys.argv[3]))
seen = []
for _ in range(int(sys.argv[4])):
    before = sim.dyn.steps
    try:
        sim.step()
        seen.append("no stop")
    except signals.Interrupted as e:
        seen.append(f"{e.signal_name} after {sim.dyn.steps - before} step")
    except BaseException as e:
        seen.append(type(e).__name__)
watch.close()
print(json.dumps({"kinds": sorted(set(seen)), "stopped": seen.count("SIGUSR1 after 1 step")}))
"""


def test_a_stop_inside_a_step_waits_for_its_end(tmp_path):
    """A step is a stop section: a stop signal that arrives anywhere inside it (the Newton
    iterations, the LCM, the compiled friction solve) comes out of ``step()`` once the step
    is complete, as the stop, never half-way through the step nor wrapped by compiled code."""
    step_s = 0.0015  # about a fast.toml step in contact here; a signal late in it lands in the join
    res = subprocess.run([sys.executable, "-c", INSIDE_STEPS, str(FAST), str(step_s), "7", "120"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    seen = json.loads(res.stdout.strip().splitlines()[-1])
    assert seen["kinds"] == ["SIGUSR1 after 1 step"], seen
    assert seen["stopped"] == 120


def test_a_deferring_call_finishes_then_raises_the_stop():
    from needle_dolfinx import signals, stops
    done = []

    @stops.deferring
    def work():
        signals.deliver(signals.Interrupted("SIGTERM"))  # as the handler does, mid-call
        done.append("finished")
        return 1

    with pytest.raises(signals.Interrupted, match="SIGTERM"):
        work()
    assert done == ["finished"]
    assert stops._Held.depth == 0 and stops._Held.pending is None


def test_a_stop_wrapped_by_compiled_code_counts_as_the_stop():
    # numba's dispatcher turns a handler's exception raised inside compiled code into
    # SystemError("... returned a result with an exception set") with the stop as context
    from needle_dolfinx.signals import stop_inside

    class Stop(KeyboardInterrupt):
        signal_name = "SIGTERM"

    try:
        try:
            raise Stop()
        except Stop:
            raise SystemError("<numba dispatcher> returned a result with an exception set")  # noqa: B904 (as numba does: context, no cause)
    except SystemError as wrapped:
        found = stop_inside(wrapped)
    assert isinstance(found, Stop) and found.signal_name == "SIGTERM"
    assert stop_inside(ValueError("a plain failure")) is None
    try:
        try:
            raise ValueError("inner")
        except ValueError as inner:
            raise RuntimeError("outer") from inner
    except RuntimeError as chained:
        assert stop_inside(chained) is None

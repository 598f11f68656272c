"""Whole scenes drawn from the schema's own declared ranges (extremes included) either are
refused before any file is written, or run to ``completed`` or ``diverged``.

Every number is drawn from its :class:`needle_dolfinx.scene.Range` (log-uniform over wide
ranges, the closed ends themselves and the first values inside the open ones); a few are
derived from others so that runs happen at all (t_end a whole number of steps, the depth
of insertion a fraction of the block, dt a fraction of the time the needle takes to cross
an element) -- the values still lie in their ranges, and out-of-range ones are refused.

Each scene goes through the command line's ``main`` (in a thread, stderr captured at the
file descriptor, so C libraries' messages count too) and must end in one of:

- exit 2, exactly one line ``needle-dolfinx: error: <section.key>...``, no results folder;
- exit 0 and run.json ``completed``, or exit 1 and ``diverged``, with at most one line on
  stderr and no traceback.

The reduced form (make test) draws a few small scenes with a short t_end; NEEDLE_FULL=1
draws many more, with larger meshes and longer runs.
"""
from __future__ import annotations

import pytest
import json
import math
import os
import shutil
import sys
import tempfile
import threading
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import FULL
from needle_dolfinx import scene as sc
from needle_dolfinx.scene import schema

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow

#: Cells of the largest mesh drawn, and the most steps (reduced form, full form).
MAX_CELLS, MAX_STEPS = (4000, 400) if FULL else (500, 25)
EXAMPLES = int(os.environ.get("NEEDLE_PROP_EXAMPLES", 60 if FULL else 8))
SCHEMA = sc.SCHEMA


def num(r: sc.Range, lo: float | None = None, hi: float | None = None):
    """Values of a declared range (clipped to [lo, hi]): its closed ends, the first floats
    inside its open ends, and log-uniform (or uniform) values in between."""
    a = r.lo if lo is None else max(r.lo, lo)
    b = r.hi if hi is None else min(r.hi, hi)
    a = math.nextafter(a, math.inf) if a == r.lo and r.lo_open else a
    b = math.nextafter(b, -math.inf) if b == r.hi and r.hi_open else b
    assert math.isfinite(a) and math.isfinite(b) and a <= b, (r, lo, hi)
    if a > 0 and b / a > 100:
        inner = st.floats(math.log10(a), math.log10(b)).map(lambda x: min(max(10.0 ** x, a), b))
    else:
        inner = st.floats(a, b)
    return st.one_of(inner, inner, inner, st.sampled_from([a, b]))  # the ends a quarter of the time


def key(sec: str, k: str, **clip):
    return num(SCHEMA[sec][k].check, **clip)


def choice(sec: str, k: str):
    return st.sampled_from(SCHEMA[sec][k].check.values)


@st.composite
def scenes(draw) -> dict:
    T = {k: draw(key("tissue", k)) for k in ("E", "nu", "c", "nu_vis", "rho", "thickness", "E1", "tau")}
    T["plane"] = draw(choice("tissue", "plane"))
    T["model"] = draw(st.sampled_from(["kelvin-voigt", "zener", "neo-hookean"] if FULL
                                      else ["kelvin-voigt", "zener"]))
    W = draw(st.one_of(key("mesh", "width", lo=0.01, hi=1.0), key("mesh", "width", lo=1e-3)))
    H = draw(st.one_of(st.floats(0.3, 3.0).map(lambda r: min(r * W, 10.0)), key("mesh", "height", lo=1e-3)))
    h_small = math.sqrt(schema._CELLS_PER_H2 * W * H / MAX_CELLS)  # the cell budget of this form
    h = draw(st.one_of(key("mesh", "h", lo=h_small, hi=max(h_small, 0.25 * min(W, H))),
                       key("mesh", "h", lo=h_small, hi=max(h_small, 1.05 * min(W, H)))))
    h_path = draw(st.one_of(st.just(0.0), st.just(0.0), key("mesh", "h_path", lo=0.5 * h, hi=h)))
    x_c = W * draw(st.one_of(st.floats(0.2, 0.8), st.floats(0.05, 0.95)))
    M = {"width": W, "height": H, "h": h, "h_path": h_path, "x_contact": x_c,
         "degree": draw(choice("mesh", "degree")) if FULL else 1}
    angle = draw(key("needle", "angle_deg"))
    depth0 = -0.2 * H * draw(st.floats(0.0, 1.0))
    N = {"angle_deg": angle, "radius": draw(key("needle", "radius")), "depth0": depth0}
    speed = draw(st.one_of(key("motion", "speed", lo=1e-4), key("motion", "speed")))
    th = math.radians(angle)
    c = math.cos(th)
    room = min([H / math.sin(th)] + ([(W - x_c) / c] if c > 1e-12 else [x_c / -c] if c < -1e-12 else []))
    depth = draw(st.one_of(st.floats(0.05, 0.9), st.floats(0.05, 1.1))) * max(room - 1.5 * h, 0.0)
    t_insert = (depth - depth0) / speed
    Mo = {"speed": speed, "t_insert": t_insert, "t_hold": t_insert * draw(st.floats(0.0, 1.0)),
          "t_retract": t_insert * draw(st.floats(0.0, 1.05)), "t_rest": t_insert * draw(st.floats(0.0, 1.0))}
    h_eff = h_path or h
    dt = draw(st.floats(0.01, 1.1)) * h_eff / speed
    n = draw(st.integers(2, MAX_STEPS))
    Ti = {"dt": dt, "t_end": n * dt, "rho_inf": draw(key("time", "rho_inf"))}
    F = {"law": draw(choice("friction", "law")), "implicit": draw(st.booleans())}
    for k in ("K", "C", "b", "D", "v_s", "dv"):
        F[k] = draw(key("friction", k))
    L = {"shaft_constraint": draw(st.booleans()),
         "band_width": draw(st.one_of(st.just(0.0), st.floats(1.0, 6.0).map(lambda f: f * h)))}
    S = {"kind": draw(st.sampled_from(["auto", "petsc-lu", "mumps"] if not FULL
                                      else SCHEMA["solver"]["kind"].check.values)),
         "rest_tol": draw(num(SCHEMA["solver"]["rest_tol"].check, lo=1e-15, hi=1.0))}
    O = {"interval": draw(st.one_of(st.just(0.0), st.integers(1, 10).map(lambda k: k * dt))),
         "figures": False}
    scene = {"scene": {"name": "prop"}, "tissue": T, "mesh": M, "needle": N, "motion": Mo, "time": Ti,
             "friction": F, "lcm": L, "solver": S, "output": O}
    if draw(st.booleans()):
        scene["layers"] = {"depths": [0.4 * H], "E": [draw(key("tissue", "E")), T["E"]]}
    return scene


def run_cli(argv: list[str]) -> tuple[int, str]:
    """cli.main(argv) in a thread (so no signal handlers are installed in pytest's
    process); returns (exit code, everything written on file descriptor 2)."""
    from needle_dolfinx import cli
    result = {}

    def target():
        try:
            result["rc"] = cli.main(argv)
        except BaseException as e:  # a traceback would have reached the user
            import traceback
            result["rc"] = f"raised {type(e).__name__}"
            sys.stderr.write(traceback.format_exc())

    with tempfile.TemporaryFile(mode="w+") as err:
        sys.stderr.flush()
        saved, py_stderr = os.dup(2), sys.stderr
        os.dup2(err.fileno(), 2)
        sys.stderr = os.fdopen(os.dup(err.fileno()), "w")  # Python's writes, to the same file
        try:
            t = threading.Thread(target=target)
            t.start()
            t.join(600)
            assert not t.is_alive(), "the run did not end within 600 s"
        finally:
            sys.stderr.close()
            sys.stderr = py_stderr
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        return result["rc"], err.read()


KEYS = {f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys}


@settings(max_examples=EXAMPLES, deadline=None, derandomize=not FULL,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.filter_too_much])
@given(scene=scenes())
def test_drawn_scene_is_refused_or_ends_cleanly(scene):
    import tomli_w
    work = Path(tempfile.mkdtemp(prefix="needle-prop-"))
    try:
        (work / "s.toml").write_text(tomli_w.dumps(scene))
        out = work / "out"
        rc, err = run_cli(["run", str(work / "s.toml"), "--out", str(out), "--quiet"])
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert "Traceback" not in err, err
        if rc == 2:
            assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: "), err
            named = lines[0].removeprefix("needle-dolfinx: error: ")
            assert any(named.startswith(k) or f"{k} " in named for k in KEYS), lines[0]
            assert not out.exists(), "a refused scene wrote files"
            return
        info = json.loads((out / "run.json").read_text())
        assert (rc, info["status"]) in ((0, "completed"), (1, "diverged")), (rc, info["status"], info["error"], err)
        assert len(lines) <= 1, err
    finally:
        shutil.rmtree(work, ignore_errors=True)

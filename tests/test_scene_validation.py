"""Scene files: every bad input stops with one line naming the key and
the allowed range; the shipped scenes are valid; the written scene reads back the same.

In-process tests of :mod:`needle_dolfinx.scene` (the CLI's exit code and stderr for the
same cases are in test_cli.py).
"""
from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needle_dolfinx import scene as sc

#: (overrides, words the message must contain: the key and the allowed range or reason).
BAD = {
    "unknown key": (["tissue.stiffness=1"], ["tissue.stiffness", "unknown key", "E, nu"]),
    "unknown section": (["tisue.E=1"], ["[tisue]", "unknown section", "tissue"]),
    "wrong type str for float": (['tissue.E="soft"'], ["tissue.E", "expected float", "[1e-3, 1e15] Pa"]),
    "wrong type bool for float": (["tissue.E=true"], ["tissue.E", "expected float"]),
    "wrong type float for bool": (["lcm.shaft_constraint=1.0"], ["lcm.shaft_constraint", "expected bool"]),
    "wrong type for str": (["friction.law=3"], ["friction.law", "expected str"]),
    "bad choice": (['friction.law="coulomb"'], ["friction.law", "'sign'", "'tanh'"]),
    "E = 0": (["tissue.E=0"], ["tissue.E", "[1e-3, 1e15] Pa"]),
    "E < 0": (["tissue.E=-2e4"], ["tissue.E", "[1e-3, 1e15] Pa"]),
    "E inf": (["tissue.E=inf"], ["tissue.E", "finite"]),
    "nu = 0.5": (["tissue.nu=0.5"], ["tissue.nu", "(-1, 0.5)"]),
    "nu > 0.5": (["tissue.nu=0.7"], ["tissue.nu", "(-1, 0.5)"]),
    "nu = -1": (["tissue.nu=-1"], ["tissue.nu", "(-1, 0.5)"]),
    "nu_vis = 0.5": (["tissue.nu_vis=0.5"], ["tissue.nu_vis", "(-1, 0.5)"]),
    "dt = 0": (["time.dt=0"], ["time.dt", ">= 1e-9 s"]),
    "dt < 0": (["time.dt=-1e-3"], ["time.dt", ">= 1e-9 s"]),
    "dt >= t_end": (["time.dt=10"], ["time.dt", "time.t_end"]),
    "dt = t_end": (["time.dt=8.0"], ["time.dt", "time.t_end"]),
    "h = 0": (["mesh.h=0"], ["mesh.h", "> 0 m"]),
    "path leaves the side": (["needle.angle_deg=5", "mesh.x_contact=0.07"],
                             ["motion.t_insert", "past the block's side", "needle.angle_deg = 5.0"]),
    "path leaves the bottom": (["motion.t_insert=7", "motion.t_retract=7"],
                               ["motion.t_insert", "past the block's side", "0.089"]),
    "angle 0": (["needle.angle_deg=0"], ["needle.angle_deg", "[5, 175]"]),
    "never reaches the tissue": (["needle.depth0=-0.05"], ["motion.t_insert", "never reaches the tissue"]),
    "contact point off the block": (["mesh.x_contact=0.09"], ["mesh.x_contact", "(0, width"]),
    "h larger than the tissue": (["mesh.h=0.1"], ["mesh.h", "block size"]),
    "h equal to the tissue": (["mesh.width=0.05", "mesh.h=0.05"], ["mesh.h", "block size"]),
    "withdraws past the entry": (["motion.t_retract=2.5"], ["motion.t_retract", "withdraws past the start",
                                                           "t_insert"]),
    "depth0 > 0": (["needle.depth0=0.01"], ["needle.depth0", "<= 0 m"]),
    "negative phase": (["motion.t_hold=-1"], ["motion.t_hold", ">= 0 s"]),
    "rho_inf > 1": (["time.rho_inf=1.5"], ["time.rho_inf", "[0, 1]"]),
    "probe outside": (["lcm.probe=[0.5, 0.5]"], ["lcm.probe", "block"]),
    "probe bad": (['lcm.probe="tip"'], ["lcm.probe", "'N_C' or [x, y]"]),
    "set without =": (["tissue.E"], ["--set", "section.key=value"]),
    "set without section": (["E=3"], ["--set", "section.key=value"]),
    "set empty value": (["tissue.E="], ["tissue.E", "expected float"]),
    # ranges where the arithmetic stays finite, and checks made before any work
    "E 1e308": (["tissue.E=1e308"], ["tissue.E", "[1e-3, 1e15] Pa"]),
    "thickness 1e300": (["tissue.thickness=1e300"], ["tissue.thickness", "[1e-6, 10] m"]),
    "dt 1e-300": (["time.dt=1e-300"], ["time.dt", ">= 1e-9 s"]),
    "too many steps": (["time.dt=1e-8"], ["time.dt", "8e+08 steps", "1e+07"]),
    "t_end not a multiple": (["time.dt=0.004", "time.t_end=0.01"], ["time.t_end", "multiple of time.dt",
                                                                      "0.008 or 0.012"]),
    "t_end not a multiple above": (["time.dt=0.004", "time.t_end=0.0101"], ["time.t_end", "0.008 or 0.012"]),
    "faster than the mesh": (["motion.speed=100", "motion.t_insert=0.0002", "motion.t_retract=0.0002"],
                             ["time.dt", "more than one element", "mesh.h = 0.002"]),
    "faster than the path mesh": (["mesh.h_path=1e-4", "time.dt=0.01"],
                                  ["time.dt", "more than one element", "mesh.h_path = 0.0001"]),
    "grazing 1": (["needle.angle_deg=1"], ["needle.angle_deg", "[5, 175]"]),
    "grazing 179": (["needle.angle_deg=179"], ["needle.angle_deg", "[5, 175]"]),
    "probe outside the band": (["lcm.probe=[0.001, 0.001]"], ["lcm.probe", "needle band", "lcm.band_width"]),
    "h 1e-12": (["mesh.h=1e-12"], ["mesh.h", "cells", "2e+06"]),
    "h 2e-5": (["mesh.h=2e-5"], ["mesh.h = 2e-05", "cells"]),
    "h_path 1e-9": (["mesh.h_path=1e-9", "time.dt=1e-8", "time.t_end=0.01"], ["mesh.h_path", "cells"]),
    "tip within an element of the bottom": (["mesh.h=0.079"], ["mesh.h = 0.079", "within", "one element"]),
    "too deep": (["motion.t_insert=6.5", "motion.t_retract=6.5"], ["motion.t_insert", "past the block's side"]),
    "name with NUL": (['scene.name="a\u0000b"'], ["scene.name", "letters, digits"]),
    "name 300 chars": ([f"scene.name={'x' * 300}"], ["scene.name", "1-100"]),
    "name ..": (['scene.name=".."'], ["scene.name", "not starting with '.'"]),
    "name with a slash": (['scene.name="a/b"'], ["scene.name"]),
    "model not a class": (['tissue.model="math:pi"'], ["tissue.model", "not a class"]),
    "model a module": (['tissue.model="os:path"'], ["tissue.model", "not a class"]),
    "model lacks the interface": (['tissue.model="fractions:Fraction"'], ["tissue.model", "lacks",
                                                                         "tissue form interface"]),
    "layer E 1e308": (["layers.depths=[0.01]", "layers.E=[2e4, 1e308]"], ["layers.E", "[1e-3, 1e15] Pa"]),
}


def _one_line(msg: str) -> None:
    assert "\n" not in msg and msg.strip() == msg and msg


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_override_names_key_and_range(case):
    overrides, words = BAD[case]
    with pytest.raises(sc.SceneError) as exc:
        sc.load(None, overrides, allow_code=case.startswith("model"))
    msg = str(exc.value)
    _one_line(msg)
    for w in words:
        assert w in msg, f"{case}: {w!r} not in {msg!r}"


BAD_FILES = {
    "unknown key": ("[tissue]\nE = 2e4\nmu = 3\n", ["tissue.mu", "unknown key"]),
    "wrong type": ('[tissue]\nE = "20 kPa"\n', ["tissue.E", "expected float"]),
    "section not a table": ("tissue = 3\n", ["[tissue]", "table"]),
    "not TOML": ("[tissue\nE = \n", ["not valid TOML"]),
    "not UTF-8": (b"[tissue]\nE = 2e4 # \xff\xfe\n", ["cannot be read"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file(tmp_path, case):
    text, words = BAD_FILES[case]
    f = tmp_path / "bad.toml"
    (f.write_bytes if isinstance(text, bytes) else f.write_text)(text)
    with pytest.raises(sc.SceneError) as exc:
        sc.load(f)
    _one_line(str(exc.value))
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_missing_file(tmp_path):
    with pytest.raises(sc.SceneError, match="not found"):
        sc.load(tmp_path / "nosuch.toml")
    with pytest.raises(sc.SceneError, match="not found"):
        sc.load("scenes/paper.toml")  # a wrong folder is not silently the shipped scene


@pytest.mark.parametrize("name", ["paper.toml", "oblique.toml", "fast.toml"])
def test_shipped_scenes_valid(name):
    s = sc.load(name)
    assert s["scene"]["name"] == name.removesuffix(".toml")
    assert (sc.SCENES_DIR / name).is_file()


def test_paper_scene_is_the_defaults_and_complete():
    """paper.toml spells out every parameter and equals the schema's defaults, so that
    `run` with no scene and `run paper.toml` are the same run."""
    text = (sc.SCENES_DIR / "paper.toml").read_text()
    data = tomllib.loads(text)
    assert {s: set(k) for s, k in data.items()} == {s: set(k) for s, k in sc.SCHEMA.items()}, \
        "paper.toml is behind the schema: regenerate it with scene.schema.write_paper_scene()"
    assert sc.load("paper.toml") == sc.defaults()
    d = sc.defaults()
    assert (d["tissue"]["E"], d["tissue"]["c"], d["tissue"]["nu"], d["tissue"]["nu_vis"]) == (20e3, 20e3, 0.35, 0.35)
    assert (d["mesh"]["width"], d["mesh"]["height"]) == (0.08, 0.08)
    assert d["needle"]["angle_deg"] == 90.0 and d["friction"]["law"] == "sign"
    m = d["motion"]
    assert (m["speed"], m["t_insert"], m["t_hold"], m["t_retract"]) == (0.013, 2.0, 2.0, 2.0)
    # the parameters the paper leaves out carry a reason in the file
    lines = text.splitlines()
    for sec, key in (("needle", "radius"), ("friction", "K"), ("tissue", "rho"), ("tissue", "thickness"),
                     ("mesh", "h"), ("time", "dt"), ("time", "rho_inf"), ("lcm", "probe"),
                     ("needle", "depth0")):
        start = lines.index(f"[{sec}]")
        i = next(k for k, line in enumerate(lines) if k > start and line.startswith(f"{key} = "))
        block = []
        while lines[i - 1 - len(block)].startswith("#"):
            block.append(lines[i - 1 - len(block)].lstrip("# "))
        assert "not in the paper" in " ".join(reversed(block)), key


def test_oblique_and_fast():
    o, f, p = sc.load("oblique.toml"), sc.load("fast.toml"), sc.defaults()
    assert o["needle"]["angle_deg"] == 60.0
    assert f["mesh"]["h"] == 0.004 and f["time"]["dt"] == 0.004
    assert f["tissue"] == p["tissue"] and f["motion"] == p["motion"] and f["friction"] == p["friction"]


def test_override_beats_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[tissue]\nE = 3e4\n[scene]\nname = 'x'\n")
    s = sc.load(f, ["tissue.E=4e4", "friction.law=tanh", "lcm.probe=[0.04, 0.07]"])
    assert s["tissue"]["E"] == 4e4 and s["friction"]["law"] == "tanh"  # bare word: a string
    assert s["lcm"]["probe"] == [0.04, 0.07] and s["scene"]["name"] == "x"
    assert s["tissue"]["c"] == 20e3  # the rest from the defaults


@pytest.mark.parametrize("comments", [False, True])
def test_dumps_round_trip(comments):
    s = sc.load("oblique.toml", ["lcm.probe=[0.03, 0.06]"])
    text = sc.dumps(s, comments=comments, header="a header\nline two")
    assert sc.from_dict(tomllib.loads(text)) == s
    if comments:
        assert text.startswith("# a header\n# line two\n")
        assert "# elastic modulus E" in text and all(len(line) <= 100 for line in text.splitlines())


@settings(max_examples=60, deadline=None)
@given(E=st.floats(-1e6, 1e6, allow_nan=False), nu=st.floats(-2.0, 1.0, allow_nan=False),
       dt=st.one_of(st.floats(-1.0, 1.0, allow_nan=False), st.integers(1, 10**6).map(lambda n: 8.0 / n)))
def test_validity_matches_the_physical_ranges(E, nu, dt):
    """A scene validates exactly when 1e-3 <= E, -1 < ν < 0.5, 1e-9 s <= Δt < t_end with
    t_end a whole number of at most 1e7 steps, and the needle moves at most one element a step."""
    steps = 8.0 / dt if dt > 0 else 0.0
    ok = (1e-3 <= E and -1 < nu < 0.5 and 1e-9 <= dt < 8.0 and abs(steps - round(steps)) <= 1e-9 * steps
          and 0.013 * dt <= 0.002 and steps <= 1e7)
    try:
        sc.load(None, [f"tissue.E={E!r}", f"tissue.nu={nu!r}", f"time.dt={dt!r}"])
    except sc.SceneError as e:
        assert not ok, str(e)
        _one_line(str(e))
        assert any(k in str(e) for k in ("tissue.E", "tissue.nu", "time.dt"))
    else:
        assert ok and math.isfinite(E)

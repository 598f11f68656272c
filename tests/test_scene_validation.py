"""Scene files: every bad input of issue 4 item 2 stops with one line naming the key and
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
    "wrong type str for float": (['tissue.E="soft"'], ["tissue.E", "expected float", "> 0 Pa"]),
    "wrong type bool for float": (["tissue.E=true"], ["tissue.E", "expected float"]),
    "wrong type float for bool": (["lcm.shaft_constraint=1.0"], ["lcm.shaft_constraint", "expected bool"]),
    "wrong type for str": (["friction.law=3"], ["friction.law", "expected str"]),
    "bad choice": (['friction.law="coulomb"'], ["friction.law", "'sign'", "'tanh'"]),
    "E = 0": (["tissue.E=0"], ["tissue.E", "> 0 Pa"]),
    "E < 0": (["tissue.E=-2e4"], ["tissue.E", "> 0 Pa"]),
    "E inf": (["tissue.E=inf"], ["tissue.E", "finite"]),
    "nu = 0.5": (["tissue.nu=0.5"], ["tissue.nu", "(-1, 0.5)"]),
    "nu > 0.5": (["tissue.nu=0.7"], ["tissue.nu", "(-1, 0.5)"]),
    "nu = -1": (["tissue.nu=-1"], ["tissue.nu", "(-1, 0.5)"]),
    "nu_vis = 0.5": (["tissue.nu_vis=0.5"], ["tissue.nu_vis", "(-1, 0.5)"]),
    "dt = 0": (["time.dt=0"], ["time.dt", "> 0 s"]),
    "dt < 0": (["time.dt=-1e-3"], ["time.dt", "> 0 s"]),
    "dt >= t_end": (["time.dt=10"], ["time.dt", "time.t_end"]),
    "dt = t_end": (["time.dt=8.0"], ["time.dt", "time.t_end"]),
    "path leaves the side": (["needle.angle_deg=5", "mesh.x_contact=0.07"], ["needle.angle_deg", "leaves the tissue"]),
    "path leaves the bottom": (["motion.t_insert=7", "motion.t_retract=7"], ["needle.angle_deg", "leaves the tissue"]),
    "angle 0": (["needle.angle_deg=0"], ["needle.angle_deg", "(0, 180)"]),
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
}


def _one_line(msg: str) -> None:
    assert "\n" not in msg and msg.strip() == msg and msg


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_override_names_key_and_range(case):
    overrides, words = BAD[case]
    with pytest.raises(sc.SceneError) as exc:
        sc.load(None, overrides)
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
        "paper.toml is behind the schema: rerun `python -m needle_dolfinx.scene`"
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
       dt=st.floats(-1.0, 1.0, allow_nan=False))
def test_validity_matches_the_physical_ranges(E, nu, dt):
    """A scene validates exactly when E > 0, -1 < ν < 0.5 and 0 < Δt < t_end."""
    ok = E > 0 and -1 < nu < 0.5 and 0 < dt < 8.0
    try:
        sc.load(None, [f"tissue.E={E!r}", f"tissue.nu={nu!r}", f"time.dt={dt!r}"])
    except sc.SceneError as e:
        assert not ok, str(e)
        _one_line(str(e))
        assert any(k in str(e) for k in ("tissue.E", "tissue.nu", "time.dt"))
    else:
        assert ok and math.isfinite(E)

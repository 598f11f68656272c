"""One bevel, one angle: needle.tip = 'bevel' (the tip's shape before puncture) and the beam's
tip force (needle.bevel_deg) read the same angle; a scene giving two different ones is
refused with one line naming both keys."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.simulation.builder import build_needle, tip_shape

REPO = Path(__file__).resolve().parents[1]
BEAM = ["needle.model=beam", "needle.length=0.05"]


def beam_and_shape(overrides):
    """(the beam's bevel angle α, its tip force's lateral/axial ratio, the tip shape's angle)."""
    s = sc.load(None, overrides + BEAM)
    nd = build_needle(s, np.array([0.03, 0.04]), None, GeneralizedAlpha(0.9, 1e-3))
    shape = tip_shape(s)
    return nd.bevel.bevel_deg, nd.bevel.lateral_ratio, None if shape is None else shape.angle_deg


@pytest.mark.parametrize("overrides, angle", [
    (["needle.tip=bevel", "needle.tip_angle_deg=75"], 75.0),  # the tip's key alone
    (["needle.tip=bevel", "needle.bevel_deg=25"], 25.0),  # the beam's key alone
    (["needle.tip=bevel", "needle.bevel_deg=35", "needle.tip_angle_deg=35"], 35.0),  # both, equal
])
def test_a_bevel_tip_has_one_angle(overrides, angle):
    """The tip shape's angle, the beam's α and its force's lateral ratio cot α (the face's
    normal, written out) from whichever key the scene gives."""
    alpha, ratio, shape = beam_and_shape(overrides)
    assert alpha == angle and shape == angle
    assert ratio == pytest.approx(1.0 / math.tan(math.radians(angle)), rel=1e-15)


def test_a_cone_keeps_its_own_angle():
    """needle.tip = 'cone': tip_angle_deg is the cone's semi-vertical angle, not the bevel's."""
    alpha, ratio, shape = beam_and_shape(["needle.tip=cone", "needle.tip_angle_deg=80", "needle.bevel_deg=20"])
    assert (alpha, shape) == (20.0, 80.0)
    assert ratio == pytest.approx(1.0 / math.tan(math.radians(20.0)), rel=1e-15)


def test_two_bevel_angles_are_refused_in_one_line(tmp_path):
    """Both keys, different: SceneError naming both; on the command line exit code 2, one line."""
    with pytest.raises(sc.SceneError, match=r"needle\.bevel_deg = 25.0 and needle\.tip_angle_deg = 30.0"):
        sc.load(None, ["needle.tip=bevel", "needle.bevel_deg=25", "needle.tip_angle_deg=30"])
    proc = subprocess.run([sys.executable, "-m", "needle_dolfinx", "run", str(REPO / "needle_dolfinx/scenes/fast.toml"),
                           "--out", str(tmp_path / "r"), "--set", "needle.tip=bevel", "--set", "needle.bevel_deg=25",
                           "--set", "needle.tip_angle_deg=30"], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "needle.bevel_deg" in lines[0] and "needle.tip_angle_deg" in lines[0]
    assert not (tmp_path / "r").exists()


def test_the_resolved_scene_reads_back(tmp_path):
    """A resolved scene (every key written, as a run writes scene.toml) of a bevel tip loads
    again with the same angle in both keys."""
    s = sc.load(None, ["needle.tip=bevel", "needle.bevel_deg=25"])
    path = tmp_path / "scene.toml"
    path.write_text(sc.dumps(s))
    again = sc.load(path)
    assert again.needle.bevel_deg == again.needle.tip_angle_deg == 25.0


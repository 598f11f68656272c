"""The run-time divergence check measures node speeds in the needle's own speed.

The scale must be the speed of the motion that drives the needle: a table or a motion
object replaces the scene's phases, and ``motion.speed`` is then unrelated to it.
"""
from types import SimpleNamespace

import numpy as np
import pytest

from needle_dolfinx.simulation import health
from needle_dolfinx.geometry.needle import MotionPhase, Needle, PhasedMotion, TableMotion, paper_motion


def _sim(motion, scene_speed=1e-9, t_end=8.0):
    scene = {"mesh": {"width": 0.08, "height": 0.04}, "motion": {"speed": scene_speed}}
    needle = Needle(np.array([0.04, 0.04]), motion=motion)
    return SimpleNamespace(scene=scene, needle=needle, t_end=t_end)


def test_a_table_sets_the_speed_scale_not_the_scene_key():
    # 0 -> 10 mm in 2 s (5 mm/s), hold, out at 20 mm/s: the fastest segment is 0.02 m/s
    table = TableMotion([0.0, 2.0, 4.0, 4.5, 8.0], [0.0, 0.01, 0.01, 0.0, 0.0])
    _, speed = health._scales(_sim(table))
    assert speed == pytest.approx(0.02, rel=1e-12)


def test_phases_give_their_largest_speed_even_when_short():
    # a 1 ms phase at 0.5 m/s that sampling at t_end/1000 could step over
    phases = paper_motion(0.013) + [MotionPhase(0.5, 1e-3)]
    _, speed = health._scales(_sim(PhasedMotion(phases)))
    assert speed == pytest.approx(0.5, rel=1e-12)


def test_a_table_segment_after_the_end_does_not_count():
    table = TableMotion([0.0, 2.0, 9.0, 9.1], [0.0, 0.01, 0.01, 0.0])  # the fast pull after t_end
    assert health.needle_speed(table, 8.0) == pytest.approx(0.005, rel=1e-12)


def test_any_motion_object_is_sampled():
    class Sine:
        max_depth = 0.01

        def depth(self, t):
            return 0.005 * (1 - np.cos(t))

        def speed(self, t):
            return 0.005 * np.sin(t)

    assert health.needle_speed(Sine(), 2 * np.pi) == pytest.approx(0.005, rel=1e-4)

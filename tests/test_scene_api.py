"""The typed scene (``scene.needle.depth0``, generated from the schema), the one path check of
the motion that runs (phases, tables, motion objects), and a scene or a simulation reused
through the Python API.
"""
from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.geometry.needle import PhasedMotion, TableMotion
from needle_dolfinx.scene.schema import SCHEMA, SECTIONS

SHIPPED = sorted(p.name for p in sc.SCENES_DIR.glob("*.toml"))


def _toml(value) -> str:
    return sc.schema._toml_value(value)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scene_reads_typed_and_round_trips(name):
    s = sc.load(name)
    for sec, keys in SCHEMA.items():
        view = getattr(s, sec)
        assert dataclasses.is_dataclass(view) and type(view) is SECTIONS[sec]
        for key in keys:
            assert getattr(view, key) == s[sec][key], (sec, key)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.needle.depth0 = 1.0  # read-only: the dict is the one place a value changes
    again = sc.from_dict(tomllib.loads(sc.dumps(s)))
    assert dict(again) == dict(s)  # TOML out and in: the same scene


def test_every_set_key_works_and_reads_back_typed():
    """Every key of the schema given by --set (its default, in TOML) loads, and the typed
    view reads what the dict holds."""
    for sec, keys in SCHEMA.items():
        for key, p in keys.items():
            if sec == "motion" and key == "table":
                continue  # a file name: tests/test_motion_table.py
            s = sc.load("fast.toml", [f"{sec}.{key}={_toml(p.default)}"])
            assert getattr(getattr(s, sec), key) == s[sec][key] == p.default, (sec, key)


def test_a_changed_dict_is_what_the_view_reads():
    s = sc.load("fast.toml")
    s["tissue"]["E"] = 12345.0
    assert s.tissue.E == 12345.0
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        s.__getattr__("nosuch")


# -- the motion that runs is the motion that is checked ------------------------------------------
BLOCK_20MM = {"mesh": {"width": 0.06, "height": 0.02, "h": 0.004, "x_contact": 0.02},
              "needle": {"angle_deg": 70.0}}


def table_15mm() -> TableMotion:
    return TableMotion([0.0, 1.0, 1.5, 2.5], [0.0, 0.015, 0.015, 0.0])


def test_a_shallow_block_with_a_table_given_as_an_object_validates():
    with pytest.raises(sc.SceneError, match="motion.t_insert"):
        sc.from_dict(BLOCK_20MM)  # its own phases: 26 mm deep, past the 20 mm block
    s = sc.from_dict(BLOCK_20MM, motion=table_15mm())
    assert s.checked_motion is not None and s.mesh.height == 0.02


def test_check_motion_refuses_a_motion_object_that_leaves_the_block():
    s = sc.from_dict(BLOCK_20MM, motion=table_15mm())
    deep = TableMotion([0.0, 2.0], [0.0, 0.03])
    with pytest.raises(sc.SceneError, match="leaves the tissue"):
        sc.check_motion(s, deep)
    fast = TableMotion([0.0, 0.0025], [0.0, 0.015])  # 6 m/s: 6 mm a step of 1 ms, h = 4 mm
    with pytest.raises(sc.SceneError, match="largest \\|speed\\|"):
        sc.check_motion(s, fast)
    never = PhasedMotion([], depth0=-0.002)
    with pytest.raises(sc.SceneError, match="never reaches the tissue"):
        sc.check_motion(s, never)


@pytest.mark.slow
def test_from_scene_runs_the_checked_motion_and_revalidates_a_changed_scene():
    from needle_dolfinx.simulation import Simulation
    s = sc.from_dict({**BLOCK_20MM, "time": {"t_end": 0.2, "dt": 0.004}}, motion=table_15mm())
    sim = Simulation.from_scene(s)
    assert sim.needle.motion is s.checked_motion
    sim.run()
    assert sim.dyn.t == pytest.approx(0.2) and sim.needle.depth(sim.dyn.t) == pytest.approx(0.003)
    sim.run()  # reused: t_end is reached, nothing more runs
    assert sim.dyn.t == pytest.approx(0.2)
    s["tissue"]["E"] = -5.0
    with pytest.raises(sc.SceneError, match="tissue.E = -5.0"):
        Simulation.from_scene(s)
    assert np.isfinite(sim.observables(False)["needle_force"])

"""A fit's engine: structures built once and reused by runs at other values give the
fresh build's results, column by column.

The reference is the same scene built anew (``Simulation.from_scene`` without an
engine), the engine's integrator having run the scene at other tissue, friction,
puncture, cutting and depth values first: a state the reset forgot (an energy, a carried
product, an internal variable, a kept operator) shows in some column. Every column of
every row is held to 1e-12 of the column's largest magnitude, in 2D and 3D, for the
bilinear Kelvin-Voigt integrator and the residual forms (Zener, neo-Hookean).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem

from needle_dolfinx import scene as sc
from needle_dolfinx.simulation import Simulation
from needle_dolfinx.simulation.engine import Engine

#: A short insertion through the puncture (contact, puncture, cutting, friction, hold,
#: retraction): 2D, coarse.
SHORT_2D = ["mesh.h=0.008", "mesh.h_path=0.001", "time.dt=0.02", "needle.depth0=-0.001",
            "motion.t_insert=2.0", "motion.t_hold=0.4", "motion.t_retract=0.6", "motion.t_rest=0.0",
            "time.t_end=3.0", "puncture.force=0.08"]
#: The same in a 3D box, coarser and shorter.
SHORT_3D = ["mesh.dim=3", "mesh.h=0.015", "mesh.h_path=0.004", "mesh.width=0.05", "mesh.depth=0.045",
            "mesh.height=0.04", "mesh.x_contact=0.027", "mesh.y_contact=0.021", "time.dt=0.04",
            "needle.depth0=-0.001", "motion.t_insert=2.0",
            "motion.t_hold=0.4", "motion.t_retract=0.8", "motion.t_rest=0.0", "time.t_end=3.2",
            "puncture.force=0.05"]
ZENER = ["tissue.model=zener", "tissue.E=15e3", "tissue.E1=10e3", "tissue.tau=0.5"]
NEO = ["tissue.model=neo-hookean"]

#: Values the engine runs first, then the scene's own.
OTHERS = [{"tissue.E": 26e3, "friction.K": 12.0, "puncture.force": 0.06},
          {"tissue.E": 17e3, "cutting.force": 0.08, "needle.depth0": -0.0015, "friction.K": 30.0}]
VISCOUS = {"kelvin-voigt": "tissue.c", "neo-hookean": "tissue.c", "zener": "tissue.tau"}


def _rows(scene, engine=None) -> np.ndarray:
    sim = Simulation.from_scene(scene, comm=MPI.COMM_SELF, engine=engine)
    out = []
    sim.run(on_step=lambda r: out.append([float(r[c]) for c in sim.columns]))
    return np.array(out)


def _scene(base: str, sets: list[str], values: dict | None = None):
    extra = [f"{k}={v!r}" for k, v in (values or {}).items()]
    return sc.load(base, sets + extra)


def _assert_same(a: np.ndarray, b: np.ndarray, columns, rtol: float = 1e-12) -> None:
    assert a.shape == b.shape
    for j, name in enumerate(columns):
        scale = float(np.max(np.abs(b[:, j])))
        err = float(np.max(np.abs(a[:, j] - b[:, j])))
        assert err <= rtol * scale + 1e-300, f"{name}: {err:.3g} against {scale:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("model,dim", [("kelvin-voigt", 2), ("zener", 2), ("neo-hookean", 2),
                                       ("kelvin-voigt", 3), ("zener", 3)])
def test_reused_runs_equal_a_fresh_build(model, dim):
    sets = (SHORT_2D if dim == 2 else SHORT_3D) + {"kelvin-voigt": [], "zener": ZENER, "neo-hookean": NEO}[model]
    engine = Engine()
    visc = VISCOUS[model]
    for i, values in enumerate(OTHERS):
        v = dict(values)
        v[visc] = (1.6 if i == 0 else 0.7) * _scene("puncture.toml", sets).get_value(visc)
        _rows(_scene("puncture.toml", sets, v), engine)
    reused = _rows(_scene("puncture.toml", sets), engine)
    fresh = _rows(_scene("puncture.toml", sets))
    assert engine.counts["mesh"] == [1, 2] and engine.counts["dynamics"] == [1, 2], engine.counts
    columns = Simulation.from_scene(_scene("puncture.toml", sets), comm=MPI.COMM_SELF).columns
    # the run reached the puncture and the friction (the LCM's state is part of the test)
    j = columns.index("contact_force")
    assert np.max(fresh[:, j]) > 0.0 and np.max(np.abs(fresh[:, columns.index("friction_total")])) > 0.0
    _assert_same(reused, fresh, columns)


def _values(x):
    """A comparable value of an attribute: arrays, Functions and PETSc objects by their
    numbers, containers item by item; other objects by their type."""
    if isinstance(x, np.ndarray):
        return ("array", x.shape, x.tobytes())
    if isinstance(x, fem.Function):
        return ("function", x.x.array.tobytes())
    if isinstance(x, PETSc.Mat):
        ai, aj, av = x.getValuesCSR()
        return ("mat", ai.tobytes(), aj.tobytes(), av.tobytes())
    if isinstance(x, PETSc.Vec):
        return ("vec", x.array.tobytes())
    if isinstance(x, (bool, int, str, type(None))):
        return x
    if isinstance(x, float):
        return "nan" if math.isnan(x) else x
    if isinstance(x, dict):
        return {k: _values(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_values(v) for v in x]
    return type(x).__name__


@pytest.mark.parametrize("model", ["kelvin-voigt", "zener"])
def test_a_reset_integrator_is_a_new_one(model):
    """After a run at other values and a reset, every attribute of the integrator (and of
    its tissue) holds what a new integrator built at the scene's values holds."""
    sets = SHORT_2D[:3] + ["time.t_end=1.2", "needle.depth0=0.0", "motion.t_insert=1.0",
                           "motion.t_hold=0.2", "motion.t_retract=0.0", "motion.t_rest=0.0"]
    sets += {"kelvin-voigt": [], "zener": ZENER}[model]
    engine = Engine()
    other = _scene("puncture.toml", sets, {"tissue.E": 31e3, VISCOUS[model]: 0.4 if model == "zener" else 9e3})
    Simulation.from_scene(other, comm=MPI.COMM_SELF, engine=engine).run()
    reused = Simulation.from_scene(_scene("puncture.toml", sets), comm=MPI.COMM_SELF, engine=engine).dyn
    fresh = Simulation.from_scene(_scene("puncture.toml", sets), comm=MPI.COMM_SELF).dyn
    assert engine.counts["dynamics"] == [1, 1]
    a, b = vars(reused), vars(fresh)
    assert a.keys() == b.keys()
    skip = {"lcm", "loads"}  # the new run's LCM, attached to each (its state is the LCM's)
    differ = [k for k in a if k not in skip and _values(a[k]) != _values(b[k])]
    assert not differ, differ
    ta, tb = vars(reused.tissue), vars(fresh.tissue)
    differ = [k for k in ta if not k.startswith("_") and _values(ta[k]) != _values(tb[k])]
    assert not differ, differ


def test_a_structural_change_builds_anew():
    """A mesh key builds a new mesh and integrator; Δt a new integrator on the mesh kept;
    a tissue model of another structure too."""
    sets = SHORT_2D[:3] + ["time.t_end=0.1"]
    engine = Engine()
    for extra in ([], ["tissue.E=3e4"], ["mesh.h=0.01"], ["mesh.h=0.01", "time.dt=0.01"],
                  ["mesh.h=0.01", "time.dt=0.01"] + ZENER):
        Simulation.from_scene(_scene("puncture.toml", sets + extra), comm=MPI.COMM_SELF, engine=engine)
    assert engine.counts["mesh"] == [2, 3], engine.counts
    assert engine.counts["dynamics"] == [4, 1], engine.counts

"""``solver.newton_rtol``: the kept tangent's step tolerance, from the scene to the integrator,
and capped for a fit's differenced runs.

- A scene's ``solver.newton_rtol`` is the nonlinear integrator's ``kept_rtol``; a fit's
  engine keeps the integrator for runs of one tolerance and builds it anew for another.
- ``fit`` sets a model's ``newton_rtol_cap`` to diff_step² (central differences:
  diff_step³) before the first run; :class:`SceneModel` then runs its scenes at the smaller
  of the scene's tolerance and the cap, and leaves a tighter one as it is.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx.calibration import fit, parse_params
from needle_dolfinx.calibration.simulator import SceneModel
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation


class CapRecorder:
    """F = a sin t + b: records the Newton cap it is run with."""

    resolution = {"model": "recorder"}

    def __init__(self, t):
        self.t = t
        self.newton_rtol_cap: float | None = None
        self.caps: list = []

    def simulate(self, p):
        self.caps.append(self.newton_rtol_cap)
        return p["lin.a"] * np.sin(self.t) + p["lin.b"]


@pytest.mark.parametrize("central, diff_step, cap", [(False, 1e-3, 1e-6), (False, 1e-2, 1e-4), (True, 1e-3, 1e-9)])
def test_fit_caps_the_runs_tolerance_at_its_difference_step(central, diff_step, cap):
    t = np.linspace(0.0, 6.0, 60)
    model = CapRecorder(t)
    y = 1.5 * np.sin(t) + 0.3
    fit(model, t, y, parse_params("lin.a=-10:10,lin.b=-10:10", {"lin": {"a": 1.0, "b": 1.0}}), jobs=1,
        smoothing=(), diff_step=diff_step, central=central)
    assert model.caps and all(c is not None and abs(c - cap) <= 1e-12 * cap for c in model.caps), set(model.caps)


def _scene_dict(rtol: float) -> dict:
    scene = load("fast.toml", ['tissue.model="neo-hookean"', f"solver.newton_rtol={rtol!r}"])
    return {sec: dict(vals) for sec, vals in scene.items()}


@pytest.mark.parametrize("scene_rtol, cap, expected", [(1e-4, 1e-6, 1e-6), (1e-8, 1e-6, 1e-8), (1e-4, None, 1e-4)])
def test_a_scene_model_runs_at_the_smaller_of_the_scenes_and_the_cap(scene_rtol, cap, expected):
    times = np.linspace(0.0, 0.4, 41)
    model = SceneModel(_scene_dict(scene_rtol), times, 2e-2 * times)
    model.newton_rtol_cap = cap
    assert model.run_scene({}).solver.newton_rtol == expected


def test_the_scenes_tolerance_is_the_integrators_kept_rtol():
    first = Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', "solver.newton_rtol=3e-7",
                                                      "time.t_end=0.1"]))
    assert first.dyn.newton.kept_rtol == 3e-7
    default = Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', "time.t_end=0.1"]))
    assert default.dyn.newton.kept_rtol == load("fast.toml").solver.newton_rtol == 1e-6
    # an engine that keeps the integrator between runs (a fit's) keeps it for the same
    # tolerance and builds it anew for another
    from needle_dolfinx.simulation.engine import Engine
    engine = Engine()

    def run(rtol):
        return Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', f"solver.newton_rtol={rtol}",
                                                        "tissue.E=21000.0", "time.t_end=0.1"]), engine=engine).dyn
    a, b, c = run(2e-6), run(2e-6), run(5e-8)
    assert b is a and a.newton.kept_rtol == 2e-6
    assert c is not a and c.newton.kept_rtol == 5e-8

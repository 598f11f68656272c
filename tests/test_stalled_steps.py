"""A step whose Newton iteration stalls with the sign law (a region switching between
stick and slip at every iteration) is solved again with the tanh law at friction.v_s:
that step only, listed in ``Simulation.smoothed_steps`` and run.json, said in one line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from needle_dolfinx.dynamics import NewtonStall
from needle_dolfinx.physics.friction import SignLaw, TanhLaw
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import DivergenceError, Simulation

SCENES = Path(__file__).resolve().parents[1] / "needle_dolfinx" / "scenes"


def _in_contact(law: str, v_s: float = 2e-3) -> Simulation:
    sim = Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', f'friction.law="{law}"',
                                                   f"friction.v_s={v_s}", "output.interval=0",
                                                   "output.figures=false"]))
    while len(sim.lcm.chain) < 3:
        sim.step()
    return sim


def _stall_first(sim: Simulation, stalls: int = 1) -> list:
    """Make the integrator's next ``stalls`` steps stall; record the law of every try."""
    real, tries = sim.dyn.step, []

    def step():
        tries.append(sim.friction.law)
        if len(tries) <= stalls:
            raise NewtonStall("step 9 (t = 1 s): Newton did not converge in 6 iterations; residual norms [1, 0.1]")
        real()
    sim.dyn.step = step
    return tries


def test_a_stalled_sign_law_step_is_solved_with_the_tanh_law():
    sim = _in_contact("sign")
    sign, steps, t = sim.friction.law, sim.dyn.steps, sim.dyn.t
    tries = _stall_first(sim)
    sim.step()
    assert isinstance(tries[0], SignLaw) and isinstance(tries[1], TanhLaw), tries
    assert tries[1].K == sign.K == 50.0 and tries[1].v_s == 2e-3  # fast.toml's K, the scene's v_s
    assert sim.friction.law is sign  # back for the steps after
    assert sim.dyn.steps == steps + 1 and sim.smoothed_steps == [sim.dyn.t] and sim.dyn.t == pytest.approx(t + 0.004)
    state = sim.lcm.local._state[sim.friction.state_keys]
    assert np.isin(state, (-1.0, 0.0, 1.0)).all() and state.size >= 3  # the box law's warm start
    sim.step()  # the sign law again, from that warm start
    assert sim.smoothed_steps == [pytest.approx(t + 0.004)] and sim.dyn.steps == steps + 2


@pytest.mark.parametrize("law", ["tanh", "karnopp"])
def test_a_stall_with_another_law_ends_the_run(law):
    sim = _in_contact(law)
    tries = _stall_first(sim)
    with pytest.raises(DivergenceError, match="did not converge"):
        sim.step()
    assert len(tries) == 1 and sim.smoothed_steps == []


def test_a_step_that_stalls_with_both_laws_says_so():
    sim = _in_contact("sign")
    tries = _stall_first(sim, stalls=2)
    with pytest.raises(DivergenceError) as info:
        sim.step()
    assert len(tries) == 2 and sim.smoothed_steps == []
    msg = str(info.value)
    assert "tried again with the tanh law (v_s = 0.002 m/s) did not converge either" in msg and "\n" not in msg, msg
    assert isinstance(sim.friction.law, SignLaw)


@pytest.mark.slow
def test_oblique_ogden_runs_past_its_sign_law_stall(tmp_path):
    """oblique.toml in Ogden tissue stalls at t = 4.564 s with the sign law: the run goes on,
    that step solved with the tanh law, and says so in one line."""
    res = subprocess.run([sys.executable, "-m", "needle_dolfinx", "run", str(SCENES / "oblique.toml"), "--out",
                          str(tmp_path / "out"), "--set", 'tissue.model="ogden"', "--set", "time.t_end=4.6",
                          "--set", "output.figures=false", "--quiet"],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    info = json.loads((tmp_path / "out" / "run.json").read_text())
    assert info["status"] == "completed" and info["smoothed_steps"] == [4.564], info["smoothed_steps"]
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: warning: 1 step stalled with friction.law = "
                                                   "'sign'") and "t = 4.564 s" in lines[0], res.stderr

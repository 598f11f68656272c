"""A nonlinear tissue's step that cannot be solved ends the run with one line that says why.

- ``health.folded_cells`` counts the cells a displacement folds (det(I + ∇u) <= 0): none at
  rest, every one under a reflection, the one triangle whose vertex is pushed across its
  opposite edge.
- At the puncture (the contact releases the compressed tissue under the tip in one step)
  hyperelastic tissue fails: in the axisymmetric phantom an iterate folds a cell, in 2D
  with a cone tip the refactorized tangent is not positive definite; each run ends with a
  DivergenceError naming that, the puncture, and the linear forms that run the scene.
- A step that stalls ("did not converge") with a switching friction law (sign, Karnopp)
  names the smooth tanh law, which a smaller Δt is not (paper_axisym.toml in Ogden tissue
  stalls at any Δt and runs through with tanh); a diverged step keeps the Δt advice.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx import mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import DivergenceError, Simulation
from needle_dolfinx.simulation.health import folded_cells

compat.silence_jit()


def test_folded_cells_counts_the_inverted_cells():
    msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.zeros(2), np.array([2.0, 1.0])], [2, 1])  # 4 triangles
    V = compat.vector_space(msh, 1)
    x = V.tabulate_dof_coordinates()[:, :2]
    assert folded_cells(V, np.zeros(x.size)) == 0
    assert folded_cells(V, np.column_stack([-2.0 * x[:, 0], 0 * x[:, 1]]).ravel()) == 4  # F = diag(-1, 1)
    assert folded_cells(V, np.column_stack([-2.0 * x[:, 0], -2.0 * x[:, 1]]).ravel()) == 0  # F = -I: a rotation
    # the corner (2, 1) pushed to (0.5, -0.5): across the diagonals of the cells it belongs to
    u = np.zeros_like(x)
    corner = int(np.flatnonzero(np.isclose(x[:, 0], 2.0) & np.isclose(x[:, 1], 1.0))[0])
    u[corner] = [-1.5, -1.5]
    cells = np.flatnonzero((compat.dofmap_array(V) == corner).any(axis=1))
    assert folded_cells(V, u.ravel()) == cells.size >= 1
    box = dmesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.ones(3)], [1, 1, 1])  # 6 tetrahedra
    W = compat.vector_space(box, 1)
    y = W.tabulate_dof_coordinates()
    assert folded_cells(W, np.column_stack([-2.0 * y[:, 0], 0 * y[:, 1], 0 * y[:, 2]]).ravel()) == 6
    assert folded_cells(W, (-2.0 * y).ravel()) == 6  # F = -I in 3D: det -1


@pytest.mark.parametrize("scene, sets, says", [
    ("phantom_axisym.toml", ['tissue.model="ogden"', "time.t_end=3.6"], "folds"),
    ("puncture.toml", ['tissue.model="ogden"', 'needle.tip="cone"', "needle.tip_angle_deg=30.0", "time.t_end=7.6"],
     "not positive definite"),
])
def test_a_hyperelastic_puncture_ends_with_one_line_saying_why(scene, sets, says):
    sim = Simulation.from_scene(load(scene, sets + ["output.interval=0", "output.figures=false"]))
    with pytest.raises(DivergenceError) as info:
        sim.run()
    msg = str(info.value)
    print(msg)
    assert "\n" not in msg and says in msg and "after the puncture" in msg and "zener" in msg, msg
    assert "try a smaller time.dt" not in msg  # the released state fails at any Δt


@pytest.mark.parametrize("law, stall", [("sign", True), ("karnopp", True), ("tanh", False), ("none", False)])
def test_a_stalled_step_with_a_switching_law_names_the_smooth_law(law, stall):
    from needle_dolfinx.dynamics import NewtonError, NewtonStall
    from needle_dolfinx.simulation import health
    sim = Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', f'friction.law="{law}"',
                                                   "output.interval=0", "output.figures=false"]))
    stalled = health.newton_failed(sim, NewtonStall("step 5 (t = 0.02 s): Newton did not converge in 9 "
                                                    "iterations; residual norms [1.0, 0.002, 0.003]"))
    diverged = health.newton_failed(sim, NewtonError("Newton diverged (residual not finite)"))
    assert ('friction.law = "tanh" avoids it' in stalled) == stall, stalled
    assert "try a smaller time.dt" in diverged and "tanh" not in diverged, diverged
    assert "\n" not in stalled


def test_a_failed_step_is_named_once_as_the_step_that_failed():
    """The line names the step being taken (steps done + 1, at t + Δt), once, and the
    residual norms at three digits."""
    from needle_dolfinx.dynamics import NewtonError, NewtonStall
    from needle_dolfinx.simulation import health
    sim = Simulation.from_scene(load("fast.toml", ['tissue.model="neo-hookean"', 'friction.law="sign"',
                                                   "output.interval=0", "output.figures=false"]))
    assert sim.dyn.steps == 0 and sim.dyn.t == 0.0 and sim.scheme.dt == 0.004  # fast.toml
    stalled = health.newton_failed(sim, NewtonStall("step 1 (t = 0.004 s): Newton did not converge in 2 "
                                                    "iterations; residual norms [1.0, 0.002, 0.003]"))
    assert stalled.startswith("step 1 (t = 0.004 s): Newton did not converge"), stalled
    assert stalled.count("step 1") == 1 and "step 0" not in stalled, stalled
    sim.dyn.history = [0.22806429419178195, 0.0033760628930883784, float("nan")]
    with pytest.raises(NewtonError) as info:
        sim.dyn._converged(float("nan"), 1.0, np.zeros(3), np.zeros(3))
    assert str(info.value).endswith("residual norms [0.228, 0.00338, nan]"), info.value
    diverged = health.newton_failed(sim, info.value)
    assert diverged.startswith("step 1 (t = 0.004 s): Newton diverged"), diverged


def test_a_residual_past_the_float_range_ends_the_run_in_one_line(tmp_path):
    """Veronda-Westmann's exponential overflows the residual after the phantom's puncture:
    the command's stderr is the one line of the divergence, no numpy warning before it."""
    import subprocess
    import sys
    scene = Path(__file__).resolve().parents[1] / "needle_dolfinx" / "scenes" / "phantom_axisym.toml"
    res = subprocess.run([sys.executable, "-m", "needle_dolfinx", "run", str(scene), "--out", str(tmp_path / "out"),
                          "--set", 'tissue.model="veronda-westmann"', "--set", "time.t_end=2.4",
                          "--set", "output.figures=false", "--quiet"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 1, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("needle-dolfinx: error: diverged: step "), res.stderr
    assert "residual not finite" in lines[0] and "nan]" in lines[0], lines[0]

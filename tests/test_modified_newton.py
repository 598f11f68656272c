"""The kept factorization of NonlinearDynamics (``NewtonOptions.tangent = "adaptive"``).

- A needle run in hyperelastic tissue with the LCM: the default "adaptive" tangent gives
  every output column of the Newton that refactorizes each step ("step") to 1e-7 of the
  column's largest value (the smooth tanh friction law: the converged step is the same
  root), with at most a fifth of the factorizations; every refactorization refreshes the
  LCM's Green's columns (``on_matrix_changed``), and the bottom reaction, assembled on the
  cells at the bottom only, equals the whole-mesh internal force's.
- The packed residual (:class:`compat.PackedForm`: coefficients packed once a step, Δu
  repacked alone) is the plain assembly, bit for bit.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.physics import forms
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation

from conftest import FULL

compat.silence_jit()

T_END = 2.6 if FULL else 0.9  # full: insertion and the start of the hold


def needle_run(tangent: str | None, model: str = "veronda-westmann"):
    scene = load("fast.toml", [f'tissue.model="{model}"', "tissue.vw_c2=4.0", 'friction.law="tanh"',
                               f"time.t_end={T_END}", "output.interval=0", "output.figures=false"])
    sim = Simulation.from_scene(scene)
    if tangent is not None:
        sim.dyn.newton.tangent = tangent
    calls = []
    changed = sim.lcm.on_matrix_changed
    sim.lcm.on_matrix_changed = lambda: (calls.append(sim.dyn.factorizations), changed())[1]
    rows = []
    sim.run(on_step=rows.append)
    return sim, rows, calls


@pytest.mark.slow
def test_kept_factorization_gives_the_newton_columns():
    ref, rows_ref, calls_ref = needle_run("step")
    sim, rows, calls = needle_run(None)  # the default with the LCM: "adaptive"
    cols = [k for k in rows_ref[0] if k not in ("t", "constraint_residual", "solved")]
    worst = {}
    for k in cols:
        x = np.array([r[k] for r in rows_ref], float)
        y = np.array([r[k] for r in rows], float)
        scale = np.abs(x).max()
        worst[k] = np.abs(x - y).max() / scale if scale > 0 else np.abs(y).max()
    k = max(worst, key=worst.get)
    d_ref, d = ref.dyn, sim.dyn
    print(f"step: {d_ref.newton_iterations} iterations, {d_ref.factorizations} factorizations; adaptive: "
          f"{d.newton_iterations} iterations, {d.factorizations} factorizations; worst column {k} {worst[k]:.1e}")
    assert worst[k] < 1e-7, (k, worst[k])
    assert d.factorizations <= d_ref.factorizations / 5, (d.factorizations, d_ref.factorizations)
    # every refactorization told the LCM (the constructor's factorization is the first)
    assert calls == list(range(2, d.factorizations + 1)), (calls[:10], d.factorizations)
    assert len(calls_ref) == d_ref.factorizations - 1
    # the bottom reaction from the cells at the bottom = from the whole mesh
    kin = forms.StepKinematics(d.V.mesh, d.u, d.v, d.a, d.du, d.scheme, "state")
    w = ufl.TestFunction(d.V)
    full = compat.assemble_vector(fem.form(forms.internal_force(d.tissue, kin, w, d.dx))).array
    r_new = full + d._product(d.M, d.a.x.array) - d.f[:d.n_owned]
    reaction = np.array([r_new[b].sum() for b in d._bottom])
    assert np.array_equal(reaction, d.reaction), (reaction, d.reaction)


def test_packed_residual_is_the_assembly():
    from dolfinx import mesh as dmesh
    from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
    from needle_dolfinx.physics.hyperelastic import Ogden
    msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.zeros(2), np.array([0.03, 0.02])], [5, 4])
    V = compat.vector_space(msh, 1)
    tissue = Ogden(prony_g=[0.4], prony_tau=[0.2])
    forms.attach(tissue, V)
    u, v, a, du = (fem.Function(V) for _ in range(4))
    rng = np.random.default_rng(3)
    for f in (u, v, a):
        f.x.array[:] = 1e-4 * rng.standard_normal(f.x.array.size)
    kin = forms.StepKinematics(msh, u, v, a, du, GeneralizedAlpha(0.8, 1e-3), "step")
    F = fem.form(forms.internal_force(tissue, kin, ufl.TestFunction(V), ufl.dx(domain=msh)))
    packed = compat.PackedForm(F, du)
    b = compat.create_vector(F)
    for _ in range(3):
        du.x.array[:] = 1e-4 * rng.standard_normal(du.x.array.size)
        packed.update()
        mine = packed.assemble_into(b).array.copy()
        plain = compat.assemble_vector(F).array
        assert np.array_equal(mine, plain)
    u.x.array[:] += 1e-4  # the state changed: refresh, as the integrator does each step
    packed.update()
    assert not np.array_equal(packed.assemble_into(b).array, compat.assemble_vector(F).array)
    packed.refresh()
    assert np.array_equal(packed.assemble_into(b).array, compat.assemble_vector(F).array)

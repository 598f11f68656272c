"""The kept factorization of NonlinearDynamics (``NewtonOptions.tangent = "adaptive"``).

- A needle run in hyperelastic tissue with the LCM: the default "adaptive" tangent, its
  steps converged to ``kept_rtol`` = 1e-8, gives every output column of full Newton at rtol =
  1e-12 to 1e-5 of the column's largest value (the smooth tanh friction law: the
  converged step is the same root), with at most one factorization in five steps and
  fewer iterations than at ``rtol``; every refactorization refreshes the LCM's Green's
  columns (``on_matrix_changed``), no column is computed twice on one factorization, a
  step from rest (r_0 = 0) keeps the factorization, and the bottom reaction, assembled on
  the cells at the bottom only, equals the whole-mesh internal force's. At the default
  tolerance (``solver.newton_rtol``) every column is within 1/100 of its own
  time-discretization error (Newton at Δt against Δt/2) of Newton's.
- The Anderson mixing (``NewtonOptions.anderson`` = 2, the default in 3D) on that run
  takes fewer iterations than the plain kept tangent (the 2D default), its columns the
  ones checked against Newton above; on
  an affine fixed point y = B y + c with m = 2 or 3 slow modes, Anderson(m) reaches
  (I - B)⁻¹ c (solved directly) to 1e-10 in 8 iterations, the plain iteration 3e-4 off.
- M v and M a of the state, kept from the generalized-α update, are fresh products to
  1e-12 after every step of a needle run (and the inertia, kinetic energy and reaction
  made of them).
- The packed residual (:class:`compat.PackedForm`: coefficients packed once a step, Δu
  repacked alone) is the plain assembly, bit for bit.
- The factorization's kind: a hyperelastic form's tangent by PETSc's Cholesky (2D and
  3D), a kind given kept, an unsymmetric J by LU; each solves its matrix after a
  refactorization at a strained state.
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


def needle_run(tangent: str | None, model: str = "veronda-westmann", sets: tuple = (), **newton):
    scene = load("fast.toml", [f'tissue.model="{model}"', "tissue.vw_c2=4.0", 'friction.law="tanh"',
                               f"time.t_end={T_END}", "output.interval=0", "output.figures=false", *sets])
    sim = Simulation.from_scene(scene)
    if tangent is not None:
        sim.dyn.newton.tangent = tangent
    for k, v in newton.items():
        setattr(sim.dyn.newton, k, v)
    calls = []
    changed = sim.lcm.on_matrix_changed
    sim.lcm.on_matrix_changed = lambda: (calls.append(sim.dyn.factorizations), changed())[1]
    # every Green's column computed: (band dof, the factorization it was computed with)
    sim.computed = []
    cols = sim.lcm.local.columns
    compute = cols._compute
    cols._compute = lambda t: (sim.computed.append((t, sim.dyn.factorizations)), compute(t))[1]
    # per solved step: (|r_0|, the factorizations it made)
    sim.per_step = []
    step = sim.dyn.step

    def counted():
        f0 = sim.dyn.factorizations
        step()
        sim.per_step.append((sim.dyn.history[0], sim.dyn.factorizations - f0))
    sim.dyn.step = counted
    rows = []
    sim.run(on_step=rows.append)
    return sim, rows, calls


def worst_columns(rows_ref, rows, absolute: bool = False) -> dict:
    """Each column's largest difference, relative to its own largest value (``absolute``:
    not divided); ``rows`` may be at a finer step: its rows at the times of ``rows_ref``."""
    cols = [k for k in rows_ref[0] if k not in ("t", "constraint_residual", "solved")]
    at = {round(r["t"] / 1e-9): r for r in rows}
    rows = [at[round(r["t"] / 1e-9)] for r in rows_ref]
    worst = {}
    for k in cols:
        x = np.array([r[k] for r in rows_ref], float)
        y = np.array([r[k] for r in rows], float)
        scale = 1.0 if absolute else np.abs(x).max()
        worst[k] = np.abs(x - y).max() / scale if scale > 0 else np.abs(y).max()
    return worst


@pytest.mark.slow
def test_kept_factorization_gives_the_newton_columns():
    _, rows_newton, _ = needle_run("iteration", rtol=1e-12)  # the tight reference
    # the default with the LCM: "adaptive"; mixed; to a tolerance far below the default's
    sim, rows, calls = needle_run(None, anderson=2, kept_rtol=1e-8)
    at_rtol, _, _ = needle_run(None, kept_rtol=None, anderson=2)
    plain, _, _ = needle_run(None, kept_rtol=1e-8)  # 2D: no mixing by default
    worst = worst_columns(rows_newton, rows)
    k = max(worst, key=worst.get)
    d = sim.dyn
    print(f"adaptive: {d.newton_iterations} iterations ({at_rtol.dyn.newton_iterations} at rtol), {d.factorizations} "
          f"factorizations; worst column {k} {worst[k]:.1e} of its largest value")
    assert worst[k] < 1e-5, (k, worst[k])
    assert d.newton_iterations <= 0.9 * at_rtol.dyn.newton_iterations, (d.newton_iterations,
                                                                         at_rtol.dyn.newton_iterations)
    assert d.newton_iterations < plain.dyn.newton_iterations, (d.newton_iterations, plain.dyn.newton_iterations)
    assert d.factorizations <= d.steps / 5, (d.factorizations, d.steps)  # "step": one a step
    # the first step in contact starts at rest (r_0 = 0, the LCM's forces not in it): its
    # r_1 > r_0 is no growth of a worn tangent, so it keeps the factorization
    at_rest = [n for r0, n in sim.per_step if r0 == 0.0]
    assert at_rest and not any(at_rest), sim.per_step[:5]
    # a kept factorization keeps the LCM's columns: none computed twice on one factorization
    assert len(set(sim.computed)) == len(sim.computed), len(sim.computed) - len(set(sim.computed))
    assert sim.lcm.local.columns.solves == len(sim.computed)
    # every refactorization told the LCM (the constructor's factorization is the first)
    assert calls == list(range(2, d.factorizations + 1)), (calls[:10], d.factorizations)
    # the bottom reaction from the cells at the bottom = from the whole mesh
    kin = forms.StepKinematics(d.V.mesh, d.u, d.v, d.a, d.du, d.scheme, "state")
    w = ufl.TestFunction(d.V)
    full = compat.assemble_vector(compat.native_form(forms.internal_force(d.tissue, kin, w, d.dx))).array
    r_new = full + d._mva[1] - d.f[:d.n_owned]  # M a as the step kept it
    reaction = np.array([r_new[b].sum() for b in d._bottom])
    assert np.array_equal(reaction, d.reaction), (reaction, d.reaction)


@pytest.mark.slow
def test_the_default_tolerance_is_far_below_the_time_error():
    """The default step tolerance (``solver.newton_rtol``): every column's difference from
    Newton at rtol = 1e-12 is below 1/100 of that column's time-discretization error (Newton at
    Δt against Δt/2), in fewer iterations than at 1e-8."""
    _, newton, _ = needle_run("iteration", rtol=1e-12)
    _, half, _ = needle_run("iteration", sets=(f"time.dt={load('fast.toml').time.dt / 2!r}",), rtol=1e-12)
    sim, rows, _ = needle_run(None)
    tight, _, _ = needle_run(None, kept_rtol=1e-8)
    assert sim.dyn.newton.kept_rtol == load("fast.toml").solver.newton_rtol
    time_error = worst_columns(newton, half, absolute=True)
    newton_error = worst_columns(newton, rows, absolute=True)
    scale = {k: max(abs(r[k]) for r in newton) for k in time_error}
    share = {k: newton_error[k] / time_error[k] for k in time_error if time_error[k] > 1e-9 * scale[k]}
    k = max(share, key=share.get)
    print(f"{sim.dyn.newton_iterations} iterations ({tight.dyn.newton_iterations} at 1e-8); Newton's error "
          f"at most {share[k]:.1e} of the time error ({k})")
    assert len(share) >= 8, sorted(share)  # the forces, the energies, the displacements
    assert share[k] < 1e-2, (k, share[k])
    # a column without time error (the prescribed tip) has none from Newton either
    for c in set(time_error) - set(share):
        assert newton_error[c] <= 1e-9 * scale[c] + 1e-300, (c, newton_error[c])
    assert sim.dyn.newton_iterations <= 0.8 * tight.dyn.newton_iterations


@pytest.mark.parametrize("m", [2, 3])
def test_anderson_mixing_solves_an_affine_fixed_point(m):
    from types import SimpleNamespace
    from needle_dolfinx.dynamics.nonlinear import NonlinearDynamics
    n = 30
    rng = np.random.default_rng(11)
    # B = Q diag(λ) Qᵀ: m slow modes (0.45, -0.3, 0.2), the others below 1e-3
    lam = np.r_[[0.45, -0.3, 0.2][:m], 1e-3 * rng.uniform(-1.0, 1.0, n - m)]
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    B, c = Q @ np.diag(lam) @ Q.T, rng.standard_normal(n)
    y_star = np.linalg.solve(np.eye(n) - B, c)
    # the integrator's view: the free dofs and serial sums
    fake = SimpleNamespace(_free_idx=np.arange(n), _gsum=float)
    y, hist, x = None, [], np.zeros(n)
    x_plain = np.zeros(n)
    for _ in range(8):
        y, hist = NonlinearDynamics._anderson(fake, B @ x + c, y, hist, m)  # type: ignore[arg-type]
        x = y  # no LCM: its correction is the identity
        x_plain = B @ x_plain + c
    scale = np.abs(y_star).max()
    assert np.abs(x - y_star).max() < 1e-10 * scale, np.abs(x - y_star).max() / scale
    assert np.abs(x_plain - y_star).max() > 1e-5 * scale  # what the mixing removed
    assert len(hist) == m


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


def test_a_step_ended_on_the_contraction_rate_is_converged():
    """``NewtonOptions.predict``: a step that ends without its last residual (the rate
    predicted it below 0.1 of the tolerance) has, assembled afterwards, a residual within
    the step's tolerance kept_rtol · ref (the balance with the LCM's forces); and the run
    takes such steps."""
    scene = load("fast.toml", ['tissue.model="ogden"', 'friction.law="tanh"', "time.t_end=0.6",
                               "output.interval=0", "output.figures=false"])
    sim = Simulation.from_scene(scene)
    d = sim.dyn
    n = d.n_owned
    predicts, commit = d._predicts, d.tissue.commit
    pending: list = []  # the reference of a step that ended on the rate
    worst = []

    def predicted(ref, made_on, f_add, lcm, tol):
        done = predicts(ref, made_on, f_add, lcm, tol)
        if done:
            pending.append(max(ref, d._norm(f_add + d.f_con)))
        return done

    def committed(kin):
        if pending:  # Δu is the accepted increment, (u, v, a) still of t_n; f = F_ext + friction
            d._Fp.update()
            mass = d.tissue.mass(kin.a_alpha, ufl.TestFunction(d.V), d.dx)
            r = d._assemble_packed() + compat.assemble_vector(fem.form(mass)).array[:n]
            worst.append(d._norm(r - d.f[:n] - d.f_con) / (d.newton.kept_rtol * pending.pop()))
        commit(kin)
    d._predicts, d.tissue.commit = predicted, committed
    sim.run()
    print(f"{d.predicted} of {d.steps} steps ended on the rate; their residual at most "
          f"{max(worst):.2f} of the tolerance")
    assert d.predicted == len(worst) > d.steps / 10, (d.predicted, len(worst), d.steps)
    assert max(worst) <= 1.0, max(worst)


def test_the_kept_mass_products_are_fresh_ones():
    """M v and M a of the state are kept from the generalized-α update (linear in Δu, v_n,
    a_n), not multiplied anew: after every step of a needle run they, the inertia M a_α of
    the step, the kinetic energy and the bottom reaction equal those of fresh products to
    1e-12 of their largest value; a state set afresh (``set_state``) takes fresh ones."""
    scene = load("fast.toml", ['tissue.model="ogden"', 'friction.law="tanh"', "time.t_end=0.6",
                               "output.interval=0", "output.figures=false"])
    sim = Simulation.from_scene(scene)
    d = sim.dyn
    n = d.n_owned
    step = d.step
    worst: dict = {}

    def off(key: str, kept, fresh) -> None:
        kept, fresh = np.atleast_1d(kept), np.atleast_1d(fresh)
        scale = np.abs(fresh).max()
        worst[key] = max(worst.get(key, 0.0), float(np.abs(kept - fresh).max() / scale) if scale > 0 else 0.0)

    def checked():
        a_old = d.a.x.array.copy()
        step()
        mv, ma = d._product(d.M, d.v.x.array), d._product(d.M, d.a.x.array)
        off("M v", d._mva[0], mv)
        off("M a", d._mva[1], ma)
        off("M a_alpha", d.inertia_alpha, d._product(d.M, d.scheme.mid(d.a.x.array, a_old, d.scheme.alpha_m)))
        off("kinetic", d.energy["kinetic"], 0.5 * d.v.x.array[:n] @ mv)
        r_new = d._assemble(d._F_state) + ma - d.f[:n]
        off("reaction", d.reaction, [r_new[b].sum() for b in d._bottom])
    d.step = checked
    sim.run()
    print({k: f"{v:.1e}" for k, v in worst.items()})
    assert d.steps > 100 and d.energy["kinetic"] > 0
    assert max(worst.values()) < 1e-12, worst
    v = 2.0 * d.v.x.array
    d.set_state(v=v)
    assert np.array_equal(d._kept_products()[0], d._product(d.M, v))
    assert d.energy["kinetic"] == pytest.approx(0.5 * v[:n] @ d._product(d.M, v), rel=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_kept_tangent_is_factorized_by_its_kind(dim):
    """On one process a hyperelastic form's tangent (symmetric J) is factorized by PETSc's
    Cholesky in 2D and 3D (in 3D it refactorizes in 0.7 of LU's time, docs/design.md), a
    kind given is kept, an unsymmetric form's J (neo-Hookean) takes LU; each solves the
    matrix it factorized to 1e-10 after a refactorization at a strained state."""
    from dolfinx import mesh as dmesh
    from needle_dolfinx.dynamics import NonlinearDynamics
    from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
    from needle_dolfinx.physics.hyperelastic import VerondaWestmann
    from needle_dolfinx.physics.neo_hookean import NeoHookean
    L = 0.03
    if dim == 3:
        msh = dmesh.create_box(MPI.COMM_SELF, [np.zeros(3), np.full(3, L)], [3, 3, 3])
    else:
        msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.zeros(2), np.full(2, L)], [6, 6])
    V = compat.vector_space(msh, 1)
    bottom = dmesh.locate_entities_boundary(msh, dim - 1, lambda x: np.isclose(x[dim - 1], 0.0))
    rng = np.random.default_rng(5)
    n = V.dofmap.index_map.size_local * dim
    u, v = 1e-4 * rng.standard_normal(n), 0.5 * rng.standard_normal(n)  # strains ~1e-2

    def kind(d):
        pc = d.ksp.getPC()
        return pc.getType(), pc.getFactorSolverType()

    def solved(d) -> float:
        b = d.A.createVecRight()
        b.array[:] = rng.standard_normal(b.array.size)
        x, r = b.duplicate(), b.duplicate()
        d.ksp.solve(b, x)
        d.A.mult(x, r)
        r.axpy(-1.0, b)
        return r.norm() / b.norm()

    cholesky, lu = ("cholesky", "petsc"), ("lu", "petsc")
    scheme = GeneralizedAlpha(0.8, 1e-3)
    for made, expected in ((NonlinearDynamics(V, VerondaWestmann(vw_c2=4.0), bottom, scheme), cholesky),
                           (NonlinearDynamics(V, VerondaWestmann(vw_c2=4.0), bottom, scheme, solver="petsc-lu"), lu),
                           (NonlinearDynamics(V, NeoHookean(), bottom, scheme), lu)):
        assert kind(made) == expected
        made.set_state(u=u, v=v)
        made._refactor(made.A, made._J, made.ksp, tell_lcm=False)
        assert kind(made) == expected and solved(made) < 1e-10

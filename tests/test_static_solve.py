"""The static equilibrium beside a dynamic state (``Dynamics.solve_static``).

- State kept: after a few loaded dynamic steps (u, v, a and, for the Zener solid, its
  internal variable nonzero), ``solve_static`` changes nothing of the state, compared
  to 0.0: u, v, a, du, t, f, f_con, energies, reaction, the carried products of
  TissueDynamics, the residual and ε_v of NonlinearDynamics; and the next step equals,
  bit for bit, the step of a twin that never made the static solve. For TissueDynamics
  (Kelvin-Voigt), NonlinearDynamics with the Zener solid (a linear form with memory) and
  with the neo-Hookean form (Newton).
- Independent answers: the neo-Hookean static state equals a plain DOLFINx
  ``NonlinearProblem`` + ``NewtonSolver`` on a residual written out here (P = μ(F - F⁻ᵀ) +
  λ ln J F⁻ᵀ, the traction as a boundary integral) to 1e-10 relative; the Zener solid's
  (fully relaxed: Hooke with E, ν) and Kelvin-Voigt's equal a plain linear solve of the
  stiffness form written out here (conftest.stress) to 1e-10 relative.
- One factorization: the static operator of a linear form is factorized on the first call
  and kept (``factorizations`` grows by one, then not again: no second assembly and
  factorization as a separate static object needs); a nonlinear form factorizes its
  tangent once per Newton iteration, no more.
- ``equilibrate`` moves the state to what ``solve_static`` gave (v = a = 0).
- Under MPI (2 processes, the neo-Hookean form; the Zener solid too with NEEDLE_FULL=1):
  the dynamic and the static states equal the serial ones to 1e-10.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl

from dolfinx import fem
import dolfinx.fem.petsc  # noqa: F401  (fem.petsc is a submodule)
import dolfinx.nls.petsc

from needle_dolfinx import compat
from needle_dolfinx.dynamics import NonlinearDynamics, TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.tissue import KelvinVoigt
from needle_dolfinx.physics.zener import Zener

from conftest import FULL, lame_pair, solve_linear, stress, top_traction_vector
from test_mpi import MPIRUN, launch

E, NU, B = 20e3, 0.35, 0.01
TRACTION = (500.0, -1500.0)  # Pa on the top edge: strains ~0.1 in the neo-Hookean block
T_LOAD = 0.02  # s, ramp of the dynamic load


def make(kind: str, V, bottom):
    scheme = GeneralizedAlpha(0.9, 2e-3)
    if kind == "kelvin-voigt":
        return TissueDynamics(V, KelvinVoigt(E=E, nu=NU, c=2e3, nu_vis=0.3, thickness=B), bottom, scheme)
    if kind == "zener":
        return NonlinearDynamics(V, Zener(E=E, nu=NU, E1=E, tau=0.01, thickness=B), bottom, scheme)
    dyn = NonlinearDynamics(V, NeoHookean(E=E, nu=NU, c=2e3, nu_vis=0.3, thickness=B), bottom, scheme)
    dyn.newton.rtol = 1e-14  # down to the rounding floor (NewtonOptions), for the 1e-10 check
    return dyn


def loaded(kind: str, block, steps: int = 4):
    """A dynamics object after ``steps`` steps under a ramped top traction, and F_0."""
    V = compat.vector_space(block.mesh, 1)
    dyn = make(kind, V, block.facet_tags.find(TAGS["bottom"]))
    F0 = top_traction_vector(V, block.facet_tags, TRACTION, B)
    dyn.loads.append(lambda t, f: f.__iadd__(min(t / T_LOAD, 1.0) * F0))
    for _ in range(steps):
        dyn.step()
    return dyn


def state(dyn) -> dict:
    """Everything a later step or observable reads, copied."""
    out = {name: getattr(dyn, name).x.array.copy() for name in ("u", "v", "a", "du")}
    out.update(t=dyn.t, steps=dyn.steps, f=dyn.f.copy(), f_con=dyn.f_con.copy(), reaction=dyn.reaction.copy(),
               energy=dict(dyn.energy))
    if isinstance(dyn, TissueDynamics):
        out.update(S=dyn._S.copy(), b_ready=dyn._b_ready)
    else:
        out.update(residual=dyn.residual.copy(), inertia=dyn.inertia_alpha.copy(), U=dyn._U_value)
        if hasattr(dyn.tissue, "eps_v"):
            out["eps_v"] = dyn.tissue.eps_v.x.array.copy()
    return out


def assert_same(s0: dict, s1: dict) -> None:
    assert s0.keys() == s1.keys()
    for key, x in s0.items():
        if isinstance(x, dict):
            assert x == s1[key], (key, x, s1[key])
        else:
            assert np.array_equal(np.asarray(x), np.asarray(s1[key])), key  # to 0.0


KINDS = ["kelvin-voigt", "zener", "neo-hookean"]


@pytest.mark.parametrize("kind", KINDS)
def test_solve_static_keeps_the_state(coarse_block, kind):
    dyn, twin = loaded(kind, coarse_block), loaded(kind, coarse_block)
    before = state(dyn)
    assert np.abs(before["v"]).max() > 0 and np.abs(before["a"]).max() > 0
    if "eps_v" in before:
        assert np.abs(before["eps_v"]).max() > 0  # the memory is not trivially zero
    u_static = dyn.solve_static(1.0)
    dyn.solve_static(0.5)  # a second call: from the kept operator
    assert_same(before, state(dyn))
    assert np.abs(u_static - before["u"]).max() > 1e-3 * np.abs(u_static).max()  # not the state itself
    dyn.step()
    twin.step()
    assert_same(state(twin), state(dyn))


def reference_neo_hookean(V, facet_tags, bottom) -> np.ndarray:
    """u of B ∫ P(F):∇w dx = B ∫ t·w ds (top), u = 0 on the bottom, by DOLFINx's Newton."""
    msh = V.mesh
    lam, mu = lame_pair(E, NU)
    uh, w = fem.Function(V), ufl.TestFunction(V)
    F = ufl.Identity(2) + ufl.grad(uh)
    Finv_T = ufl.inv(F).T
    P = mu * (F - Finv_T) + lam * ufl.ln(ufl.det(F)) * Finv_T
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    t = fem.Constant(msh, np.asarray(TRACTION, dtype=compat.ScalarType))
    R = B * ufl.inner(P, ufl.grad(w)) * ufl.dx - B * ufl.inner(t, w) * ds(TAGS["top"])
    bc = fem.dirichletbc(np.zeros(2, dtype=compat.ScalarType), fem.locate_dofs_topological(V, 1, bottom), V)
    problem = dolfinx.fem.petsc.NonlinearProblem(R, uh, bcs=[bc])
    solver = dolfinx.nls.petsc.NewtonSolver(msh.comm, problem)
    solver.rtol, solver.atol, solver.max_it = 1e-14, 1e-13, 30
    solver.convergence_criterion = "incremental"
    n, converged = solver.solve(uh)
    assert converged and n < 30
    return uh.x.array.copy()


def reference_linear(V, facet_tags, bottom) -> np.ndarray:
    """u of B ∫ σ(u):ε(w) dx = B ∫ t·w ds (top) with Hooke's (E, ν), u = 0 on the bottom."""
    msh = V.mesh
    lam, mu = lame_pair(E, NU)
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    t = fem.Constant(msh, np.asarray(TRACTION, dtype=compat.ScalarType))
    bc = fem.dirichletbc(np.zeros(2, dtype=compat.ScalarType), fem.locate_dofs_topological(V, 1, bottom), V)
    uh = fem.Function(V)
    solve_linear(B * ufl.inner(stress(p, lam, mu), ufl.sym(ufl.grad(w))) * ufl.dx,
                 B * ufl.inner(t, w) * ds(TAGS["top"]), [bc], uh)
    return uh.x.array.copy()


@pytest.mark.parametrize("kind", KINDS)
def test_solve_static_equals_an_independent_solve(coarse_block, kind):
    dyn = loaded(kind, coarse_block)  # the Newton starts from this dynamic state
    V, ft = dyn.V, coarse_block.facet_tags
    bottom = ft.find(TAGS["bottom"])
    ref = reference_neo_hookean(V, ft, bottom) if kind == "neo-hookean" else reference_linear(V, ft, bottom)
    u = dyn.solve_static(1.0)
    err = np.linalg.norm(u - ref) / np.linalg.norm(ref)
    print(f"{kind}: |u - u_ref|/|u_ref| = {err:.2e}, max |u| = {np.abs(ref).max():.3e} m, "
          f"Newton residuals {['%.1e' % r for r in dyn.history]}")
    assert err <= 1e-10, err
    if kind == "neo-hookean":  # the comparison can fail: the linear answer is 1e-2 away
        lin = reference_linear(V, ft, bottom)
        assert np.linalg.norm(lin - ref) / np.linalg.norm(ref) > 1e-3


@pytest.mark.parametrize("kind", KINDS)
def test_static_operator_factorized_once(coarse_block, kind):
    dyn = loaded(kind, coarse_block, steps=1)
    n0 = dyn.factorizations
    calls = []
    for t in (1.0, 0.5, 1.0):
        n = dyn.factorizations
        dyn.solve_static(t)
        calls.append((dyn.factorizations - n, len(dyn.history) - 1))
    if kind == "neo-hookean":
        assert all(made == iterations for made, iterations in calls), calls  # one per iteration
        assert all(it >= 3 for _, it in calls), calls  # a real Newton iteration
    else:
        assert [made for made, _ in calls] == [1, 0, 0], calls
        n = dyn.factorizations
        dyn.equilibrate(1.0)
        assert dyn.factorizations == n == n0 + 1


@pytest.mark.parametrize("kind", KINDS)
def test_equilibrate_moves_the_state_there(coarse_block, kind):
    dyn = loaded(kind, coarse_block)
    u = dyn.solve_static(1.0)
    dyn.equilibrate(1.0)
    # the same Newton from the same start: the same iterates (the neo-Hookean one to its
    # rounding floor, so compared to 1e-12)
    np.testing.assert_allclose(dyn.u.x.array, u, rtol=0, atol=1e-12 * np.abs(u).max())
    assert not dyn.v.x.array.any() and not dyn.a.x.array.any() and dyn.t == 1.0
    assert dyn.energy["kinetic"] == 0.0 and dyn.energy["strain"] > 0.0
    # equilibrium: the support holds the load, R = -t W b (the block is 80 mm wide)
    np.testing.assert_allclose(dyn.reaction, -np.asarray(TRACTION) * 0.08 * B, rtol=1e-9)


#: NonlinearDynamics under MPI: 3 steps under the top traction, then the static solution;
#: rank 0 writes u of both by vertex coordinates (sorted), and the reaction.
MPI_SCRIPT = """
import json, sys
import numpy as np, ufl
from mpi4py import MPI
from dolfinx import fem
from needle_dolfinx import compat
from needle_dolfinx.dynamics import NonlinearDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.neo_hookean import NeoHookean
from needle_dolfinx.physics.zener import Zener
comm = MPI.COMM_WORLD
tm = build_tissue_mesh(BlockGeometry(h=0.01), comm=comm)
V = compat.vector_space(tm.mesh, 1)
w = ufl.TestFunction(V)
ds = ufl.Measure("ds", domain=tm.mesh, subdomain_data=tm.facet_tags)
t = fem.Constant(tm.mesh, np.array(%r))
F0 = compat.assemble_vector(fem.form(%r * ufl.inner(t, w) * ds(TAGS["top"]))).array.copy()
tissue = NeoHookean(E=2e4, nu=0.35, thickness=%r) if sys.argv[2] == "neo-hookean" else Zener(thickness=%r)
dyn = NonlinearDynamics(V, tissue, tm.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(0.9, 2e-3))
dyn.loads.append(lambda t, f: f.__iadd__(np.concatenate([F0, np.zeros(f.size - F0.size)])))
for _ in range(3):
    dyn.step()
n = V.dofmap.index_map.size_local
X = V.tabulate_dof_coordinates()[:n, :2]
out = {}
for name, u in (("dynamic", dyn.u.x.array), ("static", dyn.solve_static(1.0))):
    parts = comm.gather((X, u[:2 * n].reshape(-1, 2)), root=0)
    if comm.rank == 0:
        Xa = np.concatenate([p[0] for p in parts]); ua = np.concatenate([p[1] for p in parts])
        order = np.lexsort((Xa[:, 1], Xa[:, 0]))
        out[name] = ua[order].tolist()
dyn.equilibrate(1.0)
if comm.rank == 0:
    out["reaction"] = dyn.reaction.tolist()
    open(sys.argv[1], "w").write(json.dumps(out))
""" % (TRACTION, B, B, B)


@pytest.mark.slow
@pytest.mark.mpi
@pytest.mark.skipif(MPIRUN is None, reason="mpirun not installed")
@pytest.mark.parametrize("kind", ["neo-hookean"] + (["zener"] if FULL else []))
def test_nonlinear_dynamics_under_mpi(tmp_path, kind):
    """Serial and 2 processes: the same dynamic and static states to 1e-10 relative (the
    residual is assembled into a vector that holds the ghost dofs the cells reach)."""
    script = tmp_path / "nl.py"
    script.write_text(MPI_SCRIPT)
    res = {ranks: launch(script, tmp_path / f"{ranks}.json", ranks, kind) for ranks in (1, 2)}
    for name in ("dynamic", "static"):
        a, b = np.array(res[1][name]), np.array(res[2][name])
        assert a.shape == b.shape and np.abs(a).max() > 0
        assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max(), name
    np.testing.assert_allclose(res[2]["reaction"], -np.asarray(TRACTION) * 0.08 * B, rtol=1e-9)

"""Tissue forms given by their residual, advanced by generalized-α with Newton iterations.

More in docs/design.md, "Module notes", `needle_dolfinx.dynamics.nonlinear`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.dynamics.base import Dynamics, NewtonError, NewtonStall, StaticEquilibrium, norms
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import default_kind, factorized_solver
from needle_dolfinx.physics import forms


#: The tangents of :attr:`NewtonOptions.tangent`.
TANGENTS = ("iteration", "step", "initial", "adaptive")

#: A displacement this fraction of the mesh's extent is the coordinates' own rounding
#: (64 machine epsilons).
ROUNDING = 64 * float(np.finfo(float).eps)


@dataclass
class NewtonOptions:
    """Newton iteration controls.

    Attributes:
        rtol: residual tolerance relative to max(|r_0|, |F_ext|) (2-norms over the free dofs).
        atol: absolute residual tolerance, N.
        stol: stop when max|δ| <= stol * max|u_{n+1}| (rounding-limited iterates); Newton
            also stops when the residual stalls below sqrt(rtol) * reference (rounding).
        max_it: iteration cap; raising :class:`NewtonError` when reached.
        tangent: "iteration" (Newton: J at every iterate, quadratic), "step" (modified
            Newton: J once per step), "initial" (J of the reference state, factorized once
            by the constructor: linear convergence, but one factorization per run),
            "adaptive" (modified Newton across steps: the factorization is kept until the
            contraction rate says it is worn, see ``refactor_rate``) or None: "adaptive"
            when a constraint hook (the LCM) is attached, else "iteration" (see the module
            notes).
        lcm_rtol: with the LCM attached, a step whose iteration stalls (stick-slip
            switching) takes its best iterate if that residual is <= lcm_rtol * reference
            (counted in ``NonlinearDynamics.fallbacks``); otherwise NewtonError.
        refactor_rate: "adaptive": an iteration whose residual falls by less than this
            factor (|r_k| > refactor_rate |r_{k-1}|) refactorizes at the iterate (with the
            LCM from k = 2: r_0 lacks the LCM's forces).
        refactor_cost: "adaptive": what a refactorization costs, in iterations (assembling
            J, factorizing, the LCM's Green's columns); the steps' iterations beyond the
            fewest since the last refactorization are summed, and the next step refactorizes
            once they reach it. None: 10 for a 2-component displacement, 100 for 3
            (measured ratios, docs/design.md); a number keeps runs deterministic.
        kept_rtol: "adaptive": the steps' residual tolerance in place of ``rtol`` (a kept
            tangent converges linearly, each decade an iteration; the reference is the
            step's load, the LCM's forces included). None: ``rtol``. The default (the
            scene's ``solver.newton_rtol``) leaves the columns within 1/600 of their
            time-discretization error (docs/design.md, "The step's tolerance").
        anderson: "adaptive": the depth m of the Anderson mixing of the kept tangent's
            fixed-point iteration y ← Φ(y) on the increment before the LCM's correction
            (Φ: the LCM's correction, then the step δ = -J⁻¹ r), from the second iteration
            on one factorization: the kept tangent's error contracts along a few slow
            modes, which the mixing removes (docs/design.md); 0: none. None: 2 for a
            3-component displacement, 0 for 2 (measured: in 2D it saves 0.2-2.5 % of the
            iterations, no more than it costs).
        predict: "adaptive": a step ends without the residual of its last iterate when the
            last contraction rate ρ = |r_k| / |r_{k-1}| (both on the tangent of the last
            correction) predicts it below ``predict`` times the tolerance, ρ |r_k| <=
            predict · kept_rtol · ref: the step's residual is then the kept tangent's linear
            model (R = Y z on the free rows). 0 or None: every iterate's residual is
            assembled and tested.
    """

    rtol: float = 1e-10
    atol: float = 0.0
    stol: float = 1e-13
    max_it: int = 25
    tangent: str | None = None
    lcm_rtol: float = 1e-6
    refactor_rate: float = 0.3
    refactor_cost: float | None = None
    kept_rtol: float | None = 1e-6
    anderson: int | None = None
    predict: float | None = 0.1


@dataclass
class Prescribed:
    """A prescribed displacement component u_c = value(t) on some dofs.

    Attributes:
        component: 0 (x) or 1 (y).
        dofs: local unrolled dof ids (bs * block + component), ghosts included.
        value: a constant, m, or a function of time t -> m.
    """

    component: int
    dofs: np.ndarray
    value: float | Callable[[float], float] = 0.0

    def at(self, t: float) -> float:
        return float(self.value(t)) if callable(self.value) else float(self.value)


def prescribe(V, component: int, facets: np.ndarray | None = None,
              marker: Callable | None = None, value: float | Callable[[float], float] = 0.0) -> Prescribed:
    """A :class:`Prescribed` component on boundary facets or on the vertices where marker(x).

    Args:
        V: the vector P1 space.
        component: 0 (x) or 1 (y).
        facets: facets (dim tdim-1) whose dofs are prescribed.
        marker: alternatively, ``marker(x) -> bool array`` selecting vertices.
        value: constant or t -> value, m.
    """
    msh = V.mesh
    if facets is not None and marker is None:
        dofs = fem.locate_dofs_topological(V.sub(component), msh.topology.dim - 1, facets)
    elif marker is not None and facets is None:
        verts = dmesh.locate_entities(msh, 0, marker)
        dofs = fem.locate_dofs_topological(V.sub(component), 0, verts)
    else:
        raise ValueError("give exactly one of facets and marker")
    return Prescribed(component, np.asarray(dofs, dtype=np.int32), value)


def _least_squares(cols: list, f: np.ndarray, gsum: Callable[[float], float]) -> list | None:
    """γ minimizing |f - Σ_j γ_j cols_j| by the normal equations (``gsum`` sums the
    processes' dot products), or None when they are near singular: the determinant of the
    unit-diagonal Gram matrix below 1e-10 (or not finite). One or two columns in closed form."""
    A = [[gsum(float(a @ b)) for b in cols] for a in cols]
    rhs = [gsum(float(a @ f)) for a in cols]
    if len(cols) == 1:
        return [rhs[0] / A[0][0]] if A[0][0] > 0 and np.isfinite(rhs[0] / A[0][0]) else None
    if len(cols) == 2:
        det = A[0][0] * A[1][1] - A[0][1] * A[1][0]
        if not (np.isfinite(det) and A[0][0] > 0 and A[1][1] > 0 and det > 1e-10 * A[0][0] * A[1][1]):
            return None
        return [(rhs[0] * A[1][1] - rhs[1] * A[0][1]) / det, (rhs[1] * A[0][0] - rhs[0] * A[1][0]) / det]
    G = np.array(A)
    d = np.sqrt(np.abs(np.diag(G)))
    if not (np.isfinite(G).all() and d.all() and np.linalg.det(G / np.outer(d, d)) > 1e-10):
        return None
    return list(np.linalg.solve(G, np.array(rhs)))


class NonlinearDynamics(Dynamics):
    """A tissue form given by its residual, advanced by generalized-α (+ Newton).

    Args:
        V: vector P1 function space of the displacement.
        tissue: a :class:`needle_dolfinx.physics.forms.TissueForm` (or a bilinear tissue).
        fixed_facets: facets held fixed in both components (the bottom); may be empty.
        scheme: generalized-α parameters and Δt.
        solver: kind for :func:`factorized_solver` (None: measured default, PETSc's
            Cholesky on one process). Cholesky kinds are replaced by LU for a nonlinear
            form whose Jacobian is unsymmetric.
        dx: integration measure (default: the whole mesh).
        prescribed: prescribed displacement components.
        newton: Newton controls.
    """

    def __init__(self, V, tissue, fixed_facets: np.ndarray, scheme: GeneralizedAlpha,
                 solver: str | None = None, dx: ufl.Measure | None = None,
                 prescribed: Sequence[Prescribed] = (), newton: NewtonOptions | None = None) -> None:
        super().__init__(V, tissue, fixed_facets, scheme, dx)
        self.linear = bool(tissue.linear)
        self.newton = newton or NewtonOptions()
        #: Newton on ½(J + Jᵀ) (None: when a constraint hook is attached, see module notes).
        self.symmetric_tangent: bool | None = None
        self._AT = None
        msh = V.mesh
        #: the form's Jacobian is symmetric (hyperelastic): Cholesky, never symmetrized
        self._symmetric_form = forms.symmetric_jacobian(tissue)
        if not self.linear and not self._symmetric_form:
            # A nonlinear Jacobian need not be symmetric (the spatial viscosity of the
            # neo-Hookean form is not): LU in place of the (default) Cholesky kinds.
            kind = solver or default_kind(self.comm)
            solver = {"petsc-cholesky": "petsc-lu", "mumps-cholesky": "mumps"}.get(kind, kind)
        self._solver_kind = solver

        imap = V.dofmap.index_map
        self._delta = fem.Function(V, name="delta")
        self._tmpf = fem.Function(V)

        # Boundary conditions: corrections vanish on fixed and prescribed dofs.
        S = compat.ScalarType
        self.prescribed = list(prescribed)
        for p in self.prescribed:
            self.bcs.append(fem.dirichletbc(S(0.0), p.dofs, V.sub(p.component)))
            self.held_dofs = np.union1d(self.held_dofs, p.dofs).astype(np.int32)  # the LCM leaves them
        own = self.fixed_blocks[self.fixed_blocks < imap.size_local]
        self._bottom = [self.bs * own + k for k in range(self.bs)]
        constrained = [self.bs * own + k for k in range(self.bs)]
        constrained += [p.dofs[p.dofs < self.n_owned] for p in self.prescribed]
        self._constrained = np.unique(np.concatenate(constrained)).astype(np.int64)
        self._free = np.ones(self.n_owned, dtype=bool)
        self._free[self._constrained] = False
        self._free_idx = np.flatnonzero(self._free)

        # Forms: residual R(Δu; w) at the α level, its Jacobian, the mass and the energy.
        w, p = ufl.TestFunction(V), ufl.TrialFunction(V)
        self._args = (p, w)
        self.kin = forms.StepKinematics(msh, self.u, self.v, self.a, self.du, scheme, "step")
        # The internal force of the current state (after a step: u, v and the internal
        # variables at t_{n+1}), for the bottom reaction at the time it is stamped with.
        self._kin_state = forms.StepKinematics(msh, self.u, self.v, self.a, self.du, scheme, "state")
        self._dx_fixed = self._near_fixed()
        self._ufl = self._tissue_forms(tissue)
        F = self._ufl["F"]

        # the residual is assembled every iteration: compiled for this CPU (a third less
        # in 3D, docs/design.md); the linear path keeps the plain build (bit for bit)
        def compiled(form: ufl.Form) -> fem.FormMetaClass:
            return fem.form(form) if self.linear else compat.native_form(form)
        # a nonlinear residual assembles the internal force alone: its inertia M a_α is
        # affine in Δu, M x_m + c_M M Δu, a product with M (the mass form's kernel at its
        # quadrature points cost as much as the constitutive one in 2D, docs/design.md)
        self._F = compiled(F if self.linear else self._ufl["F_int"])
        self._Fp = compat.PackedForm(self._F, self.du)
        self._J = fem.form(ufl.derivative(F, self.du, p))
        self._F_state = compiled(self._ufl["F_state"])
        e = self._ufl["U"]
        self._U = compiled(e) if e is not None else None
        # the step's first residual from the committed state (a form without the
        # constitutive kernel), where the tissue writes it (forms.start_force)
        e = self._ufl["F_start"]
        self._F_start = compiled(e) if e is not None else None

        self.A = compat.assemble_matrix(self._J, bcs=self.bcs, diagonal=1.0)
        m_form = self._ufl["M"]
        self._M_form = fem.form(m_form) if m_form is not None else None
        if self._M_form is not None:
            self.M = compat.assemble_matrix(self._M_form)
        else:  # ρ = 0 (quasi-static): UFL folds the form to zero, which cannot be assembled
            self.M = self.A.duplicate()
            self.M.zeroEntries()
            self.M.assemble()
        self.ksp = factorized_solver(self.A, solver)
        self.factorizations = 1
        # J₀: the Jacobian without boundary rows, for the affine residual update (linear).
        self._J0 = compat.assemble_matrix(self._J) if self.linear else None
        self._size: float | None = None  # the mesh's extent (_extent)
        self._b = self.A.createVecRight()
        # the residual vectors are assembled into a ghosted vector (the cells of a rank
        # reach its ghost dofs; the matrix's vectors hold the owned ones only)
        self._r = compat.create_vector(self._F)
        self._tmp = self.A.createVecRight()
        self._rest()

    def _tissue_forms(self, tissue) -> dict:
        forms.attach(tissue, self.V)
        p, w = self._args
        m_form = tissue.mass(p, w, self.dx)
        f_int = forms.internal_force(tissue, self.kin, w, self.dx)
        return {"F": tissue.mass(self.kin.a_alpha, w, self.dx) + f_int, "F_int": f_int,
                "F_start": forms.start_force(tissue, self.kin, w, self.dx),
                "F_state": forms.internal_force(tissue, self._kin_state, w, self._dx_fixed),
                "U": forms.stored_energy(tissue, self.u, self.dx),
                "M": m_form if len(m_form.arguments()) == 2 else None}

    def _rest(self) -> None:
        super()._rest()
        for fn in (self._delta, self._tmpf):  # scratch, overwritten before use; zero as a new one's
            fn.x.array[:] = 0.0
        for vec in (self._b, self._tmp):
            vec.set(0.0)
        with self._r.localForm() as loc:
            loc.set(0.0)
        #: the static forms, compiled on first use (a new tissue's constants: made anew)
        self._static: tuple[forms.StepKinematics, fem.FormMetaClass, fem.FormMetaClass] | None = None
        self.residual = np.zeros(self.n_owned)  # unconstrained residual (support forces on fixed rows)
        self.inertia_alpha = np.zeros(self.n_owned)
        self.newton_iterations = 0  # total over the run
        self.fallbacks = 0  # steps that took their best iterate (see NewtonOptions.lcm_rtol)
        self.predicted = 0  # steps that ended on the contraction rate (NewtonOptions.predict)
        self.history: list[float] = []  # residual norms of the last step (or static solve)
        self._converged_flag = False
        self._worn = False  # "adaptive": refactorize at the start of the next step
        self._fewest, self._excess = 1 << 30, 0  # "adaptive": see _amortize
        self._mva: tuple[np.ndarray, np.ndarray] | None = None  # (M v, M a): _kept_products
        #: the internal variables are those of u (at rest, or committed from it): the
        #: step's first residual may read them (``_F_start``)
        self._committed = True
        self._U_value = self._stored()

    def _revalue(self) -> None:
        self._factorized_again(self.A, self.ksp, self._J, self.bcs)
        self.factorizations = 1
        if self._M_form is not None:
            compat.assemble_matrix_into(self.M, self._M_form)
        self._mva = None
        if self._J0 is not None:
            compat.assemble_matrix_into(self._J0, self._J)
        self._Fp.refresh()  # the packed constants of the new values

    # -- helpers ----------------------------------------------------------------------
    def _near_fixed(self) -> ufl.Measure:
        """dx over the cells that touch a fixed dof (serial, the whole-mesh dx): the rows the
        bottom reaction reads get every contribution, in the same order; else ``self.dx``."""
        dx = self.dx
        if self.comm.size > 1 or dx.subdomain_data() is not None or dx.subdomain_id() != "everywhere":
            return dx
        msh = self.V.mesh
        touches = np.isin(compat.dofmap_array(self.V), self.fixed_blocks).any(axis=1)
        cells = np.flatnonzero(touches).astype(np.int32)
        tags = dmesh.meshtags(msh, msh.topology.dim, cells, np.ones(cells.size, dtype=np.int32))
        return ufl.Measure("dx", domain=msh, subdomain_data=tags, subdomain_id=1, metadata=dx.metadata())

    def _norm(self, r: np.ndarray) -> float:
        """2-norm over the owned free dofs; past the float range inf, without a warning
        (the Newton test then says the residual is not finite, in one line)."""
        x = r.take(self._free_idx)
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.sqrt(self._gsum(float(x @ x))))

    def _assemble(self, form) -> np.ndarray:
        compat.assemble_vector_into(self._r, form)
        return self._r.array.copy()

    def _assemble_packed(self) -> np.ndarray:
        """The residual form with its packed coefficients (:class:`compat.PackedForm`)."""
        self._Fp.assemble_into(self._r)
        return self._r.array.copy()

    def _assemble_start(self) -> np.ndarray:
        """The residual at Δu = 0 from the committed state (``forms.start_force``)."""
        compat.assemble_vector_into(self._r, self._F_start)
        return self._r.array.copy()

    def _product(self, mat: PETSc.Mat, arr: np.ndarray) -> np.ndarray:
        self._tmpf.x.array[:] = arr
        self._tmpf.x.scatter_forward()
        mat.mult(compat.petsc_vec(self._tmpf), self._tmp)
        return self._tmp.array.copy()

    def _kept_products(self) -> tuple[np.ndarray, np.ndarray]:
        """(M v_n, M a_n), owned rows: kept from the last step's generalized-α update (linear
        in Δu, v_n and a_n), fresh products after the state was set otherwise."""
        if self._mva is None:
            self._mva = (self._product(self.M, self.v.x.array), self._product(self.M, self.a.x.array))
        return self._mva

    def _stored(self, committed: bool = False) -> float:
        """The stored energy of the state, J; ``committed``: the form's own value from its
        last commit, if it keeps one (the state is the one just committed)."""
        local = forms.committed_energy(self.tissue) if committed else None
        if local is not None:
            return self._gsum(local)
        if self._U is None:
            return 0.0
        return self._gsum(fem.assemble_scalar(self._U))

    def _solve(self, ksp: PETSc.KSP, rhs: np.ndarray) -> np.ndarray:
        """δ = J⁻¹ rhs with zero rows on the constrained dofs; local array (with ghosts)."""
        b = self._b.array
        b[:] = rhs
        b[self._constrained] = 0.0
        ksp.solve(self._b, compat.petsc_vec(self._delta))
        self._delta.x.scatter_forward()
        return self._delta.x.array

    def _refactor(self, A: PETSc.Mat, form, ksp: PETSc.KSP, tell_lcm: bool, symmetric: bool = False) -> None:
        compat.assemble_matrix_into(A, form, bcs=self.bcs, diagonal=1.0)
        if symmetric:
            # ½(J + Jᵀ): the LCM's local system needs a symmetric A (see the module notes).
            # The boundary rows and columns are identity in both, the pattern is symmetric.
            # (petsc4py: transpose() without an output matrix transposes A in place)
            self._AT = A.transpose(self._AT if self._AT is not None else PETSc.Mat())
            A.axpy(1.0, self._AT, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            A.scale(0.5)
        ksp.setOperators(A)
        ksp.setUp()  # numeric factorization now, so that it is counted here
        self.factorizations += 1
        if tell_lcm:
            self._matrix_changed()

    def _matrix_changed(self) -> None:
        """Tell the LCM that J changed: its columns J⁻¹ e_t and what it built from them
        belong to the old Jacobian."""
        if self.lcm is not None:
            self.lcm.on_matrix_changed()

    def _set_prescribed(self, t: float) -> None:
        """Δu on the prescribed dofs so that u_{n+1} = value(t); zero on the fixed ones."""
        du, u = self.du.x.array, self.u.x.array
        du[:] = 0.0
        for p in self.prescribed:
            du[p.dofs] = p.at(t) - u[p.dofs]
        self.du.x.scatter_forward()

    def _loads(self, t: float) -> np.ndarray:
        return self._apply_loads(t)[:self.n_owned].copy()

    # -- state ------------------------------------------------------------------------
    def set_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None,
                  a: np.ndarray | None = None, t: float | None = None) -> None:
        """Set (u, v, a, t); arrays are local (owned + ghosts). Internal variables stay."""
        self._assign(u, v, a, t)
        self._committed = False  # the internal variables are not those of the new u
        self._mva = None
        self._U_value = self._stored()
        self.energy["strain"] = self._U_value
        self.energy["kinetic"] = 0.5 * self._gsum(self.v.x.array[:self.n_owned] @ self._kept_products()[0])

    def initialize_acceleration(self, t0: float = 0.0) -> None:
        """a_0 = M⁻¹(F(t_0) - F_int(u_0, v_0)); a second factorization (counted)."""
        f = self._loads(t0)
        kin = forms.StepKinematics(self.V.mesh, self.u, self.v, self.a, self.du, self.scheme, "state")
        w, p = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        fint = self._assemble(fem.form(forms.internal_force(self.tissue, kin, w, self.dx)))
        self._solve_constrained(self.tissue.mass(p, w, self.dx), f - fint, self.a, "needle_mass_",
                                zero=self._constrained)
        self._mva = None

    # -- static equilibrium -----------------------------------------------------------
    def _static_forms(self) -> tuple[forms.StepKinematics, fem.FormMetaClass, fem.FormMetaClass]:
        """The kinematics in "static" mode, F_int of u + Δu and its Jacobian (compiled once)."""
        if self._static is None:
            kin = forms.StepKinematics(self.V.mesh, self.u, self.v, self.a, self.du, self.scheme, "static")
            w, p = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
            Fs = forms.internal_force(self.tissue, kin, w, self.dx)
            self._static = (kin, fem.form(Fs), fem.form(ufl.derivative(Fs, self.du, p)))
        return self._static

    def _static_equilibrium(self, t: float) -> StaticEquilibrium:
        """F_int(u + Δu) = F(t), v = a = 0, by Newton on Δu from the current u.

        Prescribed dofs take their values at t; a model with memory takes its relaxed
        response (StepKinematics, mode "static"). Δu is the Newton unknown in ``du``, which
        is given back its value after the solve; nothing is committed. The tangent is
        factorized per iteration (once, and kept, for a linear form), each counted.
        """
        _, Fs, Js = self._static_forms()
        n = self.n_owned
        f = self._loads_at(t)[:n]
        saved = self.du.x.array.copy()
        try:
            self._set_prescribed(t)
            r = self._newton(lambda: self._assemble(Fs) - f, self.du, Js, "static", "needle_static_",
                             self._constrained, self.linear, kind=self._solver_kind, converged=self._converged,
                             max_it=self.newton.max_it, ref=self._norm(f), what=f"static solve at t = {t:g}")
            du = self.du.x.array.copy()
        finally:
            self.newton_iterations += len(self.history) - 1
            self.du.x.array[:] = saved
            self.du.x.scatter_forward()
        reaction = np.array([self._gsum(r[d].sum()) for d in self._bottom])
        return StaticEquilibrium(t, self.u.x.array + du, du, r, reaction, list(self.history))

    def _take_static(self, eq: StaticEquilibrium) -> None:
        kin = self._static_forms()[0]
        self.du.x.array[:] = eq.du
        self.du.x.scatter_forward()
        forms.commit(self.tissue, kin)  # the relaxed internal variables, from (u_n, Δu)
        self.u.x.array[:] += eq.du
        self.u.x.scatter_forward()
        self.v.x.array[:] = 0.0
        self.a.x.array[:] = 0.0
        self.du.x.array[:] = 0.0
        self._mva = None
        self._committed = True
        self.t = eq.t
        self.residual = eq.residual
        self.f_con[:] = 0.0
        self.reaction = eq.reaction
        self._U_value = self._stored(committed=True)
        self.energy["strain"] = self._U_value
        self.energy["kinetic"] = 0.0

    def _amortize(self, its: int, fresh: bool) -> None:
        """"adaptive": refactorize at the next step once the iterations paid beyond the
        fewest a step took since the last refactorization reach ``refactor_cost`` (the
        amortized rule: at most twice the cost of knowing when the tangent would wear)."""
        cost = self.newton.refactor_cost
        if cost is None:
            cost = 10.0 if self.bs == 2 else 100.0
        if fresh:
            self._fewest, self._excess = its, 0
        else:
            self._fewest = min(self._fewest, its)
            self._excess += its - self._fewest
        self._worn = self._excess >= cost

    def _converged(self, res: float, ref: float, delta: np.ndarray, du: np.ndarray, stall: bool = True,
                   rtol: float | None = None) -> bool:
        if not np.isfinite(res):
            raise NewtonError(f"Newton diverged (residual not finite); residual norms {norms(self.history)}")
        rtol = self.newton.rtol if rtol is None else rtol
        if res <= max(self.newton.atol, rtol * ref):
            return True
        # Rounding floor: the total-stress residual cancels terms of the size of the moduli
        # (e.g. μ F - μ F⁻ᵀ at F ≈ I), so it may stall far above rtol * ref for a small
        # load. Newton stalling (no 10 % gain) once below sqrt(rtol) * ref is that floor.
        h = self.history
        if stall and len(h) >= 3 and res <= np.sqrt(self.newton.rtol) * ref and res > 0.9 * h[-2]:
            return True
        # Nothing loads the step (ref = 0: the tissue at rest, the footprint's first touch
        # at zero force): the exact residual is 0, so a stalled one is rounding alone.
        n = self.n_owned
        dmax = self._gmax(float(np.abs(delta[:n]).max(initial=0.0)))
        umax = self._gmax(float(np.abs(self.u.x.array[:n] + du[:n]).max(initial=0.0)))
        # a change below the coordinates' own rounding (the tissue at rest, the footprint's
        # first touch at nN: the residual's rounding floor above rtol of so small a load)
        return dmax <= max(self.newton.stol * umax, ROUNDING * self._extent())

    def _extent(self) -> float:
        """The mesh's largest extent, m (once)."""
        if self._size is None:
            x = self.u.function_space.mesh.geometry.x
            self._size = float(self.comm.allreduce(float(np.ptp(x, axis=0).max()) if x.size else 0.0, op=MPI.MAX))
        return self._size

    def _anderson(self, g: np.ndarray, y: np.ndarray | None, last: list, m: int) -> tuple[np.ndarray, list]:
        """Anderson mixing of depth m (``NewtonOptions.anderson``) on the fixed point
        y = Φ(y): ``g`` = Φ(y) (the step's increment after δ, before the LCM's correction)
        is mixed in place with the last m iterations', g ← g - Σ_j γ_j (g - g_j), γ the
        least-squares solution of Σ_j γ_j (f - f_j) = f, f = g - y (owned free dofs); the
        oldest are dropped while the normal equations are near singular (the determinant
        of their unit-diagonal scaling below 1e-10: the differences nearly dependent).

        Returns:
            (the mixed increment: the next Φ's argument, the history [(f, Φ(y))] to mix
            the next iteration with, newest last).
        """
        if y is None:
            return g.copy(), []
        f = (g - y).take(self._free_idx)
        plain = g.copy()
        hist = list(last)
        while hist:
            gamma = _least_squares([f - fj for fj, _ in hist], f, self._gsum)
            if gamma is not None:
                for gj, (_, g_j) in zip(gamma, hist):
                    g -= gj * (plain - g_j)
                break
            hist.pop(0)
        return g.copy(), (hist + [(f, plain)])[-int(m):]

    def _predicts(self, ref: float, made_on: list, f_add: np.ndarray, lcm: bool, tol: float) -> bool:
        """"adaptive": the iterate just corrected is converged by the contraction rate
        ρ = |r_k| / |r_{k-1}| of the last two residuals (made on the tangent of this
        correction; with the LCM from r_1 on: r_0 lacks its forces): ρ |r_k| <= tol · ref,
        ref with the iterate's LCM forces (``NewtonOptions.predict``)."""
        h = self.history
        if len(h) < (3 if lcm else 2) or not (made_on[-1] == made_on[-2] == self.factorizations):
            return False
        if lcm:
            ref = max(ref, self._norm(f_add + self.f_con))
        return h[-2] > 0 and h[-1] * h[-1] <= tol * ref * h[-2]

    def _gmax(self, x: float) -> float:
        return self.comm.allreduce(x, op=MPI.MAX) if self.comm.size > 1 else x

    # -- one step ---------------------------------------------------------------------
    def step(self) -> None:
        """Advance (u, v, a) and the internal variables from t_n to t_{n+1} = t_n + Δt."""
        s, n = self.scheme, self.n_owned
        t1 = self.t + s.dt
        f_h = self._loads(s.t_alpha(self.t))
        self._set_prescribed(t1)
        du = self.du.x.array
        u, v, a = self.u.x.array, self.v.x.array, self.a.x.array
        du0 = du.copy()
        lcm = self.lcm is not None
        sym = self.symmetric_tangent if self.symmetric_tangent is not None else lcm
        sym = sym and not self._symmetric_form  # a symmetric J needs no ½(J + Jᵀ)
        tangent = self.newton.tangent or ("adaptive" if lcm else "iteration")
        if tangent not in TANGENTS:
            raise ValueError(f"newton.tangent must be one of {', '.join(TANGENTS)}, not {tangent!r}")
        adaptive = tangent == "adaptive" and not self.linear
        rtol = self.newton.kept_rtol if adaptive and self.newton.kept_rtol is not None else self.newton.rtol
        fresh = False  # a tangent assembled within this step
        retried = False  # the last iterate was taken back (see below)
        if adaptive and self._worn:
            self._refactor(self.A, self._J, self.ksp, tell_lcm=True, symmetric=sym)
            fresh, self._worn = True, False
        self._Fp.refresh()  # the state and internal variables of t_n, packed once a step
        # R(Δu_0) - F_ext, unconstrained rows; at Δu_0 = 0 from the committed state
        moved = bool(self.prescribed) and bool(du.any())  # Δu_0 ≠ 0
        start = self._F_start is not None and self._committed and not moved
        r = (self._assemble_start() if start else self._assemble_packed()) - f_h
        m_v, m_a = self._kept_products()
        m_du = None  # M Δu at the current iterate, once computed
        if not self.linear:  # the inertia M a_α = M x_m + c_M M Δu (see the constructor)
            m_x = s.known_parts(m_v, m_a)[0]
            c_m = s.matrix_coefficients[0]
            if moved:
                m_du = self._product(self.M, du)
                r += m_x + c_m * m_du
            else:
                r += m_x
        f_add = np.zeros(n)
        self.f_con[:] = 0.0
        self.history = [self._norm(r)]
        ref = max(self.history[0], self._norm(f_h))
        best = None
        self._converged_flag = False
        depth = self.newton.anderson if self.newton.anderson is not None else (2 if self.bs == 3 else 0)
        mix = adaptive and depth > 0
        y_in = None  # Anderson: the increment the LCM corrected last (Φ's argument)
        mixing: list = []  # Anderson: [(f, Φ(y))] of the last iterations
        mixed_on = self.factorizations  # the factorization Φ was mixed on
        made_on = [self.factorizations]  # the factorization each residual of history was made on
        predict = self.newton.predict if adaptive and self.newton.predict else 0.0
        for it in range(1 if self.linear else self.newton.max_it):
            if not self.linear and (tangent == "iteration" or (tangent == "step" and it == 0)):
                # J at the current iterate (Newton) or at the step's start (modified
                # Newton); the LCM's Green's columns follow it. "initial" keeps the
                # constructor's J (the reference state's: symmetric, the linear one).
                self._refactor(self.A, self._J, self.ksp, tell_lcm=True, symmetric=sym)
            elif (adaptive and not retried and it >= (2 if lcm else 1)
                  and self.history[-1] > self.newton.refactor_rate * self.history[-2]):
                # the kept tangent has worn (or the step is far from it: then this is
                # Newton's iteration): J at this iterate, kept for the steps after. With
                # the LCM the first fall is no rate: r_0 lacks the LCM's forces.
                self._refactor(self.A, self._J, self.ksp, tell_lcm=True, symmetric=sym)
                fresh = True
            retried = False
            delta = self._solve(self.ksp, -r)
            du_it = du.copy() if adaptive or (lcm and not self.linear) else du
            back = (r, f_add.copy(), self.f_con.copy(), y_in) if adaptive else None
            du += delta
            m_du = None
            if mix:
                if mixed_on != self.factorizations:
                    mixing, mixed_on = [], self.factorizations  # a new tangent: a new map Φ
                y_in, mixing = self._anderson(du, y_in, mixing, depth)
            self.du.x.scatter_forward()
            if self.lcm is not None:
                loads = self.lcm.correct(du, u)
                fa, fc = loads.dense(n) if loads is not None else (None, None)
                self.du.x.scatter_forward()
                f_add = fa if fa is not None else np.zeros(n)
                self.f_con[:] = fc if fc is not None else 0.0
            if predict and self._predicts(ref, made_on, f_add, lcm, rtol * predict):
                # the contraction rate says this iterate is converged: the linear model of
                # the kept tangent gives its residual, R = Y z on the free rows (the fixed
                # rows keep the last iterate's reaction)
                self.history.append(self.history[-1] ** 2 / self.history[-2])
                self.newton_iterations += 1
                r = np.where(self._free, f_add + self.f_con, r)
                self.predicted += 1
                self._converged_flag = True
                break
            if self.linear:
                # Affine residual: R(Δu) = R(Δu_0) + J₀ (Δu - Δu_0), no second assembly.
                r = r + self._product(self._J0, du - du0)
            else:
                self._Fp.update()  # Δu alone changed
                m_du = self._product(self.M, du)
                r = self._assemble_packed() + m_x + c_m * m_du - f_h
            res = r - f_add - self.f_con
            self.history.append(self._norm(res))
            made_on.append(self.factorizations)
            grew = not self.history[-1] <= self.history[-2]
            if adaptive and not fresh and grew and (it >= 1 or not lcm or not np.isfinite(self.history[-1])):
                # the kept tangent took the iterate away (or to values not finite): back to
                # the last iterate, and on from there with its own J (a finite r_1 above r_0
                # is no sign of it with the LCM: r_0 lacks the LCM's forces)
                assert back is not None
                self.history.pop()
                made_on.pop()
                du[:] = du_it
                m_du = None
                self.du.x.scatter_forward()
                r, f_add, self.f_con[:], y_in = back
                mixing = []
                self._refactor(self.A, self._J, self.ksp, tell_lcm=True, symmetric=sym)
                fresh = retried = True
                continue
            # With the LCM its forces are loads as well: they join the reference of rtol,
            # and the step test takes the iterate's whole change (Newton's δ and the LCM's
            # correction). At the first step in contact the tissue is at rest, r_0 = 0 and
            # δ = 0: only the LCM's correction moves the iterate.
            if lcm and not self.linear:
                ref = max(ref, self._norm(f_add + self.f_con))
            self.newton_iterations += 1
            change = du - du_it if (lcm and not self.linear) or mix else delta
            # a kept tangent converges linearly: its slow iterations are no rounding floor
            if self.linear or self._converged(self.history[-1], ref, change, du, stall=fresh or not adaptive,
                                                    rtol=rtol):
                self._converged_flag = True
                break
            if lcm:
                assert self.lcm is not None
                if best is None or self.history[-1] < best[0]:
                    best = (self.history[-1], it, du.copy(), r.copy(), f_add.copy(), self.f_con.copy(),
                            self.lcm.snapshot())
                elif it - best[1] >= 6 and (fresh or not adaptive):
                    break  # no progress for 6 iterations: stick-slip switching (see below)
                elif it - best[1] >= 3 and adaptive and not fresh:
                    self._refactor(self.A, self._J, self.ksp, tell_lcm=True, symmetric=sym)
                    fresh = True
        if not self.linear and not self._converged_flag:
            # With the LCM, a region on the stick-slip threshold can switch at every
            # iteration (the local system re-decides it from the current iterate) and stall
            # Newton. Then take the best iterate if its residual is below lcm_rtol * ref.
            if best is None or best[0] > self.newton.lcm_rtol * ref:
                raise NewtonStall(f"step {self.steps + 1} (t = {t1:.6g} s): Newton did not converge in "
                                  f"{len(self.history) - 1} iterations; residual norms {norms(self.history)}")
            _, _, du_b, r, f_add, f_con, fr = best
            du[:] = du_b
            m_du = None
            self.du.x.scatter_forward()
            self.f_con[:] = f_con
            assert self.lcm is not None  # best is only kept with the LCM
            self.lcm.restore(fr)
            self.fallbacks += 1

        if adaptive:
            self._amortize(len(self.history) - 1, fresh)
        # The unconstrained residual at the α level (reaction_on reads its fixed rows).
        self.f[:n] += f_add
        self.residual = r - f_add - self.f_con
        v_new, a_new = s.update(du, v, a)
        # M v_{n+1}, M a_{n+1} by the same linear update of M Δu, M v_n, M a_n: no products
        if m_du is None:
            m_du = self._product(self.M, du)
        m_v1, m_a1 = s.update(m_du, m_v, m_a)
        self.inertia_alpha = s.mid(m_a1, m_a, s.alpha_m)
        f_int = r + f_h - self.inertia_alpha  # F_int,α = R - M a_α (unconstrained)
        duo = du[:n]
        work = self._gsum(duo @ (self.f[:n] + self.f_con))  # the rows' reactions too (a beam's targets move)
        internal = self._gsum(duo @ f_int)

        forms.commit(self.tissue, self.kin)  # internal variables, from (u_n, Δu) before u is updated
        self._committed = True
        u[:] += du
        v[:] = v_new
        a[:] = a_new
        for fn in (self.u, self.v, self.a):
            fn.x.scatter_forward()
        du[:] = 0.0
        # Bottom reaction at t_{n+1}: the fixed rows of M a + F_int - f at the new state
        # (the α-level residual lags it by α_f Δt).
        self._mva = (m_v1, m_a1)
        r_new = self._assemble(self._F_state) + m_a1 - self.f[:n]
        self.reaction = np.array([self._gsum(r_new[d].sum()) for d in self._bottom])
        U_new = self._stored(committed=True)
        self.energy["external_work"] += work
        self.energy["dissipated"] += internal - (U_new - self._U_value)
        self._U_value = U_new
        self.energy["strain"] = U_new
        self.energy["kinetic"] = 0.5 * self._gsum(v[:n] @ m_v1)
        self.t = t1
        self.steps += 1

    def take_back(self) -> None:
        """Undo a step that raised: its iterate Δu back to zero (u, v, a and the internal
        variables change only when a step converges), so that the step can be tried again."""
        self.du.x.array[:] = 0.0

    def reaction_on(self, dofs: np.ndarray) -> float:
        """Sum of the unconstrained residual over local unrolled dofs (owned ones counted):
        the force the support exerts on the tissue there, N, at the α level."""
        dofs = np.asarray(dofs)
        return self._gsum(float(self.residual[dofs[dofs < self.n_owned]].sum()))


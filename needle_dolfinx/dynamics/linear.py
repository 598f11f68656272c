"""Linear tissue forms: matrices assembled once, one factorized solve per step.

More in docs/design.md, "Module notes", `needle_dolfinx.dynamics.linear`.
"""
from __future__ import annotations

import time
from typing import Sequence

import numpy as np
import ufl
from mpi4py import MPI
from scipy.linalg.blas import daxpy as axpy

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.dynamics.base import Dynamics, StaticEquilibrium
from needle_dolfinx.numerics import kernels
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.products import RowProduct, SparseProduct
from needle_dolfinx.numerics.solvers import cholesky_halves, factorized_solver, is_direct
from needle_dolfinx.physics import forms
from needle_dolfinx.physics.tissue import TissueModel
from needle_dolfinx.physics.forms import has_residual_form

__all__ = ["TissueDynamics"]

#: Rows of the carried products ``TissueDynamics._S``: M v, M a, C v, C a, K u at t_n, then
#: the increment's M Δu, C Δu, K Δu.
MV, MA, CV, CA, KU, MDU, CDU, KDU = range(8)


class TissueDynamics(Dynamics):
    """Kelvin-Voigt (or any linear :class:`TissueModel`) tissue advanced by generalized-α.

    Args:
        V: vector function space of the displacement.
        tissue: tissue forms.
        fixed_facets: facets (dim tdim-1) held fixed (the bottom).
        scheme: generalized-α parameters and Δt.
        solver: kind for :func:`factorized_solver` (None: measured default).
        dx: integration measure (default: the whole mesh).
        fused: take the fused fast path (default); False: the reference step, the same
            step to round-off, as the formulas read (see the module notes).
        held: (component, local unrolled dofs) pairs held at zero (u_r on the axis of an
            axisymmetric model), :class:`Dynamics`.
    """

    def __init__(self, V, tissue: TissueModel, fixed_facets: np.ndarray, scheme: GeneralizedAlpha,
                 solver: str | None = None, dx: ufl.Measure | None = None, fused: bool = True,
                 held: Sequence[tuple[int, np.ndarray]] = ()) -> None:
        if not tissue.linear or has_residual_form(tissue):
            raise TypeError(f"TissueDynamics takes bilinear forms; {type(tissue).__name__} is given by its "
                            f"residual: use NonlinearDynamics (or nd.dynamics_for, which chooses)")
        msh = V.mesh
        dx = dx or ufl.dx(domain=msh)
        # the forms first, before any collective call: a form that raises on one rank then
        # leaves the others in a collective that holds them (the runner's agreement)
        self._args = (ufl.TrialFunction(V), ufl.TestFunction(V), dx)
        ufl_forms = self._tissue_forms(tissue)
        super().__init__(V, tissue, fixed_facets, scheme, dx, held)
        self.forms = ufl_forms
        self._ufl = dict(ufl_forms)
        self.fused = fused

        # Unconstrained matrices, for the products; the effective one carries the bcs.
        self._compiled = {k: fem.form(self.forms[k]) for k in "MCK"}
        self.M, self.C, self.K = (compat.assemble_matrix(self._compiled[k]) for k in "MCK")
        cm, cc, ck = scheme.matrix_coefficients
        S = compat.ScalarType
        a_eff = (fem.Constant(msh, S(cm)) * self.forms["M"] + fem.Constant(msh, S(cc)) * self.forms["C"]
                 + fem.Constant(msh, S(ck)) * self.forms["K"])
        self._a_eff = fem.form(a_eff)
        self.A = compat.assemble_matrix(self._a_eff, bcs=self.bcs, diagonal=1.0)
        coords = V.tabulate_dof_coordinates()[:V.dofmap.index_map.size_local, :self.bs]
        self.ksp = factorized_solver(self.A, solver, coords=coords)

        self._b = self.A.createVecRight()
        self._none = np.zeros(0)
        self._y = self.A.createVecRight()  # the forward half F b, with halves
        self._y_arr, self._b_arr = self._y.array, self._b.array  # views, made once
        # rows M a, C v, K u of the carried products on the fixed dofs, weighted at t_{n+1}:
        # the reaction is stamped t_{n+1}, so it comes from the state there (the α-level
        # residual lags it by α_f Δt; nothing in the step needs that one)
        self._w_new = np.ones(3)
        self._w_old = np.zeros(3)

        # Coefficients of x_M, x_C in (v_n, a_n) and of the updates in (Δu, v_n, a_n):
        # the formulas are linear, so evaluating them on unit inputs gives them.
        self._xcoef = (scheme.known_parts(1.0, 0.0), scheme.known_parts(0.0, 1.0))
        self._ucoef = (scheme.update(1.0, 0.0, 0.0), scheme.update(0.0, 1.0, 0.0),
                       scheme.update(0.0, 0.0, 1.0))
        (xm_v, xc_v), (xm_a, xc_a) = self._xcoef
        # M x_M + C x_C + K u_n = Σ w_j S_j (rows 0-4 of S)
        self._w_rhs = np.array([xm_v, xm_a, xc_v, xc_a, 1.0])
        (uv, ua), (vv, va), (av, aa) = self._ucoef
        self._c_newmark = np.array([uv, ua, vv, va, av, aa, scheme.dt * (1.0 - scheme.gamma),
                                    scheme.dt * scheme.gamma])
        self._values()
        self._rest()

    def _tissue_forms(self, tissue) -> dict:
        p, w, dx = self._args
        return {"M": tissue.mass(p, w, dx), "C": tissue.damping(p, w, dx), "K": tissue.stiffness(p, w, dx)}

    def _values(self) -> None:
        """What the matrices' values give: the halves of the factorization, the products,
        whether C = κ K, the product the solve gives."""
        self.factorizations = 1
        #: the halves of the factorization (serial PETSc Cholesky), or None
        self.halves = cholesky_halves(self.ksp)
        self._prod = {k: SparseProduct(X, bs=self.bs) for k, X in (("M", self.M), ("K", self.K), ("C", self.C))}
        self._c_ratio = self._proportional_damping(forms.damping_ratio(self.tissue))
        # The product that the solve gives (K if C = κ K, else C), on the free rows; its
        # fixed rows (the bottom reaction needs them) by a product of those rows only.
        self._given = None
        if is_direct(self.ksp) and self.comm.size == 1:
            name = "K" if self._c_ratio is not None else "C"
            self._given = (name, RowProduct(self.K if name == "K" else self.C, self._fixed_dofs))

    def _revalue(self) -> None:
        for k, X in zip("MCK", (self.M, self.C, self.K)):
            compat.assemble_matrix_into(X, self._compiled[k])
        self._factorized_again(self.A, self.ksp, self._a_eff, self.bcs)
        self._values()

    def _rest(self) -> None:
        super()._rest()
        self._b_arr[:] = 0.0
        self._y_arr[:] = 0.0
        # Carried products and the increment's: rows Mv, Ma, Cv, Ca, Ku | M Δu, C Δu, K Δu
        # of one array, updated in place (each entry depends on its own column only).
        self._S = np.zeros((8, self.n_owned))
        self._f_idx = np.zeros(0, dtype=np.int64)  # where the local forces went into f
        self._con_idx = np.zeros(0, dtype=np.int64)
        self._loads = None
        self._on_fixed = self._none
        #: Wall time per part of :meth:`step`, s: right-hand side (loads included), the
        #: factorized solve, the local system (constraints, implicit friction), updates.
        self.timings = {"rhs": 0.0, "solve": 0.0, "local": 0.0, "update": 0.0}
        self._refresh_products()

    def _proportional_damping(self, kappa: float | None) -> float | None:
        """κ if C = κ K holds for the assembled matrices (checked once), else None."""
        if kappa is None:
            return None
        D = self.C.duplicate(copy=True)
        D.axpy(-kappa, self.K)
        return kappa if D.norm() <= 1e-12 * max(kappa * self.K.norm(), 1e-300) else None

    # -- products -------------------------------------------------------------------
    Mv = property(lambda self: self._S[0])
    Ma = property(lambda self: self._S[1])
    Cv = property(lambda self: self._S[2])
    Ca = property(lambda self: self._S[3])
    Ku = property(lambda self: self._S[4])
    _MdU = property(lambda self: self._S[5])
    _CdU = property(lambda self: self._S[6])
    _KdU = property(lambda self: self._S[7])

    def _refresh_products(self) -> None:
        """Recompute the carried products from the state (after any external change)."""
        self._b_ready = False
        for row, (name, fn) in enumerate((("M", self.v), ("M", self.a), ("C", self.v), ("C", self.a),
                                          ("K", self.u))):
            self._prod[name](fn.x.array, self._S[row])

    def set_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None,
                  a: np.ndarray | None = None, t: float | None = None) -> None:
        """Set (u, v, a, t); arrays are local (owned + ghosts)."""
        self._assign(u, v, a, t)
        self._refresh_products()

    def initialize_acceleration(self, t0: float = 0.0) -> None:
        """a_0 = M^{-1}(F(t_0) - C v_0 - K u_0): needed when the loads jump at t_0.

        Factorizes the constrained mass matrix once (a second factorization, counted).
        """
        f = self._apply_loads(t0)
        self._solve_constrained(self.forms["M"], f[:self.n_owned] - self.Cv - self.Ku, self.a,
                                "needle_mass_")
        self._prod["M"](self.a.x.array, self.Ma)
        self._prod["C"](self.a.x.array, self.Ca)
        self._b_ready = False

    def _static_equilibrium(self, t: float) -> StaticEquilibrium:
        """K u = F(t) (eq. 4 without inertia and viscosity) by :meth:`Dynamics._newton`:
        one solve with the constrained stiffness, factorized on first use and kept."""
        n = self.n_owned
        f = self._loads_at(t)[:n]
        x = fem.Function(self.V)
        Kx = np.zeros(n)

        def residual() -> np.ndarray:
            self._prod["K"](x.x.array, Kx)
            return Kx - f

        r = self._newton(residual, x, self.forms["K"], "static", "needle_static_", self._zero_dofs, linear=True)
        reaction = np.array([self._gsum(v) for v in self._by_direction(r[self._fixed_dofs])])
        u = x.x.array.copy()
        return StaticEquilibrium(t, u, u - self.u.x.array, r, reaction, list(self.history))

    def _take_static(self, eq: StaticEquilibrium) -> None:
        self.u.x.array[:] = eq.u
        self.v.x.array[:] = 0.0
        self.a.x.array[:] = 0.0
        self.set_state(t=eq.t)
        self.reaction = eq.reaction
        n = self.n_owned
        self.energy["kinetic"] = 0.0
        self.energy["strain"] = 0.5 * self._gsum(float(self.u.x.array[:n] @ self.Ku))

    # -- one step -------------------------------------------------------------------
    def _solve_and_correct(self, u: np.ndarray) -> float:
        """Δu from the right-hand side in ``_b``, corrected by the constraint; the time it took, s.

        Sets ``f_con`` and adds the constraint's extra loads to ``f``. With the halves the
        constraint corrects y = F b, then Δu = F^T y; otherwise it corrects Δu = A^{-1} b.
        """
        clock = time.perf_counter
        self.f_con[self._con_idx] = 0.0  # only where the last step put forces
        self._loads = None
        # The halves only where the local system corrects the forward half: apart, the two
        # sweeps cost 1.1-1.3 times the one solve (PETSc's MatSolve)
        active = self.lcm is not None and self.lcm.active
        halves = self.halves if active else None
        if halves is not None:
            halves.forward(self._b, self._y)
            x = self._y_arr
        else:
            self.ksp.solve(self._b, compat.petsc_vec(self.du))
            self.du.x.scatter_forward()
            x = self.du.x.array
        t0 = clock()
        if self.lcm is not None:
            loads = self.lcm.correct(x, u)
            if loads is not None:
                if loads.friction is not None:
                    self.f[loads.idx] += loads.friction  # idx has no repeats
                    self._f_idx = loads.idx
                if loads.constraint is not None:
                    self.f_con[loads.idx] = loads.constraint
                    self._con_idx = loads.idx
                self._loads = loads
        t_local = clock() - t0
        if halves is not None:
            halves.backward(self._y, compat.petsc_vec(self.du))
            self.du.x.scatter_forward()
        return t_local

    def _update(self, u: np.ndarray, v: np.ndarray, a: np.ndarray, du: np.ndarray) -> np.ndarray:
        """(u, v, a) and the carried products to t_{n+1}; the energies' dot products.

        The increment's products M Δu, C Δu, K Δu are made first; with an exact solve one of
        them comes from A Δu = b + (loads the constraint added) on the free rows, with
        A = c_M M + c_C C + c_K K. Then the Newmark update (:func:`kernels.newmark`).
        Returns the sums of :func:`kernels.newmark_numpy`.
        """
        f = self.f
        S = self._S
        MdU, CdU, KdU = S[5], S[6], S[7]
        self._on_fixed = self._none
        if self._given is None:
            self._prod["M"](du, MdU)
            self._prod["K"](du, KdU)
            if self._c_ratio is not None:  # C = κ K (Kelvin-Voigt, ν_vis = ν) saves one
                np.multiply(KdU, self._c_ratio, out=CdU)
            else:
                self._prod["C"](du, CdU)
            return kernels.newmark(u, v, a, du, f, S, self._c_newmark)
        cm, cc, ck = self.scheme.matrix_coefficients
        fixed = self._fixed_dofs
        r = self._b_arr  # the solve is done with it
        if self._loads is not None:
            for vals in (self._loads.friction, self._loads.constraint):
                if vals is not None:
                    r[self._loads.idx] += vals
        name, rows = self._given
        on_fixed = rows(du)  # the given product on the fixed rows, where r is not A Δu
        if name == "K":
            kappa = self._c_ratio
            assert kappa is not None  # the solve gives K Δu only when C = κ K
            scale = 1.0 / (ck + cc * kappa)
            sums = kernels.newmark_given_k(self._prod["M"], u, v, a, du, f, r, S,
                                           self._c_newmark, cm, scale, kappa, self._w_rhs)
            if sums is not None:  # one pass did it all but the fixed rows of C v, C a, K u
                self._on_fixed = on_fixed  # (kernels.bottom_reaction completes them)
                self._b_ready = True  # and the next rhs but its loads and fixed rows
                return sums
            kernels.increments(self._prod["M"], du, r, cm, scale, 7, kappa, S)
            KdU[fixed] = on_fixed
            CdU[fixed] = kappa * on_fixed
        else:
            self._prod["K"](du, KdU)
            axpy(KdU, r, a=-ck)
            kernels.increments(self._prod["M"], du, r, cm, 1.0 / cc, 6, -1.0, S)
            CdU[fixed] = on_fixed
        return kernels.newmark(u, v, a, du, f, S, self._c_newmark)

    def _record(self, local: np.ndarray) -> None:
        """Sum a step's (reaction components, work, dissipation, kinetic, strain) over the
        processes: the bottom reaction and the energies of the new state."""
        if self.comm.size > 1:
            local = self.comm.allreduce(local, op=MPI.SUM)
        self.reaction = local[:self.bs]
        work, diss, kin, strain = local[self.bs:]
        self.energy["external_work"] += work
        self.energy["dissipated"] += diss
        self.energy["kinetic"] = kin
        self.energy["strain"] = strain

    def step(self) -> None:
        """Advance (u, v, a) from t_n to t_{n+1} = t_n + Δt (the fused fast path)."""
        if not self.fused:
            return self._step_reference()
        s = self.scheme
        t_alpha = s.t_alpha(self.t)
        u, v, a = self.u.x.array, self.v.x.array, self.a.x.array
        clock = time.perf_counter
        t0 = clock()

        if self.loads:
            self.f[:] = 0.0
            for hook in self.loads:
                hook(t_alpha, self.f)
            f_known = self.f
        else:  # no load hooks: f is zero but where the local forces went last step
            self.f[self._f_idx] = 0.0
            f_known = self._none  # (the rhs skips it; the local forces are added after it)

        # rhs = F_α - M x_M - C x_C - K u_n with x_M, x_C linear in (v_n, a_n): one pass, or
        # none if the last update left -M x_M - C x_C - K u_n in b
        b = self._b_arr
        if self._b_ready:
            if f_known.size:
                b += f_known[:b.size]
            b[self._zero_dofs] = 0.0
        else:
            kernels.rhs(b, f_known, self._S, self._w_rhs, self._zero_dofs)
        self._b_ready = False
        t1 = clock()
        t_local = self._solve_and_correct(u)
        t2 = clock()
        # Newmark updates of (u, v, a) and of the carried products, all linear in
        # (Δu, v_n, a_n), with the energies' dot products.
        fixed = self._fixed_dofs
        old = self._S[1:5, fixed]  # M a_n, C v_n, C a_n, K u_n on the fixed rows (a copy)
        work, diss_old, diss_new, kin, strain = self._update(u, v, a, self.du.x.array)
        if self._con_idx.size:  # the rows' reactions work where their targets move (a beam's)
            idx = self._con_idx
            work += float(self.du.x.array[idx] @ self.f_con[idx])

        # Bottom reaction at t_{n+1}: the fixed rows of M a + C v + K u - f (loads on those
        # rows as the step's), the force the support exerts on the tissue (N).
        sums = list(kernels.bottom_reaction(self._S, old, fixed, self._on_fixed, self._c_newmark,
                                            self._c_ratio or 0.0, self._w_new, self._w_old, self.f,
                                            self.f_con, self.bs))

        # Energies; with ρ∞ = 1 (trapezoidal) the balance W = K + U + D holds exactly,
        # since Δu = Δt (v_n + v_{n+1})/2.
        local = np.array(sums + [work, 0.5 * (diss_old + diss_new), 0.5 * kin, 0.5 * strain])
        self._record(local)
        t4 = clock()
        tm = self.timings
        tm["rhs"] += t1 - t0
        tm["solve"] += t2 - t1 - t_local
        tm["local"] += t_local
        tm["update"] += t4 - t2
        self.t += s.dt
        self.steps += 1

    def _step_reference(self) -> None:
        """The step as the formulas read: the same step as :meth:`step` to round-off.

        rhs b = F_α - M x_M - C x_C - K u_n (eq. 6 at the generalized-α levels), the
        factorized solve with the LCM's correction, :meth:`GeneralizedAlpha.update`, and the
        products, energies and bottom reaction of the new state from the matrices.
        """
        s, n, fixed = self.scheme, self.n_owned, self._fixed_dofs
        u, v, a = self.u.x.array, self.v.x.array, self.a.x.array
        prod = self._prod
        f = self._apply_loads(s.t_alpha(self.t))
        x_m, x_c = s.known_parts(v, a)
        Mx, Cx = np.zeros(n), np.zeros(n)
        prod["M"](x_m, Mx)
        prod["C"](x_c, Cx)
        b = self._b_arr
        b[:] = f[:n] - Mx - Cx - self.Ku
        b[self._zero_dofs] = 0.0
        self._solve_and_correct(u)
        du = self.du.x.array
        v_new, a_new = s.update(du, v, a)
        Cv_old = self.Cv.copy()
        old = self._S[[MA, CV, KU]][:, fixed]  # M a_n, C v_n, K u_n on the fixed rows
        u += du
        v[:] = v_new
        a[:] = a_new
        for fn in (self.u, self.v, self.a):
            fn.x.scatter_forward()
        self._refresh_products()
        # the support's force: the unconstrained residual of the fixed rows at the α level
        new = self._S[[MA, CV, KU]][:, fixed]
        resid = self._w_new @ new + self._w_old @ old - f[fixed] - self.f_con[fixed]
        duo = du[:n]
        local = np.concatenate([self._by_direction(resid),
                                [duo @ (f[:n] + self.f_con), 0.5 * (duo @ Cv_old + duo @ self.Cv),
                                 0.5 * (v[:n] @ self.Mv), 0.5 * (u[:n] @ self.Ku)]])
        self._record(local)
        self.t += s.dt
        self.steps += 1

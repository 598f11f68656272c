"""What every tissue integrator shares: state, Dirichlet conditions, loads, energies.

More in docs/design.md, "Module notes", `needle_dolfinx.dynamics.base`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.numerics import kernels
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import CholeskyHalves, factorized_solver, is_direct

compat.silence_jit()  # the JIT's INFO lines are noise to whoever builds an integrator

__all__ = ["LoadHook", "LCMHook", "Dynamics", "NewtonError", "NewtonStall", "StaticEquilibrium", "norms"]

#: A load hook: ``hook(t_alpha, f)`` adds nodal forces (N) into the owned entries of the
#: local array ``f`` (owned dofs then ghosts, unrolled: dof = 2*block + component).
LoadHook = Callable[[float, np.ndarray], None]


class NewtonError(RuntimeError):
    """Newton's iteration did not converge; the message gives the residual history."""


class NewtonStall(NewtonError):
    """Newton's residual stopped falling short of the tolerance (finite throughout): with
    the LCM, a region of the shaft switching between stick and slip at every iteration."""


def norms(history: list[float]) -> str:
    """A residual history for a message, three digits a norm."""
    return "[" + ", ".join(f"{h:.3g}" for h in history) + "]"


@dataclass
class StaticEquilibrium:
    """A static equilibrium F_int(u) = F(t) (v = a = 0), computed beside the state.

    Attributes:
        t: the time of the loads (and prescribed values), s.
        u: displacement, local array (owned + ghosts), m.
        du: u minus the state's displacement when it was solved, local array, m.
        residual: F_int(u) - F(t) on the owned dofs, unconstrained (the support forces on
            the fixed rows), N.
        reaction: the force the support exerts on the tissue, (bs,), N.
        history: 2-norms of the residual over the free dofs, one per Newton iterate.
    """

    t: float
    u: np.ndarray
    du: np.ndarray
    residual: np.ndarray
    reaction: np.ndarray
    history: list[float]


class LCMHook(Protocol):
    """The face of the local constraint method as an integrator sees it.

    Implemented by :class:`needle_dolfinx.lcm.local_system.LocalSystem`.
    """

    @property
    def active(self) -> bool:
        """Whether :meth:`correct` changes the increment this step."""

    def correct(self, du: np.ndarray, u: np.ndarray):
        """Turn the unconstrained increment into the corrected one, in place.

        Returns None or a :class:`needle_dolfinx.lcm.local_system.LocalLoads`: forces in N
        on a few owned dofs; its ``friction`` counts as external (work, reaction), its
        ``constraint`` as a reaction.
        """

    def on_matrix_changed(self) -> None:
        """The factorized matrix changed (a new Newton tangent): columns are stale."""

    def snapshot(self) -> object:
        """What :meth:`correct` last decided (friction results, multipliers)."""

    def restore(self, snap: object) -> None:
        """Go back to a :meth:`snapshot` (Newton takes an earlier iterate)."""


class Dynamics:
    """Base of the generalized-α integrators of the tissue.

    Attributes:
        V: the vector P1 space; ``u, v, a, du`` its Functions (state at ``t``, increment).
        tissue: the tissue forms.
        scheme: generalized-α parameters and Δt.
        fixed_blocks: blocks held fixed (the bottom), local indices.
        bcs: the Dirichlet conditions (zero increments on the fixed blocks and the held
            components: ``held``, (component, local unrolled dofs) pairs with u_c = 0,
            e.g. u_r on the axis of an axisymmetric model; they add nothing to ``reaction``).
        n_owned, bs: owned unrolled dofs, block size.
        loads: explicit load hooks, evaluated at t_{n+1-α_f}.
        lcm: the LCM hook solved with each step (:class:`LCMHook`), or None.
        halves: the halves of the factorization when the step works on them, else None.
        f: F_ext at t_{n+1-α_f} (local, owned + ghosts); ``f_con``: the constraint forces.
        energy: kinetic, strain, dissipated energy and external work, J.
        reaction: the force the support exerts on the tissue, (bs,), N.
        t, steps, factorizations: the clock, solved steps, factorizations made.
        history: residual norms of the last Newton iteration (a step of
            NonlinearDynamics, or a static solve); a diagnostic, not part of the state.
        ksp: the step's solver (made by the integrator).
    """

    ksp: PETSc.KSP

    def __init__(self, V, tissue, fixed_facets: np.ndarray, scheme: GeneralizedAlpha,
                 dx: ufl.Measure | None = None, held: Sequence[tuple[int, np.ndarray]] = ()) -> None:
        self.V, self.tissue, self.scheme = V, tissue, scheme
        msh = V.mesh
        self.comm = msh.comm
        self.dx = dx or ufl.dx(domain=msh)
        imap = V.dofmap.index_map
        self.bs = V.dofmap.index_map_bs
        self.n_owned = imap.size_local * self.bs
        self.u, self.v, self.a, self.du = (fem.Function(V, name=n) for n in ("u", "v", "a", "du"))
        fdim = msh.topology.dim - 1
        self.fixed_blocks = fem.locate_dofs_topological(V, fdim, np.asarray(fixed_facets, dtype=np.int32))
        self.bcs = [fem.dirichletbc(np.zeros(self.bs, dtype=compat.ScalarType), self.fixed_blocks, V)]
        own = self.fixed_blocks[self.fixed_blocks < imap.size_local]
        #: owned fixed dofs, by direction (all x, then all y): the bottom reaction sums them
        self._fixed_dofs = np.concatenate([self.bs * own + k for k in range(self.bs)])
        #: owned dofs whose increments are zero: the fixed ones and the held components
        self._zero_dofs = self._fixed_dofs
        #: local unrolled dofs of the held components (owned and ghosts)
        self.held_dofs = np.zeros(0, dtype=np.int32)
        for comp, dofs in held:  # u_c = 0 on some dofs (the axis' u_r); not the bottom's reaction
            dofs = np.asarray(dofs, dtype=np.int32)
            self.bcs.append(fem.dirichletbc(compat.ScalarType(0.0), dofs, V.sub(int(comp))))
            self._zero_dofs = np.union1d(self._zero_dofs, dofs[dofs < self.n_owned]).astype(self._fixed_dofs.dtype)
            self.held_dofs = np.union1d(self.held_dofs, dofs).astype(np.int32)
        self.halves: CholeskyHalves | None = None
        self.factorizations = 0
        #: operators of the one-off solves, factorized once and kept: key -> (form, A, ksp)
        self._operators: dict[str, tuple[fem.FormMetaClass, PETSc.Mat, PETSc.KSP]] = {}
        #: the UFL forms of the tissue as compiled, by name (:meth:`reset` compares with them)
        self._ufl: dict[str, ufl.Form | None] = {}
        Dynamics._rest(self)

    def _rest(self) -> None:
        """The state of a new integrator: at rest at t = 0, no loads or LCM attached. The
        constructor and :meth:`reset` both set it here (a subclass extends it), so that a
        reset integrator starts as a new one."""
        for fn in (self.u, self.v, self.a, self.du):
            fn.x.array[:] = 0.0
        self.f = np.zeros(self.u.x.array.size)
        self.f_con = np.zeros(self.n_owned)
        self.loads: list[LoadHook] = []
        self.lcm: LCMHook | None = None
        self.t = 0.0
        self.steps = 0
        self.energy = {"kinetic": 0.0, "strain": 0.0, "dissipated": 0.0, "external_work": 0.0}
        self.reaction = np.zeros(self.bs)
        self.history: list[float] = []
        self.release_operators()

    # -- the same forms at other values -------------------------------------------------
    def _tissue_forms(self, tissue) -> dict[str, ufl.Form | None]:
        """The UFL forms this integrator compiles, made of ``tissue`` on this integrator's
        arguments, state Functions and scheme constants (the constructor's :attr:`_ufl`)."""
        raise NotImplementedError

    def _revalue(self) -> None:
        """Re-assemble the matrices at the forms' current values and refactorize them."""
        raise NotImplementedError

    def reset(self, tissue) -> bool:
        """Go back to rest at t = 0 with ``tissue``'s values, keeping the compiled forms,
        the matrices' layout and the factorization's ordering (refactorized): a fit's next
        run at other parameter values, as a new integrator would run it.

        ``tissue`` is a new tissue form of this one's class whose forms, made on this
        integrator's arguments, have the same structure (equal UFL signatures: the same
        expressions, literals and elements, only the values of their constants and
        coefficients differ). Those values are copied into the forms compiled here (an
        internal variable's Function of a new form is zero: it resets this one's), the
        dataclass fields into the tissue held here; then the state of :meth:`_rest`, the
        matrices re-assembled and factorized.

        Args:
            tissue: the tissue form with the new values (not attached to an integrator).

        Returns:
            True when done; False, with nothing changed, when the forms differ in
            structure, the tissue is not a dataclass of this one's class, or the solver is
            iterative (its warm start and setup are not a new one's): build anew then.
        """
        if (type(tissue) is not type(self.tissue) or not dataclasses.is_dataclass(tissue)
                or not is_direct(self.ksp)):
            return False
        new = self._tissue_forms(tissue)
        if new.keys() != self._ufl.keys():
            return False
        constants: list = []
        functions: list = []
        for name, old in self._ufl.items():
            form = new[name]
            if old is None or form is None:
                if old is not form:
                    return False
                continue
            pairs = _value_pairs(old, form)
            if pairs is None:
                return False
            constants += pairs[0]
            functions += pairs[1]
        for f in dataclasses.fields(tissue):
            value = vars(tissue)[f.name]
            if not isinstance(value, ufl.core.expr.Expr):  # a field's values came with the forms
                setattr(self.tissue, f.name, value)
        for mine, theirs in constants:
            mine.value = theirs.value
        for mine, theirs in functions:
            if mine is not theirs:
                mine.x.array[:] = theirs.x.array
        self._rest()
        self._revalue()
        return True

    def _factorized_again(self, A: PETSc.Mat, ksp: PETSc.KSP, form, bcs=()) -> None:
        """A re-assembled from ``form`` (its layout kept) and its factorization redone with
        the ordering it had."""
        compat.assemble_matrix_into(A, form, bcs=bcs, diagonal=1.0)
        ksp.setOperators(A)
        ksp.setUp()

    # -- what a subclass implements ---------------------------------------------------
    def step(self) -> None:
        """Advance (u, v, a) from t_n to t_{n+1} = t_n + Δt."""
        raise NotImplementedError

    def set_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None,
                  a: np.ndarray | None = None, t: float | None = None) -> None:
        """Set (u, v, a, t); arrays are local (owned + ghosts)."""
        raise NotImplementedError

    def _static_equilibrium(self, t: float) -> StaticEquilibrium:
        """The static equilibrium at t, without writing the state (u, v, a, du, t, the
        internal variables, f, f_con, energy, reaction)."""
        raise NotImplementedError

    def _take_static(self, eq: StaticEquilibrium) -> None:
        """Make ``eq`` the state (v = a = 0)."""
        raise NotImplementedError

    # -- static equilibrium -------------------------------------------------------------
    def solve_static(self, t: float = 0.0) -> np.ndarray:
        """u of the static equilibrium F_int(u) = F(t), the state left as it is.

        The loads are the hooks at t (prescribed components take their values at t); a
        model with memory takes its relaxed response. Nothing of the state changes: u, v,
        a, t, the internal variables, the energies, the reaction, the loads f. The first
        call factorizes the static operator (counted in ``factorizations``) and keeps it;
        later calls reuse it (a nonlinear form refactorizes its tangent per iteration).

        Args:
            t: time of the loads, s.

        Returns:
            The local (owned + ghosts) displacement array, m.
        """
        return self._static_equilibrium(t).u

    def equilibrate(self, t: float = 0.0) -> None:
        """Move the state to the static equilibrium at t: u from :meth:`solve_static`,
        v = a = 0, the clock at t, the bottom reaction and the energies of that state (a
        model with memory commits its relaxed internal variables)."""
        self._take_static(self._static_equilibrium(t))

    # -- shared -----------------------------------------------------------------------
    def _gsum(self, x: float) -> float:
        return self.comm.allreduce(x, op=MPI.SUM) if self.comm.size > 1 else float(x)

    def advance_at_rest(self) -> None:
        """Advance the clock without solving (the state is at rest and unloaded)."""
        self.t += self.scheme.dt

    def _assign(self, u, v, a, t) -> None:
        """Set the given parts of (u, v, a, t); arrays are local (owned + ghosts)."""
        for fn, val in ((self.u, u), (self.v, v), (self.a, a)):
            if val is not None:
                fn.x.array[:] = val
                fn.x.scatter_forward()
        if t is not None:
            self.t = t

    def max_norms(self) -> tuple[float, float]:
        """(max |u|, max |v|) over the nodes, m and m/s."""
        n = self.n_owned
        local = [kernels.max_block_norm(fn.x.array[:n], self.bs) for fn in (self.u, self.v)]
        if self.comm.size > 1:
            local = [self.comm.allreduce(x, op=MPI.MAX) for x in local]
        return local[0], local[1]

    def _apply_loads(self, t: float) -> np.ndarray:
        """f = Σ hooks at t (local array, set in place and returned)."""
        self.f[:] = 0.0
        for hook in self.loads:
            hook(t, self.f)
        return self.f

    def _loads_at(self, t: float) -> np.ndarray:
        """Σ hooks at t into a new local array (``f`` is left as it is)."""
        f = np.zeros_like(self.f)
        for hook in self.loads:
            hook(t, f)
        return f

    def _by_direction(self, on_fixed: np.ndarray) -> np.ndarray:
        """Per-direction sums of values on ``_fixed_dofs`` (local)."""
        return on_fixed.reshape(self.bs, -1).sum(axis=1)

    def _factorized(self, key: str, form: ufl.Form | fem.FormMetaClass, prefix: str, kind: str | None = None,
                    refactor: bool = False) -> tuple[PETSc.Mat, PETSc.KSP, bool]:
        """The matrix of the bilinear ``form`` with the Dirichlet rows (identity there)
        and its factorization, made on first use and kept under ``key``.

        Args:
            key: the name it is kept under.
            form: the bilinear form (UFL or compiled); read on first use only.
            prefix: PETSc options prefix of the solver.
            kind: solver kind (None: the measured default).
            refactor: re-assemble the form at its coefficients' current values and
                factorize again (a Newton tangent), unless it was just made.

        Returns:
            (A, ksp, made): ``made`` is True when this call assembled and factorized it.
            Each factorization is counted in ``factorizations``.
        """
        made = key not in self._operators
        if made:
            cform = fem.form(form) if isinstance(form, ufl.Form) else form
            A = compat.assemble_matrix(cform, bcs=self.bcs, diagonal=1.0)
            ksp = factorized_solver(A, kind, prefix=prefix)
            self._operators[key] = (cform, A, ksp)
            self.factorizations += 1
        cform, A, ksp = self._operators[key]
        if refactor and not made:
            compat.assemble_matrix_into(A, cform, bcs=self.bcs, diagonal=1.0)
            ksp.setOperators(A)
            ksp.setUp()  # the numeric factorization now, so that it is counted here
            self.factorizations += 1
        return A, ksp, made

    def release_operators(self, key: str | None = None) -> None:
        """Free the kept operator ``key`` of the one-off solves (None: all of them)."""
        for k in [key] if key is not None else list(self._operators):
            entry = self._operators.pop(k, None)
            if entry is not None:
                entry[2].destroy()
                entry[1].destroy()

    def _solve_constrained(self, form: ufl.Form | fem.FormMetaClass, rhs: np.ndarray, out: fem.Function,
                           prefix: str, kind: str | None = None, zero: np.ndarray | None = None,
                           key: str | None = None, refactor: bool = False) -> None:
        """out = A⁻¹ rhs for the bilinear ``form`` with the Dirichlet rows.

        Args:
            form: a bilinear form (the mass for a_0, the stiffness or a tangent for a
                static state).
            rhs: owned right-hand side; zeroed on ``zero`` (default: the fixed dofs).
            out: the Function that receives the solution (ghosts updated).
            prefix: PETSc options prefix of the solver.
            kind: solver kind (None: the measured default).
            zero: owned dofs whose right-hand side is zero (default: the fixed and held ones).
            key: keep the factorized operator under this name for later solves
                (:meth:`_factorized`); None: a one-off, released after the solve.
            refactor: see :meth:`_factorized`.
        """
        name = key if key is not None else "_once"
        A, ksp, _ = self._factorized(name, form, prefix, kind, refactor=refactor)
        b = A.createVecRight()
        b.array[:] = rhs
        b.array[self._zero_dofs if zero is None else zero] = 0.0
        ksp.solve(b, compat.petsc_vec(out))
        out.x.scatter_forward()
        b.destroy()
        if key is None:
            self.release_operators(name)

    def _newton(self, residual: Callable[[], np.ndarray], x: fem.Function, form: ufl.Form | fem.FormMetaClass,
                key: str, prefix: str, zero: np.ndarray, linear: bool, kind: str | None = None,
                converged: Callable[[float, float, np.ndarray, np.ndarray], bool] | None = None,
                max_it: int = 25, ref: float = 0.0, what: str = "static solve") -> np.ndarray:
        """Solve R(x) = 0 by Newton from the values in ``x``, corrections zero on ``zero``.

        Each correction is δ = -J⁻¹ R(x) with J the matrix of the bilinear ``form`` (the
        Jacobian ∂R/∂x, read at the current x) through :meth:`_solve_constrained`, kept
        under ``key``. A linear R takes one correction, exact, on a J factorized once for
        all calls; otherwise J is refactorized at every iterate.

        Args:
            residual: R at the current values of ``x``, owned dofs, unconstrained.
            x: the unknown (ghosts updated after each correction).
            form: the Jacobian's bilinear form.
            key, prefix, kind: of the kept operator (:meth:`_factorized`).
            zero: owned dofs whose corrections are zero (fixed and prescribed ones).
            linear: R affine in x.
            converged: ``converged(res, ref, delta, x_array)`` for a nonlinear R, with
                ``history`` holding the norms so far (None: the first correction ends it).
            max_it: iteration cap (nonlinear R).
            ref: the reference residual is max(|R(x_0)|, ref) (e.g. |F_ext|).
            what: what is solved, for the error message.

        Returns:
            R at the solution (owned, unconstrained); ``history`` holds the norms of R over
            the free dofs, one per iterate.

        Raises:
            NewtonError: no convergence in ``max_it`` iterations.
        """
        free = np.ones(self.n_owned, dtype=bool)
        free[zero] = False

        def norm(r: np.ndarray) -> float:
            return float(np.sqrt(self._gsum(float(r[free] @ r[free]))))

        xa = x.x.array
        r = residual()
        self.history = [norm(r)]
        ref = max(self.history[0], ref)
        delta = fem.Function(self.V)
        for _ in range(1 if linear else max_it):
            # a nonlinear R: J at the current iterate (not again if this call just made it)
            self._solve_constrained(form, -r, delta, prefix, kind, zero=zero, key=key, refactor=not linear)
            xa += delta.x.array
            x.x.scatter_forward()
            r = residual()
            self.history.append(norm(r))
            if linear or converged is None or converged(self.history[-1], ref, delta.x.array, xa):
                return r
        raise NewtonError(f"{what}: no convergence in {max_it} iterations; residuals {norms(self.history)}")


def _value_pairs(old: ufl.Form, new: ufl.Form) -> tuple[list, list] | None:
    """The (compiled, new) pairs of constants and coefficients of two forms of one
    structure, in UFL's numbering (the order the signature numbers them in); None when
    the signatures or the coefficients' elements differ."""
    if old.signature() != new.signature():
        return None
    ck, nk = old.constants(), new.constants()
    cf, nf = old.coefficients(), new.coefficients()
    if len(ck) != len(nk) or len(cf) != len(nf):
        return None
    if any(a.ufl_shape != b.ufl_shape for a, b in zip(ck, nk)):
        return None
    if any(a.ufl_element() != b.ufl_element() or a.x.array.shape != b.x.array.shape for a, b in zip(cf, nf)):
        return None
    return list(zip(ck, nk)), list(zip(cf, nf))

"""What every tissue integrator shares: state, Dirichlet conditions, loads, energies.

The semi-discrete equations of motion (paper eq. 6, with the bottom fixed exactly by
Dirichlet conditions, the limit of the constraint stabilization of eq. 5) are

    M ü + C u̇ + K u = F_ext + G λ,

with M, C, K the mass, viscous and elastic matrices of the tissue forms (eq. 4), F_ext the
loads (tractions, the paper's explicit friction point loads) and G λ the local forces of
the LCM (shaft constraint, implicit friction), which the LCM hook solves inside each step.

:class:`Dynamics` holds what both strategies share; :class:`~.linear.TissueDynamics`
(bilinear forms, the matrices assembled and factorized once) and
:class:`~.nonlinear.NonlinearDynamics` (forms given by their residual, Newton) implement
``step`` and ``set_state``.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np
import ufl
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.numerics import kernels
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import CholeskyHalves, factorized_solver

__all__ = ["LoadHook", "LCMHook", "Dynamics"]

#: A load hook: ``hook(t_alpha, f)`` adds nodal forces (N) into the owned entries of the
#: local array ``f`` (owned dofs then ghosts, unrolled: dof = 2*block + component).
LoadHook = Callable[[float, np.ndarray], None]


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
        bcs: the Dirichlet conditions (zero increments on the fixed blocks).
        n_owned, bs: owned unrolled dofs, block size.
        loads: explicit load hooks, evaluated at t_{n+1-α_f}.
        lcm: the LCM hook solved with each step (:class:`LCMHook`), or None.
        halves: the halves of the factorization when the step works on them, else None.
        f: F_ext at t_{n+1-α_f} (local, owned + ghosts); ``f_con``: the constraint forces.
        energy: kinetic, strain, dissipated energy and external work, J.
        reaction: the force the support exerts on the tissue, (bs,), N.
        t, steps, factorizations: the clock, solved steps, factorizations made.
    """

    def __init__(self, V, tissue, fixed_facets: np.ndarray, scheme: GeneralizedAlpha,
                 dx: ufl.Measure | None = None) -> None:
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
        self.f = np.zeros(self.u.x.array.size)
        self.f_con = np.zeros(self.n_owned)
        self.loads: list[LoadHook] = []
        self.lcm: LCMHook | None = None
        self.halves: CholeskyHalves | None = None
        self.t = 0.0
        self.steps = 0
        self.factorizations = 0
        self.energy = {"kinetic": 0.0, "strain": 0.0, "dissipated": 0.0, "external_work": 0.0}
        self.reaction = np.zeros(self.bs)

    # -- what a subclass implements ---------------------------------------------------
    def step(self) -> None:
        """Advance (u, v, a) from t_n to t_{n+1} = t_n + Δt."""
        raise NotImplementedError

    def set_state(self, u: np.ndarray | None = None, v: np.ndarray | None = None,
                  a: np.ndarray | None = None, t: float | None = None) -> None:
        """Set (u, v, a, t); arrays are local (owned + ghosts)."""
        raise NotImplementedError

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

    def _solve_constrained(self, form: ufl.Form, rhs: np.ndarray, out: fem.Function, prefix: str,
                           kind: str | None = None, zero: np.ndarray | None = None) -> None:
        """out = A⁻¹ rhs for the bilinear ``form`` with the Dirichlet rows: one assembly and
        one factorization (counted), released after the solve.

        Args:
            form: a bilinear form (the mass for a_0, the stiffness for a static state).
            rhs: owned right-hand side; zeroed on ``zero`` (default: the fixed dofs).
            out: the Function that receives the solution (ghosts updated).
            prefix: PETSc options prefix of the solver.
            kind: solver kind (None: the measured default).
            zero: owned dofs whose right-hand side is zero.
        """
        A = compat.assemble_matrix(fem.form(form), bcs=self.bcs, diagonal=1.0)
        ksp = factorized_solver(A, kind, prefix=prefix)
        self.factorizations += 1
        b = A.createVecRight()
        b.array[:] = rhs
        b.array[self._fixed_dofs if zero is None else zero] = 0.0
        ksp.solve(b, compat.petsc_vec(out))
        out.x.scatter_forward()
        for obj in (ksp, A, b):
            obj.destroy()

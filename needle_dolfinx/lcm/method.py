"""The Local Constraint Method as one object: band, chain, friction, shaft rows, local system.

:class:`LocalConstraintMethod` is the one face of the LCM (paper §IV.B-C). Its lifecycle
follows dolfinx_mpc's ``MultiPointConstraint``: build it on a tissue integrator, add what
it enforces, then :meth:`~LocalConstraintMethod.finalize`::

    lcm = LocalConstraintMethod(dyn, band, chain, needle)
    lcm.add_friction(law, implicit=True)      # eqs. 9-17
    lcm.add_shaft_constraint()                # eq. 6
    lcm.finalize()                            # attaches it to dyn

after which each step asks it, in the paper's order, to :meth:`detect_contact` (eqs. 7-8)
and :meth:`update_local_constraints` (eq. 6); the integrator then calls :meth:`correct`
inside its solve (the :class:`needle_dolfinx.dynamics.base.LCMHook` protocol), where the
implicit friction is solved with the step. With ``implicit=False`` the friction is the
paper's explicit point loads instead, a load hook of the integrator.

Note:
    Adding after :meth:`finalize`, finalizing twice, or stepping before :meth:`finalize`
    raise RuntimeError.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from needle_dolfinx.lcm.friction_loads import ExplicitFriction, FrictionLoads
from needle_dolfinx.lcm.local_system import LocalLoads, LocalSystem
from needle_dolfinx.lcm.shaft_constraint import ShaftConstraint

__all__ = ["LocalConstraintMethod"]


class LocalConstraintMethod:
    """Friction point loads and shaft constraints along the needle, on a tissue integrator.

    Args:
        dyn: the tissue integrator (:class:`needle_dolfinx.dynamics.base.Dynamics`).
        band: the needle band (:class:`needle_dolfinx.geometry.band.NeedleBand`); every
            index of the LCM is a band index.
        chain: the region chain (:class:`needle_dolfinx.geometry.regions.RegionChain`).
        needle: the rigid needle (axis, normal, motion).

    Attributes:
        state: u, v, a of the band nodes at ``state.t`` (:meth:`refresh_state`).
        friction: the friction loads (:class:`FrictionLoads`), or None.
        shaft: the shaft-constraint rows (:class:`ShaftConstraint`), or None.
        local: the local system solved with each step (:class:`LocalSystem`).
    """

    def __init__(self, dyn, band, chain, needle) -> None:
        self.dyn, self.band, self.chain, self.needle = dyn, band, chain, needle
        self.state = SimpleNamespace(u=np.zeros(band.dim * band.num_blocks), v=None, a=None, t=None)
        self.friction: FrictionLoads | None = None
        self.shaft: ShaftConstraint | None = None
        self.local: LocalSystem | None = None
        self.implicit = True
        self._finalized = False
        self._changed = False

    # -- lifecycle ----------------------------------------------------------------------
    def _open(self, what: str) -> None:
        if self._finalized:
            raise RuntimeError(f"LocalConstraintMethod.{what}: already finalized")

    def add_friction(self, law, implicit: bool = True) -> FrictionLoads:
        """Friction along the shaft with the law q(v*) (:mod:`needle_dolfinx.physics.friction`).

        Args:
            law: the friction law.
            implicit: solve it with the step, stick-slip exact; False: the paper's explicit
                point loads from the last state (a load hook).
        """
        self._open("add_friction")
        self.friction = FrictionLoads(self.chain, self.needle, law, self.band.X, self.state,
                                      self.band.add_to_local)
        self.implicit = implicit
        return self.friction

    def add_shaft_constraint(self) -> ShaftConstraint:
        """Hold the points where the needle crosses the mesh edges (2D) or faces (3D) on its
        line (eq. 6; in 3D in both normal directions of the axis)."""
        self._open("add_shaft_constraint")
        fixed = self.band.fixed_dofs(self.dyn.fixed_blocks)
        self.shaft = ShaftConstraint(self.needle.normals, self.needle.origin, self.band.X, fixed)
        return self.shaft

    def finalize(self) -> None:
        """Build the local system and attach the LCM to the integrator."""
        self._open("finalize")
        self.local = LocalSystem(self.dyn, self.band, self.state, self.shaft, self.friction,
                                 implicit=self.implicit)
        if self.friction is not None and not self.implicit:
            self.dyn.loads.append(ExplicitFriction(self.friction))  # the paper's explicit point loads
        if self.local.implicit or self.shaft is not None:
            self.dyn.lcm = self
        self._finalized = True

    @property
    def finalized(self) -> bool:
        return self._finalized

    @property
    def tracks(self) -> bool:
        """Whether there is anything to track along the needle (friction or shaft rows)."""
        return self.friction is not None or self.shaft is not None

    def _ready(self) -> LocalSystem:
        if self.local is None:
            raise RuntimeError("LocalConstraintMethod: call finalize() first")
        return self.local

    # -- the step, §IV.B-C ----------------------------------------------------------------
    def refresh_state(self) -> SimpleNamespace:
        """Bring u, v, a at the band nodes up to date (one reduction under MPI)."""
        st, d = self.state, self.dyn
        if st.t != d.t or st.v is None:
            st.u, st.v, st.a = self.band.gather(d.u.x.array, d.v.x.array, d.a.x.array)
            st.t = d.t
        return st

    def current_coordinates(self) -> np.ndarray:
        """x = X + u at the band nodes, (n_band_blocks, dim)."""
        return self.band.X + self.refresh_state().u.reshape(-1, self.band.dim)

    def detect_contact(self, t1: float) -> bool:
        """Locate the tip p(t1) in the current mesh and update the chain (eqs. 7-8).

        Returns:
            Whether the chain changed.
        """
        self._ready()
        self._changed = self.tracks and self.chain.update(self.current_coordinates(), self.needle.depth(t1))
        return self._changed

    def update_local_constraints(self) -> None:
        """If the chain changed, hand its frozen crossing points to the shaft rows and
        rebuild the local system for them (eq. 6; new columns only, no refactorization)."""
        local = self._ready()
        if not self._changed:
            return
        if self.shaft is not None:
            self.shaft.set_points(self.chain.entry_points, self.state.u)
        local.refresh()
        self._changed = False

    def reset_observables(self) -> None:
        """No contact this step: the friction results are empty."""
        if self.friction is not None:
            self.friction.reset_observables()

    # -- LCMHook -------------------------------------------------------------------------
    def correct(self, du: np.ndarray, u: np.ndarray) -> LocalLoads | None:
        """Shaft constraints and implicit friction on the step's increment (in place)."""
        return self._ready().correct(du, u)

    def on_matrix_changed(self) -> None:
        """The integrator refactorized its matrix: rebuild the columns of the local system."""
        self._ready().on_matrix_changed()

    def snapshot(self) -> tuple:
        """The friction results and multipliers of the last correction."""
        return self._ready().snapshot()

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        self._ready().restore(snap)

    # -- observables -----------------------------------------------------------------------
    @property
    def columns(self):
        """The columns of A^{-1} the local system holds (their ``solves`` counted)."""
        return self._ready().columns

    def max_residual(self) -> float:
        """max |G^T u - d| of the shaft rows, m (0 without them)."""
        return self.shaft.max_residual(self.state.u) if self.shaft is not None else 0.0

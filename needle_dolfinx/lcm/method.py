"""The Local Constraint Method as one object: band, chain, friction, shaft rows, local system.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.method`.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from needle_dolfinx.beam.beam_needle import BeamNeedle
from needle_dolfinx.lcm.beam_system import BeamLocalSystem
from needle_dolfinx.geometry.tip_shape import TipShape
from needle_dolfinx.lcm.friction_loads import CONTACT_LENGTHS, ExplicitFriction, FrictionLoads
from needle_dolfinx.lcm.local_system import LocalLoads, LocalSystem
from needle_dolfinx.lcm.row_release import RowRelease
from needle_dolfinx.lcm.needle_force import (CAP_GAP, Cutting, FootprintContact, InterfaceContact,
                                             footprint_blocks, interface_blocks, interface_triangles)
from needle_dolfinx.lcm.shaft_constraint import ShaftConstraint
from needle_dolfinx.lcm.shaft_nodes import ShaftNodes
from needle_dolfinx.lcm.spread_friction import SpreadFriction

__all__ = ["LocalConstraintMethod"]


class LocalConstraintMethod:
    """Friction point loads and shaft constraints along the needle, on a tissue integrator.

    Args:
        dyn: the tissue integrator (:class:`needle_dolfinx.dynamics.base.Dynamics`).
        band: the needle band (:class:`needle_dolfinx.geometry.band.NeedleBand`); every
            index of the LCM is a band index.
        chain: the region chain (:class:`needle_dolfinx.geometry.regions.RegionChain`).
        needle: the rigid needle (axis, normal, motion), or a
            :class:`~needle_dolfinx.beam.beam_needle.BeamNeedle`: the flexible needle,
            coupled through :class:`~needle_dolfinx.lcm.beam_system.BeamLocalSystem`
            (implicit friction, the shaft constraint, no puncture contacts).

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
        self.contact: FootprintContact | None = None
        self.cutting: Cutting | None = None
        #: the puncture contacts of the layer interfaces, top first (those with a force > 0)
        self.interfaces: list[InterfaceContact] = []
        #: the shaft over the needle's radius (:meth:`spread_over_radius`), or None: its line
        self.nodes: ShaftNodes | None = None
        #: the shaft rows released over the tip's travel on retraction (:meth:`add_row_release`)
        self.release: RowRelease | None = None
        self._popped = False  # whether the chain dropped LR_T in this step's detection
        self._cap_gap = 0.0
        self._entered = False  # a sharp needle: whether the tip has entered
        self.implicit = True
        self._finalized = False
        self._changed = False
        #: whether the needle is a beam (:class:`~needle_dolfinx.beam.beam_needle.BeamNeedle`)
        self.flexible = isinstance(needle, BeamNeedle)

    # -- lifecycle ----------------------------------------------------------------------
    def _open(self, what: str) -> None:
        if self._finalized:
            raise RuntimeError(f"LocalConstraintMethod.{what}: already finalized")

    def spread_over_radius(self, surface: np.ndarray | None = None) -> ShaftNodes:
        """The shaft is the needle's volume: the shaft rows and the friction act on the band
        nodes within the needle's radius of its axis, behind the tip, instead of the points
        on its line. Call before :meth:`add_friction` and :meth:`add_shaft_constraint`.

        Args:
            surface: (nf, 3) band blocks of the triangles of the shaft's surface (the
                tube at the radius, :meth:`~needle_dolfinx.geometry.band.NeedleBand.facet_blocks`):
                the set is their nodes, shared by area; None: the nodes within the radius,
                shared by volume.

        Note:
            Raises ValueError if no band node lies within the radius, RuntimeError with a
            flexible needle or after friction or the shaft rows were added.
        """
        self._open("spread_over_radius")
        self._rigid_only("spread_over_radius")
        if self.friction is not None or self.shaft is not None:
            raise RuntimeError("LocalConstraintMethod.spread_over_radius: call it before add_friction "
                               "and add_shaft_constraint")
        fixed = self.band.fixed_dofs(self.dyn.fixed_blocks, self.dyn.held_dofs)
        self.nodes = ShaftNodes(self.band.X, self.band.topo.cells, self.needle.origin, self.needle.n,
                                self.needle.radius, fixed, surface)
        return self.nodes

    def add_friction(self, law, implicit: bool = True, contact_length: str = "regions") -> FrictionLoads:
        """Friction along the shaft with the law q(v*) (:mod:`needle_dolfinx.physics.friction`).

        Args:
            law: the friction law.
            implicit: solve it with the step, stick-slip exact; False: the paper's explicit
                point loads from the last state (a load hook).
            contact_length: how a region's l_k is measured (:data:`~needle_dolfinx.lcm.
                friction_loads.CONTACT_LENGTHS`): "regions" (eq. 11) or "axial" (the chain's
                length along the axis, shared by the regions' axial spans; a rigid needle).
        """
        self._open("add_friction")
        if contact_length not in CONTACT_LENGTHS:
            raise ValueError(f"contact_length {contact_length!r}: must be one of {CONTACT_LENGTHS}")
        if contact_length != "regions":
            self._rigid_only(f"add_friction(contact_length={contact_length!r})")
        args = (self.chain, self.needle, law, self.band.X, self.state, self.band.add_to_local)
        self.friction = FrictionLoads(*args) if self.nodes is None else SpreadFriction(*args, self.nodes)
        self.friction.contact_length = contact_length
        self.implicit = implicit
        return self.friction

    def add_shaft_constraint(self) -> ShaftConstraint:
        """Hold the points where the needle crosses the mesh edges (2D) or faces (3D) on its
        line (eq. 6; in 3D in both normal directions of the axis)."""
        self._open("add_shaft_constraint")
        fixed = self.band.fixed_dofs(self.dyn.fixed_blocks, self.dyn.held_dofs)
        self.shaft = ShaftConstraint(self.needle.normals, self.needle.origin, self.band.X, fixed)
        return self.shaft

    def add_row_release(self, length: float) -> RowRelease:
        """Release a shaft row whose point the retracting tip has passed over ``length`` of
        the tip's travel (:class:`~needle_dolfinx.lcm.row_release.RowRelease`), instead of
        at once. Call after :meth:`add_shaft_constraint`.

        Note:
            Raises RuntimeError without shaft rows on the needle's line (none, or spread
            over the radius) or with a flexible needle; ValueError for a length not > 0.
        """
        self._open("add_row_release")
        self._rigid_only("add_row_release")
        if self.shaft is None or self.nodes is not None:
            raise RuntimeError("LocalConstraintMethod.add_row_release: needs the shaft rows on the needle's line")
        self.release = RowRelease(self.needle, self.band.add_to_local, length)
        return self.release

    def add_puncture(self, force: float, surface_y: float, radius: float | None = None,
                     shape: TipShape | None = None, centre: np.ndarray | None = None) -> FootprintContact:
        """A blunt tip: the footprint's unilateral contact until its force reaches ``force``.

        Args:
            force: the puncture force, N (> 0).
            surface_y: y of the top surface, m.
            radius: the footprint's half-width along the surface, m (default: the needle's).
            shape: the tip's shape (None: flat).
            centre: the footprint's centre on the top surface, where the needle's axis
                meets it, (dim,) (None: N_C, the needle's origin; the axisymmetric model's
                shaft line is off the axis).
        """
        self._open("add_puncture")
        self._rigid_only("add_puncture")
        r = self.needle.radius if radius is None else radius
        c = self.needle.origin if centre is None else np.asarray(centre, dtype=float)
        blocks = footprint_blocks(self.band.X, c, self.chain.nc_block, r, surface_y,
                                  1e-9 * max(1.0, abs(surface_y)))
        self.contact = FootprintContact(blocks, self.band.X, self.needle, force, shape, c)
        return self.contact

    def add_interface_puncture(self, forces, depths, h: float, radius: float | None = None,
                               shape: TipShape | None = None) -> list:
        """Puncture forces at the layer interfaces: the tip indents each until its force.

        Args:
            forces: the puncture force of each interface, top first, N (0: cut through).
            depths: the interfaces' depths below the top surface, m.
            h: the element size along the path, m (the cap of the tip's region, CAP_GAP h).
            radius: the footprint's half-width along the interface, m (default: the needle's).
            shape: the tip's shape (None: flat).
        """
        self._open("add_interface_puncture")
        self._rigid_only("add_interface_puncture")
        r = self.needle.radius if radius is None else radius
        self._cap_gap = CAP_GAP * float(h)
        for j, (f, d) in enumerate(zip(forces, depths)):
            if f > 0:
                tol = 1e-9 * max(1.0, float(d))
                cells = self.band.topo.cells if self.band.dim == 3 else None
                blocks, edge = interface_blocks(self.band.X, self.needle.origin, self.needle.n, float(d), r,
                                                tol, cells)
                tris = None
                if cells is not None:  # the triangles around the footprint: the axis stays in one of them
                    tris = interface_triangles(cells, self.band.X, float(self.needle.origin[-1] - d), tol)
                    tris = tris[np.isin(tris, blocks).any(axis=1)]
                self.interfaces.append(InterfaceContact(blocks, edge, self.band.X, self.needle, float(f),
                                                        float(d), j, tris, shape))
        return self.interfaces

    def _rigid_only(self, what: str) -> None:
        if self.flexible:
            raise RuntimeError(f"LocalConstraintMethod.{what}: not with a flexible needle")

    def _next_interface(self) -> InterfaceContact | None:
        """The first interface contact not punctured yet (None: none left)."""
        return next((ic for ic in self.interfaces if not ic.punctured), None)

    @property
    def puncturing_contacts(self) -> list:
        """Every contact that punctures, in its order along the path: the surface's
        (:class:`FootprintContact`), then the layer interfaces' (:class:`InterfaceContact`)."""
        return ([self.contact] if self.contact is not None else []) + list(self.interfaces)

    def add_cutting(self, forces, interfaces=()) -> Cutting:
        """A cutting force at the tip while it advances into uncut tissue (a load hook).

        Args:
            forces: the cutting force per layer, top first, N (one value: homogeneous).
            interfaces: the layers' interface depths below the top surface, m.
        """
        self._open("add_cutting")
        self.cutting = Cutting(self.chain, self.needle, self.band.add_to_local, forces, interfaces)
        self.cutting.start(0.0)
        return self.cutting

    def finalize(self) -> None:
        """Build the local system and attach the LCM to the integrator."""
        self._open("finalize")
        if self.flexible:
            if self.shaft is None or (self.friction is not None and not self.implicit):
                raise RuntimeError("LocalConstraintMethod.finalize: a flexible needle needs the shaft "
                                   "constraint and implicit friction")
            self.local = BeamLocalSystem(self.dyn, self.band, self.state, self.shaft, self.friction,
                                         self.needle, self.chain, cuts=self.cutting is not None)
            self.dyn.lcm = self
            self._finalized = True
            return
        self.local = LocalSystem(self.dyn, self.band, self.state, self.shaft, self.friction,
                                 implicit=self.implicit, contact=self.contact, interfaces=self.interfaces)
        if self.cutting is not None:
            self.dyn.loads.append(self.cutting)
        if self.release is not None:
            self.dyn.loads.append(self.release)
        if self.friction is not None and not self.implicit:
            self.dyn.loads.append(ExplicitFriction(self.friction))  # the paper's explicit point loads
        if self.local.implicit or self.shaft is not None or self.contact is not None or self.interfaces:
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
        if self.flexible:
            return self._detect_along_beam(t1)
        ct = self.contact
        self._popped = False
        if ct is not None and not ct.punctured:  # the blunt tip does not enter yet
            st = self.refresh_state()
            self._changed = ct.engage(st.u, st.v, t1, self.dyn.scheme.dt) or self._changed
        held, ic = False, self._next_interface()
        if not (ct is not None and not ct.punctured):
            depth = self.needle.depth(t1)
            if ic is not None and len(self.chain):  # the tip's region stays above an interface it indents
                st = self.refresh_state()
                self._changed = ic.engage(st.u, st.v, t1, self.dyn.scheme.dt) or self._changed
                if ic.engaged:  # the flat tip touches a footprint node it would pass: it indents
                    held = depth >= float((ic.axial(st.u) + ic.lift).min())
                    depth = min(depth, ic.crossing(st.u) - self._cap_gap)
            before = len(self.chain)
            traced = self.tracks and self.chain.update(self.current_coordinates(), depth)
            self._popped = len(self.chain) < before  # the tip went back over LR_T's entry
            # the shaft's nodes follow the tip when its region changes: one rebuild of the
            # local system for both (a node lags the tip by less than its region)
            if traced and self.nodes is not None:
                self.nodes.update(self.current_coordinates(), depth, len(self.chain) > 0)
            self._changed = traced or self._changed
        if len(self.chain):
            self._entered = True
        if self.cutting is not None:
            self.cutting.prepare(self.dyn.t, t1, len(self.chain) > 0, held, None if ic is None else ic.index)
        return self._changed

    def _detect_along_beam(self, t1: float) -> bool:
        """The chain follows the beam's predicted tip at t1 along the path it cuts (eq. 7)."""
        nd = self.needle
        nd.set_stage(t1)
        tip = nd.predicted_tip(t1)
        local = self.local
        assert isinstance(local, BeamLocalSystem)
        local.tip = tip
        self._changed = self.chain.follow(self.current_coordinates(), *tip) or self._changed
        if len(self.chain):
            self._entered = True
        if self.cutting is not None:
            self.cutting.tip_point = tip[0]
            self.cutting.prepare(self.dyn.t, t1, len(self.chain) > 0)
            nd.cutting_force = self.cutting.force
        return self._changed

    @property
    def engaged(self) -> bool:
        """Whether the footprint contact is in the local system this step."""
        return self.contact is not None and self.contact.engaged

    @property
    def punctured(self) -> bool:
        """Whether the tip has punctured the surface (a sharp needle: entered the tissue)."""
        return self.contact.punctured if self.contact is not None else self._entered

    def end_step(self) -> None:
        """After the step: puncture at the first step whose contact force reaches the
        puncture force; the contact rows leave the local system at the next step. The
        shaft rows that moved their point onto the line did so in this step's solve. A
        flexible needle takes its step."""
        if self.flexible:
            self.local.commit()  # type: ignore[union-attr]
            return
        if self.shaft is not None and self.shaft.pulled.any():
            self.shaft.pulled[:] = False
        for ct in ([self.contact] if self.contact is not None else []) + self.interfaces:
            if ct.end_step(self.dyn.steps):
                ct.engaged = False
                self._changed = True
                if self.cutting is not None:
                    self.cutting.start(self.needle.depth(self.dyn.t))

    def contact_force(self) -> float:
        """The axial contact force of the last step, N: the surface footprint's before
        puncture, an interface's while the tip indents it (0 otherwise)."""
        out = 0.0
        for ct in ([self.contact] if self.contact is not None else []) + self.interfaces:
            if ct.engaged or ct.puncture_step == self.dyn.steps:
                out += ct.force
        return out

    def cutting_force(self) -> float:
        """The cutting force of the last step, N."""
        return self.cutting.force if self.cutting is not None else 0.0

    def lateral_force(self) -> float:
        """The shaft constraint's resultant on the needle along the needle's normal (3D: its
        magnitude normal to the axis), with a bevel face's push while the footprint holds, N."""
        local = self._ready()
        ct = self.contact
        if ct is not None and ct.tilted and (ct.engaged or ct.puncture_step == self.dyn.steps):
            return self._lateral_with(ct.lateral)  # a bevel's face before puncture
        if local.con_T.size == 0:
            return 0.0
        dim = self.band.dim
        if dim == 3:  # the magnitude of the resultant normal to the axis
            res = -np.bincount(local.con_dofs % 3, weights=local.con_T, minlength=3)
            n = self.needle.n
            return float(np.linalg.norm(res - (res @ n) * n))
        nrm = self.needle.normal
        return -float(local.con_T @ nrm[local.con_dofs % 2])

    def _lateral_with(self, extra: np.ndarray) -> float:
        """:meth:`lateral_force` with ``extra`` (dim,) added to the shaft rows' resultant."""
        local = self._ready()
        dim, n = self.band.dim, self.needle.n
        res = -np.bincount(local.con_dofs % dim, weights=local.con_T, minlength=dim) + extra
        if dim == 3:
            return float(np.linalg.norm(res - (res @ n) * n))
        return float(res @ self.needle.normal)

    def update_local_constraints(self) -> None:
        """If the chain changed, hand its frozen crossing points to the shaft rows and
        rebuild the local system for them (eq. 6; new columns only, no refactorization)."""
        local = self._ready()
        if not self._changed:
            return
        if self.flexible:  # the beam's system sets its rows (the needle's normals at the points)
            local.refresh()
            self._changed = False
            return
        if self.shaft is not None and self.nodes is not None:
            self.shaft.set_points(self.nodes.points(), self.state.u, on_line=False)
        elif self.shaft is not None:
            sh, rel = self.shaft, self.release
            left = self._rows_left() if rel is not None and self._popped else None
            sh.set_points(self.chain.entry_points, self.state.u)
            if rel is not None and left is not None:  # the rows of the points the tip went back over: faded
                now = set(sh.keys)
                gone = [i for i, k in enumerate(left[0]) if k not in now]
                rel.leave(left[1][gone], left[2][gone], self.needle.depth(self.dyn.t + self.dyn.scheme.dt))
        local.refresh()
        self._changed = False

    def _rows_left(self) -> tuple[list, np.ndarray, np.ndarray] | None:
        """The shaft rows as they stand: (keys, dofs, forces G_k μ_k of the last solve on
        them); None before their first solve."""
        sh, mu = self.shaft, self._ready().mu
        if sh is None or len(mu) != len(sh.keys):
            return None
        return list(sh.keys), sh.idx, sh.val * mu[:, None]

    def advance_at_rest(self) -> None:
        """A step skipped while the tissue rests and the needle is outside it: a flexible
        needle still takes its own step in the air."""
        if self.flexible:
            self.local.advance()  # type: ignore[union-attr]

    def reset_observables(self) -> None:
        """No contact this step: the friction results are empty."""
        if self.friction is not None:
            self.friction.reset_observables()
        local = self._ready()
        if local.con_T.size:
            local.con_T = local.con_T[:0]

    # -- LCMHook -------------------------------------------------------------------------
    @property
    def active(self) -> bool:
        """Whether :meth:`correct` changes the increment this step (constraints, implicit
        friction or the footprint contact in the local system)."""
        return self._ready().active

    def correct(self, du: np.ndarray, u: np.ndarray) -> LocalLoads | None:
        """Shaft constraints and implicit friction on the step's increment (in place)."""
        return self._ready().correct(du, u)

    def on_matrix_changed(self) -> None:
        """The integrator refactorized its matrix: rebuild the columns of the local system."""
        self._ready().on_matrix_changed()

    def smoothed_friction(self, law):
        """A block in which the implicit friction is solved with the smooth ``law``
        (:meth:`needle_dolfinx.lcm.local_system.LocalSystem.smoothed`)."""
        return self._ready().smoothed(law)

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
        """max |G^T u - d| of the shaft rows, m (0 without them); a flexible needle: the
        points' distance from the centerline."""
        if self.flexible:
            return self.local.max_residual()  # type: ignore[union-attr]
        return self.shaft.max_residual(self.state.u) if self.shaft is not None else 0.0

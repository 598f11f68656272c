"""The paper's algorithm (§IV.B-C) as one time loop.

More in docs/design.md, "Module notes", `needle_dolfinx.simulation.loop`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from mpi4py import MPI

from needle_dolfinx import stops
from needle_dolfinx.simulation import health
from needle_dolfinx.simulation.builder import simulation_parts
from needle_dolfinx.dynamics import NewtonError, NewtonStall, NonlinearDynamics
from needle_dolfinx.physics.friction import TanhLaw
from needle_dolfinx.simulation.observables import COLUMNS, COLUMNS_3D, columns, row

__all__ = ["COLUMNS", "COLUMNS_3D", "DivergenceError", "StepTimes", "Simulation"]

class DivergenceError(RuntimeError):
    """The solution blew up; the message names the step and the likely cause."""


@dataclass
class StepTimes:
    """Wall time spent per part of the loop, s."""

    lcm: float = 0.0
    solve: float = 0.0
    output: float = 0.0


class Simulation:
    """A needle insertion ready to run.

    Args:
        dyn: the tissue integrator (:class:`needle_dolfinx.dynamics.Dynamics`).
        needle: the needle and its motion.
        lcm: the finalized :class:`needle_dolfinx.lcm.method.LocalConstraintMethod` on ``dyn``.
        t_end: end time, s.
        rest_tol: skip solves while out of contact and max|u| < rest_tol m,
            max|v| < rest_tol m/s.
        probe_block: band block whose relative velocity is recorded; None: N_C.
        comm: MPI communicator (default: the mesh's).
        tissue_mesh: the tissue mesh and its tags, kept for output (optional).
        scene: the scene it was built from, if any (kept for output).
    """

    def __init__(self, dyn, needle, lcm, t_end: float, rest_tol: float = 1e-9,
                 probe_block: int | None = None, comm=None, tissue_mesh=None, scene=None) -> None:
        if not lcm.finalized:
            raise RuntimeError("Simulation: the LCM must be finalized (lcm.finalize())")
        self.dyn, self.needle, self.lcm = dyn, needle, lcm
        self.t_end, self.rest_tol = float(t_end), float(rest_tol)
        self.comm = comm if comm is not None else dyn.comm
        self.tissue_mesh, self.scene = tissue_mesh, scene
        self.V, self.tissue, self.scheme = dyn.V, dyn.tissue, dyn.scheme
        self.nc_block = lcm.chain.nc_block
        self.probe_block = self.nc_block if probe_block is None else int(probe_block)
        self.n_steps = int(round(self.t_end / self.scheme.dt))
        self.skipped = 0
        self.times = StepTimes()
        #: ∫ F v dt of the needle force over the needle's motion, J (F_{n+1} (d_{n+1} - d_n))
        self.needle_work = 0.0
        #: t_{n+1} of the steps whose Newton iteration stalled with the sign law and that
        #: were solved with the tanh law instead (:meth:`_step_smoothed`), s
        self.smoothed_steps: list[float] = []

    @classmethod
    def from_scene(cls, scene, comm=MPI.COMM_WORLD, motion=None, engine=None) -> "Simulation":
        """The simulation of a validated scene (:func:`needle_dolfinx.scene.load`), its
        objects built by :func:`needle_dolfinx.simulation.builder.simulation_parts`.

        Args:
            scene: the scene.
            comm: the communicator.
            motion: a :class:`~needle_dolfinx.geometry.needle.Motion` that replaces the
                scene's own (e.g. a measured displacement as a ``TableMotion``); None: the
                scene's phases or ``motion.table``.
            engine: an :class:`~needle_dolfinx.simulation.engine.Engine` whose structures
                of the last simulation it made are reused where only values changed (a
                fit's runs); None: everything built anew.
        """
        return cls(**simulation_parts(scene, comm, motion=motion, engine=engine))

    # the LCM's parts, by name
    band = property(lambda self: self.lcm.band)
    chain = property(lambda self: self.lcm.chain)
    friction = property(lambda self: self.lcm.friction)
    shaft = property(lambda self: self.lcm.shaft)
    state = property(lambda self: self.lcm.state)
    X = property(lambda self: self.lcm.band.X)
    topo = property(lambda self: self.lcm.band.topo)

    def puncture_timing(self):
        """A :class:`~needle_dolfinx.lcm.puncture_timing.PunctureTiming` of this run's
        contacts, to record after every step (where within its step each puncture fell)."""
        from needle_dolfinx.lcm.puncture_timing import PunctureTiming
        return PunctureTiming(self.lcm.puncturing_contacts)

    def refresh_state(self):
        """Bring u, v, a at the band nodes up to date (one reduction under MPI)."""
        return self.lcm.refresh_state()

    @property
    def dim(self) -> int:
        """Dimension of the tissue mesh, 2 or 3."""
        return self.lcm.band.dim

    @property
    def columns(self) -> tuple:
        """The columns of :meth:`observables`: :data:`COLUMNS` in 2D, :data:`COLUMNS_3D` in 3D,
        and a flexible needle's (:func:`~needle_dolfinx.simulation.observables.columns`)."""
        return columns(self.dim, self.lcm.flexible)

    @property
    def dofs(self) -> int:
        return self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs

    def current_coordinates(self) -> np.ndarray:
        """x = X + u at the band nodes, (n_band_blocks, dim)."""
        return self.lcm.current_coordinates()

    def at_rest(self) -> bool:
        """Whether max|u| and max|v| are below ``rest_tol``."""
        tol = self.rest_tol
        um, vm = self.dyn.max_norms()
        return um < tol and vm < tol

    @stops.deferring
    def step(self) -> bool:
        """One step of the algorithm; returns whether a solve was done.

        Note:
            The step is a section of :mod:`needle_dolfinx.stops`: a stop signal that
            arrives during it is raised when the step ends, never inside a compiled kernel
            (numba's boxing of a kernel's result goes on past an exception raised in it)
            and never half-way through a step. docs/design.md, "Stops", says why.
        """
        t1 = self.dyn.t + self.scheme.dt
        t0 = time.perf_counter()
        d1 = self.needle.depth(t1)
        if not math.isfinite(d1):  # a motion object that returns NaN: no state can follow it
            raise DivergenceError(health.motion_not_finite(self, t1, d1))
        try:
            self.lcm.detect_contact(t1)  # eqs. 7-8
        except ValueError as err:  # the same on every rank (the band is everywhere)
            raise DivergenceError(health.lost_needle(self, err)) from err
        try:
            self.lcm.update_local_constraints()  # eq. 6
        except np.linalg.LinAlgError as err:  # the local system's Cholesky
            raise DivergenceError(health.singular(self, err)) from err
        t1w = time.perf_counter()
        self.times.lcm += t1w - t0
        if len(self.chain) == 0 and not self.lcm.engaged and self.at_rest():
            self.dyn.advance_at_rest()
            self.lcm.advance_at_rest()
            self.lcm.reset_observables()
            self.skipped += 1
            return False
        # The step; on the implicit path the friction (eqs. 9-17) is solved inside it.
        try:
            self.dyn.step()
        except NewtonStall as err:
            if not self._smoothable():
                raise DivergenceError(health.newton_failed(self, err, self._iterate())) from err
            self._step_smoothed(err)
        except NewtonError as err:
            raise DivergenceError(health.newton_failed(self, err, self._iterate())) from err
        except (ValueError, np.linalg.LinAlgError) as err:
            # the small dense solves refuse NaN/Inf: report it as the divergence it is
            finite = np.isfinite(self.dyn.f).all() and np.isfinite(self.dyn.du.x.array).all()
            if finite and isinstance(err, np.linalg.LinAlgError) and isinstance(self.dyn, NonlinearDynamics) \
                    and not self.dyn.linear:
                # a nonlinear tangent refactorized at an iterate, not positive definite
                raise DivergenceError(health.newton_failed(self, err, self._iterate())) from err
            if finite:
                raise
            self.dyn.steps += 1
            raise self._diverged() from err
        self.times.solve += time.perf_counter() - t1w
        e = self.dyn.energy  # sums over every dof: a NaN or Inf anywhere shows here
        if not np.isfinite(e["kinetic"] + e["strain"] + e["external_work"]):
            raise self._diverged()
        self.lcm.end_step()  # puncture at the first step whose contact force reaches it
        fr = self.friction
        f_needle = (self.lcm.contact_force() + self.lcm.cutting_force()
                    + (float(fr.forces.sum()) if fr is not None else 0.0))
        self.needle_work += f_needle * (d1 - self.needle.depth(t1 - self.scheme.dt))
        if self.dyn.steps % health.CHECK_EVERY == 0 and (why := health.meaningless(self)):
            raise DivergenceError(why)
        return True

    def _smoothable(self) -> bool:
        fr = self.friction
        return fr is not None and fr.law.name == "sign" and self.lcm.implicit

    def _step_smoothed(self, stall: NewtonStall) -> None:
        """The step again, its friction solved with the tanh law at ``friction.v_s``
        (eq. 18 regularized): a region that switches between stick and slip at every
        Newton iteration of the sign law has no iterate of the sign law that converges, and
        the tanh law's has (measured on oblique.toml in Ogden tissue: 2-3 iterations)."""
        fr = self.friction
        v_s = float(self.scene["friction"]["v_s"]) if self.scene is not None else TanhLaw.v_s
        assert isinstance(self.dyn, NonlinearDynamics)  # the one integrator that stalls
        self.dyn.take_back()
        try:
            with self.lcm.smoothed_friction(TanhLaw(K=fr.law.K, v_s=v_s)):
                self.dyn.step()
        except (NewtonError, ValueError, np.linalg.LinAlgError) as err:
            raise DivergenceError(health.newton_failed(self, stall, self._iterate(), smoothed=v_s)) from err
        self.smoothed_steps.append(self.dyn.t)

    def _iterate(self) -> np.ndarray:
        """The displacement of the step's last iterate, u_n + Δu (local array)."""
        return self.dyn.u.x.array + self.dyn.du.x.array

    def _diverged(self) -> DivergenceError:
        fr = self.friction
        law = fr.law.name if fr is not None else "none"
        explicit = fr is not None and not self.lcm.implicit
        return DivergenceError(
            f"step {self.dyn.steps} (t = {self.dyn.t + self.scheme.dt:.6g} s): the solution is not "
            f"finite; likely cause: a load or friction force that is not finite, or time.dt = "
            f"{self.scheme.dt:g} s too large for the friction law '{law}'"
            f"{' evaluated explicitly (try friction.implicit = true)' if explicit else ''}")

    @stops.deferring  # it gathers the band's state with a compiled kernel
    def observables(self, solved: bool) -> dict:
        """The time-series row of the current state (:func:`needle_dolfinx.simulation.observables.row`;
        :data:`COLUMNS` in 2D, :data:`COLUMNS_3D` in 3D)."""
        return row(self.dyn, self.needle, self.lcm, self.nc_block, self.probe_block, solved,
                   needle_work=self.needle_work)

    def run(self, on_step: Callable[[dict], None] | None = None,
            progress: Callable[[int], None] | None = None) -> None:
        """Run to t_end, calling ``on_step(row)`` after every step; a simulation run before
        goes on from where it stopped (one that reached t_end runs no step)."""
        done = int(round(self.dyn.t / self.scheme.dt))
        for k in range(done, self.n_steps):
            solved = self.step()
            if on_step is not None:
                t0 = time.perf_counter()
                on_step(self.observables(solved))
                self.times.output += time.perf_counter() - t0
            if progress is not None:
                progress(k + 1)

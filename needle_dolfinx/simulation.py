"""The paper's algorithm (§IV.B-C) as one time loop.

Each step from t_n to t_{n+1}:

1. **Contact detection** (eqs. 7-8): locate the tip p(t_{n+1}) in the current mesh
   x = X + u_n, walking from the last LR_T; update the chain of local regions.
2. **Local constraints** (eq. 6): if the chain changed, hand its frozen crossing points to
   the shaft constraint (new Schur columns only; the big matrix keeps its factors).
3. **Friction** (eqs. 9-17): the load hook turns each region's contact length and
   relative velocity into point loads at its nodes, added to the right-hand side.
4. **Solve** the generalized-α step of M ü + C u̇ + K u = F_ext + G λ.

Nothing is solved while the needle is out of the tissue and the tissue is at rest.
"""
from __future__ import annotations

import math
import time
from types import SimpleNamespace
from dataclasses import dataclass
from typing import Callable

import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat, health
from needle_dolfinx.geometry.needle import MotionPhase, Needle, paper_motion
from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry
from needle_dolfinx.geometry.band import NeedleBand
from needle_dolfinx.lcm.friction_loads import FrictionLoads
from needle_dolfinx.lcm.local_system import LocalSystem
from needle_dolfinx.lcm.shaft_constraint import ShaftConstraint
from needle_dolfinx.nonlinear_dynamics import NewtonError
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics import registry
from needle_dolfinx.physics.friction import make_law

#: The columns of a time-series row, in order (SI units).
COLUMNS = ("t", "tip_depth", "contact_length", "n_regions", "friction_total", "friction_nc",
           "rel_velocity_probe", "bottom_force_x", "bottom_force_y", "kinetic_energy",
           "strain_energy", "dissipated_energy", "external_work", "regions_length",
           "constraint_residual", "solved")


class DivergenceError(RuntimeError):
    """The solution blew up; the message names the step and the likely cause."""


def motion_phases(m: dict) -> list[MotionPhase]:
    """The scene's insert-hold-retract-rest motion."""
    return paper_motion(m["speed"], m["t_insert"], m["t_hold"], m["t_retract"], m["t_rest"])


def friction_law(f: dict):
    """The scene's friction law, or None for 'none'."""
    params = {"sign": ("K",), "tanh": ("K", "v_s"), "karnopp": ("C", "b", "D", "dv")}
    if f["law"] == "none":
        return None
    return make_law(f["law"], **{k: f[k] for k in params[f["law"]]})


@dataclass
class StepTimes:
    """Wall time spent per part of the loop, s."""

    lcm: float = 0.0
    solve: float = 0.0
    output: float = 0.0


class Simulation:
    """A needle insertion scene ready to run.

    Args:
        scene: a validated :class:`needle_dolfinx.scene.Scene`.
        comm: MPI communicator.
    """

    def __init__(self, scene, comm=MPI.COMM_WORLD) -> None:
        compat.silence_jit()
        self.scene, self.comm = scene, comm
        ms, ts, nd, tm = scene["mesh"], scene["tissue"], scene["needle"], scene["time"]
        geom = BlockGeometry(width=ms["width"], height=ms["height"], x_contact=ms["x_contact"],
                             h=ms["h"], h_path=ms["h_path"], theta_deg=nd["angle_deg"],
                             path_depth=1.2 * scene["motion"]["speed"] * scene["motion"]["t_insert"])
        # Mesh (layered with [layers]), tissue form and integrator from the registry (issue 7).
        self.tissue_mesh = registry.build_mesh(scene, geom, comm)
        msh = self.tissue_mesh.mesh
        self.V = compat.vector_space(msh, ms["degree"])
        self.tissue = registry.build_tissue(scene, self.tissue_mesh)
        self.scheme = GeneralizedAlpha(tm["rho_inf"], tm["dt"])
        kind = None if scene["solver"]["kind"] == "auto" else scene["solver"]["kind"]
        self.dyn = registry.build_dynamics(self.V, self.tissue, self.tissue_mesh.facet_tags.find(TAGS["bottom"]),
                                           self.scheme, solver=kind)
        self.needle = Needle(origin=geom.contact_point, angle_deg=nd["angle_deg"], radius=nd["radius"],
                             phases=motion_phases(scene["motion"]), depth0=nd["depth0"])

        # The LCM works on the band of cells along the needle path, the same on every
        # process (geometry/band.py); everything below is in band numbering.
        mo = scene["motion"]
        depth_max = self.needle.max_depth
        width = scene["lcm"]["band_width"] or 4.0 * ms["h"]
        self.band = NeedleBand(self.V, self.needle.origin, self.needle.n, ahead=depth_max + 2 * ms["h"],
                               back=0.25 * ms["height"], width=width)
        self.topo = self.band.topo
        self.X = self.band.X
        self.state = SimpleNamespace(u=np.zeros(2 * self.band.num_blocks), v=None, a=None, t=None)
        self.nc_block = self.band.nearest_block(geom.contact_point)
        self.chain = RegionChain(self.topo, self.needle.origin, self.needle.n, self.nc_block)
        law = registry.build_friction_law(scene, friction_law(scene["friction"]), self.tissue_mesh,
                                          self.chain, friction_law, band=self.band)  # per layer
        implicit = scene["friction"]["implicit"]
        self.friction = None
        if law is not None:
            self.friction = FrictionLoads(self.chain, self.needle, law, self.X, self.state,
                                          self.band.add_to_local)
            if not implicit:
                self.dyn.loads.append(self.friction)  # the paper's explicit point loads
        self.constraint = None
        if scene["lcm"]["shaft_constraint"]:
            fixed = self.band.fixed_dofs(self.dyn.fixed_blocks)
            self.constraint = ShaftConstraint(self.needle.normal, self.needle.origin, self.X, fixed)
        self.local = LocalSystem(self.dyn, self.band, self.state, self.constraint, self.friction,
                                 implicit=implicit)
        if self.local.implicit or self.constraint is not None:
            self.dyn.constraint = self.local
        probe = scene["lcm"]["probe"]
        self.probe_block = self.nc_block if probe == "N_C" else self._probe_block(np.asarray(probe, float))
        self.n_steps = int(round(tm["t_end"] / tm["dt"]))
        self.skipped = 0
        self.times = StepTimes()

    def _probe_block(self, p: np.ndarray) -> int:
        """The band block nearest to p; the probe must lie in the needle band."""
        b = self.band.nearest_block(p)
        if np.linalg.norm(self.X[b] - p) > 2.0 * self.scene["mesh"]["h"]:
            raise ValueError(f"lcm.probe = {p.tolist()}: must lie within lcm.band_width of the "
                             f"needle path (nearest band node {self.X[b].tolist()})")
        return b

    def refresh_state(self) -> SimpleNamespace:
        """Bring u, v, a at the band nodes up to date (one reduction under MPI)."""
        st = self.state
        if st.t != self.dyn.t or st.v is None:
            d = self.dyn
            st.u, st.v, st.a = self.band.gather(d.u.x.array, d.v.x.array, d.a.x.array)
            st.t = d.t
        return st

    @property
    def dofs(self) -> int:
        return self.V.dofmap.index_map.size_global * self.V.dofmap.index_map_bs

    def current_coordinates(self) -> np.ndarray:
        """x = X + u at the band nodes, (n_band_blocks, 2)."""
        return self.X + self.refresh_state().u.reshape(-1, 2)

    def at_rest(self) -> bool:
        tol = self.scene["solver"]["rest_tol"]
        um, vm = self.dyn.max_norms()
        return um < tol and vm < tol

    def step(self) -> bool:
        """One step of the algorithm; returns whether a solve was done."""
        t1 = self.dyn.t + self.scheme.dt
        t0 = time.perf_counter()
        # 1-2: contact detection (eqs. 7-8) and the local constraints (eq. 6).
        if self.friction is not None or self.constraint is not None:
            try:
                changed = self.chain.update(self.current_coordinates(), self.needle.depth(t1))
            except ValueError as err:  # the same on every rank (the band is everywhere)
                raise DivergenceError(health.lost_needle(self, err)) from err
            if changed:
                if self.constraint is not None:
                    self.constraint.set_points(self.chain.entry_points, self.state.u)
                try:
                    self.local.refresh()
                except np.linalg.LinAlgError as err:  # the local system's Cholesky
                    raise DivergenceError(health.singular(self, err)) from err
        t1w = time.perf_counter()
        self.times.lcm += t1w - t0
        if len(self.chain) == 0 and self.at_rest():
            self.dyn.advance_at_rest()
            if self.friction is not None:
                self.friction.reset_observables()
            self.skipped += 1
            return False
        # 3-4: friction point loads enter through the load hook; solve.
        try:
            self.dyn.step()
        except NewtonError as err:
            raise DivergenceError(health.newton_failed(self, err)) from err
        except (ValueError, np.linalg.LinAlgError) as err:
            # the small dense solves refuse NaN/Inf: report it as the divergence it is
            if np.isfinite(self.dyn.f).all() and np.isfinite(self.dyn.du.x.array).all():
                raise
            self.dyn.steps += 1
            raise self._diverged() from err
        self.times.solve += time.perf_counter() - t1w
        e = self.dyn.energy  # sums over every dof: a NaN or Inf anywhere shows here
        if not np.isfinite(e["kinetic"] + e["strain"] + e["external_work"]):
            raise self._diverged()
        if self.dyn.steps % health.CHECK_EVERY == 0 and (why := health.meaningless(self)):
            raise DivergenceError(why)
        return True

    def _diverged(self) -> DivergenceError:
        fr = self.scene["friction"]
        return DivergenceError(
            f"step {self.dyn.steps} (t = {self.dyn.t + self.scheme.dt:.6g} s): the solution is not "
            f"finite; likely cause: a load or friction force that is not finite, or time.dt = "
            f"{self.scheme.dt:g} s too large for the friction law '{fr['law']}'"
            f"{' evaluated explicitly (try friction.implicit = true)' if not fr['implicit'] else ''}")

    def observables(self, solved: bool) -> dict:
        """The time-series row of the current state (see :data:`COLUMNS`)."""
        d, n = self.dyn, self.needle.n
        st = self.refresh_state()
        u, v = st.u, st.v
        b, p = self.nc_block, self.probe_block
        inside = len(self.chain) > 0
        depth, o = self.needle.depth(d.t), self.needle.origin
        dx = o[0] + depth * n[0] - self.X[b, 0] - u[2 * b]  # tip - N_C (current)
        dy = o[1] + depth * n[1] - self.X[b, 1] - u[2 * b + 1]
        l_c = math.hypot(dx, dy) if inside and dx * n[0] + dy * n[1] > 0 else 0.0  # Fig. 10a
        fr = self.friction
        f_total = float(fr.forces.sum()) if fr is not None else 0.0
        f_nc = fr.at_node(b) if fr is not None else 0.0  # the loads of the step just taken
        vprobe = v[2 * p] * n[0] + v[2 * p + 1] * n[1] - self.needle.speed(d.t)
        res = self.constraint.max_residual(u) if self.constraint is not None else 0.0
        e = d.energy
        return {"t": d.t, "tip_depth": depth, "contact_length": l_c,
                "n_regions": len(self.chain),
                "friction_total": f_total, "friction_nc": f_nc, "rel_velocity_probe": float(vprobe),
                "bottom_force_x": float(d.reaction[0]), "bottom_force_y": float(d.reaction[1]),
                "kinetic_energy": e["kinetic"], "strain_energy": e["strain"],
                "dissipated_energy": e["dissipated"], "external_work": e["external_work"],
                "regions_length": float(fr.lengths.sum()) if fr is not None else 0.0,
                "constraint_residual": res, "solved": int(solved)}

    def run(self, on_step: Callable[[dict], None] | None = None,
            progress: Callable[[int], None] | None = None) -> None:
        """Run to t_end, calling ``on_step(row)`` after every step."""
        for k in range(self.n_steps):
            solved = self.step()
            if on_step is not None:
                t0 = time.perf_counter()
                on_step(self.observables(solved))
                self.times.output += time.perf_counter() - t0
            if progress is not None:
                progress(k + 1)

"""The simulator as the forward model of a calibration: a scene driven by a recording's motion.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration.simulator`.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from needle_dolfinx import scene as sc
from needle_dolfinx.calibration.parameters import RECORDING_KEYS, apply_params
from needle_dolfinx.calibration.sampling import sample_windows, window_means

__all__ = ["FORCES", "DEFAULT_FORCE", "SceneModel", "scene_factory"]

#: The simulated forces a recording can be compared with (see the module docstring).
FORCES = ("needle_force", "friction_total", "bottom_force")

#: The force compared by default.
DEFAULT_FORCE = "needle_force"


def _plain(scene: Mapping) -> dict:
    """A scene as a nested dict of plain values (picklable, no Scene class)."""
    return {sec: dict(keys) for sec, keys in scene.items()}


class SceneModel:
    """A scene driven by a measured motion, as a forward model of a fit (picklable).

    Args:
        scene: the scene (nested dict, validated or not); the fitted keys are overridden
            by ``simulate``'s parameters.
        times: the sample times, s from the first sample: the motion table's times and the
            times the force is returned at.
        displacement: the needle's displacement along its axis from the first sample, m
            (the tip depth is ``needle.depth0`` plus it).
        force: which simulated force (:data:`FORCES`).
        coarse: the ``--quick`` search model: ``mesh.h``, ``mesh.h_path`` and ``time.dt``
            multiplied by ``coarsen``.
        coarsen: the factor of the coarse model.
        coarse_keys: the keys the coarse model multiplies by ``coarsen`` (a subset of
            :attr:`COARSE_KEYS`); None: ``time.dt`` alone for an axisymmetric scene (its
            mesh is cheap beside its steps, and a coarser one moves the resolved tip's
            footprint: docs/design.md, "A 7-key fit in minutes"), else all of them.
        allow_code: the scene may name Python code (its tissue.model), imported by every
            validation of a run's scene; None: as the scene was validated
            (:attr:`needle_dolfinx.scene.Scene.allow_code`).
        reuse: keep the mesh, the integrator and the band of a run for the next one in
            this process (:class:`~needle_dolfinx.simulation.engine.Engine`); False: every
            run builds its simulation anew (the same forces; for measurements).
        comm: the communicator a run's simulation is distributed over (None: this process
            alone, as a fit's runs are); every rank of it must call ``series`` and
            ``simulate`` alike (``compare`` under ``mpirun``). Not pickled.

    Raises:
        SceneError: the scene (with its own values, the motion replaced) does not validate,
            the measured motion takes the tip out of the block, the mesh does not fit the
            memory (:func:`needle_dolfinx.scene.check_resources`), or the force is not one
            this simulator computes; one line, naming the user's input (the recording,
            ``--quick``) where the key is one this model sets.
        ValueError: an unknown ``force``, or times and displacement that do not match.
    """

    def __init__(self, scene: Mapping, times, displacement, *, force: str = DEFAULT_FORCE,
                 coarse: bool = False, coarsen: float = 2.0, coarse_keys: tuple[str, ...] | None = None,
                 allow_code: bool | None = None, reuse: bool = True, comm=None) -> None:
        if force not in FORCES:
            raise ValueError(f"force {force!r}: must be one of {', '.join(FORCES)}")
        axisymmetric = str(_plain(scene).get("mesh", {}).get("dim", "")) == "axisymmetric"
        keys = ((("time.dt",) if axisymmetric else self.COARSE_KEYS) if coarse_keys is None
                else tuple(coarse_keys))
        if not keys or any(k not in self.COARSE_KEYS for k in keys):
            raise ValueError(f"coarse_keys {keys!r}: must be some of {', '.join(self.COARSE_KEYS)}")
        self.coarse_keys = keys
        #: how ``--quick`` maps the coarse solution (:class:`~needle_dolfinx.calibration.fit.FitOptions`):
        #: a coarser Δt alone is a small bias, which one linearized step a fine run corrects
        self.mapping_kind = "linear" if keys == ("time.dt",) else "extraction"
        t = np.asarray(times, dtype=float)
        d = np.asarray(displacement, dtype=float)
        if t.ndim != 1 or t.shape != d.shape or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("SceneModel: times must increase strictly and match the displacement")
        if allow_code is None:
            allow_code = isinstance(scene, sc.Scene) and scene.allow_code
        self.allow_code = bool(allow_code)
        self.scene = _plain(scene)
        self.times, self.displacement = t, d
        self.windows = sample_windows(t)
        self.force, self.coarse, self.coarsen = force, bool(coarse), float(coarsen)
        self.reuse = bool(reuse)
        #: the largest Newton tolerance of a run (``solver.newton_rtol``; None: the scene's);
        #: :func:`~needle_dolfinx.calibration.fit.fit` sets it to diff_step² (central: ³), so that the
        #: iterations' error in a difference quotient, ~ tol / diff_step, stays below its truncation error
        self.newton_rtol_cap: float | None = None
        self._engine = None  # made in the process that runs (not pickled)
        self.comm = comm
        self._last: tuple[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None  # the last series
        self.last_events: dict = {}
        base = self.run_scene({})  # every scene check now, before any simulation
        try:
            sc.check_resources(base)
        except sc.SceneError as e:
            raise sc.SceneError(self._user_terms(str(e), base)) from None
        from needle_dolfinx.resources import WORKER_BYTES
        #: the memory of one run in a worker process, bytes (caps fit's workers)
        self.memory_bytes = sc.estimate_cells(base)[1] + WORKER_BYTES
        if force == "needle_force":
            from needle_dolfinx.simulation.observables import COLUMNS
            if "needle_force" not in COLUMNS:
                raise sc.SceneError("force 'needle_force': this simulator has no needle-force "
                                    "column; use friction_total or bottom_force")
        ms, tm = base.mesh, base.time
        self.resolution = {"mesh.h": ms.h, "mesh.h_path": ms.h_path, "time.dt": tm.dt,
                           "time.t_end": tm.t_end, "n_steps": int(round(tm.t_end / tm.dt)),
                           "coarse": self.coarse, "coarsen": self.coarsen if self.coarse else 1.0,
                           "coarse_keys": list(self.coarse_keys) if self.coarse else [], "force": force}

    def run_scene(self, params: Mapping[str, float]) -> sc.Scene:
        """The validated scene of a run: the parameters applied, coarsened for the search
        model, over the recording's span, no output, its path checked with the recording's
        motion (:func:`~needle_dolfinx.scene.check_motion`), which it then runs.

        Raises:
            SceneError: one line naming the key.
        """
        s = apply_params(self.scene, params)
        s["output"] = {**s.get("output", {}), "interval": 0.0, "figures": False}
        ms, tm = s.setdefault("mesh", {}), s.setdefault("time", {})
        dflt = sc.defaults()
        if self.newton_rtol_cap is not None:
            sv = s.setdefault("solver", {})
            sv["newton_rtol"] = min(float(sv.get("newton_rtol", dflt["solver"]["newton_rtol"])), self.newton_rtol_cap)
        if self.coarse:
            for key in self.coarse_keys:
                sec, name = key.split(".")
                d = s.setdefault(sec, {})
                d[name] = self.coarsen * float(d.get(name, dflt[sec][name]))
        dt = float(tm.get("dt", dflt["time"]["dt"]))
        span = float(self.times[-1])
        if not dt > 0 or not math.isfinite(dt):
            raise sc.SceneError(f"time.dt = {dt!r}: must be > 0 s")
        # whole steps covering the recording (the last sample is never extrapolated)
        tm["t_end"] = dt * max(2, math.ceil(span / dt - 1e-9))
        depth0 = float(s.get("needle", {}).get("depth0", dflt["needle"]["depth0"]))
        reach = float(self.displacement.max()) + depth0
        if reach <= 0:
            raise sc.SceneError(f"the recording's displacement never brings the tip into the tissue "
                                f"(needle.depth0 = {depth0:g} m, largest displacement "
                                f"{self.displacement.max():g} m)")
        # the scene's one-element-a-step check judges the recording's fastest speed
        v = np.abs(np.diff(self.displacement)) / np.diff(self.times)
        k = int(np.argmax(v))
        h_path = float(ms.get("h_path", dflt["mesh"]["h_path"]))
        h_min = h_path if h_path > 0 else float(ms.get("h", dflt["mesh"]["h"]))
        if v[k] * dt > h_min:
            fix = (f"use time.dt <= {h_min / v[k]:.3g} s" if h_min / v[k] >= sc.DT_MIN else
                   "no time.dt >= 1e-9 s follows it: check the scales of the columns")
            raise sc.SceneError(self._user_terms(
                f"time.dt = {dt!r}: the recording moves the needle at up to {v[k]:.3g} m/s "
                f"(t = {self.times[k]:.6g}-{self.times[k + 1]:.6g} s), {v[k] * dt:.3g} m a step, more than "
                f"one element ({'mesh.h_path' if h_path > 0 else 'mesh.h'} = {h_min!r} m); {fix}", s))
        from needle_dolfinx.geometry.needle import TableMotion
        try:  # the path is checked with the recording's own motion, the one that runs
            return sc.from_dict(s, motion=TableMotion(self.times, self.displacement, offset=depth0),
                                allow_code=self.allow_code)
        except sc.SceneError as e:
            raise sc.SceneError(self._user_terms(str(e), s)) from None

    #: The keys a run's scene takes from the recording, not from the user's scene.
    MOTION_KEYS = RECORDING_KEYS
    #: The keys ``--quick`` coarsens.
    COARSE_KEYS = ("mesh.h", "mesh.h_path", "time.dt")

    def _user_terms(self, message: str, scene: Mapping) -> str:
        """A run scene's refusal in the user's terms: a key this model sets from the
        recording (the motion, t_end) is the recording's; a key ``--quick`` coarsened is
        said to be ``--quick``'s."""
        depth0 = float(scene.get("needle", {}).get("depth0", sc.defaults()["needle"]["depth0"]))
        span = float(self.times[-1])
        if "leaves the tissue" in message or message.startswith(("motion.t_insert", "needle.tilt_deg")):
            return (f"the recording's deepest displacement ({self.displacement.max():g} m from needle.depth0 = "
                    f"{depth0:g} m) takes the needle out of the block")
        if message.startswith("motion.speed"):
            v = float(np.max(np.abs(np.diff(self.displacement)) / np.diff(self.times)))
            return (f"the recording moves the needle at up to {v:.3g} m/s, outside "
                    f"{sc.SCHEMA['motion']['speed'].allowed}: check the scales of the columns")
        if message.startswith(self.MOTION_KEYS) or "to time.t_end" in message:
            return f"the recording's span of {span:g} s: {message}"
        key = message.split(" ", 1)[0].rstrip(":")
        if self.coarse and key in self.coarse_keys:
            sec, name = key.split(".")
            mine = self.scene.get(sec, {}).get(name, sc.defaults()[sec][name])
            return (f"--quick's coarse model ({key} {self.coarsen:g} times the scene's {mine!r}): {message}; "
                    f"try without --quick")
        return message

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_engine"] = None  # the structures stay in the process that built them
        state["comm"], state["_last"] = None, None
        return state

    @property
    def engine(self):
        """The :class:`~needle_dolfinx.simulation.engine.Engine` of this process's runs
        (None with ``reuse=False``)."""
        if self._engine is None and self.reuse:
            from needle_dolfinx.simulation.engine import Engine
            self._engine = Engine()
        return self._engine

    def series(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole simulated curve: step times (s, from the first sample, t = 0 included),
        the displacement (m) and the force (N).

        The last curve is kept: asked again with the same parameters (``compare``'s
        figure after its run), it is not simulated twice.

        Raises:
            SceneError: the parameters make a bad scene; DivergenceError: the run diverged.
        """
        key = tuple(sorted((k, float(v)) for k, v in params.items()))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        out = self._series(params)
        self._last = (key, out)
        return out

    def _series(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from mpi4py import MPI
        from needle_dolfinx.simulation import Simulation
        s = self.run_scene(params)
        depth0 = s.needle.depth0
        # one process a run: a fit's runs go to processes of their own (or an MPI pool's)
        comm = MPI.COMM_SELF if self.comm is None else self.comm
        sim = Simulation.from_scene(s, comm=comm, engine=self.engine)  # the recording's motion
        n = np.asarray(sim.needle.n, float)
        ts, ds, fs = [0.0], [0.0], [0.0]  # the tissue at rest, the tip at the first sample's depth
        column = self.force
        timing = sim.puncture_timing()

        def row(r: dict) -> None:
            ts.append(r["t"])
            timing.record(r.get("contact_force", 0.0))
            ds.append(r["tip_depth"] - depth0)
            if column == "bottom_force":
                fs.append(-sum(r[f"bottom_force_{c}"] * n[i] for i, c in enumerate("xyz"[:n.size])))
            else:
                fs.append(r[column])
        sim.run(on_step=row)
        t, d, f = np.array(ts), np.array(ds), np.array(fs)
        count = np.array(timing.count)
        #: the last run's events: its peak contact force (N), its punctures, the ranks it ran on
        self.last_events = {"peak_contact_force_N": float(max(timing.contact_force)), "punctures": int(count[-1]),
                            "ranks": int(sim.comm.size)}
        if self.force == "needle_force" and count[-1] > 0:
            # the contacts puncture in their order along the path: the j-th is contacts[j]
            tapers = [self.release_taper(s, t, d, (count > j).astype(float)) for j in range(len(timing.thresholds))]
            t2, f2 = timing.release(t, f, taper_time=tapers)
            return t2, np.interp(t2, t, d), f2
        return t, d, f

    @staticmethod
    def release_taper(scene: Mapping, t: np.ndarray, d: np.ndarray, punctured: np.ndarray,
                      memory: float = 2.0, speed_change: float = 0.25) -> float:
        """The time over which :func:`~needle_dolfinx.lcm.puncture_timing.release_within_step` tapers its shift, s.

        After the release the tissue springs back with its retardation time τ (c/E of the
        Kelvin-Voigt forms, eqs. 3-4; τ (E + E1)/E of the Zener solid), and the curve of
        a release one step later stays delayed by Δt while it does: the shift tapers over
        ``memory`` τ. It ends before the needle's speed changes (the hold, the retraction:
        a kink of the force fixed in time by the motion), at the first step after the
        release whose speed differs from the speed at the release by ``speed_change`` of it.

        Args:
            scene: the validated scene of the run.
            t: the step times, s; d: the displacement at them, m.
            punctured: 0/1 at the step times.
            memory: the taper in retardation times.
            speed_change: the relative change of the speed that ends it.

        Returns:
            The taper time, s (0: the taper's fewest steps alone).
        """
        tis = scene["tissue"]
        model = str(tis.get("model", "kelvin-voigt"))
        E = float(tis["E"])
        if model == "zener":
            tau = float(tis["tau"]) * (E + float(tis["E1"])) / E
        elif model in ("kelvin-voigt", "neo-hookean"):
            tau = float(tis["c"]) / E
        else:  # a user's form: its time scale is unknown
            return 0.0
        hit = np.flatnonzero(np.asarray(punctured) > 0.5)
        if hit.size == 0 or hit[0] < 1 or hit[0] >= t.size - 2:
            return 0.0
        n = int(hit[0])
        v = np.diff(d) / np.diff(t)  # v[k]: the speed over step k + 1
        v0 = v[n - 1]
        changed = np.flatnonzero(np.abs(v[n:] - v0) > speed_change * max(abs(v0), 1e-12))
        end = t[n + int(changed[0])] if changed.size else t[-1]
        return float(max(0.0, min(memory * tau, end - t[n + 1])))

    #: The keys whose force acts only once the needle has punctured the surface.
    EVENT_KEYS = ("puncture.force", "cutting.force")

    def inactive(self, params: Mapping[str, float]) -> dict[str, tuple[str, float | None]]:
        """The fitted keys whose event never happens in a run at ``params`` (one run here
        when ``params`` holds a key of :data:`EVENT_KEYS`): a puncture force above the
        model's peak contact force, a cutting force without a puncture.

        Args:
            params: the fitted values, key -> SI value.

        Returns:
            key -> (why, in one line; a start from which it acts, or None): the puncture
            force 0.8 × the peak contact force. Empty when the needle punctures.
        """
        keys = [k for k in params if k in self.EVENT_KEYS]
        if not keys:
            return {}
        self.series(params)
        if self.last_events["punctures"] > 0:
            return {}
        peak = self.last_events["peak_contact_force_N"]
        out: dict[str, tuple[str, float | None]] = {}
        for k in keys:
            if k == "puncture.force":
                out[k] = (f"the puncture never happened in the model: {k} = {params[k]:.4g} N is above the "
                          f"model's peak contact force {peak:.4g} N", 0.8 * peak if peak > 0 else None)
            else:
                out[k] = ("the cutting force never acts: the needle never punctures in the model", None)
        return out

    def simulate(self, params: Mapping[str, float]) -> np.ndarray:
        """The simulated force as the recording's sensor reads it, N: at each sample, the
        mean of the curve (piecewise linear between the steps; a puncture located within
        its step, :func:`~needle_dolfinx.lcm.puncture_timing.release_within_step`) over the sample's window
        (:func:`~needle_dolfinx.calibration.sampling.sample_windows`), so that a drop
        shorter than the sample spacing moves some sample whatever its time."""
        t, _, f = self.series(params)
        return window_means(t, f, *self.windows)


def scene_factory(force: str = DEFAULT_FORCE, coarsen: float = 2.0, coarse_keys: tuple[str, ...] | None = None,
                  comm=None):
    """The :class:`~needle_dolfinx.calibration.ModelFactory` of the simulator.

    Args:
        force: the simulated force compared with the recording (:data:`FORCES`).
        coarsen: the factor on ``mesh.h``, ``mesh.h_path`` and ``time.dt`` of the
            ``--quick`` search model.
        coarse_keys: which of those keys it multiplies (default all three).
        comm: the communicator of every run (:class:`SceneModel`; None: one process a run).

    Returns:
        ``factory(scene, times, displacement, coarse=False) -> SceneModel``.
    """
    if force not in FORCES:
        raise ValueError(f"force {force!r}: must be one of {', '.join(FORCES)}")

    def factory(scene, times, displacement, *, coarse: bool = False) -> SceneModel:
        return SceneModel(scene, times, displacement, force=force, coarse=coarse, coarsen=coarsen,
                          coarse_keys=coarse_keys, comm=comm)
    return factory

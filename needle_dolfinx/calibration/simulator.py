"""The simulator as the forward model of a calibration: a scene driven by a recording's motion.

:mod:`needle_dolfinx.calibration` fits any :class:`~needle_dolfinx.calibration.ForwardModel`;
this module supplies the one that runs the simulator. :class:`SceneModel` holds a scene and
a recording's motion table as plain data (it is sent to the worker processes); every
``simulate(params)`` builds a :class:`~needle_dolfinx.simulation.Simulation` from the scene
with the parameters applied (``Simulation.from_scene(scene, motion=TableMotion(...))``,
the scene's own [motion] replaced by the measured displacement), runs it over the
recording's time span and samples the simulated force at the measured times.
:func:`scene_factory` makes the :class:`~needle_dolfinx.calibration.ModelFactory` that
``fit``/``compare`` call; ``coarse=True`` gives the ``--quick`` search model.

The force compared (``force``):

- ``needle_force``: the axial force of the tissue on the needle, positive resisting
  insertion (what a load cell on the needle reads);
- ``friction_total``: the friction along the shaft alone (eq. 15 summed over the regions),
  positive resisting insertion;
- ``bottom_force``: the bottom's reaction along the needle axis, -(R · n), equal to the
  needle force in a quasi-static state (global equilibrium).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from needle_dolfinx import scene as sc
from needle_dolfinx.calibration.parameters import apply_params
from needle_dolfinx.calibration.sampling import sample_windows, window_means

__all__ = ["FORCES", "DEFAULT_FORCE", "SceneModel", "scene_factory", "release_within_step"]

#: The simulated forces a recording can be compared with (see the module docstring).
FORCES = ("needle_force", "friction_total", "bottom_force")

#: The force compared by default.
DEFAULT_FORCE = "needle_force"


#: Steps over which the post-puncture curve's time shift of :func:`release_within_step`
#: tapers to zero.
RELEASE_TAPER = 10

#: Points inside the drop of :func:`release_within_step` that draw its smooth step.
DROP_POINTS = 15


def release_within_step(t: np.ndarray, f: np.ndarray, contact: np.ndarray, punctured: np.ndarray,
                        threshold, taper: int = RELEASE_TAPER,
                        taper_time=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Move each puncture released at a whole step to the crossing within the step.

    The simulator punctures at the end of the first step n whose contact force reaches
    ``threshold`` (``puncture.force``, or a layer interface's ``layers.puncture_force``)
    and releases the contact in step n + 1: the drop takes [t_n, t_{n+1}] and moves by
    whole steps as the threshold changes, so that a finite difference in a parameter that
    sets the crossing sees 0 or a one-step jump. Here the crossing t* in (t_{n-1}, t_n] is
    located on the contact force interpolated linearly between steps n-1 and n; step n's
    row is replaced by the force interpolated the same way at t* (the curve reaches the
    threshold, never beyond it), and the curve after it is moved earlier by s = t_n - t*,
    the shift tapering linearly to 0 over T = max(``taper`` Δt, ``taper_time``) from
    t_{n+1} (the times stay increasing). The drop keeps the one step Δt it takes in the
    simulation, from t* to t_{n+1} - s = t* + Δt, as a smooth step (zero slope at both
    ends), so that every sample's force is continuously differentiable in the threshold:
    a vertical drop would jump at each sample it passes and leave the least-squares cost a
    staircase in the parameters that set t*; a straight one has a kink where a sample meets
    either end, the minimum found sits on one, and a finite difference there sees the
    drop's slope on one side only (the standard errors then far too small). A crossing
    moving through a step boundary changes the curve by O(Δt |dF/dt|), not by the drop.
    Several punctures (the surface, then interfaces) are moved alike, each by its own
    shift; a later one whose taper has not ended is moved on the earlier one's shifted
    times.

    Args:
        t: step times, s (increasing, with the initial state first).
        f: the force at those times, N.
        contact: the contact force at those times, N (the contact that punctures next).
        punctured: the number of punctures so far at those times (0/1 for one): a puncture
            at each row where it grows.
        threshold: the puncture force of each puncture in turn, N (one value: every one).
        taper: the fewest steps over which a shift tapers to 0.
        taper_time: the least time over which it tapers, s, for each puncture in turn (one
            value: every one): the tissue's memory of the release
            (:meth:`SceneModel.release_taper`); a shorter taper leaves the curve of a
            release one step later delayed by Δt where it still relaxes.

    Returns:
        (times, force); the input unchanged without a puncture. A puncture at the first row
        or the last, or in the step right after another, stays at its whole step (no
        crossing can be located).
    """
    p = np.asarray(punctured, float)
    rows = [int(i) for i in np.flatnonzero(np.diff(p) > 0.5) + 1]
    total = int(round(p[-1])) if p.size else 0
    thresholds = np.broadcast_to(np.asarray(threshold, float), (max(total, 1),))
    tapers = np.broadcast_to(np.asarray(taper_time, float), (max(total, 1),))
    # (n, t*, f*, start of the shift t_{n+1}, s, its taper's span)
    events: list[tuple[int, float, float, float, float, float]] = []
    for n in rows:
        # the puncture at row n is the one after the p[n - 1] before it
        j = min(int(round(p[n - 1])), thresholds.size - 1)
        thr, tt = thresholds[j], tapers[j]
        if n < 1 or n >= t.size - 1 or (events and n <= events[-1][0] + 1):
            continue
        rise = contact[n] - contact[n - 1]
        w = 1.0 if rise <= 0 else (float(thr) - contact[n - 1]) / rise
        w = float(np.clip(w, 1e-6, 1.0))  # after t_{n-1}: the times stay increasing
        t_star = t[n - 1] + w * (t[n] - t[n - 1])
        f_star = f[n - 1] + w * (f[n] - f[n - 1])
        span = max(max(taper, 1) * (t[n] - t[n - 1]), float(tt))
        events.append((n, t_star, f_star, t[n + 1], t[n] - t_star, span))
    if not events:
        return t, f

    def moved(x):
        # every shift whose start x has reached, each tapering linearly over its span (a
        # weight continuous in the times, so that a span moving with the parameters moves
        # the curve continuously too)
        x = np.asarray(x, float)
        out = x.copy()
        for _, _, _, t0, s, span in events:
            out -= np.where(x >= t0, s * np.clip(1.0 - (x - t0) / span, 0.0, 1.0), 0.0)
        return out

    # the drop as a smooth step S(x) = 3x² - 2x³ (DROP_POINTS inside it): every sample's force
    # is then continuously differentiable in t*, where a straight drop has a kink wherever
    # a sample meets either end of it (and the minimum found sits on one)
    x = np.arange(1, DROP_POINTS + 1) / (DROP_POINTS + 1)
    ts, fs, i = [], [], 0
    for n, t_star, f_star, t0, _, _ in events:
        a, b = float(moved(t_star)), float(moved(t0))
        ts += [moved(t[i:n]), [a], a + (b - a) * x]
        fs += [f[i:n], [f_star], f_star + (f[n + 1] - f_star) * x * x * (3.0 - 2.0 * x)]
        i = n + 1
    ts.append(moved(t[i:]))
    fs.append(f[i:])
    return np.concatenate(ts), np.concatenate(fs)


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

    Raises:
        SceneError: the scene (with its own values, the motion replaced) does not validate,
            the measured motion takes the tip out of the block, or the force is not one
            this simulator computes; one line.
        ValueError: an unknown ``force``, or times and displacement that do not match.
    """

    def __init__(self, scene: Mapping, times, displacement, *, force: str = DEFAULT_FORCE,
                 coarse: bool = False, coarsen: float = 2.0) -> None:
        if force not in FORCES:
            raise ValueError(f"force {force!r}: must be one of {', '.join(FORCES)}")
        t = np.asarray(times, dtype=float)
        d = np.asarray(displacement, dtype=float)
        if t.ndim != 1 or t.shape != d.shape or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("SceneModel: times must increase strictly and match the displacement")
        self.scene = _plain(scene)
        self.times, self.displacement = t, d
        self.windows = sample_windows(t)
        self.force, self.coarse, self.coarsen = force, bool(coarse), float(coarsen)
        base = self.run_scene({})  # every scene check now, before any simulation
        if force == "needle_force":
            from needle_dolfinx.simulation.observables import COLUMNS
            if "needle_force" not in COLUMNS:
                raise sc.SceneError("force 'needle_force': this simulator has no needle-force "
                                    "column; use friction_total or bottom_force")
        ms, tm = base["mesh"], base["time"]
        self.resolution = {"mesh.h": ms["h"], "mesh.h_path": ms["h_path"], "time.dt": tm["dt"],
                           "time.t_end": tm["t_end"], "n_steps": int(round(tm["t_end"] / tm["dt"])),
                           "coarse": self.coarse, "coarsen": self.coarsen if self.coarse else 1.0,
                           "force": force}

    def run_scene(self, params: Mapping[str, float]) -> sc.Scene:
        """The validated scene of a run: the parameters applied, coarsened for the search
        model, over the recording's span, no output; its [motion] (phases or table) replaced
        by one insertion at the recording's fastest speed to its deepest point, so that the
        scene's path checks see the measured motion (the simulation itself is driven by the
        recording).

        Raises:
            SceneError: one line naming the key.
        """
        s = apply_params(self.scene, params)
        s["output"] = {**s.get("output", {}), "interval": 0.0, "figures": False}
        ms, tm = s.setdefault("mesh", {}), s.setdefault("time", {})
        dflt = sc.defaults()
        if self.coarse:
            for key in ("h", "h_path"):
                ms[key] = self.coarsen * float(ms.get(key, dflt["mesh"][key]))
            tm["dt"] = self.coarsen * float(tm.get("dt", dflt["time"]["dt"]))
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
            raise sc.SceneError(f"time.dt = {dt!r}: the recording moves the needle at up to {v[k]:.3g} m/s "
                                f"(t = {self.times[k]:.6g}-{self.times[k + 1]:.6g} s), "
                                f"{v[k] * dt:.3g} m a step, more than one element "
                                f"({'mesh.h_path' if h_path > 0 else 'mesh.h'} = {h_min!r} m); "
                                f"use time.dt <= {h_min / v[k]:.3g} s")
        speed = float(v[k]) if v[k] > 0 else float(s.get("motion", {}).get("speed", dflt["motion"]["speed"]))
        s["motion"] = {**s.get("motion", {}), "speed": speed, "t_insert": (reach - depth0) / speed,
                       "t_hold": 0.0, "t_retract": 0.0, "t_rest": 0.0, "table": ""}
        try:
            return sc.from_dict(s)
        except sc.SceneError as e:
            if "needle.angle_deg" in str(e) and "leaves the tissue" in str(e):
                raise sc.SceneError(f"the recording's deepest displacement ({self.displacement.max():g} m "
                                    f"from needle.depth0 = {depth0:g} m) takes the needle out of the "
                                    f"block") from None
            raise

    def series(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole simulated curve: step times (s, from the first sample, t = 0 included),
        the displacement (m) and the force (N).

        Raises:
            SceneError: the parameters make a bad scene; DivergenceError: the run diverged.
        """
        from needle_dolfinx.geometry.needle import TableMotion
        from needle_dolfinx.simulation import Simulation
        s = self.run_scene(params)
        depth0 = s["needle"]["depth0"]
        sim = Simulation.from_scene(s, motion=TableMotion(self.times, self.displacement, offset=depth0))
        n = np.asarray(sim.needle.n, float)
        ts, ds, fs = [0.0], [0.0], [0.0]  # the tissue at rest, the tip at the first sample's depth
        cs, ps = [0.0], [0]
        column = self.force
        # every contact that punctures, the surface's and the interfaces', top first
        lcm = sim.lcm
        contacts = ([lcm.contact] if lcm.contact is not None else []) + list(lcm.interfaces)

        def row(r: dict) -> None:
            ts.append(r["t"])
            ps.append(sum(ct.punctured for ct in contacts))
            ds.append(r["tip_depth"] - depth0)
            cs.append(r.get("contact_force", 0.0))
            if column == "bottom_force":
                fs.append(-sum(r[f"bottom_force_{c}"] * n[i] for i, c in enumerate("xyz"[:n.size])))
            else:
                fs.append(r[column])
        sim.run(on_step=row)
        t, d, f = np.array(ts), np.array(ds), np.array(fs)
        count = np.array(ps)
        if self.force == "needle_force" and count[-1] > 0:
            # the contacts puncture in their order along the path: the j-th is contacts[j]
            thresholds = [ct.puncture_force for ct in contacts if ct.punctured]
            tapers = [self.release_taper(s, t, d, (count > j).astype(float)) for j in range(len(thresholds))]
            t2, f2 = release_within_step(t, f, np.array(cs), count, thresholds, taper_time=tapers)
            return t2, np.interp(t2, t, d), f2
        return t, d, f

    @staticmethod
    def release_taper(scene: Mapping, t: np.ndarray, d: np.ndarray, punctured: np.ndarray,
                      memory: float = 2.0, speed_change: float = 0.25) -> float:
        """The time over which :func:`release_within_step` tapers its shift, s.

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

    def simulate(self, params: Mapping[str, float]) -> np.ndarray:
        """The simulated force as the recording's sensor reads it, N: at each sample, the
        mean of the curve (piecewise linear between the steps; a puncture located within
        its step, :func:`release_within_step`) over the sample's window
        (:func:`~needle_dolfinx.calibration.sampling.sample_windows`), so that a drop
        shorter than the sample spacing moves some sample whatever its time."""
        t, _, f = self.series(params)
        return window_means(t, f, *self.windows)


def scene_factory(force: str = DEFAULT_FORCE, coarsen: float = 2.0):
    """The :class:`~needle_dolfinx.calibration.ModelFactory` of the simulator.

    Args:
        force: the simulated force compared with the recording (:data:`FORCES`).
        coarsen: the factor on ``mesh.h``, ``mesh.h_path`` and ``time.dt`` of the
            ``--quick`` search model.

    Returns:
        ``factory(scene, times, displacement, coarse=False) -> SceneModel``.
    """
    if force not in FORCES:
        raise ValueError(f"force {force!r}: must be one of {', '.join(FORCES)}")

    def factory(scene, times, displacement, *, coarse: bool = False) -> SceneModel:
        return SceneModel(scene, times, displacement, force=force, coarse=coarse, coarsen=coarsen)
    return factory

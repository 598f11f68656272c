"""``fit`` and ``compare`` on a recording file, end to end, for any forward-model factory.

What the two commands do, in the order that puts every check before any simulation:
parse ``--params`` against the scene, read and validate the recording, check the results
folder, tare the force, turn the displacement into the motion table; then build the
forward model(s) from the factory, fit (or run once) and write the folder.
The simulator supplies only the factory: ``factory(scene, times, displacement,
coarse=False) -> ForwardModel``, the scene driven by that motion.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Mapping, Protocol

import numpy as np

from needle_dolfinx.calibration.fit import FitResult, fit
from needle_dolfinx.calibration.forward import ForwardModel, capped_jobs
from needle_dolfinx.calibration.fit_files import (COMPARE_FILES, FIT_FILES, ResultsError, write_compare_files,
                                               write_fit_files, write_running_fit)
from needle_dolfinx.calibration.parameters import RECORDING_KEYS, parse_params
from needle_dolfinx.calibration.trials import Trials, end_to_end, per_trial
from needle_dolfinx import signals
from needle_dolfinx.output import check_out_dir, claim
from needle_dolfinx.inputs.recording import (MOTION_NOISE_FACTOR, Recording, Tare, denoised_displacement,
                                     displacement_noise, motion_samples, read_recording, tare)

__all__ = ["ModelFactory", "Prepared", "prepare", "fit_recording", "compare_recording",
           "default_out"]


class ModelFactory(Protocol):
    """Builds the forward model of a scene driven by a measured motion.

    Args:
        scene: the scene (nested dict); its own motion is replaced by the table.
        times: the motion table's times, s from the recording's first sample (also the
            times the model must return the force at).
        displacement: the needle's displacement along its axis from the first row, m.
        coarse: the ``--quick`` search model (coarser mesh and Δt) instead of the scene's
            own resolution.
    """

    def __call__(self, scene: Mapping, times: np.ndarray, displacement: np.ndarray, *,
                 coarse: bool = False) -> ForwardModel:
        ...


class Prepared:
    """A recording read, tared and turned into a motion table.

    Attributes:
        recording: the recording as read (SI).
        tare: how the force was tared.
        times: sample times from the first one, s.
        displacement: displacement from the first row, m.
        force: the tared force, N.
    """

    def __init__(self, recording: Recording, tare_: Tare, times, displacement, motion: dict | None = None):
        self.recording = recording
        self.tare = tare_
        self.times = times
        self.displacement = displacement
        self.motion = dict(motion or {})
        assert recording.force is not None  # read with the force column (prepare)
        self.force: np.ndarray = recording.force - tare_.offset

    def info(self) -> dict:
        """What fit.json and compare.json say about the recording."""
        r = self.recording
        return {"file": Path(r.path).name, "columns": ",".join(str(c) for c in r.columns.values()),
                "n_samples": int(r.n), "duration_s": float(r.t[-1] - r.t[0]),
                "t0_s": float(r.t[0]), "mean_rate_Hz": float((r.n - 1) / (r.t[-1] - r.t[0])),
                "tare": self.tare.as_dict(), "motion": self.motion}


def prepare(path: str | Path, columns: str, *, tare_mode: str = "force",
            depth0: float | None = None, motion_tolerance: float | None = None) -> Prepared:
    """Read, validate and tare a recording, and denoise its displacement.

    Args:
        path: the CSV file.
        columns: the column spec (``t=...,depth=...,force=...``).
        tare_mode: ``force`` (the initial plateau), ``depth`` (the tip above the surface
            by ``depth0``) or ``none``.
        depth0: the tip's depth at the first sample, m (for ``tare_mode="depth"``).
        motion_tolerance: the displacement that drives the simulation is the
            piecewise-linear path within this distance (m) of every measured sample
            (:func:`~needle_dolfinx.inputs.recording.denoised_displacement`); None (default):
            :data:`~needle_dolfinx.inputs.recording.MOTION_NOISE_FACTOR` times the measured
            displacement's noise level; 0: the measured rows as they are.

    Raises:
        SpecError, RecordingError: a bad spec or file (one line).
        ValueError: a bad ``tare_mode``.
    """
    rec = read_recording(path, columns)
    assert rec.force is not None  # read_recording requires it (its default ``required``)
    if tare_mode == "force":
        ta = tare(rec.t, rec.force)
    elif tare_mode == "depth":
        if depth0 is None:
            raise ValueError("tare from the depth needs the tip's depth at the first sample (depth0)")
        ta = tare(rec.t, rec.force, rec.depth, depth0=depth0)
    elif tare_mode == "none":
        ta = Tare(0.0, 0, None, 0, float(rec.t[0]), 0.0, "none", "not tared (asked for)")
    else:
        raise ValueError(f"tare {tare_mode!r}: must be 'force', 'depth' or 'none'")
    times, measured = motion_samples(rec)
    noise = displacement_noise(times, measured)
    tol = MOTION_NOISE_FACTOR * noise if motion_tolerance is None else float(motion_tolerance)
    disp, rows = denoised_displacement(times, measured, tol)
    motion = {"noise_m": noise, "tolerance_m": tol, "rows": rows,
              "largest_change_m": float(np.max(np.abs(disp - measured)))}
    return Prepared(rec, ta, times, disp, motion)


#: Seconds between the rewrites of a running fit's fit.json.
RUNNING_INTERVAL = 2.0


def default_out(kind: str, recording: str | Path, n: int = 1) -> Path:
    """``results/<kind>-<recording's name>`` (``-and-<n - 1>`` for ``n`` recordings)."""
    return Path("results") / (f"{kind}-{Path(recording).stem}" + (f"-and-{n - 1}" if n > 1 else ""))


def _series(model, params):
    f = getattr(model, "series", None)
    return f(params) if callable(f) else None


class _EndToEnd:
    """Several recordings read and tared, as one :class:`Prepared` (their samples end to end)."""

    def __init__(self, preps: list[Prepared]) -> None:
        self.preps = preps
        self.times, self.offsets = end_to_end([p.times for p in preps])
        self.displacement = np.concatenate([p.displacement for p in preps])
        self.force = np.concatenate([p.force for p in preps])
        self.sizes = [p.times.size for p in preps]
        self.names = [Path(p.recording.path).name for p in preps]
        self.goodness: dict = {}

    def info(self) -> dict:
        return {"trials": [{**p.info(), "offset_s": off} for p, off in zip(self.preps, self.offsets)],
                **({"spread": self.goodness} if self.goodness else {})}


def fit_recording(path: str | Path | list, columns: str, scene: Mapping, params: str,
                  factory: ModelFactory, *, out: str | Path | None = None, quick: bool = False,
                  jobs: int | None = None, overwrite: bool = False, tare_mode: str = "force",
                  figure: bool = True, progress: Callable[[dict], None] | None = None,
                  motion_tolerance: float | None = None, warn: Callable[[str], None] | None = None,
                  **options) -> tuple[FitResult, Path]:
    """``needle-dolfinx fit``: fit a scene's parameters to a recording and write the folder.

    Args:
        path: the recording (CSV), or several (a list): their trials fitted at once with
            shared parameters, end to end (:mod:`~needle_dolfinx.calibration.trials`), each
            tared alone; fit.json's ``recording`` has each trial's RMSE and their spread.
        columns: its column spec (every recording's).
        scene: the scene (nested dict) whose values are the starts.
        params: the ``--params`` spec.
        factory: builds the forward models (:class:`ModelFactory`).
        out: the results folder (default ``results/fit-<recording>``).
        quick: search with the factory's coarse model, finish with one fine run.
        jobs: processes for the forward runs (None: the core count).
        overwrite: allow a non-empty results folder.
        tare_mode: see :func:`prepare` (``depth`` uses the scene's ``needle.depth0``).
        figure: draw fit.png (not for an interrupted fit).
        progress: called as :func:`~needle_dolfinx.calibration.fit.fit`'s ``progress``.
        motion_tolerance: see :func:`prepare` (None: from the displacement's noise).
        warn: called with one line when the inputs are checked and ``jobs`` is capped to
            what the free memory holds (:func:`~needle_dolfinx.calibration.forward.capped_jobs`).
        options: passed to :func:`~needle_dolfinx.calibration.fit.fit` (smoothing, max_nfev, ...).

    Returns:
        (the fit, the folder). While the fit runs, fit.json says ``running`` with the best
        point so far, rewritten every :data:`RUNNING_INTERVAL` s; a stop (Ctrl-C) ends it as
        ``interrupted`` with that point, fitted.toml and fit_timeseries.csv written.

    Raises:
        ParamsError, SpecError, RecordingError, ResultsError: bad input, before any simulation;
        ResultsError also when the folder cannot be written at the end (its line holds the
        fitted values).
    """
    paths = [path] if isinstance(path, (str, Path)) else list(path)
    out = Path(out) if out is not None else default_out("fit", paths[0], len(paths))
    check_out_dir(out, overwrite, files=FIT_FILES)  # the cheap checks first
    pars = parse_params(params, scene, fixed=RECORDING_KEYS)
    depth0 = scene.get("needle", {}).get("depth0") if tare_mode == "depth" else None
    preps = [prepare(p, columns, tare_mode=tare_mode, depth0=depth0, motion_tolerance=motion_tolerance)
             for p in paths]
    prep: Prepared | _EndToEnd
    model: ForwardModel
    coarse: ForwardModel | None
    if len(preps) == 1:
        prep = preps[0]
        options.setdefault("tare_samples", prep.tare.n_samples)
        model = factory(scene, prep.times, prep.displacement, coarse=False)  # checks the scene: no run
        coarse = factory(scene, prep.times, prep.displacement, coarse=True) if quick else None
    else:  # each trial tared alone: no one offset error to propagate
        prep = _EndToEnd(preps)
        options.setdefault("tare_samples", 0)
        model = Trials([factory(scene, p.times, p.displacement, coarse=False) for p in preps], prep.sizes)
        coarse = Trials([factory(scene, p.times, p.displacement, coarse=True) for p in preps],
                        prep.sizes) if quick else None
    jobs, capped = capped_jobs(jobs, model)
    if capped is not None and warn is not None:
        warn(capped)
    with claim(out, files=FIT_FILES, overwrite=overwrite) as held, \
            signals.watchdog(held.path / "fit.json"):
        return _fit_into(held.path, prep, scene, pars, model, coarse, jobs, figure, progress, options)


def _fit_into(folder: Path, prep, scene: Mapping, pars, model, coarse, jobs, figure, progress,
              options) -> tuple[FitResult, Path]:
    start = {p.key: p.start for p in pars}
    try:  # the folder's record from the start: ours, and "running" for the watchdog
        write_running_fit(folder, {"stage": "start", "best_params": None, "best_rmse_N": None,
                                   "n_simulations": 0, "elapsed_s": 0.0}, start, prep.info())
    except OSError:  # a full disk: the fit goes on, the final write reports it
        pass
    written = [-float("inf")]

    def running(info: dict) -> None:
        if progress is not None:
            progress(info)
        if info["elapsed_s"] - written[0] >= RUNNING_INTERVAL:
            written[0] = info["elapsed_s"]
            try:
                write_running_fit(folder, info, start, prep.info())
            except OSError:  # a full disk must not end the fit; the final write reports it
                pass
    res = fit(model, prep.times, prep.force, pars, jobs=jobs, coarse=coarse, progress=running, **options)
    done = res.status not in ("failed", "interrupted")
    if isinstance(prep, _EndToEnd) and np.all(np.isfinite(res.simulated)):
        prep.goodness = per_trial(res.measured, res.simulated, prep.sizes, prep.names)
    try:
        write_fit_files(folder, res, prep.times, prep.displacement, recording=prep.info(), scene=scene,
                        series=_series(model, res.params) if figure and done else None,
                        figure=figure and res.status != "interrupted")
    except OSError as e:  # a full disk: the values, at least, in the one line
        values = ", ".join(f"{k} = {v:.6g}" for k, v in res.params.items())
        raise ResultsError(f"--out {str(folder)!r}: the fit ended ({res.status}: {values}) but its folder "
                           f"could not be written: {e.strerror or e}") from None
    return res, folder


def compare_recording(scene: Mapping, path: str | Path, columns: str, factory: ModelFactory, *,
                      out: str | Path | None = None, overwrite: bool = False,
                      tare_mode: str = "force", figure: bool = True,
                      motion_tolerance: float | None = None, comm=None) -> tuple[dict, Path]:
    """``needle-dolfinx compare``: run a scene driven by a recording's motion, compare the force.

    Args:
        scene: the scene (nested dict).
        path: the recording (CSV); columns: its column spec.
        factory: builds the forward model (:class:`ModelFactory`); with ``comm``, one whose
            runs are distributed over it (``scene_factory(comm=...)``).
        out: the results folder (default ``results/compare-<recording name>``).
        overwrite: allow a non-empty results folder.
        tare_mode: see :func:`prepare`.
        figure: draw compare.png.
        motion_tolerance: see :func:`prepare` (None: from the displacement's noise).
        comm: the ranks that run the simulation together (``mpirun``); every rank calls
            this alike, reads and checks the inputs, and rank 0 alone claims and writes
            the folder. None: this process alone.

    Returns:
        (the metrics written to compare.json, the folder), on every rank.

    Raises:
        SpecError, RecordingError, ResultsError: bad input, before the simulation (on every
        rank: the checks are the same reads);
        RuntimeError: the simulation failed (one line).
    """
    out = Path(out) if out is not None else default_out("compare", path)
    check_out_dir(out, overwrite, files=COMPARE_FILES)  # the cheap checks first
    depth0 = scene.get("needle", {}).get("depth0") if tare_mode == "depth" else None
    prep = prepare(path, columns, tare_mode=tare_mode, depth0=depth0, motion_tolerance=motion_tolerance)
    model = factory(scene, prep.times, prep.displacement, coarse=False)  # checks the scene: no run
    if comm is None or comm.size == 1:
        with claim(out, files=COMPARE_FILES, overwrite=overwrite) as held:
            return _compare_into(held.path, prep, model, figure), out
    comm.barrier()  # every rank has checked the folder before rank 0 claims it
    if comm.rank != 0:
        error = comm.bcast(None, root=0)
        if error is not None:
            raise ResultsError(error)
        _run_compare(prep, model, figure)
        metrics, error = comm.bcast(None, root=0)
        if error is not None:
            raise ResultsError(error)
        return metrics, out
    try:
        held = claim(out, files=COMPARE_FILES, overwrite=overwrite)
    except ResultsError as e:  # another command took the folder since the check
        comm.bcast(str(e), root=0)
        raise
    comm.bcast(None, root=0)
    with held:
        sim, series, wall = _run_compare(prep, model, figure)
        try:
            metrics = _write_compare(held.path, prep, model, sim, series, wall, figure)
        except Exception as e:  # the other ranks wait for the outcome: they raise too
            comm.bcast((None, f"compare: rank 0 could not write {held.path}: {e}"), root=0)
            raise
    comm.bcast((metrics, None), root=0)
    return metrics, out


def _run_compare(prep: Prepared, model, figure: bool):
    """(the simulated force at the samples, the whole curve or None, the run's wall time)."""
    t0 = time.perf_counter()
    sim = np.asarray(model.simulate({}), float)
    wall = time.perf_counter() - t0
    if sim.shape != prep.force.shape or not np.all(np.isfinite(sim)):
        raise RuntimeError(f"compare: the simulation returned {sim.shape} values (expected "
                           f"{prep.force.shape}) or non-finite ones")
    return sim, _series(model, {}) if figure else None, wall


def _write_compare(folder: Path, prep: Prepared, model, sim, series, wall: float, figure: bool) -> dict:
    info = {"recording": prep.info(), "resolution": dict(getattr(model, "resolution", {}) or {}),
            "wall_s": wall, "ranks": int(dict(getattr(model, "last_events", {}) or {}).get("ranks", 1))}
    return write_compare_files(folder, prep.times, prep.displacement, prep.force, sim, info=info,
                               series=series, figure=figure)


def _compare_into(folder: Path, prep: Prepared, model, figure: bool) -> dict:
    sim, series, wall = _run_compare(prep, model, figure)
    return _write_compare(folder, prep, model, sim, series, wall, figure)

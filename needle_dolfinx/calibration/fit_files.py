"""The files of a fit or a comparison (the folder's guard is every command's, :mod:`needle_dolfinx.output`).

A fit folder holds ``fit.json`` (:meth:`FitResult.as_dict` with the recording and its tare),
``fit_timeseries.csv`` (t, depth, measured and simulated force, residual at every sample)
and ``fit.png``; ``fitted.toml`` (the scene with the fitted values) when a scene is given.
A comparison folder holds ``compare.json`` and ``compare.png``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from needle_dolfinx.calibration.fit import FitResult
from needle_dolfinx.calibration.parameters import apply_params
from needle_dolfinx.calibration.statistics import compare_curves, detect_puncture
from needle_dolfinx.output import OutputError, claim, marker, replacing, write_file
from needle_dolfinx.plotting import fit_width

__all__ = ["FIT_FILES", "COMPARE_FILES", "ResultsError", "write_fit", "write_compare", "plot_curves"]


#: The files of a fit's folder and of a comparison's (``--overwrite`` replaces these only).
FIT_FILES = ("fit.json", "fit_timeseries.csv", "fit.png", "fitted.toml")
COMPARE_FILES = ("compare.json", "compare.png")

#: A results folder that cannot be used or written (the guard's error, every command's).
ResultsError = OutputError


def _json(path: Path, data: dict) -> None:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.generic):
            return clean(x.item())
        return x
    write_file(path, json.dumps({**clean(data), "versions": marker()}, indent=2) + "\n")


def write_running_fit(folder: Path, info: Mapping, start: Mapping, recording: Mapping | None = None) -> None:
    """fit.json of a fit still running: ``status`` ``running``, the stage, the runs so far
    and the best point so far (``params``, ``rmse_N``), for a fit that may yet be killed.

    Args:
        folder: the fit's folder (made already).
        info: the fit's progress (:func:`~needle_dolfinx.calibration.fit.fit`'s ``progress``).
        start: the starts, key -> value.
        recording: what to say about the recording.
    """
    data = {"status": "running", "message": f"running: {info['stage']}",
            "params": info["best_params"] or dict(start), "start": dict(start),
            "rmse_N": info["best_rmse_N"], "n_simulations": info["n_simulations"],
            "wall_s": info["elapsed_s"]}
    if recording is not None:
        data["recording"] = dict(recording)
    _json(folder / "fit.json", data)


def plot_curves(path: Path, t, depth, measured, simulated, title: str,
                series: tuple | None = None, puncture: bool = True) -> Path:
    """Measured and simulated force against time and against displacement, residuals beneath.

    Args:
        path: the PNG to write.
        t: sample times, s; depth: displacement, m; measured, simulated: forces, N, at t.
        title: the figure's title.
        series: optionally the model's whole (t, depth, force), drawn instead of the values
            at the sample times.
        puncture: mark the detected punctures.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(t, float)
    d = np.asarray(depth, float) - depth[0]
    m, s = np.asarray(measured, float), np.asarray(simulated, float)
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5), sharex="col",
                           gridspec_kw={"height_ratios": [3, 1.2]})
    st, sd, sf = (t, d, s) if series is None else (np.asarray(series[0]), np.asarray(series[1]) - series[1][0],
                                                   np.asarray(series[2]))
    for col, (x, sx, unit, lab) in enumerate([(t, st, 1.0, "time $t$ (s)"),
                                              (d, sd, 1e3, "needle displacement (mm)")]):
        a, b = ax[0, col], ax[1, col]
        a.plot(x * unit, m, ".", ms=2.0, color="0.45", label="measured (tared)")
        a.plot(sx * unit, sf, "-", lw=1.3, color="C3", label="simulated")
        if puncture:
            for f, c in ((m, "0.3"), (s, "C3")):
                pk = detect_puncture(t, f, depth)
                if pk is not None:
                    a.plot(x[pk.index] * unit, f[pk.index], "v", color=c, ms=7)
        a.axhline(0, color="0.8", lw=0.6)
        a.set_ylabel("needle force (N)")
        b.plot(x * unit, s - m, ".", ms=1.5, color="C0")
        b.axhline(0, color="0.5", lw=0.6)
        b.set_ylabel("residual (N)")
        b.set_xlabel(lab)
    ax[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(fit_width(fig, title), fontsize=10)
    return save_figure(fig, path, 120)


def save_figure(fig, path: Path, dpi: int) -> Path:
    """Lay out, write (whole or not at all: the guard's :func:`replacing`) and close a figure."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    try:
        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def write_fit(out: str | Path, result: FitResult, t, depth, *, recording: Mapping | None = None,
              scene: Mapping | None = None, series: tuple | None = None,
              overwrite: bool = False, figure: bool = True) -> Path:
    """Write a fit's folder (claimed as every command's: :func:`~needle_dolfinx.output.claim`).

    Args:
        out: the folder.
        result: the fit.
        t: the sample times, s (from the first sample); depth: the displacement, m.
        recording: what to say about the recording in fit.json (file, columns, tare).
        scene: the scene fitted (nested dict): written with the fitted values as fitted.toml.
        series: the final model's whole simulated (t, depth, force) for the figure.
        overwrite: allow a non-empty folder.
        figure: draw fit.png.

    Returns:
        The folder.

    Raises:
        OutputError: the folder is refused (:func:`~needle_dolfinx.output.check_out_dir`).
    """
    with claim(out, files=FIT_FILES, overwrite=overwrite) as held:
        write_fit_files(held.path, result, t, depth, recording=recording, scene=scene, series=series,
                        figure=figure)
    return Path(out)


def write_fit_files(p: Path, result: FitResult, t, depth, *, recording: Mapping | None = None,
                    scene: Mapping | None = None, series: tuple | None = None, figure: bool = True) -> None:
    """The files of :func:`write_fit` into a folder already claimed."""
    data = result.as_dict()
    if recording is not None:
        data["recording"] = dict(recording)
    _json(p / "fit.json", data)
    t = np.asarray(t, float)
    rows = np.column_stack([t, np.asarray(depth, float), result.measured, result.simulated,
                            result.simulated - result.measured])
    with replacing(p / "fit_timeseries.csv") as tmp:
        np.savetxt(tmp, rows, delimiter=",", fmt="%.10g", comments="",
                   header="t,depth,force_measured,force_simulated,residual")
    if scene is not None:
        import tomli_w
        write_file(p / "fitted.toml", tomli_w.dumps(apply_params(scene, result.params)))
    if figure:
        keys = ", ".join(f"{k} = {v:.4g}" for k, v in result.params.items())
        plot_curves(p / "fit.png", t, depth, result.measured, result.simulated,
                    f"fit ({result.status}): {keys}; RMSE {result.rmse_N:.3g} N, "
                    f"NRMSE {result.nrmse:.3g}, R² {result.r2:.4f}", series)


def write_compare(out: str | Path, t, depth, measured, simulated, *, info: Mapping | None = None,
                  series: tuple | None = None, overwrite: bool = False, figure: bool = True) -> dict:
    """Compare a simulated force with a measured one and write compare.json and compare.png.

    Args:
        out: the folder (claimed as every command's: :func:`~needle_dolfinx.output.claim`).
        t, depth, measured, simulated: as for :func:`compare_curves`.
        info: more to put in compare.json (scene, recording, tare, resolution).
        series: the model's whole simulated (t, depth, force) for the figure.
        overwrite: allow a non-empty folder.
        figure: draw compare.png.

    Returns:
        The metrics (:func:`compare_curves`) as written.

    Raises:
        OutputError: the folder is refused (:func:`~needle_dolfinx.output.check_out_dir`).
    """
    with claim(out, files=COMPARE_FILES, overwrite=overwrite) as held:
        return write_compare_files(held.path, t, depth, measured, simulated, info=info, series=series,
                                   figure=figure)


def write_compare_files(p: Path, t, depth, measured, simulated, *, info: Mapping | None = None,
                        series: tuple | None = None, figure: bool = True) -> dict:
    """The files of :func:`write_compare` into a folder already claimed; returns the metrics."""
    metrics = compare_curves(t, measured, simulated, depth)
    _json(p / "compare.json", {**metrics, **(dict(info) if info else {})})
    if figure:
        plot_curves(p / "compare.png", t, depth, measured, simulated,
                    f"compare: RMSE {metrics['rmse_N']:.3g} N, NRMSE {metrics['nrmse']:.3g}, "
                    f"R² {metrics['r2']:.4f}", series)
    return metrics

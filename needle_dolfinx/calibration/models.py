"""``fit --models kv,zener,...``: the same recording(s) fitted with each tissue form, compared.

Each model is fitted into a folder of its own with the user's keys and its own (its
viscous or hyperelastic constants, a Prony term for ``NAME-prony``); models.json holds
each one's AIC, BIC, RMSE and NRMSE in the phases of the recording (before the puncture,
the hold, the retraction), models.png every model over the measurement.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from needle_dolfinx.calibration.fit_files import _json, save_figure
from needle_dolfinx.calibration.parameters import RECORDING_KEYS, ParamsError, parse_params
from needle_dolfinx.calibration.statistics import detect_puncture
from needle_dolfinx.output import claim

__all__ = ["MODEL_KEYS", "ALIASES", "PHASES", "MODEL_FILES", "parse_models", "phases", "fit_models"]

#: Each tissue form's own keys, fitted beside the user's.
MODEL_KEYS = {"kelvin-voigt": ("tissue.c",), "zener": ("tissue.E1", "tissue.tau"), "neo-hookean": ("tissue.c",),
              "ogden": ("tissue.ogden_alpha",), "veronda-westmann": ("tissue.vw_c2",)}
#: Short names.
ALIASES = {"kv": "kelvin-voigt", "vw": "veronda-westmann", "neo": "neo-hookean"}
#: The forms a ``-prony`` suffix gives one Prony term (g, τ fitted from 0.5, 1 s).
PRONY = ("ogden", "veronda-westmann")
#: The phases of a recording.
PHASES = ("before_puncture", "hold", "retraction")
#: The files of the comparison's folder (each model's fit in a folder of its name).
MODEL_FILES = ("models.json", "models.png")


def parse_models(text: str) -> list[tuple[str, str, bool]]:
    """``--models``: (name as given, registry name, with one Prony term) each.

    Raises:
        ParamsError: an unknown name, a ``-prony`` of a form without a Prony series, a
            repeated name or none (one line).
    """
    out: list[tuple[str, str, bool]] = []
    allowed = ", ".join(list(MODEL_KEYS) + list(ALIASES) + [f"{m}-prony" for m in PRONY])
    for raw in (s.strip() for s in text.split(",")):
        base, prony = (raw[:-6], True) if raw.endswith("-prony") else (raw, False)
        base = ALIASES.get(base, base)
        if base not in MODEL_KEYS or (prony and base not in PRONY):
            raise ParamsError(f"--models {raw!r}: must be one of {allowed}")
        if any(o[0] == raw for o in out):
            raise ParamsError(f"--models {raw!r}: given twice")
        out.append((raw, base, prony))
    if not out:
        raise ParamsError(f"--models: no model named (one of {allowed})")
    return out


def phases(t: np.ndarray, depth: np.ndarray, measured: np.ndarray, sizes: list[int] | None = None) -> dict:
    """Masks of the recording's phases, trial by trial (``sizes``; None: one trial).

    Before the puncture: from the first sample to the measured puncture (the end of the
    insertion when none is found); the hold: the needle at rest after the insertion and
    before the retraction; the retraction: moving out (speeds beyond 5 % of the fastest).
    """
    out = {k: np.zeros(t.size, bool) for k in PHASES}
    i = 0
    for n in (sizes or [t.size]):
        sl = slice(i, i + n)
        tt, dd, ff = t[sl], depth[sl], measured[sl]
        v = np.gradient(dd, tt)
        fast = 0.05 * float(np.max(np.abs(v)))
        ins, ret = v > fast, v < -fast
        first_out = int(np.argmax(ret)) if ret.any() else n
        last_in = int(np.flatnonzero(ins)[-1]) if ins.any() else 0
        pk = detect_puncture(tt, ff, dd)
        end = pk.index if pk is not None else last_in
        out["before_puncture"][i:i + end + 1] = True
        idx = np.arange(n)
        out["hold"][sl] = ~ins & ~ret & (idx > last_in) & (idx < first_out)
        out["retraction"][sl] = ret
        i += n
    return out


def _row(name: str, res, t, depth, sizes) -> dict:
    m, s = res.measured, res.simulated
    peak = float(np.max(np.abs(m))) or 1.0
    masks = phases(t, depth, m, sizes)
    per = {}
    for k, mask in masks.items():
        per[k] = math.sqrt(float(np.mean((s[mask] - m[mask]) ** 2))) / peak if mask.any() else None
    return {"model": name, "status": res.status, "k": len(res.parameters), "rmse_N": res.rmse_N,
            "nrmse": res.nrmse, "aic": res.aic, "bic": res.bic, "nrmse_phase": per, "params": dict(res.params),
            "n_simulations": res.n_simulations, "wall_s": res.wall_s}


def _plot(path: Path, t, measured, curves: dict, sizes: list[int] | None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    seams = np.cumsum(sizes)[:-1] if sizes else np.array([], int)

    def broken(y):  # no line across the seam of two trials
        return np.insert(np.asarray(y, float), seams, np.nan)
    tb = broken(t)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, measured, ".", ms=1.5, color="0.5", label="measured (tared)")
    for i, (name, sim) in enumerate(curves.items()):
        ax.plot(tb, broken(sim), "-", lw=1.1, color=f"C{i}", label=name)
    ax.axhline(0, color="0.8", lw=0.6)
    ax.set_xlabel("time $t$ (s)")
    ax.set_ylabel("needle force (N)")
    ax.legend(fontsize=8)
    save_figure(fig, path, 100)


def fit_models(paths, columns: str, scene: Mapping, params: str, models: str, fit_one: Callable, *,
               out: str | Path, overwrite: bool = False, figure: bool = True) -> tuple[list[dict], Path]:
    """Fit each model of ``models`` and compare them.

    Args:
        paths: the recording(s); columns: their column spec.
        scene: the scene (nested dict): its values the starts, ``tissue.model`` replaced.
        params: the user's ``--params`` (each model adds its own keys, :data:`MODEL_KEYS`).
        models: the ``--models`` spec (:func:`parse_models`).
        fit_one: ``fit_one(paths, columns, scene, params, out=folder)`` -> (FitResult,
            folder): :func:`~needle_dolfinx.calibration.fit_recording` with its options.
        out: the comparison's folder; each model's fit in ``out/<name>``.
        overwrite: allow a non-empty folder of ours.
        figure: draw models.png.

    Returns:
        (one row a model: AIC, BIC, RMSE, NRMSE, the phases' NRMSE, ordered by AIC; the folder).

    Raises:
        ParamsError: a bad ``--models`` or ``--params``, before any simulation.
    """
    plan = []
    for raw, base, prony in parse_models(models):  # every model's keys checked before any run
        s = {sec: dict(v) for sec, v in scene.items()}
        tis = s.setdefault("tissue", {})
        tis["model"] = base
        keys = [k.split("=")[0].strip() for k in params.split(",") if k.strip()]
        extra = [k for k in MODEL_KEYS[base] if k not in keys]
        if prony and not tis.get("prony_g"):  # a loaded scene holds the default [] (elastic)
            tis["prony_g"], tis["prony_tau"] = [0.5], [1.0]
        if prony:
            extra += ["tissue.prony_g[0]", "tissue.prony_tau[0]"]
        spec = ",".join([params] + extra) if params.strip() else ",".join(extra)
        parse_params(spec, s, fixed=RECORDING_KEYS)
        plan.append((raw, s, spec))
    out = Path(out)
    rows, curves = [], {}
    with claim(out, files=MODEL_FILES, overwrite=overwrite) as held:
        for raw, s, spec in plan:
            res, folder = fit_one(paths, columns, s, spec, out=held.path / raw)
            data = json.loads((folder / "fit.json").read_text())
            sizes = [tr["n_samples"] for tr in data["recording"]["trials"]] if "trials" in data["recording"] else None
            ts = np.loadtxt(folder / "fit_timeseries.csv", delimiter=",", skiprows=1, ndmin=2)
            rows.append(_row(raw, res, ts[:, 0], ts[:, 1], sizes))
            curves[raw] = res.simulated
            t_m, measured = ts[:, 0], res.measured
        rows.sort(key=lambda r: (not math.isfinite(r["aic"]), r["aic"]))
        best = rows[0]["aic"]
        for r in rows:
            r["delta_aic"] = r["aic"] - best
        _json(held.path / "models.json", {"models": rows})
        if figure:
            _plot(held.path / "models.png", t_m, measured, curves, sizes)
    return rows, out


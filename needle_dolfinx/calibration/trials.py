"""Several recordings fitted at once with shared parameters: one forward model of them all.

The trials' samples are laid end to end (each trial's times after the last one's end and
one of its sample spacings), so that the fit, its smoothing stages and its statistics see
one curve; :func:`per_trial` splits the fitted curve back into the trials' goodness.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from needle_dolfinx.calibration.statistics import goodness

__all__ = ["Trials", "end_to_end", "per_trial"]


def end_to_end(times: Sequence[np.ndarray]) -> tuple[np.ndarray, list[float]]:
    """The trials' sample times laid end to end.

    Args:
        times: each trial's sample times, s from its first sample.

    Returns:
        (the times, strictly increasing; each trial's offset, s).
    """
    out, offsets, end = [], [], 0.0
    for i, t in enumerate(times):
        t = np.asarray(t, float)
        off = 0.0 if i == 0 else end + float(np.median(np.diff(t)))
        offsets.append(off)
        out.append(t + off)
        end = float(out[-1][-1])
    return np.concatenate(out), offsets


class Trials:
    """The forward models of several trials as one (picklable when they are): their forces
    at the same parameters, end to end.

    Args:
        models: one forward model a trial.
        sizes: each trial's number of samples.

    Raises:
        ValueError: no models, or not one size a model.
    """

    def __init__(self, models: Sequence, sizes: Sequence[int]) -> None:
        if len(models) != len(sizes) or not models:
            raise ValueError("Trials: one size a model, at least one model")
        self.models = list(models)
        self.sizes = [int(n) for n in sizes]
        self.resolution: Mapping = dict(getattr(self.models[0], "resolution", {}) or {}, trials=len(self.models))
        self.memory_bytes = max(int(getattr(m, "memory_bytes", 0)) for m in self.models)

    def simulate(self, params: Mapping[str, float]) -> np.ndarray:
        """Every trial's force at ``params``, end to end, N."""
        return np.concatenate([np.asarray(m.simulate(params), float) for m in self.models])

    def inactive(self, params: Mapping[str, float]) -> dict:
        """The keys whose event happens in no trial (each model's ``inactive``): the reason
        of the first, the smallest start proposed."""
        found: list[dict] = []
        for m in self.models:
            check = getattr(m, "inactive", None)
            found.append(dict(check(params)) if callable(check) else {})
        out = {}
        for k in set.intersection(*(set(f) for f in found)):
            starts = [f[k][1] for f in found if f[k][1] is not None]
            out[k] = (found[0][k][0] + f" (in all {len(found)} trials)", min(starts) if starts else None)
        return out


def per_trial(measured: np.ndarray, simulated: np.ndarray, sizes: Sequence[int], names: Sequence[str]) -> dict:
    """Each trial's goodness and their spread.

    Args:
        measured, simulated: the forces end to end, N.
        sizes: each trial's number of samples; names: each trial's name.

    Returns:
        ``{"trials": [{"file", "n_samples", "rmse_N", "nrmse", "r2"}, ...], "rmse_N": {"min",
        "max", "mean", "sd"}}`` (sd with ddof 1; None for one trial).
    """
    rows, i = [], 0
    for n, name in zip(sizes, names):
        g = goodness(measured[i:i + n], simulated[i:i + n])
        rows.append({"file": name, "n_samples": int(n), "rmse_N": g["rmse_N"], "nrmse": g["nrmse"], "r2": g["r2"]})
        i += n
    r = np.array([row["rmse_N"] for row in rows])
    return {"trials": rows, "rmse_N": {"min": float(r.min()), "max": float(r.max()), "mean": float(r.mean()),
                                       "sd": float(r.std(ddof=1)) if r.size > 1 else None}}

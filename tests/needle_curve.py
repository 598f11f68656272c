"""A cheap analytic needle-force curve for the calibration tests (a forward model).

Shaped like a measured insert-hold-retract curve: nothing in air; a stiffness ramp
F = k x while the tip (depth x) indents the surface up to the puncture force F_p, reached
at x_p = F_p / k; a steep but continuous drop over a depth δ to cutting + friction
f_c + K x while inserting; friction K x alone while holding, relaxing by a fraction
``hold.relax`` with time constant τ (the optional extra term); -K x while retracting.
Continuous in every parameter, so finite differences see it as smooth.
"""
from __future__ import annotations

import zlib

import numpy as np

#: The scene the tests fit: the analytic model's keys, plus keys that cannot be fitted.
SCENE = {
    "contact": {"k": 200.0, "steps": 3, "law": "linear"},
    "puncture": {"force": 1.0},
    "cutting": {"force": 0.3},
    "friction": {"K": 40.0},
    "hold": {"relax": 0.4, "offset": 0.0},
}

#: The truth of the synthetic recordings.
TRUTH = {"contact.k": 200.0, "puncture.force": 1.0, "cutting.force": 0.3, "friction.K": 40.0,
         "hold.relax": 0.4}

DELTA = 3e-4  # depth over which the puncture drop happens, m
TAU = 1.0     # relaxation time in the hold, s
DEPTH0 = -5e-3  # tip depth at the first sample: 5 mm above the surface


def motion(rng: np.random.Generator, rate: float = 100.0, jitter: float = 0.3):
    """Irregular sample times (s, ~``rate`` Hz) and the stage displacement (m).

    At rest 1 s, insert 10 s at 2 mm/s, hold 3 s, retract 9 s at 2 mm/s, rest 2 s.
    """
    n = int(25.0 * rate) + 1
    dt = (1.0 + jitter * rng.uniform(-1, 1, n)) / rate
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t = t[t <= 25.0]
    v = 2e-3
    d = np.interp(t, [0, 1, 11, 14, 23, 25], [0, 0, 10 * v, 10 * v, v, v])
    return t, d


class NeedleCurve:
    """The analytic forward model at given sample times (picklable).

    Args:
        t: sample times, s from the first sample.
        disp: the needle's displacement, m.
        relax: include the relaxation term (``hold.relax`` a parameter); else none.
        fail_above: a run with ``contact.k`` above this raises (to test failed runs).
        fail_fraction: this fraction of the runs raises, chosen by the parameter values'
            checksum (so the same point fails in every process).
    """

    resolution = {"model": "analytic needle curve"}
    #: the depth over which the puncture drop happens, m
    delta = DELTA

    def __init__(self, t, disp, relax: bool = True, fail_above: float = np.inf,
                 fail_fraction: float = 0.0, fixed: dict | None = None):
        self.t = np.asarray(t, float)
        self.x = DEPTH0 + np.asarray(disp, float) - disp[0]
        self.relax = relax
        self.fail_above = fail_above
        self.fail_fraction = fail_fraction
        self.fixed = dict(TRUTH if fixed is None else fixed)
        v = np.gradient(self.x, self.t)
        self.inserting = v > 1e-6
        self.retracting = v < -1e-6
        self.holding = ~(self.inserting | self.retracting) & (self.x > 0)
        start = np.where(self.holding & ~np.roll(self.holding, 1), self.t, -np.inf)
        self.t_hold = np.maximum.accumulate(start)  # start of the current hold
        self.x_max = np.maximum.accumulate(self.x)

    def simulate(self, params) -> np.ndarray:
        p = {**self.fixed, **params}
        k, fp, fc, K = p["contact.k"], p["puncture.force"], p["cutting.force"], p["friction.K"]
        if k > self.fail_above:
            raise RuntimeError(f"diverged at contact.k = {k:g}")
        if self.fail_fraction and params:
            crc = zlib.crc32(np.array([params[key] for key in sorted(params)]).tobytes())
            if crc % 1000 < 1000 * self.fail_fraction:
                raise RuntimeError("solver failed")
        a = p["hold.relax"] if self.relax else 0.0
        x = np.maximum(self.x, 0.0)
        s = np.clip((self.x_max - fp / k) / self.delta, 0.0, 1.0)
        w = s * s * (3.0 - 2.0 * s)  # smoothstep: the drop has no kinks
        post = np.where(self.inserting, fc + K * x, 0.0)
        decay = 1.0 - a * (1.0 - np.exp(-(self.t - self.t_hold) / TAU))
        post += np.where(self.holding, K * x * decay, 0.0)
        post -= np.where(self.retracting, K * x, 0.0)
        return (1.0 - w) * k * x + w * post


def write_recording(path, rng, params=None, noise=0.02, offset=0.15, relax=True):
    """A synthetic recording in other units: t in µs, pz in mm, fz in mN with the sign flipped.

    Returns:
        (t, disp, clean force) in SI, the truth before noise and offset.
    """
    t, d = motion(rng)
    f = NeedleCurve(t, d, relax=relax).simulate(params or TRUTH)
    meas = f + offset + noise * rng.standard_normal(t.size)
    with open(path, "w") as fh:
        fh.write("# synthetic needle insertion\nindex,time,pz,fz\n")
        for i in range(t.size):
            fh.write(f"{i},{t[i] * 1e6:.3f},{d[i] * 1e3:.6f},{-meas[i] * 1e3:.6f}\n")
    return t, d, f


class CoarseCurve(NeedleCurve):
    """The 'coarse' model of ``--quick``: the curve 1 % too high (a discretization error)."""

    resolution = {"model": "analytic needle curve, coarse"}

    def simulate(self, params) -> np.ndarray:
        return 1.01 * super().simulate(params)


class BiasedCurve(NeedleCurve):
    """A 'coarse' model whose parameters act shifted: it draws the fine curve of k 6 % higher
    and F_p 7 % lower (as a coarse mesh's stiffer indentation would)."""

    resolution = {"model": "analytic needle curve, biased"}
    SHIFT = {"contact.k": 1.06, "puncture.force": 0.93}

    def simulate(self, params) -> np.ndarray:
        p = dict(params)
        for k, f in self.SHIFT.items():
            p[k] = p.get(k, self.fixed.get(k, TRUTH[k])) * f
        return super().simulate(p)


class WideDropCurve(NeedleCurve):
    """A 'coarse' model that draws the puncture drop over 6 times the depth (as a coarse Δt
    draws it over its step): the same curve away from the drop, other sensitivities at it."""

    resolution = {"model": "analytic needle curve, wide drop"}
    delta = 6 * DELTA


class RoughCurve(NeedleCurve):
    """The curve with a ripple in contact.k at the scale of a 1e-3 relative step (as a
    stick-slip pattern that reorders would give): 2 mN × sin(2π ln k / 1.7e-3) while the
    tip is in the tissue."""

    resolution = {"model": "analytic needle curve, rough in contact.k"}

    def simulate(self, params) -> np.ndarray:
        k = {**self.fixed, **params}["contact.k"]
        ripple = 2e-3 * np.sin(2 * np.pi * np.log(k) / 1.7e-3)
        return super().simulate(params) + np.where(self.x > 0, ripple, 0.0)


class UnitsCurve(NeedleCurve):
    """The curve with its parameters given in other units: the model's value of each key
    is ``UNITS[key]`` times the one passed (e.g. 1e-3 for a force given in mN)."""

    def __init__(self, t, disp, units: dict[str, float], **kw):
        super().__init__(t, disp, **kw)
        self.units = dict(units)

    def simulate(self, params) -> np.ndarray:
        return super().simulate({k: v * self.units.get(k, 1.0) for k, v in params.items()})


class StoppingCurve(NeedleCurve):
    """The curve, stopped (KeyboardInterrupt, as Ctrl-C) at its run number ``stop_at``;
    ``runs`` keeps every completed run's parameters and force."""

    def __init__(self, t, disp, stop_at: int, **kw):
        super().__init__(t, disp, **kw)
        self.stop_at = stop_at
        self.runs: list[tuple[dict, np.ndarray]] = []

    def simulate(self, params) -> np.ndarray:
        if len(self.runs) + 1 == self.stop_at:
            raise KeyboardInterrupt
        f = super().simulate(params)
        self.runs.append((dict(params), f))
        return f


def factory(scene, times, displacement, *, coarse: bool = False) -> NeedleCurve:
    """The ModelFactory of the analytic curve: the scene's values are the model's."""
    fixed = {}
    for dotted in TRUTH:
        sec, key = dotted.split(".")
        fixed[dotted] = scene[sec][key]
    return (CoarseCurve if coarse else NeedleCurve)(times, displacement, fixed=fixed)

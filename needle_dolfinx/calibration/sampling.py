"""What a sampled force sensor reads of a continuous force curve.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration.sampling`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["window_means", "sample_windows"]


def window_means(t: np.ndarray, f: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The mean of the piecewise-linear curve (t, f) over each window [a_i, b_i].

    Exact for the linear interpolant (a cumulative trapezoid integral, the partial
    intervals at the ends integrated in closed form); the curve is held at its end values
    outside [t_0, t_end]. A window of zero width returns the curve's value there.

    Args:
        t: the curve's times, shape (n,), increasing (strictly, n >= 2).
        f: its values, shape (n,) or (n, m) (the columns are averaged alike).
        a, b: the windows' ends, shape (N,), a <= b.

    Returns:
        The means, shape (N,) or (N, m).
    """
    t = np.asarray(t, float)
    f = np.asarray(f, float)
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    col = f.reshape(f.shape[0], -1)
    dt = np.diff(t)[:, None]
    cum = np.concatenate([np.zeros((1, col.shape[1])), np.cumsum(0.5 * (col[1:] + col[:-1]) * dt, axis=0)])
    slope = np.diff(col, axis=0) / dt

    def integral(x):
        # ∫_{t_0}^{x} f for x within [t_0, t_end]; beyond, the end value times the overhang
        xc = np.clip(x, t[0], t[-1])
        j = np.clip(np.searchsorted(t, xc, side="right") - 1, 0, t.size - 2)
        d = (xc - t[j])[:, None]
        out = cum[j] + d * (col[j] + 0.5 * slope[j] * d)
        return out + (x - xc)[:, None] * np.where((x < t[0])[:, None], col[0], col[-1])
    width = (b - a)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (integral(b) - integral(a)) / width
    point = (width[:, 0] <= 0)
    if np.any(point):
        mean[point] = np.stack([np.interp(a[point], t, c) for c in col.T], axis=1)
    shape = (a.size,) + f.shape[1:]
    return mean.reshape(shape)


def sample_windows(times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The window each sample of a recording reads: centred on it, half as wide either side
    as the larger of its two intervals (the first and last sample: their one interval), so
    that on irregular times the windows cover the whole record and each is symmetric about
    its sample (a linear curve reads its value at the sample exactly).

    Args:
        times: the sample times, s, strictly increasing, at least 2.

    Returns:
        (a, b): the windows' ends, s.
    """
    t = np.asarray(times, float)
    h = np.diff(t)
    left = np.concatenate([h[:1], h])
    right = np.concatenate([h, h[-1:]])
    half = 0.5 * np.maximum(left, right)
    return t - half, t + half

"""Where within its step each puncture of a run happened, read from the contacts themselves.

The LCM punctures at the end of the first step whose contact force reaches the threshold
(:meth:`~needle_dolfinx.lcm.needle_force.FootprintContact.end_step`), so the drop moves by
whole steps as the threshold changes. :class:`PunctureTiming` records, step by step, the
punctures of a run's contacts (surface first, then the interfaces) and the contact force
of the one that punctures next; :func:`release_within_step` moves each drop to the
crossing within its step (what a fit's finite differences need).
"""
from __future__ import annotations

import numpy as np

__all__ = ["RELEASE_TAPER", "DROP_POINTS", "PunctureTiming", "release_within_step"]


class PunctureTiming:
    """The punctures of a run's contacts, step by step (for :func:`release_within_step`).

    Args:
        contacts: the contacts that puncture, in their order along the path
            (:attr:`~needle_dolfinx.lcm.method.LocalConstraintMethod.puncturing_contacts`).

    Attributes:
        count: the punctures so far at each recorded time (the initial state first).
        contact_force: the contact force at each recorded time, N.
    """

    def __init__(self, contacts) -> None:
        self.contacts = list(contacts)
        self.count: list[int] = [0]
        self.contact_force: list[float] = [0.0]

    def record(self, contact_force: float) -> None:
        """After a step: the punctures so far and the contact force of the step."""
        self.count.append(sum(ct.punctured for ct in self.contacts))
        self.contact_force.append(float(contact_force))

    @property
    def thresholds(self) -> list[float]:
        """The puncture force of each puncture in turn, N."""
        return [ct.puncture_force for ct in self.contacts if ct.punctured]

    def release(self, t: np.ndarray, f: np.ndarray, taper_time=0.0) -> tuple[np.ndarray, np.ndarray]:
        """:func:`release_within_step` of the curve ``f`` at the recorded times ``t``."""
        return release_within_step(t, f, np.array(self.contact_force), np.array(self.count), self.thresholds,
                                   taper_time=taper_time)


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
            (the calibration's ``SceneModel.release_taper``); a shorter taper leaves the
            curve of a release one step later delayed by Δt where it still relaxes.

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



"""The rigid needle: a straight line fixed in space, sliding along itself as its motion says.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.needle`.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["Motion", "MotionPhase", "PhasedMotion", "TableMotion", "paper_motion", "Needle", "axis_normals"]


@runtime_checkable
class Motion(Protocol):
    """The needle's motion along its axis.

    ``max_depth`` may be a plain attribute of the object or a property.
    """

    @property
    def max_depth(self) -> float:
        """The deepest the tip goes, m: sizes the band of elements the LCM tracks (a live
        device states its limit)."""

    def depth(self, t: float) -> float:
        """Tip depth d(t) along n below the reference surface point, m."""

    def speed(self, t: float) -> float:
        """Needle speed along n at t, m/s (n^T v_needle in eq. 13)."""


@dataclass(frozen=True)
class MotionPhase:
    """One phase of the prescribed motion.

    Attributes:
        velocity: tip speed along the axis n, m/s (> 0 inserts, < 0 retracts).
        duration: s.
    """

    velocity: float
    duration: float


def paper_motion(speed: float = 0.013, t_insert: float = 2.0, t_hold: float = 2.0,
                 t_retract: float = 2.0, t_rest: float = 2.0) -> list[MotionPhase]:
    """The paper's §V.A motion: 13 mm/s in for 2 s, hold 2 s, 13 mm/s out for 2 s, rest."""
    return [MotionPhase(speed, t_insert), MotionPhase(0.0, t_hold),
            MotionPhase(-speed, t_retract), MotionPhase(0.0, t_rest)]


class PhasedMotion:
    """Phases of constant speed one after the other; at rest after the last.

    Args:
        phases: the phases, in order.
        depth0: tip depth at t = 0, m (< 0: the tip starts above the surface).
    """

    def __init__(self, phases: Sequence[MotionPhase], depth0: float = 0.0) -> None:
        self.phases = list(phases)
        self.depth0 = float(depth0)
        ends = np.cumsum([0.0] + [p.duration for p in self.phases])
        depths = self.depth0 + np.cumsum([0.0] + [p.velocity * p.duration for p in self.phases])
        self._t, self._d = ends, depths
        self._v = np.array([p.velocity for p in self.phases] + [0.0])
        self._t_list = [float(x) for x in ends]  # bisect on a list: called a few times a step

    @property
    def duration(self) -> float:
        """End of the last phase, s."""
        return float(self._t[-1])

    @property
    def max_depth(self) -> float:
        """Deepest tip depth over the motion, m."""
        return float(self._d.max())

    def _phase(self, t: float) -> int:
        return bisect.bisect_right(self._t_list, t) - 1

    def depth(self, t: float) -> float:
        k = self._phase(t)
        if k < 0:
            return float(self._d[0])
        if k >= len(self.phases):
            return float(self._d[-1])
        return float(self._d[k] + self._v[k] * (t - self._t[k]))

    def speed(self, t: float) -> float:
        k = self._phase(t)
        return 0.0 if k < 0 or k >= len(self.phases) else float(self._v[k])


class TableMotion:
    """A piecewise-linear table of tip depths d(t_i) = d_i; constant outside [t_0, t_last].

    The speed on [t_i, t_{i+1}) is the segment's slope (0 before t_0 and from t_last on).

    Args:
        times: increasing times t_i, s, (k,) with k >= 2.
        depths: tip depths d_i, m, (k,), less ``offset``.
        offset: added to every depth, m: with the displacements from the first row as
            ``depths`` and the starting depth as ``offset``, the slopes are those of the
            displacements themselves (as :class:`PhasedMotion` adds its phases to depth0).

    Note:
        Raises ValueError unless the times increase strictly, the arrays match and every
        value (``offset`` too) is finite.
    """

    #: Above this many rows a segment is found by NumPy's binary search, not on a list of
    #: Python floats (which would cost 32 bytes a row).
    LIST_ROWS = 100_000

    def __init__(self, times: Sequence[float] | np.ndarray, depths: Sequence[float] | np.ndarray,
                 offset: float = 0.0) -> None:
        t, d = np.asarray(times, dtype=float), np.asarray(depths, dtype=float)
        if t.ndim != 1 or t.shape != d.shape or t.size < 2:
            raise ValueError("TableMotion: times must increase strictly and match depths (>= 2 values)")
        if not (np.isfinite(t).all() and np.isfinite(d).all() and math.isfinite(offset)):
            raise ValueError("TableMotion: times, depths and offset must be finite (a NaN or an "
                             "infinity in the table)")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("TableMotion: times must increase strictly and match depths (>= 2 values)")
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            self._slope = np.append(np.diff(d) / np.diff(t), 0.0)
        if not np.isfinite(self._slope).all():
            raise ValueError("TableMotion: a segment's speed is not finite (times too close for "
                             "their depths)")
        self.offset = float(offset)
        self.times, self.depths = t, self.offset + d
        self._t_list = t.tolist() if t.size <= self.LIST_ROWS else None
        self._d = self.offset + np.concatenate([[0.0], np.cumsum(np.diff(d))]) + d[0]

    @property
    def max_depth(self) -> float:
        return float(self.depths.max())

    def _segment(self, t: float) -> int:
        if self._t_list is not None:
            return bisect.bisect_right(self._t_list, t) - 1
        return int(np.searchsorted(self.times, t, side="right")) - 1

    def depth(self, t: float) -> float:
        # d_k + slope_k (t - t_k), as PhasedMotion evaluates a phase: a table of the
        # phases' corners then gives the same depths to the last bit or two
        k = self._segment(t)
        if k < 0:
            return float(self.depths[0])
        if k >= self.times.size - 1:
            return float(self.depths[-1])
        return float(self._d[k] + self._slope[k] * (t - self.times[k]))

    def speed(self, t: float) -> float:
        k = self._segment(t)
        return 0.0 if k < 0 else float(self._slope[k])


def axis_normals(n: np.ndarray) -> np.ndarray:
    """Orthonormal normals of the unit axis n: (1, 2) in 2D (n rotated by +90°), (2, 3) in 3D.

    In 3D e_1 = n x e / |n x e| with e the coordinate axis least aligned with n (lowest
    index on ties), e_2 = n x e_1: the same pair on every process.
    """
    if n.size == 2:
        return np.array([[-n[1], n[0]]])
    e = np.zeros(3)
    e[int(np.argmin(np.abs(n)))] = 1.0
    e1 = np.cross(n, e)
    e1 /= np.linalg.norm(e1)
    return np.array([e1, np.cross(n, e1)])


def _check_motion(motion) -> None:
    """Raise ValueError unless the motion's max_depth, depth(0) and speed(0) are finite numbers."""
    for what, get in (("max_depth", lambda: motion.max_depth), ("depth(0)", lambda: motion.depth(0.0)),
                      ("speed(0)", lambda: motion.speed(0.0))):
        v = get()
        try:
            ok = math.isfinite(v)
        except TypeError:
            raise ValueError(f"Needle: the motion's {what} is a {type(v).__name__}, not a number") from None
        if not ok:
            raise ValueError(f"Needle: the motion's {what} = {v!r} is not finite")


class Needle:
    """Rigid straight needle moving along its axis.

    Args:
        origin: reference position of N_C on the tissue surface, (2,) or (3,), m; its
            length sets the dimension.
        angle_deg: 2D: θ_pos, degrees (90 = vertical); 3D: θ from the downward vertical,
            degrees (0 = vertical).
        radius: r, m (enters the friction law through 2πr R_f, eq. 15).
        motion: a :class:`Motion`; default: ``PhasedMotion(phases, depth0)``.
        phases: the phases of the default motion (default: :func:`paper_motion`).
        depth0: tip depth at t = 0 of the default motion, m.
        azimuth_deg: 3D only: φ, degrees from +x towards +y.

    Note:
        Raises ValueError if the motion's ``max_depth``, ``depth(0)`` or ``speed(0)`` is not
        a finite number (a motion that returns NaN); a non-finite depth later in the run
        ends it as diverged (:class:`~needle_dolfinx.simulation.Simulation`).

    Attributes:
        n: unit axis into the tissue, (dim,).
        normals: orthonormal normals of the axis, (dim - 1, dim) (:func:`axis_normals`).
        normal: the first of them (the 2D normal).
    """

    def __init__(self, origin, angle_deg: float | None = None, radius: float = 0.5e-3,
                 motion: Motion | None = None, phases: Sequence[MotionPhase] | None = None,
                 depth0: float = 0.0, azimuth_deg: float = 0.0) -> None:
        self.origin = np.asarray(origin, dtype=float)
        self.dim = self.origin.size
        if self.dim not in (2, 3):
            raise ValueError(f"Needle: origin must have 2 or 3 coordinates, got {self.dim}")
        if angle_deg is None:
            angle_deg = 90.0 if self.dim == 2 else 0.0  # vertical
        self.angle_deg, self.radius = float(angle_deg), float(radius)
        self.azimuth_deg = float(azimuth_deg)
        if motion is not None and phases is not None:
            raise ValueError("Needle: give a motion or phases, not both")
        self.motion: Motion = (motion if motion is not None
                               else PhasedMotion(paper_motion() if phases is None else phases, depth0))
        _check_motion(self.motion)
        th = math.radians(self.angle_deg)
        if self.dim == 2:
            self.n = np.array([math.cos(th), -math.sin(th)])  # axis, into the tissue
        else:
            ph = math.radians(self.azimuth_deg)
            self.n = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])
        self.normals = axis_normals(self.n)
        self.normal = self.normals[0]  # 2D: n rotated by +90°

    @property
    def max_depth(self) -> float:
        """Deepest tip depth over the motion, m."""
        return float(self.motion.max_depth)

    def depth(self, t: float) -> float:
        """Tip depth d(t) along n below the reference surface point, m."""
        return self.motion.depth(t)

    def speed(self, t: float) -> float:
        """Needle speed along n at t, m/s (n^T v_needle in eq. 13)."""
        return self.motion.speed(t)

    def tip(self, t: float) -> np.ndarray:
        """Tip position o + d(t) n, (dim,), m."""
        return self.origin + self.depth(t) * self.n

"""The rigid needle: a straight line fixed in space, sliding along itself with a
prescribed piecewise-constant speed (paper §V.A: insert, hold, retract, rest).

The axis points into the tissue, at the angle θ_pos to the +x axis measured clockwise
(θ_pos = 90° is vertical, downwards): n = (cos θ_pos, -sin θ_pos). The line passes through
the reference position o of the contact point N_C, so the tip is at o + d(t) n, with the
tip depth d(t) > 0 once the tip is below the surface.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np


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


@dataclass
class Needle:
    """Rigid straight needle with a prescribed motion along its axis.

    Attributes:
        origin: reference position of N_C on the tissue surface, (2,), m.
        angle_deg: θ_pos, degrees (90 = vertical).
        radius: r, m (enters the friction law through 2πr R_f, eq. 15).
        phases: the motion; after the last phase the needle rests.
        depth0: tip depth at t = 0, m (< 0: the tip starts above the surface).
    """

    origin: np.ndarray
    angle_deg: float = 90.0
    radius: float = 0.5e-3
    phases: list[MotionPhase] = field(default_factory=paper_motion)
    depth0: float = 0.0

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=float)
        th = math.radians(self.angle_deg)
        self.n = np.array([math.cos(th), -math.sin(th)])  # axis, into the tissue
        self.normal = np.array([-self.n[1], self.n[0]])  # n rotated by +90°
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
        """Tip depth d(t) along n below the reference surface point, m."""
        k = self._phase(t)
        if k < 0:
            return float(self._d[0])
        if k >= len(self.phases):
            return float(self._d[-1])
        return float(self._d[k] + self._v[k] * (t - self._t[k]))

    def speed(self, t: float) -> float:
        """Needle speed along n at t, m/s (n^T v_needle in eq. 13)."""
        k = self._phase(t)
        return 0.0 if k < 0 or k >= len(self.phases) else float(self._v[k])

    def tip(self, t: float) -> np.ndarray:
        """Tip position o + d(t) n, (2,), m."""
        return self.origin + self.depth(t) * self.n

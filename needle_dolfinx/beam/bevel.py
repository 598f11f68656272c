"""The force of the tissue on a bevel tip: normal to the bevel face.

F = -F_c t + F_c cot α b, b = cos φ e_2 + sin φ e_3: the cutting force F_c as its axial part,
α = ``bevel_deg``, φ = ``bevel_azimuth_deg`` plus the spin; at the tip or spread along the
face, a follower of the tip section or laid on the cut path (docs/design.md, "Module notes").
A cone (``bevel_deg`` = 90) has no lateral part.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from needle_dolfinx.beam.rotations import expm, jacobian, skew

__all__ = ["BevelTip", "duty_cycle"]


def duty_cycle(period: float, duty: float) -> Callable[[float], float]:
    """The azimuth offset (degrees) of duty-cycled spinning: in each period the needle turns
    through 360° at a constant rate over the first ``duty`` share, then holds.

    Args:
        period: the cycle's length, in the unit of the argument (s, or m of insertion).
        duty: in [0, 1]; 1 spins all the time, 0 never.
    """
    if not (period > 0.0 and 0.0 <= duty <= 1.0):
        raise ValueError(f"duty_cycle: need period > 0 and duty in [0, 1], got {period}, {duty}")

    def azimuth(t: float) -> float:
        if duty == 0.0:
            return 0.0
        phase = (t / period) % 1.0
        return 360.0 * min(phase / duty, 1.0) % 360.0

    return azimuth


class BevelTip:
    """The bevel's force at the needle's tip (a load, :mod:`needle_dolfinx.beam.loads`).

    Args:
        cutting_force: F_c, N (>= 0), or a function of t.
        bevel_deg: α in (0, 90], degrees (90: a symmetric tip).
        bevel_azimuth_deg: φ, degrees.
        spin: a function of t adding to φ (degrees), e.g. :func:`duty_cycle`; None: none.

    Attributes:
        force: the force on the needle of the last call, (dim,), N.
        axial: its axial part -F_c t, (dim,), N.
        path_direction: the unit direction t of the path at the tip, (dim,), or None: the
            tip section's axis (a follower load).
        stations, shares: the lateral part spread over stations (m,) by shares (m,) summing
            to 1 (the bevel's face along the needle), the axial part at the tip; None: all
            at the tip.
    """

    def __init__(self, cutting_force, bevel_deg: float, bevel_azimuth_deg: float = 0.0,
                 spin: Callable[[float], float] | None = None) -> None:
        if not 0.0 < bevel_deg <= 90.0:
            raise ValueError(f"BevelTip: bevel_deg must be in (0, 90], got {bevel_deg}")
        self.cutting_force = cutting_force if callable(cutting_force) else (lambda t, F=float(cutting_force): F)
        self.bevel_deg, self.bevel_azimuth_deg, self.spin = float(bevel_deg), float(bevel_azimuth_deg), spin
        self.lateral_ratio = 0.0 if bevel_deg == 90.0 else 1.0 / math.tan(math.radians(bevel_deg))
        self.force = np.zeros(0)
        self.axial = np.zeros(0)
        self.path_direction: np.ndarray | None = None
        self.stations: np.ndarray | None = None
        self.shares: np.ndarray | None = None

    def azimuth(self, t: float) -> float:
        """φ(t), rad."""
        return math.radians(self.bevel_azimuth_deg + (self.spin(t) if self.spin is not None else 0.0))

    def __call__(self, beam, q, t, K=None):
        Fc = float(self.cutting_force(t))
        f = np.zeros(beam.ndof)
        if Fc == 0.0:  # not cutting: no force, no stiffness
            self.force = np.zeros(beam.dim)
            self.axial = np.zeros(beam.dim)
            return f
        phi = self.azimuth(t)
        k = beam.dpn
        tip = beam.ndof - k
        if self.path_direction is not None:
            return self._along_path(beam, q, Fc, phi, f, tip)
        if beam.dim == 2:
            ang = math.atan2(beam.axis[1], beam.axis[0]) + q[tip + 2]
            c, s = math.cos(ang), math.sin(ang)
            lat = self.lateral_ratio * math.cos(phi)
            F = Fc * np.array([-c - lat * s, -s + lat * c])
            F_ax = -Fc * np.array([c, s])
            dF = Fc * np.array([s - lat * c, -c - lat * s])  # ∂F/∂θ_tip
            Kt = np.zeros((3, 3))
            Kt[:2, 2] = -dF
        else:
            psi = q[tip + 3:tip + 6]
            R = expm(psi) @ beam.R0
            lat = self.lateral_ratio
            v = -R[:, 0] + lat * (math.cos(phi) * R[:, 1] + math.sin(phi) * R[:, 2])
            F = Fc * v
            F_ax = -Fc * R[:, 0]
            Kt = np.zeros((6, 6))
            Kt[:3, 3:] = Fc * skew(v) @ jacobian(psi)  # -∂F/∂ψ: δ(R a) = (J δψ) × R a
        self.force, self.axial = F, F_ax
        if self.stations is not None:  # spread along the face; its stiffness left out (symmetric K)
            return self._spread(beam, q, F, F_ax, f, tip)
        f[tip:tip + beam.dim] = F
        if K is not None:  # the follower's block on the tip's dofs: column j at K[b + i - j, tip + j]
            b = beam.band.b
            for j in range(beam.dim, k):
                for i in range(beam.dim):
                    K[b + i - j, tip + j] += Kt[i, j]
        return f

    def _along_path(self, beam, q, Fc: float, phi: float, f: np.ndarray, tip: int) -> np.ndarray:
        """F = -F_c t + F_c cot α b with t the path's direction: 2D b = cos φ (t turned by
        +90°); 3D b = cos φ e_2 + sin φ e_3 of the reference section, less its part along t."""
        t = np.asarray(self.path_direction, dtype=float)
        if beam.dim == 2:
            b = math.cos(phi) * np.array([-t[1], t[0]])
        else:
            b = math.cos(phi) * beam.R0[:, 1] + math.sin(phi) * beam.R0[:, 2]
            b -= (b @ t) * t
            b /= np.linalg.norm(b)
        F = Fc * (-t + self.lateral_ratio * b)
        self.force, self.axial = F, -Fc * t
        if self.stations is None:
            f[tip:tip + beam.dim] = F
            return f
        return self._spread(beam, q, F, self.axial, f, tip)

    def _spread(self, beam, q, F, F_ax, f, tip):
        """The lateral part F - F_ax over the face's stations, the axial part at the tip."""
        assert self.shares is not None and self.stations is not None
        f = beam.point_load(q, self.stations, self.shares[:, None] * (F - F_ax))
        f[tip:tip + beam.dim] += F_ax
        return f

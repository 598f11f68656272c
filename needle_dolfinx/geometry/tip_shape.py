"""The shape of a blunt needle's tip: the height of its surface above the apex over the footprint.

z(l) >= 0 at the lateral offset l from the axis: flat z = 0, cone z = |l| / tan α, bevel
z = (r - l·e_b) / tan β. More in docs/design.md, "Module notes", `needle_dolfinx.geometry.tip_shape`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TIPS", "TipShape"]

#: The tip shapes by scene name.
TIPS = ("flat", "cone", "bevel")


@dataclass(frozen=True)
class TipShape:
    """A blunt tip's surface: z(l) >= 0 above the apex at the lateral offset l.

    Attributes:
        kind: ``"flat"``, ``"cone"`` or ``"bevel"``.
        angle_deg: the cone's semi-vertical angle α or the bevel's angle β to the axis,
            degrees, in (0, 90) (unused by ``flat``).
        azimuth_deg: the bevel's apex direction φ_b from +x towards +y, degrees (2D: 0 or
            180, the side of the axis normal n rotated by +90° or the other).

    Note:
        Raises ValueError for an unknown kind, an angle outside (0, 90) degrees or, in 2D,
        a bevel azimuth other than 0 or 180 (:meth:`heights`).
    """

    kind: str = "flat"
    angle_deg: float = 30.0
    azimuth_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in TIPS:
            raise ValueError(f"TipShape: kind must be one of {TIPS}, not {self.kind!r}")
        if self.kind != "flat" and not 0.0 < self.angle_deg < 90.0:
            raise ValueError(f"TipShape: angle_deg must be in (0, 90) degrees, got {self.angle_deg!r}")

    def heights(self, X: np.ndarray, centre: np.ndarray, n: np.ndarray, radius: float) -> np.ndarray:
        """z at the nodes X: the tip surface's height above the apex along -n, m.

        Args:
            X: reference positions of the footprint nodes, (k, dim).
            centre: the footprint's centre on the axis, (dim,).
            n: the unit axis, into the tissue, (dim,).
            radius: the needle radius r, m.

        Returns:
            (k,) heights >= 0 (zeros for a flat tip).
        """
        X = np.asarray(X, dtype=float)
        if self.kind == "flat":
            return np.zeros(len(X))
        rel = X - np.asarray(centre, dtype=float)
        lat = rel - np.outer(rel @ n, n)  # the offsets in the plane normal to the axis
        cot = 1.0 / math.tan(math.radians(self.angle_deg))
        if self.kind == "cone":
            return np.sqrt((lat * lat).sum(axis=1)) * cot
        e_b = self.apex_direction(n)
        return np.maximum(radius - lat @ e_b, 0.0) * cot

    def contact_normal(self, n: np.ndarray) -> np.ndarray:
        """ν: the direction in which the tip pushes the tissue, unit, (dim,).

        A bevel's face normal sin β n - cos β e_b (a plane: one normal, the frictionless
        face's push with its lateral part); n for flat and cone (Sneddon's frictionless
        punch, whose lateral pushes cancel around the axis).
        """
        n = np.asarray(n, dtype=float)
        if self.kind != "bevel":
            return n
        b = math.radians(self.angle_deg)
        nu = math.sin(b) * n - math.cos(b) * self.apex_direction(n)
        return nu / np.linalg.norm(nu)

    def apex_direction(self, n: np.ndarray) -> np.ndarray:
        """e_b: the unit direction normal to n from the axis to the bevel's apex, (dim,)."""
        n = np.asarray(n, dtype=float)
        ph = math.radians(self.azimuth_deg)
        if n.size == 2:
            side = round(math.cos(ph))
            if abs(side) != 1 or abs(math.sin(ph)) > 1e-9:
                raise ValueError(f"TipShape: in 2D the bevel's azimuth_deg must be 0 or 180, got {self.azimuth_deg!r}")
            return side * np.array([-n[1], n[0]])
        e = np.array([math.cos(ph), math.sin(ph), 0.0])
        e -= (e @ n) * n
        return e / np.linalg.norm(e)

"""Friction laws: the force per unit contact length that the needle exerts on the tissue.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.friction`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SignLaw", "TanhLaw", "KarnoppLaw", "LAWS", "make_law"]


@dataclass(frozen=True)
class SignLaw:
    """Eq. 18, the paper's simplest law: |q| = K, opposite to v*; q(0) = 0.

    Attributes:
        K: force per unit contact length, N/m.
    """

    K: float = 50.0
    name: str = "sign"
    #: Coulomb-type (stick bound = sliding force, no viscous term): the implicit problem
    #: is then a convex box-constrained QP with a unique solution.
    stick_slip = "box"

    @property
    def stick(self) -> float:
        return self.K

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.sign(v_star)

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return -self.K * s

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return np.zeros_like(v)


@dataclass(frozen=True)
class TanhLaw:
    """Eq. 18 with the sign regularized: q = -K tanh(v*/v_s).

    Attributes:
        K: force per unit contact length at |v*| >> v_s, N/m.
        v_s: velocity scale of the regularization, m/s.
    """

    K: float = 50.0
    v_s: float = 1e-3
    name: str = "tanh"

    stick = None
    #: bounded and strictly monotone: the implicit solve inverts it (:meth:`inverse`)
    stick_slip = "smooth"

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.tanh(v_star / self.v_s)

    def inverse(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v*, dv*/dq) on the law's graph for |q| < K: v* = v_s artanh(-q/K)."""
        r = -q / self.K
        return self.v_s * np.arctanh(r), -self.v_s / (self.K * (1.0 - r * r))

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self(v)

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return -self.K / self.v_s / np.cosh(v / self.v_s) ** 2


@dataclass(frozen=True)
class KarnoppLaw:
    """A Karnopp law with a stick band (after Okamura et al.'s modified Karnopp model).

    Outside the stick band, |v*| > Δv: Coulomb plus viscous, q = -(C sgn v* + b v*).
    Inside, the tissue sticks: Karnopp's force is whatever holds the relative velocity at
    zero, bounded by the breakaway level D. The implicit solve computes that force exactly
    (stick at v* = 0 while |q| <= D). The explicit evaluation does not know it, so there it
    is approximated by a stiff linear branch q = -D v*/Δv, which reaches D at the band edge.

    Attributes:
        C: dynamic (Coulomb) force per unit length, N/m.
        b: viscous coefficient, N·s/m^2.
        D: breakaway (static) force per unit length, N/m, D >= C.
        dv: half-width Δv of the stick band, m/s.
    """

    C: float = 40.0
    b: float = 0.0
    D: float = 50.0
    dv: float = 1e-4
    name: str = "karnopp"

    @property
    def stick(self) -> float:
        return self.D

    @property
    def stick_slip(self) -> str:
        """Coulomb (C = D, b = 0): a box QP; no viscous term: D while sticking, C while
        sliding, a box QP per step; otherwise the active-set Newton iteration."""
        if self.b == 0.0:
            return "box" if self.C == self.D else "static-kinetic"
        return "active-set"

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        v = np.asarray(v_star, dtype=float)
        slide = -(self.C * np.sign(v) + self.b * v)
        stick = -self.D * v / self.dv
        return np.where(np.abs(v) > self.dv, slide, stick)

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return -(self.C * s + self.b * v)

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return np.full_like(v, -self.b)


LAWS = {"sign": SignLaw, "tanh": TanhLaw, "karnopp": KarnoppLaw}


def make_law(name: str, **params) -> object:
    """Build a law by name with its parameters (see :data:`LAWS`)."""
    if name not in LAWS:
        raise ValueError(f"friction.law must be one of {sorted(LAWS)}, not {name!r}")
    return LAWS[name](**params)

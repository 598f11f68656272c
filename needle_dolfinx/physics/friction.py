"""Friction laws: the force per unit contact length that the needle exerts on the tissue.

The paper's local friction force (eq. 15) is f_k = 2πr R_f(v*_k) l_k along the needle
axis, with R_f the distribution coefficient of eq. 1. A law here returns
q(v*) = 2πr R_f(v*) in N/m, the force on the *tissue* per unit contact length, signed
along the axis n (pointing into the tissue). v* = n·(v_tissue - v_needle) is the tissue's
velocity relative to the needle (eq. 13).

Sign convention: friction drags the tissue along with the needle's motion relative to it,
so q opposes v*: q(v*) < 0 when v* > 0. The paper's eq. 18 gives the force on the needle,
f = +K l_c for v* > 0; the force on the tissue is its opposite.

A new law is any callable object ``law(v_star: ndarray) -> ndarray`` with a ``name``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SignLaw:
    """Eq. 18, the paper's simplest law: |q| = K, opposite to v*; q(0) = 0.

    Attributes:
        K: force per unit contact length, N/m.
    """

    K: float = 50.0
    name: str = "sign"

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.sign(v_star)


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

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return -self.K * np.tanh(v_star / self.v_s)


@dataclass(frozen=True)
class KarnoppLaw:
    """A Karnopp law with a stick band (after Okamura et al.'s modified Karnopp model).

    Outside the stick band, |v*| > Δv: Coulomb plus viscous, q = -(C sgn v* + b v*).
    Inside, the tissue sticks: Karnopp's force is whatever holds the relative velocity at
    zero, bounded by the breakaway level D. An explicit step does not know that force, so
    it is approximated by a stiff linear branch q = -D v*/Δv, which reaches D at the band
    edge and keeps |v*| inside the band small.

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

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        v = np.asarray(v_star, dtype=float)
        slide = -(self.C * np.sign(v) + self.b * v)
        stick = -self.D * v / self.dv
        return np.where(np.abs(v) > self.dv, slide, stick)


LAWS = {"sign": SignLaw, "tanh": TanhLaw, "karnopp": KarnoppLaw}


def make_law(name: str, **params) -> object:
    """Build a law by name with its parameters (see :data:`LAWS`)."""
    if name not in LAWS:
        raise ValueError(f"friction.law must be one of {sorted(LAWS)}, not {name!r}")
    return LAWS[name](**params)

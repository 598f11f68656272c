"""Hermite cubics of a two-node beam element on ξ = x/l in [0, 1] (Euler-Bernoulli).

w(ξ) = H_1 w_1 + H_2 θ_1 + H_3 w_2 + H_4 θ_2 with H_1 = 1 - 3ξ² + 2ξ³, H_2 = l ξ (1 - ξ)²,
H_3 = 3ξ² - 2ξ³, H_4 = -l ξ² (1 - ξ). In the corotational frame the ends do not move
sideways (w_1 = w_2 = 0): the lateral displacement is H_2 θ̄_1 + H_4 θ̄_2.
"""
from __future__ import annotations

import numpy as np

__all__ = ["shape", "shape_dxi", "stiffness", "mass"]


def shape(xi, l):
    """(H_1, H_2, H_3, H_4) at ξ (any shape) for an element of length l."""
    xi = np.asarray(xi, dtype=float)
    x2 = xi * xi
    return (1.0 - 3.0 * x2 + 2.0 * x2 * xi, l * xi * (1.0 - xi) ** 2,
            3.0 * x2 - 2.0 * x2 * xi, -l * x2 * (1.0 - xi))


def shape_dxi(xi, l):
    """dH/dξ of :func:`shape`."""
    xi = np.asarray(xi, dtype=float)
    return (6.0 * xi * (xi - 1.0), l * (1.0 - 4.0 * xi + 3.0 * xi * xi),
            6.0 * xi * (1.0 - xi), l * (3.0 * xi * xi - 2.0 * xi))


def stiffness(EI: float, l: float) -> np.ndarray:
    """The bending stiffness on (w_1, θ_1, w_2, θ_2), (4, 4): ∫ EI H'' H''^T dx."""
    return EI / l ** 3 * np.array([[12.0, 6 * l, -12.0, 6 * l],
                                   [6 * l, 4 * l * l, -6 * l, 2 * l * l],
                                   [-12.0, -6 * l, 12.0, -6 * l],
                                   [6 * l, 2 * l * l, -6 * l, 4 * l * l]])


def mass(rho_A: float, l: float) -> np.ndarray:
    """The consistent mass on (w_1, θ_1, w_2, θ_2), (4, 4): ∫ ρA H H^T dx."""
    return rho_A * l / 420.0 * np.array([[156.0, 22 * l, 54.0, -13 * l],
                                         [22 * l, 4 * l * l, 13 * l, -3 * l * l],
                                         [54.0, 13 * l, 156.0, -22 * l],
                                         [-13 * l, -3 * l * l, -22 * l, 4 * l * l]])

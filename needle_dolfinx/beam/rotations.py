"""Rotations of 3D beam nodes: the exponential map of SO(3), its logarithm and Jacobians.

A rotation vector ψ (axis times angle) gives R = exp(ψ̂) (Rodrigues). Varying it,
δR R^T = (J(ψ) δψ)^ with the left Jacobian J(ψ) = I + (1 - cos ψ)/ψ² ψ̂ + (ψ - sin ψ)/ψ³ ψ̂²;
its inverse J^{-1}(θ) = I - ½ θ̂ + (1/θ² - (1 + cos θ)/(2 θ sin θ)) θ̂². Every function takes
stacks (..., 3) or (..., 3, 3); below SMALL rad the coefficients are their Taylor series.
"""
from __future__ import annotations

import numpy as np

__all__ = ["skew", "expm", "logm", "jacobian", "jacobian_inv"]

#: Angles below this use the Taylor series of the coefficients (their error is < 1e-17).
SMALL = 1e-4


def skew(v: np.ndarray) -> np.ndarray:
    """v̂ with v̂ w = v × w, (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _angle(v: np.ndarray):
    th = np.sqrt(np.einsum("...i,...i->...", v, v))
    small = th < SMALL
    return th, small, np.where(small, 1.0, th)


def _with_skew(a, b, v):
    """I + a v̂ + b v̂², a and b of shape (...)."""
    K = skew(v)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def expm(psi: np.ndarray) -> np.ndarray:
    """exp(ψ̂) = I + sin ψ/ψ ψ̂ + (1 - cos ψ)/ψ² ψ̂², (..., 3, 3)."""
    psi = np.asarray(psi, dtype=float)
    th, small, ts = _angle(psi)
    t2 = th * th
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    return _with_skew(a, b, psi)


def logm(R: np.ndarray) -> np.ndarray:
    """The rotation vector θ (angle < π) of R = exp(θ̂), (..., 3)."""
    R = np.asarray(R, dtype=float)
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], axis=-1)  # sin θ times the axis
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    th = np.arctan2(s, c)
    small = s < SMALL
    factor = np.where(small, 1.0 + s * s / 6.0, th / np.where(small, 1.0, s))
    return factor[..., None] * v


def jacobian(psi: np.ndarray) -> np.ndarray:
    """The left Jacobian J(ψ): δR R^T = (J δψ)^, (..., 3, 3)."""
    psi = np.asarray(psi, dtype=float)
    th, small, ts = _angle(psi)
    t2 = th * th
    a = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    b = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / (ts * ts * ts))
    return _with_skew(a, b, psi)


def jacobian_inv(theta: np.ndarray) -> np.ndarray:
    """J(θ)^{-1}: δθ = J^{-1} ω for a spin ω with δR R^T = ω̂, (..., 3, 3)."""
    theta = np.asarray(theta, dtype=float)
    th, small, ts = _angle(theta)
    t2 = th * th
    b = np.where(small, 1.0 / 12.0 + t2 / 720.0,
                 1.0 / (ts * ts) - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)))
    return _with_skew(np.full(th.shape, -0.5), b, theta)

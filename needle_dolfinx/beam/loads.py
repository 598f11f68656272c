"""Loads on a beam: a load is a callable ``load(beam, q, t, K) -> f``.

``f`` (ndof,) is the load's nodal force at the dofs q and time t, N. When the band ``K`` is
given (not None) the load adds its stiffness -∂f/∂q into it (a follower or a spring load;
a fixed force has none).
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

__all__ = ["BeamLoad", "PointLoad", "DistributedLoad", "GAUSS"]

#: 4-point Gauss-Legendre on [0, 1] (exact to degree 7: a cubic times a cubic).
_g, _w = np.polynomial.legendre.leggauss(4)
GAUSS = (0.5 * (_g + 1.0), 0.5 * _w)


class BeamLoad(Protocol):
    def __call__(self, beam, q: np.ndarray, t: float, K: np.ndarray | None = None) -> np.ndarray:
        """The nodal force (ndof,), N; adds -∂f/∂q into the band K if given."""


class PointLoad:
    """A force of fixed direction at a station of the needle (dead load).

    Args:
        s: station, m from the base (L: the tip).
        force: F, (dim,), N, or a function of t returning it.
    """

    def __init__(self, s: float, force) -> None:
        self.s = float(s)
        if callable(force):
            self.force: Callable[[float], np.ndarray] = force
        else:
            F = np.asarray(force, dtype=float)
            self.force = lambda t: F

    def __call__(self, beam, q, t, K=None):
        return beam.point_load(q, [self.s], np.atleast_2d(self.force(t)))


class DistributedLoad:
    """A force per unit length of fixed direction over [s_0, s_1] (4 Gauss points an element).

    Args:
        intensity: q, (dim,), N/m.
        s0, s1: the loaded stretch, m from the base (default: the whole needle).
    """

    def __init__(self, intensity, s0: float = 0.0, s1: float | None = None) -> None:
        self.intensity = np.asarray(intensity, dtype=float)
        self.s0, self.s1 = float(s0), s1

    def stations(self, beam) -> tuple[np.ndarray, np.ndarray]:
        """(stations, weights in m) of the quadrature over the loaded stretch."""
        s1 = beam.length if self.s1 is None else float(self.s1)
        edges = np.union1d(beam.s_nodes[(beam.s_nodes > self.s0) & (beam.s_nodes < s1)], [self.s0, s1])
        a, b = edges[:-1, None], edges[1:, None]
        return (a + (b - a) * GAUSS[0]).ravel(), ((b - a) * GAUSS[1]).ravel()

    def __call__(self, beam, q, t, K=None):
        s, w = self.stations(beam)
        return beam.point_load(q, s, w[:, None] * self.intensity)

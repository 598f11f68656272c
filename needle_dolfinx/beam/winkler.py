"""A tissue that reduces to springs: a Winkler bed along the path the needle cut.

The force per unit length -k P (x(s) - p(σ)), P = I - t t^T, with 4 Gauss points an element
(docs/design.md, "Module notes"); on a straight path it is Hetényi's beam on an elastic
foundation, E I w'''' + k w = q.
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.beam.banded import station_loads
from needle_dolfinx.beam.loads import GAUSS

__all__ = ["CutPath", "WinklerBed"]

_NONE = {2: np.zeros((0, 2, 2)), 3: np.zeros((0, 3, 3))}
_NO_BAND = np.zeros((1, 1))


class CutPath:
    """A polyline of the points the tip cut, with their arc lengths σ from the first.

    Args:
        points: the first point(s), (dim,) or (m, dim), m.
        direction: the unit tangent of a path of one point (where the tip will go), (dim,).
    """

    def __init__(self, points, direction=None) -> None:
        p = np.atleast_2d(np.asarray(points, dtype=float))
        self._p = [row.copy() for row in p]
        self._sigma = [0.0]
        for a, b in zip(p[:-1], p[1:]):
            self._sigma.append(self._sigma[-1] + float(np.linalg.norm(b - a)))
        self._direction = None if direction is None else np.asarray(direction, dtype=float)
        self._cache: tuple | None = None

    @classmethod
    def straight(cls, origin, direction, length: float) -> "CutPath":
        """The segment from ``origin`` along the unit ``direction`` over ``length``."""
        o, d = np.asarray(origin, dtype=float), np.asarray(direction, dtype=float)
        return cls(np.stack([o, o + float(length) * d]))

    def __len__(self) -> int:
        return len(self._p)

    @property
    def points(self) -> np.ndarray:
        """The path's points, (m, dim), m."""
        return np.array(self._p)

    @property
    def sigma(self) -> np.ndarray:
        """Arc length of each point from the first, (m,), m."""
        return np.array(self._sigma)

    @property
    def length(self) -> float:
        """The arc length of the whole path, m."""
        return self._sigma[-1]

    def append(self, point) -> None:
        """Extend the path to ``point`` (the tip's new position); a point closer than 1e-15 m
        to the last is not added."""
        p = np.asarray(point, dtype=float)
        ds = float(np.linalg.norm(p - self._p[-1]))
        if ds > 1e-15:
            self._p.append(p.copy())
            self._sigma.append(self._sigma[-1] + ds)
            self._cache = None

    def at(self, sigma) -> tuple[np.ndarray, np.ndarray]:
        """(points (m, dim), unit tangents (m, dim)) at arc lengths σ (clipped to the path):
        linear between the points, each segment's own tangent."""
        if self._cache is None:
            P, S = np.array(self._p), np.array(self._sigma)
            if len(P) == 1:
                P = np.stack([P[0], P[0] + self._direction])
                S = np.array([0.0, 1.0])
            seg = np.diff(P, axis=0)
            T = seg / np.linalg.norm(seg, axis=1)[:, None]
            self._cache = (P, S, T)
        P, S, T = self._cache
        sig = np.minimum(np.maximum(np.atleast_1d(np.asarray(sigma, dtype=float)), S[0]), S[-1])
        if len(S) == 2:  # one segment (a guide's straight path)
            frac = (sig - S[0]) / (S[1] - S[0])
            return P[0] + frac[:, None] * (P[1] - P[0]), np.broadcast_to(T[0], (len(sig), len(T[0])))
        j = np.minimum(np.maximum(np.searchsorted(S, sig, side="right") - 1, 0), len(S) - 2)
        frac = (sig - S[j]) / (S[j + 1] - S[j])
        return P[j] + frac[:, None] * (P[j + 1] - P[j]), T[j]


class WinklerBed:
    """The spring bed along a cut path acting on the needle's stations inside it.

    Args:
        path: the cut path (:class:`CutPath`).
        modulus: k, N/m² (force per unit length per unit lateral offset).
        offset: σ(s) = s + offset: the path's arc length at station s, m (the caller moves it
            as the needle slides).
        sigma_min: the bed starts there, m.
        sigma_max: the bed ends there (default: the path's end), m.

    Attributes:
        force: the bed's resultant on the needle of the last call, (dim,), N.
    """

    def __init__(self, path: CutPath, modulus: float, offset: float = 0.0, sigma_min: float = 0.0,
                 sigma_max: float | None = None) -> None:
        if not modulus >= 0.0:
            raise ValueError(f"WinklerBed: modulus must be >= 0, got {modulus}")
        self.path, self.modulus, self.offset = path, float(modulus), float(offset)
        self.sigma_min, self.sigma_max = float(sigma_min), sigma_max
        self.force = np.zeros(0)
        self._quad: tuple | None = None

    def stations(self, beam) -> tuple[np.ndarray, np.ndarray]:
        """(stations s, weights in m) of the quadrature over the needle inside the bed."""
        s_end = self.path.length if self.sigma_max is None else float(self.sigma_max)
        s0, s1 = max(0.0, self.sigma_min - self.offset), min(beam.length, s_end - self.offset)
        if s1 <= s0:
            return np.zeros(0), np.zeros(0)
        knots = beam.s_nodes[(beam.s_nodes > s0) & (beam.s_nodes < s1)]
        edges = np.concatenate([[s0], knots, [s1]])
        a, b = edges[:-1, None], edges[1:, None]
        return (a + (b - a) * GAUSS[0]).ravel(), ((b - a) * GAUSS[1]).ravel()

    def _quadrature(self, beam):
        """Stations, their springs k w_g and the path's points and tangents there: fixed
        while the offset, the path and the bed's ends are (one step's Newton iterations)."""
        key = (id(beam), self.offset, self.sigma_min, self.sigma_max, len(self.path), self.modulus)
        if self._quad is None or self._quad[0] != key:
            s, w = self.stations(beam)
            p, tan = self.path.at(s + self.offset) if s.size else (np.zeros((0, beam.dim)),) * 2
            if len(self.path) == 2 and s.size:  # one tangent: one projector
                W = (self.modulus * w)[:, None, None] * (np.eye(beam.dim) - np.outer(tan[0], tan[0]))[None]
            else:
                W = (self.modulus * w)[:, None, None] * (np.eye(beam.dim) - tan[:, :, None] * tan[:, None, :])
            self._quad = (key, s, self.modulus * w, p, tan, W)
        return self._quad[1:]

    def __call__(self, beam, q, t, K=None):
        s, kw, p, tan, W = self._quadrature(beam)
        f = np.zeros(beam.ndof)
        if s.size == 0 or self.modulus == 0.0:
            self.force = np.zeros(beam.dim)
            return f
        e, x, _, J = beam.stations(q, s)
        r = x - p
        r -= np.einsum("md,md->m", r, tan)[:, None] * tan
        F = -kw[:, None] * r  # each Gauss point's spring, N/m, times the offset
        self.force = F.sum(axis=0)
        if K is None:
            station_loads(beam.dpn, e, J, F, _NONE[beam.dim], f, _NO_BAND, 0)
        else:
            station_loads(beam.dpn, e, J, F, W, f, K, beam.band.b)
        return f

"""What a 2D and a 3D needle share: the straight reference chain of nodes and the readings
at stations along it (m from the base), all from the dimension's ``stations``."""
from __future__ import annotations

import numpy as np

from needle_dolfinx.beam.banded import Band, station_loads
from needle_dolfinx.beam.section import BeamSection

__all__ = ["NodeChain"]


class NodeChain:
    """n two-node elements on the straight reference needle from ``origin`` along ``axis``.

    Node i sits at X_i = origin + s_i axis, s_i = i L/n; ``dpn`` dofs a node, ``dim``
    coordinates. Subclasses give ``stations(q, s) -> (elements, x, t, J)``.

    Args:
        length: L, m.
        n_elements: n.
        section: the cross-section.
        origin: the base's reference position, (dim,), m.
        axis: from the base to the tip, (dim,) (normalized here).
        corotational: False: the small-displacement element.

    Note:
        Raises ValueError for n_elements < 1, length <= 0 or a zero axis.
    """

    dim = 0
    dpn = 0

    def __init__(self, length: float, n_elements: int, section: BeamSection, origin, axis,
                 corotational: bool) -> None:
        name = type(self).__name__
        if n_elements < 1 or not length > 0.0:
            raise ValueError(f"{name}: need n_elements >= 1 and length > 0, got {n_elements}, {length}")
        a = np.asarray(axis, dtype=float)
        if a.shape != (self.dim,) or not np.linalg.norm(a) > 0.0:
            raise ValueError(f"{name}: axis must be a non-zero {self.dim}-vector, got {axis}")
        self.length, self.n_elements, self.section = float(length), int(n_elements), section
        self.axis = a / np.linalg.norm(a)
        self.origin = np.asarray(origin, dtype=float)
        self.n_nodes = self.n_elements + 1
        self.ndof = self.dpn * self.n_nodes
        self.l0 = self.length / self.n_elements
        self.s_nodes = np.linspace(0.0, self.length, self.n_nodes)
        self.X = self.origin + self.s_nodes[:, None] * self.axis
        self._dX = self.X[1:] - self.X[:-1]  # chords from these: rounded as l_0, not as |X|
        self.band = Band(self.n_nodes, self.dpn)
        self.corotational = bool(corotational)
        self._no_spring = np.zeros((0, self.dim, self.dim))
        self._K0 = np.zeros((0, 0))  # the subclass's small-displacement stiffness (band)

    def stations(self, q: np.ndarray, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _corotational_force(self, q: np.ndarray, tangent: bool) -> tuple[np.ndarray, np.ndarray | None]:
        raise NotImplementedError

    def internal_force(self, q: np.ndarray, tangent: bool = False, linear: bool | None = None):
        """The internal force f_int(q) and, with ``tangent``, its band K_T = ∂f_int/∂q.

        Args:
            q: dofs, (ndof,).
            tangent: also return the tangent.
            linear: None: the beam's own formulation; True: the small-displacement one
                (the band ``_K0`` of the subclass).

        Returns:
            (f_int (ndof,), K_T band or None).
        """
        if linear is None:
            linear = not self.corotational
        if linear:
            return self.band.matvec(self._K0, q), (self._K0 if tangent else None)
        return self._corotational_force(q, tangent)

    def node_positions(self, q: np.ndarray) -> np.ndarray:
        """x_i = X_i + u_i, (n_nodes, dim)."""
        return self.X + q.reshape(-1, self.dpn)[:, :self.dim]

    def locate(self, s) -> tuple[np.ndarray, np.ndarray]:
        """(element, ξ) of stations s (m from the base, clipped to [0, L]), arrays."""
        s = np.minimum(np.maximum(np.atleast_1d(np.asarray(s, dtype=float)), 0.0), self.length)
        e = np.minimum((s / self.l0).astype(np.int64), self.n_elements - 1)
        return e, s / self.l0 - e

    def position(self, q: np.ndarray, s) -> np.ndarray:
        """The centerline x(s), (m, dim), at stations s (m,)."""
        return self.stations(q, s)[1]

    def direction(self, q: np.ndarray, s) -> np.ndarray:
        """The centerline's unit tangent at stations s, (m, dim)."""
        return self.stations(q, s)[2]

    def load_matrix(self, q: np.ndarray, s) -> tuple[np.ndarray, np.ndarray]:
        """(dofs (m, 2 dpn), J (m, dim, 2 dpn)) of :meth:`stations`."""
        e, _, _, J = self.stations(q, s)
        return self.dpn * e[:, None] + np.arange(2 * self.dpn), J

    def point_load(self, q: np.ndarray, s, F) -> np.ndarray:
        """The nodal loads of forces F (m, dim), N, at stations s (m,): Σ J^T F, (ndof,)."""
        e, _, _, J = self.stations(q, s)
        f = np.zeros(self.ndof)
        station_loads(self.dpn, e, J, np.ascontiguousarray(np.atleast_2d(F), dtype=float), self._no_spring, f,
                      np.zeros((1, 1)), 0)
        return f

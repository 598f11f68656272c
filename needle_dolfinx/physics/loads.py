"""A user's own loads: a traction on a boundary segment, with the tissue's thickness.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.loads`.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import ufl
from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.physics import kinematics

__all__ = ["Traction", "segment_facets"]


def segment_facets(msh, p0: Sequence[float], p1: Sequence[float], rtol: float = 1e-9) -> np.ndarray:
    """Boundary facets (local indices) that lie on the segment p0-p1.

    A facet belongs when both its vertices are on the segment (to ``rtol`` of its length);
    make p0 and p1 mesh vertices (``BlockGeometry.points``) for the segment to be covered
    exactly.
    """
    a, b = np.asarray(p0, dtype=float)[:2], np.asarray(p1, dtype=float)[:2]
    d = b - a
    length = float(np.hypot(*d))
    tol = rtol * length

    def on(x):
        rel = x[:2].T - a
        s = rel @ d / (length * length)
        dist = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / length
        return (dist <= tol) & (s >= -rtol) & (s <= 1.0 + rtol)

    return dmesh.locate_entities_boundary(msh, msh.topology.dim - 1, on)


class Traction:
    """A traction t(t) on boundary facets as nodal forces F = ∫_Γ b t·w ds, N.

    Args:
        V: the displacement space (vector P1).
        facets: boundary facets of the loaded segment (local indices, e.g.
            ``facet_tags.find(TAGS["top"])`` or :func:`segment_facets`).
        value: traction, N/m² (force per unit area of the face): a (2,) vector or a
            function of time t -> (2,).
        thickness: out-of-plane thickness b of the tissue, m (``tissue.thickness``; unused
            axisymmetric).
        plane: the tissue's 2D hypothesis; "axisymmetric" weights by 2πr (x[0] = r).

    Note:
        Raises ValueError for a planar thickness that is not > 0.
    """

    def __init__(self, V, facets: np.ndarray, value: Sequence[float] | Callable[[float], Sequence[float]],
                 thickness: float | None, plane: str = "strain") -> None:
        axisymmetric = plane == "axisymmetric"
        if not axisymmetric and not (thickness is not None and thickness > 0.0):
            raise ValueError(f"Traction: thickness must be > 0 m, got {thickness!r}")
        msh = V.mesh
        facets = np.unique(np.asarray(facets, dtype=np.int32))
        tags = dmesh.meshtags(msh, msh.topology.dim - 1, facets, np.ones(facets.size, dtype=np.int32))
        ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
        w = ufl.TestFunction(V)
        b = (kinematics.weight(w, None, plane) if axisymmetric
             else fem.Constant(msh, compat.ScalarType(thickness)))
        n_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
        #: nodal forces of the unit tractions e_x and e_y, owned dofs, N per (N/m²)
        self.unit = []
        for k in range(2):
            e = ufl.as_vector([1.0 if j == k else 0.0 for j in range(2)])
            vec = compat.assemble_vector(fem.form(b * ufl.dot(e, w) * ds(1)))
            self.unit.append(vec.array[:n_owned].copy())
            vec.destroy()
        self.value = value
        self.thickness = None if thickness is None or axisymmetric else float(thickness)
        self._n = n_owned

    def at(self, t: float) -> np.ndarray:
        """The traction vector at time t, N/m²."""
        v = self.value(t) if callable(self.value) else self.value
        return np.asarray(v, dtype=float)

    def nodal(self, t: float) -> np.ndarray:
        """Nodal forces at time t, owned dofs, N."""
        tx, ty = self.at(t)
        return tx * self.unit[0] + ty * self.unit[1]

    def __call__(self, t: float, f: np.ndarray) -> None:
        f[:self._n] += self.nodal(t)

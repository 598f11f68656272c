"""The axisymmetric tissue block: the r-z half-plane of a cylinder, meshed by gmsh.

The geometry is ``geo/axisym_block.geo``: x = r >= 0 (the symmetry axis is x = 0), y = z
up, [0, R] x [0, H]. A vertical needle on the axis meets the top at N_C = (0, H), a mesh
vertex; the shaft's surface r = A (the needle radius) starts at the vertex (A, H), where
the Local Constraint Method's line runs down, refined as the 2D block's path. Facet tags as
the 2D block's (:data:`TAGS`), the left side being the axis.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from needle_dolfinx.geometry.tissue_mesh import TissueMesh, mesh_geo_file

__all__ = ["GEO_FILE", "TAGS", "AxisymGeometry", "build_axisym_mesh"]

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "axisym_block.geo"

#: Physical tags written by axisym_block.geo (the 2D block's, the left side the axis).
TAGS = {"tissue": 1, "bottom": 1, "right": 2, "top": 3, "axis": 4, "N_C": 5, "shaft": 6}


@dataclass(frozen=True)
class AxisymGeometry:
    """Parameters of the axisymmetric block (SI units).

    Attributes:
        radius: R, the block's radius, m.
        height: H, m.
        needle_radius: A, the shaft's surface r = A, m (0 < A < R).
        h: target element size, m.
        h_path: element size along the shaft line r = A, m; 0 switches refinement off.
        path_depth: length of the refined line from the top, m (clipped to the block).
        path_width: half-width of the refined band around it, m.

    Note:
        Raises ValueError for a needle radius outside (0, R) or a size <= 0.
    """

    radius: float = 0.04
    height: float = 0.08
    needle_radius: float = 0.5e-3
    h: float = 0.002
    h_path: float = 0.0
    path_depth: float = 0.04
    path_width: float = 0.004

    def __post_init__(self) -> None:
        if not 0.0 < self.needle_radius < self.radius:
            raise ValueError(f"needle_radius = {self.needle_radius} must lie in (0, radius = {self.radius}) m")
        if not (self.h > 0.0 and self.height > 0.0):
            raise ValueError(f"h = {self.h} and height = {self.height} must be > 0 m")

    @property
    def axis_point(self) -> np.ndarray:
        """N_C = (0, H): where the axis meets the top surface, the footprint's centre, (2,)."""
        return np.array([0.0, self.height])

    @property
    def contact_point(self) -> np.ndarray:
        """(A, H): where the shaft's surface meets the top, the LCM line's origin, (2,)."""
        return np.array([self.needle_radius, self.height])


def build_axisym_mesh(geom: AxisymGeometry = AxisymGeometry(), comm=MPI.COMM_WORLD) -> TissueMesh:
    """Mesh the r-z half-plane with gmsh on rank 0 and distribute it with DOLFINx.

    Args:
        geom: block parameters.
        comm: MPI communicator of the mesh.

    Returns:
        The mesh with cell tags (1: tissue) and facet tags (:data:`TAGS`).
    """
    values = [("R", geom.radius), ("H", geom.height), ("A", geom.needle_radius), ("h", geom.h),
              ("h_path", geom.h_path), ("path_depth", min(geom.path_depth, 0.999 * geom.height)),
              ("path_width", geom.path_width)]
    return TissueMesh(*mesh_geo_file(GEO_FILE, values, comm), geom)  # type: ignore[arg-type]

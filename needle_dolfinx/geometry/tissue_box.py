"""The 3D tissue box meshed by gmsh with N_C a vertex of its top face, plain or layered.

More in docs/design.md, "Module notes", `needle_dolfinx.geometry.tissue_box`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np
from mpi4py import MPI

from needle_dolfinx.geometry.layered_mesh import LAYER_TAG0, MAX_INTERFACES, check_depths
from needle_dolfinx.geometry.tissue_mesh import mesh_geo_file

__all__ = ["GEO_FILE", "TAGS", "BoxGeometry", "TissueBox", "build_tissue_box", "needle_axis",
           "box_parameters"]

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "tissue_box.geo"

#: Physical tags written by tissue_box.geo (the 2D block's where they mean the same).
TAGS = {"tissue": 1, "bottom": 1, "right": 2, "top": 3, "left": 4, "N_C": 5,
        "front": 6, "back": 7}


def needle_axis(theta_deg: float, phi_deg: float) -> np.ndarray:
    """Unit needle axis n = (sin θ cos φ, sin θ sin φ, -cos θ), pointing into the tissue.

    Args:
        theta_deg: angle from the downward vertical, degrees (0: vertical).
        phi_deg: azimuth from +x towards +y, degrees.
    """
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])


@dataclass(frozen=True)
class BoxGeometry:
    """Parameters of the 3D tissue box (SI units).

    Attributes:
        width: W along x, m (80 mm, the paper's block extruded to a cube).
        depth: D along y, m (80 mm).
        height: H along z, m (80 mm).
        x_contact, y_contact: N_C on the top face, m (default: the face's centre).
        h: element size far from the path, m.
        h_path: element size along the needle path, m; 0 switches refinement off.
        theta_deg: needle angle from the downward vertical, degrees.
        phi_deg: needle azimuth from +x towards +y, degrees.
        path_depth: length of the refined path from N_C, m (clipped to the box).
        path_width: distance from the path within which the size is h_path, m.
        transition: distance over which the size grows linearly from h_path to h, m.
        depths: interface depths below the top face, m, increasing (empty: one volume).
        points: indices (0 at the top) of the interfaces on which the point where the
            needle axis crosses them is a mesh vertex (those with a puncture force), as N_C
            is a vertex of the top face.
    """

    width: float = 0.08
    depth: float = 0.08
    height: float = 0.08
    x_contact: float | None = None
    y_contact: float | None = None
    h: float = 0.008
    h_path: float = 0.0
    theta_deg: float = 0.0
    phi_deg: float = 0.0
    path_depth: float = 0.04
    path_width: float = 0.002
    transition: float = 0.012
    depths: tuple = field(default_factory=tuple)
    points: tuple = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name, value in (("width", self.width), ("depth", self.depth), ("height", self.height),
                            ("h", self.h)):
            if not value > 0.0:
                raise ValueError(f"{name} = {value} must be > 0 m")
        if self.h_path < 0.0 or self.h_path > self.h:
            raise ValueError(f"h_path = {self.h_path} must lie in [0, h = {self.h}] m")
        if not 0.0 <= self.theta_deg < 90.0:
            raise ValueError(f"theta_deg = {self.theta_deg} must lie in [0, 90) degrees")
        if not (0.0 < self.xc < self.width and 0.0 < self.yc < self.depth):
            raise ValueError(f"N_C = ({self.xc}, {self.yc}) must lie inside the top face")
        object.__setattr__(self, "depths", check_depths(self.depths, self.height))
        object.__setattr__(self, "points", tuple(sorted({int(k) for k in self.points})))
        o, n = self.contact_point, self.axis
        for k in self.points:
            if not 0 <= k < len(self.depths):
                raise ValueError(f"points = {self.points}: interface {k} is not one of the "
                                 f"{len(self.depths)} interfaces")
            p = o + self.depths[k] / -n[2] * n
            if not (0.0 < p[0] < self.width and 0.0 < p[1] < self.depth):
                raise ValueError(f"the needle axis crosses interface {k} at ({p[0]:.6g}, {p[1]:.6g}), "
                                 f"outside the box")

    @property
    def xc(self) -> float:
        return 0.5 * self.width if self.x_contact is None else self.x_contact

    @property
    def yc(self) -> float:
        return 0.5 * self.depth if self.y_contact is None else self.y_contact

    @property
    def contact_point(self) -> np.ndarray:
        """Reference position of N_C, (3,)."""
        return np.array([self.xc, self.yc, self.height])

    @property
    def axis(self) -> np.ndarray:
        """Unit needle axis (3,), :func:`needle_axis` of the two angles."""
        return needle_axis(self.theta_deg, self.phi_deg)

    def travel_to_exit(self) -> float:
        """Length of the needle line from N_C to where it leaves the box, m."""
        o, n = self.contact_point, self.axis
        hi = np.array([self.width, self.depth, self.height])
        t = math.inf
        for k in range(3):
            if n[k] > 1e-15:
                t = min(t, (hi[k] - o[k]) / n[k])
            elif n[k] < -1e-15:
                t = min(t, -o[k] / n[k])
        return t


@dataclass
class TissueBox:
    """A DOLFINx tetrahedral mesh with its tags and the geometry it came from.

    Attributes:
        mesh: the DOLFINx mesh (gdim = tdim = 3).
        cell_tags: 1 ("tissue") without layers, ``LAYER_TAG0 + i`` for layer i otherwise.
        facet_tags: the faces, :data:`TAGS`.
        geometry: the parameters.
        layer_tags: cell tag of each layer, top first (empty without layers).
    """

    mesh: object
    cell_tags: object
    facet_tags: object
    geometry: BoxGeometry
    layer_tags: tuple = ()

    @property
    def depths(self) -> tuple:
        return self.geometry.depths


def box_parameters(geom: BoxGeometry) -> list[tuple[str, float]]:
    """Every .geo parameter of the box (gmsh keeps ``-setnumber`` values from one
    initialize() to the next in a process, so none may be left to a default)."""
    d = geom.depths
    values = [("W", geom.width), ("D", geom.depth), ("H", geom.height), ("XC", geom.xc),
              ("YC", geom.yc), ("h", geom.h), ("h_path", geom.h_path),
              ("theta_deg", geom.theta_deg), ("phi_deg", geom.phi_deg),
              ("path_depth", min(geom.path_depth, 0.999 * geom.travel_to_exit())),
              ("path_width", geom.path_width), ("transition", geom.transition),
              ("NI", len(d))]
    values += [(f"D{k + 1}", d[k] if k < len(d) else 0.0) for k in range(MAX_INTERFACES)]
    values += [(f"P{k + 1}", 1.0 if k in geom.points else 0.0) for k in range(MAX_INTERFACES)]
    return values


def build_tissue_box(geom: BoxGeometry = BoxGeometry(), comm=MPI.COMM_WORLD) -> TissueBox:
    """Mesh the box with gmsh on rank 0 and distribute it with DOLFINx.

    Args:
        geom: box parameters (size, N_C, element sizes, needle path, layers).
        comm: MPI communicator of the mesh.

    Returns:
        The tetrahedral mesh with its cell and facet tags.
    """
    msh, ct, ft = mesh_geo_file(GEO_FILE, box_parameters(geom), comm, dim=3)
    tags = tuple(LAYER_TAG0 + i for i in range(len(geom.depths) + 1)) if geom.depths else ()
    return TissueBox(msh, ct, ft, geom, tags)


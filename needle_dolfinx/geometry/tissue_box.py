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
           "box_parameters", "CYLINDER_GEO_FILE", "CYLINDER_TAGS", "CylinderGeometry", "build_tissue_cylinder"]

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "tissue_box.geo"
#: The round block: ``geo/tissue_cylinder.geo``, its axis the z axis, N_C the top face's centre.
CYLINDER_GEO_FILE = GEO_FILE.with_name("tissue_cylinder.geo")

#: Physical tags written by tissue_box.geo (the 2D block's where they mean the same).
TAGS = {"tissue": 1, "bottom": 1, "right": 2, "top": 3, "left": 4, "N_C": 5,
        "front": 6, "back": 7}


#: Physical tags written by tissue_cylinder.geo (the box's where they mean the same); "tube"
#: the facets of the surface at the needle's radius from its axis (``tube_radius`` > 0).
CYLINDER_TAGS = {"tissue": 1, "bottom": 1, "side": 2, "top": 3, "tube": 4, "N_C": 5}


def needle_axis(theta_deg: float, phi_deg: float) -> np.ndarray:
    """Unit needle axis n = (sin θ cos φ, sin θ sin φ, -cos θ), pointing into the tissue.

    Args:
        theta_deg: angle from the downward vertical, degrees (0: vertical).
        phi_deg: azimuth from +x towards +y, degrees.
    """
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])


def _check_sizes(sizes, h: float, h_path: float, theta_deg: float) -> None:
    """Raise ValueError unless the (name, value) sizes are > 0, 0 <= h_path <= h and 0 <= θ < 90°."""
    for name, value in sizes:
        if not value > 0.0:
            raise ValueError(f"{name} = {value} must be > 0 m")
    if h_path < 0.0 or h_path > h:
        raise ValueError(f"h_path = {h_path} must lie in [0, h = {h}] m")
    if not 0.0 <= theta_deg < 90.0:
        raise ValueError(f"theta_deg = {theta_deg} must lie in [0, 90) degrees")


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
        _check_sizes((("width", self.width), ("depth", self.depth), ("height", self.height), ("h", self.h)),
                     self.h, self.h_path, self.theta_deg)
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


@dataclass(frozen=True)
class CylinderGeometry:
    """Parameters of the 3D tissue cylinder, its axis the z axis (SI units).

    Attributes:
        radius: R, m.
        height: H, m; the top face is z = H, N_C its centre (0, 0, H).
        h, h_path, theta_deg, phi_deg, path_depth, path_width, transition: as
            :class:`BoxGeometry`'s.
        depths: no layers (empty).
        tube_radius: a > 0 embeds the tube, the surface at the distance a from the needle
            axis (the shaft's surface, the axisymmetric model's r = a), from N_C to
            ``tube_depth`` along the axis (clipped to the cylinder), its facets tagged
            ``CYLINDER_TAGS["tube"]``; 0: none.
        tube_depth: the tube's length along the axis, m.

    Note:
        Raises ValueError for a size <= 0, h_path outside [0, h], θ outside [0, 90°) or a
        tube radius < 0.
    """

    radius: float = 0.04
    height: float = 0.08
    h: float = 0.008
    h_path: float = 0.0
    theta_deg: float = 0.0
    phi_deg: float = 0.0
    path_depth: float = 0.04
    path_width: float = 0.002
    transition: float = 0.012
    depths: tuple = ()
    tube_radius: float = 0.0
    tube_depth: float = 0.0

    def __post_init__(self) -> None:
        _check_sizes((("radius", self.radius), ("height", self.height), ("h", self.h)), self.h, self.h_path,
                     self.theta_deg)
        if self.tube_radius < 0.0:
            raise ValueError(f"tube_radius = {self.tube_radius} must be >= 0 m")

    @property
    def contact_point(self) -> np.ndarray:
        """Reference position of N_C, the top face's centre, (3,)."""
        return np.array([0.0, 0.0, self.height])

    @property
    def axis(self) -> np.ndarray:
        """Unit needle axis (3,), :func:`needle_axis` of the two angles."""
        return needle_axis(self.theta_deg, self.phi_deg)

    def travel_to_exit(self) -> float:
        """Length of the needle line from N_C to where it leaves the cylinder, m."""
        n = self.axis
        t = self.height / -n[2]
        lat = math.hypot(n[0], n[1])
        return min(t, self.radius / lat) if lat > 1e-15 else t


def _tube_depth(geom: CylinderGeometry) -> float:
    """The tube's length along the axis: ``tube_depth``, its end cap (radius a, tilted with
    the axis) kept 2 a inside the cylinder."""
    if geom.tube_radius == 0.0:
        return 0.0
    return min(geom.tube_depth, geom.travel_to_exit() - 2.0 * geom.tube_radius)


def build_tissue_cylinder(geom: CylinderGeometry = CylinderGeometry(), comm=MPI.COMM_WORLD) -> TissueBox:
    """Mesh the cylinder with gmsh on rank 0 and distribute it with DOLFINx.

    Args:
        geom: cylinder parameters (size, element sizes, needle path).
        comm: MPI communicator of the mesh.

    Returns:
        The tetrahedral mesh with its cell tags (1) and facet tags (:data:`CYLINDER_TAGS`).
    """
    values = [("R", geom.radius), ("H", geom.height), ("h", geom.h), ("h_path", geom.h_path),
              ("theta_deg", geom.theta_deg), ("phi_deg", geom.phi_deg),
              ("path_depth", min(geom.path_depth, 0.999 * geom.travel_to_exit())),
              ("path_width", geom.path_width), ("transition", geom.transition),
              ("A", geom.tube_radius), ("tube_depth", _tube_depth(geom))]
    msh, ct, ft = mesh_geo_file(CYLINDER_GEO_FILE, values, comm, dim=3)
    return TissueBox(msh, ct, ft, geom)  # type: ignore[arg-type]

"""The tissue block meshed by gmsh with the needle contact point N_C as a vertex (Fig. 4).

The geometry itself is the parametric gmsh file ``geo/tissue_block.geo`` (also reachable
as ``geometry/`` at the top of the repository), so that it can be opened in the gmsh
GUI; this module only sets its parameters, meshes it on rank 0 and hands it to DOLFINx.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "tissue_block.geo"

gmsh = compat.gmsh  # imported by compat with our SIGINT handler kept

#: Physical tags written by tissue_block.geo.
TAGS = {"tissue": 1, "bottom": 1, "right": 2, "top": 3, "left": 4, "N_C": 5}


@dataclass(frozen=True)
class BlockGeometry:
    """Parameters of the tissue block (SI units).

    Attributes:
        width: W, m (paper §V.A: 80 mm).
        height: H, m (80 mm).
        x_contact: x of N_C on the top edge, m (default: mid-width).
        h: target element size, m.
        h_path: element size along the needle path, m; 0 switches refinement off.
        theta_deg: needle angle to the +x axis, degrees, 90 = vertical downwards.
        path_depth: length of the refined path from N_C, m.
        path_width: half-width of the refined band, m.
        points: extra mesh vertices, ((x, y), ...) in m: on a boundary edge or inside the
            block (e.g. the ends of a load segment, a probe), each a vertex of the mesh.
    """

    width: float = 0.08
    height: float = 0.08
    x_contact: float | None = None
    h: float = 0.002
    h_path: float = 0.0
    theta_deg: float = 90.0
    path_depth: float = 0.04
    path_width: float = 0.004
    points: tuple = ()

    @property
    def xc(self) -> float:
        return 0.5 * self.width if self.x_contact is None else self.x_contact

    @property
    def contact_point(self) -> np.ndarray:
        """Reference position of N_C, (2,)."""
        return np.array([self.xc, self.height])

    @classmethod
    def for_needle(cls, needle, width: float, height: float, **options) -> "BlockGeometry":
        """The block a needle enters: N_C at the needle's origin on the top edge, the path
        refined along the needle's angle (the angle is given once, to the needle).

        Args:
            needle: the :class:`~needle_dolfinx.geometry.needle.Needle` (2D), its origin
                (x, height) on the top edge.
            width, height: the block, m.
            options: the other fields (h, h_path, path_depth, path_width, points).

        Note:
            Raises ValueError if the needle's origin is not on the top edge.
        """
        x, y = (float(v) for v in np.asarray(needle.origin, float)[:2])
        if not (abs(y - height) <= 1e-12 * max(1.0, height) and 0.0 < x < width):
            raise ValueError(f"BlockGeometry.for_needle: the needle's origin {[x, y]} m is not on the top "
                             f"edge (0 < x < {width!r}, y = {height!r} m)")
        return cls(width=width, height=height, x_contact=x, theta_deg=needle.angle_deg, **options)


@dataclass
class TissueMesh:
    """A DOLFINx mesh with its tags and the geometry it came from."""

    mesh: object
    cell_tags: object
    facet_tags: object
    geometry: BlockGeometry


def build_tissue_mesh(geom: BlockGeometry = BlockGeometry(), comm=MPI.COMM_WORLD) -> TissueMesh:
    """Mesh the block with gmsh on rank 0 and distribute it with DOLFINx.

    Args:
        geom: block parameters.
        comm: MPI communicator of the mesh.

    Returns:
        The mesh with cell tags (1: tissue) and facet tags (see ``TAGS``).
    """
    return TissueMesh(*mesh_geo_file(GEO_FILE, block_parameters(geom), comm, geom.points, geom.h), geom)


def block_parameters(geom: BlockGeometry) -> list[tuple[str, float]]:
    """The .geo parameters of a block, every one of them: gmsh keeps ``-setnumber`` values
    from one initialize() to the next in a process, so none may be left to a default."""
    return [("W", geom.width), ("H", geom.height), ("XC", geom.xc), ("h", geom.h),
            ("h_path", geom.h_path), ("theta_deg", geom.theta_deg),
            ("path_depth", _path_depth(geom)), ("path_width", geom.path_width)]


def mesh_geo_file(path: Path, parameters: list[tuple[str, float]], comm=MPI.COMM_WORLD,
                  points: Sequence[Sequence[float]] = (), h: float = 0.0,
                  dim: int = 2) -> tuple[Any, Any, Any]:
    """Mesh a parametric .geo file on rank 0 and distribute it: (mesh, cell_tags, facet_tags).

    Args:
        path: the .geo file.
        parameters: its ``DefineConstant`` values, (name, value).
        comm: MPI communicator of the mesh.
        points: extra vertices (x, y), m, embedded in the curve they lie on or else in
            the surface that contains them (2D only).
        h: element size at the extra vertices, m.
        dim: dimension of the mesh (2: triangles in the plane, 3: tetrahedra).

    Note:
        Raises ValueError for a point outside the block.
    """
    args = ["gmsh"]
    for name, value in parameters:
        args += ["-setnumber", name, repr(float(value))]
    gmsh.initialize(args)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        if comm.rank == 0:
            gmsh.open(str(path))
            if len(points):
                _embed_points(points, h)
            gmsh.model.mesh.generate(dim)
        return compat.model_to_mesh(gmsh.model, comm, 0, gdim=dim)
    finally:
        gmsh.finalize()


def _embed_points(points: Sequence[Sequence[float]], h: float) -> None:
    """Make each point a mesh vertex: a point on a boundary or interface line splits the
    line (every surface it bounds and every physical group it is in follow); a point
    inside a surface is embedded in it. All curves of the .geo files here are lines."""
    surfaces = [s for _, s in gmsh.model.getEntities(2)]
    loops = {s: [t for _, t in gmsh.model.getBoundary([(2, s)], oriented=True, combined=False)]
             for s in surfaces}
    ends = {}
    for loop in loops.values():
        for t in loop:
            a, b = [q for _, q in gmsh.model.getBoundary([(1, abs(t))], oriented=False, combined=False)]
            ends[abs(t)] = (a, b, np.array(gmsh.model.getValue(0, a, []))[:2],
                            np.array(gmsh.model.getValue(0, b, []))[:2])
    size = max(float(np.hypot(*(xb - xa))) for _, _, xa, xb in ends.values())
    tol = 1e-9 * size
    on_line: dict[int, list] = {}
    inside: dict[int, list] = {}
    for x, y in points:
        p = np.array([x, y], dtype=float)
        for c, (_, _, xa, xb) in ends.items():
            d = xb - xa
            s = float(np.clip((p - xa) @ d / (d @ d), 0.0, 1.0))
            if np.hypot(*(xa + s * d - p)) <= tol:
                if min(np.hypot(*(p - xa)), np.hypot(*(p - xb))) > tol:  # else a vertex already
                    on_line.setdefault(c, []).append(p)
                break
        else:
            holder = [s for s in surfaces if _in_loop(p, [ends[abs(t)][2 if t > 0 else 3] for t in loops[s]])]
            if not holder:
                raise ValueError(f"mesh point ({x!r}, {y!r}) m lies outside the block")
            inside.setdefault(holder[0], []).append(p)
    chains = {}
    for c, pts in on_line.items():
        a, b, xa, xb = ends[c]
        pts = sorted(pts, key=lambda q: float((q - xa) @ (xb - xa)))
        tags = [a] + [gmsh.model.geo.addPoint(q[0], q[1], 0.0, h) for q in pts] + [b]
        chains[c] = [gmsh.model.geo.addLine(p, q) for p, q in zip(tags, tags[1:])]
    groups = [(d, g, gmsh.model.getPhysicalName(d, g), list(gmsh.model.getEntitiesForPhysicalGroup(d, g)))
              for d, g in gmsh.model.getPhysicalGroups()]
    for s, loop in loops.items():
        if any(abs(t) in chains for t in loop):
            new = []
            for t in loop:
                chain = chains.get(abs(t), [abs(t)])
                new += chain if t > 0 else [-q for q in reversed(chain)]
            gmsh.model.geo.remove([(2, s)])
            gmsh.model.geo.addPlaneSurface([gmsh.model.geo.addCurveLoop(new)], s)
    gmsh.model.geo.remove([(1, c) for c in chains])
    embedded = {s: [gmsh.model.geo.addPoint(q[0], q[1], 0.0, h) for q in pts] for s, pts in inside.items()}
    gmsh.model.geo.synchronize()
    if chains:
        gmsh.model.removePhysicalGroups()
        for d, g, name, entities in groups:
            if d == 1:
                entities = [q for e in entities for q in chains.get(e, [e])]
            gmsh.model.addPhysicalGroup(d, entities, g)
            if name:
                gmsh.model.setPhysicalName(d, g, name)
    for s, tags in embedded.items():
        gmsh.model.mesh.embed(0, tags, 2, s)


def _in_loop(p: np.ndarray, corners: list) -> bool:
    """Whether p lies inside the polygon of ``corners`` (even-odd rule)."""
    inside = False
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1]):
        if (y0 > p[1]) != (y1 > p[1]) and p[0] < x0 + (p[1] - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def _path_depth(geom: BlockGeometry) -> float:
    """Clip the refined path so that its end stays inside the block."""
    th = math.radians(geom.theta_deg)
    limits = [geom.path_depth, geom.height / max(math.sin(th), 1e-12) * 0.999]
    if abs(math.cos(th)) > 1e-12:
        room = (geom.width - geom.xc) if math.cos(th) > 0 else geom.xc
        limits.append(room / abs(math.cos(th)) * 0.999)
    return min(limits)

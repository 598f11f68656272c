"""The tissue block meshed by gmsh with the needle contact point N_C as a vertex (Fig. 4).

The geometry itself is the parametric gmsh file ``geo/tissue_block.geo`` (also reachable
as ``geometry/`` at the top of the repository), so that it can be opened in the gmsh
GUI; this module only sets its parameters, meshes it on rank 0 and hands it to DOLFINx.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import gmsh
import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "tissue_block.geo"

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
    """

    width: float = 0.08
    height: float = 0.08
    x_contact: float | None = None
    h: float = 0.002
    h_path: float = 0.0
    theta_deg: float = 90.0
    path_depth: float = 0.04
    path_width: float = 0.004

    @property
    def xc(self) -> float:
        return 0.5 * self.width if self.x_contact is None else self.x_contact

    @property
    def contact_point(self) -> np.ndarray:
        """Reference position of N_C, (2,)."""
        return np.array([self.xc, self.height])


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
    return TissueMesh(*mesh_geo_file(GEO_FILE, block_parameters(geom), comm), geom)


def block_parameters(geom: BlockGeometry) -> list[tuple[str, float]]:
    """The .geo parameters of a block, every one of them: gmsh keeps ``-setnumber`` values
    from one initialize() to the next in a process, so none may be left to a default."""
    return [("W", geom.width), ("H", geom.height), ("XC", geom.xc), ("h", geom.h),
            ("h_path", geom.h_path), ("theta_deg", geom.theta_deg),
            ("path_depth", _path_depth(geom)), ("path_width", geom.path_width)]


def mesh_geo_file(path: Path, parameters: list[tuple[str, float]], comm=MPI.COMM_WORLD,
                  dim: int = 2):
    """Mesh a parametric .geo file on rank 0 and distribute it: (mesh, cell_tags, facet_tags).

    ``dim`` is the dimension of the mesh (2: triangles in the plane, 3: tetrahedra).
    """
    args = ["gmsh"]
    for name, value in parameters:
        args += ["-setnumber", name, repr(float(value))]
    gmsh.initialize(args)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        if comm.rank == 0:
            gmsh.open(str(path))
            gmsh.model.mesh.generate(dim)
        return compat.model_to_mesh(gmsh.model, comm, 0, gdim=dim)
    finally:
        gmsh.finalize()


def _path_depth(geom: BlockGeometry) -> float:
    """Clip the refined path so that its end stays inside the block."""
    th = math.radians(geom.theta_deg)
    limits = [geom.path_depth, geom.height / max(math.sin(th), 1e-12) * 0.999]
    if abs(math.cos(th)) > 1e-12:
        room = (geom.width - geom.xc) if math.cos(th) > 0 else geom.xc
        limits.append(room / abs(math.cos(th)) * 0.999)
    return min(limits)

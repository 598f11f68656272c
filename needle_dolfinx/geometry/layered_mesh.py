"""The tissue block in horizontal layers (skin, fat, muscle, ...), meshed by gmsh.

The geometry is ``geo/layered_block.geo``: the block of ``tissue_block.geo`` cut by
horizontal interfaces at given depths below the top surface, each layer a physical
surface (tag ``LAYER_TAG0 + i``, i = 0 at the top), so the mesh conforms to every
interface and each cell knows its layer through the cell tags. The facet tags are those
of the plain block (:data:`needle_dolfinx.geometry.tissue_mesh.TAGS`), and N_C is a
mesh vertex as before, so everything downstream (fixed bottom, LCM) is unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from mpi4py import MPI

from needle_dolfinx.geometry.tissue_mesh import BlockGeometry, TissueMesh, block_parameters, mesh_geo_file

GEO_FILE = Path(__file__).resolve().parent.parent / "geo" / "layered_block.geo"

#: Cell tag of the top layer; layer i has tag LAYER_TAG0 + i.
LAYER_TAG0 = 11
#: Interfaces the .geo file takes.
MAX_INTERFACES = 6


@dataclass
class LayeredTissueMesh(TissueMesh):
    """A :class:`TissueMesh` whose cell tags are the layers.

    Attributes:
        depths: interface depths below the top surface, m, increasing.
        layer_tags: cell tag of each layer, top first.
    """

    depths: tuple = ()
    layer_tags: tuple = field(default_factory=tuple)


def check_depths(depths: Sequence[float], height: float) -> tuple:
    """The interface depths as a validated increasing tuple in (0, height).

    Raises:
        ValueError: more than :data:`MAX_INTERFACES`, not increasing, or outside the block.
    """
    d = tuple(float(x) for x in depths)
    if len(d) > MAX_INTERFACES:
        raise ValueError(f"at most {MAX_INTERFACES} interfaces, got {len(d)}")
    if any(not 0.0 < x < height for x in d):
        raise ValueError(f"interface depths {list(d)} must lie in (0, height = {height}) m")
    if any(b <= a for a, b in zip(d, d[1:])):
        raise ValueError(f"interface depths {list(d)} must increase")
    return d


def build_layered_mesh(geom: BlockGeometry, depths: Sequence[float],
                       comm=MPI.COMM_WORLD) -> LayeredTissueMesh:
    """Mesh the layered block with gmsh on rank 0 and distribute it with DOLFINx.

    Args:
        geom: block parameters (size, N_C, element sizes, refined needle path).
        depths: interface depths below the top surface, m, increasing in (0, H).
        comm: MPI communicator of the mesh.

    Returns:
        The mesh, cell tags ``LAYER_TAG0 + i`` per layer and the block's facet tags.
    """
    d = check_depths(depths, geom.height)
    values = block_parameters(geom) + [("NI", len(d))]
    values += [(f"D{k + 1}", d[k] if k < len(d) else 0.0) for k in range(MAX_INTERFACES)]
    msh, ct, ft = mesh_geo_file(GEO_FILE, values, comm, geom.points, geom.h)
    tags = tuple(LAYER_TAG0 + i for i in range(len(d) + 1))
    return LayeredTissueMesh(msh, ct, ft, geom, depths=d, layer_tags=tags)


def layer_of_depth(depths: Sequence[float], depth: np.ndarray) -> np.ndarray:
    """Layer index (0 at the top) of points at the given depths below the top surface."""
    return np.searchsorted(np.asarray(depths, dtype=float), np.asarray(depth, dtype=float), side="right")

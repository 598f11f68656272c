"""Point evaluation of Functions at arbitrary points (u, v at a probe), on any process count.

:class:`PointProbe` locates its points once (bounding-box tree, the colliding cells) and
then evaluates any Function of the space there; under MPI each point is evaluated by the
lowest rank whose cells hold it and the values are summed over the communicator, so every
process gets all of them.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from mpi4py import MPI

from needle_dolfinx import compat

__all__ = ["PointProbe"]


class PointProbe:
    """Values of Functions at fixed points.

    Args:
        msh: the mesh.
        points: (k, 2) or (k, 3) coordinates, m.

    Note:
        Raises ValueError if a point lies outside the mesh.
    """

    def __init__(self, msh, points: Sequence[Sequence[float]]) -> None:
        p = np.atleast_2d(np.asarray(points, dtype=float))
        self.points = np.zeros((p.shape[0], 3))
        self.points[:, :p.shape[1]] = p
        self.comm = msh.comm
        tree = compat.bb_tree(msh, msh.topology.dim)
        cells = compat.colliding_cells(msh, tree, self.points)
        rank = self.comm.rank
        found = np.array([len(cells.links(i)) > 0 for i in range(len(self.points))])
        owner = np.where(found, rank, self.comm.size)
        if self.comm.size > 1:
            owner = self.comm.allreduce(owner, op=MPI.MIN)
        if np.any(owner == self.comm.size):
            bad = self.points[owner == self.comm.size][0, :2].tolist()
            raise ValueError(f"probe point {bad} m lies outside the mesh")
        self._mine = np.flatnonzero(owner == rank)
        self._cells = np.array([cells.links(i)[0] for i in self._mine], dtype=np.int32)

    def __call__(self, fn) -> np.ndarray:
        """Values of ``fn`` at the points, (k, value size), the same on every process."""
        size = int(np.prod(fn.ufl_shape)) if fn.ufl_shape else 1
        out = np.zeros((len(self.points), size))
        if self._mine.size:
            out[self._mine] = np.asarray(fn.eval(self.points[self._mine], self._cells)).reshape(-1, size)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

"""Run a small scene (serial or under mpirun) and write its time series and partition facts.

Usage: python run_scene.py OUT.json ANGLE_DEG [X_CONTACT]
Used by tests/test_mpi.py; rank 0 writes OUT.json. Without X_CONTACT, a parallel run picks
the first entry point whose needle band spans more than one process (DOLFINx's partition
may differ from run to run), so that the path crosses a partition boundary.
"""
from __future__ import annotations

import json
import sys

import numpy as np
from mpi4py import MPI

from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def scene(angle: float, x_contact: float):
    return from_dict({
        "mesh": {"width": 0.04, "height": 0.04, "x_contact": x_contact, "h": 3e-3},
        "motion": {"speed": 0.05, "t_insert": 0.68, "t_hold": 0.1, "t_retract": 0.68, "t_rest": 0.3},
        "needle": {"angle_deg": angle},
        "time": {"dt": 5e-3, "t_end": 1.76},
        "output": {"interval": 0.0, "figures": False},
    })


def path_owners(sim, comm) -> set:
    """Processes owning nodes of the cells the needle line crosses, in the reference mesh."""
    chain = RegionChain(sim.topo, sim.needle.origin, sim.needle.n, sim.nc_block)
    chain.update(sim.X, sim.needle.max_depth)
    nodes = np.unique(chain.nodes)
    mine = bool(sim.band.owned[nodes].any())
    return set(comm.allgather(comm.rank if mine else -1)) - {-1}


def run_with_owners(sim, comm) -> tuple[list, set]:
    """Run to the end: (the rows, the processes that owned nodes of the regions at a step:
    the path crosses partition boundaries when more than one did)."""
    rows, owners = [], set()
    for _ in range(sim.n_steps):
        solved = sim.step()
        rows.append(sim.observables(solved))
        nodes = np.unique(sim.chain.nodes) if len(sim.chain) else np.zeros(0, dtype=int)
        mine = nodes[sim.band.owned[nodes]]
        for r in set(comm.allgather(comm.rank if mine.size else -1)) - {-1}:
            owners.add(r)
    return rows, owners


def main(out: str, angle: float, x_contact: float | None = None) -> None:
    comm = MPI.COMM_WORLD
    for xc in ([x_contact] if x_contact is not None else (0.02, 0.015, 0.01, 0.018, 0.012, 0.008)):
        sim = Simulation.from_scene(scene(angle, xc), comm)
        if comm.size == 1 or len(path_owners(sim, comm)) > 1:
            break
    rows, owners = run_with_owners(sim, comm)
    if comm.rank == 0:
        json.dump({"rows": rows, "ranks": comm.size, "owners_of_region_nodes": sorted(owners),
                   "x_contact": xc}, open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), *(float(a) for a in sys.argv[3:4]))

"""Run a small scene (serial or under mpirun) and write its time series and partition facts.

Usage: python run_scene.py OUT.json ANGLE_DEG
Used by tests/test_mpi.py; rank 0 writes OUT.json.
"""
import json
import sys

import numpy as np
from mpi4py import MPI

from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def scene(angle: float):
    return from_dict({
        "mesh": {"width": 0.04, "height": 0.04, "x_contact": 0.02, "h": 3e-3},
        "motion": {"speed": 0.05, "t_insert": 0.5, "t_hold": 0.1, "t_retract": 0.5, "t_rest": 0.3},
        "needle": {"angle_deg": angle},
        "time": {"dt": 5e-3, "t_end": 1.4},
        "output": {"interval": 0.0, "figures": False},
    })


def main(out: str, angle: float) -> None:
    comm = MPI.COMM_WORLD
    sim = Simulation(scene(angle), comm)
    rows, owners = [], set()
    for _ in range(sim.n_steps):
        solved = sim.step()
        rows.append(sim.observables(solved))
        # which processes own the nodes of the current regions (the path crosses
        # partition boundaries when more than one does)
        nodes = np.unique(sim.chain.nodes) if len(sim.chain) else np.zeros(0, dtype=int)
        mine = nodes[sim.band.owned[nodes]]
        for r in set(comm.allgather(comm.rank if mine.size else -1)) - {-1}:
            owners.add(r)
    if comm.rank == 0:
        json.dump({"rows": rows, "ranks": comm.size, "owners_of_region_nodes": sorted(owners)},
                  open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))

"""Run a small flexible-needle scene (serial or under mpirun) and write its time series and
partition facts.

Usage: python run_flexible.py OUT.json [X_CONTACT]
Used by tests/test_mpi_flexible.py; rank 0 writes OUT.json. Without X_CONTACT, a parallel
run picks the first entry point whose path crosses from one process's nodes to another's.
"""
from __future__ import annotations

import json
import sys

from mpi4py import MPI

from run_scene import path_owners, run_with_owners

from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def scene(x_contact: float):
    """A 20° bevel on the nitinol wire, 16 mm into a 24 x 26 mm block (h = 3 mm, 1.5 mm
    along the path), friction and a cutting force: 330 steps."""
    return from_dict({
        "mesh": {"width": 0.024, "height": 0.026, "x_contact": x_contact, "h": 3e-3, "h_path": 1.5e-3},
        "tissue": {"E": 2e4, "c": 2e3},
        "needle": {"model": "beam", "length": 0.04, "elements": 16, "bevel_deg": 20.0, "depth0": -1e-3},
        "motion": {"speed": 0.01, "t_insert": 1.7, "t_hold": 0.0, "t_retract": 0.0, "t_rest": 0.0},
        "cutting": {"force": 0.05},
        "friction": {"K": 5.0},
        "lcm": {"band_width": 4e-3},
        "time": {"dt": 5e-3, "t_end": 1.65},
        "output": {"interval": 0.0, "figures": False},
    })


def main(out: str, x_contact: float | None = None) -> None:
    comm = MPI.COMM_WORLD
    for xc in ([x_contact] if x_contact is not None else (0.012, 0.01, 0.014, 0.008, 0.016)):
        sim = Simulation.from_scene(scene(xc), comm)
        if comm.size == 1 or len(path_owners(sim, comm)) > 1:
            break
    rows, owners = run_with_owners(sim, comm)
    if comm.rank == 0:
        json.dump({"rows": rows, "ranks": comm.size, "owners_of_region_nodes": sorted(owners),
                   "x_contact": xc, "deflection": rows[-1]["tip_deflection"]}, open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1], *(float(a) for a in sys.argv[2:3]))

"""Run a reduced paper3d.toml (serial or under mpirun) and write its time series and
partition facts.

Usage: python run_scene3d.py OUT.json TILT_DEG TIP [X_CONTACT Y_CONTACT]
Used by tests/test_mpi.py; rank 0 writes OUT.json. The scene is paper3d.toml on a 40 mm
cube with a coarse mesh, to a shortened end time; TIP is ``flat`` (the paper's needle) or
``bevel`` (a 4 mm needle with a 60° bevel, its apex at -120°: a footprint of several nodes
pushed along the face's normal, with a lateral force; a softer, slower-puncturing tissue so
that the contact lasts ~30 steps) or ``beam`` (the flexible needle, ``BEAM``). Without
X_CONTACT, a parallel run picks the first entry point of :data:`ENTRIES` whose needle path
has its cells' nodes on more than one process and whose run's regions have (DOLFINx's
partition may differ from run to run), so that the path crosses a partition boundary.
"""
from __future__ import annotations

import json
import sys

import numpy as np
from mpi4py import MPI

from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation


#: TIP = "beam": the flexible needle (a 0.5 mm nitinol wire, 20° bevel, its apex at -120°,
#: a cutting force) in a soft tissue, 13 mm in, held 20 ms, 4 mm out.
BEAM = ["needle.model='beam'", "needle.youngs_modulus=6e10", "needle.outer_diameter=5e-4",
        "needle.inner_diameter=0.0", "needle.radius=2.5e-4", "needle.length=0.05", "needle.elements=16",
        "needle.density=6450.0", "needle.guide_length=0.005", "needle.bevel_deg=20.0",
        "needle.bevel_azimuth_deg=-120.0", "cutting.force=0.05", "friction.K=5.0", "tissue.E=2e4",
        "tissue.c=2e3", "tissue.nu=0.45", "tissue.nu_vis=0.45", "motion.t_insert=0.3", "motion.t_hold=0.02",
        "motion.t_retract=0.08", "time.t_end=0.4"]


#: Entry points (x, y) on the 40 mm top face, m, tried in turn: the centre line first, then
#: off it in x and in y (a partition's boundary may run along either).
ENTRIES = [(0.02, 0.02), (0.015, 0.02), (0.025, 0.02), (0.012, 0.02), (0.018, 0.02),
           (0.02, 0.015), (0.02, 0.025), (0.015, 0.015), (0.025, 0.025), (0.015, 0.025), (0.025, 0.015)]


def scene(tilt: float, tip: str, x_contact: float, y_contact: float):
    extra = {"bevel": ["needle.tip=\"bevel\"", "needle.tip_angle_deg=60.0", "needle.bevel_azimuth_deg=-120.0",
                       "needle.radius=0.004", "puncture.force=0.6", "tissue.c=500.0"],
             "beam": BEAM}.get(tip, [])
    base = [f"mesh.x_contact={x_contact}", f"mesh.y_contact={y_contact}", "mesh.width=0.04", "mesh.depth=0.04",
            "mesh.height=0.04", "mesh.h=0.01", "mesh.h_path=0.003", f"needle.tilt_deg={tilt}",
            "needle.azimuth_deg=30.0", "motion.speed=0.05", "motion.t_insert=0.5", "motion.t_hold=0.05",
            "motion.t_retract=0.5", "time.dt=0.005", "time.t_end=1.1", "output.interval=0",
            "output.figures=false"]
    return load("paper3d.toml", base + extra)


def path_owners(sim, comm) -> set:
    """Processes owning nodes of the cells the needle line crosses, in the reference mesh."""
    chain = RegionChain(sim.topo, sim.needle.origin, sim.needle.n, sim.nc_block)
    chain.update(sim.X, sim.needle.max_depth)
    nodes = np.unique(chain.nodes)
    mine = bool(sim.band.owned[nodes].any())
    return set(comm.allgather(comm.rank if mine else -1)) - {-1}


def run(sim, comm) -> tuple[list, set]:
    """The time series, and the processes owning nodes of the chain's regions at any step."""
    rows, owners = [], set()
    for _ in range(sim.n_steps):
        solved = sim.step()
        rows.append(sim.observables(solved))
        nodes = np.unique(sim.chain.nodes) if len(sim.chain) else np.zeros(0, dtype=int)
        mine = nodes[sim.band.owned[nodes]]
        for r in set(comm.allgather(comm.rank if mine.size else -1)) - {-1}:
            owners.add(r)
    return rows, owners


def main(out: str, tilt: float, tip: str, x_contact: float | None = None,
         y_contact: float = 0.02) -> None:
    comm = MPI.COMM_WORLD
    shift = 0.006 if tilt > 0 else 0.0  # the oblique path goes towards +x
    # in parallel, the first entry point whose run's regions have nodes on more than one
    # process (the straight line's cells first, as a cheap filter: a bending needle's path
    # may stay on one process where its line would not)
    entries = ([(x_contact, y_contact)] if x_contact is not None
               else [(x - shift, y) for x, y in ENTRIES])
    for k, (xc, yc) in enumerate(entries):
        sim = Simulation.from_scene(scene(tilt, tip, xc, yc), comm)
        if comm.size > 1 and len(path_owners(sim, comm)) < 2 and k + 1 < len(entries):
            continue
        rows, owners = run(sim, comm)
        if comm.size == 1 or len(owners) > 1:
            break
    if comm.rank == 0:
        json.dump({"rows": rows, "ranks": comm.size, "owners_of_region_nodes": sorted(owners),
                   "x_contact": xc, "y_contact": yc, "max_regions": max(r["n_regions"] for r in rows)}, open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3], *(float(a) for a in sys.argv[4:6]))

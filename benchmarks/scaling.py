"""Strong scaling and direct against iterative solves, under mpirun.

    mpirun -n N python -m benchmarks.scaling OUT.json H SOLVER [T_END]

runs the paper scene (field output off) at element size H with solver kind SOLVER for
T_END simulated seconds (default 1 s: the tip enters and crosses elements), and writes on
rank 0: processes, dofs, the median wall time of a solved step, the time series of the
bottom force and friction (to compare the solvers' accuracy) and the setup time.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
from mpi4py import MPI

from benchmarks.common import paper_scene
from needle_dolfinx.simulation import Simulation


def main(out: str, h: float, solver: str, t_end: float = 1.0) -> None:
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    sim = Simulation.from_scene(paper_scene(mesh={"h": h}, time={"t_end": t_end}, solver={"kind": solver}), comm)
    setup = time.perf_counter() - t0
    steps, rows = [], []
    for _ in range(sim.n_steps):
        comm.Barrier()
        t1 = time.perf_counter()
        solved = sim.step()
        dt = comm.allreduce(time.perf_counter() - t1, op=MPI.MAX)
        if solved:
            steps.append(dt)
        r = sim.observables(solved)
        rows.append((r["t"], r["bottom_force_y"], r["friction_total"]))
    if comm.rank == 0:
        json.dump({"ranks": comm.size, "h": h, "solver": solver, "dofs": sim.dofs,
                   "median_step_s": float(np.median(steps)), "solved_steps": len(steps),
                   "setup_s": setup, "greens_columns": sim.lcm.columns.solves,
                   "series": rows}, open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3], *(float(a) for a in sys.argv[4:5]))

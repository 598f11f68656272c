"""Friction point loads with N_C, the tip element and the probe on different processes.

Usage: python point_loads.py OUT.json [X_CONTACT ANGLE]. Rank 0 writes, per mesh vertex (by coordinates),
the assembled friction load vector of the last step, and where the pieces lived.
"""
import json
import sys

import numpy as np
from mpi4py import MPI

from needle_dolfinx.lcm.friction_loads import ExplicitFriction
from needle_dolfinx.scene import SceneError, from_dict
from needle_dolfinx.simulation import Simulation

comm = MPI.COMM_WORLD


def owner_of_block(sim, b: int) -> int:
    return comm.allreduce(comm.rank if sim.band.owned[b] else -1, op=MPI.MAX)


def placed(x_contact: float, angle: float):
    """Run the insertion; return (sim, where, probe) with the pieces' owners."""
    base = {"mesh": {"width": 0.04, "height": 0.04, "x_contact": x_contact, "h": 2.5e-3},
            "motion": {"speed": 0.05, "t_insert": 0.6, "t_hold": 0.0, "t_retract": 0.0, "t_rest": 0.0},
            "needle": {"angle_deg": angle}, "friction": {"implicit": False},
            "time": {"dt": 5e-3, "t_end": 0.55}, "output": {"interval": 0.0, "figures": False}}
    sim = Simulation.from_scene(from_dict(base), comm)
    for _ in range(sim.n_steps):
        sim.step()
    tip_cell = sim.chain.tip_region.cell
    where = {"N_C": owner_of_block(sim, sim.nc_block), "tip_element": int(sim.band.cell_owner[tip_cell])}
    # the probe: a node of the shaft regions owned by a third process, if there is one
    probe = None
    for b in np.unique(sim.chain.nodes):
        r = owner_of_block(sim, int(b))
        if r not in where.values():
            probe = int(b)
            where["probe"] = r
            break
    return sim, where, probe


def main(out: str) -> None:
    # The partition is DOLFINx's; try entry points until N_C, the tip element and the
    # probe sit on three processes (in serial the first is taken).
    fixed = [(float(sys.argv[2]), float(sys.argv[3]))] if len(sys.argv) > 3 else None
    for x_contact in ([fixed[0][0]] if fixed else (0.02, 0.012, 0.028, 0.016, 0.024)):
        for angle in ([fixed[0][1]] if fixed else (90.0, 75.0, 60.0, 105.0, 120.0)):
            try:
                sim, where, probe = placed(x_contact, angle)
            except SceneError:  # this entry point's path leaves the block: the next one
                continue
            chosen = (x_contact, angle)
            if comm.size == 1 or len(set(where.values())) == 3:
                break
        if comm.size == 1 or len(set(where.values())) == 3:
            break
    where["x_contact"], where["angle"] = chosen
    # the explicit friction loads of the current state, assembled into a local vector
    sim.refresh_state()
    f = np.zeros(sim.dyn.u.x.array.size)
    ExplicitFriction(sim.friction)(sim.scheme.t_alpha(sim.dyn.t), f)
    n_own = sim.V.dofmap.index_map.size_local
    X = sim.V.tabulate_dof_coordinates()[:n_own, :2]
    F = f[:2 * n_own].reshape(-1, 2)
    keep = np.abs(F).sum(axis=1) > 0
    parts = comm.gather((X[keep], F[keep]), root=0)
    probe_x = sim.X[probe].tolist() if probe is not None else None
    if comm.rank == 0:
        Xs = np.concatenate([p[0] for p in parts])
        Fs = np.concatenate([p[1] for p in parts])
        json.dump({"where": where, "probe_x": probe_x, "X": Xs.tolist(), "F": Fs.tolist(),
                   "total": Fs.sum(axis=0).tolist(), "friction_total": float(sim.friction.forces.sum())},
                  open(out, "w"))


if __name__ == "__main__":
    main(sys.argv[1])

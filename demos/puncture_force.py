# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # The force a needle's load cell measures (Fig. 11b)
#
# A blunt needle starts 10 mm above the tissue, moves in at 2 mm/s for 12 s, is held 5 s,
# and is pulled out (`scenes/puncture.toml`). The force of the tissue on the needle along
# its axis, positive when it resists insertion, has the parts a measured curve shows:
#
# - **no force in air**: nothing is solved while the tip is above the tissue at rest;
# - **stiffness before puncture**: the surface nodes under the needle's footprint are held
#   at the tip (a unilateral contact solved in the LCM's local system); their reaction
#   rises as the surface is indented;
# - **puncture** at the first step whose contact force reaches `puncture.force`: the
#   contact is released and the force drops;
# - **cutting + friction** while inserting: `cutting.force` at the tip while it advances
#   into uncut tissue, friction (eq. 18) along the shaft;
# - **relaxation** during the hold, a **pulling** force while retracting, **zero** once the
#   tissue lets go.
#
# This demo runs the scene and draws the needle force against time and against the
# needle's displacement, as the paper's Fig. 11b.

# +
import argparse
import os
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from needle_dolfinx import Simulation, logs, plotting
from needle_dolfinx import run as nd_run
from needle_dolfinx import scene as sc

comm = MPI.COMM_WORLD
log = logs.setup(rank=comm.rank)
# -

# `--fast` (or `NEEDLE_DEMO_FAST=1`) stops after the puncture and the first millimetres of
# cutting (8 s of the 31 s), for CI.

parser = argparse.ArgumentParser(description="The needle force of a blunt needle (Fig. 11b).")
parser.add_argument("--fast", action="store_true", help="stop at 8 s")
parser.add_argument("--out", default="results/puncture_force", help="results folder")
args, _ = parser.parse_known_args()
fast = args.fast or os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path(args.out)

scene = sc.load("puncture.toml", ["scene.name=puncture_force", "output.interval=0"]
                + (["time.t_end=8.0"] if fast else []))
log.info(f"puncture at {scene['puncture']['force']:g} N, cutting {scene['cutting']['force']:g} N, "
         f"friction K = {scene['friction']['K']:g} N/m, needle radius {scene['needle']['radius'] * 1e3:g} mm")

sim = Simulation.from_scene(scene, comm)
log.info(f"{sim.dofs} dofs, {sim.n_steps} steps; footprint of {len(sim.lcm.contact.blocks)} surface nodes")

info = nd_run(scene, OUT, sim=sim, comm=comm, progress=sys.stderr.isatty(), figures=False)
if info.status != "completed":
    sys.exit(1)
log.info(f"{sim.skipped} steps skipped with the tip in air and the tissue at rest")

# ## Fig. 11b
#
# Left: the needle force and its parts against time, the motion's phases shaded; right:
# the needle force against the needle's displacement (the loop of insertion, hold and
# retraction).

if comm.rank == 0:
    ts = plotting.read_timeseries(OUT / "timeseries.csv")
    fig = plotting.fig11(ts, OUT / "fig11.png", title="Needle force (puncture.toml)")
    log.info(f"wrote {fig}")

# ## What the curve says

if comm.rank == 0:
    t, F = ts["t"], ts["needle_force"]
    k = int(np.flatnonzero(ts["punctured"])[0])
    log.info(f"contact at t = {t[np.flatnonzero(ts['contact_force'] > 0)[0]]:.2f} s; puncture at "
             f"t = {t[k]:.2f} s, {ts['tip_depth'][k] * 1e3:.2f} mm of indentation, {F[k]:.3f} N; "
             f"the force drops to {F[k + 1]:.3f} N")
    log.info(f"peak needle force {F.max():.3f} N; most negative (pulling) {F.min():.3f} N")
    log.info(f"the needle's work {ts['needle_work'][-1]:.3e} J, of it cutting {ts['cutting_work'][-1]:.3e} J")

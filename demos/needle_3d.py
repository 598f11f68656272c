# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # The needle in 3D: an oblique insertion into a box of tetrahedra
#
# The paper's insert–hold–retract case (§V.A) in three dimensions: an 80 mm cube of
# Kelvin–Voigt tissue fixed at its bottom face, the needle entering at the centre of the top
# face with its axis 30° from the vertical and an azimuth of 30° from +x towards +y
# (`oblique3d.toml`). The Local Constraint Method is the 2D one on tetrahedra: the tip is
# located by signed volumes (the 3D form of eq. 7), the shaft's crossings of the cell
# faces are frozen with three barycentric weights (the 3D ratio vector, eq. 10), friction
# along the axis is split to the face nodes (eqs. 15–17), and each frozen crossing point is
# held on the needle line in both normal directions (eq. 6, two rows a point).
#
# This demo shows how to
#
# - choose the dimension and the two needle angles in a scene (`mesh.dim = 3`,
#   `needle.tilt_deg`, `needle.azimuth_deg`),
# - run it into a results folder with {py:func}`needle_dolfinx.run` (what
#   `needle-dolfinx run oblique3d.toml` does),
# - read the three components of the bottom force and check the momentum the support takes,
# - draw Fig. 10 and the Fig. 9 analogue: slices of the deformed box through the plane
#   that holds the needle's axis and the vertical.

import argparse
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

from needle_dolfinx import logs, plotting
from needle_dolfinx import run as nd_run
from needle_dolfinx import scene as sc

comm = MPI.COMM_WORLD
log = logs.setup(rank=comm.rank)

parser = argparse.ArgumentParser(description="An oblique needle in a 3D box.")
parser.add_argument("--fast", action="store_true", help="coarse mesh and steps")
parser.add_argument("--out", default="results/needle_3d", help="results folder")
args, _ = parser.parse_known_args()
fast = args.fast or os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path(args.out)

# ## The scene
#
# `oblique3d.toml` sets `mesh.dim = 3` and the two angles; everything else is the paper's
# (paper.toml's defaults). The reduced form takes 12 mm cells (3 mm along the path) and
# 4 ms steps.

overrides = ["scene.name=needle_3d", "output.interval=0.2"]
if fast:
    overrides += ["mesh.h=0.012", "mesh.h_path=0.003", "time.dt=0.004"]
scene = sc.load("oblique3d.toml", overrides)
nd = scene["needle"]
log.info(f"axis {nd['tilt_deg']:g}° from the vertical, azimuth {nd['azimuth_deg']:g}°; "
         f"h = {scene['mesh']['h'] * 1e3:g} mm, h_path = {scene['mesh']['h_path'] * 1e3:g} mm")

# ## The run
#
# The same call as the CLI: time series, XDMF fields for ParaView, snapshots, run.json and
# the figures in the results folder.

info = nd_run(scene, OUT, comm=comm, scene_file="oblique3d.toml", command=["demos/needle_3d.py"],
                  figures=True)
log.info(f"{info.status}: {info.steps} steps, {info.dofs} dofs, {info.factorizations} factorization")

# ## The bottom force
#
# The needle's axis points into +x and +y as well as down, so friction along it drags the
# tissue along the axis and the support holds it back: the horizontal part of the bottom
# force lies close to the axis' horizontal direction (n_x : n_y = √3 : 1 here). At the end
# of the rest the tissue has crept back and the support carries (almost) nothing.

if comm.rank == 0:
    ts = plotting.read_timeseries(OUT / "timeseries.csv")
    t = ts["t"]
    k = int(np.argmax(np.abs(ts["bottom_force_z"])))
    log.info(f"largest bottom force at t = {t[k]:.2f} s: ({ts['bottom_force_x'][k]:.4f}, "
             f"{ts['bottom_force_y'][k]:.4f}, {ts['bottom_force_z'][k]:.4f}) N; friction "
             f"{ts['friction_total'][k]:.4f} N; at the end {np.abs(ts['bottom_force_z'][-1]):.1e} N")
    log.info(f"largest shaft-constraint residual {ts['constraint_residual'].max():.1e} m")
    log.info("figures: " + ", ".join(p.name for p in plotting.plot_folder(OUT)))

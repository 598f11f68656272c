# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # Needle insertion with friction: insert, hold, retract
#
# The case of the paper's §V.A (Figs. 9 and 10): a rigid needle is pushed vertically into
# an 80 × 80 mm block of Kelvin–Voigt tissue at 13 mm/s for 2 s, held still for 2 s,
# pulled back at 13 mm/s for 2 s and then left still. Friction along the shaft drags the
# tissue with the needle; the Local Constraint Method (LCM) applies that friction, and
# keeps the tissue on the needle line, without remeshing.
#
# This demo shows how to
#
# - load the paper's scene file, validated, and change a parameter in code,
# - build a {py:class}`~needle_dolfinx.simulation.Simulation`: the gmsh mesh with the
#   contact point $N_C$, the Kelvin–Voigt tissue, generalized-α, the chain of local
#   regions, the friction and the shaft constraints,
# - run it into a results folder (time series, ParaView fields, run record),
# - draw the paper's Fig. 10 from the results and read the physics off the curves.
#
# The same run from the command line is `needle-dolfinx run` (or `make demo`).
#
# ## The model
#
# **Tissue.** The elastic and viscous Lamé pairs (eq. 3)
#
# $$
# \lambda^{ela} = \frac{E\nu}{(1+\nu)(1-2\nu)},\quad \mu^{ela} = \frac{E}{2(1+\nu)},\qquad
# \lambda^{vis} = \frac{c\,\nu^{vis}}{(1+\nu^{vis})(1-2\nu^{vis})},\quad
# \mu^{vis} = \frac{c}{2(1+\nu^{vis})}
# $$
#
# give the nodal visco-elastic force (eq. 4)
# $F_{visela} = (\lambda^{ela}J_\lambda + \mu^{ela}J_\mu)\,u_N + (\lambda^{vis}J_\lambda +
# \mu^{vis}J_\mu)\,\dot u_N$, i.e. $K u + C \dot u$ with finite elements, and the equations
# of motion with the needle's constraints (eq. 6)
#
# $$
# M\ddot u_N = -F_{visela} + F_{ext} + \lambda A_{con}, \qquad A_{con}^T(u_N - \delta) = 0 .
# $$
#
# The bottom is held fixed (the exact limit of the paper's constraint stabilization, eq. 5).
#
# **Friction.** The friction on the shaft integrates a force per unit length that depends
# on the relative velocity $v^*$ of the tissue (eq. 2),
# $F_{friction} = \int_0^{l_c(t)} 2\pi r R_f(v^*)\,dl$. The LCM cuts the shaft into the
# local regions $LR_k$ that it crosses, each with a contact length $l_k$ (eq. 11) and an
# average relative velocity (eq. 13)
#
# $$
# \bar v_k^* = \bar v_k - n^T v_{needle},
# $$
#
# applies $f_{LR_k} = 2\pi r R_f(\bar v_k^*)\,l_k$ (eq. 15) half to each end of the region's
# contact segment (eq. 16) and splits an end on an edge between the edge's nodes by its ratio
# $\beta$ (eq. 17). The law is the paper's simplest (eq. 18),
#
# $$
# f_{friction} = \begin{cases} K l_c & v^* > 0 \\ -K l_c & v^* < 0 \end{cases},
# $$
#
# where the tissue sticks to the needle ($v^* = 0$) while the force needed to keep it there
# stays below $K l_c$.
#
# ## Set-up

# +
import argparse
import os
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from needle_dolfinx import logs, plotting
from needle_dolfinx import run as nd_run
from needle_dolfinx import scene as sc
from needle_dolfinx.simulation import Simulation

comm = MPI.COMM_WORLD
log = logs.setup(rank=comm.rank)  # messages as "needle-dolfinx: ...", the JIT silenced
# -

# `--fast` (or `NEEDLE_DEMO_FAST=1`) takes the coarse scene, with the same physics, so that
# CI runs this demo in seconds; the results go to `results/insert_hold_retract/`.

parser = argparse.ArgumentParser(description="The paper's insert-hold-retract case.")
parser.add_argument("--fast", action="store_true", help="the coarse scene fast.toml")
parser.add_argument("--out", default="results/insert_hold_retract", help="results folder")
args, _ = parser.parse_known_args()
fast = args.fast or os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path(args.out)

# ## The scene
#
# A scene holds every parameter in SI units; `paper.toml` is the paper's case, with the
# values the paper leaves out (needle radius, $K$, density, thickness, $h$, $\Delta t$,
# $\rho_\infty$, the probe node, the tip's start above the surface) commented with their
# reasoning. Overrides use the same `section.key=value` form as the command line, and the
# whole scene is validated before anything runs.

scene = sc.load("fast.toml" if fast else "paper.toml", ["scene.name=insert_hold_retract"])
m = scene["motion"]
log.info(f"tissue E = {scene['tissue']['E']:g} Pa, c = {scene['tissue']['c']:g} Pa s; "
         f"needle at {scene['needle']['angle_deg']:g} deg, {m['speed'] * 1e3:g} mm/s; "
         f"h = {scene['mesh']['h'] * 1e3:g} mm, dt = {scene['time']['dt'] * 1e3:g} ms")

# A bad value is refused with one line that names the key and the allowed range:

try:
    sc.load("paper.toml", ["tissue.nu=0.5"])
except sc.SceneError as e:
    log.info(f"refused as expected: {e}")

# ## The simulation
#
# Building it meshes the block (gmsh, with $N_C$ as a vertex), assembles $M$, $C$, $K$ once
# and factorizes the generalized-α matrix once; the needle's constraints and friction later
# act through a small system on the few nodes of the local regions, on top of those
# factors.

sim = Simulation.from_scene(scene, comm)
log.info(f"{sim.dofs} dofs, {sim.n_steps} steps; N_C at {sim.X[sim.nc_block]} m")

# ## Running
#
# {py:func}`needle_dolfinx.run` steps to the end time and writes the results folder
# as it goes: `timeseries.csv` (one row per step, flushed), `fields.xdmf` (u and v for
# ParaView), `snapshots.npz` (the deformed mesh at the moments of Fig. 9), `scene.toml`
# and `run.json`. Ctrl-C stops it with what was computed kept.

info = nd_run(scene, OUT, sim=sim, comm=comm, progress=sys.stderr.isatty(), figures=False)
if info.status != "completed":
    sys.exit(1)

# ## Fig. 10
#
# The four panels from the time series: (a) the contact length $l_c$, the distance from
# the tip to $N_C$; (b) the relative velocity $v^*$ of $N_C$; (c) the bottom (support)
# force; (d) the friction force on $N_C$.

if comm.rank == 0:
    ts = plotting.read_timeseries(OUT / "timeseries.csv")
    phases = plotting.phase_times(m, scene["needle"]["depth0"])
    fig = plotting.fig10(ts, OUT / "fig10.png", phases, title="Insert, hold, retract (paper §V.A)")
    log.info(f"wrote {fig}")
    with np.load(OUT / "snapshots.npz") as z:
        plotting.fig9({k: z[k] for k in z.files}, OUT / "fig9_snapshots.png", title="Fig. 9")

# ## What the curves say
#
# - While inserting, $l_c$ grows more slowly than the needle advances: friction drags the
#   tissue surface down with the needle, so $N_C$ follows the tip part of the way.
# - During the hold the tissue sticks to the needle where friction can hold it; $l_c$ stays.
# - On retraction the friction changes sign, the tissue is dragged up, and once the tip
#   is out $l_c = 0$ and the support force relaxes to zero with the tissue's creep time
#   $c/E$ = 1 s.

if comm.rank == 0:
    t, lc, f = ts["t"], ts["contact_length"], ts["friction_total"]
    ins = (t > phases["contact"] + 0.2) & (t < phases["insert"] - 0.05)
    slope = np.polyfit(t[ins], lc[ins], 1)[0]
    k_in = np.searchsorted(t, phases["insert"])
    out_of_tissue = t[np.nonzero(ts["n_regions"] > 0)[0][-1]]
    log.info(f"insertion: dl_c/dt = {slope * 1e3:.2f} mm/s against the needle's {m['speed'] * 1e3:g} mm/s")
    log.info(f"l_c at the end of insertion {lc[k_in] * 1e3:.2f} mm, of the hold "
             f"{lc[np.searchsorted(t, phases['hold'])] * 1e3:.2f} mm")
    log.info(f"friction {f[k_in - 1]:.3f} N before the hold, "
             f"{f[np.searchsorted(t, phases['hold']) + 2]:.3f} N as the retraction starts")
    log.info(f"the needle left the tissue at t = {out_of_tissue:.2f} s; bottom force at the end "
             f"{ts['bottom_force_y'][-1]:.2e} N (peak {np.abs(ts['bottom_force_y']).max():.3f} N)")
    log.info(f"results in {OUT}/ (ParaView: {OUT / 'fields.xdmf'})")

# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # An oblique needle with a smooth friction law
#
# The insert–hold–retract motion of the paper's §V.A with the needle at $\theta_{pos} = 60°$
# instead of vertical, and the discontinuous law of eq. 18 replaced by a smooth one. The
# oblique needle pushes the tissue sideways as well as down, so the support takes a
# horizontal force too; the smooth law lets the tissue creep back along the needle during
# the hold, where eq. 18 holds it still.
#
# This demo shows how to
#
# - start from a shipped scene (`oblique.toml`) and swap the friction law in code,
# - compare friction laws $q(v^*) = 2\pi r R_f(v^*)$ before running,
# - drive the time loop yourself with {py:meth}`~needle_dolfinx.simulation.Simulation.step`
#   and {py:meth}`~needle_dolfinx.simulation.Simulation.observables`,
# - check the shaft constraint (eq. 6) and the needle's direction while it runs,
# - draw Fig. 10 and the deformed mesh with the needle.
#
# ## The friction laws
#
# The paper's law (eq. 18) is the sign of the relative velocity $v^*$ times $K l_c$. The
# regularized law here replaces the sign by a hyperbolic tangent with a velocity scale
# $v_s$,
#
# $$
# q(v^*) = -K \tanh\!\left(\frac{v^*}{v_s}\right),
# $$
#
# the force per unit contact length on the tissue (the paper's eq. 15 with
# $2\pi r R_f = q$; the tissue is pulled along with the needle, so $q$ opposes $v^*$). Each
# local region $LR_k$ then takes $f_k = q(\bar v_k^*)\,l_k$ with $\bar v_k^* = \bar v_k -
# n^T v_{needle}$ (eqs. 13, 15), split to its nodes by eqs. 16–17. Where $|v^*| \ll v_s$
# the law is a viscous drag $K v^*/v_s$ rather than sticking, so the tissue slides slowly
# back while the needle is held.
#
# ## The needle's direction
#
# $\theta_{pos}$ is measured from the $+x$ axis, clockwise, so the axis pointing into the
# tissue is $n = (\cos\theta_{pos}, -\sin\theta_{pos})$; the tip is at $p(t) = o + d(t)\,n$
# with $o$ the reference position of $N_C$ and $d(t)$ the prescribed depth. The shaft
# constraint keeps every point where the shaft crossed an element edge on that line:
# $\nu^T(x - o) = 0$ with $\nu$ the normal of $n$ (eq. 6's $A_{con}^T(u_N - \delta) = 0$).

# +
import argparse
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

from needle_dolfinx import logs, output, plotting
from needle_dolfinx import scene as sc
from needle_dolfinx.simulation.builder import friction_law
from needle_dolfinx.simulation import COLUMNS, Simulation

comm = MPI.COMM_WORLD
log = logs.setup(rank=comm.rank)

parser = argparse.ArgumentParser(description="An oblique needle with the tanh friction law.")
parser.add_argument("--fast", action="store_true", help="coarse mesh and steps (as fast.toml)")
parser.add_argument("--out", default="results/oblique_tanh", help="results folder")
args, _ = parser.parse_known_args()
fast = args.fast or os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path(args.out)
# -

# ## The scene
#
# `oblique.toml` is the paper's case at 60°, with $N_C$ 10 mm left of the middle so that
# the path runs through the middle of the block. The friction law and its velocity scale
# are overridden here; `--fast` also coarsens the mesh and the steps as `fast.toml` does.

overrides = ["scene.name=oblique_tanh", "friction.law=tanh", "friction.v_s=2e-3"]
if fast:
    overrides += ["mesh.h=0.004", "time.dt=0.004", "output.interval=0.1"]
scene = sc.load("oblique.toml", overrides)
f = scene["friction"]
log.info(f"θ_pos = {scene['needle']['angle_deg']:g}°, law '{f['law']}' with K = {f['K']:g} N/m, "
         f"v_s = {f['v_s'] * 1e3:g} mm/s")

# ## The laws side by side
#
# Both laws reach $\mp K$ once the tissue slides faster than a few $v_s$; they differ only
# around $v^* = 0$, where the tissue either sticks (eq. 18) or is dragged viscously (tanh).

v = np.linspace(-0.015, 0.015, 301)
q_tanh = friction_law(f)(v)
q_sign = friction_law({**f, "law": "sign"})(v)
if comm.rank == 0:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    OUT.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
    ax.plot(1e3 * v, q_sign, label="eq. 18 (sign)", lw=1.5)
    ax.plot(1e3 * v, q_tanh, label=f"tanh, $v_s$ = {f['v_s'] * 1e3:g} mm/s", lw=1.5)
    ax.set_xlabel("relative velocity $v^*$ (mm/s)")
    ax.set_ylabel("force per unit length $q$ (N/m)")
    ax.grid(True, lw=0.3)
    ax.legend(frameon=False)
    fig.savefig(OUT / "friction_laws.png", dpi=130)
    plt.close(fig)

# ## The time loop, by hand
#
# {py:func}`needle_dolfinx.run` does all of this (and more); here the loop is
# spelled out. Each `step()` detects the tip's element in the current mesh (eq. 7), updates
# the chain of local regions (eqs. 8–11), applies the shaft constraints and the friction,
# and solves the generalized-α step; it returns False when the needle is out and the
# tissue at rest, so nothing had to be solved. `observables()` gives the time-series row.
# The results folder writer keeps the CSV and the snapshots as the command line would.

sim = Simulation.from_scene(scene, comm)
n = sim.needle.n
log.info(f"{sim.dofs} dofs, {sim.n_steps} steps; needle axis n = ({n[0]:.3f}, {n[1]:.3f})")

folder = output.ResultsFolder(OUT, scene, comm)
folder.write_scene("oblique.toml + " + " ".join(overrides))
folder.open_timeseries(COLUMNS)
folder.open_snapshots(sim)
folder.write_row(sim.observables(False))
moments = [(label, int(round(t / sim.scheme.dt))) for label, t in plotting.snapshot_times(scene)]
folder.write_snapshot(sim, moments.pop(0)[0], 0.0)
worst_residual = 0.0
for k in range(1, sim.n_steps + 1):
    solved = sim.step()
    row = sim.observables(solved)
    folder.write_row(row)
    worst_residual = max(worst_residual, row["constraint_residual"])
    while moments and k >= moments[0][1] and (moments[0][0] != "after separation" or row["n_regions"] == 0):
        folder.write_snapshot(sim, moments.pop(0)[0], row["contact_length"])
folder.close()
log.info(f"{sim.dyn.steps} steps solved, {sim.skipped} skipped at rest; largest shaft-constraint "
         f"residual {worst_residual:.1e} m")

# ## Fig. 10 and the snapshots
#
# Panel (c) now shows a horizontal support force $F_x$ next to $F_y$: the friction pulls the
# tissue along the oblique axis and the shaft constraint pushes it across the axis, and
# the support balances both. In (a) the contact length keeps growing during the hold, as
# the tissue creeps back up along the still needle.

if comm.rank == 0:
    ts = plotting.read_timeseries(OUT / "timeseries.csv")
    phases = plotting.phase_times(scene["motion"], scene["needle"]["depth0"])
    plotting.fig10(ts, OUT / "fig10.png", phases, title="θ_pos = 60°, tanh friction law")
    with np.load(OUT / "snapshots.npz") as z:
        plotting.fig9({k: z[k] for k in z.files}, OUT / "fig9_snapshots.png",
                      title="θ_pos = 60°, tanh friction law")
    t = ts["t"]
    hold = (t > phases["insert"]) & (t < phases["hold"])
    lc = ts["contact_length"][hold]
    ratio = np.abs(ts["bottom_force_x"]).max() / np.abs(ts["bottom_force_y"]).max()
    log.info(f"l_c during the hold: {lc[0] * 1e3:.2f} -> {lc[-1] * 1e3:.2f} mm; max |F_x| / max |F_y| = {ratio:.2f}")
    log.info(f"wrote {OUT}/fig10.png, fig9_snapshots.png, friction_laws.png, timeseries.csv")

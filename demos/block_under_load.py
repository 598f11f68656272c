# # Kelvin–Voigt tissue block under a ramped top load
#
# The tissue of the needle-insertion paper, without the needle: an 80 × 80 mm block of
# Kelvin–Voigt tissue, fixed at the bottom, pressed by a uniform traction on its top edge
# that is ramped up over 0.5 s and then held. The block creeps towards its static
# deflection with the retardation time $\tau = c/E$.
#
# This demo shows how to
#
# - mesh the block with gmsh, with the needle contact point $N_C$ as a mesh vertex,
# - set up the Kelvin–Voigt tissue (paper eqs. 3–4) and the generalized-α integrator,
# - feed a time-dependent traction (`nd.Traction`) to the integrator as a load hook,
# - read the displacement at a point (`nd.PointProbe`),
# - read the bottom reaction force and the energy budget at every step,
# - check the run against the quasi-static creep solution and the energy balance,
# - write a CSV time series and a plot.
#
# ## The model
#
# With the elastic and viscous Lamé pairs of eq. 3,
#
# $$
# \lambda^{ela} = \frac{E\nu}{(1+\nu)(1-2\nu)},\quad \mu^{ela} = \frac{E}{2(1+\nu)},\qquad
# \lambda^{vis} = \frac{c\,\nu^{vis}}{(1+\nu^{vis})(1-2\nu^{vis})},\quad
# \mu^{vis} = \frac{c}{2(1+\nu^{vis})},
# $$
#
# the stress is $\sigma = \sigma(u; \lambda^{ela}, \mu^{ela}) + \sigma(\dot u; \lambda^{vis},
# \mu^{vis})$ with $\sigma(w; \lambda, \mu) = \lambda \operatorname{tr}\varepsilon(w) I +
# 2\mu\,\varepsilon(w)$. Finite elements turn it into (eq. 4, with the bottom held by
# Dirichlet conditions, the exact limit of the constraint stabilization of eq. 5)
#
# $$
# M\ddot u + C\dot u + K u = F(t), \qquad F(t) = s(t)\,F_0,\quad
# s(t) = \min(t/t_r, 1),
# $$
#
# where $F_0$ holds the nodal forces of the traction $t_0$ over the top edge, times the
# out-of-plane thickness $b$, so forces are in newtons. Generalized-α with $\rho_\infty = 1$
# (the trapezoidal rule) advances it with a single factorization of the effective matrix.
#
# Since $\nu^{vis} = \nu$, $C = (c/E)\,K$. Inertia is negligible on the time scale of
# $\tau$ (the lowest elastic period is about 0.1 s and strongly over-damped), so
# $K(\tau\dot u + u) = s(t) F_0$ and every node follows the same creep law:
#
# $$
# \frac{u(t)}{u_\infty} =
# \begin{cases}
# \dfrac{t - \tau\,(1 - e^{-t/\tau})}{t_r}, & t \le t_r,\\[1ex]
# 1 - \dfrac{\tau}{t_r}\left(e^{t_r/\tau} - 1\right) e^{-t/\tau}, & t > t_r,
# \end{cases}
# \qquad K u_\infty = F_0 .
# $$
#
# The energy budget is tracked as kinetic $\tfrac12\dot u^T M\dot u$, strain
# $\tfrac12 u^T K u$, dissipated $\int \dot u^T C\dot u\,dt$ and external work
# $\int F\cdot\dot u\,dt$; their balance $W = K + U + D$ is a check of the run's
# bookkeeping (with $\rho_\infty = 1$ it holds to rounding by construction;
# `tests/test_energy_balance.py` checks it against independently assembled energies).
#
# ## Set-up

# +
import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np
from mpi4py import MPI

import needle_dolfinx as nd

comm = MPI.COMM_WORLD
OUT = Path("results/block_under_load")  # relative to where the demo is run
# -

# Paper parameters (§V.A): $E = c = 20$ kPa, $\nu = \nu^{vis} = 0.35$; soft tissue has
# about the density of water. The traction, its ramp and the time step are this demo's.

E, c, nu = 20e3, 20e3, 0.35  # Pa, Pa·s, -
tissue = nd.KelvinVoigt(E=E, nu=nu, c=c, nu_vis=nu, rho=1000.0, thickness=0.01)
T_RAMP, T_END, DT = 0.5, 2.0, 1e-3  # s
TRACTION = np.array([0.0, -500.0])  # Pa on the top edge, pressing down
tau = c / E

# ## Mesh and function space
#
# The block is meshed by gmsh from `geometry/tissue_block.geo`; $N_C$, the future needle
# contact point, sits mid-width on the top edge.

geom = nd.BlockGeometry(width=0.08, height=0.08, h=0.002)
tm = nd.build_tissue_mesh(geom, comm)
V = nd.vector_space(tm.mesh)
bottom = tm.facet_tags.find(nd.TAGS["bottom"])
n_dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
if comm.rank == 0:
    print(f"mesh: {tm.mesh.topology.index_map(2).size_global} triangles, {n_dofs} dofs")

# ## Loads
#
# `nd.Traction` assembles the traction $t_0$ over the top edge (times the thickness $b$)
# into nodal forces once; as a load hook it adds $s(t) F_0$ at the time the integrator
# asks for.


def ramp(t):
    return min(t / T_RAMP, 1.0)


top_load = nd.Traction(V, tm.facet_tags.find(nd.TAGS["top"]), lambda t: TRACTION * ramp(t),
                       thickness=tissue.thickness)


# ## The integrator and the static reference
#
# $u_\infty$, the static state under the full load (the hook at $t$ = T_RAMP), comes from
# the integrator itself: `solve_static` leaves its state (at rest) as it is, at the
# cost of one factorization of the stiffness.

dyn = nd.dynamics_for(V, tissue, bottom, nd.GeneralizedAlpha(1.0, DT))
dyn.loads.append(top_load)
u_inf = dyn.u.copy()
u_inf.x.array[:] = dyn.solve_static(T_RAMP)

# $N_C$, the vertex at the contact point, probed on whichever rank owns it (the value is
# the same on every rank).

probe = nd.PointProbe(tm.mesh, [geom.contact_point])


def uy_at_nc(u):
    """u_y at N_C of a displacement Function."""
    return float(probe(u)[0, 1])


uy_inf = uy_at_nc(u_inf)


def creep(t):
    """u(t)/u∞ for the ramp-and-hold load, without inertia."""
    if t <= T_RAMP:
        return (t - tau * (1.0 - np.exp(-t / tau))) / T_RAMP
    return 1.0 - tau / T_RAMP * (np.exp(T_RAMP / tau) - 1.0) * np.exp(-t / tau)


# ## Time loop
#
# The load is zero at $t = 0$, so the initial state (rest, zero acceleration) is
# consistent and no initial-acceleration solve is needed.

rows = [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
tic = time.perf_counter()
while dyn.t < T_END - 0.5 * DT:
    dyn.step()
    e = dyn.energy
    rows.append((dyn.t, uy_at_nc(dyn.u), dyn.reaction[1],
                 e["kinetic"], e["strain"], e["dissipated"], e["external_work"]))
elapsed = time.perf_counter() - tic
data = np.array(rows)

# ## Checks
#
# The balance error $|W - (K + U + D)| / W$ at the end, the largest deviation of $u_y(N_C)$
# from the creep law, and the held bottom force against the applied load
# $t_0 \cdot W \cdot b$.

t, uy, Ry, Ek, Eu, Ed, Ew = data.T
balance = abs(Ew[-1] - (Ek[-1] + Eu[-1] + Ed[-1])) / Ew[-1]
creep_dev = np.abs(uy - uy_inf * np.array([creep(s) for s in t])).max() / abs(uy_inf)
load_y = -TRACTION[1] * geom.width * tissue.thickness
if comm.rank == 0:
    print(f"{dyn.steps} steps in {elapsed:.2f} s ({dyn.steps / elapsed:.0f} steps/s), "
          f"{dyn.factorizations} factorization(s)")
    print(f"uy(N_C) at t = {T_END:g} s: {uy[-1] * 1e3:.4f} mm (static {uy_inf * 1e3:.4f} mm); "
          f"max deviation from the creep law {creep_dev:.2e} of u_inf")
    print(f"bottom force y at t = {T_END:g} s: {Ry[-1]:.5f} N (applied load {load_y:.5f} N)")
    print(f"energy balance error |W - (K + U + D)| / W = {balance:.2e}")

# ## Output
#
# One CSV row per step and a figure: the displacement of $N_C$ with the creep law, the
# bottom force with the load, and the energy budget.

if comm.rank == 0:
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "timeseries.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "uy_NC_m", "bottom_force_y_N", "kinetic_J", "strain_J",
                         "dissipated_J", "external_work_J"])
        writer.writerows(rows)

    fig, ax = plt.subplots(3, 1, figsize=(6.5, 8), sharex=True)
    ax[0].plot(t, uy * 1e3, label="FE, $N_C$")
    ax[0].plot(t, [uy_inf * 1e3 * creep(s) for s in t], "k--", lw=1, label="creep law")
    ax[0].set_ylabel("$u_y(N_C)$ (mm)")
    ax[0].legend()
    ax[1].plot(t, Ry, label="bottom force $R_y$")
    ax[1].plot(t, [load_y * ramp(s) for s in t], "k--", lw=1, label="minus the applied load")
    ax[1].set_ylabel("force (N)")
    ax[1].legend()
    ax[2].stackplot(t, Eu * 1e6, Ed * 1e6, Ek * 1e6, labels=["strain", "dissipated", "kinetic"])
    ax[2].plot(t, Ew * 1e6, "k--", lw=1, label="external work")
    ax[2].set_ylabel("energy (µJ)")
    ax[2].set_xlabel("t (s)")
    ax[2].legend(loc="upper left")
    ax[2].set_title(f"energy balance error {balance:.1e}", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "block_under_load.png", dpi=120)
    print(f"wrote {OUT / 'timeseries.csv'} and {OUT / 'block_under_load.png'}")

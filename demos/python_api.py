# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # A needle insertion written in Python, without a scene file
#
# The objects `needle-dolfinx run` builds from a TOML scene, built by hand: the paper's
# 80 × 80 mm Kelvin–Voigt block (eqs. 3–4), a needle that follows a table of depths
# (13 mm in, held, pulled out), friction by eq. 18 solved with each step and the shaft
# held on the needle line (eq. 6), all through the names of `needle_dolfinx`.

# +
import csv
import os
from pathlib import Path

from mpi4py import MPI

import needle_dolfinx as nd
from needle_dolfinx.compat import vector_space

geom = nd.BlockGeometry(h=0.004 if os.environ.get("NEEDLE_DEMO_FAST") else 0.002)
block = nd.build_tissue_mesh(geom, MPI.COMM_WORLD)  # N_C, mid-width on top, is a vertex
V = vector_space(block.mesh)
tissue = nd.KelvinVoigt(E=20e3, nu=0.35, c=20e3, nu_vis=0.35, rho=1000.0, thickness=0.01)
dyn = nd.TissueDynamics(V, tissue, block.facet_tags.find(nd.TAGS["bottom"]), nd.GeneralizedAlpha(0.9, 1e-3))
motion = nd.TableMotion([0.0, 1.0, 1.5, 2.5], [-0.002, 0.011, 0.011, -0.002])  # m at s
needle = nd.Needle(geom.contact_point, angle_deg=90.0, radius=0.5e-3, motion=motion)
band = nd.needle_band(V, needle, geom.h, geom.height)  # the cells the LCM tracks
chain = nd.RegionChain(band.topo, needle.origin, needle.n, band.nearest_block(geom.contact_point))
lcm = nd.LocalConstraintMethod(dyn, band, chain, needle)
lcm.add_friction(nd.SignLaw(K=50.0), implicit=True)  # eq. 18, stick-slip exact
lcm.add_shaft_constraint()  # eq. 6
lcm.finalize()
sim = nd.Simulation(dyn, needle, lcm, t_end=3.0)
rows: list[dict] = []
sim.run(on_step=rows.append)
# -

out = Path("results") / "python_api"
out.mkdir(parents=True, exist_ok=True)
with open(out / "timeseries.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=nd.COLUMNS)
    w.writeheader()
    w.writerows(rows)
peak = max(rows, key=lambda r: abs(r["friction_total"]))
print(f"{len(rows)} steps; largest friction {peak['friction_total']:.3f} N at t = {peak['t']:.3f} s")

# # Duty-cycled spinning: a bevel-tipped needle that goes straighter as it spins more
#
# A thin flexible needle with a bevel tip curves towards the bevel's side: the tissue
# pushes on the bevel's face, normal to it, and the face's lateral share of the cutting
# force bends the needle. Needle-steering robots control that curvature by *duty-cycled
# spinning*: in each period the needle turns a full 360° about its axis over the first
# share `duty` of the period, then holds still. While it spins the bevel's push points
# all around and averages out; while it holds, the bevel steers. The path's curvature should
# then fall as the duty cycle rises, and at a duty cycle of 1 the needle should go straight.
#
# **What this model gives.** On the crossed block of the tests, spinning all the time keeps
# the tip within 39 µm of the straight line at 10 mm (sampled once a turn) against 479 µm
# unspun (tests/test_steering.py); on flexible.toml's mesh the needle spun all the time
# ends 5 µm off the line at 30 mm against 4.99 mm unspun (below), and a symmetric tip on
# the tests' unstructured block leaves it by less than 8 µm in 40 mm (docs/design.md,
# "Flexible needle").
#
# This demo shows how to
#
# - run the flexible needle (`needle.model = "beam"`) from `scenes/flexible.toml`,
# - set the duty cycle and the spin's period (`motion.duty_cycle`, `motion.spin_period`),
# - read the tip's deflection from the time series (`tip_deflection`, signed along the side
#   the bevel faces) and draw it against the tip's depth for several duty cycles.
#
# ## The model
#
# The needle is an Euler-Bernoulli beam (Hermite cubics in a corotational frame) whose base
# the stage carries; the LCM holds the tissue's crossing points on its deformed centerline
# and the friction acts along its tangent. The tissue's force on the tip is normal to the
# bevel's face: the cutting force $F_c$ along the axis and $F_c \cot\alpha\,\cos\varphi$
# across it in 2D, with $\alpha$ = `needle.bevel_deg` and $\varphi$ the bevel's azimuth
# plus the spin. Over a full turn $\cos\varphi$ averages to zero, so the mean lateral push
# over a period is $(1 - \mathrm{duty})\,F_c\cot\alpha$.

# +
import os
from pathlib import Path

import numpy as np

from needle_dolfinx import logs, output, plotting
from needle_dolfinx import scene as sc
from needle_dolfinx.scene.schema import SCENES_DIR
from needle_dolfinx.simulation import Simulation

log = logs.setup()
FAST = os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path("results") / "duty_cycle"
OUT.mkdir(parents=True, exist_ok=True)
# -

# ## The scene
#
# flexible.toml: a 0.5 mm nitinol wire with a 20° bevel pushed at 10 mm/s into a soft gel
# block. Here it goes 30 mm deep (8 mm on a coarser mesh with NEEDLE_DEMO_FAST=1), turning
# a full turn every 0.2 s (2 mm of insertion) while it spins.

# +
depth = 8e-3 if FAST else 30e-3
t_insert = (depth + 1e-3) / 0.01  # from 1 mm above the surface
common = [f"motion.t_insert={t_insert}", "motion.t_hold=0.0", f"time.t_end={t_insert}",
          "motion.spin_period=0.2", "output.interval=0"]
if FAST:
    common += ["mesh.h=0.006", "mesh.h_path=0.0015", "time.dt=0.004"]
duties = (0.0, 0.5, 1.0)
# -

# ## The runs
#
# One run a duty cycle; each row of the time series carries the tip's depth and its
# deflection from the stage's straight line.

# +
series = {}
for duty in duties:
    scene = sc.load(SCENES_DIR / "flexible.toml", overrides=common + [f"motion.duty_cycle={duty}"])
    sim = Simulation.from_scene(scene)
    rows = []
    sim.run(on_step=rows.append)
    series[duty] = {k: np.array([r[k] for r in rows]) for k in ("tip_depth", "tip_deflection")}
    log.info(f"duty cycle {duty:.1f}: tip deflection {1e6 * rows[-1]['tip_deflection']:.2f} µm at "
             f"{1e3 * rows[-1]['tip_depth']:.1f} mm ({sim.dyn.steps} steps)")
# -

# ## Tip deflection against depth
#
# Measured (30 mm, load ~6): 4.99 mm unspun, 0.47 of it at a duty cycle of 0.5 and -0.001
# at 1 (-5.1 µm): the path goes straighter as the duty cycle rises (with NEEDLE_DEMO_FAST=1,
# 8 mm: 0.26 mm, 0.50 and -0.09; docs/design.md, "Flexible needle").

# +
plt = plotting._plt()
fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
for duty, ts in series.items():
    inside = ts["tip_depth"] > 0
    ax.plot(1e3 * ts["tip_depth"][inside], 1e3 * ts["tip_deflection"][inside], lw=1.4,
            label=f"duty cycle {duty:.1f}")
ax.axhline(0.0, color="0.6", lw=0.6)
ax.set_xlabel("tip depth (mm)")
ax.set_ylabel("tip deflection (mm)")
ax.grid(True, lw=0.3, alpha=0.6)
ax.legend(frameon=False)
with output.replacing(OUT / "duty_cycle.png") as tmp:
    fig.savefig(tmp, dpi=130)
plt.close(fig)
ends = {d: ts["tip_deflection"][-1] for d, ts in series.items()}
log.info("final deflection relative to the unspun needle: "
         + ", ".join(f"{d:.1f}: {ends[d] / ends[0.0]:.2f}" for d in duties))
log.info(f"wrote {OUT}/duty_cycle.png")
# -

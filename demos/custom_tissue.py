# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # Adding a tissue form in one file, and running it through the CLI
#
# The simulator's tissue is a *form*: a small class of UFL that the integrator evaluates
# without looking inside. The paper's Kelvin–Voigt tissue (eqs. 3–4) is one; the standard
# linear solid (`tissue.model = "zener"`) and the neo-Hookean solid
# (`tissue.model = "neo-hookean"`) are others. This demo adds a new one, a
# Saint Venant–Kirchhoff solid with Kelvin–Voigt viscosity, without touching the package:
#
# - write the form in one file (`demos/forms/saint_venant_kirchhoff.py`),
# - check it on a case with a closed-form answer (uniaxial stretch with free sides),
# - run the paper's needle insertion with it through the `needle-dolfinx` command,
#   `tissue.model = "path/to/file.py:ClassName"` with `--allow-code` (a scene is data;
#   one that names code runs it, so the command asks for your consent),
# - compare with the paper's Kelvin–Voigt tissue.
#
# ## What a form supplies
#
# A residual form (see `needle_dolfinx/physics/forms.py`) has
#
# - `linear`: whether its internal force is affine in the motion (then one factorization
#   serves the whole run; otherwise Newton iterates inside each step),
# - `mass(a, w, dx)`: the inertia form $\int b\rho\, a\cdot w\,dx$,
# - `internal_force(kin, w, dx)`: the internal virtual work at the generalized-α level, a
#   UFL expression of the step's kinematics `kin` (`kin.u_alpha`, `kin.v_alpha`, … in terms
#   of the unknown increment $\Delta u$); the Jacobian is derived by `ufl.derivative`,
# - optionally `stored_energy(u, dx)` (energy bookkeeping), `attach(V)` and `commit(kin)`
#   (internal variables: see the Zener form).
#
# Its constructor takes the scene's `[tissue]` values by name (`E, nu, c, nu_vis, rho,
# thickness, ...`); `self.coef(field, name)` turns each into a form coefficient, which is
# also how a `[layers]` table reaches it (a DG0 field per parameter).
#
# For this form, with $F = I + \nabla u$, $E = \tfrac12(F^TF - I)$ and
# $\dot E = \operatorname{sym}(F^T\nabla\dot u)$,
#
# $$
# S = \lambda\,\operatorname{tr}E\,I + 2\mu E + \lambda_v\operatorname{tr}\dot E\,I
# + 2\mu_v\dot E, \qquad \int_\Omega b\,FS : \nabla w\,dX ,
# $$
#
# which for small strains is the paper's eq. 4. The whole file:

# +
import csv
import os
from pathlib import Path

import numpy as np
from mpi4py import MPI

FORM = Path(__file__).resolve().parent / "forms" / "saint_venant_kirchhoff.py"
SPEC = f"{FORM}:SaintVenantKirchhoff"
FAST = os.environ.get("NEEDLE_DEMO_FAST", "") not in ("", "0")
OUT = Path("results") / "custom_tissue"
OUT.mkdir(parents=True, exist_ok=True)
print(FORM.read_text())
# -

# ## 1. A check with a known answer
#
# A block stretched uniaxially with free sides deforms homogeneously,
# $F = \operatorname{diag}(\lambda_x, \lambda_y)$ (plane strain), so the P1 solution is
# exact and the form can be checked against the closed form: $S_{xx} = 0$ gives
# $E_{xx} = -\lambda E_{yy}/(\lambda + 2\mu)$, and the nominal stress is
# $P_{yy} = \lambda_y S_{yy}$ with $S_{yy} = \lambda(E_{xx} + E_{yy}) + 2\mu E_{yy}$.
# `NonlinearDynamics.equilibrate` solves it by Newton, in ten load steps.

# +
from needle_dolfinx import compat
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.dynamics import NonlinearDynamics, prescribe
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.registry import model_class

compat.silence_jit()
SVK = model_class(SPEC, allow_code=True)  # what the CLI does with tissue.model and --allow-code
tissue = SVK(E=20e3, nu=0.35, thickness=0.01)
W = H = 0.08
block = build_tissue_mesh(BlockGeometry(width=W, height=H, h=0.01), comm=MPI.COMM_SELF)
V = compat.vector_space(block.mesh, 1)
ft = block.facet_tags
stretch = 1.3
top = prescribe(V, 1, facets=ft.find(TAGS["top"]), value=lambda s: s * (stretch - 1) * H)
bcs = [prescribe(V, 1, facets=ft.find(TAGS["bottom"])),
       prescribe(V, 0, marker=lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], 0.0)), top]
dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), GeneralizedAlpha(0.9, 1e-3),
                        prescribed=bcs)
for s in np.linspace(0.1, 1.0, 10):
    dyn.equilibrate(s)

lam = 20e3 * 0.35 / (1.35 * 0.3)
mu = 20e3 / 2.7
Eyy = 0.5 * (stretch ** 2 - 1)
Exx = -lam * Eyy / (lam + 2 * mu)
P_yy = stretch * (lam * (Exx + Eyy) + 2 * mu * Eyy)
force = dyn.reaction_on(top.dofs)
err = abs(force - P_yy * W * 0.01) / abs(P_yy * W * 0.01)
print(f"uniaxial stretch {stretch}: top force {force:.6f} N, closed form {P_yy * W * 0.01:.6f} N, "
      f"relative error {err:.1e}; Newton residuals of the last load step {dyn.history}")
assert err < 1e-8
# -

# ## 2. The needle insertion through the CLI
#
# The same file goes into a scene as `tissue.model`; from a shell,
#
# ```sh
# needle-dolfinx run fast.toml --set 'tissue.model="demos/forms/saint_venant_kirchhoff.py:SaintVenantKirchhoff"' \
#     --allow-code --set 'friction.law="tanh"' --out results/custom_tissue/svk
# ```
#
# Here the CLI's `main` is called with those arguments, once for the new form and once for
# the paper's Kelvin–Voigt tissue. `fast.toml` is the paper's case on a coarse mesh; the
# friction is the tanh law (eq. 18 smoothed), which suits Newton's iterations better than
# the sign law's stick-slip. With `NEEDLE_DEMO_FAST=1` the runs stop after the insertion
# and the first half second of the hold.

# +
from needle_dolfinx import cli

common = ["--set", 'friction.law="tanh"', "-q"]
if FAST:
    common += ["--set", "time.t_end=2.5", "--set", "output.interval=0.0"]
runs = {"Saint Venant-Kirchhoff": ("svk", ["--set", f'tissue.model="{SPEC}"', "--allow-code"]),
        "Kelvin-Voigt (paper)": ("kv", [])}
for label, (sub, extra) in runs.items():
    code = cli.main(["run", "fast.toml", "--out", str(OUT / sub), "--set", f'scene.name="custom_tissue_{sub}"']
                    + extra + common)
    assert code == 0, f"{label}: exit code {code}"
# -

# ## 3. Comparison
#
# At the paper's strains (a few per cent away from the shaft) the two tissues nearly
# agree; the difference grows with the strain near the needle.

# +
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def series(sub):
    with open(OUT / sub / "timeseries.csv") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("t", "bottom_force_y", "friction_total")}


data = {label: series(sub) for label, (sub, _) in runs.items()}
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
for label, d in data.items():
    axes[0].plot(d["t"], d["bottom_force_y"], label=label)
    axes[1].plot(d["t"], d["friction_total"], label=label)
axes[0].set(xlabel="time t (s)", ylabel="bottom force $F_y$ (N)")
axes[1].set(xlabel="time t (s)", ylabel="total friction on the tissue (N)")
axes[0].legend()
fig.tight_layout()
fig.savefig(OUT / "compare.png", dpi=120)
a, b = data.values()
n = min(len(a["t"]), len(b["t"]))
diff = np.abs(a["bottom_force_y"][:n] - b["bottom_force_y"][:n]).max()
print(f"max |ΔF_y| between the forms: {diff:.4f} N (peak {np.abs(b['bottom_force_y']).max():.3f} N); "
      f"figures in {OUT}")
# -

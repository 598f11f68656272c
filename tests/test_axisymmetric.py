"""The axisymmetric model (mesh.dim = 'axisymmetric') against closed forms and the 3D cylinder.

- Sneddon's punch problems on a block of radius and height 320 a (a the needle radius; the
  problem is scale-free, a = 10 mm here), quasi-static (c = 0, ρ = 1e-3 kg/m³, each depth
  held 5 steps), the frictionless footprint: a flat punch F = 2 a E* δ and a cone of
  semi-vertical angle α = 70°, F = (2/π) E* tan α δ², E* = E/(1 - ν²), within 2 % (the
  footprint resolved by h_path = a/16; a/64 under NEEDLE_FULL); the cone's contact radius
  2 δ tan α / π within one element of the outermost node in contact; the bottom force
  (the ring's total) equals the needle's push; u_r = 0 on the axis.
- The axisymmetric scene against its 3D cylinder twin on a shortened insert-hold-retract:
  the needle and bottom forces within 2 % at every step.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.axisym import staircase
from conftest import FULL
from needle_dolfinx import Simulation
from needle_dolfinx import scene as sc
from needle_dolfinx.physics.kinematics import axis_dofs

E, NU = 20e3, 0.35
E_STAR = E / (1.0 - NU * NU)
A = 0.01  # the needle radius, m
ALPHA = 70.0  # the cone's semi-vertical angle, degrees
H_PATH = A / (64 if FULL else 16)


@pytest.mark.slow
def test_flat_punch_against_sneddon():
    sim, d, F, r_out = staircase("flat", [0.02 * A, 0.05 * A, 0.1 * A], H_PATH, A, alpha_deg=ALPHA, E=E, nu=NU)
    np.testing.assert_allclose(d, [0.02 * A, 0.05 * A, 0.1 * A], rtol=1e-12)
    rel = F / (2 * A * E_STAR * d) - 1.0
    assert np.abs(rel).max() <= 0.02, rel
    assert np.ptp(F / d) <= 1e-6 * (F / d).mean()  # linear in δ: the whole footprint touches
    np.testing.assert_allclose(r_out, A, rtol=1e-12)
    # the bottom force is the ring's total: the support holds the needle's push (static)
    assert abs(sim.dyn.reaction[1] - F[-1]) <= 1e-6 * F[-1], (sim.dyn.reaction, F[-1])
    u = sim.dyn.u.x.array
    axis = axis_dofs(sim.V)  # u_r on r = 0, found geometrically
    assert len(axis) > 10 and np.all(u[axis] == 0.0) and np.abs(u[0::2]).max() > 1e-3 * d[-1]


@pytest.mark.slow
def test_cone_against_sneddon():
    depths = [1e-3, 2e-3, 3e-3, 4e-3]  # contact radii 0.18 a to 0.7 a
    sim, d, F, r_out = staircase("cone", depths, H_PATH, A, alpha_deg=ALPHA, E=E, nu=NU)
    tan = math.tan(math.radians(ALPHA))
    rel = F / (2.0 / math.pi * E_STAR * tan * d ** 2) - 1.0
    assert np.abs(rel).max() <= 0.02, rel
    a_c = 2.0 * d * tan / math.pi  # Sneddon's contact radius
    assert np.all(np.abs(r_out - a_c) <= 1.5 * H_PATH), (r_out, a_c)
    assert np.all(np.diff(r_out) > 0)  # the contact spreads with the depth


#: A shortened insert-hold-retract (0.6, 0.3, 0.3 s at 13 mm/s, the tip 5.8 mm deep) in a
#: block of radius 20 mm and height 30 mm: the twins of paper_axisym.toml and
#: paper3d_cylinder.toml.
SHORT = ["output.interval=0", "output.figures=false", "mesh.width=0.02", "mesh.height=0.03", "motion.t_insert=0.6",
         "motion.t_hold=0.3", "motion.t_retract=0.3", "motion.t_rest=0.0", "time.t_end=1.2", "time.dt=0.002"]


def columns(name: str, overrides):
    sim = Simulation.from_scene(sc.load(name, SHORT + overrides))
    rows: list = []
    sim.run(on_step=rows.append)
    return sim, {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}


@pytest.mark.slow
def test_axisymmetric_against_the_3d_cylinder():
    """The needle force and the bottom force over insert-hold-retract against the 3D
    cylinder of the same radius (a vertical needle on its axis, the shaft rows and the
    friction on the axis line): within 2 % of their largest value at every step (the 3D line
    at h_path = 3 a, docs/design.md "The axisymmetric model"); the contact length and the
    regions' length are the same line's."""
    axi, A = columns("paper_axisym.toml", ["mesh.h=0.002", "mesh.h_path=0.0005"])
    cyl, C = columns("paper3d_cylinder.toml", ["mesh.h=0.006", "mesh.h_path=0.0015"])
    assert axi.dim == 2 and cyl.dim == 3 and A["punctured"][-1] == 1
    for ka, kc in (("needle_force", "needle_force"), ("bottom_force_y", "bottom_force_z")):
        scale = np.abs(C[kc]).max()
        assert scale > 0.1
        dev = np.abs(A[ka] - C[kc]).max() / scale
        assert dev <= 0.02, (ka, dev)
    np.testing.assert_allclose(A["tip_depth"], C["tip_depth"], rtol=0, atol=1e-15)
    inside = C["n_regions"] > 0
    assert np.abs(A["contact_length"] - C["contact_length"])[inside].max() <= 0.02 * C["contact_length"].max()
    # no lateral net force in either: the axisymmetric bottom_force_x is the ring's radial
    # total (not a force), the 3D one a round-off of the symmetric mesh
    assert np.abs(C["bottom_force_x"]).max() <= 0.02 * np.abs(C["bottom_force_z"]).max()


#: (mesh.h, mesh.h_path) halved together: the far field is not left behind (with mesh.h
#: fixed its error is a floor the path's refinement meets, docs/design.md).
MESHES = [(4e-3, 1e-3), (2e-3, 0.5e-3), (1e-3, 0.25e-3)] + ([(0.5e-3, 0.125e-3)] if FULL else [])


@pytest.mark.slow
def test_needle_force_converges_with_the_mesh():
    """The needle force of the shortened scene at t = 0.3 s (inserting), 0.75 s (held), 0.9
    and 1.05 s (retracting) on meshes halved two times (three under NEEDLE_FULL): the changes
    shrink at an observed order >= 1 (in the mean over the four times with two changes; at
    each time with three) and the last one is <= 0.5 %."""
    times = (0.3, 0.75, 0.9, 1.05)
    F = []
    for h, hp in MESHES:
        _, R = columns("paper_axisym.toml", [f"mesh.h={h}", f"mesh.h_path={hp}"])
        F.append([R["needle_force"][int(round(t / 0.002)) - 1] for t in times])
    F = np.array(F)
    change = np.abs(np.diff(F, axis=0))
    assert np.all(change[-1] <= 0.005 * np.abs(F[-1])), change[-1] / np.abs(F[-1])
    orders = np.log2(change[:-1] / change[1:])
    assert (orders[-1] >= 1.0).all() if FULL else orders[-1].mean() >= 1.0, orders

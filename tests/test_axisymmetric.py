"""The axisymmetric model (mesh.dim = 'axisymmetric') against closed forms and the 3D cylinder.

- Sneddon's punch problems on a block of radius and height 320 a (a the needle radius; the
  problem is scale-free, a = 10 mm here), quasi-static (c = 0, ρ = 1e-3 kg/m³, each depth
  held 5 steps), the frictionless footprint: a flat punch F = 2 a E* δ and a cone of
  semi-vertical angle α = 70°, F = (2/π) E* tan α δ², E* = E/(1 - ν²), within 2 % (the
  footprint resolved by h_path = a/32; a/64 under NEEDLE_FULL); the cone's contact radius
  2 δ tan α / π within one element of the outermost node in contact.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import FULL
from needle_dolfinx import Simulation, TableMotion
from needle_dolfinx import scene as sc

E, NU = 20e3, 0.35
E_STAR = E / (1.0 - NU * NU)
A = 0.01  # the needle radius, m
ALPHA = 70.0  # the cone's semi-vertical angle, degrees
H_PATH = A / (64 if FULL else 32)


def staircase(tip: str, depths, R: float = 320 * A, h: float = 0.05):
    """The needle force at the end of each hold of a staircase of tip depths (a ramp of 5
    steps to each depth, held 5 steps: with c = 0 and ρ = 1e-3 kg/m³ the tissue is static
    there), and the simulation."""
    over = ["output.interval=0", "output.figures=false", "mesh.dim=axisymmetric", f"mesh.width={R}",
            f"mesh.height={R}", f"mesh.h={h}", f"mesh.h_path={H_PATH}", f"needle.radius={A}", f"needle.tip={tip}",
            f"needle.tip_angle_deg={ALPHA}", f"tissue.E={E}", f"tissue.nu={NU}", "tissue.c=0", "tissue.rho=1e-3",
            "puncture.force=1e9", "friction.law=none", "time.dt=0.01", f"time.t_end={0.1 * len(depths):.10g}",
            "needle.depth0=0", "time.rho_inf=0.5"]
    t, d = [0.0], [0.0]
    for k, x in enumerate(depths):
        t += [0.1 * k + 0.05, 0.1 * (k + 1)]
        d += [x, x]
    sim = Simulation.from_scene(sc.load(None, over), motion=TableMotion(t, d))
    rows: list = []
    touching = []

    def keep(row):
        rows.append(row)
        if len(rows) % 10 == 0:
            ct = sim.lcm.contact
            touching.append(sim.band.X[ct.blocks[ct.lam > 0], 0].max())
    sim.run(on_step=keep)
    ends = [10 * (k + 1) - 1 for k in range(len(depths))]
    return (sim, np.array([rows[i]["tip_depth"] for i in ends]), np.array([rows[i]["needle_force"] for i in ends]),
            np.array(touching))


@pytest.mark.slow
def test_flat_punch_against_sneddon():
    sim, d, F, r_out = staircase("flat", [0.02 * A, 0.05 * A, 0.1 * A])
    np.testing.assert_allclose(d, [0.02 * A, 0.05 * A, 0.1 * A], rtol=1e-12)
    rel = F / (2 * A * E_STAR * d) - 1.0
    assert np.abs(rel).max() <= 0.02, rel
    assert np.ptp(F / d) <= 1e-6 * (F / d).mean()  # linear in δ: the whole footprint touches
    np.testing.assert_allclose(r_out, A, rtol=1e-12)


@pytest.mark.slow
def test_cone_against_sneddon():
    depths = [1e-3, 2e-3, 3e-3, 4e-3]  # contact radii 0.18 a to 0.7 a
    sim, d, F, r_out = staircase("cone", depths)
    tan = math.tan(math.radians(ALPHA))
    rel = F / (2.0 / math.pi * E_STAR * tan * d ** 2) - 1.0
    assert np.abs(rel).max() <= 0.02, rel
    a_c = 2.0 * d * tan / math.pi  # Sneddon's contact radius
    assert np.all(np.abs(r_out - a_c) <= 1.5 * H_PATH), (r_out, a_c)
    assert np.all(np.diff(r_out) > 0)  # the contact spreads with the depth

"""The axisymmetric model (mesh.dim = 'axisymmetric') against closed forms and the 3D cylinder.

- Sneddon's punch problems on a block of radius and height 320 a (a the needle radius; the
  problem is scale-free, a = 10 mm here), quasi-static (c = 0, ρ = 1e-3 kg/m³, each depth
  held 5 steps), the frictionless footprint: a flat punch F = 2 a E* δ and a cone of
  semi-vertical angle α = 70°, F = (2/π) E* tan α δ², E* = E/(1 - ν²), within 2 % (the
  footprint resolved by h_path = a/32; a/64 under NEEDLE_FULL); the cone's contact radius
  2 δ tan α / π within one element of the outermost node in contact; the bottom force
  (the ring's total) equals the needle's push; u_r = 0 on the axis.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.axisym import staircase
from conftest import FULL
from needle_dolfinx.physics.kinematics import axis_dofs

E, NU = 20e3, 0.35
E_STAR = E / (1.0 - NU * NU)
A = 0.01  # the needle radius, m
ALPHA = 70.0  # the cone's semi-vertical angle, degrees
H_PATH = A / (64 if FULL else 32)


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

"""The blunt tip's footprint on the asymmetric box (tests/asym.py: 50 x 36 x 42 mm, N_C at
(19, 20.5) mm, off the centre and at x != y).

- The footprint is the top-face nodes within r of N_C in the face's plane, found here from
  the mesh's own coordinates (x and y each against N_C's own).
- Held 0.4 mm into the face after 20 relaxation times, the needle force equals the
  reaction of that footprint held at the tip (u_z = -0.4 mm, free sideways) in a plain
  DOLFINx static solve with the bottom fixed (forms written out here), to 1e-8, and the
  bottom's z force to 1e-6: a footprint taken with a wrong coordinate holds other nodes.
"""
from __future__ import annotations

import numpy as np
import pytest

from asym import asym_box, contact_point
from conftest import held_reaction_3d
from needle_dolfinx import Simulation, TableMotion

RADIUS, DEPTH = 2.6e-3, 0.4e-3


def _footprint(sim, scene) -> np.ndarray:
    """The top-face vertices within RADIUS of N_C in the face's plane, (k, 3)."""
    X = sim.V.tabulate_dof_coordinates()
    o = contact_point(scene)
    top = np.abs(X[:, 2] - scene["mesh"]["height"]) < 1e-12
    near = np.hypot(X[:, 0] - o[0], X[:, 1] - o[1]) <= RADIUS
    return X[top & near]


@pytest.fixture(scope="module")
def held():
    scene = asym_box(needle={"tilt_deg": 0.0, "radius": RADIUS, "depth0": -0.5e-3},
                     mesh={"h_path": 2e-3}, tissue={"c": 2e3}, puncture={"force": 100.0},
                     friction={"law": "none"}, time={"dt": 0.01, "t_end": 3.0})
    motion = TableMotion([0.0, 1.0, 3.0], [0.0, 0.5e-3 + DEPTH, 0.5e-3 + DEPTH], offset=-0.5e-3)
    sim = Simulation.from_scene(scene, motion=motion)
    rows = []
    sim.run(on_step=rows.append)
    return sim, scene, {k: np.array([r[k] for r in rows]) for k in rows[0]}


def test_footprint_is_the_nodes_within_the_radius(held):
    sim, scene, _ = held
    pts = _footprint(sim, scene)
    ct = sim.lcm.contact
    assert len(pts) >= 4 and len(ct.blocks) == len(pts)
    got = sim.band.X[ct.blocks]
    assert {tuple(np.round(p, 12)) for p in got} == {tuple(np.round(p, 12)) for p in pts}
    # the case tells x from y: the nodes within r of (y_c, x_c) are other ones
    o = contact_point(scene)
    X = sim.V.tabulate_dof_coordinates()
    top = np.abs(X[:, 2] - o[2]) < 1e-12
    swapped = top & (np.hypot(X[:, 0] - o[1], X[:, 1] - o[0]) <= RADIUS)
    assert not np.array_equal(np.sort(X[swapped], axis=0), np.sort(pts, axis=0))


def test_held_force_is_the_static_reaction_of_the_footprint(held):
    sim, scene, R = held
    pts = _footprint(sim, scene)
    assert (sim.lcm.contact.lam > 0).all()  # every footprint node presses (a flat punch)
    ref = held_reaction_3d(sim, pts, DEPTH, atol=1e-12)
    f = R["needle_force"][-1]
    assert ref > 0.01
    assert abs(f - ref) <= 1e-8 * ref, (f, ref)
    assert abs(R["bottom_force_z"][-1] - ref) <= 1e-6 * ref

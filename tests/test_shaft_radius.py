"""needle.shaft = 'radius': the shaft rows and the friction on the nodes within the needle's radius.

Checked against what the test computes itself: which nodes are on the shaft (their
reference offset from the axis and current axial coordinate, from the band's coordinates),
where each is held (its lateral displacement when it joined, from the state the test
recorded), the friction's total in rigid tissue (K times the tip's depth, the line's
total), the needle force's convergence with h_path in 2D, the 3D cylinder's tube (its
nodes on r = a, its force against the axisymmetric twin) and the key's refusals.
"""
from __future__ import annotations

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.lcm.shaft_nodes import lumped_volumes
from needle_dolfinx.simulation import Simulation

from conftest import run_rows

QUIET = ["output.interval=0", "output.figures=false"]

#: A 3D box, width != depth != height, N_C off its centre, a vertical needle 0.5 mm in
#: radius, the path meshed at 0.5 mm; the tip 2.1 mm deep at the end.
BOX3D = QUIET + ["mesh.dim=3", "mesh.width=0.03", "mesh.depth=0.026", "mesh.height=0.022",
                 "mesh.x_contact=0.013", "mesh.y_contact=0.0145", "mesh.h=0.005", "mesh.h_path=0.0005",
                 "needle.radius=0.0005", "needle.depth0=-0.0005", "motion.t_insert=0.2", "motion.t_hold=0.0",
                 "motion.t_retract=0.0", "motion.t_rest=0.0", "time.dt=0.002", "time.t_end=0.2",
                 "needle.shaft=radius"]


def _lateral(sim, u: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """(len(blocks), dim - 1) lateral displacements along the needle's normals."""
    dim = sim.lcm.band.dim
    return u.reshape(-1, dim)[blocks] @ np.atleast_2d(sim.needle.normals).T


@pytest.mark.slow
@pytest.mark.parametrize("tilt", [0.0, 25.0])
def test_3d_shaft_nodes_held_where_they_joined(tilt):
    """Every band node whose reference offset from the axis is <= r and whose axial
    coordinate at the start of a step in which the regions change is <= the tip's depth at
    its end is on the shaft from that step to the next change (the set recomputed here from
    the band's coordinates), and
    keeps, from then on, the lateral displacement it had at the start of the step in which
    it joined (to 1e-12 of the largest lateral displacement), while the nodes just outside
    the radius move laterally by far more."""
    sim = Simulation.from_scene(sc.load(None, BOX3D + [f"needle.tilt_deg={tilt}", "needle.azimuth_deg=-30"]))
    lcm, band = sim.lcm, sim.lcm.band
    o, n, a = sim.needle.origin, sim.needle.n, sim.needle.radius
    rel = band.X - o
    offset = np.linalg.norm(rel - np.outer(rel @ n, n), axis=1)
    within = np.flatnonzero(offset <= a * (1 + 1e-9))
    joined: dict[int, np.ndarray] = {}
    prev = {"u": lcm.refresh_state().u.copy(), "cells": (), "set": within[:0]}

    def each(sim, solved):
        u = lcm.refresh_state().u
        cells = tuple(lcm.chain.cells.tolist())
        mine = prev["set"]
        if cells != prev["cells"]:  # the regions changed: the set is taken anew
            x = band.X + prev["u"].reshape(-1, 3)  # on the state the step starts from
            depth = sim.needle.depth(sim.dyn.t)  # and the tip at its end
            mine = within[(x[within] - o) @ n <= depth] if cells else within[:0]
        np.testing.assert_array_equal(lcm.nodes.blocks, mine)
        for b in mine:
            joined.setdefault(int(b), _lateral(sim, prev["u"], np.array([b]))[0])
        prev.update(u=u.copy(), cells=cells, set=mine)

    run_rows(sim, each)
    blocks = lcm.nodes.blocks
    assert len(blocks) >= 8, len(blocks)
    u = lcm.refresh_state().u
    now = _lateral(sim, u, blocks)
    then = np.array([joined[int(b)] for b in blocks])
    scale = np.abs(_lateral(sim, u, np.arange(band.num_blocks))).max()
    assert scale > 0
    assert np.abs(now - then).max() <= 1e-12 * scale, np.abs(now - then).max() / scale
    ring = np.flatnonzero((offset > a * 1.2) & (offset < 4 * a) & ((band.X - o) @ n < 0.5 * sim.needle.depth(0.2)))
    assert np.abs(_lateral(sim, u, ring)).max() > 1e3 * np.abs(now - then).max()


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_spread_friction_sums_to_the_line_total(dim):
    """In rigid tissue (E = 1 GPa) every node slips, so the friction is K l_c whichever
    nodes carry it: each total is K times the chain's contact length
    (eq. 11; within 1 % of the tip's depth) to 1e-6, and the spread shaft's equals the line's
    on the same mesh to 1e-5; the forces are
    split by the nodes' lumped volumes (their shares sum to 1)."""
    K = 50.0
    over = QUIET + ["tissue.E=1e9", "tissue.c=0", f"friction.K={K}", "needle.depth0=-0.0003",
                    "motion.t_insert=0.2", "motion.t_hold=0", "motion.t_retract=0", "motion.t_rest=0",
                    "time.dt=0.002", "time.t_end=0.1", "mesh.h=0.004", "mesh.h_path=0.0005"]
    if dim == 2:
        over += ["mesh.width=0.03", "mesh.height=0.02", "mesh.x_contact=0.013", "needle.angle_deg=70"]
    else:
        over += [o for o in BOX3D if o.startswith(("mesh.", "needle.radius"))] + ["needle.tilt_deg=20"]
    totals = {}
    for shaft in ("line", "radius"):
        sim = Simulation.from_scene(sc.load(None, over + [f"needle.shaft={shaft}"]))
        rows = run_rows(sim)
        depth = max(sim.needle.depth(sim.dyn.t), 0.0)
        l_c = rows[-1]["regions_length"]  # eq. 11 on the chain: the same in both
        assert abs(l_c - depth) <= 0.01 * depth, (l_c, depth)
        totals[shaft] = rows[-1]["friction_total"]
        assert abs(totals[shaft] - K * l_c) <= 1e-6 * K * l_c, (shaft, totals[shaft], K * l_c)
        if shaft == "radius":
            fr = sim.lcm.friction
            np.testing.assert_allclose(fr.forces / fr.forces.sum(), sim.lcm.nodes.shares, rtol=1e-9)
            vol = lumped_volumes(sim.lcm.band.topo.cells, sim.lcm.band.X)[sim.lcm.nodes.blocks]
            np.testing.assert_allclose(sim.lcm.nodes.shares, vol / vol.sum(), rtol=1e-12)
    # the contact lengths differ by the two tissues' deformations (~1e-6 of l_c)
    assert abs(totals["radius"] - totals["line"]) <= 1e-5 * totals["line"]


#: A cylinder of radius 10 mm and height 12 mm (h = 4 mm), a vertical needle of radius
#: 0.5 mm on its axis, the path at 0.5 mm: 0.3 s in at 13 mm/s from 0.1 mm above (3.8 mm
#: deep), 0.1 s held, 0.1 s out.
TUBE = QUIET + ["mesh.width=0.01", "mesh.height=0.012", "needle.radius=0.0005", "needle.depth0=-0.0001",
                "motion.t_insert=0.3", "motion.t_hold=0.1", "motion.t_retract=0.1", "motion.t_rest=0",
                "time.t_end=0.5", "time.dt=0.002"]


@pytest.mark.slow
def test_3d_tube_shaft_against_the_axisymmetric_twin():
    """The cylinder with needle.shaft = 'radius' has the tube: the shaft's candidates are
    exactly the band nodes at the distance a from the axis (to 1e-12 a, from the band's
    coordinates), all around it (no azimuthal gap over 90°) and along it from the top to
    past the tip's deepest point (no axial gap over 2 h_path); and the needle force stays
    within 2 % of the axisymmetric twin's (the surface r = a held) over insert-hold-retract,
    where the nodes within the radius (no tube) are 3.3 % off."""
    hp = 0.5e-3
    sim = Simulation.from_scene(sc.load("paper3d_cylinder.toml", TUBE + ["mesh.h=0.004", f"mesh.h_path={hp}",
                                                                       "needle.shaft=radius"]))
    band, nodes, a = sim.lcm.band, sim.lcm.nodes, sim.needle.radius
    rel = band.X - sim.needle.origin
    along = rel @ sim.needle.n
    across = rel - np.outer(along, sim.needle.n)
    offset = np.linalg.norm(across, axis=1)
    on = np.flatnonzero(np.abs(offset - a) <= 1e-12 * a)
    np.testing.assert_array_equal(nodes.candidates, on)
    assert len(on) >= 60, len(on)
    phi = np.sort(np.arctan2(across[on, 1], across[on, 0]))
    assert np.diff(np.concatenate([phi, phi[:1] + 2 * np.pi])).max() <= 0.5 * np.pi
    z = np.sort(along[on])
    deepest = sim.needle.max_depth
    assert z[0] <= 1e-12 and z[-1] >= deepest and np.diff(z[z <= deepest + hp]).max() <= 2 * hp, z
    F3 = np.array([r["needle_force"] for r in run_rows(sim)])
    twin = Simulation.from_scene(sc.load("paper_axisym.toml", TUBE + ["mesh.h=0.002", f"mesh.h_path={hp / 2}"]))
    FA = np.array([r["needle_force"] for r in run_rows(twin)])
    dev = np.abs(F3 - FA).max() / np.abs(F3).max()
    assert dev <= 0.02, dev


def test_lumped_volumes_sum_to_the_mesh():
    """The lumped volumes of a 2D band sum to its cells' area, each cell's a third to each
    vertex (written out here for one cell)."""
    X = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0], [2.0, 3.0]])
    cells = np.array([[0, 1, 2], [1, 3, 2]])
    vol = lumped_volumes(cells, X)
    a0 = 0.5 * 2.0 * 1.0  # the right triangle (0, 0), (2, 0), (0, 1)
    a1 = 0.5 * abs((2.0 - 2.0) * (1.0 - 0.0) - (3.0 - 0.0) * (0.0 - 2.0))  # (2, 0), (2, 3), (0, 1): 3
    np.testing.assert_allclose(vol, [a0 / 3, (a0 + a1) / 3, (a0 + a1) / 3, a1 / 3], rtol=1e-15)
    assert abs(vol.sum() - (a0 + a1)) <= 1e-15


def test_lumped_areas_of_triangles_in_3d():
    """Triangles in 3D (a tube's facets): a third of each one's area to each vertex, the
    areas written out here (|e1 x e2| / 2 of a right triangle in a tilted plane and of a
    skew one)."""
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 2.0, 2.0], [1.0, 1.0, 5.0]])
    tri = np.array([[0, 1, 2], [1, 3, 2]])
    a0 = 0.5 * 3.0 * np.sqrt(8.0)  # legs 3 and 2 sqrt(2), at right angles
    e1, e2 = X[3] - X[1], X[2] - X[1]  # (-2, 1, 5), (-3, 2, 2): cross (-8, -11, -1)
    a1 = 0.5 * np.sqrt(64.0 + 121.0 + 1.0)
    np.testing.assert_allclose(0.5 * np.linalg.norm(np.cross(e1, e2)), a1, rtol=1e-15)
    vol = lumped_volumes(tri, X)
    np.testing.assert_allclose(vol, [a0 / 3, (a0 + a1) / 3, (a0 + a1) / 3, a1 / 3], rtol=1e-14)


#: A 2 mm needle at 80° to +x into a 60 x 40 mm block, 0.6 s at 13 mm/s (the tip 7.3 mm
#: deep), h = 4 mm: h_path = r, r/2, r/4 resolve the radius at 2D cost.
THICK2D = QUIET + ["needle.radius=0.002", "mesh.width=0.06", "mesh.height=0.04", "mesh.x_contact=0.027",
                   "mesh.h=0.004", "needle.angle_deg=80", "needle.depth0=-0.0005", "motion.t_insert=0.8",
                   "motion.t_hold=0", "motion.t_retract=0", "motion.t_rest=0", "time.dt=0.002", "time.t_end=0.6"]


@pytest.mark.slow
def test_2d_spread_shaft_force_against_the_mesh():
    """The needle force at t = 0.2 .. 0.6 s for h_path = r, r/2, r/4: with the shaft on the
    radius every change is <= 0.2 % (the bar's last change: <= 0.5 %) and their mean <= 0.3
    of the line shaft's on the same meshes, which drifts by >= 0.25 % a halving. (The
    radius' changes, 0.03-0.13 %, do not fall at a clean order: docs/design.md.)"""
    times = (0.2, 0.3, 0.4, 0.5, 0.6)
    change = {}
    for shaft in ("radius", "line"):
        F = []
        for hp in (2e-3, 1e-3, 0.5e-3):
            rows = run_rows(Simulation.from_scene(sc.load(None, THICK2D + [f"mesh.h_path={hp}",
                                                                          f"needle.shaft={shaft}"])))
            F.append([rows[int(round(t / 0.002)) - 1]["needle_force"] for t in times])
        F = np.array(F)
        change[shaft] = np.abs(np.diff(F, axis=0)) / np.abs(F[1:])
    assert change["radius"].max() <= 2e-3, change["radius"]
    assert change["line"].min() >= 2.5e-3, change["line"]
    assert change["radius"].mean() <= 0.3 * change["line"].mean(), change


@pytest.mark.parametrize("over, words", [
    (["needle.shaft=tube"], ["needle.shaft", "'line' or 'radius'"]),
    (["needle.shaft=radius"], ["mesh.h", "needle.radius", "<="]),
    (["needle.shaft=radius", "mesh.h_path=0.001"], ["mesh.h_path = 0.001", "needle.radius = 0.0005"]),
    (["needle.shaft=radius", "mesh.dim=3", "mesh.h_path=0.001"], ["mesh.h_path = 0.001", "needle.radius"]),
    (["needle.shaft=radius", "mesh.h_path=0.0005", "needle.model=beam"], ["needle.shaft", "rigid"]),
    (["needle.shaft=radius", "mesh.h_path=0.0005", "layers.depths=[0.01]", "layers.K=[40, 60]"],
     ["needle.shaft", "layers.K"]),
])
def test_bad_shaft_key_is_one_line(over, words):
    with pytest.raises(sc.SceneError) as e:
        sc.load(None, over)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_cylinder_takes_a_path_coarser_than_the_radius():
    """The cylinder's tube puts the shaft's nodes on r = a at any h_path: 2 a is accepted
    there (the box refuses it, above)."""
    s = sc.load("paper3d_cylinder.toml", ["needle.shaft=radius", "mesh.h_path=0.001"])
    assert s.mesh.h_path == 0.001 and s.needle.shaft == "radius"


def test_axisymmetric_refuses_the_spread_shaft():
    with pytest.raises(sc.SceneError, match=r"needle\.shaft") as e:
        sc.load("paper_axisym.toml", ["needle.shaft=radius"])
    assert "\n" not in str(e.value)

"""The contact length of the axisymmetric chain, and the phantom's force as a function of
needle.depth0 (docs/design.md, "A 7-key fit in minutes": "The mesh that moved with depth0,
and the contact length").

- ``lcm.contact_length = "axial"`` shares the tip's axial depth below N_C over the regions
  by their axial spans: against the closed form on a zigzag chain written out here, and on
  the phantom's own chain after the puncture (the sum to 1e-12 of the depth below N_C,
  which eq. 11's lengths exceed there);
- the axisymmetric mesh does not move with needle.depth0 of a tip starting above the
  surface (the fit's table motion meshes the block of the scene's phases), so the force
  is a smooth function of depth0 over nearby values.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from needle_dolfinx import scene as sc
from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.lcm.friction_loads import FrictionLoads
from needle_dolfinx.simulation import Simulation
from needle_dolfinx.simulation.builder import axisym_geometry

SCENE = "phantom_axisym.toml"


def _zigzag_chain():
    """Three regions along the axis n = (0, -1) from N_C at (0, 0): ends at the depths 0 ->
    1.0 -> 0.6 -> 2.0 (the second region runs back up) and across it at x = 0, 0.3, 0, -0.4,
    each end an edge point of two nodes with weights (0.25, 0.75) or (0.5, 0.5), the last
    the tip."""
    depths, across = [0.0, 1.0, 0.6, 2.0], [0.0, 0.3, 0.0, -0.4]
    X, nodes, weights = [], np.zeros((3, 2, 3), dtype=np.int32), np.zeros((3, 2, 3))
    w_of = [(0.25, 0.75), (0.5, 0.5), (0.25, 0.75), (0.5, 0.5)]
    for dep, c, (wa, wb) in zip(depths, across, w_of):
        # wa (c - 0.3) + wb x_b = c: x_b = c + 0.3 wa / wb
        X += [[c - 0.3, -dep], [c + 0.3 * wa / wb, -dep]]
    for r in range(3):
        for e in range(2):
            p = r + e  # end e of region r is crossing p
            nodes[r, e, :2] = (2 * p, 2 * p + 1)
            nodes[r, e, 2] = 2 * p  # a third node of weight 0
            weights[r, e, :2] = w_of[p]
    return np.array(X), nodes, weights, depths


@pytest.mark.parametrize("kind", ["regions", "axial"])
def test_lengths_on_a_zigzag_chain_against_the_closed_form(kind):
    X, nodes, weights, depths = _zigzag_chain()
    shift = np.array([0.0, -0.05])  # the whole chain moved 0.05 down: no length changes
    u = np.tile(shift, len(X))
    chain = type("Chain", (), {"nodes": nodes, "weights": weights, "__len__": lambda self: 3})()
    needle = SimpleNamespace(n=np.array([0.0, -1.0]), speed=lambda t: 0.0)
    fr = FrictionLoads(chain, needle, None, X, SimpleNamespace(u=u, v=np.zeros_like(u)), None)
    fr.contact_length = kind
    got = fr.segment_lengths()
    spans = [1.0, 0.4, 1.4]  # along the axis: |1.0 - 0|, |0.6 - 1.0|, |2.0 - 0.6|
    if kind == "regions":  # eq. 11: the ends' distances, whose sum exceeds the depth 2.0
        want = [np.hypot(1.0, 0.3), np.hypot(0.4, 0.3), np.hypot(1.4, 0.4)]
    else:  # the depth 2.0 below N_C shared by the spans (the offsets across do not count)
        want = [2.0 * s / 2.8 for s in spans]
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


def test_the_axisymmetric_mesh_does_not_move_with_depth0():
    # a table of the phases' corners starting above the surface meshes the phases' block
    s = sc.load(SCENE)
    mo = s.motion
    phases = axisym_geometry(s).path_depth
    assert phases == pytest.approx(1.2 * mo.speed * mo.t_insert, rel=1e-15)
    ends = [0.0, mo.t_insert, mo.t_insert + mo.t_hold, mo.t_insert + mo.t_hold + mo.t_retract]
    disp = [0.0, mo.speed * mo.t_insert, mo.speed * mo.t_insert, 0.0]
    for depth0 in (-0.002, -0.002 * (1 + 1e-3), -0.0031):
        table = TableMotion(ends, disp, offset=depth0)
        assert axisym_geometry(s, table).path_depth == phases, depth0


def _run(t_end: float, depth0: float = -0.002) -> Simulation:
    """The phantom to t_end driven as a fit drives it: a table of the stage's displacement
    (the scene's phases' corners, 25 mm in, held, out) from needle.depth0."""
    s = sc.load(SCENE, [f"needle.depth0={depth0!r}", f"time.t_end={t_end!r}"])
    mo = s.motion
    top = mo.speed * mo.t_insert
    ends = [0.0, mo.t_insert, mo.t_insert + mo.t_hold, mo.t_insert + mo.t_hold + mo.t_retract]
    return Simulation.from_scene(s, motion=TableMotion(ends, [0.0, top, top, 0.0], offset=depth0))


def test_the_axial_contact_length_is_the_depth_below_n_c_after_the_puncture():
    sim = _run(4.7)  # the puncture at ~4.1 s, then 0.6 s of the zigzag chain
    fr, chain, needle = sim.friction, sim.chain, sim.needle
    assert fr.contact_length == "axial"  # the scene's
    n, o, nc = needle.n, needle.origin, chain.nc_block
    checked, excess = 0, 0.0
    for _ in range(sim.n_steps):
        x_nc = sim.current_coordinates()[nc].copy()  # u_n, where the step takes l_k
        sim.step()
        if len(chain) < 5:
            continue
        below = needle.depth(sim.dyn.t) - (x_nc - o) @ n  # the tip's depth below N_C
        assert below > 0.0
        assert abs(fr.lengths.sum() - below) <= 1e-12 * below, (sim.dyn.t, fr.lengths.sum(), below)
        assert np.all(fr.lengths >= 0.0)
        fr.contact_length = "regions"  # eq. 11 on the same chain and state
        excess = max(excess, fr.segment_lengths().sum() / fr.lengths.sum() - 1.0)
        fr.contact_length = "axial"
        checked += 1
    assert checked > 20
    assert excess > 0.05, excess  # the zigzag: eq. 11's lengths exceed the depth there


def test_the_phantoms_force_is_smooth_in_depth0():
    # nearby depth0 of a tip above the surface: one mesh, one puncture step, so the needle
    # force's second differences in depth0 are small against the first (a mesh remade for
    # each depth0 had 1896 dofs against 1902 at k = 1180: a jump 9 times the trend at 1.2 s)
    times = (1.2, 2.0, 3.5, 4.5)
    F, tp = [], []
    for k in range(1176, 1184):
        sim = _run(4.6, -0.002057 * (1 + k * 1e-5))
        rows = []
        sim.run(on_step=rows.append)
        t = np.array([r["t"] for r in rows])
        F.append([rows[int(np.argmin(abs(t - x)))]["needle_force"] for x in times])
        tp.append(t[int(np.argmax([r["punctured"] for r in rows]))])
    F = np.array(F)
    d1, d2 = np.diff(F, axis=0), np.diff(F, 2, axis=0)
    for i, x in enumerate(times):
        assert np.all(np.abs(d2[:, i]) <= 0.05 * np.abs(d1[:, i]).min()), (x, d1[:, i], d2[:, i])
    assert len(set(tp)) == 1, tp  # one puncture step over the range


def test_the_axial_length_needs_a_rigid_needle():
    with pytest.raises(sc.SceneError, match=r"^lcm\.contact_length = 'axial': needs needle\.model = 'rigid'"):
        sc.load("flexible.toml", ['lcm.contact_length="axial"'])
    with pytest.raises(sc.SceneError, match=r"lcm\.contact_length"):
        sc.load(SCENE, ['lcm.contact_length="along"'])
    assert sc.load("paper.toml").lcm.contact_length == "regions"  # eq. 11 by default

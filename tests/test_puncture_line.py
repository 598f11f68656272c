"""A blunt tip's puncture: the shaft on the needle line after it, and the force at it.

- Before the puncture the footprint holds its nodes along the axis only, so N_C slides
  sideways under an oblique or off-centre push (here 0.03-0.6 mm). The chain starts from
  N_C's position at the puncture; its first points are then held on the needle line, so
  that after the puncture every crossing point (N_C's displaced position read from u, and
  ``constraint_residual``) is within 1e-12 m of the line, at tilts 0, 15 and 52° on the
  asymmetric box, and the energy ledger still closes (the pull is the needle's work).
- The force at the puncture step is within one step's increment of the threshold,
  F_{k-1} < F_p <= F_k, in 2D and 3D at the paper's 13 mm/s; that F_k exceeds F_p by far
  there is Kelvin-Voigt's viscous jump at the first touch: at a constant speed v the
  indentation force is k (δ + τ v) with τ = c/E (a line fitted to a held indentation:
  its intercept over its slope is τ v to 2 %), 0.4-0.9 N at 13 mm/s on these blocks.
"""
from __future__ import annotations

import numpy as np
import pytest

from asym import asym_block, asym_box, contact_point, scene_axis
from needle_dolfinx import Simulation


def _run(scene):
    sim = Simulation.from_scene(scene)
    rows, off = [], []
    o, n = contact_point(scene), scene_axis(scene)
    dim = len(o)
    X = sim.V.tabulate_dof_coordinates()[:, :dim]
    nc = int(np.argmin(np.linalg.norm(X - o, axis=1)))
    assert np.linalg.norm(X[nc] - o) < 1e-12

    def each(row):
        rows.append(row)
        r = X[nc] + sim.dyn.u.x.array[dim * nc:dim * nc + dim] - o
        off.append(float(np.linalg.norm(r - (r @ n) * n)))  # N_C's distance from the needle line

    sim.run(on_step=each)
    R = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}
    return sim, R, np.array(off)


@pytest.mark.parametrize("tilt", [0.0, 15.0, 52.0])
def test_3d_puncture_leaves_the_shaft_on_the_needle_line(tilt):
    scene = asym_box(needle={"tilt_deg": tilt, "radius": 2.5e-3}, tissue={"E": 5e3, "c": 500.0},
                     puncture={"force": 0.03}, friction={"K": 30.0},
                     motion={"speed": 0.013, "t_insert": 0.45, "t_hold": 0.1, "t_retract": 0.1},
                     time={"t_end": 0.65, "dt": 2.5e-3})
    sim, R, off = _run(scene)
    k = int(np.flatnonzero(R["punctured"] > 0)[0])
    inside = np.flatnonzero(R["n_regions"] > 0)
    assert inside.size > 30 and inside[0] == k + 1
    assert off[k] > 1e-6, off[k]  # N_C had slid sideways before the puncture
    assert R["constraint_residual"].max() <= 1e-12, R["constraint_residual"].max()
    assert off[inside].max() <= 1e-12, off[inside].max()
    w = R["external_work"][-1]
    stored = R["kinetic_energy"][-1] + R["strain_energy"][-1] + R["dissipated_energy"][-1]
    # the pull onto the line is one violent step, whose time discretization error is the
    # ledger's: 0.2 % (15°) and 0.7 % (52°) at this Δt; without its work counted -2 % and -11 %
    assert abs(w - stored) <= 1e-2 * w, (w, stored)


def _paper_speed(scene_fn, **sections):
    return scene_fn(motion={"speed": 0.013, "t_insert": 0.45, "t_hold": 0.0, "t_retract": 0.0},
                    time={"dt": 2.5e-3, "t_end": 0.3}, **sections)


@pytest.mark.parametrize("dim", [2, 3])
def test_force_at_puncture_within_one_step_of_the_threshold(dim):
    f_p = 0.06
    kw = dict(tissue={"E": 5e3, "c": 5e3}, puncture={"force": f_p}, friction={"law": "none"})
    scene = _paper_speed(asym_block, **kw) if dim == 2 else _paper_speed(asym_box, needle={"radius": 2.5e-3}, **kw)
    _, R, _ = _run(scene)
    fc = R["contact_force"]
    k = int(np.flatnonzero(R["punctured"] > 0)[0])
    assert fc[k - 1] < f_p <= fc[k], (fc[k - 1], fc[k])
    assert fc[k] - f_p <= fc[k] - fc[k - 1]
    assert (fc[:k] < f_p).all() and (fc[k + 1:] == 0).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_indentation_force_is_kelvin_voigt_k_times_depth_plus_tau_v(dim):
    """F = k (δ + τ v) at a constant speed, τ = c/E: the jump k τ v at the first touch is
    what makes the force at a puncture at 13 mm/s exceed a small threshold in one step."""
    E, tau, v = 5e3, 1.0, 0.013
    kw = dict(tissue={"E": E, "c": tau * E}, puncture={"force": 100.0}, friction={"law": "none"})
    # 3D: a vertical axis, so that the footprint's nodes touch together (k is constant)
    scene = (_paper_speed(asym_block, **kw) if dim == 2
             else _paper_speed(asym_box, needle={"radius": 2.5e-3, "tilt_deg": 0.0}, **kw))
    _, R, _ = _run(scene)
    depth, F = R["tip_depth"], R["contact_force"]
    use = (depth > 0.3e-3) & (F > 0)  # past the first touch's few steps of ringing
    assert use.sum() > 40
    k, b = np.polyfit(depth[use], F[use], 1)
    assert k > 0 and b / (k * v) == pytest.approx(tau, rel=0.02), (k, b, b / (k * v))
    assert b > 0.05  # the viscous jump, N

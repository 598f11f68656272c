"""The needle beam's step cost (a benchmark, not a test): ``python -m benchmarks.beam_step``.

A 100 mm, 0.5 mm nitinol needle of n elements, 40 mm of it in a spring bed (k = 5e4 N/m²)
along its straight path, a 20° bevel with 20 mN of cutting force at its tip, the stage at
13 mm/s: one generalized-α step (ρ∞ = 0.9, Δt = 1 ms, the paper scene's) per call, the bed
sliding with the needle. Beside the step, in the same run, its parts: one evaluation of the
internal force and tangent, one banded LU and solve, one evaluation of the bed and the tip.
With ``--tissue`` the paper scene's tissue step is timed alternately with the beam's, so
that their ratio is measured under the same machine conditions. Medians of CPU time per
step (the other jobs on a shared machine count less) and of wall time; the load is printed
with them.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from needle_dolfinx.beam.beam2d import Beam2D
from needle_dolfinx.beam.beam3d import Beam3D
from needle_dolfinx.beam.bevel import BevelTip
from needle_dolfinx.beam.needle_beam import NeedleBeam
from needle_dolfinx.beam.section import tube
from needle_dolfinx.beam.winkler import CutPath, WinklerBed
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha


def _median_us(fn, n: int) -> float:
    """Median CPU µs of n calls."""
    t = []
    for _ in range(n):
        t0 = time.process_time()
        fn()
        t.append(time.process_time() - t0)
    return 1e6 * float(np.median(t))


def _stepper(dim: int, n_elements: int):
    """(one_step, needle, loads, iterations) of the benchmark's needle."""
    L, speed, dt, embedded = 0.1, 0.013, 1e-3, 0.04
    sec = tube(75e9, 0.5e-3, 0.0, density=6450.0)
    if dim == 2:
        beam = Beam2D(L, n_elements, sec, origin=(0.0, L - embedded), axis=(0.0, -1.0))
    else:
        beam = Beam3D(L, n_elements, sec, origin=(0.0, 0.0, L - embedded), axis=(0.0, 0.0, -1.0))
    needle = NeedleBeam(beam, GeneralizedAlpha(0.9, dt))
    entry = beam.X[0] + (L - embedded) * beam.axis
    bed = WinklerBed(CutPath.straight(entry, beam.axis, embedded), 5e4, offset=embedded - L)
    tip = BevelTip(0.02, 20.0, 30.0)
    loads = [bed, tip]
    needle.solve_static(loads)  # from equilibrium: a sudden tip load on a needle of 1.3 g/m
    needle.initialize(loads)
    iterations: list = []

    def one_step():
        t1 = needle.state.t + dt
        needle.set_base(beam.X[0] + speed * t1 * beam.axis)
        bed.offset = embedded - L - speed * t1
        iterations.append(needle.step(loads))

    return one_step, needle, loads, iterations


def against_tissue(n_elements: int = 100, steps: int = 400) -> dict:
    """The paper scene's tissue step and the 2D beam step, timed alternately (CPU µs)."""
    from benchmarks.common import paper_scene
    from needle_dolfinx.simulation import Simulation

    sim = Simulation.from_scene(paper_scene())
    one_step, _, _, iterations = _stepper(2, n_elements)
    tissue, beam, k = [], [], 0
    while len(tissue) < steps and k < sim.n_steps:
        k += 1
        t0 = time.process_time()
        solved = sim.step()
        t1 = time.process_time()
        one_step()
        t2 = time.process_time()
        if solved and len(sim.chain):  # the needle in the tissue: the LCM at work
            tissue.append(t1 - t0)
            beam.append(t2 - t1)
    ts, bs = 1e6 * float(np.median(tissue)), 1e6 * float(np.median(beam))
    return {"tissue_step_us": ts, "beam_step_us": bs, "ratio_beam_to_tissue": bs / ts,
            "steps": len(tissue), "dofs": sim.dofs, "newton_iterations": float(np.mean(iterations)),
            "flexible_steps_per_s_if_coupling_costs_a_beam_step": 1e6 / (ts + bs),
            "load_1min": os.getloadavg()[0]}


def beam_step(dim: int = 2, n_elements: int = 100, steps: int = 300, warmup: int = 20) -> dict:
    """Median CPU µs of a beam step and of its parts (see the module docstring)."""
    one_step, needle, loads, iterations = _stepper(dim, n_elements)
    beam = needle.beam
    bed, tip = loads
    for _ in range(warmup):
        one_step()
    iterations.clear()
    t0 = time.perf_counter()
    step_us = _median_us(one_step, steps)
    wall_us = 1e6 * (time.perf_counter() - t0) / steps
    q = needle.state.q
    f, K = beam.internal_force(q, tangent=True)
    k = beam.dpn
    return {"dim": dim, "n_elements": n_elements, "dofs": beam.ndof, "steps": steps,
            "step_us": step_us, "step_wall_us_mean": wall_us, "newton_iterations": float(np.mean(iterations)),
            "internal_force_and_tangent_us": _median_us(lambda: beam.internal_force(q, tangent=True), steps),
            "factor_and_solve_us": _median_us(lambda: beam.band.solve(beam.band.factor(K, k), f[k:]), steps),
            "bed_us": _median_us(lambda: bed(beam, q, 0.0, beam.band.zeros()), steps),
            "tip_us": _median_us(lambda: tip(beam, q, 0.0, beam.band.zeros()), steps),
            "load_1min": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--tissue", action="store_true", help="also time the paper scene's tissue step alternately")
    args = ap.parse_args()
    out: list = [beam_step(2, args.elements, args.steps), beam_step(3, args.elements, max(30, args.steps // 10))]
    if args.tissue:
        out.append(against_tissue(args.elements, args.steps))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

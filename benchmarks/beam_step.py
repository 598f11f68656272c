"""The needle beam's step cost (a benchmark, not a test): ``python -m benchmarks.beam_step``.

A 100 mm, 0.5 mm nitinol needle of n elements, 40 mm of it in a spring bed (k = 5e4 N/m²)
along its straight path, a 20° bevel with 20 mN of cutting force at its tip, the stage at
13 mm/s: one generalized-α step (ρ∞ = 0.9, Δt = 1 ms, the paper scene's) per call, the bed
sliding with the needle. Beside the step, in the same run, its parts: one evaluation of the
internal force and tangent, one banded LU and solve, one evaluation of the bed and the tip.
Medians over the steps; the machine's load is printed with them.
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
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(t))


def beam_step(dim: int = 2, n_elements: int = 100, steps: int = 300, warmup: int = 20) -> dict:
    """Median µs of a beam step and of its parts (see the module docstring)."""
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
    needle.solve_static(loads)  # from equilibrium: a sudden tip load on a needle of 1 g/m
    needle.initialize(loads)
    iterations = []

    def one_step():
        t1 = needle.state.t + dt
        needle.set_base(beam.X[0] + speed * t1 * beam.axis)
        bed.offset = embedded - L - speed * t1
        iterations.append(needle.step(loads))

    for _ in range(warmup):
        one_step()
    iterations.clear()
    step_us = _median_us(one_step, steps)
    q = needle.state.q
    f, K = beam.internal_force(q, tangent=True)
    k = beam.dpn
    return {"dim": dim, "n_elements": n_elements, "dofs": beam.ndof, "steps": steps,
            "step_us": step_us, "newton_iterations": float(np.mean(iterations)),
            "internal_force_and_tangent_us": _median_us(lambda: beam.internal_force(q, tangent=True), steps),
            "factor_and_solve_us": _median_us(lambda: beam.band.solve(beam.band.factor(K, k), f[k:]), steps),
            "bed_us": _median_us(lambda: bed(beam, q, 0.0, beam.band.zeros()), steps),
            "tip_us": _median_us(lambda: tip(beam, q, 0.0, beam.band.zeros()), steps),
            "load_1min": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    out = [beam_step(2, args.elements, args.steps), beam_step(3, args.elements, max(30, args.steps // 10))]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

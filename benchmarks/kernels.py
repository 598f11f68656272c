"""The nonlinear tissue's kernels alone, at a strained state of a run.

A scene runs to its t_end in a tissue model, then each compiled kernel is timed by the
least of N single calls (the least filters the other processes' preemptions on a shared
machine): the packed residual, the first residual from the committed state, the commit's
expression (the state restored after each call) and the Jacobian's assembly. Run:
``python -m benchmarks.kernels SCENE MODEL [KEY=VALUE ...] [--reps 400]``, e.g.
``paper.toml ogden time.t_end=1.0``; compare code versions in alternating processes.
"""
from __future__ import annotations

import argparse
import json
import os
import time

from needle_dolfinx import compat
from needle_dolfinx.scene import load
from needle_dolfinx.simulation import Simulation

_MODEL = {"neo-hookean": "neo-hookean", "ogden": "ogden", "vw": "veronda-westmann"}


def least(fn, reps: int) -> float:
    """The least time of ``reps`` single calls of ``fn`` after one warm-up call, ms."""
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def kernels(scene: str, model: str, sets: list[str], reps: int = 400) -> dict:
    """Per-kernel least times (ms) after running ``scene`` in ``model`` to its t_end."""
    sc = load(scene, [f'tissue.model="{_MODEL[model]}"', "output.interval=0", "output.figures=false"] + sets)
    sim = Simulation.from_scene(sc)
    sim.run()
    d, tissue = sim.dyn, sim.dyn.tissue
    topo = d.V.mesh.topology
    out = {"scene": scene, "model": model, "sets": sets, "cells": topo.index_map(topo.dim).size_local}
    d._Fp.refresh()
    out["residual_ms"] = least(lambda: d._Fp.assemble_into(d._r), reps)
    if d._F_start is not None:
        out["start_ms"] = least(lambda: compat.assemble_vector_into(d._r, d._F_start), reps)
    if hasattr(tissue, "_commit_expr"):
        if "step" not in tissue._commit_expr:
            tissue.commit(d.kin)
        fill, _ = tissue._commit_expr["step"]
        fns = [tissue._P, tissue._S, *tissue._Q, tissue._psi]
        saved = [f.x.array.copy() for f in fns]

        def commit() -> None:
            fill()
            for f, s in zip(fns, saved):
                f.x.array[:] = s
        out["commit_ms"] = least(commit, reps)
    out["jacobian_ms"] = least(lambda: compat.assemble_matrix_into(d.A, d._J, d.bcs), max(reps // 10, 3))
    out["load"] = os.getloadavg()
    return out


def main() -> None:
    compat.silence_jit()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("model", choices=sorted(_MODEL))
    ap.add_argument("sets", nargs="*")
    ap.add_argument("--reps", type=int, default=400)
    a = ap.parse_args()
    print(json.dumps(kernels(a.scene, a.model, a.sets, a.reps)))


if __name__ == "__main__":
    main()

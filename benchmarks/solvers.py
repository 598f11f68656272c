"""Factorization and solve times of the effective matrix per solver kind and size."""
from __future__ import annotations

import time

import numpy as np

from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx import compat
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import KINDS, factorized_solver
from needle_dolfinx.physics.tissue import KelvinVoigt


def solver_table(hs=(4e-3, 2e-3, 1e-3, 0.5e-3), repeats: int = 50) -> list[dict]:
    """For each h and kind: dofs, factorization time, median solve time, residual."""
    out = []
    for h in hs:
        tm = build_tissue_mesh(BlockGeometry(h=h))
        V = compat.vector_space(tm.mesh)
        dyn = TissueDynamics(V, KelvinVoigt(), tm.facet_tags.find(TAGS["bottom"]),
                             GeneralizedAlpha(0.9, 1e-3))
        b = dyn.A.createVecRight()
        b.array[:] = np.random.default_rng(1).standard_normal(b.array.size)
        x, r = b.duplicate(), b.duplicate()
        for kind in KINDS:
            t0 = time.perf_counter()
            ksp = factorized_solver(dyn.A, kind, prefix=f"bench_{kind.replace('-', '_')}_")
            t_fact = time.perf_counter() - t0
            ksp.solve(b, x)
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                ksp.solve(b, x)
                ts.append(time.perf_counter() - t0)
            dyn.A.mult(x, r)
            r.axpy(-1.0, b)
            out.append({"h": h, "dofs": b.getSize(), "kind": kind, "factor_s": t_fact,
                        "solve_s": float(np.median(ts)), "relative_residual": r.norm() / b.norm()})
            ksp.destroy()
    return out

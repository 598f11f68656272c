"""Mesh dependence of the pre-puncture indentation force (the blunt needle's footprint).

The footprint's nodes held at the tip's depth along the axis, the bottom fixed: the
static reaction on the simulator's meshes (a plain DOLFINx solve; the simulator's contact
reproduces it to 1e-14 after a quasi-static hold, tests/test_needle_force.py). A 2D rigid
flat punch on an elastic block converges as the footprint is resolved; a point contact
(the footprint one node, N_C) does not: its force falls like 1/log(1/h) as h -> 0.

    .venv/bin/python -m benchmarks.indentation
"""
from __future__ import annotations

import numpy as np
import ufl
from mpi4py import MPI
from petsc4py import PETSc

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx import scene as sc
from needle_dolfinx.simulation.builder import block_geometry, build_mesh
from needle_dolfinx.geometry.tissue_mesh import TAGS

__all__ = ["indentation_force"]


def indentation_force(h_path: float, radius: float, depth: float = 1e-3, h: float = 4e-3,
                      comm=MPI.COMM_WORLD) -> tuple[float, int]:
    """The axial force (N) to hold the footprint |x - x_C| <= radius (N_C at least) at
    ``depth`` below the surface, and the number of footprint nodes."""
    scene = sc.load("puncture.toml", [f"mesh.h={h}", f"mesh.h_path={h_path}"])
    tm = build_mesh(scene, block_geometry(scene), comm)
    msh, t = tm.mesh, scene["tissue"]
    E, nu, th = t["E"], t["nu"], t["thickness"]
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    V = compat.vector_space(msh, 1)
    H, xc = scene["mesh"]["height"], scene["mesh"]["x_contact"]
    r = max(radius, 1e-12)

    def foot(x):
        return np.isclose(x[1], H, atol=1e-9) & (np.abs(x[0] - xc) <= r * (1 + 1e-12))

    verts = dmesh.locate_entities(msh, 0, foot)
    n_foot = msh.comm.allreduce(int(np.sum(verts < msh.topology.index_map(0).size_local)))
    ydofs = fem.locate_dofs_topological(V.sub(1), 0, verts)
    bottom = tm.facet_tags.find(TAGS["bottom"])
    zero = np.zeros(2, dtype=PETSc.ScalarType)
    bcs = [fem.dirichletbc(zero, fem.locate_dofs_topological(V, 1, bottom), V),
           fem.dirichletbc(PETSc.ScalarType(-depth), ydofs, V.sub(1))]
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)

    def sig(v):
        g = ufl.grad(v)
        return lam * ufl.tr(g) * ufl.Identity(2) + mu * (g + g.T)

    a = fem.form(th * ufl.inner(sig(u), ufl.sym(ufl.grad(w))) * ufl.dx)
    A = fem.petsc.assemble_matrix(a, bcs=bcs)
    A.assemble()
    b = fem.petsc.assemble_vector(fem.form(ufl.inner(fem.Constant(msh, zero), w) * ufl.dx))
    fem.petsc.apply_lifting(b, [a], bcs=[bcs])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    fem.petsc.set_bc(b, bcs)
    uh = fem.Function(V)
    ksp = PETSc.KSP().create(msh.comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    ksp.solve(b, uh.vector)
    uh.x.scatter_forward()
    res = fem.petsc.assemble_vector(fem.form(th * ufl.inner(sig(uh), ufl.sym(ufl.grad(w))) * ufl.dx))
    res.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    n_own = V.dofmap.index_map.size_local * 2
    f_y = msh.comm.allreduce(float(res.array[ydofs[ydofs < n_own]].sum()))
    return -f_y, n_foot


if __name__ == "__main__":
    for radius in (0.5e-3, 0.0):
        for hp in (1e-3, 0.5e-3, 0.25e-3, 0.125e-3):
            f, k = indentation_force(hp, radius)
            print(f"radius {radius * 1e3:.2f} mm  h_path {hp * 1e3:.4f} mm  nodes {k:2d}  force {f:.6f} N")

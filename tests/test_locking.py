"""Volumetric locking: P1 locks as ν -> 1/2, the P2 remedy (mesh.degree = 2) does not.

Thick-walled cylinder under internal pressure p in plane strain (Lamé's solution):
u_r(r) = (1 + ν) p a² / (E (b² - a²)) [(1 - 2ν) r + b² / r]. A quarter annulus with
symmetry conditions, the library's Kelvin-Voigt stiffness form, a direct solve; the error
is the relative L2 error of u over the domain.
"""
import gmsh
import numpy as np
import ufl
from mpi4py import MPI

from dolfinx import fem
import dolfinx.fem.petsc  # noqa: F401

from needle_dolfinx import compat
from needle_dolfinx.physics.tissue import KelvinVoigt

A_IN, B_OUT, P, E = 0.01, 0.03, 1e3, 20e3
compat.silence_jit()


def quarter_annulus(h: float):
    gmsh.initialize(["gmsh"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        g = gmsh.model.geo
        c = g.addPoint(0, 0, 0)
        p1, p2 = g.addPoint(A_IN, 0, 0), g.addPoint(B_OUT, 0, 0)
        p3, p4 = g.addPoint(0, B_OUT, 0), g.addPoint(0, A_IN, 0)
        lines = [g.addLine(p1, p2), g.addCircleArc(p2, c, p3), g.addLine(p3, p4), g.addCircleArc(p4, c, p1)]
        s = g.addPlaneSurface([g.addCurveLoop(lines)])
        g.synchronize()
        gmsh.model.addPhysicalGroup(2, [s], 1)
        for tag, ln in zip((1, 2, 3, 4), lines):  # 1: y = 0, 2: outer, 3: x = 0, 4: inner
            gmsh.model.addPhysicalGroup(1, [ln], tag)
        gmsh.model.mesh.generate(2)
        return compat.model_to_mesh(gmsh.model, MPI.COMM_WORLD, 0, gdim=2)
    finally:
        gmsh.finalize()


def cylinder_error(degree: int, nu: float, h: float = 2.5e-3) -> float:
    msh, _, ft = quarter_annulus(h)
    V = compat.vector_space(msh, degree)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    tissue = KelvinVoigt(E=E, nu=nu, c=0.0, nu_vis=nu, thickness=1.0)
    dx = ufl.dx(domain=msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    x = ufl.SpatialCoordinate(msh)
    r = ufl.sqrt(x[0] ** 2 + x[1] ** 2)
    L = P * ufl.inner(x / r, w) * ds(4)  # the pressure pushes the inner wall outwards
    fdim = 1
    bcs = [fem.dirichletbc(compat.ScalarType(0.0),
                           fem.locate_dofs_topological(V.sub(1), fdim, ft.find(1)), V.sub(1)),
           fem.dirichletbc(compat.ScalarType(0.0),
                           fem.locate_dofs_topological(V.sub(0), fdim, ft.find(3)), V.sub(0))]
    problem = fem.petsc.LinearProblem(tissue.stiffness(u, w, dx), L, bcs=bcs,
                                      petsc_options={"ksp_type": "preonly", "pc_type": "lu"})
    uh = problem.solve()
    k = (1 + nu) * P * A_IN ** 2 / (E * (B_OUT ** 2 - A_IN ** 2))
    ur = k * ((1 - 2 * nu) * r + B_OUT ** 2 / r)
    exact = ur * x / r
    err = fem.assemble_scalar(fem.form(ufl.inner(uh - exact, uh - exact) * dx))
    ref = fem.assemble_scalar(fem.form(ufl.inner(exact, exact) * dx))
    return float(np.sqrt(err / ref))


def test_p1_locks_and_p2_does_not():
    nus = (0.3, 0.49, 0.4999)
    e1 = {nu: cylinder_error(1, nu) for nu in nus}
    e2 = {nu: cylinder_error(2, nu) for nu in nus}
    # P1: 2.8 % at ν = 0.3, then locked: 26 % at 0.49, 85 % at 0.4999 (measured)
    assert e1[0.3] < 0.05, e1
    assert e1[0.49] > 5 * e1[0.3] and e1[0.4999] > 0.5, e1
    # P2 on the same mesh: 0.7-0.8 % at every ν (the straight-sided arcs' error)
    assert max(e2.values()) < 0.015 and e2[0.4999] < 1.3 * e2[0.3], e2

"""CG + GAMG gets the rigid-body modes of the tissue as its near null space, in 2D and 3D.

The modes must be what the unconstrained stiffness K does not resist: K z = 0 for the
translations and the rotations (2D: 2 + 1, 3D: 3 + 3; checked on K assembled here),
orthonormal, and attached to the matrix the iterative solver works on. Through the 3D
builder (``solver.kind = "cg-gamg"``) a needle run must give the direct solver's results to
the CG tolerance, and the six modes must save GAMG iterations against its default (the
three translations a block size of 3 implies).
"""
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_box import BoxGeometry, build_tissue_box
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import rigid_body_modes
from needle_dolfinx.physics.tissue import KelvinVoigt
from needle_dolfinx.scene import from_dict
from needle_dolfinx.simulation import Simulation


def stiffness_and_coords(msh):
    V = compat.vector_space(msh)
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    K = compat.assemble_matrix(fem.form(KelvinVoigt().stiffness(u, w, ufl.dx)))
    bs = V.dofmap.index_map_bs
    return K, V.tabulate_dof_coordinates()[:V.dofmap.index_map.size_local, :bs]


def check_kernel(K, coords, count):
    ns = rigid_body_modes(K, coords)
    vecs = ns.getVecs()
    assert len(vecs) == count
    G = np.array([[a.dot(b) for b in vecs] for a in vecs])
    np.testing.assert_allclose(G, np.eye(count), atol=1e-12)
    y = K.createVecLeft()
    for z in vecs:
        K.mult(z, y)
        assert y.norm() <= 1e-10 * K.norm(), y.norm() / K.norm()
    # a deformation mode is resisted: the check can tell
    dim = coords.shape[1]
    z = K.createVecRight()
    z.array[0::dim] = coords[:, 0]
    K.mult(z, y)
    assert y.norm() > 1e-3 * K.norm() * z.norm()


def test_rigid_body_modes_are_the_kernel_of_K(coarse_block):
    check_kernel(*stiffness_and_coords(coarse_block.mesh), count=3)


@pytest.fixture(scope="module")
def coarse_box():
    return build_tissue_box(BoxGeometry(width=0.04, depth=0.04, height=0.04, h=0.01), comm=MPI.COMM_SELF)


def test_rigid_body_modes_are_the_kernel_of_K_3d(coarse_box):
    """Three translations and three rotations ω × x, none of them resisted by K."""
    check_kernel(*stiffness_and_coords(coarse_box.mesh), count=6)


def test_rigid_body_modes_refuse_a_mismatched_layout(coarse_box):
    K, coords = stiffness_and_coords(coarse_box.mesh)
    with pytest.raises(ValueError, match="do not match"):
        rigid_body_modes(K, coords[:, :2])


def test_gamg_solver_has_the_near_null_space(coarse_block):
    V = compat.vector_space(coarse_block.mesh)
    dyn = TissueDynamics(V, KelvinVoigt(), coarse_block.facet_tags.find(TAGS["bottom"]),
                         GeneralizedAlpha(0.9, 1e-3), solver="cg-gamg")
    ns = dyn.ksp.getOperators()[0].getNearNullSpace()
    assert ns.handle, "no near null space on the matrix"
    assert len(ns.getVecs()) == 3


def box_scene(kind: str, **mesh):
    """A small oblique 3D needle run (40 mm cube) with the given solver kind."""
    return from_dict({
        "mesh": {"dim": 3, "width": 0.04, "depth": 0.04, "height": 0.04, "x_contact": 0.02,
                 "y_contact": 0.02, "h": 0.01, "h_path": 0.003, **mesh},
        "needle": {"depth0": -2e-3, "tilt_deg": 30.0, "azimuth_deg": 30.0},
        "motion": {"speed": 0.05, "t_insert": 0.3, "t_hold": 0.1, "t_retract": 0.3, "t_rest": 0.3},
        "time": {"dt": 5e-3, "t_end": 0.3, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
        "solver": {"kind": kind},
    })


def test_gamg_3d_run_equals_the_direct_one():
    """Every step's displacement and the force columns as the factorized solve gives them,
    to the CG tolerance (rtol 1e-10 on each step's solve)."""
    runs = {}
    for kind in ("petsc-cholesky", "cg-gamg"):
        sim = Simulation.from_scene(box_scene(kind))
        ns = sim.dyn.ksp.getOperators()[0].getNearNullSpace()
        assert (kind == "cg-gamg") == bool(ns.handle)
        if kind == "cg-gamg":
            assert len(ns.getVecs()) == 6
        rows, us = [], []
        for _ in range(sim.n_steps):
            solved = sim.step()
            if kind == "cg-gamg" and solved:
                assert sim.dyn.ksp.getConvergedReason() > 0
            rows.append(sim.observables(solved))
            us.append(sim.dyn.u.x.array.copy())
        runs[kind] = rows, np.array(us)
    (rd, ud), (ri, ui) = runs["petsc-cholesky"], runs["cg-gamg"]
    assert max(r["friction_total"] for r in rd) > 0.1  # the needle went in, with friction
    err_u = np.abs(ui - ud).max() / np.abs(ud).max()
    assert err_u < 1e-8, err_u
    for key in ("friction_total", "contact_length", "bottom_force_x", "bottom_force_y", "bottom_force_z"):
        a, b = np.array([r[key] for r in rd]), np.array([r[key] for r in ri])
        err = np.abs(a - b).max() / np.abs(a).max()
        assert err < 1e-8, (key, err)
    print(f"cg-gamg against direct: u {err_u:.2e}")


def gamg_iterations(A: PETSc.Mat, b: PETSc.Vec, near_null_space) -> int:
    """CG + GAMG iterations to rtol 1e-10 on a copy of A, with or without a near null space."""
    B = A.duplicate(copy=True)
    if near_null_space is not None:
        B.setNearNullSpace(near_null_space)
    ksp = PETSc.KSP().create(B.getComm())
    ksp.setOperators(B)
    ksp.setType("cg")
    ksp.getPC().setType("gamg")
    ksp.setTolerances(rtol=1e-10, atol=0.0, max_it=1000)
    ksp.setUp()
    x = B.createVecRight()
    ksp.solve(b, x)
    assert ksp.getConvergedReason() > 0
    return ksp.getIterationNumber()


def test_six_modes_save_gamg_iterations_3d():
    """The simulation's effective matrix (a finer uniform box, 2k dofs) under a uniform
    downward load: GAMG with the six rigid-body modes against GAMG's default (measured
    13 against 19 iterations)."""
    sim = Simulation.from_scene(box_scene("cg-gamg", h=0.005, h_path=0.0))
    A = sim.dyn.ksp.getOperators()[0]
    V = sim.V
    coords = V.tabulate_dof_coordinates()[:V.dofmap.index_map.size_local, :3]
    b = A.createVecLeft()
    b.array[2::3] = -1.0
    for d in range(3):
        b.array[3 * sim.dyn.fixed_blocks + d] = 0.0
    with_modes = gamg_iterations(A, b, rigid_body_modes(A, coords))
    without = gamg_iterations(A, b, None)
    print(f"GAMG iterations: {with_modes} with the six modes, {without} without")
    assert with_modes <= 0.8 * without, (with_modes, without)

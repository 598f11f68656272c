"""CG + GAMG gets the rigid-body modes of the block as its near null space.

The modes must be what the unconstrained stiffness K does not resist: K z = 0 for the two
translations and the rotation (checked on K assembled here), orthonormal, and attached to
the matrix the iterative solver factorizes.
"""
import numpy as np
import ufl
from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.solvers import rigid_body_modes
from needle_dolfinx.physics.tissue import KelvinVoigt


def test_rigid_body_modes_are_the_kernel_of_K(coarse_block):
    V = compat.vector_space(coarse_block.mesh)
    tissue = KelvinVoigt()
    u, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    K = compat.assemble_matrix(fem.form(tissue.stiffness(u, w, ufl.dx)))
    coords = V.tabulate_dof_coordinates()[:V.dofmap.index_map.size_local, :2]
    ns = rigid_body_modes(K, coords)
    vecs = ns.getVecs()
    assert len(vecs) == 3
    G = np.array([[a.dot(b) for b in vecs] for a in vecs])
    np.testing.assert_allclose(G, np.eye(3), atol=1e-12)
    y = K.createVecLeft()
    for z in vecs:
        K.mult(z, y)
        assert y.norm() <= 1e-10 * K.norm(), y.norm() / K.norm()
    # a deformation mode is resisted: the check can tell
    z = K.createVecRight()
    z.array[0::2] = coords[:, 0]
    K.mult(z, y)
    assert y.norm() > 1e-3 * K.norm() * z.norm()


def test_gamg_solver_has_the_near_null_space(coarse_block):
    V = compat.vector_space(coarse_block.mesh)
    dyn = TissueDynamics(V, KelvinVoigt(), coarse_block.facet_tags.find(TAGS["bottom"]),
                         GeneralizedAlpha(0.9, 1e-3), solver="cg-gamg")
    ns = dyn.ksp.getOperators()[0].getNearNullSpace()
    assert ns.handle, "no near null space on the matrix"
    assert len(ns.getVecs()) == 3

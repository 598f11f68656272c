"""The quadrature rule of the nonlinear forms' constitutive integrals.

UFL estimates the degree of ln, exp, divisions and powers as if they were polynomials of
growing degree (the neo-Hookean residual, axisymmetric P1: 21, ~100 points a triangle), so
every form states its rule: one point where F is constant per cell (P1, planar and 3D),
degree 2k otherwise (axisymmetric u_r/r, P2). The expected degrees are written out here;
the second test measures the rule's error on a smooth axisymmetric field against a
degree-12 rule, falling with the mesh.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem, mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics import forms
from needle_dolfinx.physics.hyperelastic import Ogden, VerondaWestmann
from needle_dolfinx.physics.neo_hookean import NeoHookean

compat.silence_jit()

MODELS = {"neo-hookean": NeoHookean, "ogden": Ogden, "veronda-westmann": VerondaWestmann}
#: (plane, cells, Lagrange degree) -> the degree every constitutive integral must state
EXPECTED = {("strain", "triangle", 1): 0, ("axisymmetric", "triangle", 1): 2,
            ("strain", "triangle", 2): 4, ("axisymmetric", "triangle", 2): 4,
            ("strain", "tetrahedron", 1): 0}


def _space(cells: str, degree: int):
    if cells == "triangle":
        msh = dmesh.create_unit_square(MPI.COMM_SELF, 3, 2)
    else:
        msh = dmesh.create_unit_cube(MPI.COMM_SELF, 2, 1, 1)
    return compat.vector_space(msh, degree)


def _kinematics(V, mode: str = "step"):
    fns = [fem.Function(V) for _ in range(4)]
    return forms.StepKinematics(V.mesh, *fns, GeneralizedAlpha(0.9, 1e-3), mode)


@pytest.mark.parametrize("model", sorted(MODELS))
@pytest.mark.parametrize("setting", sorted(EXPECTED))
def test_constitutive_integrals_state_their_rule(model, setting):
    plane, cells, degree = setting
    V = _space(cells, degree)
    tissue = MODELS[model](plane=plane)
    forms.attach(tissue, V)
    kin = _kinematics(V)
    w = ufl.TestFunction(V)
    dx = ufl.dx(domain=V.mesh)
    integrands = {"internal force": forms.internal_force(tissue, kin, w, dx),
                  "stored energy": forms.stored_energy(tissue, kin.u_new, dx)}
    for name, form in integrands.items():
        for itg in form.integrals():
            assert itg.metadata().get("quadrature_degree") == EXPECTED[setting], (model, setting, name,
                                                                                 itg.metadata())


def _nh_axisymmetric_force(n: int, rule_degree: int | None) -> np.ndarray:
    """The neo-Hookean internal force (static) at u_r = a r², u_z = b r z on an n x n
    half-plane of 20 x 20 mm at r >= 2 mm; ``rule_degree`` None: the form's own rule."""
    msh = dmesh.create_rectangle(MPI.COMM_SELF, [np.array([0.002, 0.0]), np.array([0.022, 0.02])], [n, n],
                                 dmesh.CellType.triangle)
    V = compat.vector_space(msh, 1)
    u = fem.Function(V)
    u.interpolate(lambda x: np.vstack([4.0 * x[0] ** 2, 3.0 * x[0] * x[1]]))
    tissue = NeoHookean(E=20e3, nu=0.45, plane="axisymmetric")
    forms.attach(tissue, V)
    zeros = [fem.Function(V) for _ in range(3)]
    kin = forms.StepKinematics(msh, u, *zeros, GeneralizedAlpha(0.9, 1e-3), "static")
    form = forms.internal_force(tissue, kin, ufl.TestFunction(V), ufl.dx(domain=msh))
    if rule_degree is not None:
        form = ufl.Form([itg.reconstruct(metadata={"quadrature_degree": rule_degree}) for itg in form.integrals()])
    return compat.assemble_vector(fem.form(form)).array.copy()


def test_the_axisymmetric_rule_error_falls_with_the_mesh():
    """|f(degree 2) - f(degree 12)| / max|f| on meshes of 8 and 16 cells a side: small and
    falling at least fourfold (measured 1.6e-5 and 1.3e-6)."""
    errors = []
    for n in (8, 16):
        own, fine = _nh_axisymmetric_force(n, None), _nh_axisymmetric_force(n, 12)
        errors.append(np.abs(own - fine).max() / np.abs(fine).max())
    print("rule error", errors)
    assert errors[0] < 1e-4
    assert errors[1] < errors[0] / 4.0

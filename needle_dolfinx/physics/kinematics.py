"""The kinematic setting of a tissue form: plane strain, plane stress, axisymmetric or 3D.

H(u) (K1) with the hoop term u_r/r axisymmetric, ε = sym H, F = I + H, the measure weight
(b, 2πr, 1) and the spaces of internal variables. More in docs/design.md, "Module notes",
`needle_dolfinx.physics.kinematics`.
"""
from __future__ import annotations

import math

import numpy as np
import ufl
from ufl.algorithms import extract_arguments, extract_coefficients
from ufl.domain import extract_unique_domain
from dolfinx import fem, mesh as dmesh
from mpi4py import MPI

from needle_dolfinx import compat

__all__ = ["PLANES", "setting", "is_axisymmetric", "check_plane", "radius", "grad", "strain",
           "deformation_gradient", "embed", "weight", "axis_dofs", "constitutive_degree",
           "constitutive_rule", "InternalSpace"]

#: The 2D hypotheses a form's ``plane`` may name (a 3-component displacement ignores it).
PLANES = ("strain", "stress", "axisymmetric")


def check_plane(plane: str, allowed: tuple = PLANES, who: str = "a tissue form") -> None:
    """Raise ValueError unless ``plane`` is one of ``allowed``."""
    if plane not in allowed:
        raise ValueError(f"{who}: plane must be one of {', '.join(repr(p) for p in allowed)}, not {plane!r}")


def setting(field, plane: str) -> str:
    """"3d" for a 3-component field, else ``plane`` ("strain", "stress", "axisymmetric")."""
    return "3d" if field.ufl_shape[0] == 3 else plane


def is_axisymmetric(field, plane: str) -> bool:
    """True for a 2-component field under the axisymmetric hypothesis."""
    return field.ufl_shape[0] == 2 and plane == "axisymmetric"


def radius(field):
    """r = x[0] on the mesh of ``field`` (a UFL argument, Function or expression of them)."""
    return ufl.SpatialCoordinate(extract_unique_domain(field))[0]


def grad(u, plane: str = "strain"):
    """The displacement gradient H(u) of the setting: ∇u (planar, 3D) or (K1)."""
    if not is_axisymmetric(u, plane):
        return ufl.grad(u)
    r = radius(u)
    g = ufl.grad(u)
    return ufl.as_tensor([[g[0, 0], 0.0, g[0, 1]],
                          [0.0, u[0] / r, 0.0],
                          [g[1, 0], 0.0, g[1, 1]]])


def strain(u, plane: str = "strain"):
    """Small strain ε(u) = sym H(u): 2 × 2 planar, 3 × 3 axisymmetric and 3D."""
    return ufl.sym(grad(u, plane))


def deformation_gradient(u, plane: str = "strain"):
    """F = I + H(u): 2 × 2 planar (plane strain: F_33 = 1 implied), 3 × 3 otherwise."""
    H = grad(u, plane)
    return ufl.Identity(H.ufl_shape[0]) + H


def embed(T, fill: float = 0.0):
    """A 2 × 2 in-plane tensor as the 3 × 3 one of plane strain (T_33 = fill); 3 × 3 as is.

    Use ``fill = 1`` for F (no out-of-plane stretch), 0 for gradients and strains.
    """
    if T.ufl_shape[0] == 3:
        return T
    return ufl.as_tensor([[T[0, 0], T[0, 1], 0.0], [T[1, 0], T[1, 1], 0.0], [0.0, 0.0, fill]])


def weight(field, thickness, plane: str = "strain"):
    """The measure weight: b (planar), 2πr (axisymmetric), 1 (3D).

    Args:
        field: a UFL argument or Function of the displacement space.
        thickness: b as a form coefficient or number (planar only).
        plane: the 2D hypothesis.
    """
    if field.ufl_shape[0] == 3:
        return 1.0
    if plane == "axisymmetric":
        return 2.0 * math.pi * radius(field)
    return thickness


def axis_dofs(V, tol: float = 1e-12) -> np.ndarray:
    """The u_r dofs on the axis r = 0 (local, ghosts included), for u_r = 0 there.

    Args:
        V: the vector displacement space of an axisymmetric mesh (x[0] = r >= 0).
        tol: |r| below which a point is on the axis, relative to the mesh's extent in r.

    Returns:
        Unrolled local dof ids of component 0 (block size × block + 0), int32.
    """
    msh = V.mesh
    x = msh.geometry.x
    scale = max(float(np.abs(x[:, 0]).max(initial=0.0)), 1e-300)
    scale = msh.comm.allreduce(scale, op=MPI.MAX)
    facets = dmesh.locate_entities_boundary(msh, msh.topology.dim - 1,
                                           lambda p: np.abs(p[0]) <= tol * scale)
    dofs = fem.locate_dofs_topological(V.sub(0), msh.topology.dim - 1, facets)
    return np.asarray(dofs, dtype=np.int32)


def constitutive_degree(k: int, axisymmetric: bool) -> int | None:
    """The quadrature degree of a constitutive integrand for Lagrange degree ``k``: None
    for P1 in the planar and 3D settings (F constant per cell: one point is exact), else
    2k (axisymmetric u_r/r, or P2). UFL's estimate of ln, exp, divisions and powers is no
    rule: 21 for the neo-Hookean residual, axisymmetric P1."""
    return None if k == 1 and not axisymmetric else 2 * k


def _degree(field) -> int:
    """The Lagrange degree of a displacement field (a Function, an argument, or an
    expression of them such as u + Δu: its terminals of the field's shape)."""
    terminals = extract_arguments(field) + extract_coefficients(field)
    return max(t.ufl_element().degree() for t in terminals if t.ufl_shape == field.ufl_shape)


def _with_rule(dx: ufl.Measure, degree: int | None) -> ufl.Measure:
    """``dx`` with the quadrature rule of ``degree`` (None: one point a cell)."""
    return dx(metadata={"quadrature_degree": 0 if degree is None else degree})


def constitutive_rule(dx: ufl.Measure, field, plane: str) -> ufl.Measure:
    """``dx`` with the rule of :func:`constitutive_degree` (one point for None)."""
    return _with_rule(dx, constitutive_degree(_degree(field), is_axisymmetric(field, plane)))


class InternalSpace:
    """Where a form keeps its internal variables of one tensor shape, and how it reads them.

    The strain of P1 on simplices is constant per cell in the planar and 3D settings: a DG0
    space holds it exactly, under any quadrature rule. Otherwise (axisymmetric, where u_r/r
    varies in a cell, or P2) the variables live at the points of a quadrature rule of
    ``degree`` (default 2 × the displacement's degree), and every integral that reads them
    uses that rule (:meth:`measure`).

    Args:
        V: the displacement space.
        shape: the variables' tensor shape, e.g. (3, 3).
        plane: the 2D hypothesis (ignored in 3D).
        degree: quadrature degree (None: 2 × the displacement's degree).

    Attributes:
        space: the function space.
        degree: the quadrature degree, or None for DG0.
    """

    def __init__(self, V, shape: tuple, plane: str, degree: int | None = None) -> None:
        msh = V.mesh
        rule = constitutive_degree(V.ufl_element().degree(), plane == "axisymmetric" and V.num_sub_spaces == 2)
        if rule is None:
            self.degree: int | None = None
            self.space = fem.FunctionSpace(msh, ufl.TensorElement("DG", msh.ufl_cell(), 0, shape=shape))
            self._points = self.space.element.interpolation_points()
        else:
            self.degree = rule if degree is None else int(degree)
            self.space = compat.quadrature_space(msh, shape, self.degree)
            self._points = compat.quadrature_points(msh, self.degree)

    def function(self, name: str = "") -> fem.Function:
        """A new (zero) Function of the space."""
        return fem.Function(self.space, name=name)

    def measure(self, dx: ufl.Measure) -> ufl.Measure:
        """``dx`` with the quadrature rule of the variables (``dx`` itself for DG0)."""
        if self.degree is None:
            return dx
        return dx(metadata={"quadrature_degree": self.degree})

    def rule(self, dx: ufl.Measure) -> ufl.Measure:
        """``dx`` with the quadrature rule of the variables' points, for integrands that are
        not polynomials (UFL's degree estimate of exp, acos, powers runs to hundreds of
        points): one point per cell for DG0 (a P1 integrand constant per cell), else
        :meth:`measure`."""
        return _with_rule(dx, self.degree)

    def expression(self, expr) -> fem.Expression:
        """A compiled expression at the variables' points."""
        return fem.Expression(expr, self._points)

    def fill(self, fn: fem.Function, expr: fem.Expression) -> None:
        """fn ← expr at the variables' points (ghost cells included)."""
        compat.interpolate_expression(fn, expr)

    def scalar_function(self, name: str = "") -> fem.Function:
        """A scalar Function at the same points (DG0, or the quadrature rule)."""
        msh = self.space.mesh
        el = (ufl.FiniteElement("DG", msh.ufl_cell(), 0) if self.degree is None else
              ufl.FiniteElement("Quadrature", msh.ufl_cell(), self.degree, quad_scheme="default"))
        return fem.Function(fem.FunctionSpace(msh, el), name=name)

    def filler(self, fns, exprs) -> compat.PointwiseFill:
        """fns ← exprs (tensors of the space's shape or scalars, in order), compiled as one
        expression for this CPU: calling the result evaluates them once for all, ghosts
        included."""
        comps = []
        for e in exprs:
            comps += [e[i, j] for i in range(e.ufl_shape[0]) for j in range(e.ufl_shape[1])] if e.ufl_shape else [e]
        return compat.PointwiseFill(fns, compat.native_expression(ufl.as_vector(comps), self._points))

    def weights(self, weight) -> np.ndarray:
        """∫ weight φ_i dx for each point-wise dof i: the quadrature weights of the rule
        (:meth:`rule`), times |det J| and ``weight``; zero on ghost cells, so that
        ``weights @ values`` is the local part of the integral of a point-wise field."""
        v = ufl.TestFunction(self.scalar_function().function_space)
        dx = self.rule(ufl.dx(domain=self.space.mesh))
        return compat.assemble_vector(fem.form(weight * v * dx)).array.copy()

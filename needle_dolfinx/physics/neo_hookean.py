"""Compressible neo-Hookean tissue with Kelvin-Voigt viscosity, for large deformations.

Near the needle the tissue is strained far beyond the small-strain range of eqs. 3-4.
This form keeps the paper's parameters (E, ν for the elastic part, c, ν_vis for the
viscous one, eq. 3) but measures deformation exactly. With F = I + ∇u (2D, plane strain:
F_33 = 1), J = det F and C = FᵀF, the stored energy per unit reference volume is

    ψ(F) = μ/2 (tr C + 1 - 3) - μ ln J + λ/2 (ln J)²,                      (N1)

(Ogden's compressible neo-Hookean; λ, μ the Lamé pair of (E, ν), eq. 3), whose first
Piola-Kirchhoff stress P = ∂ψ/∂F = μ (F - F⁻ᵀ) + λ ln J F⁻ᵀ is taken by UFL's
differentiation. The viscous stress is Kelvin-Voigt's in the current configuration,
objective under rotations:

    σ_v = λ_v tr d I + 2 μ_v d,  d = sym(Ḟ F⁻¹),  P_v = J σ_v F⁻ᵀ,            (N2)

(λ_v, μ_v the Lamé pair of (c, ν_vis)). For |∇u| → 0, (N1)-(N2) reduce to eq. 4:
P → σ(u; λ, μ) + σ(u̇; λ_v, μ_v). The weak form is ∫ b (P + P_v) : ∇w dX at the
generalized-α level (u_{n+1-α_f}, v_{n+1-α_f}); nonlinear, so the step is solved by
Newton with the exact Jacobian (``ufl.derivative``).

Uniaxial stretch with free sides (plane strain, F = diag(λ_x, λ_y)): σ-free sides give
P_xx = μ(λ_x - 1/λ_x) + λ ln(λ_x λ_y)/λ_x = 0 and the nominal stress
P_yy = μ(λ_y - 1/λ_y) + λ ln(λ_x λ_y)/λ_y (:func:`uniaxial_plane_strain`).

Settings (:mod:`needle_dolfinx.physics.kinematics`): plane strain, axisymmetric (F 3 × 3
with F_θθ = 1 + u_r/r, weight 2πr) and 3D. Plane stress is not offered: it needs the
out-of-plane stretch from σ_33 = 0 per point.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl

from needle_dolfinx.physics import kinematics
from needle_dolfinx.physics.forms import Coefficients, StepKinematics, deformation_gradient
from needle_dolfinx.physics.tissue import ViscoelasticParameters, lame


@dataclass
class NeoHookean(Coefficients, ViscoelasticParameters):
    """Compressible neo-Hookean elasticity (N1) with spatial Kelvin-Voigt viscosity (N2).

    Parameters as :class:`~needle_dolfinx.physics.tissue.ViscoelasticParameters`:
    (E, ν) give (λ, μ) by eq. 3, (c, ν_vis) give (λ_v, μ_v); plane strain or
    axisymmetric in 2D, the full F in 3D (no thickness).
    """

    linear: bool = False

    def __post_init__(self) -> None:
        kinematics.check_plane(self.plane, ("strain", "axisymmetric"), who="NeoHookean")

    def energy_density(self, F, field):
        """ψ(F) of (N1); coefficients on field's mesh.

        In plane strain F is the in-plane part (F_33 = 1, so tr C gains 1); axisymmetric
        and in 3D it is the full deformation gradient.
        """
        lam, mu = lame(self.coef(field, "E"), self.coef(field, "nu"))
        J = ufl.det(F)
        Ic = ufl.tr(F.T * F) + (1.0 if F.ufl_shape[0] == 2 else 0.0)
        return 0.5 * mu * (Ic - 3.0) - mu * ufl.ln(J) + 0.5 * lam * ufl.ln(J) ** 2

    def piola(self, F, field):
        """P = ∂ψ/∂F, by UFL differentiation of (N1)."""
        F = ufl.variable(F)
        return ufl.diff(self.energy_density(F, field), F)

    def viscous_piola(self, F, v, field):
        """P_v = J σ_v F⁻ᵀ of (N2), with Ḟ = H(v) (∇v, or (K1) axisymmetric)."""
        lam_v, mu_v = lame(self.coef(field, "c"), self.coef(field, "nu_vis"))
        Finv = ufl.inv(F)
        d = ufl.sym(kinematics.grad(v, self.plane) * Finv)
        sig = lam_v * ufl.tr(d) * ufl.Identity(F.ufl_shape[0]) + 2.0 * mu_v * d
        return ufl.det(F) * sig * Finv.T

    def internal_force(self, kin: StepKinematics, w, dx):
        F = deformation_gradient(kin.u_alpha, self.plane)
        P = self.piola(F, w)
        if kin.mode != "static":
            P = P + self.viscous_piola(F, kin.v_alpha, w)
        return self.weight_of(w) * ufl.inner(P, kinematics.grad(w, self.plane)) * dx

    def mass(self, a, w, dx):
        return self.weight_of(w) * self.coef(w, "rho") * ufl.inner(a, w) * dx

    def stored_energy(self, u, dx):
        return self.weight_of(u) * self.energy_density(deformation_gradient(u, self.plane), u) * dx


def uniaxial_plane_strain(E: float, nu: float, stretch: float) -> tuple[float, float]:
    """(λ_x, P_yy): lateral stretch and nominal stress of a free-sided uniaxial stretch λ_y.

    Solves P_xx(λ_x) = 0 by scalar Newton (independent of the FE code).
    """
    lam, mu = lame(E, nu)
    ly = stretch
    lx = 1.0
    for _ in range(100):
        g = mu * (lx - 1.0 / lx) + lam * np.log(lx * ly) / lx
        dg = mu * (1.0 + 1.0 / lx ** 2) + lam * (1.0 - np.log(lx * ly)) / lx ** 2
        step = g / dg
        lx -= step
        if abs(step) < 1e-16 * abs(lx):
            break
    P = mu * (ly - 1.0 / ly) + lam * np.log(lx * ly) / ly
    return lx, P

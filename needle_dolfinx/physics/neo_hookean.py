"""Compressible neo-Hookean tissue with Kelvin-Voigt viscosity, for large deformations.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.neo_hookean`.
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
        """P = ∂ψ/∂F of (N1) written out: μ F + (λ ln J - μ) F⁻ᵀ, F⁻ᵀ = cof F / J (one
        division; UFL's derivative of ln det F divides by J in each term)."""
        lam, mu = lame(self.coef(field, "E"), self.coef(field, "nu"))
        J = ufl.det(F)
        return mu * F + (lam * ufl.ln(J) - mu) / J * ufl.cofac(F)

    def viscous_piola(self, F, v, field):
        """P_v = J σ_v F⁻ᵀ = σ_v cof F of (N2), d = sym(Ḟ F⁻¹), F⁻¹ = (cof F)ᵀ / J, with
        Ḟ = H(v) (∇v, or (K1) axisymmetric)."""
        lam_v, mu_v = lame(self.coef(field, "c"), self.coef(field, "nu_vis"))
        cof = ufl.cofac(F)
        d = ufl.sym(kinematics.grad(v, self.plane) * cof.T) / ufl.det(F)
        sig = lam_v * ufl.tr(d) * ufl.Identity(F.ufl_shape[0]) + 2.0 * mu_v * d
        return sig * cof

    def internal_force(self, kin: StepKinematics, w, dx):
        F = deformation_gradient(kin.u_alpha, self.plane)
        P = self.piola(F, w)
        if kin.mode != "static":
            P = P + self.viscous_piola(F, kin.v_alpha, w)
        return (self.weight_of(w) * ufl.inner(P, kinematics.grad(w, self.plane))
                * kinematics.constitutive_rule(dx, w, self.plane))

    def mass(self, a, w, dx):
        return self.weight_of(w) * self.coef(w, "rho") * ufl.inner(a, w) * dx

    def stored_energy(self, u, dx):
        return (self.weight_of(u) * self.energy_density(deformation_gradient(u, self.plane), u)
                * kinematics.constitutive_rule(dx, u, self.plane))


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

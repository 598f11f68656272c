"""Saint Venant-Kirchhoff tissue with Kelvin-Voigt viscosity: a tissue form in one file.

Use it from a scene with ``tissue.model = "demos/forms/saint_venant_kirchhoff.py:SaintVenantKirchhoff"``
(see ``demos/custom_tissue.py``). With F = I + ∇u, the Green-Lagrange strain
E = ½(FᵀF - I) and its rate Ė = sym(Fᵀ∇u̇), the second Piola-Kirchhoff stress is

    S = λ tr E I + 2μ E + λ_v tr Ė I + 2μ_v Ė,

(λ, μ) and (λ_v, μ_v) the Lamé pairs of (E, ν) and (c, ν_vis) (paper eq. 3), and the weak
form ∫ b F S : ∇w dX. For small strains it is the paper's Kelvin-Voigt tissue (eq. 4).
"""
from __future__ import annotations

from dataclasses import dataclass

import ufl

from needle_dolfinx.physics.forms import Coefficients, deformation_gradient
from needle_dolfinx.physics.tissue import lame


@dataclass
class SaintVenantKirchhoff(Coefficients):
    """The [tissue] values it takes, by name; ``coef`` turns them into form coefficients."""

    E: float = 20e3
    nu: float = 0.35
    c: float = 20e3
    nu_vis: float = 0.35
    rho: float = 1000.0
    thickness: float = 0.01
    linear: bool = False  # nonlinear in u: Newton iterations in every step

    def internal_force(self, kin, w, dx):
        """Internal virtual work at the generalized-α level (u_α, v_α of the step)."""
        F = deformation_gradient(kin.u_alpha)
        I = ufl.Identity(2)
        E = 0.5 * (F.T * F - I)
        Edot = ufl.sym(F.T * ufl.grad(kin.v_alpha))
        lam, mu = lame(self.coef(w, "E"), self.coef(w, "nu"))
        lam_v, mu_v = lame(self.coef(w, "c"), self.coef(w, "nu_vis"))
        S = lam * ufl.tr(E) * I + 2 * mu * E + lam_v * ufl.tr(Edot) * I + 2 * mu_v * Edot
        return self.coef(w, "thickness") * ufl.inner(F * S, ufl.grad(w)) * dx

    def mass(self, a, w, dx):
        return self.coef(w, "thickness") * self.coef(w, "rho") * ufl.inner(a, w) * dx

    def stored_energy(self, u, dx):
        """ψ = λ/2 (tr E)² + μ E:E, for the energy bookkeeping."""
        F = deformation_gradient(u)
        E = 0.5 * (F.T * F - ufl.Identity(2))
        lam, mu = lame(self.coef(u, "E"), self.coef(u, "nu"))
        return self.coef(u, "thickness") * (0.5 * lam * ufl.tr(E) ** 2 + mu * ufl.inner(E, E)) * dx

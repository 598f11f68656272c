"""Tissue forms: Kelvin-Voigt viscoelasticity with elastic and viscous Lamé pairs (eqs. 3-4).

More in docs/design.md, "Module notes", `needle_dolfinx.physics.tissue`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import ufl
from dolfinx import fem

from needle_dolfinx.physics import kinematics


class TissueModel(Protocol):
    """What the dynamics needs from a tissue form.

    Attributes:
        linear: True when stiffness and damping are bilinear (one factorization).
        rho: mass density, kg/m^3.
        thickness: out-of-plane thickness b, m.
    """

    linear: bool
    rho: float
    thickness: float

    def stiffness(self, u, w, dx: ufl.Measure) -> ufl.Form:
        """Elastic bilinear form a_K(u, w)."""

    def damping(self, v, w, dx: ufl.Measure) -> ufl.Form:
        """Viscous bilinear form a_C(v, w)."""

    def mass(self, a, w, dx: ufl.Measure) -> ufl.Form:
        """Mass bilinear form a_M(a, w)."""


def lame(modulus: float, poisson: float) -> tuple[float, float]:
    """Lamé pair (λ, μ) of a modulus and a Poisson ratio (eq. 3).

    The same formula gives (λ_ela, μ_ela) from (E, ν) and (λ_vis, μ_vis) from (c, ν_vis).
    """
    lam = modulus * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson))
    mu = modulus / (2.0 * (1.0 + poisson))
    return lam, mu


def is_planar(field) -> bool:
    """True when ``field`` (a UFL argument or Function) is a 2-component displacement: the
    2D model, where the out-of-plane thickness and the plane assumption apply."""
    return field.ufl_shape[0] == 2


def plane_lame(lam, mu, plane: str):
    """(λ, μ) for a 2D model: plane stress eliminates σ_zz = 0, replacing λ by 2λμ/(λ + 2μ)."""
    if plane == "stress":
        den = lam + 2.0 * mu
        # a zero modulus (c = 0: no viscosity) has λ = μ = 0, so no plane-stress λ either
        lam = 0.0 if isinstance(den, (int, float)) and den == 0.0 else 2.0 * lam * mu / den
    return lam, mu


def epsilon(w, plane: str = "strain"):
    """Small strain ε(w) of the setting (:func:`needle_dolfinx.physics.kinematics.strain`):
    sym grad w in the planar and 3D settings, with the hoop strain u_r/r axisymmetric."""
    return kinematics.strain(w, plane)


def hooke(w, lam, mu, plane: str = "strain"):
    """σ = λ tr ε I + 2 μ ε of a field w in its setting."""
    eps = epsilon(w, plane)
    return lam * ufl.tr(eps) * ufl.Identity(eps.ufl_shape[0]) + 2.0 * mu * eps


@dataclass
class ViscoelasticParameters:
    """The elastic and viscous pairs of eq. 3, density and thickness, shared by the
    Kelvin-Voigt-type tissue forms (linear here, neo-Hookean in ``neo_hookean.py``).

    Attributes:
        E: elastic modulus, Pa (paper §V.A: 20 kPa).
        nu: elastic Poisson ratio ν (0.35).
        c: viscous modulus, Pa·s (20 kPa·s).
        nu_vis: viscous Poisson ratio ν_vis (0.35).
        rho: density, kg/m^3 (soft tissue ≈ water, 1000).
        thickness: out-of-plane thickness b, m; forces are per this thickness (planar 2D only).
        plane: "strain" (default), "stress" or "axisymmetric" (2D only).
    """

    E: float = 20e3
    nu: float = 0.35
    c: float = 20e3
    nu_vis: float = 0.35
    rho: float = 1000.0
    thickness: float = 0.01
    plane: str = "strain"


@dataclass
class KelvinVoigt(ViscoelasticParameters):
    """Linear Kelvin-Voigt tissue (Fig. 3, eqs. 3-4); parameters as
    :class:`ViscoelasticParameters`."""

    linear: bool = True

    def __post_init__(self) -> None:
        kinematics.check_plane(self.plane, who=type(self).__name__)

    @property
    def lame_elastic(self) -> tuple[float, float]:
        """(λ_ela, μ_ela) of eq. 3, adjusted for plane stress."""
        return plane_lame(*lame(self.E, self.nu), self.plane)

    @property
    def lame_viscous(self) -> tuple[float, float]:
        """(λ_vis, μ_vis) of eq. 3, adjusted for plane stress."""
        return plane_lame(*lame(self.c, self.nu_vis), self.plane)

    @property
    def damping_ratio(self) -> float | None:
        """κ with C = κ K when the viscous pair is proportional to the elastic one
        (ν_vis = ν gives κ = c/E), else None. Lets the dynamics skip a product."""
        if self.nu_vis == self.nu and self.E > 0:
            return self.c / self.E
        return None

    def _lame_for(self, w, modulus, poisson):
        """(λ, μ) of eq. 3 for the forms on w: adjusted for plane stress in 2D only."""
        pair = lame(modulus, poisson)
        return plane_lame(*pair, self.plane) if is_planar(w) else pair

    def _weight_for(self, w):
        """The measure weight: b (planar 2D), 2πr (axisymmetric), 1 (3D)."""
        if is_planar(w) and self.plane != "axisymmetric":
            return self._constants(w, self.thickness)[0]
        return kinematics.weight(w, None, self.plane)

    def _constants(self, w, *values):
        # Constants, not floats: UFL would drop a zero term (c = 0 leaves no damping form)
        # and every new value would compile a new kernel.
        msh = w.ufl_function_space().mesh
        return [fem.Constant(msh, np.float64(x)) for x in values]

    def stiffness(self, u, w, dx):
        b = self._weight_for(w)
        lam, mu = self._constants(w, *self._lame_for(w, self.E, self.nu))
        return b * ufl.inner(hooke(u, lam, mu, self.plane), epsilon(w, self.plane)) * dx

    def damping(self, v, w, dx):
        b = self._weight_for(w)
        lam, mu = self._constants(w, *self._lame_for(w, self.c, self.nu_vis))
        return b * ufl.inner(hooke(v, lam, mu, self.plane), epsilon(w, self.plane)) * dx

    def mass(self, a, w, dx):
        b = self._weight_for(w)
        (rho,) = self._constants(w, self.rho)
        return b * rho * ufl.inner(a, w) * dx

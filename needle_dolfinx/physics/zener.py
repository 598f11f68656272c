"""Standard linear solid (Zener): a spring in parallel with a Maxwell arm, so tissue relaxes.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.zener`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import ufl

from needle_dolfinx.physics import kinematics
from needle_dolfinx.physics.forms import Coefficients, StepKinematics
from needle_dolfinx.physics.tissue import epsilon, is_planar, lame, plane_lame


def _hooke(eps, lam, mu):
    """σ = λ tr ε I + 2 μ ε for a strain tensor."""
    return lam * ufl.tr(eps) * ufl.Identity(eps.ufl_shape[0]) + 2.0 * mu * eps


@dataclass
class Zener(Coefficients):
    """Standard linear solid with the Maxwell arm's viscous strain as internal variable.

    Attributes:
        E: equilibrium (long-time) modulus E_∞, Pa.
        nu: Poisson ratio of the equilibrium spring.
        E1: modulus of the Maxwell arm's spring E_1, Pa (instantaneous E_0 = E + E1).
        tau: relaxation time τ = η_1/E_1 of the Maxwell arm, s.
        nu1: Poisson ratio of the Maxwell arm (None: = nu, so that (Z4) holds uniaxially).
        rho: density, kg/m^3.
        thickness: out-of-plane thickness b, m (planar 2D only).
        plane: "strain", "stress" or "axisymmetric" (2D only; a 3D displacement space is
            the continuum).
    """

    E: float = 20e3
    nu: float = 0.35
    E1: float = 20e3
    tau: float = 1.0
    nu1: float | None = None
    rho: float = 1000.0
    thickness: float = 0.01
    plane: str = "strain"
    linear: bool = True

    def __post_init__(self) -> None:
        kinematics.check_plane(self.plane, who="Zener")
        self.eps_v: Any = None  # tensor Function, created by attach()

    def lame_equilibrium(self, field):
        """(λ_∞, μ_∞) of (E, ν) as form coefficients on the mesh of ``field``."""
        pair = lame(self.coef(field, "E"), self.coef(field, "nu"))
        return plane_lame(*pair, self.plane) if is_planar(field) else pair

    def lame_arm(self, field):
        """(λ_1, μ_1) of (E_1, ν_1) as form coefficients on the mesh of ``field``."""
        nu1 = self.coef(field, "nu" if self.nu1 is None else "nu1")
        pair = lame(self.coef(field, "E1"), nu1)
        return plane_lame(*pair, self.plane) if is_planar(field) else pair

    # -- internal variable ------------------------------------------------------------
    def attach(self, V) -> None:
        """Create ε_v (zero: the tissue starts relaxed) on V's mesh: DG0 tensors, or at the
        quadrature points axisymmetric."""
        if V.ufl_element().degree() != 1:
            raise ValueError("Zener stores ε_v per cell (DG0): exact for P1 displacements only")
        n = epsilon(ufl.TrialFunction(V), self.plane).ufl_shape[0]
        self._T = kinematics.InternalSpace(V, (n, n), self.plane)
        self.eps_v = self._T.function("eps_v")
        self._eps_new = self._T.function()
        self._commit_expr: dict[str, Any] = {}

    def _decay(self, dt):
        """(e^{-x}, g) of (Z5), x = Δt/τ."""
        x = dt / self.coef(self.eps_v, "tau")
        ex = ufl.exp(-x)
        return ex, (1.0 - ex) / x

    def arm_strain_new(self, kin: StepKinematics):
        """e_{n+1} of (Z5) as a UFL expression of the step."""
        ex, g = self._decay(kin.dt)
        eps_n = epsilon(kin.u_old, self.plane)
        return ex * (eps_n - self.eps_v) + g * (epsilon(kin.u_new, self.plane) - eps_n)

    def stress(self, kin: StepKinematics):
        """σ at the level the balance needs: σ_{n+1-α_f} (step), σ_∞(u) (static), σ_n (state)."""
        lam, mu = self.lame_equilibrium(kin.u_old)
        lam1, mu1 = self.lame_arm(kin.u_old)
        if kin.mode == "static":
            return _hooke(epsilon(kin.u_new, self.plane), lam, mu)  # fully relaxed: ε_v = ε
        eps_n = epsilon(kin.u_old, self.plane)
        sig_n = _hooke(eps_n, lam, mu) + _hooke(eps_n - self.eps_v, lam1, mu1)
        if kin.mode == "state":
            return sig_n
        sig_1 = _hooke(epsilon(kin.u_new, self.plane), lam, mu) + _hooke(self.arm_strain_new(kin), lam1, mu1)
        return (1.0 - kin.alpha_f) * sig_1 + kin.alpha_f * sig_n

    # -- the form ---------------------------------------------------------------------
    def internal_force(self, kin: StepKinematics, w, dx):
        return (self.weight_of(w) * ufl.inner(self.stress(kin), epsilon(w, self.plane))
                * self._T.measure(dx))

    def mass(self, a, w, dx):
        return self.weight_of(w) * self.coef(w, "rho") * ufl.inner(a, w) * dx

    def stored_energy(self, u, dx):
        lam, mu = self.lame_equilibrium(u)
        lam1, mu1 = self.lame_arm(u)
        eps = epsilon(u, self.plane)
        e = eps - self.eps_v
        return 0.5 * self.weight_of(u) * (ufl.inner(_hooke(eps, lam, mu), eps)
                                          + ufl.inner(_hooke(e, lam1, mu1), e)) * self._T.measure(dx)

    def commit(self, kin: StepKinematics) -> None:
        """ε_v ← ε_{n+1} - e_{n+1} (step, (Z5)) or ε_v ← ε (static: relaxed)."""
        if kin.mode not in self._commit_expr:
            eps = epsilon(kin.u_new, self.plane)
            expr = eps if kin.mode == "static" else eps - self.arm_strain_new(kin)
            self._commit_expr[kin.mode] = self._T.expression(expr)
        # Into a scratch Function first: the expression reads ε_v itself.
        self._T.fill(self._eps_new, self._commit_expr[kin.mode])
        self.eps_v.x.array[:] = self._eps_new.x.array
        self.eps_v.x.scatter_forward()

    def relaxation_modulus(self, t: np.ndarray) -> np.ndarray:
        """E(t) = E_∞ + E_1 e^{-t/τ} (uniaxial, (Z3)), for float parameters."""
        return self.E + self.E1 * np.exp(-np.asarray(t) / self.tau)

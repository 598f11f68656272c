"""Generalized-α time stepping (Chung & Hulbert 1993) for M a + C v + K u = f.

More in docs/design.md, "Module notes", `needle_dolfinx.numerics.generalized_alpha`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GeneralizedAlpha:
    """Chung-Hulbert generalized-α parameters and update formulas.

    Attributes:
        rho_inf: spectral radius at infinite time step, in [0, 1].
        dt: time step Δt, s.
    """

    rho_inf: float
    dt: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.rho_inf <= 1.0:
            raise ValueError(f"rho_inf must be in [0, 1], got {self.rho_inf}")
        if not self.dt > 0.0:
            raise ValueError(f"dt must be > 0, got {self.dt}")

    @property
    def alpha_m(self) -> float:
        return (2.0 * self.rho_inf - 1.0) / (self.rho_inf + 1.0)

    @property
    def alpha_f(self) -> float:
        return self.rho_inf / (self.rho_inf + 1.0)

    @property
    def gamma(self) -> float:
        return 0.5 - self.alpha_m + self.alpha_f

    @property
    def beta(self) -> float:
        return 0.25 * (1.0 - self.alpha_m + self.alpha_f) ** 2

    @property
    def matrix_coefficients(self) -> tuple[float, float, float]:
        """(c_M, c_C, c_K) of the effective matrix A = c_M M + c_C C + c_K K."""
        b, g, dt = self.beta, self.gamma, self.dt
        return ((1.0 - self.alpha_m) / (b * dt * dt),
                (1.0 - self.alpha_f) * g / (b * dt),
                1.0 - self.alpha_f)

    def t_alpha(self, t_n: float) -> float:
        """Time t_{n+1-α_f} at which loads are evaluated."""
        return t_n + (1.0 - self.alpha_f) * self.dt

    def known_parts(self, v, a):
        """(x_M, x_C): the parts of a_{n+1-α_m} and v_{n+1-α_f} known at t_n."""
        am, af, b, g, dt = self.alpha_m, self.alpha_f, self.beta, self.gamma, self.dt
        c0 = 1.0 / (b * dt * dt)
        x_m = (1.0 - am) * (-c0 * dt * v - (0.5 / b - 1.0) * a) + am * a
        x_c = (1.0 - af) * ((1.0 - g / b) * v + dt * (1.0 - 0.5 * g / b) * a) + af * v
        return x_m, x_c

    def update(self, du, v, a, coefficients=None):
        """Newmark updates: (v_{n+1}, a_{n+1}) from the increment Δu and (v_n, a_n).

        Args:
            du, v, a: numbers, arrays or UFL expressions.
            coefficients: (β, γ, Δt) to use in place of the scheme's numbers, e.g. as
                ``fem.Constant`` in a UFL form (:class:`needle_dolfinx.physics.forms.StepKinematics`).
        """
        b, g, dt = coefficients if coefficients is not None else (self.beta, self.gamma, self.dt)
        a_new = du / (b * dt * dt) - v / (b * dt) - (0.5 / b - 1.0) * a
        v_new = v + dt * ((1.0 - g) * a + g * a_new)
        return v_new, a_new

    def mid(self, new, old, alpha):
        """x_{n+1-α} = (1 - α) x_{n+1} + α x_n."""
        return (1.0 - alpha) * new + alpha * old

    def amplification_matrix(self, omega: float, zeta: float = 0.0) -> np.ndarray:
        """Amplification matrix of one step for the mode ü + 2ζω u̇ + ω² u = 0.

        Built column by column by stepping the unit states (u, v, a) through the same
        formulas as the FE dynamics, so it checks the formulas, not a transcription.
        """
        m, c, k = 1.0, 2.0 * zeta * omega, omega * omega
        cm, cc, ck = self.matrix_coefficients
        cols = []
        for state in np.eye(3):
            u, v, a = state
            x_m, x_c = self.known_parts(v, a)
            du = (-m * x_m - c * x_c - k * u) / (cm * m + cc * c + ck * k)
            v1, a1 = self.update(du, v, a)
            cols.append([u + du, v1, a1])
        return np.array(cols).T

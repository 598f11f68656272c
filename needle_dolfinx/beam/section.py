"""Stiffness and inertia of the needle's cross-section, per unit length (SI).

A tube of outer diameter D and inner diameter d: A = π (D² - d²)/4, I = π (D⁴ - d⁴)/64,
J = 2 I, G J = E I / (1 + ν).
"""
from __future__ import annotations

import math

__all__ = ["BeamSection", "tube"]


class BeamSection:
    """A beam's cross-section.

    The local axes are x along the beam, y = e_2 (the section's reference normal) and
    z = e_3 = x × y; ``EI_z`` bends the beam in its x-y plane (deflection along e_2), ``EI_y``
    in its x-z plane. 2D uses ``EI`` (= ``EI_z``).

    Args:
        EA: axial stiffness, N.
        EI_z: bending stiffness for deflection along e_2, N m².
        EI_y: bending stiffness for deflection along e_3, N m² (None: ``EI_z``).
        GJ: torsional stiffness, N m² (None: ``EI_z``/1.3, a round bar with ν = 0.3).
        rho_A: mass per unit length, kg/m.
        rho_I: rotary inertia per unit length about a lateral axis, kg m (ρ I).

    Note:
        Raises ValueError unless EA, EI_z, EI_y and GJ are > 0 and rho_A, rho_I >= 0.
    """

    def __init__(self, EA: float, EI_z: float, EI_y: float | None = None, GJ: float | None = None,
                 rho_A: float = 0.0, rho_I: float = 0.0) -> None:
        self.EA, self.EI_z = float(EA), float(EI_z)
        self.EI_y = self.EI_z if EI_y is None else float(EI_y)
        self.GJ = self.EI_z / 1.3 if GJ is None else float(GJ)
        self.rho_A, self.rho_I = float(rho_A), float(rho_I)
        #: the outer diameter, m, when known (:func:`tube`)
        self.diameter: float | None = None
        for name, v in (("EA", self.EA), ("EI_z", self.EI_z), ("EI_y", self.EI_y), ("GJ", self.GJ)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"BeamSection: {name} must be > 0, got {v}")
        for name, v in (("rho_A", self.rho_A), ("rho_I", self.rho_I)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"BeamSection: {name} must be >= 0, got {v}")

    def __repr__(self) -> str:
        return (f"BeamSection(EA={self.EA!r}, EI_z={self.EI_z!r}, EI_y={self.EI_y!r}, GJ={self.GJ!r}, "
                f"rho_A={self.rho_A!r}, rho_I={self.rho_I!r})")

    @property
    def EI(self) -> float:
        """The bending stiffness of a 2D beam (``EI_z``), N m²."""
        return self.EI_z


def tube(youngs_modulus: float, outer_diameter: float, inner_diameter: float = 0.0,
         density: float = 0.0, poisson: float = 0.3, EI: float | None = None) -> BeamSection:
    """The section of a needle: a tube (a rod when ``inner_diameter`` is 0).

    Args:
        youngs_modulus: E, Pa.
        outer_diameter: D, m.
        inner_diameter: d, m, in [0, D).
        density: ρ, kg/m³ (0: a massless beam, statics only).
        poisson: ν, for G = E / (2 (1 + ν)).
        EI: the bending stiffness, N m², in place of E I (EA and GJ keep E's).

    Returns:
        The section.

    Note:
        Raises ValueError unless 0 <= d < D and E > 0.
    """
    E, D, d = float(youngs_modulus), float(outer_diameter), float(inner_diameter)
    if not (E > 0.0 and D > 0.0 and 0.0 <= d < D):
        raise ValueError(f"tube: need youngs_modulus > 0 and 0 <= inner_diameter < outer_diameter, "
                         f"got {E}, {D}, {d}")
    A = math.pi * (D * D - d * d) / 4.0
    I = math.pi * (D ** 4 - d ** 4) / 64.0
    ei = E * I if EI is None else float(EI)
    section = BeamSection(EA=E * A, EI_z=ei, EI_y=ei, GJ=E * I / (1.0 + poisson),
                          rho_A=density * A, rho_I=density * I)
    section.diameter = D
    return section

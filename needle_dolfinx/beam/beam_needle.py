"""The flexible needle as the simulation holds it: a beam whose base the stage carries.

The beam's dofs q are measured in the frame the stage moves along the rigid needle's axis,
x(s, t) = X(s) + (d(t) - d(0)) n + w(s, q), so a stiff beam moves exactly as the rigid needle
does (docs/design.md, "Module notes").
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from needle_dolfinx.beam.beam2d import Beam2D
from needle_dolfinx.beam.beam3d import Beam3D
from needle_dolfinx.beam.bevel import BevelTip
from needle_dolfinx.beam.needle_beam import NeedleBeam
from needle_dolfinx.beam.section import BeamSection
from needle_dolfinx.beam.winkler import CutPath, WinklerBed
from needle_dolfinx.geometry.needle import Motion, MotionPhase, Needle, axis_normals
from needle_dolfinx.geometry.tip_shape import TipShape
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha

__all__ = ["BeamNeedle", "GUIDE_WAVES"]

#: The guide's modulus puts this many of the needle's wavelengths 1/β = (4 EI/k)^{1/4} in it:
#: it holds the needle sideways, and the stiffness it adds to a stretch of needle sliding
#: through its end each step stays small against the needle's own (a stiffer sleeve made
#: the needle's matrices of one step a poor start for the next).
GUIDE_WAVES = 3.0


class BeamNeedle(Needle):
    """A bevel-tipped beam needle on the rigid needle's axis and motion.

    It is a :class:`~needle_dolfinx.geometry.needle.Needle` (axis, motion, radius: the stage),
    with the beam (:class:`~needle_dolfinx.beam.needle_beam.NeedleBeam`) and the bevel tip
    (:class:`~needle_dolfinx.beam.bevel.BevelTip`, its cutting force set each step).

    Args:
        origin, angle_deg, radius, motion, phases, depth0, azimuth_deg: as
            :class:`~needle_dolfinx.geometry.needle.Needle`.
        section: the needle's cross-section.
        length: L, m (the base is L behind the tip along n).
        n_elements: the beam's elements.
        scheme: the generalized-α scheme (the tissue's).
        bevel_deg: the bevel angle α, degrees (90: a symmetric tip).
        bevel_azimuth_deg: the bevel's azimuth φ_0, degrees: 2D 0 or 180 (the side of n
            rotated by +90° or the other); 3D the direction from the axis to the apex, from
            +x towards +y (:meth:`TipShape.apex_direction`), the base section's e_2.
        spin: the stage's rotation about the axis, degrees, a function of t (None: none);
            it turns the bevel's azimuth (a torsionally rigid needle).
        guide: the length of a straight sleeve on the axis above N_C that holds the needle
            sideways, m (0: none; the free needle above the tissue is a cantilever of up to
            its whole length): a spring bed of modulus 4 EI (GUIDE_WAVES/guide)^4.

    Attributes:
        beam: the :class:`NeedleBeam` (dofs in the stage's frame).
        bevel: the tip's :class:`BevelTip`.
        cutting_force: F_c of the current step, N (set by the LCM).
        deflection_direction: b, along which ``tip_deflection`` is signed: 2D the normal n
            rotated by +90°; 3D the apex's direction at the base, e_2 of its section.
    """

    def __init__(self, origin, angle_deg: float | None, section: BeamSection, length: float,
                 n_elements: int, scheme: GeneralizedAlpha, radius: float = 0.5e-3,
                 motion: Motion | None = None, phases: Sequence[MotionPhase] | None = None,
                 depth0: float = 0.0, azimuth_deg: float = 0.0, bevel_deg: float = 90.0,
                 bevel_azimuth_deg: float = 0.0, spin: Callable[[float], float] | None = None,
                 guide: float = 0.0, tol: float = 1e-10) -> None:
        super().__init__(origin, angle_deg, radius, motion, phases, depth0, azimuth_deg)
        self.length = float(length)
        D = section.diameter if section.diameter is not None else 2.0 * self.radius
        #: the bevel face's length along the needle, D cot α (at least D), m
        self.bevel_length = D * max(1.0 / math.tan(math.radians(bevel_deg)), 1.0)
        self._d0 = float(self.depth(0.0))
        tip0 = self.origin + self._d0 * self.n
        base = tip0 - self.length * self.n
        beam: Beam2D | Beam3D
        if self.dim == 2:
            beam = Beam2D(self.length, n_elements, section, origin=base, axis=self.n)
            phi0 = bevel_azimuth_deg
        else:
            # the base section's e_2 on the apex's side (the scene's azimuth, from +x towards
            # +y, as the rigid tip's), so the bevel's b = e_2 of the tip section: φ_0 = 0
            apex = TipShape("bevel", 45.0, bevel_azimuth_deg).apex_direction(self.n)
            beam = Beam3D(self.length, n_elements, section, origin=base, axis=self.n, normal=apex)
            phi0 = 0.0
        self.beam = NeedleBeam(beam, scheme, tol=tol)
        self.spin = spin
        self.cutting_force = 0.0
        # the spin turns the bevel's azimuth in 2D and 3D: the needle torsionally rigid (the
        # base's rotation through the beam's torsion would take its total rotation vectors
        # through |ψ| = 2π, where J(ψ) is singular, at every turn)
        self.bevel = BevelTip(lambda t: self.cutting_force, bevel_deg, phi0, spin=spin)
        self.guide: WinklerBed | None = None
        #: the beam's loads: the bevel and the guide
        self.loads: list = [self.bevel]
        if guide > 0.0:
            g = float(guide)
            path = CutPath.straight(self.origin - g * self.n, self.n, g)
            self.guide = WinklerBed(path, 4.0 * section.EI * (GUIDE_WAVES / g) ** 4, sigma_max=g)
            self.loads.append(self.guide)
            self.set_stage(0.0)
        if self.dim == 2:
            self.deflection_direction = self.normal.copy()
        else:
            assert isinstance(beam, Beam3D)
            self.deflection_direction = beam.R0[:, 1].copy()

    @property
    def elements(self) -> Beam2D | Beam3D:
        """The beam's elements and nodes."""
        return self.beam.beam

    def frame(self, t: float) -> np.ndarray:
        """The stage frame's translation (d(t) - d(0)) n at t, (dim,), m."""
        return (self.depth(t) - self._d0) * self.n

    def set_stage(self, t: float) -> None:
        """Prescribe the base for the step to t: zero in the frame (the spin turns the bevel,
        not the base's section); the guide's stretch of the needle (station s is s - L + d(t)
        along the axis from N_C)."""
        if self.guide is not None:
            self.guide.offset = float(self.depth(t)) + float(self.guide.sigma_max or 0.0) - self.length
        if self.dim == 3:
            self.beam.set_base(position=self.elements.X[0], rotation=np.zeros(3))

    def stations(self, q: np.ndarray, s, t: float):
        """(elements, x, t, J) of the beam's stations s at dofs q in space at time t."""
        e, x, tan, J = self.elements.stations(q, s)
        return e, x + self.frame(t), tan, J

    def advance(self, t1: float) -> float:
        """The stage's travel from the beam's time to t1, m."""
        return float(self.depth(t1) - self.depth(self.beam.state.t))

    def predicted_tip(self, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, unit tangent) of the tip at t1 had the needle slid along itself: the
        tip now plus the stage's travel along the tip's tangent, m (the chain's tip for the
        step: the configuration of now, in which the shaft points lie on the needle)."""
        st = self.beam.state
        _, x, tan, _ = self.stations(st.q, [self.length], st.t)
        return x[0] + self.advance(t1) * tan[0], tan[0]

    def tip_position(self) -> np.ndarray:
        """The tip's position at the beam's time, (dim,), m."""
        return self.beam.tip_position() + self.frame(self.beam.state.t)

    def tip_direction(self) -> np.ndarray:
        """The unit tangent at the tip, (dim,)."""
        return self.beam.tip_direction()

    def tip_deflection(self) -> float:
        """The tip's offset from the straight needle the stage holds, along b, m."""
        return self.beam.tip_deflection(self.deflection_direction)

    def tip_angle(self) -> float:
        """The tip tangent's angle from the base's axis towards b, rad."""
        return self.beam.tip_angle(self.deflection_direction)

    def centerline(self, per_element: int = 4) -> np.ndarray:
        """Points of the centerline at the beam's time, ((per_element n + 1), dim), m."""
        s = np.linspace(0.0, self.length, per_element * self.elements.n_elements + 1)
        return self.stations(self.beam.state.q, s, self.beam.state.t)[1]

    def normals_at(self, tangents: np.ndarray) -> np.ndarray:
        """The shaft rows' normals of unit tangents (m, dim): (m, dim - 1, dim)."""
        if self.dim == 2:
            return np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)[:, None, :]
        return np.stack([axis_normals(t) for t in tangents])

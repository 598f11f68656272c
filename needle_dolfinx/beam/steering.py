"""A bevel-tipped needle steered through a spring-bed tissue: the path it cuts (quasi-static).

The prototype of the coupling: a Winkler bed along the cut path, the bevel's force at the
tip, the base pushed along its axis in steps; in steady state the path is an arc of
κ = F / (EI β), β = (k / 4EI)^{1/4} (docs/design.md, "Flexible needle").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needle_dolfinx.beam.bevel import BevelTip
from needle_dolfinx.beam.needle_beam import NeedleBeam
from needle_dolfinx.beam.winkler import CutPath, WinklerBed

__all__ = ["Insertion", "insert"]


@dataclass
class Insertion:
    """The record of a steered insertion (one row a step).

    Attributes:
        travel: the stage's travel from the start, (m,), m.
        tip: the tip's positions, (m, dim), m.
        tip_deflection: the tip's offset from the straight needle along the base's normal
            (2D: the axis turned by +90°; 3D: e_2), (m,), m.
        tip_angle: the tip tangent's angle from the base axis towards that normal, (m,), rad.
        iterations: Newton iterations of each step, (m,).
        path: the cut path (the tip's positions, from the entry point).
        beam: the needle at the end.
    """

    travel: np.ndarray
    tip: np.ndarray
    tip_deflection: np.ndarray
    tip_angle: np.ndarray
    iterations: np.ndarray
    path: CutPath
    beam: NeedleBeam


def insert(needle: NeedleBeam, tip: BevelTip, modulus: float, depth: float, step: float,
           guide: float = 0.0, guide_modulus: float | None = None, speed: float = 1.0) -> Insertion:
    """Push the needle ``depth`` into the bed in steps of ``step`` (quasi-static).

    The tip starts at the tissue's surface (the entry point is the tip's reference
    position), the base at its reference position.

    Args:
        needle: the needle beam at rest (its base is moved along the beam's axis).
        tip: the bevel tip's force (called with t = travel / speed).
        modulus: the bed's k, N/m².
        depth: the stage's travel, m.
        step: Δ, m.
        guide: the length of a straight sleeve above the surface that holds the needle
            sideways as a bed of ``guide_modulus`` (default 100 k), m; without one the
            first steps' tip is a free cantilever of length L.
        speed: the stage's speed, m/s (only the tip's t depends on it).

    Returns:
        The :class:`Insertion`.
    """
    beam = needle.beam
    L, axis = beam.length, beam.axis
    normal = beam.normal
    entry = beam.X[-1]
    g = float(guide)
    path = CutPath(np.stack([entry - g * axis, entry]) if g > 0.0 else entry, direction=axis)
    bed = WinklerBed(path, modulus, sigma_min=g)
    loads: list = [bed, tip]
    if g > 0.0:
        sleeve = WinklerBed(path, 100.0 * modulus if guide_modulus is None else guide_modulus, sigma_max=g)
        loads.append(sleeve)
    n = int(round(depth / step))
    rows = np.zeros((n, beam.dim + 3))
    for k in range(1, n + 1):
        travel = k * step
        sigma_end = path.length
        bed.offset = sigma_end + step - L  # σ of station s: the needle slid by one step
        bed.sigma_max = sigma_end
        if g > 0.0:
            sleeve.offset = bed.offset
        needle.set_base(beam.X[0] + travel * axis)
        it = needle.solve_static(loads, t=travel / speed)
        x_tip = needle.tip_position()
        path.append(x_tip)
        rows[k - 1] = np.r_[x_tip, needle.tip_deflection(normal), needle.tip_angle(normal), it]
    d = beam.dim
    return Insertion(travel=step * np.arange(1, n + 1), tip=rows[:, :d], tip_deflection=rows[:, d],
                     tip_angle=rows[:, d + 1], iterations=rows[:, d + 2].astype(int), path=path, beam=needle)

"""Scenes: every parameter of a run, in SI units, read from TOML and validated up front.

A scene file has the sections below; any key left out takes the default listed here
(``needle-dolfinx run`` writes the resolved scene, every default filled in, next to its
results). Validation happens before any work is done: an unknown key, a wrong type or a
physically invalid value raises :class:`SceneError` with one line naming the key and the
allowed range.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from needle_dolfinx.geometry.tip_shape import TIPS  # light: numpy only
from needle_dolfinx.inputs.files import MAX_SCENE_BYTES, FileError, printable, read_text, shown

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"

#: ``mesh.dim`` of the axisymmetric model.
AXISYMMETRIC = "axisymmetric"


class SceneError(ValueError):
    """A bad scene: the message is one line naming the key and what is allowed."""


@dataclass(frozen=True)
class Param:
    """One scene parameter: default, type, the check on its value and what it means."""

    default: Any
    kind: type | tuple
    check: Callable[[Any], bool] | None
    allowed: str
    doc: str


@dataclass(frozen=True)
class Range:
    """The check of a number in [lo, hi] (an end open when ``lo_open``/``hi_open``), kept
    as data so that tests can draw values from the declared range, extremes included."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def __call__(self, x) -> bool:
        return ((self.lo < x) if self.lo_open else (self.lo <= x)) and ((x < self.hi) if self.hi_open
                                                                         else (x <= self.hi))


@dataclass(frozen=True)
class Choice:
    """The check of a value among ``values`` (kept as data, like :class:`Range`)."""

    values: tuple

    def __call__(self, x) -> bool:
        return x in self.values


_pos = Range(0.0, math.inf, lo_open=True)
_nonneg = Range(0.0, math.inf)


def _finite(v) -> bool:
    """A real number (not a bool) that is finite as a float (an int beyond 1.8e308 is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _numbers(x):
    return all(_finite(v) for v in x)


def _safe_name(s: str) -> bool:
    """A name that is one safe path component: 1-100 letters, digits or '._+-', not
    starting with '.' or '-' (so never '.', '..', a hidden file or an option)."""
    return (isinstance(s, str) and 0 < len(s) <= 100 and s[0] not in ".-"
            and all(ch.isalnum() or ch in "._+-" for ch in s))


def _within(lo: float, hi: float, lo_open: bool = False) -> Range:
    """A check lo <(=) x <= hi."""
    return Range(lo, hi, lo_open)


def _registry():
    from needle_dolfinx.physics import registry  # light: imports no DOLFINx
    return registry


#: The largest mesh a run accepts, cells: about 1e6 vertices, 2e6 dofs (P1), whose direct
#: factorization takes hours on two cores.
MAX_CELLS = 2.0e6
#: The smallest time step, s.
DT_MIN = 1e-9
#: The most time steps a run accepts (about 2 h at the paper scene's 1600 steps/s).
MAX_STEPS = 1.0e7
#: The smallest angle between the needle and the top surface, degrees. Measured: at 1 and
#: 2 degrees the tissue's surface, dragged by the friction, crosses the needle line (the
#: paper scene and the fast one, h = 2 and 4 mm: "needle line leaves the local mesh" at a
#: depth of 10 and 18 mm); 3 degrees runs; 5 leaves a margin for softer tissue.
ANGLE_MIN = 5.0

#: The schema: section -> key -> Param. Defaults are the paper's §V.A case where the paper
#: gives them; the others carry their reasoning in ``doc``.
SCHEMA: dict[str, dict[str, Param]] = {
    "scene": {
        "name": Param("paper", str, _safe_name,
                      "1-100 letters, digits or '._+-', not starting with '.' or '-'",
                      "name of the scene; results go to results/<name>/ by default"),
    },
    "tissue": {
        "E": Param(20e3, float, _within(1e-3, 1e15), "in [1e-3, 1e15] Pa",
                   "elastic modulus E, Pa (paper: 20 kPa)"),
        "nu": Param(0.35, float, Range(-1.0, 0.5, True, True), "in (-1, 0.5)", "Poisson ratio ν (paper: 0.35)"),
        "c": Param(20e3, float, _within(0, 1e15), "in [0, 1e15] Pa·s", "viscous modulus c, Pa·s (paper: 20 kPa·s)"),
        "nu_vis": Param(0.35, float, Range(-1.0, 0.5, True, True), "in (-1, 0.5)",
                        "viscous Poisson ratio ν_vis (paper: 0.35)"),
        "rho": Param(1000.0, float, _within(1e-3, 1e5), "in [1e-3, 1e5] kg/m^3",
                     "density, kg/m^3; not in the paper: soft tissue is close to water"),
        "thickness": Param(0.01, float, _within(1e-6, 10), "in [1e-6, 10] m",
                           "out-of-plane thickness, m; not in the paper: 10 mm, so forces are in N"),
        "plane": Param("strain", str, Choice(("strain", "stress")), "'strain' or 'stress'",
                       "2D assumption; not in the paper: plane strain, a block thick out of plane"),
        # Tissue forms: needle_dolfinx/physics/registry.py.
        "model": Param("kelvin-voigt", str, lambda s: _registry().is_model_name(s),
                       "'kelvin-voigt', 'zener', 'neo-hookean', 'ogden', 'veronda-westmann', "
                       "'mod:Class', 'f.py:Class'",
                       "tissue form: the paper's Kelvin-Voigt (eqs. 3-4); zener: standard linear solid "
                       "(E is its long-time modulus, c and nu_vis unused); neo-hookean: compressible "
                       "neo-Hookean with Kelvin-Voigt viscosity (plane strain); ogden, veronda-westmann: "
                       "strain-stiffening hyperelastic tissue with a Prony series (prony_g, prony_tau; "
                       "E, nu its long-time small-strain moduli; c, nu_vis unused; plane strain)"),
        "E1": Param(20e3, float, _within(0, 1e15), "in [0, 1e15] Pa",
                    "zener only: modulus E_1 of the Maxwell arm's spring, Pa (instantaneous modulus "
                    "E + E1); not in the paper"),
        "tau": Param(1.0, float, _within(1e-9, 1e6), "in [1e-9, 1e6] s",
                     "zener only: relaxation time τ = η_1/E_1 of the Maxwell arm, s; not in the paper"),
        "ogden_alpha": Param(6.0, float, Range(-50.0, 50.0), "in [-50, 50], |α| >= 0.1",
                             "ogden only: the exponent α of Ψ = 2μ/α² Σ(λ̄^α - 1) (dimensionless; 2 is "
                             "neo-Hookean, larger stiffens sooner in tension); not in the paper"),
        "vw_c2": Param(5.0, float, Range(0.0, 100.0, lo_open=True), "in (0, 100]",
                       "veronda-westmann only: the exponent c2 of Ψ = μ/c2 (e^{c2 (Ī1 - 3)} - 1) - μ/2 "
                       "(Ī2 - 3) (dimensionless); not in the paper"),
        "prony_g": Param([], list, _numbers, "[] or up to 3 values in [0, 1e3], as many as prony_tau",
                         "ogden, veronda-westmann: relative moduli g_i of the Prony series (dimensionless): "
                         "a step stretch's isochoric stress relaxes as 1 + Σ g_i e^{-t/τ_i}; []: elastic"),
        "prony_tau": Param([], list, _numbers, "[] or up to 3 values in [1e-6, 1e6] s, as many as prony_g",
                           "ogden, veronda-westmann: relaxation times τ_i of the Prony series, s"),
    },
    "layers": {
        # Layered tissue: horizontal layers, top first; [] leaves a key to [tissue].
        "depths": Param([], list, _numbers, "[] or up to 6 increasing depths in (0, mesh.height) m",
                        "interfaces below the top surface, m (e.g. [0.002, 0.012]: skin 2 mm, fat "
                        "10 mm, muscle); []: one homogeneous block"),
        "names": Param([], list, lambda x: all(isinstance(v, str) for v in x), "[] or one name per layer",
                       "layer names, top first (for output)"),
        **{k: Param([], list, _numbers, "[] or one value per layer, top first",
                    f"per-layer tissue.{k}, top first; []: tissue.{k} everywhere")
           for k in ("E", "nu", "c", "nu_vis", "rho", "E1", "tau")},
        "K": Param([], list, _numbers, "[] or one value >= 0 N/m per layer",
                   "per-layer friction.K (sign and tanh laws), top first; []: friction.K everywhere"),
        "friction_scale": Param([], list, _numbers, "[] or one factor >= 0 per layer",
                                "per-layer factor on the friction law's forces (K; Karnopp's C, b, D)"),
        "puncture_force": Param([], list, _numbers, "[] or one value >= 0 N per layer",
                                "per-layer puncture.force, top first: the tip indents each layer's top "
                                "until this force (the first value is the surface's); []: puncture.force "
                                "at the surface only"),
        "cutting_force": Param([], list, _numbers, "[] or one value >= 0 N per layer",
                               "per-layer cutting.force, top first; []: cutting.force everywhere"),
    },
    "mesh": {
        "width": Param(0.08, float, _within(0, 10, True), "in (0, 10] m", "block width W, m (paper: 80 mm)"),
        "height": Param(0.08, float, _within(0, 10, True), "in (0, 10] m", "block height H, m (paper: 80 mm)"),
        "x_contact": Param(0.04, float, _nonneg, "in [0, width] m",
                           "x of the contact point N_C on the top edge, m (mid-width)"),
        "h": Param(2e-3, float, _pos, f"> 0 m, < the block size, at most {MAX_CELLS:.0e} cells",
                   "element size, m; not in the paper: 2 mm, 40 elements across the block and 13 along "
                   "the 26 mm needle path"),
        "h_path": Param(0.0, float, _nonneg, f"0 or in (0, mesh.h] m, at most {MAX_CELLS:.0e} cells",
                        "element size along the needle path, m; 0: uniform"),
        "degree": Param(1, int, Choice((1, 2)), "1 or 2",
                        "Lagrange degree; 2 remedies volumetric locking near ν = 0.5 (the LCM works on the vertices)"),
        "dim": Param(2, (int, str), Choice((2, 3, AXISYMMETRIC)), f"2, 3 or '{AXISYMMETRIC}'",
                     "2: the paper's block of triangles (x across, y up); 3: a box of tetrahedra "
                     "W x D x H (x, y across, z up), tissue.thickness and tissue.plane unused; "
                     f"'{AXISYMMETRIC}': the r-z half-plane of a cylinder of radius mesh.width (x = r, "
                     "y = z up), a vertical needle on its axis, forces the totals over the ring (N), "
                     "tissue.thickness, tissue.plane and mesh.x_contact unused"),
        "shape": Param("box", str, Choice(("box", "cylinder")), "'box' or 'cylinder'",
                       "3D only: the block: a box W x D x H, or a cylinder of radius mesh.width and "
                       "height H with N_C the centre of its top face (mesh.depth, x_contact and "
                       "y_contact unused), the 3D twin of mesh.dim = 'axisymmetric'"),
        "depth": Param(0.08, float, _pos, "> 0 m", "3D only: box depth D along y, m (80 mm, a cube)"),
        "y_contact": Param(0.04, float, _nonneg, "in [0, depth] m",
                           "3D only: y of the contact point N_C on the top face, m (mid-depth)"),
    },
    "needle": {
        "radius": Param(0.5e-3, float, _within(0, 1, True), "in (0, 1] m",
                        "needle radius r, m; not in the paper: a 1 mm needle (enters 2πr R_f only)"),
        "angle_deg": Param(90.0, float, _within(ANGLE_MIN, 180 - ANGLE_MIN),
                           f"in [{ANGLE_MIN:g}, {180 - ANGLE_MIN:g}] degrees",
                           "θ_pos, angle of the axis to +x, clockwise, 90 = vertical (2D)"),
        "tilt_deg": Param(0.0, float, Range(0.0, 90.0 - ANGLE_MIN), f"in [0, {90 - ANGLE_MIN:g}] degrees",
                          "3D only: angle θ of the axis from the downward vertical, 0 = vertical"),
        "azimuth_deg": Param(0.0, float, _within(-360.0, 360.0), "in [-360, 360] degrees",
                             "3D only: azimuth φ of the axis from +x towards +y"),
        "tip": Param("flat", str, Choice(TIPS), "'flat', 'cone' or 'bevel'",
                     "the blunt tip's shape, held against the surface before puncture "
                     "(puncture.force > 0, layers.puncture_force): flat, a cone with its apex on "
                     "the axis (2D: a wedge) or a bevel, a plane through the apex at the "
                     "footprint's edge (not axisymmetric)"),
        "tip_angle_deg": Param(30.0, float, Range(0.0, 90.0, True, True), "in (0, 90) degrees",
                               "needle.tip = 'cone': the semi-vertical angle between the axis and "
                               "the surface; 'bevel': the angle between the axis and the bevel's plane, "
                               "the same angle as needle.bevel_deg (if both are set, equal)"),
        "depth0": Param(-2e-3, float, Range(-math.inf, 0.0), "<= 0 m",
                        "tip depth at t = 0, m (< 0: starts above the surface); not in the paper: "
                        "2 mm above, as Fig. 9a shows the tip above the tissue before it reaches "
                        "the surface (9b); the needle ends there too, so the tissue that the "
                        "retracting needle lifts can slide off it (9f)"),
        "shaft": Param("line", str, Choice(("line", "radius")), "'line' or 'radius'",
                       "where the shaft holds the tissue and its friction acts (eq. 6, eqs. 12-17): "
                       "'line', the points where the axis crosses the mesh (the paper's); 'radius', "
                       "the nodes within needle.radius of the axis behind the tip (the needle's "
                       "volume: the needle force converges with the mesh in 3D; in the 3D cylinder "
                       "the nodes of the tube at needle.radius its mesh embeds, the axisymmetric "
                       "model's surface r = a; needs mesh.h_path <= needle.radius (but in the "
                       "cylinder), a rigid needle and no per-layer friction; 2D and 3D)"),
        # The flexible needle (docs/design.md, "Flexible needle").
        "model": Param("rigid", str, Choice(("rigid", "beam")), "'rigid' or 'beam'",
                       "the needle: 'rigid' (the paper's straight line) or 'beam' (2D and 3D: an "
                       "Euler-Bernoulli or corotational 3D beam whose base the stage carries, held in the "
                       "tissue by the LCM)"),
        "youngs_modulus": Param(60e9, float, _within(1e6, 1e18), "in [1e6, 1e18] Pa",
                                "needle.model = 'beam': Young's modulus of the needle, Pa (nitinol about 60 GPa)"),
        "outer_diameter": Param(0.5e-3, float, _within(0, 0.1, True), "in (0, 0.1] m",
                                "needle.model = 'beam': outer diameter D of the tube, m"),
        "inner_diameter": Param(0.0, float, _nonneg, ">= 0 m and < needle.outer_diameter",
                                "needle.model = 'beam': inner diameter d of the tube, m (0: a wire); "
                                "EI = E π (D^4 - d^4)/64"),
        "length": Param(0.1, float, _within(0, 10, True), "in (0, 10] m",
                        "needle.model = 'beam': length from the base the stage holds to the tip, m"),
        "elements": Param(40, int, Range(2, 2000), "in [2, 2000]",
                          "needle.model = 'beam': the beam's elements (Hermite cubics)"),
        "density": Param(6450.0, float, _within(1, 1e5), "in [1, 1e5] kg/m^3",
                         "needle.model = 'beam': density of the needle, kg/m^3 (nitinol 6450)"),
        "guide_length": Param(0.01, float, _nonneg, ">= 0 m",
                              "needle.model = 'beam': a guide sleeve holding the needle sideways over "
                              "this length above N_C, m (0: none; the needle is then a free cantilever "
                              "until the tissue holds it)"),
        "bevel_deg": Param(90.0, float, Range(0.0, 90.0, lo_open=True), "in (0, 90] degrees",
                           "needle.model = 'beam': the bevel's angle α to the axis; the tissue's force "
                           "on the tip has the lateral part cutting force x cot α; 90: a symmetric tip; "
                           "with needle.tip = 'bevel' also the tip's shape (needle.tip_angle_deg)"),
        "bevel_azimuth_deg": Param(0.0, float, _within(-360.0, 360.0), "in [-360, 360] degrees (2D: 0 or 180)",
                                   "the bevel's orientation (needle.tip = 'bevel', needle.model = 'beam'): "
                                   "the direction from the axis to the apex, "
                                   "azimuth from +x towards +y (2D: 0 the side of the axis rotated by "
                                   "+90°, +x for a vertical needle; 180 the other)"),
    },
    "motion": {
        "speed": Param(0.013, float, _within(0, 100, True), "in (0, 100] m/s, at most one element per step",
                       "insertion and retraction speed, m/s (paper: 13 mm/s)"),
        "t_insert": Param(2.0, float, _nonneg, ">= 0 s", "insertion time, s (paper: 2 s)"),
        "t_hold": Param(2.0, float, _nonneg, ">= 0 s", "hold time, s (paper: 2 s)"),
        "t_retract": Param(2.0, float, _nonneg, ">= 0 s", "retraction time, s (paper: 2 s)"),
        "t_rest": Param(2.0, float, _nonneg, ">= 0 s", "rest after retraction, s (paper: 'finally stay still')"),
        # A measured motion (the needle force): replaces the phases above.
        "table": Param("", str, None, "'' or a CSV file (relative to the scene file)",
                       "the needle's displacement along its axis against time from a CSV table, "
                       "piecewise linear, the tip at needle.depth0 plus the displacement from the "
                       "first row, t = 0 at the first row; '': the phases above"),
        "table_columns": Param("t=t,depth=depth", str, None, "'t=COL*SCALE,depth=COL*SCALE'",
                               "the table's columns and their scales to SI (s, m), e.g. "
                               "'t=time*1e-6,depth=pz*1e-3'; a leading '-' flips the sign"),
        "duty_cycle": Param(0.0, float, Range(0.0, 1.0), "in [0, 1]",
                            "needle.model = 'beam': duty-cycled spinning, the share of each "
                            "motion.spin_period over which the needle turns 360° about its axis (0: none)"),
        "spin_period": Param(0.5, float, _within(0, 1e6, True), "in (0, 1e6] s",
                             "needle.model = 'beam': the period of duty-cycled spinning, s"),
    },
    "puncture": {
        "force": Param(0.0, float, _nonneg, ">= 0 N",
                       "axial force at which the tip punctures the surface, N (for tissue.thickness); "
                       "before it the surface under the needle's footprint is indented (a unilateral "
                       "contact); 0: a sharp needle that enters at once; not in the paper"),
    },
    "cutting": {
        "force": Param(0.0, float, _nonneg, ">= 0 N",
                       "axial force on the tissue at the tip while it cuts tissue it has not cut "
                       "before, N (for tissue.thickness); not in the paper"),
    },
    "friction": {
        "law": Param("sign", str, Choice(("sign", "tanh", "karnopp", "none")),
                     "'sign', 'tanh', 'karnopp' or 'none'", "friction law (paper eq. 18: 'sign')"),
        "K": Param(50.0, float, _within(0, 1e9), "in [0, 1e9] N/m",
                   "eq. 18 force per unit contact length, N/m; not in the paper: 1.3 N at 26 mm"),
        "v_s": Param(1e-3, float, _within(1e-9, 1e3), "in [1e-9, 1e3] m/s", "tanh law: velocity scale, m/s"),
        "C": Param(40.0, float, _within(0, 1e9), "in [0, 1e9] N/m", "Karnopp: dynamic force per unit length, N/m"),
        "b": Param(0.0, float, _within(0, 1e9), "in [0, 1e9] N·s/m^2", "Karnopp: viscous coefficient"),
        "D": Param(50.0, float, _within(0, 1e9), "in [0, 1e9] N/m", "Karnopp: breakaway force per unit length, N/m"),
        "dv": Param(1e-4, float, _within(1e-9, 1e3), "in [1e-9, 1e3] m/s",
                    "Karnopp: half-width of the stick band, m/s"),
        "implicit": Param(True, bool, None, "true or false",
                          "solve friction with the step, stick-slip exact (false: the paper's "
                          "explicit evaluation from the last state, which chatters where the tissue sticks)"),
    },
    "lcm": {
        "shaft_constraint": Param(True, bool, None, "true or false",
                                  "hold the shaft points on the needle line (eq. 6)"),
        "release_length": Param(0.0, float, _nonneg, ">= 0 m",
                                "the retracting tip's travel l over which the push of a shaft row it "
                                "passes fades (as exp(-travel/l)), m; 0: at once"),
        "contact_length": Param("regions", str, Choice(("regions", "axial")), "'regions' or 'axial'",
                                "a local region's contact length l_k: 'regions' |C_exit - C_entry| (eq. 11); "
                                "'axial' the tip's depth below N_C along the axis shared over the regions by "
                                "their spans along it (continuous where the chain zigzags); not in the paper: "
                                "'regions'"),
        "band_width": Param(0.0, float, _nonneg, ">= 0 m",
                            "half-width of the band of elements along the needle path that the LCM "
                            "tracks, m; 0: 4 mesh.h (the tip must stay inside it)"),
        "probe": Param("N_C", (str, list), None, "'N_C' or [x, y] (3D: [x, y, z]) in m",
                       "node whose relative velocity is recorded (Fig. 10b): N_C or the node nearest [x, y]; "
                       "not in the paper: N_C, the node of Fig. 10d"),
    },
    "time": {
        "dt": Param(1e-3, float, Range(DT_MIN, math.inf),
                    f">= 1e-9 s, < t_end, t_end a multiple of it, at most {MAX_STEPS:.0e} steps",
                   "time step Δt, s; not in the paper: 1 ms, the tip moves 13 µm a step (1/150 of "
                   "an element) and the Kelvin-Voigt time c/E = 1 s takes 1000 steps"),
        "rho_inf": Param(0.9, float, Range(0.0, 1.0), "in [0, 1]",
                         "generalized-α ρ∞; not in the paper: 0.9, a little damping of the "
                         "unresolved highest modes (kicked each time the tip enters an element), "
                         "none of the motion's or the creep's time scales"),
        "t_end": Param(8.0, float, _within(0, 1e6, True), "in (0, 1e6] s, a multiple of time.dt",
                       "end time, s (the paper's motion ends at 8 s); unset with motion.table: the "
                       "table's last time, rounded down to a multiple of time.dt"),
    },
    "solver": {
        "kind": Param("auto", str, Choice(("auto", "petsc-lu", "petsc-cholesky", "mumps", "mumps-cholesky",
                                                  "cg-gamg")),
                      "'auto', 'petsc-lu', 'petsc-cholesky', 'mumps', 'mumps-cholesky' or 'cg-gamg'",
                      "factorization of the effective matrix (auto: measured fastest)"),
        "rest_tol": Param(1e-9, float, _pos, "> 0",
                          "skip solves while out of contact and max|u| < rest_tol m, max|v| < rest_tol m/s"),
        "newton_rtol": Param(1e-6, float, _within(0, 1e-2, True), "in (0, 0.01]",
                             "nonlinear tissue: a step's Newton iterations end at a residual below "
                             "newton_rtol times the step's load (the needle's forces included); 1e-6: "
                             "each column within 1/600 of its time-discretization error at Δt = 1-4 ms "
                             "(docs/design.md); fits difference their runs at diff_step² or less"),
    },
    "output": {
        "interval": Param(0.05, float, _nonneg, ">= 0 s", "XDMF output interval, s; 0: no field output"),
        "figures": Param(True, bool, None, "true or false", "draw fig9_snapshots.png and fig10.png"),
    },
}


class Scene(dict):
    """A validated scene: ``scene.tissue.E`` etc., every key present.

    Attributes:
        notes: what the validation decided for keys left unset (one line each, for the log).
        allow_code: whether the scene may name Python code (``tissue.model =
            "file.py:Class"``): validated with ``allow_code=True``, the user's consent that
            later validations of it (a fit's forward runs) and its build inherit.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.notes: list[str] = []
        #: the motion object the scene's path was checked with (:func:`check_motion`), or
        #: None: its own phases or table
        self.checked_motion = None
        #: a tissue.model that names Python code may be imported (the user's consent)
        self.allow_code = False

    def __getattr__(self, name: str):
        """``scene.needle.depth0``: a section as its frozen typed view (:data:`SECTIONS`),
        made from the dict as it is now."""
        if name in SCHEMA and name in self:
            sec = self[name]
            return SECTIONS[name](**{k: sec[k] for k in SCHEMA[name] if k in sec})
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def get_value(self, dotted: str):
        """A value by its dotted key: ``section.key``, or ``section.key[i]`` for an element of
        a list (as ``--params`` names them)."""
        sec, key = dotted.split(".", 1)
        if key.endswith("]") and "[" in key:
            name, index = key[:-1].split("[", 1)
            return self[sec][name][int(index)]
        return self[sec][key]


def _section_type(sec: str) -> type:
    """The frozen dataclass of a section, its fields the schema's keys (defaults included)."""
    def kind(p: Param):
        return p.kind if not isinstance(p.kind, tuple) else Any
    fields = [(k, kind(p), dataclasses.field(default=p.default if not isinstance(p.default, list)
                                             else None)) for k, p in SCHEMA[sec].items()]
    return dataclasses.make_dataclass(f"{sec.capitalize()}Section", fields, frozen=True,
                                      namespace={"__doc__": f"The [{sec}] section of a scene (read-only)."})


#: section name -> its frozen dataclass (``scene.mesh``, ``scene.needle``, ...), generated
#: from :data:`SCHEMA`: the typed view of a validated scene.
SECTIONS: dict[str, type] = {sec: _section_type(sec) for sec in SCHEMA}


def defaults() -> Scene:
    """The paper's case with every default."""
    return Scene({s: {k: p.default for k, p in keys.items()} for s, keys in SCHEMA.items()})


def _plain(value: Any) -> Any:
    """NumPy's values as Python's (np.float64, np.int64, np.bool_, an array), a tuple as a
    list, so that a scene built in Python takes the numbers it computed."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [v.item() if isinstance(v, np.generic) else v for v in value]
    return value


def _coerce(sec: str, key: str, value: Any, p: Param):
    name = f"{sec}.{key}"
    kinds = p.kind if isinstance(p.kind, tuple) else (p.kind,)
    value = _plain(value)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        try:
            value = float(value)
        except OverflowError:
            raise SceneError(f"{name} = {shown(value)}: must be finite, {p.allowed}") from None
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        want = " or ".join(k.__name__ for k in kinds)
        raise SceneError(f"{name}: expected {want} ({p.allowed}), got {type(value).__name__} {shown(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SceneError(f"{name} = {value!r}: must be finite, {p.allowed}")
    if p.check is not None and not p.check(value):
        raise SceneError(f"{name} = {shown(value)}: must be {p.allowed}")
    return value


#: How validation treats a tissue.model that names Python code ('file.py:Class',
#: 'module:Class'): refused; imported and checked; or left for :func:`check_code`.
CODE_MODES = ("refuse", "import", "defer")


def from_dict(data: dict, base: Scene | None = None, motion=None, *, allow_code: bool = False,
              defer_code: bool = False) -> Scene:
    """Validate a nested dict against :data:`SCHEMA` on top of ``base`` (default: defaults()).

    Args:
        data: the sections, ``{"tissue": {"E": 3e4}, ...}``.
        base: the scene the keys of ``data`` replace values of (its ``allow_code`` is
            inherited).
        motion: the motion object that will run instead of the scene's phases or table
            (a :class:`~needle_dolfinx.geometry.needle.TableMotion`, a user's motion): the
            path is checked with it (:func:`check_motion`) and the scene keeps it
            (``checked_motion``) for :meth:`~needle_dolfinx.simulation.Simulation.from_scene`.
        allow_code: accept a ``tissue.model`` that names Python code, which is then
            imported and checked (it runs: a scene with code is trusted code). Without it
            such a scene is refused with one line.
        defer_code: with ``allow_code``, leave the import to :func:`check_code` (a command
            checks its cheap inputs first).

    Raises:
        TypeError: ``data`` is not a dict.
        SceneError: one line naming the key and the allowed range.
    """
    if not isinstance(data, dict):
        raise TypeError(f"a scene is a dict of sections, not a {type(data).__name__}")
    allow_code = bool(allow_code or (base is not None and base.allow_code))
    scene = Scene({s: dict(v) for s, v in (base or defaults()).items()})
    scene.checked_motion = motion
    scene.allow_code = allow_code
    for sec, keys in data.items():
        if sec not in SCHEMA:
            raise SceneError(f"unknown section [{printable(str(sec), 60)}]; sections are {', '.join(SCHEMA)}")
        if not isinstance(keys, dict):
            raise SceneError(f"[{sec}] must be a table of keys")
        for key, value in keys.items():
            if key not in SCHEMA[sec]:
                raise SceneError(f"unknown key {sec}.{printable(str(key), 60)}; [{sec}] has {', '.join(SCHEMA[sec])}")
            scene[sec][key] = _coerce(sec, key, value, SCHEMA[sec][key])
    _one_bevel_angle(scene, data.get("needle") or {})
    mo: dict = data.get("motion") or {}
    tm: dict = data.get("time") or {}
    if motion is None and scene.motion.table and "t_end" not in tm and (base is None or "table" in mo):
        _t_end_from_table(scene)
    _check_consistency(scene, "refuse" if not allow_code else "defer" if defer_code else "import")
    return scene


def _one_bevel_angle(scene: Scene, given: dict) -> None:
    """One bevel, one angle: with needle.tip = 'bevel' the tip's shape (needle.tip_angle_deg)
    and the beam's tip force (needle.bevel_deg) take the same angle. bevel_deg = 90 (no bevel)
    takes tip_angle_deg; a bevel_deg below 90 sets tip_angle_deg unless the scene (``given``,
    its needle keys) sets a different one too, which is refused."""
    nd = scene["needle"]
    if nd["tip"] != "bevel" or nd["bevel_deg"] == nd["tip_angle_deg"]:
        return
    if nd["bevel_deg"] == 90.0:
        nd["bevel_deg"] = nd["tip_angle_deg"]
    elif "tip_angle_deg" in given:
        raise SceneError(f"needle.bevel_deg = {nd['bevel_deg']!r} and needle.tip_angle_deg = "
                         f"{nd['tip_angle_deg']!r}: with needle.tip = 'bevel' both are the bevel's angle; "
                         f"give them the same value (or needle.bevel_deg alone)")
    else:
        nd["tip_angle_deg"] = nd["bevel_deg"]


def check_code(scene: Scene) -> None:
    """Import and check the Python code a scene validated with ``defer_code`` names (its
    ``tissue.model`` class: the form interface, built from the scene's values).

    Raises:
        SceneError: one line naming tissue.model; also for a scene without ``allow_code``.
    """
    for err in _registry().model_errors(scene, "import" if scene.allow_code else "refuse"):
        raise SceneError(err)


def _t_end_from_table(s: Scene) -> None:
    """time.t_end left unset with a motion table: the table's last time, rounded down to a
    whole number of time.dt steps (logged)."""
    from needle_dolfinx.scene.motion_table import table_errors
    if table_errors(s):
        return  # the consistency check gives the table's error
    last = float(_table_motion(s).times[-1])
    dt = s.time.dt
    n = math.floor(last / dt * (1 + 1e-12))
    if n < 1:
        raise SceneError(f"motion.table = {s.motion.table!r}: lasts {last:.6g} s, less than one "
                         f"time.dt = {dt!r} s")
    s["time"]["t_end"] = n * dt
    note = (f"time.t_end = {n * dt:.9g} s: the motion table's last time {last:.9g} s rounded down to a "
            f"whole number of time.dt = {dt:g} s steps ({n})")
    s.notes.append(note)
    import logging
    logging.getLogger("needle_dolfinx").info(note)


def _check_consistency(s: Scene, code: str = "refuse") -> None:
    """Checks that involve several keys; ``code`` is a :data:`CODE_MODES` entry."""
    m = s.mesh
    if m.h >= min(m.width, m.height):
        raise SceneError(f"mesh.h = {m.h!r}: must be < the block size min(width, height) = "
                         f"{min(m.width, m.height)!r} m")
    if m.h_path > m.h:
        raise SceneError(f"mesh.h_path = {m.h_path!r}: must be <= mesh.h = {m.h!r} m (or 0)")
    if not _round(m) and not 0 < m.x_contact < m.width:
        raise SceneError(f"mesh.x_contact = {m.x_contact!r}: must be in (0, width = {m.width!r}) m")
    _check_tip(s)
    if _round(m):
        _check_round(s)
    _check_reach(s)
    cells, _ = estimate_cells(s)
    if cells > MAX_CELLS:
        key = "mesh.h_path" if _path_cells(s) > 0.5 * cells else "mesh.h"
        value = s["mesh"][key.split(".")[1]]
        raise SceneError(f"{key} = {value!r}: the mesh would have about {cells:.3g} cells, "
                         f"more than {MAX_CELLS:.0e}; use a larger {key}")
    t = s.time
    if t.dt >= t.t_end:
        raise SceneError(f"time.dt = {t.dt!r}: must be < time.t_end = {t.t_end!r} s")
    n_steps = t.t_end / t.dt
    if n_steps > MAX_STEPS:
        raise SceneError(f"time.dt = {t.dt!r}: {n_steps:.3g} steps to time.t_end = {t.t_end!r} s, "
                         f"more than {MAX_STEPS:.0e}; use a larger time.dt")
    if abs(n_steps - round(n_steps)) > 1e-9 * max(1.0, n_steps):
        lo, hi = math.floor(n_steps) * t.dt, math.ceil(n_steps) * t.dt
        raise SceneError(f"time.t_end = {t.t_end!r}: not a multiple of time.dt = {t.dt!r} s "
                         f"({n_steps:.6g} steps); use t_end = {lo:.6g} or {hi:.6g} s")
    _check_speed(s)
    axi, cyl = m.dim == AXISYMMETRIC, _round(m) and m.dim == 3
    if s.lcm.probe != "N_C":
        pr = s.lcm.probe
        if (not isinstance(pr, list) or len(pr) != (2 if axi else m.dim)
                or not all(_finite(c) for c in pr)):
            raise SceneError(f"lcm.probe = {shown(pr)}: must be 'N_C' or "
                             f"{'[x, y, z]' if m.dim == 3 else '[x, y]'} in m")
        if cyl:
            if not (math.hypot(pr[0], pr[1]) <= m.width and 0 <= pr[2] <= m.height):
                raise SceneError(f"lcm.probe = {pr!r}: must lie in the cylinder of radius {m.width!r} m "
                                 f"about the z axis, 0 <= z <= {m.height!r} m")
        elif m.dim == 3:
            if not (0 <= pr[0] <= m.width and 0 <= pr[1] <= m.depth and 0 <= pr[2] <= m.height):
                raise SceneError(f"lcm.probe = {pr!r}: must lie in the box [0, {m.width!r}] x "
                                 f"[0, {m.depth!r}] x [0, {m.height!r}] m")
        elif not (0 <= pr[0] <= m.width and 0 <= pr[1] <= m.height):
            raise SceneError(f"lcm.probe = {pr!r}: must lie in the block [0, {m.width!r}] x "
                             f"[0, {m.height!r}] m")
        # the band's cells reach about one element past its half-width, and the simulation
        # takes the band node nearest to the probe (within 2 mesh.h)
        along, across, lo, hi, w = _band_coordinates(s, pr)
        reach = m.h * (1 + 1e-9)
        if not (across <= w + reach and lo - reach <= along <= hi + reach):
            raise SceneError(f"lcm.probe = {pr!r}: must lie in the needle band, within lcm.band_width + "
                             f"mesh.h = {w + m.h:.4g} m of the needle path (it is {across:.4g} m across "
                             f"and {along:.4g} m along it; the band runs from {lo:.4g} to {hi:.4g} m)")
    for err in _registry().scene_errors(s, code):  # tissue.model and [layers]
        raise SceneError(err)
    if s.needle.model == "beam":
        _check_beam(s)
    if s.needle.shaft == "radius":
        _check_radius(s)
    if s.lcm.release_length > 0 and (s.needle.model != "rigid" or s.needle.shaft != "line"
                                      or not s.lcm.shaft_constraint):
        raise SceneError(f"lcm.release_length = {s.lcm.release_length!r}: needs the shaft rows on the line "
                         f"(needle.model = 'rigid', needle.shaft = 'line', lcm.shaft_constraint = true)")
    if s.lcm.contact_length != "regions" and s.needle.model != "rigid":
        raise SceneError(f"lcm.contact_length = {s.lcm.contact_length!r}: needs needle.model = 'rigid' "
                         f"(a bending needle's regions follow its path)")


def _check_radius(s: Scene) -> None:
    """needle.shaft = 'radius': nodes within the radius, a rigid needle, one friction law."""
    nd, m = s.needle, s.mesh
    if m.dim == AXISYMMETRIC:
        raise SceneError("needle.shaft = 'radius': not with mesh.dim = 'axisymmetric' (its shaft is "
                         "the surface r = needle.radius already); use needle.shaft = 'line'")
    if nd.model != "rigid":
        raise SceneError("needle.shaft = 'radius': a rigid needle only (needle.model = 'rigid')")
    h = m.h_path if m.h_path > 0 else m.h
    if h > nd.radius * (1 + 1e-9) and not (m.dim == 3 and m.shape == "cylinder"):  # the tube's nodes are on r
        key = "mesh.h_path" if m.h_path > 0 else "mesh.h"
        raise SceneError(f"{key} = {h!r}: needle.shaft = 'radius' needs the path's element size <= "
                         f"needle.radius = {nd.radius!r} m (nodes within the radius)")
    lay = s.get("layers", {})
    if lay.get("K") or lay.get("friction_scale"):
        raise SceneError("needle.shaft = 'radius': not with per-layer friction (layers.K, "
                         "layers.friction_scale); use needle.shaft = 'line'")


def _check_beam(s: Scene) -> None:
    """The flexible needle's keys against each other and the rest of the scene."""
    nd, m = s.needle, s.mesh
    if m.dim == AXISYMMETRIC:
        raise SceneError("needle.model = 'beam': not axisymmetric (a bent needle leaves the axis); use "
                         "mesh.dim = 2 or 3, or needle.model = 'rigid'")
    if not nd.inner_diameter < nd.outer_diameter:
        raise SceneError(f"needle.inner_diameter = {nd.inner_diameter!r}: must be < needle.outer_diameter = "
                         f"{nd.outer_diameter!r} m")
    if not s.lcm.shaft_constraint or (s.friction.law != "none" and not s.friction.implicit):
        key = "lcm.shaft_constraint" if not s.lcm.shaft_constraint else "friction.implicit"
        raise SceneError(f"{key} = false: needle.model = 'beam' needs lcm.shaft_constraint = true and "
                         f"friction.implicit = true")
    if s.puncture.force > 0 or any(f > 0 for f in (s.get("layers", {}).get("puncture_force") or [])[1:]):
        raise SceneError(f"puncture.force = {s.puncture.force!r}: needle.model = 'beam' enters at once "
                         f"(puncture.force = 0 and no layers.puncture_force)")
    if m.dim == 2 and nd.bevel_deg != 90.0 and nd.bevel_azimuth_deg % 180.0 != 0.0:
        raise SceneError(f"needle.bevel_azimuth_deg = {nd.bevel_azimuth_deg!r}: must be 0 or 180 (mod 360) "
                         f"in 2D")
    reach = _motion_extent(s)[1] + nd.guide_length
    if not nd.length > reach:
        raise SceneError(f"needle.length = {nd.length!r}: must be > {reach:.4g} m, the deepest tip depth "
                         f"plus needle.guide_length (the base stays above the guide)")


#: Memory per cell of a run, bytes (measured peak RSS per cell: 7.5 kB at h = 0.5 mm, 6.6 kB at
#: h = 1 mm with h_path = 0.1 mm, P1, direct factorization; rounded up for the fill of
#: larger meshes), used against the machine's free memory.
BYTES_PER_CELL = 10e3
#: Cells per unit area of a uniform mesh of size h, times h^2: equilateral triangles of side
#: h have area sqrt(3)/4 h^2 (gmsh's frontal-Delaunay meshes come within 15 %).
_CELLS_PER_H2 = 4.0 / math.sqrt(3.0)


def _path_areas(scene: Scene) -> tuple[float, float, float, float]:
    """(core, ramp, Δ, length) of the refined band along the needle path: the area within
    path_width w of the path (size h_path), the ring from w to 2 w + 4 h around it (size
    growing linearly from h_path to h, geo/tissue_block.geo's threshold field), the ring's
    width, and the path's length. The caps at N_C are half outside the block."""
    m = scene.mesh
    w = 0.004  # geometry.tissue_mesh.BlockGeometry.path_width
    length = min(_motion_extent(scene)[2], math.hypot(m.width, m.height))
    d = w + 4 * m.h
    core = 2 * w * length + math.pi * w * w  # two half caps: at the tip, and at N_C half out
    ramp = 2 * d * length + math.pi * ((w + d) ** 2 - w * w)
    area = m.width * m.height
    if m.dim == AXISYMMETRIC:  # the band around r = needle.radius << w lies on r >= 0: its half
        core, ramp = 0.5 * core, 0.5 * ramp
    return min(core, area), min(ramp, max(area - core, 0.0)), d, length


def _path_cells(scene: Scene) -> float:
    """The cells that the refinement along the needle path adds (0 without it): the core
    at h_path and the ring, whose size s grows linearly over Δ (∫ dd / s² = Δ / (h_path h)
    per unit length), less the uniform cells of the same area."""
    m = scene.mesh
    if m.h_path <= 0:
        return 0.0
    core, ramp, _, _ = _path_areas(scene)
    return _CELLS_PER_H2 * (core / m.h_path ** 2 + ramp / (m.h_path * m.h)
                            - (core + ramp) / m.h ** 2)


def estimate_cells(scene: Scene) -> tuple[float, float]:
    """An estimate of the mesh's cell count and of the run's memory, from the block size and
    mesh.h, mesh.h_path and mesh.degree, before anything is meshed.

    Returns:
        (cells, bytes).
    """
    m = scene.mesh
    if m.dim == 3:
        cells = _cells_3d(scene)
    else:
        cells = _CELLS_PER_H2 * m.width * m.height / m.h ** 2 + _path_cells(scene)
    return cells, cells * BYTES_PER_CELL * (3.0 if m.degree == 2 else 1.0)


#: Tetrahedra per unit volume of a uniform gmsh mesh of size h, times h^3 (measured: 4 945
#: for the 80 mm cube at h = 8 mm).
_CELLS_PER_H3 = 5.0


def _cells_3d(scene: Scene) -> float:
    """Tetrahedra of the box: uniform at mesh.h, plus a cylinder of radius path_width + 4 h
    around the path at h_path (an upper bound of the ramp; measured 15 484 at h = 6 mm,
    h_path = 1.5 mm against this estimate's ~2e4)."""
    m = scene.mesh
    base = math.pi * m.width ** 2 if m.shape == "cylinder" else m.width * m.depth
    cells = _CELLS_PER_H3 * base * m.height / m.h ** 3
    if m.h_path > 0:
        length = min(_motion_extent(scene)[2], m.height)
        r = 0.004 + 4 * m.h
        cells += _CELLS_PER_H3 * math.pi * r * r * length * (1.0 / m.h_path ** 3 - 1.0 / m.h ** 3) / 8.0
    return cells


def check_resources(scene: Scene) -> None:
    """Refuse a mesh too big for this machine's memory, before any meshing (see
    :func:`estimate_cells`; :data:`MAX_CELLS` is part of the validation): the free memory
    and the address-space limit (``ulimit -v``), :func:`needle_dolfinx.resources.memory_limit`.
    """
    from needle_dolfinx import resources
    cells, mem = estimate_cells(scene)
    room, why = resources.memory_limit()
    m = scene["mesh"]
    if room <= 0:
        raise SceneError(f"mesh.h = {m['h']!r}: no room for any mesh: {why}; raise the limit")
    limit = min(MAX_CELLS, room / BYTES_PER_CELL)
    if cells > limit:
        key = "mesh.h_path" if m["h_path"] > 0 and _path_cells(scene) > 0.5 * cells else "mesh.h"
        raise SceneError(f"{key} = {m[key.split('.')[1]]!r}: the mesh would have about {cells:.3g} cells "
                         f"(about {mem / 2**30:.3g} GiB), above the limit of {limit:.3g} cells "
                         f"(min of {MAX_CELLS:.0e} and {why}); use a larger {key}")


def check_motion(scene: Scene, motion=None) -> None:
    """The one check of the path a run takes: the scene's phases or table (``motion``
    None), or the motion object that replaces them. The tip must reach the tissue, stay
    one element inside the block (box) and move at most one element a step.

    Args:
        scene: a validated scene (it keeps ``motion`` as ``checked_motion``).
        motion: the motion that will run, or None.

    Raises:
        SceneError: one line naming the key or the motion.
    """
    scene.checked_motion = motion
    _check_reach(scene)
    _check_speed(scene)


def _what_moves(s: Scene) -> str:
    if s.checked_motion is not None:
        return "the motion's"
    return "the table's" if s.motion.table else "the phases'"


def _check_reach(s: Scene) -> None:
    """The deepest tip depth of the motion that runs: in the tissue, inside the block."""
    m, mo = s.mesh, s.motion
    if s.checked_motion is not None:
        depth_in = _motion_extent(s)[1]
        if not depth_in > 0:
            raise SceneError(f"motion: the needle never reaches the tissue (deepest tip depth {depth_in:.4g} m)")
    elif mo.table:  # a measured motion: its own checks (needle_dolfinx/scene/motion_table.py)
        from needle_dolfinx.scene.motion_table import table_errors
        for err in table_errors(s):
            raise SceneError(err)
        depth_in = _table_depth(s)
    else:
        depth_in = mo.speed * mo.t_insert + s.needle.depth0
        if depth_in <= 0:
            raise SceneError(f"motion.t_insert = {mo.t_insert!r}: the needle never reaches the tissue "
                             f"(tip depth {depth_in:.4g} m at the end of insertion); motion.speed * "
                             f"motion.t_insert must be > -needle.depth0 = {-s.needle.depth0!r} m")
        depth_out = depth_in - mo.speed * mo.t_retract
        if depth_out < s.needle.depth0 - 1e-12 * max(1.0, abs(depth_in)):
            raise SceneError(f"motion.t_retract = {mo.t_retract!r}: withdraws past the start "
                             f"(must be <= t_insert = {mo.t_insert!r} s at equal speeds)")
    if m.dim == AXISYMMETRIC:
        _check_axisym(s, depth_in)
    elif m.dim == 2:
        _check_path(s, depth_in)
    elif m.shape == "cylinder":
        _check_cylinder(s, depth_in, max(m.h, 1e-9))
    else:
        _check_box(s, depth_in, max(m.h, 1e-9))


def _check_speed(s: Scene) -> None:
    """At most one element a step at the motion's largest speed."""
    m, t = s.mesh, s.time
    h_min = m.h_path if m.h_path > 0 else m.h
    v_max = _motion_extent(s)[0]
    if v_max * t.dt > h_min:
        key = "mesh.h_path" if m.h_path > 0 else "mesh.h"
        what = "motion.speed" if _what_moves(s) == "the phases'" else f"{_what_moves(s)} largest |speed|"
        raise SceneError(f"time.dt = {t.dt!r}: the needle moves {what} * time.dt = "
                         f"{v_max * t.dt:.3g} m a step, more than one element ({key} = {h_min!r} m); "
                         + (f"use time.dt <= {h_min / v_max:.3g} s" if h_min / v_max >= DT_MIN else
                            "no time.dt >= 1e-9 s follows it: " + (
                                "check the time column's scale in motion.table_columns" if s.motion.table
                                else f"lower motion.speed or raise {key}")))


def _band_coordinates(s: Scene, point) -> tuple[float, float, float, float, float]:
    """(along, across, along_min, along_max, half-width) of a point in the needle band's
    frame (:class:`needle_dolfinx.geometry.band.NeedleBand` as the simulation builds it)."""
    m, needle = s.mesh, s.needle
    depth_max = max(needle.depth0, _motion_extent(s)[1])
    w = s.lcm.band_width or 4.0 * m.h
    span = (-0.25 * m.height - w, depth_max + 2 * m.h + w, w)
    if m.dim == 3:  # the axis from N_C (the cylinder's: the top face's centre), tilt and azimuth
        th, ph = math.radians(needle.tilt_deg), math.radians(needle.azimuth_deg)
        n3 = (math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th))
        c = (0.0, 0.0) if m.shape == "cylinder" else (m.x_contact, m.y_contact)
        r = (point[0] - c[0], point[1] - c[1], point[2] - m.height)
        along = sum(a * b for a, b in zip(r, n3))
        across = math.sqrt(max(sum(a * a for a in r) - along * along, 0.0))
        return (along, across) + span
    axi = m.dim == AXISYMMETRIC  # the shaft line r = needle.radius
    th = math.radians(90.0 if axi else needle.angle_deg)
    n = (math.cos(th), -math.sin(th))
    rx, ry = point[0] - (needle.radius if axi else m.x_contact), point[1] - m.height
    return (rx * n[0] + ry * n[1], abs(-rx * n[1] + ry * n[0])) + span


def _check_path(s: Scene, depth_in: float) -> None:
    """The tip's path, from N_C to its deepest point, stays inside the block, at least one
    element (mesh.h) from every side but the top: the LCM tracks the tip through the
    cells, and its region must have cells around it."""
    m, mo = s.mesh, s.motion
    th = math.radians(s.needle.angle_deg)
    c, sn = math.cos(th), math.sin(th)
    # room along the needle from N_C to the left/right sides and the bottom
    room = [m.height / sn]
    if c > 1e-12:
        room.append((m.width - m.x_contact) / c)
    elif c < -1e-12:
        room.append(m.x_contact / -c)
    to_wall = min(room)
    if depth_in > to_wall and _what_moves(s) != "the phases'":
        raise SceneError(f"needle.angle_deg = {s.needle.angle_deg!r}: {_what_moves(s)} deepest tip depth "
                         f"{depth_in:.4g} m takes the needle path past the block's side {to_wall:.4g} m away "
                         f"along the needle: it leaves the tissue")
    if depth_in > to_wall:
        raise SceneError(f"motion.t_insert = {mo.t_insert!r}: the tip goes {depth_in:.4g} m deep "
                         f"(needle.depth0 + motion.speed * motion.t_insert), past the block's side "
                         f"{to_wall:.4g} m away along the needle at needle.angle_deg = {s.needle.angle_deg!r}; "
                         f"shorten motion.t_insert or lower motion.speed")
    tip = (m.x_contact + depth_in * c, m.height - depth_in * sn)
    gap = min(tip[0], m.width - tip[0], tip[1])
    if gap < m.h:
        raise SceneError(f"mesh.h = {m.h!r}: the tip comes within {gap:.4g} m of the block's side, "
                         f"less than one element; use a smaller mesh.h or a shallower insertion")


def _round(m) -> bool:
    """The axisymmetric block or the 3D cylinder (``m`` the mesh section)."""
    return m.dim == AXISYMMETRIC or (m.dim == 3 and m.shape == "cylinder")


def _check_tip(s: Scene) -> None:
    """needle.tip: a bevel's azimuth in 2D, no bevel in the axisymmetric model."""
    needle, dim = s.needle, s.mesh.dim
    if needle.tip != "bevel":
        return
    if dim == AXISYMMETRIC:
        raise SceneError(f"needle.tip = 'bevel': a bevel is not axisymmetric; use 'flat' or 'cone' with "
                         f"mesh.dim = '{AXISYMMETRIC}', or mesh.dim = 2 or 3")
    if dim == 2 and needle.bevel_azimuth_deg % 180.0 != 0.0:
        raise SceneError(f"needle.bevel_azimuth_deg = {needle.bevel_azimuth_deg!r}: in 2D the bevel's apex is "
                         f"on one side of the axis, 0 or 180 (also -180, 360, -360)")


def _check_round(s: Scene) -> None:
    """The axisymmetric block and the cylinder: no layers; the axisymmetric needle vertical
    and inside the block."""
    m, needle = s.mesh, s.needle
    what = f"mesh.dim = '{AXISYMMETRIC}'" if m.dim == AXISYMMETRIC else "mesh.shape = 'cylinder'"
    for key, value in s["layers"].items():
        if value:
            raise SceneError(f"layers.{key} = {shown(value)}: {what} has no layers (use mesh.dim = 2 or a 3D box)")
    if m.dim == AXISYMMETRIC:
        if needle.angle_deg != 90.0:
            raise SceneError(f"needle.angle_deg = {needle.angle_deg!r}: {what} takes a vertical needle on "
                             f"the axis only (90)")
        if needle.tilt_deg != 0.0:
            raise SceneError(f"needle.tilt_deg = {needle.tilt_deg!r}: {what} takes a vertical needle on "
                             f"the axis only (0)")
        if needle.radius + m.h > m.width:
            raise SceneError(f"needle.radius = {needle.radius!r}: the shaft's surface must lie at least "
                             f"mesh.h inside the block's radius mesh.width = {m.width!r} m")


def _check_axisym(s: Scene, depth_in: float) -> None:
    """The tip at least one element above the bottom (``depth_in`` below the top)."""
    m = s.mesh
    if m.height - depth_in < m.h:
        phases = _what_moves(s) == "the phases'"
        key = f"motion.t_insert = {s.motion.t_insert!r}" if phases else "motion"
        raise SceneError(f"{key}: {_what_moves(s)} deepest tip depth {depth_in:.4g} m is within one element "
                         f"(mesh.h = {m.h!r} m) of the bottom of the block (mesh.height = {m.height!r} m); "
                         f"shorten the insertion")


def _check_cylinder(s: Scene, depth_in: float, margin: float) -> None:
    """The cylinder's needle path, from the top face's centre, inside it."""
    m, needle = s.mesh, s.needle
    th = math.radians(needle.tilt_deg)
    if depth_in * math.sin(th) > m.width - margin:
        raise SceneError(f"needle.tilt_deg = {needle.tilt_deg!r}: the needle path (depth {depth_in:.4g} m) "
                         f"leaves the cylinder of radius mesh.width = {m.width!r} m through its side; it must "
                         f"stay at least mesh.h inside (shorten the insertion or change the angle)")
    if m.height - depth_in * math.cos(th) < margin:
        _check_axisym(s, depth_in * math.cos(th))


def _check_box(s: Scene, depth_in: float, margin: float) -> None:
    """The 3D checks: N_C inside the top face, the needle path inside the box."""
    m = s.mesh
    if m.h >= min(m.width, m.height, m.depth):
        raise SceneError(f"mesh.h = {m.h!r}: must be < the box size min(width, depth, height) = "
                         f"{min(m.width, m.height, m.depth)!r} m")
    if not 0 < m.y_contact < m.depth:
        raise SceneError(f"mesh.y_contact = {m.y_contact!r}: must be in (0, depth = {m.depth!r}) m")
    th, ph = math.radians(s.needle.tilt_deg), math.radians(s.needle.azimuth_deg)
    tip = (m.x_contact + depth_in * math.sin(th) * math.cos(ph),
           m.y_contact + depth_in * math.sin(th) * math.sin(ph), m.height - depth_in * math.cos(th))
    if not (margin <= tip[0] <= m.width - margin and margin <= tip[1] <= m.depth - margin
            and margin <= tip[2]):
        raise SceneError(f"needle.tilt_deg = {s.needle.tilt_deg!r}, needle.azimuth_deg = "
                         f"{s.needle.azimuth_deg!r}: the needle path (depth {depth_in:.4g} m) leaves the "
                         f"tissue; it must stay inside the box (shorten motion.t_insert or change the angles)")


def _motion_extent(s: Scene) -> tuple[float, float, float]:
    """(largest |speed|, deepest tip depth, refined path length) of the motion that runs."""
    from needle_dolfinx.scene.motion_table import motion_extent
    return motion_extent(s, s.checked_motion)


def _table_motion(s: Scene):
    from needle_dolfinx.scene.motion_table import scene_table_motion
    return scene_table_motion(s)


def _table_depth(s: Scene) -> float:
    return _table_motion(s).max_depth


def resolve_path(path: str | Path) -> Path:
    """A scene file's path: ``path`` itself, or a shipped scene by name (paper.toml, ...)."""
    p = Path(path)
    if not p.is_file() and (SCENES_DIR / p.name).is_file() and p.parent == Path("."):
        return SCENES_DIR / p.name  # a shipped scene by name: paper.toml, fast.toml, ...
    return p


def _parse_toml(text: str, where: str, bare_word: bool = False) -> dict | None:
    """TOML text as a dict; every way it can fail is one line naming ``where`` (with
    ``bare_word``, text that is not TOML gives None instead)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        if bare_word:
            return None
        raise SceneError(f"{where}: not valid TOML: {shown(str(e), 120)[1:-1]}") from None
    except ValueError:  # an integer beyond Python's digit limit (int('9' * 5000))
        import sys
        raise SceneError(f"{where}: an integer of more than {sys.get_int_max_str_digits() or 4300} digits, "
                         f"far outside every allowed range") from None
    except RecursionError:
        raise SceneError(f"{where}: arrays or tables nested too deep") from None


def _override(item: str) -> tuple[str, str, Any]:
    """(section, key, value) of one ``section.key=value`` (TOML; a bare word is a string)."""
    if not isinstance(item, str):
        raise TypeError(f"an override is a 'section.key=value' string, not a {type(item).__name__}")
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise SceneError(f"--set {shown(item)}: expected section.key=value")
    dotted, text = item.split("=", 1)
    sec, key = dotted.strip().split(".", 1)
    where = f"--set {shown(dotted.strip())}"
    parsed = _parse_toml(f"v = {text}", where, bare_word=True)
    if parsed is None:
        return sec, key, text  # a bare word is a string
    if set(parsed) != {"v"}:
        raise SceneError(f"{where}: one value expected, got {shown(text)}")
    return sec, key, parsed["v"]


def load(path: str | Path | None = None, overrides: Sequence[str] = (), *, allow_code: bool = False,
         defer_code: bool = False) -> Scene:
    """Read a scene file (None: the paper's case) and apply ``section.key=value`` overrides.

    The file is read as data (:func:`needle_dolfinx.inputs.files.read_text`: a regular file of at
    most :data:`~needle_dolfinx.inputs.files.MAX_SCENE_BYTES`). A relative ``tissue.model =
    "file.py:Class"`` in the file is taken from the scene file's folder (in an override,
    from the working directory); such a scene runs code and is refused unless
    ``allow_code`` (see :func:`from_dict`).

    Args:
        path: the scene file, or a shipped scene's name (``paper.toml``).
        overrides: ``section.key=value`` strings (TOML values), applied in order.
        allow_code, defer_code: see :func:`from_dict`.

    Raises:
        TypeError: ``overrides`` is one string, or holds something else than strings.
        SceneError: one line naming the file, the override or the key.
    """
    if isinstance(overrides, (str, bytes)):
        raise TypeError("overrides: a sequence of 'section.key=value' strings, not one string "
                        f"({shown(overrides)}); wrap it in a list")
    data: dict = {}
    if path is not None:
        p = resolve_path(path)
        if not p.exists() and not p.is_symlink():
            raise SceneError(f"scene file {shown(str(path))} not found"
                             + ("" if Path(path).suffix == ".toml" else " (scene files end in .toml)"))
        try:
            text = read_text(p, "scene file", MAX_SCENE_BYTES)
        except FileError as e:
            raise SceneError(str(e)) from None
        data = _parse_toml(text, printable(p.name)) or {}
        tissue = data.get("tissue")
        model = tissue.get("model") if isinstance(tissue, dict) else None
        # a form's file, next to the scene file
        if isinstance(tissue, dict) and isinstance(model, str) and ".py:" in model:
            file, _, cls = model.rpartition(":")
            if not Path(file).expanduser().is_absolute():
                tissue["model"] = f"{(p.parent / file).resolve()}:{cls}"
    for item in overrides:
        sec, key, value = _override(item)
        section = data.setdefault(sec, {})
        if not isinstance(section, dict):
            raise SceneError(f"[{shown(sec)}] must be a table of keys")
        section[key] = value
    table = data.get("motion", {}).get("table") if isinstance(data.get("motion"), dict) else None
    if isinstance(table, str) and table and path is not None and not Path(table).is_absolute():
        data["motion"]["table"] = str(resolve_path(path).resolve().parent / table)  # relative to the scene file
    return from_dict(data, allow_code=allow_code, defer_code=defer_code)


def _toml_value(value) -> str:
    import tomli_w
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def dumps(scene: Scene, comments: bool = False, header: str = "") -> str:
    """The scene as TOML, every key present.

    Args:
        scene: a validated scene.
        comments: precede every key with a comment line: its meaning, with the paper's
            value or the reasoning behind the default, and the allowed range.
        header: text put first as ``#`` comment lines.
    """
    if not comments and not header:
        import tomli_w
        return tomli_w.dumps({s: dict(v) for s, v in scene.items()})
    import textwrap
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for sec, keys in scene.items():
        lines += ["", f"[{sec}]"]
        for key, value in keys.items():
            p = SCHEMA[sec][key]
            if comments:
                doc = textwrap.wrap(p.doc, 92, initial_indent="# ", subsequent_indent="#   ",
                                    break_on_hyphens=False)
                if len(doc[-1]) + len(p.allowed) + 3 <= 92:
                    doc[-1] += f" [{p.allowed}]"
                else:
                    doc.append(f"#   [{p.allowed}]")
                lines += doc
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines).lstrip("\n") + "\n"


PAPER_HEADER = """The paper's insert-hold-retract case (§V.A, Figs. 9-10), every parameter.

An 80 x 80 mm Kelvin-Voigt block (E = c = 20 kPa, ν = ν_vis = 0.35), fixed at the bottom;
a rigid needle at θ_pos = 90° inserted at 13 mm/s for 2 s, held 2 s, retracted at 13 mm/s
for 2 s, then 2 s at rest; the simplest friction law (eq. 18).

Each key has a comment: its meaning, the paper's value or, where the paper gives none,
the reasoning behind the value chosen, and the allowed range in [brackets].
`needle-dolfinx run` with no scene runs this file. Units: SI (m, s, kg, N, Pa).
Written from the schema by `python -m needle_dolfinx.scene` (rerun it when the schema changes)."""


def write_paper_scene(path: str | Path = SCENES_DIR / "paper.toml") -> Path:
    """Write scenes/paper.toml: the defaults, every key, commented from the schema."""
    path = Path(path)
    path.write_text(dumps(defaults(), comments=True, header=PAPER_HEADER))
    return path


if __name__ == "__main__":
    print(write_paper_scene())

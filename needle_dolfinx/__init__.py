"""needle-dolfinx: rigid needle insertion into viscoelastic tissue with the Local Constraint Method.

The names a user needs to set up and run a simulation in Python are importable from here
(``from needle_dolfinx import Simulation, KelvinVoigt, ...``); each is imported on first
use, so ``import needle_dolfinx`` stays light (scene validation needs no DOLFINx).

The package is built in four tiers, each importing only from those below it
(docs/design.md, "Tiers"):

- core: :mod:`~needle_dolfinx.physics` (tissue forms eqs. 3-4, friction laws eqs. 15, 18,
  loads), :mod:`~needle_dolfinx.geometry` (mesh, needle and its motion, topology, tip
  location eq. 7, the chain of local regions eqs. 8-11, probes),
  :mod:`~needle_dolfinx.numerics` (generalized-α, solvers, compiled kernels),
  :mod:`~needle_dolfinx.compat`;
- :mod:`~needle_dolfinx.lcm`: the Local Constraint Method (eqs. 6, 12-17);
- :mod:`~needle_dolfinx.dynamics`: the integrators;
- application: :mod:`~needle_dolfinx.scene`, :mod:`~needle_dolfinx.simulation.builder`,
  :mod:`~needle_dolfinx.simulation`, :mod:`~needle_dolfinx.output`, plotting and the CLI.

Every quantity is in SI units (m, s, kg, N, Pa).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS = {
    # scenes and runs
    "load_scene": ("needle_dolfinx.scene", "load"),
    "scene_from_dict": ("needle_dolfinx.scene", "from_dict"),
    "SceneError": ("needle_dolfinx.scene", "SceneError"),
    "Simulation": ("needle_dolfinx.simulation", "Simulation"),
    "COLUMNS": ("needle_dolfinx.simulation", "COLUMNS"),
    "COLUMNS_3D": ("needle_dolfinx.simulation", "COLUMNS_3D"),
    "DivergenceError": ("needle_dolfinx.simulation", "DivergenceError"),
    "run": ("needle_dolfinx.output", "run"),
    "ResultsFolder": ("needle_dolfinx.output", "ResultsFolder"),
    "needle_band": ("needle_dolfinx.simulation.builder", "needle_band"),
    # tissue forms and loads
    "KelvinVoigt": ("needle_dolfinx.physics.tissue", "KelvinVoigt"),
    "Zener": ("needle_dolfinx.physics.zener", "Zener"),
    "NeoHookean": ("needle_dolfinx.physics.neo_hookean", "NeoHookean"),
    "register_model": ("needle_dolfinx.physics.registry", "register"),
    "Traction": ("needle_dolfinx.physics.loads", "Traction"),
    "segment_facets": ("needle_dolfinx.physics.loads", "segment_facets"),
    # friction laws
    "SignLaw": ("needle_dolfinx.physics.friction", "SignLaw"),
    "TanhLaw": ("needle_dolfinx.physics.friction", "TanhLaw"),
    "KarnoppLaw": ("needle_dolfinx.physics.friction", "KarnoppLaw"),
    "make_law": ("needle_dolfinx.physics.friction", "make_law"),
    # mesh, needle, motions, probes
    "BlockGeometry": ("needle_dolfinx.geometry.tissue_mesh", "BlockGeometry"),
    "build_tissue_mesh": ("needle_dolfinx.geometry.tissue_mesh", "build_tissue_mesh"),
    "TAGS": ("needle_dolfinx.geometry.tissue_mesh", "TAGS"),
    "BoxGeometry": ("needle_dolfinx.geometry.tissue_box", "BoxGeometry"),
    "build_tissue_box": ("needle_dolfinx.geometry.tissue_box", "build_tissue_box"),
    "Needle": ("needle_dolfinx.geometry.needle", "Needle"),
    "Motion": ("needle_dolfinx.geometry.needle", "Motion"),
    "MotionPhase": ("needle_dolfinx.geometry.needle", "MotionPhase"),
    "PhasedMotion": ("needle_dolfinx.geometry.needle", "PhasedMotion"),
    "TableMotion": ("needle_dolfinx.geometry.needle", "TableMotion"),
    "paper_motion": ("needle_dolfinx.geometry.needle", "paper_motion"),
    "RegionChain": ("needle_dolfinx.geometry.regions", "RegionChain"),
    "RegionChain3D": ("needle_dolfinx.geometry.regions", "RegionChain3D"),
    "PointProbe": ("needle_dolfinx.geometry.probes", "PointProbe"),
    # time stepping and the LCM
    "GeneralizedAlpha": ("needle_dolfinx.numerics.generalized_alpha", "GeneralizedAlpha"),
    "Dynamics": ("needle_dolfinx.dynamics", "Dynamics"),
    "TissueDynamics": ("needle_dolfinx.dynamics", "TissueDynamics"),
    "NonlinearDynamics": ("needle_dolfinx.dynamics", "NonlinearDynamics"),
    "NewtonOptions": ("needle_dolfinx.dynamics", "NewtonOptions"),
    "LocalConstraintMethod": ("needle_dolfinx.lcm.method", "LocalConstraintMethod"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'needle_dolfinx' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)

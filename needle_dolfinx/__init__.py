"""needle-dolfinx: rigid needle insertion into viscoelastic tissue with the Local Constraint Method.

More in docs/design.md, "Module notes", `needle_dolfinx`.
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
    "check_motion": ("needle_dolfinx.scene", "check_motion"),
    "Simulation": ("needle_dolfinx.simulation", "Simulation"),
    "COLUMNS": ("needle_dolfinx.simulation", "COLUMNS"),
    "COLUMNS_3D": ("needle_dolfinx.simulation", "COLUMNS_3D"),
    "DivergenceError": ("needle_dolfinx.simulation", "DivergenceError"),
    "run": ("needle_dolfinx.simulation.runner", "run"),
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
    "dynamics_for": ("needle_dolfinx.dynamics", "dynamics_for"),
    "vector_space": ("needle_dolfinx.compat", "vector_space"),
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

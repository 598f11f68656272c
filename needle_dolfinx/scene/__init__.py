"""Scenes: every parameter of a run in SI units, read from TOML and validated before any work.

:mod:`.schema` declares the keys, their defaults, ranges and the checks between them;
:mod:`.motion_table` reads a measured motion (``[motion] table``). Nothing here imports
DOLFINx, so a scene is checked in a fraction of a second.
"""
from needle_dolfinx.scene.schema import (ANGLE_MIN, BYTES_PER_CELL, DT_MIN, MAX_CELLS, MAX_STEPS, PAPER_HEADER,
                                         SCENES_DIR, SCHEMA, SECTIONS, Choice, Param, Range, Scene, SceneError,
                                         check_code, check_motion, check_resources, defaults, dumps, estimate_cells,
                                         from_dict, load, resolve_path, write_paper_scene)

__all__ = ["ANGLE_MIN", "BYTES_PER_CELL", "DT_MIN", "MAX_CELLS", "MAX_STEPS", "PAPER_HEADER", "SCENES_DIR", "SCHEMA",
           "SECTIONS", "Choice", "Param", "Range", "Scene", "SceneError", "check_code", "check_motion",
           "check_resources", "defaults", "dumps",
           "estimate_cells", "from_dict", "load", "resolve_path", "write_paper_scene"]

"""A scene's measured motion: ``[motion] table`` read through a column spec.

The table holds the needle's displacement along its axis (increasing when inserting)
against time; :func:`table_motion` makes it a
:class:`~needle_dolfinx.geometry.needle.TableMotion` with t = 0 at the first row and the
tip at ``needle.depth0`` plus the displacement from the first row. The columns and their
scales to SI are a column spec (:func:`needle_dolfinx.recording.parse_columns`), e.g.
``t=time*1e-6,depth=pz*1e-3``. :func:`table_errors` is the scene's check, run before any
work: a missing file or column, a bad scale, time not strictly increasing, NaN or infinite
values, or a path that leaves the block, each one line.
"""
from __future__ import annotations

import math
from pathlib import Path

from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.recording import RecordingError, SpecError, motion_table, read_recording

__all__ = ["table_motion", "scene_table_motion", "table_errors"]

#: How the column spec is called in messages.
SPEC_NAME = "motion.table_columns"


def table_motion(path: str | Path, columns: str, depth0: float) -> TableMotion:
    """The tip's motion from a CSV table.

    Args:
        path: the CSV file (a header line, then one row per sample).
        columns: the column spec, keys ``t`` and ``depth``.
        depth0: the tip depth at the first row, m.

    Returns:
        The piecewise-linear motion, t = 0 at the first row.

    Raises:
        SpecError, RecordingError: a bad spec or table (one line).
    """
    rec = read_recording(path, columns, required=("t", "depth"), name=SPEC_NAME)
    times, disp = motion_table(rec)
    return TableMotion(times, disp, offset=depth0)


def scene_table_motion(scene) -> TableMotion:
    """The motion of a scene with ``motion.table`` (validated by :func:`table_errors`)."""
    mo = scene["motion"]
    return table_motion(mo["table"], mo["table_columns"], scene["needle"]["depth0"])


def table_errors(scene) -> list[str]:
    """What is wrong with a scene's ``motion.table`` (one line each; empty if nothing).

    The tip must stay within the block: at its deepest at least mesh.h from the sides and
    the bottom.
    """
    mo, ms, nd = scene["motion"], scene["mesh"], scene["needle"]
    try:
        m = scene_table_motion(scene)
    except (SpecError, RecordingError) as e:
        return [f"motion.table = {mo['table']!r}: {e}"]
    d = m.max_depth
    th = math.radians(nd["angle_deg"])
    tip = (ms["x_contact"] + d * math.cos(th), ms["height"] - d * math.sin(th))
    margin = max(ms["h"], 1e-9)
    # (in 3D the scene's box check follows, on the tilted axis)
    if d > 0 and ms["dim"] == 2 and not (margin <= tip[0] <= ms["width"] - margin and margin <= tip[1]):
        return [f"motion.table = {mo['table']!r}: the needle path (deepest tip depth {d:.4g} m) "
                f"leaves the tissue; it must stay inside the block"]
    if d <= 0:
        return [f"motion.table = {mo['table']!r}: the needle never reaches the tissue (deepest tip "
                f"depth {d:.4g} m with needle.depth0 = {nd['depth0']!r} m)"]
    return []

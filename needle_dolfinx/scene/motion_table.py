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

import numpy as np

from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.recording import RecordingError, SpecError, motion_table, read_recording

__all__ = ["table_motion", "scene_table_motion", "table_errors", "path_phase_times", "motion_extent"]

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


def path_phase_times(times, depths) -> dict:
    """The phases of a piecewise-linear motion d(t) from its corners (or samples).

    The phases are read from the signs of the segments' speeds, not from any phase key:
    insertion starts at the first advancing segment and ends when the tip first reaches
    its deepest depth; the hold ends at the first retracting segment after that; the
    retraction ends with the last retracting segment; the rest ends at the last time. A
    speed counts as zero below 1e-9 of the largest |speed| (a sampled table's jitter).

    Args:
        times: increasing times t_i, s.
        depths: tip depths d(t_i), m (< 0 above the surface).

    Returns:
        {"start", "contact", "insert", "hold", "retract", "rest", "out"}, s: as
        :func:`needle_dolfinx.plotting.phase_times`, with "start" the start of insertion,
        "contact" the first time the tip reaches the surface (d = 0; clipped to [start,
        insert]) and "out" the first time after the hold it is back at the surface (the
        end of retraction if it never is).
    """
    t, d = np.asarray(times, dtype=float), np.asarray(depths, dtype=float)
    keep = np.concatenate([[True], np.diff(t) > 0.0])  # phases of zero duration: no segment
    t, d = t[keep], d[keep]
    v = np.diff(d) / np.diff(t)
    tol = 1e-9 * max(float(np.abs(v).max()), 1e-300)
    k_in = int(np.argmax(d))  # first corner at the deepest depth
    adv = np.flatnonzero(v[:k_in] > tol)
    start = float(t[adv[0]]) if adv.size else float(t[0])
    back = np.flatnonzero(v[k_in:] < -tol) + k_in
    hold = float(t[back[0]]) if back.size else float(t[-1])
    retract = float(t[back[-1] + 1]) if back.size else float(t[-1])

    def crossing(lo: int, hi: int, up: bool) -> float | None:
        """First time in corners [lo, hi] at which d reaches 0 going down (up=False) or up."""
        for i in range(lo, hi):
            a, b = d[i], d[i + 1]
            if (not up and a < 0.0 <= b) or (up and a > 0.0 >= b):
                return float(t[i] + (t[i + 1] - t[i]) * (0.0 - a) / (b - a))
        return None

    if d[0] >= 0.0:
        contact = start
    else:
        c = crossing(0, k_in, up=False)
        contact = min(max(c if c is not None else float(t[k_in]), start), float(t[k_in]))
    k_hold = int(np.searchsorted(t, hold))
    out = crossing(k_hold, len(t) - 1, up=True)
    return {"start": start, "contact": contact, "insert": float(t[k_in]), "hold": hold,
            "retract": retract, "rest": float(t[-1]), "out": retract if out is None else min(out, retract)}


def motion_extent(scene) -> tuple[float, float, float]:
    """(largest |speed|, deepest tip depth, refined path length) of a scene's motion.

    From the table when the scene has ``motion.table`` (its fastest segment, its deepest
    depth, 1.2 max(deepest, mesh.h) as the builder refines it), else from the phases
    (motion.speed, needle.depth0 + speed t_insert, 1.2 speed t_insert).
    """
    mo, nd = scene["motion"], scene["needle"]
    if mo["table"]:
        m = scene_table_motion(scene)
        d = float(m.max_depth)
        return float(np.abs(np.diff(m.depths) / np.diff(m.times)).max()), d, 1.2 * max(d, scene["mesh"]["h"])
    travel = mo["speed"] * mo["t_insert"]
    return float(mo["speed"]), nd["depth0"] + travel, 1.2 * travel

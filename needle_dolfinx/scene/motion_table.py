"""A scene's measured motion: ``[motion] table`` read through a column spec.

More in docs/design.md, "Module notes", `needle_dolfinx.scene.motion_table`.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from needle_dolfinx.inputs.files import shown
from needle_dolfinx.geometry.needle import TableMotion
from needle_dolfinx.inputs.recording import RecordingError, SpecError, motion_samples, read_recording

__all__ = ["table_motion", "scene_table_motion", "table_errors", "path_phase_times", "motion_extent"]

#: How the column spec is called in messages.
SPEC_NAME = "motion.table_columns"


#: Tables read, by file identity and spec (:func:`table_motion`): a scene's checks and its
#: build each ask for the table, and a file of millions of rows is parsed once.
_TABLES: dict[tuple, TableMotion] = {}
#: How many tables :data:`_TABLES` keeps.
_TABLES_KEPT = 4


def table_motion(path: str | Path, columns: str, depth0: float) -> TableMotion:
    """The tip's motion from a CSV table.

    Args:
        path: the CSV file (a header line, then one row per sample).
        columns: the column spec, keys ``t`` and ``depth``.
        depth0: the tip depth at the first row, m.

    Returns:
        The piecewise-linear motion, t = 0 at the first row (the same object for the same
        unchanged file, spec and depth0).

    Raises:
        SpecError, RecordingError: a bad spec or table (one line).
    """
    try:
        st = os.stat(path)
        key: tuple | None = (os.path.realpath(path), st.st_ino, st.st_size, st.st_mtime_ns, columns, depth0)
    except (OSError, ValueError):
        key = None  # the reader says why
    if key is not None and key in _TABLES:
        return _TABLES[key]
    rec = read_recording(path, columns, required=("t", "depth"), name=SPEC_NAME, what="motion table")
    times, disp = motion_samples(rec)
    try:
        motion = TableMotion(times, disp, offset=depth0)
    except ValueError as e:  # the reader's checks leave a finite, increasing table
        raise RecordingError(str(e)) from None
    if key is not None:
        while len(_TABLES) >= _TABLES_KEPT:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[key] = motion
    return motion


def scene_table_motion(scene) -> TableMotion:
    """The motion of a scene with ``motion.table`` (validated by :func:`table_errors`)."""
    mo = scene["motion"]
    return table_motion(mo["table"], mo["table_columns"], scene["needle"]["depth0"])


def table_errors(scene) -> list[str]:
    """What is wrong with a scene's ``motion.table`` (one line each; empty if nothing).

    The tip must stay within the block: at its deepest at least mesh.h from the sides and
    the bottom.
    """
    mo, ms, needle = scene["motion"], scene["mesh"], scene["needle"]
    try:
        m = scene_table_motion(scene)
    except (SpecError, RecordingError) as e:
        return [f"motion.table = {shown(mo['table'], 160)}: {e}"]
    d = m.max_depth
    th = math.radians(needle["angle_deg"])
    tip = (ms["x_contact"] + d * math.cos(th), ms["height"] - d * math.sin(th))
    margin = max(ms["h"], 1e-9)
    # (in 3D the scene's box check follows, on the tilted axis)
    if d > 0 and ms["dim"] == 2 and not (margin <= tip[0] <= ms["width"] - margin and margin <= tip[1]):
        return [f"motion.table = {shown(mo['table'], 160)}: the needle path (deepest tip depth {d:.4g} m) "
                f"leaves the tissue; it must stay inside the block"]
    if d <= 0:
        return [f"motion.table = {shown(mo['table'], 160)}: the needle never reaches the tissue (deepest tip "
                f"depth {d:.4g} m with needle.depth0 = {needle['depth0']!r} m)"]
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


#: The most step times at which a motion object is sampled by :func:`motion_extent`.
MAX_SAMPLES = 200_000


def motion_extent(scene, motion=None) -> tuple[float, float, float]:
    """(largest |speed|, deepest tip depth, refined path length) of the motion that runs.

    A motion object (``motion``): a table's own segments
    (:class:`~needle_dolfinx.geometry.needle.TableMotion`), else its ``speed`` and ``depth``
    at the step times (at most :data:`MAX_SAMPLES` of them) and its ``max_depth``. Else the
    scene's table when it has ``motion.table`` (its fastest segment, its deepest depth), or
    its phases (motion.speed, needle.depth0 + speed t_insert). The refined length is 1.2
    times the deepest depth (at least mesh.h), for the phases 1.2 speed t_insert.
    """
    from needle_dolfinx.geometry.needle import TableMotion
    mo, needle, h = scene["motion"], scene["needle"], scene["mesh"]["h"]
    if motion is None and mo["table"]:
        motion = scene_table_motion(scene)
    if isinstance(motion, TableMotion):
        d = float(motion.max_depth)
        return float(np.abs(np.diff(motion.depths) / np.diff(motion.times)).max()), d, 1.2 * max(d, h)
    if motion is not None:
        dt, t_end = scene["time"]["dt"], scene["time"]["t_end"]
        n = int(round(t_end / dt))
        ts = np.linspace(0.0, t_end, min(n, MAX_SAMPLES) + 1)
        v = max(abs(float(motion.speed(float(t)))) for t in ts)
        d = max(float(motion.max_depth), max(float(motion.depth(float(t))) for t in ts))
        return v, d, 1.2 * max(d, h)
    travel = mo["speed"] * mo["t_insert"]
    return float(mo["speed"]), needle["depth0"] + travel, 1.2 * travel

"""Measured recordings: a force sensor on the needle and the stage's position against time.

More in docs/design.md, "Module notes", `needle_dolfinx.inputs.recording`.
"""
from __future__ import annotations

import codecs
import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from needle_dolfinx.inputs.files import FileError, excerpt, printable, read_bytes

__all__ = ["SpecError", "RecordingError", "ColumnItem", "KEYS", "parse_columns",
           "Recording", "read_recording", "Tare", "tare", "motion_samples", "displacement_noise",
           "denoised_displacement", "MOTION_NOISE_FACTOR"]

#: The quantities a column spec may name, with their SI units.
KEYS = {"t": "s", "depth": "m", "force": "N"}


class SpecError(ValueError):
    """A bad column spec; the message is one line naming the item."""


class RecordingError(ValueError):
    """A recording that cannot be used; the message is one line naming the file and what is wrong."""


@dataclass(frozen=True)
class ColumnItem:
    """One item of a column spec: SI value = ``column`` × ``scale``.

    Attributes:
        key: the quantity (``t``, ``depth`` or ``force``).
        column: the CSV column's header name.
        scale: the factor to SI, the sign flip included.
    """

    key: str
    column: str
    scale: float

    def __str__(self) -> str:
        return f"{self.key}={self.column}*{self.scale:g}"


_ITEM = re.compile(r"^\s*(?P<key>[^=]*?)\s*=\s*(?P<sign>[-+]?)\s*(?P<rest>.*?)\s*$")


def parse_columns(text: str, required: tuple[str, ...] = ("t", "depth", "force"),
                  name: str = "--columns") -> dict[str, ColumnItem]:
    """Parse a column spec ``KEY=COL[*SCALE][,KEY=COL[*SCALE]...]``.

    Args:
        text: the spec, e.g. ``"t=time*1e-6,depth=pz*1e-3,force=-fz*1e-3"``; whitespace
            around the items, ``=``, ``*`` and the sign is ignored.
        required: the keys that must be present (a subset of :data:`KEYS`); the others
            of :data:`KEYS` are optional.
        name: how the spec is called in messages (``--columns``, ``motion.table_columns``).

    Returns:
        key -> :class:`ColumnItem`, in the order given.

    Raises:
        TypeError: ``text`` is not a string.
        SpecError: an item without ``=``, an unknown or repeated key, an empty column
            name, a scale that is not a finite non-zero number, a required key missing.
    """
    if not isinstance(text, str):
        raise TypeError(f"{name}: a 'KEY=COL*SCALE,...' string, not a {type(text).__name__}")
    if not text.strip():
        raise SpecError(f"{name}: empty; expected {','.join(f'{k}=COL*SCALE' for k in required)}")
    items: dict[str, ColumnItem] = {}
    for raw in text.split(","):
        if not raw.strip():
            raise SpecError(f"{name} {text!r}: an empty item (two commas or a trailing comma)")
        m = _ITEM.match(raw)
        if m is None or "=" not in raw:
            raise SpecError(f"{name} item {raw.strip()!r}: expected KEY=COL or KEY=COL*SCALE")
        key, sign, rest = m["key"], m["sign"], m["rest"]
        if key not in KEYS:
            raise SpecError(f"{name} item {raw.strip()!r}: unknown key {key!r}; keys are "
                            f"{', '.join(KEYS)}")
        if key in items:
            raise SpecError(f"{name}: key {key!r} given twice")
        column, star, scale_text = rest.rpartition("*") if "*" in rest else (rest, "", "")
        column = column.strip()
        if not column:
            raise SpecError(f"{name} item {raw.strip()!r}: no column name for {key!r}")
        scale = 1.0
        if star:
            try:
                scale = float(scale_text.strip())
            except ValueError:
                raise SpecError(f"{name} item {raw.strip()!r}: scale {scale_text.strip()!r} of {key!r} "
                                f"is not a number") from None
            if not math.isfinite(scale) or scale == 0.0:
                raise SpecError(f"{name} item {raw.strip()!r}: scale of {key!r} must be a finite "
                                f"non-zero number, got {scale_text.strip()!r}")
        items[key] = ColumnItem(key, column, -scale if sign == "-" else scale)
    for key in required:
        if key not in items:
            raise SpecError(f"{name} {text!r}: missing key {key!r} (required: {', '.join(required)})")
    return items


@dataclass
class Recording:
    """A measured recording in SI units, validated.

    Attributes:
        t: sample times, s, strictly increasing (any spacing).
        depth: the needle's displacement along its axis, m (increasing when inserting).
        force: the axial force on the needle, N (positive resisting insertion), as read
            (not tared), or None when the spec has no ``force``.
        path: the file read.
        columns: the spec used.
        lines: the file's line number (1-based) of each sample, for messages.
    """

    t: np.ndarray
    depth: np.ndarray
    force: np.ndarray | None
    path: str
    columns: dict[str, ColumnItem]
    lines: np.ndarray = field(repr=False)

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.t)


def _delimiter(header: str) -> str:
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] else ","


def _split(line: str, delim: str, where: str) -> list[str]:
    # csv's reader: a quoted field may hold the delimiter
    try:
        return next(csv.reader([line], delimiter=delim, skipinitialspace=True))
    except csv.Error as e:  # a lone carriage return, an unclosed quote at the end
        raise RecordingError(f"{where}: not a CSV row ({e})") from None


def _number(text: str, decimal_comma: bool) -> float:
    text = text.strip()
    if decimal_comma:
        text = text.replace(",", ".")
    return float(text)  # "nan", "inf" parse; checked by the caller


def _header(raw: bytes) -> tuple[int, bytes, int]:
    """(line number, the header line, offset of the line after it) of the first line that
    is neither blank nor a ``#`` comment; (0, b"", len(raw)) if there is none."""
    pos, line = 0, 1
    while pos < len(raw):
        nl = raw.find(b"\n", pos)
        end = len(raw) if nl < 0 else nl + 1
        ln = raw[pos:end].rstrip(b"\r\n")
        if ln.strip() and not ln.lstrip().startswith(b"#"):
            return line, ln, end
        pos, line = end, line + 1
    return 0, b"", len(raw)


#: A blank line (the body's first line follows the header's newline).
_BLANK = re.compile(rb"\n[ \t\r]*\n")


def _plain_rows(raw: bytes, start: int, end: int) -> bool:
    """Whether raw[start:end] holds no quote, no comment and no blank line (rows only)."""
    return (raw.find(b'"', start, end) < 0 and raw.find(b"#", start, end) < 0
            and _BLANK.search(raw, start - 1, end) is None)


def _rows_fast(raw: bytes, start: int, delim: str, decimal_comma: bool, cols: list[int], n_names: int,
               line0: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The named columns of the plain rows of an ASCII file from offset ``start`` (line
    ``line0``), parsed at once by NumPy's reader, and each row's line number; None for
    anything else (comments, quotes, blank lines, a value that is not a number, a row short
    of a named column), which the line-by-line reader parses to name the line. Raises for
    a row with more fields than the header."""
    end = len(raw)
    while end > start and raw[end - 1] in b" \t\r\n":
        end -= 1
    if end <= start or not _plain_rows(raw, start, end):
        return None
    data = raw[:end].replace(b",", b".") if decimal_comma else raw
    try:
        values = np.loadtxt(io.BytesIO(data), delimiter=delim, usecols=cols, ndmin=2, dtype=float,
                            skiprows=line0 - 1, max_rows=None)
    except ValueError:
        return None
    n = values.shape[0]
    if n != raw.count(b"\n", start, end) + 1:
        return None
    lines = line0 + np.arange(n)
    if raw.count(delim.encode(), start, end) != n * (n_names - 1):  # a row of other length
        b = np.frombuffer(memoryview(raw)[start:end], np.uint8)
        newlines = np.flatnonzero(b == 10)
        fields = np.diff(np.searchsorted(np.flatnonzero(b == ord(delim)),
                                         np.concatenate([[0], newlines, [len(b)]]))) + 1
        _check_fields(fields, lines, n_names)
    return values, lines


def _decoded(data: bytes, label: str, offset: int) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise RecordingError(f"{label}: not UTF-8 text (byte {offset + e.start}), not a CSV table") from None


def _check_fields(fields: np.ndarray, lines: np.ndarray, n_names: int) -> None:
    more = np.flatnonzero(fields > n_names)
    if more.size:
        raise RecordingError(f"line {lines[more[0]]}: {fields[more[0]]} fields for the header's {n_names} "
                             f"columns (a decimal comma in a comma-separated file? use ';' as the "
                             f"delimiter, or '.' for decimals)")


def _rows_slow(body: str, delim: str, decimal_comma: bool, spec: dict, index: dict, n_names: int,
               line0: int) -> tuple[np.ndarray, np.ndarray]:
    """The named columns of any body, line by line (quoted fields, comments, blank lines),
    naming the line of the first bad value."""
    keys = list(index)
    rows: list[list[float]] = []
    line_no: list[int] = []
    fields: list[int] = []
    for k, row in enumerate(body.splitlines()):
        ln = line0 + k
        if not row.strip() or row.lstrip().startswith("#"):
            continue
        cells = _split(row, delim, f"line {ln}")
        vals = []
        for key in keys:
            j, col = index[key], spec[key].column
            if j >= len(cells) or not cells[j].strip():
                raise RecordingError(f"line {ln}: no value in column {excerpt(col)} ({key})")
            try:
                vals.append(_number(cells[j], decimal_comma))
            except ValueError:
                raise RecordingError(f"line {ln}: column {excerpt(col)} ({key}) holds "
                                     f"{excerpt(cells[j].strip(), 20)}, not a number") from None
        rows.append(vals)
        line_no.append(ln)
        fields.append(len(cells))
    lines = np.array(line_no, dtype=int)
    _check_fields(np.array(fields, dtype=int), lines, n_names)
    return np.array(rows, dtype=float).reshape(-1, len(keys)), lines


def _column_index(spec: dict, names: list[str], label: str, name: str) -> dict[str, int]:
    """key -> the header's index of the column the spec names for it."""
    index = {}
    for item in spec.values():
        if item.column not in names:
            listed = ", ".join(excerpt(n, 20) for n in names[:8]) + (", ..." if len(names) > 8 else "")
            raise RecordingError(f"{label}: column {excerpt(item.column)} (for {item.key!r} in {name}) is not "
                                 f"in the header; columns are {listed}")
        index[item.key] = names.index(item.column)
    return index


def _in_si(v: np.ndarray, item, line_no, label: str, name: str) -> np.ndarray:
    """A column's values times their scale, each finite before and after (the line named)."""
    col, key = excerpt(item.column), item.key
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        what_is = "is NaN; remove or fill the row" if np.isnan(v[bad[0]]) else "is infinite"
        raise RecordingError(f"{label} line {line_no[bad[0]]}: column {col} ({key}) {what_is}")
    with np.errstate(over="ignore", under="ignore"):
        si = v * item.scale
    bad = np.flatnonzero(~np.isfinite(si))
    if bad.size:
        raise RecordingError(f"{label} line {line_no[bad[0]]}: column {col} ({key}) times its scale "
                             f"{item.scale:g} is not a finite number; check the scale in {name}")
    return si


def read_recording(path: str | Path, columns: str | dict[str, ColumnItem],
                   required: tuple[str, ...] = ("t", "depth", "force"),
                   name: str = "--columns", what: str = "recording") -> Recording:
    """Read a recording from a CSV file with a header line.

    The delimiter (comma, semicolon or tab) is taken from the header line; with a semicolon
    or a tab, a decimal comma in the numbers is accepted. Lines starting with ``#`` and
    blank lines are skipped; columns the spec does not name are ignored (they may hold
    anything), but a row may not have more fields than the header. The file is read once
    (:func:`needle_dolfinx.inputs.files.read_bytes`: a regular file of at most
    :data:`~needle_dolfinx.inputs.files.MAX_DATA_BYTES`) and plain rows are parsed at once.

    Args:
        path: the CSV file.
        columns: a column spec (see :func:`parse_columns`) or its parsed form.
        required: the keys the spec must have.
        name: how the spec is called in messages.
        what: what the file is, for messages (``recording``, ``motion table``).

    Returns:
        The recording in SI units.

    Raises:
        SpecError: a bad spec.
        RecordingError: the file is missing, unreadable, not a regular text file or too
            large; a named column is not in the header; a row has more fields than the
            header; a value is empty, not a number, NaN or infinite, or not finite once
            scaled (the line is named); time is not strictly increasing (the line is
            named); fewer than 2 samples.
    """
    spec = parse_columns(columns, required, name) if isinstance(columns, str) else dict(columns)
    p = Path(path)
    label = printable(p.name, 80)
    try:
        raw = read_bytes(path, what)
    except FileError as e:
        raise RecordingError(str(e)) from None
    if raw.startswith(codecs.BOM_UTF8):
        raw = raw[len(codecs.BOM_UTF8):]
    if b"\0" in raw:
        raise RecordingError(f"{label}: a binary file (it holds NUL bytes), not a CSV table")
    header_line, head, body_start = _header(raw)
    if not header_line:
        raise RecordingError(f"{label}: no header line (the file is empty or only comments)")
    header = _decoded(head, label, raw.find(head))
    delim = _delimiter(header)
    names = [h.strip() for h in _split(header, delim, f"{label} line {header_line}")]
    index = _column_index(spec, names, label, name)
    decimal_comma = delim != ","
    try:
        fast = (_rows_fast(raw, body_start, delim, decimal_comma, list(index.values()), len(names),
                           header_line + 1) if raw.isascii() else None)
    except RecordingError as e:
        raise RecordingError(f"{label} {e}") from None
    body = "" if fast else _decoded(raw[body_start:], label, body_start)
    try:
        table, line_no = fast or _rows_slow(body, delim, decimal_comma, spec, index, len(names),
                                            header_line + 1)
    except RecordingError as e:
        raise RecordingError(f"{label} {e}") from None
    values = {key: _in_si(table[:, c], spec[key], line_no, label, name) for c, key in enumerate(index)}
    if len(line_no) < 2:
        raise RecordingError(f"{label}: {len(line_no)} data row(s); at least 2 are needed")
    t = values["t"]
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        i = bad[0] + 1
        raise RecordingError(f"{label} line {line_no[i]}: time {t[i]:.9g} s is not after the previous "
                             f"row's {t[i - 1]:.9g} s (time must be strictly increasing)")
    return Recording(t=t, depth=values["depth"], force=values.get("force"), path=str(path),
                     columns=spec, lines=line_no)


@dataclass(frozen=True)
class Tare:
    """The force offset removed from a recording, and how it was found.

    Attributes:
        offset: the offset subtracted from the measured force, N.
        n_samples: how many samples (the first ones) it was averaged over.
        t_end: time of the last of those samples, s (None when there is none).
        contact_index: index of the first sample counted as in contact.
        t_contact: its time, s.
        noise: the force's noise level (standard deviation) before contact, N.
        method: ``"force"`` (departure from the initial plateau by k × noise),
            ``"depth"`` (the needle known to be above the surface) or ``"none"``.
        message: one line saying what was done, for logs and fit.json.
    """

    offset: float
    n_samples: int
    t_end: float | None
    contact_index: int
    t_contact: float
    noise: float
    method: str
    message: str

    def as_dict(self) -> dict:
        """The tare as a JSON-ready dict."""
        return {"offset_N": self.offset, "n_samples": self.n_samples, "t_end_s": self.t_end,
                "contact_index": self.contact_index, "t_contact_s": self.t_contact,
                "noise_N": self.noise, "method": self.method, "message": self.message}


def _robust_sigma(x: np.ndarray) -> float:
    """Standard deviation of white noise on a slowly varying signal, from the first differences.

    1.4826 × MAD is σ for Gaussian noise; a difference of two samples has √2 σ. A ramp or
    a single jump barely moves a median, so contact inside the window does not inflate it.
    """
    if x.size < 3:
        return 0.0
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def tare(t: np.ndarray, force: np.ndarray, depth: np.ndarray | None = None, *,
         depth0: float | None = None, k: float = 5.0, run: int = 3, window: int = 0,
         min_samples: int = 5) -> Tare:
    """Find the force offset from the samples before contact.

    With ``depth`` and ``depth0`` (the tip's depth at the first sample, negative above the
    surface), the samples whose tip depth ``depth0 + depth - depth[0]`` is < 0 are before
    contact. Otherwise contact is the first sample from which ``run`` consecutive samples
    depart from the initial plateau (the median of the first ``window`` samples) by more
    than ``k`` times the plateau's noise level; the contiguous samples just before it that
    already lie beyond one noise level on the same side are counted as contact too (the rise
    starts before it is detectable). The offset is the mean force of the samples before.

    Args:
        t: sample times, s.
        force: measured force, N.
        depth: the needle's displacement, m (only with ``depth0``).
        depth0: the tip's depth at the first sample, m (< 0: above the surface).
        k: the detection threshold in noise levels.
        run: consecutive samples beyond the threshold that make contact (spikes are not).
        window: samples of the initial plateau; 0: max(10, 2 % of the samples).
        min_samples: fewer samples before contact than this: no tare (offset 0, stated).

    Returns:
        The :class:`Tare`; subtract ``offset`` from the force.
    """
    t = np.asarray(t, float)
    f = np.asarray(force, float)
    n = f.size
    if depth0 is not None and depth is not None:
        tip = depth0 + (np.asarray(depth, float) - depth[0])
        inside = np.flatnonzero(tip >= 0.0)
        ic = int(inside[0]) if inside.size else n
        method = "depth"
        noise = _robust_sigma(f[:ic])
    else:
        w = window or max(10, n // 50)
        w = min(w, n)
        base = float(np.median(f[:w]))
        noise = _robust_sigma(f[:w])
        thr = k * max(noise, 1e-12 * max(1.0, float(np.max(np.abs(f)))))
        beyond = np.abs(f - base) > thr
        ic = n
        if beyond.any():
            # first index starting `run` consecutive samples beyond the threshold
            c = np.convolve(beyond.astype(int), np.ones(run, int), mode="valid")
            hits = np.flatnonzero(c == run)
            ic = int(hits[0]) if hits.size else n
        if ic < n:
            s = math.copysign(1.0, f[ic] - base)
            while ic > 0 and s * (f[ic - 1] - base) > noise:
                ic -= 1
        method = "force"
    if ic < min_samples:
        return Tare(0.0, 0, None, ic, float(t[min(ic, n - 1)]), noise, "none",
                    f"not tared: {ic} sample(s) before contact (need {min_samples}); the force is used as read")
    offset = float(np.mean(f[:ic]))
    how = ("the tip above the surface (needle.depth0)" if method == "depth"
           else f"force within {k:g} noise levels of the initial plateau")
    tc = float(t[ic]) if ic < n else float(t[-1])
    return Tare(offset, ic, float(t[ic - 1]), ic, tc, noise, method,
                f"tared: offset {offset:.6g} N subtracted, the mean of the first {ic} samples "
                f"(t <= {t[ic - 1]:.6g} s, {how}; noise {noise:.3g} N)")


def motion_samples(rec: Recording, tolerance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The recording's displacement as a piecewise-linear motion table for the simulator.

    Time starts at the first sample (the simulation's t = 0) and the displacement is
    measured from the first row, so the tip depth is ``needle.depth0`` plus it.

    Args:
        rec: the recording.
        tolerance: > 0: drop the rows the path passes within this distance of (m) without
            them (Douglas-Peucker on the displacement against time), so that the stage's
            position noise does not become needle-velocity noise; 0 keeps every row.

    Returns:
        (times in s from 0, displacements in m from 0), both of the same length.
    """
    times = rec.t - rec.t[0]
    disp = rec.depth - rec.depth[0]
    if tolerance <= 0 or times.size <= 2:
        return times, disp
    keep = _path_rows(times, disp, tolerance)
    return times[keep], disp[keep]


#: The tolerance of :func:`denoised_displacement` in noise levels of the displacement: at
#: 5 σ a Gaussian sample lies outside with probability 6e-7, so the noise itself adds no
#: breakpoints (each would be a velocity spike).
MOTION_NOISE_FACTOR = 5.0


def displacement_noise(t: np.ndarray, d: np.ndarray) -> float:
    """The white-noise level of a piecewise-linear displacement sampled at times t, m.

    From each sample's distance to the line through its two neighbours: zero on a straight
    stretch whatever the sample spacing, and for noise σ a spread of σ √(1 + w² + (1-w)²)
    (w the sample's place between its neighbours), which is divided out. The median
    absolute deviation ignores the few corners (the starts and ends of the motion's phases)
    and the acceleration ramps.
    """
    t = np.asarray(t, float)
    d = np.asarray(d, float)
    if d.size < 4:
        return 0.0
    w = (t[2:] - t[1:-1]) / (t[2:] - t[:-2])
    r = (d[1:-1] - (w * d[:-2] + (1.0 - w) * d[2:])) / np.sqrt(1.0 + w * w + (1.0 - w) ** 2)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def denoised_displacement(t: np.ndarray, d: np.ndarray, tolerance: float) -> tuple[np.ndarray, int]:
    """The displacement as the piecewise-linear path through the fewest of its rows that
    passes within ``tolerance`` of every sample (Douglas-Peucker), at every sample time.

    Args:
        t: sample times, s (increasing).
        d: the measured displacement at those times, m.
        tolerance: the largest distance of a sample from the path, m; <= 0 keeps ``d``.

    Returns:
        (the path at ``t``, the number of rows it passes through).
    """
    t = np.asarray(t, float)
    d = np.asarray(d, float)
    if tolerance <= 0 or t.size <= 2:
        return d.copy(), int(t.size)
    keep = _path_rows(t, d, tolerance)
    return np.interp(t, t[keep], d[keep]), int(keep.sum())


def _path_rows(t: np.ndarray, d: np.ndarray, tolerance: float) -> np.ndarray:
    """Douglas-Peucker: the mask of the fewest rows (the first and last among them) whose
    piecewise-linear path passes within ``tolerance`` of every sample."""
    keep = np.zeros(t.size, bool)
    keep[[0, -1]] = True
    stack = [(0, t.size - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = slice(a + 1, b)
        line = d[a] + (d[b] - d[a]) * (t[seg] - t[a]) / (t[b] - t[a])
        err = np.abs(d[seg] - line)
        j = int(np.argmax(err))
        if err[j] > tolerance:
            m = a + 1 + j
            keep[m] = True
            stack += [(a, m), (m, b)]
    return keep

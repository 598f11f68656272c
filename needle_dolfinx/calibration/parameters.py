"""The parameters of a fit: ``--params KEY[=LO:HI][,KEY...]`` against a scene, and their scaling.

More in docs/design.md, "Module notes", `needle_dolfinx.calibration.parameters`.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping, Sequence

__all__ = ["ParamsError", "FitParameter", "RECORDING_KEYS", "parse_params", "apply_params"]


class ParamsError(ValueError):
    """A bad ``--params`` spec; the message is one line naming the key."""


@dataclass(frozen=True)
class FitParameter:
    """One fitted scene key.

    Attributes:
        key: the dotted scene key, e.g. ``tissue.E``.
        start: the starting value (the scene's), SI.
        lower: the lower bound, or -inf.
        upper: the upper bound, or +inf.
        scaling: ``"log"`` or ``"linear"``.
        scale: s of the linear scaling (1 for log).
    """

    key: str
    start: float
    lower: float = -math.inf
    upper: float = math.inf
    scaling: str = "log"
    scale: float = 1.0

    def to_z(self, p: float) -> float:
        """The scaled variable of a value p."""
        return math.log(p) if self.scaling == "log" else p / self.scale

    def from_z(self, z: float) -> float:
        """The value of a scaled variable z."""
        return math.exp(z) if self.scaling == "log" else z * self.scale

    def dp_dz(self, p: float) -> float:
        """dp/dz at p: the factor from scaled to physical sensitivities and errors."""
        return p if self.scaling == "log" else self.scale

    def z_bounds(self) -> tuple[float, float]:
        """The bounds in z (the log of a 0 or absent lower bound is -inf)."""
        if self.scaling == "log":
            lo = math.log(self.lower) if self.lower > 0 else -math.inf
            hi = math.log(self.upper) if math.isfinite(self.upper) else math.inf
            return lo, hi
        return self.lower / self.scale, self.upper / self.scale

    def bounds(self) -> list:
        """[lower, upper] for JSON (None where unbounded)."""
        return [self.lower if math.isfinite(self.lower) else None,
                self.upper if math.isfinite(self.upper) else None]


def _number(text: str, key: str, which: str) -> float:
    text = text.strip()
    if not text:
        return -math.inf if which == "lower" else math.inf
    try:
        v = float(text)
    except ValueError:
        raise ParamsError(f"--params {key}: {which} bound {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ParamsError(f"--params {key}: {which} bound {text!r} must be finite (leave it empty "
                          f"for no bound)")
    return v


#: ``name[i]``: the i-th value of a list-valued key (``layers.puncture_force[1]``).
_ELEMENT = re.compile(r"^(\w+)\[(\d+)\]$")


def split_key(key: str) -> tuple[str, str, int | None]:
    """``section.key`` or ``section.key[i]`` -> (section, key, i or None).

    Raises:
        ParamsError: not of either form.
    """
    if key.count(".") != 1:
        raise ParamsError(f"--params {key!r}: expected a scene key section.key (e.g. tissue.E) or "
                          f"section.key[i] (an element of a list, e.g. layers.puncture_force[1])")
    sec, name = key.split(".")
    m = _ELEMENT.match(name)
    if m:
        return sec, m.group(1), int(m.group(2))
    if "[" in name or "]" in name:
        raise ParamsError(f"--params {key!r}: an element of a list is section.key[i], i = 0, 1, ...")
    return sec, name, None


def _scene_value(scene: Mapping, key: str):
    sec, name, index = split_key(key)
    if sec not in scene or not isinstance(scene[sec], Mapping):
        raise ParamsError(f"--params {key}: unknown section [{sec}]; sections are {', '.join(scene)}")
    if name not in scene[sec]:
        raise ParamsError(f"--params {key}: unknown key; [{sec}] has {', '.join(scene[sec])}")
    v = scene[sec][name]
    if index is not None:
        if not isinstance(v, (list, tuple)):
            raise ParamsError(f"--params {key}: {sec}.{name} is not a list ({v!r})")
        if index >= len(v):
            raise ParamsError(f"--params {key}: {sec}.{name} has {len(v)} value(s) ({v!r}); "
                              f"give them all in the scene first")
        v = v[index]
        if isinstance(v, int) and not isinstance(v, bool):
            v = float(v)  # a list of numbers written with integers
    if isinstance(v, bool) or not isinstance(v, float):
        kind = ("an integer setting" if isinstance(v, int) and not isinstance(v, bool)
                else f"not a number ({type(v).__name__} {v!r})")
        raise ParamsError(f"--params {key}: {kind}; only real-valued scene keys can be fitted")
    if not math.isfinite(v):
        raise ParamsError(f"--params {key}: its scene value {v!r} is not finite")
    return v


def _make(key: str, start: float, lo: float, hi: float) -> FitParameter:
    if lo >= hi:
        raise ParamsError(f"--params {key}={lo:g}:{hi:g}: the lower bound must be below the upper")
    if not lo <= start <= hi:
        raise ParamsError(f"--params {key}: the start {start:g} (the scene's value) is outside its "
                          f"bounds [{lo:g}, {hi:g}]; change the bounds or --set {key}=...")
    if start > 0 and (lo > 0 or lo == -math.inf):
        return FitParameter(key, start, lo, hi, "log", 1.0)
    if math.isfinite(lo) and math.isfinite(hi):
        s = hi - lo
    else:
        s = max(abs(v) for v in (start, lo, hi) if math.isfinite(v)) or 1.0
    return FitParameter(key, start, lo, hi, "linear", s)


#: The keys a fit against a recording sets itself (its motion and its duration): not fittable.
RECORDING_KEYS = ("motion.", "time.t_end")


def parse_params(text: str, scene: Mapping[str, Mapping], fixed: Sequence[str] = ()) -> list[FitParameter]:
    """Parse ``KEY[=LO:HI][,KEY[=LO:HI]...]`` against a scene.

    A bound may be left empty (``tissue.E=1e3:``: no upper bound). The starts are the
    scene's values.

    Args:
        text: the spec, e.g. ``"tissue.E=1e3:1e6,friction.K,needle.depth0=-0.02:0"``.
        scene: the scene as a nested dict, section -> key -> value.
        fixed: prefixes of the keys the caller sets itself (e.g. :data:`RECORDING_KEYS`).

    Returns:
        The parameters in the order given.

    Raises:
        TypeError: ``text`` is not a string.
        ParamsError: an empty spec or item, a key given twice, not ``section.key``, an
            unknown section or key, a key whose value is not a real number, a bound that is
            not a number, inverted (or equal) bounds, a start outside its bounds, a key
            of ``fixed``.
    """
    if not isinstance(text, str):
        raise TypeError(f"--params: a 'KEY[=LO:HI],...' string, not a {type(text).__name__}")
    if not text.strip():
        raise ParamsError("--params: empty; expected KEY[=LO:HI][,KEY...] (e.g. tissue.E,friction.K)")
    out: list[FitParameter] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            raise ParamsError(f"--params {text!r}: an empty item (two commas or a trailing comma)")
        key, eq, rng = (s.strip() for s in item.partition("="))
        if any(p.key == key for p in out):
            raise ParamsError(f"--params: {key} given twice")
        if key.startswith(tuple(fixed)):
            raise ParamsError(f"--params {key}: set by the recording (its motion and duration), "
                              f"so it cannot be fitted")
        start = _scene_value(scene, key)
        lo, hi = -math.inf, math.inf
        if eq:
            if rng.count(":") != 1:
                raise ParamsError(f"--params {item!r}: bounds must be LO:HI (either may be empty)")
            a, b = rng.split(":")
            lo, hi = _number(a, key, "lower"), _number(b, key, "upper")
        out.append(_make(key, float(start), lo, hi))
    return out


def apply_params(scene: Mapping[str, Mapping], params: Mapping[str, float]) -> dict:
    """A copy of a scene (nested dict) with dotted keys set to new values.

    Args:
        scene: section -> key -> value.
        params: dotted key -> value.

    Returns:
        The new nested dict (the input is not changed).
    """
    new = {sec: dict(keys) for sec, keys in scene.items()}
    for dotted, value in params.items():
        sec, key, index = split_key(dotted)
        if index is None:
            new[sec][key] = float(value)
        else:
            values = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in new[sec][key]]
            values[index] = float(value)
            new[sec][key] = values
    return new


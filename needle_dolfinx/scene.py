"""Scenes: every parameter of a run, in SI units, read from TOML and validated up front.

A scene file has the sections below; any key left out takes the default listed here
(``needle-dolfinx run`` writes the resolved scene, every default filled in, next to its
results). Validation happens before any work is done: an unknown key, a wrong type or a
physically invalid value raises :class:`SceneError` with one line naming the key and the
allowed range.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

SCENES_DIR = Path(__file__).resolve().parent / "scenes"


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


def _pos(x):
    return x > 0


def _nonneg(x):
    return x >= 0


def _numbers(x):
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in x)


def _registry():
    from needle_dolfinx.physics import registry  # light: imports no DOLFINx
    return registry


#: The schema: section -> key -> Param. Defaults are the paper's §V.A case where the paper
#: gives them; the others carry their reasoning in ``doc``.
SCHEMA: dict[str, dict[str, Param]] = {
    "scene": {
        "name": Param("paper", str, lambda s: bool(s) and "/" not in s, "a non-empty name without '/'",
                      "name of the scene; results go to results/<name>/ by default"),
    },
    "tissue": {
        "E": Param(20e3, float, _pos, "> 0 Pa", "elastic modulus E, Pa (paper: 20 kPa)"),
        "nu": Param(0.35, float, lambda x: -1 < x < 0.5, "in (-1, 0.5)", "Poisson ratio ν (paper: 0.35)"),
        "c": Param(20e3, float, _nonneg, ">= 0 Pa·s", "viscous modulus c, Pa·s (paper: 20 kPa·s)"),
        "nu_vis": Param(0.35, float, lambda x: -1 < x < 0.5, "in (-1, 0.5)",
                        "viscous Poisson ratio ν_vis (paper: 0.35)"),
        "rho": Param(1000.0, float, _pos, "> 0 kg/m^3",
                     "density, kg/m^3; not in the paper: soft tissue is close to water"),
        "thickness": Param(0.01, float, _pos, "> 0 m",
                           "out-of-plane thickness, m; not in the paper: 10 mm, so forces are in N"),
        "plane": Param("strain", str, lambda s: s in ("strain", "stress"), "'strain' or 'stress'",
                       "2D assumption; not in the paper: plane strain, a block thick out of plane"),
        # Tissue forms (issue 7): needle_dolfinx/physics/registry.py.
        "model": Param("kelvin-voigt", str, lambda s: _registry().is_model_name(s),
                       "'kelvin-voigt', 'zener', 'neo-hookean' or 'module:Class' / 'file.py:Class'",
                       "tissue form: the paper's Kelvin-Voigt (eqs. 3-4); zener: standard linear solid "
                       "(E is its long-time modulus, c and nu_vis unused); neo-hookean: compressible "
                       "neo-Hookean with Kelvin-Voigt viscosity (plane strain)"),
        "E1": Param(20e3, float, _nonneg, ">= 0 Pa",
                    "zener only: modulus E_1 of the Maxwell arm's spring, Pa (instantaneous modulus "
                    "E + E1); not in the paper"),
        "tau": Param(1.0, float, _pos, "> 0 s",
                     "zener only: relaxation time τ = η_1/E_1 of the Maxwell arm, s; not in the paper"),
    },
    "layers": {
        # Layered tissue (issue 7): horizontal layers, top first; [] leaves a key to [tissue].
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
        "width": Param(0.08, float, _pos, "> 0 m", "block width W, m (paper: 80 mm)"),
        "height": Param(0.08, float, _pos, "> 0 m", "block height H, m (paper: 80 mm)"),
        "x_contact": Param(0.04, float, _nonneg, "in [0, width] m",
                           "x of the contact point N_C on the top edge, m (mid-width)"),
        "h": Param(2e-3, float, _pos, "> 0 m and < the block size",
                   "element size, m; not in the paper: 2 mm, 40 elements across the block and 13 along "
                   "the 26 mm needle path"),
        "h_path": Param(0.0, float, _nonneg, ">= 0 m", "element size along the needle path, m; 0: uniform"),
        "degree": Param(1, int, lambda k: k in (1, 2), "1 or 2",
                        "Lagrange degree; 2 remedies volumetric locking near ν = 0.5 (the LCM works on the vertices)"),
    },
    "needle": {
        "radius": Param(0.5e-3, float, _pos, "> 0 m",
                        "needle radius r, m; not in the paper: a 1 mm needle (enters 2πr R_f only)"),
        "angle_deg": Param(90.0, float, lambda a: 0 < a < 180, "in (0, 180) degrees",
                           "θ_pos, angle of the axis to +x, clockwise, 90 = vertical"),
        "depth0": Param(-2e-3, float, lambda x: x <= 0, "<= 0 m",
                        "tip depth at t = 0, m (< 0: starts above the surface); not in the paper: "
                        "2 mm above, as Fig. 9a shows the tip above the tissue before it reaches "
                        "the surface (9b); the needle ends there too, so the tissue that the "
                        "retracting needle lifts can slide off it (9f)"),
    },
    "motion": {
        "speed": Param(0.013, float, _pos, "> 0 m/s", "insertion and retraction speed, m/s (paper: 13 mm/s)"),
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
        "law": Param("sign", str, lambda s: s in ("sign", "tanh", "karnopp", "none"),
                     "'sign', 'tanh', 'karnopp' or 'none'", "friction law (paper eq. 18: 'sign')"),
        "K": Param(50.0, float, _nonneg, ">= 0 N/m",
                   "eq. 18 force per unit contact length, N/m; not in the paper: 1.3 N at 26 mm"),
        "v_s": Param(1e-3, float, _pos, "> 0 m/s", "tanh law: velocity scale, m/s"),
        "C": Param(40.0, float, _nonneg, ">= 0 N/m", "Karnopp: dynamic force per unit length, N/m"),
        "b": Param(0.0, float, _nonneg, ">= 0 N·s/m^2", "Karnopp: viscous coefficient"),
        "D": Param(50.0, float, _nonneg, ">= 0 N/m", "Karnopp: breakaway force per unit length, N/m"),
        "dv": Param(1e-4, float, _pos, "> 0 m/s", "Karnopp: half-width of the stick band, m/s"),
        "implicit": Param(True, bool, None, "true or false",
                          "solve friction with the step, stick-slip exact (false: the paper's "
                          "explicit evaluation from the last state, which chatters where the tissue sticks)"),
    },
    "lcm": {
        "shaft_constraint": Param(True, bool, None, "true or false",
                                  "hold the shaft points on the needle line (eq. 6)"),
        "band_width": Param(0.0, float, _nonneg, ">= 0 m",
                            "half-width of the band of elements along the needle path that the LCM "
                            "tracks, m; 0: 4 mesh.h (the tip must stay inside it)"),
        "probe": Param("N_C", (str, list), None, "'N_C' or [x, y] in m",
                       "node whose relative velocity is recorded (Fig. 10b): N_C or the node nearest [x, y]; "
                       "not in the paper: N_C, the node of Fig. 10d"),
    },
    "time": {
        "dt": Param(1e-3, float, _pos, "> 0 s",
                   "time step Δt, s; not in the paper: 1 ms, the tip moves 13 µm a step (1/150 of "
                   "an element) and the Kelvin-Voigt time c/E = 1 s takes 1000 steps"),
        "rho_inf": Param(0.9, float, lambda x: 0 <= x <= 1, "in [0, 1]",
                         "generalized-α ρ∞; not in the paper: 0.9, a little damping of the "
                         "unresolved highest modes (kicked each time the tip enters an element), "
                         "none of the motion's or the creep's time scales"),
        "t_end": Param(8.0, float, _pos, "> 0 s", "end time, s (the paper's motion ends at 8 s)"),
    },
    "solver": {
        "kind": Param("auto", str, lambda s: s in ("auto", "petsc-lu", "petsc-cholesky", "mumps", "mumps-cholesky",
                                                    "cg-gamg"),
                      "'auto', 'petsc-lu', 'petsc-cholesky', 'mumps', 'mumps-cholesky' or 'cg-gamg'",
                      "factorization of the effective matrix (auto: measured fastest)"),
        "rest_tol": Param(1e-9, float, _pos, "> 0",
                          "skip solves while out of contact and max|u| < rest_tol m, max|v| < rest_tol m/s"),
    },
    "output": {
        "interval": Param(0.05, float, _nonneg, ">= 0 s", "XDMF output interval, s; 0: no field output"),
        "figures": Param(True, bool, None, "true or false", "draw fig9_snapshots.png and fig10.png"),
    },
}


class Scene(dict):
    """A validated scene: ``scene["tissue"]["E"]`` etc., every key present."""

    def get_value(self, dotted: str):
        sec, key = dotted.split(".", 1)
        return self[sec][key]


def defaults() -> Scene:
    """The paper's case with every default."""
    return Scene({s: {k: p.default for k, p in keys.items()} for s, keys in SCHEMA.items()})


def _coerce(sec: str, key: str, value: Any, p: Param):
    name = f"{sec}.{key}"
    kinds = p.kind if isinstance(p.kind, tuple) else (p.kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        want = " or ".join(k.__name__ for k in kinds)
        raise SceneError(f"{name}: expected {want} ({p.allowed}), got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SceneError(f"{name} = {value!r}: must be finite, {p.allowed}")
    if p.check is not None and not p.check(value):
        raise SceneError(f"{name} = {value!r}: must be {p.allowed}")
    return value


def from_dict(data: dict, base: Scene | None = None) -> Scene:
    """Validate a nested dict against :data:`SCHEMA` on top of ``base`` (default: defaults())."""
    scene = Scene({s: dict(v) for s, v in (base or defaults()).items()})
    for sec, keys in data.items():
        if sec not in SCHEMA:
            raise SceneError(f"unknown section [{sec}]; sections are {', '.join(SCHEMA)}")
        if not isinstance(keys, dict):
            raise SceneError(f"[{sec}] must be a table of keys")
        for key, value in keys.items():
            if key not in SCHEMA[sec]:
                raise SceneError(f"unknown key {sec}.{key}; [{sec}] has {', '.join(SCHEMA[sec])}")
            scene[sec][key] = _coerce(sec, key, value, SCHEMA[sec][key])
    _check_consistency(scene)
    return scene


def _check_consistency(s: Scene) -> None:
    """Checks that involve several keys."""
    m, nd, mo = s["mesh"], s["needle"], s["motion"]
    if m["h"] >= min(m["width"], m["height"]):
        raise SceneError(f"mesh.h = {m['h']!r}: must be < the block size min(width, height) = "
                         f"{min(m['width'], m['height'])!r} m")
    if m["h_path"] > m["h"]:
        raise SceneError(f"mesh.h_path = {m['h_path']!r}: must be <= mesh.h = {m['h']!r} m (or 0)")
    if not 0 < m["x_contact"] < m["width"]:
        raise SceneError(f"mesh.x_contact = {m['x_contact']!r}: must be in (0, width = {m['width']!r}) m")
    depth_in = mo["speed"] * mo["t_insert"] + nd["depth0"]
    if mo["table"]:  # a measured motion: its own checks (needle_dolfinx/motion_table.py)
        from needle_dolfinx.motion_table import table_errors
        for err in table_errors(s):
            raise SceneError(err)
        depth_in = _table_depth(s)
    elif depth_in <= 0:
        raise SceneError(f"motion.t_insert = {mo['t_insert']!r}: the needle never reaches the tissue "
                         f"(tip depth {depth_in:.4g} m at the end of insertion); motion.speed * "
                         f"motion.t_insert must be > -needle.depth0 = {-nd['depth0']!r} m")
    depth_out = depth_in - mo["speed"] * mo["t_retract"]
    if not mo["table"] and depth_out < nd["depth0"] - 1e-12 * max(1.0, abs(depth_in)):
        raise SceneError(f"motion.t_retract = {mo['t_retract']!r}: withdraws past the start "
                         f"(must be <= t_insert = {mo['t_insert']!r} s at equal speeds)")
    th = math.radians(nd["angle_deg"])
    tip = (m["x_contact"] + depth_in * math.cos(th), m["height"] - depth_in * math.sin(th))
    margin = max(m["h"], 1e-9)
    if not (margin <= tip[0] <= m["width"] - margin and margin <= tip[1]):
        raise SceneError(f"needle.angle_deg = {nd['angle_deg']!r}: the needle path (depth "
                         f"{depth_in:.4g} m) leaves the tissue; it must stay inside the block "
                         f"(shorten motion.t_insert or change the angle)")
    t = s["time"]
    if t["dt"] >= t["t_end"]:
        raise SceneError(f"time.dt = {t['dt']!r}: must be < time.t_end = {t['t_end']!r} s")
    if s["lcm"]["probe"] != "N_C":
        pr = s["lcm"]["probe"]
        if (not isinstance(pr, list) or len(pr) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in pr)):
            raise SceneError(f"lcm.probe = {pr!r}: must be 'N_C' or [x, y] in m")
        if not (0 <= pr[0] <= m["width"] and 0 <= pr[1] <= m["height"]):
            raise SceneError(f"lcm.probe = {pr!r}: must lie in the block [0, {m['width']!r}] x "
                             f"[0, {m['height']!r}] m")
    for err in _registry().scene_errors(s):  # tissue.model and [layers] (issue 7)
        raise SceneError(err)


def _table_depth(s: Scene) -> float:
    from needle_dolfinx.motion_table import scene_table_motion
    return scene_table_motion(s).max_depth


def resolve_path(path: str | Path) -> Path:
    """A scene file's path: ``path`` itself, or a shipped scene by name (paper.toml, ...)."""
    p = Path(path)
    if not p.is_file() and (SCENES_DIR / p.name).is_file() and p.parent == Path("."):
        return SCENES_DIR / p.name  # a shipped scene by name: paper.toml, fast.toml, ...
    return p


def load(path: str | Path | None = None, overrides: list[str] = ()) -> Scene:
    """Read a scene file (None: the paper's case) and apply ``section.key=value`` overrides."""
    data: dict = {}
    if path is not None:
        p = resolve_path(path)
        if not p.is_file():
            raise SceneError(f"scene file {str(path)!r} not found"
                             + ("" if Path(path).suffix == ".toml" else " (scene files end in .toml)"))
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"{p.name}: not valid TOML: {e}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise SceneError(f"scene file {str(path)!r} cannot be read: {e}") from None
    for item in overrides:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise SceneError(f"--set {item!r}: expected section.key=value")
        dotted, text = item.split("=", 1)
        sec, key = dotted.strip().split(".", 1)
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text  # a bare word is a string
        data.setdefault(sec, {})[key] = value
    table = data.get("motion", {}).get("table") if isinstance(data.get("motion"), dict) else None
    if isinstance(table, str) and table and path is not None and not Path(table).is_absolute():
        data["motion"]["table"] = str(resolve_path(path).resolve().parent / table)  # relative to the scene file
    return from_dict(data)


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

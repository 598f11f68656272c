"""The registry of tissue forms, and the scene checks of tissue.model and [layers].

A scene names a registered form (``kelvin-voigt``, ``zener``, ``neo-hookean``, ``ogden``,
``veronda-westmann``, or any name added with :func:`register`) or, only with the user's
consent (``allow_code``), a class in a file of its own: a scene is data, and one that names
code runs it. Imports no DOLFINx at load time. More in docs/design.md, "Module notes".
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import reprlib
import sys
from pathlib import Path
from typing import Callable, Mapping

#: Registered forms: name -> "module:Class" (imported on use) or the class itself.
MODELS: dict[str, str | type] = {
    "kelvin-voigt": "needle_dolfinx.physics.tissue:KelvinVoigt",
    "zener": "needle_dolfinx.physics.zener:Zener",
    "neo-hookean": "needle_dolfinx.physics.neo_hookean:NeoHookean",
    "ogden": "needle_dolfinx.physics.hyperelastic:Ogden",
    "veronda-westmann": "needle_dolfinx.physics.hyperelastic:VerondaWestmann",
}

#: Models that only support plane strain in planar 2D (no plane stress).
PLANE_STRAIN_ONLY = ("neo-hookean", "ogden", "veronda-westmann")
#: Models with a Prony series (tissue.prony_g, tissue.prony_tau).
PRONY = ("ogden", "veronda-westmann")
#: The most Prony terms a scene may give.
MAX_PRONY = 3
#: The classes of 'module:Class' / 'file.py:Class' specs imported with the user's consent
#: in this process (see :func:`model_class`), by spec.
TRUSTED: dict[str, type] = {}

#: Why a scene that names code is refused without consent (after the spec).
CODE_REFUSED = ("names Python code, which a scene runs only when trusted: pass --allow-code "
                "(in Python allow_code=True, or register the class with needle_dolfinx.register_model)")

#: Registered forms whose internal variables are per cell (DG0): exact for P1 only.
P1_ONLY = ("zener",)


def register(name: str) -> Callable[[type], type]:
    """Class decorator: make a tissue form available as ``tissue.model = name``."""
    def deco(cls: type) -> type:
        MODELS[name] = cls
        return cls
    return deco


def _import_spec(spec: str, base: Path | None = None) -> type:
    mod_name, _, cls_name = spec.rpartition(":")
    if not mod_name or not cls_name:
        raise ValueError(f"tissue.model {spec!r}: expected 'module:Class' or 'file.py:Class'")
    if mod_name.endswith(".py"):
        path = Path(mod_name).expanduser()
        if not path.is_absolute() and base is not None:
            path = Path(base) / path
        path = path.resolve()
        if not path.is_file():
            raise ValueError(f"tissue.model {spec!r}: file {mod_name!r} not found")
        key = f"needle_tissue_{path.stem}_{abs(hash(str(path)))}"
        module = sys.modules.get(key)
        if module is None:
            spec_ = importlib.util.spec_from_file_location(key, path)
            if spec_ is None or spec_.loader is None:
                raise ValueError(f"tissue.model {spec!r}: {mod_name!r} cannot be imported")
            module = importlib.util.module_from_spec(spec_)
            sys.modules[key] = module
            try:
                spec_.loader.exec_module(module)
            except Exception:
                del sys.modules[key]
                raise
    else:
        module = importlib.import_module(mod_name)
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise ValueError(f"tissue.model {spec!r}: {mod_name!r} has no {cls_name!r}") from None


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 160


def _short(value) -> str:
    """A repr for a message, cut to about 160 characters (a spec can be a user's long path)."""
    return _REPR.repr(value)


def names_code(name) -> bool:
    """Whether a tissue.model value names Python code ('module:Class', 'file.py:Class')
    rather than a registered form."""
    return isinstance(name, str) and name not in MODELS and ":" in name


def model_class(name: str, base: Path | None = None, allow_code: bool = False) -> type:
    """The class of a registered name or of a 'module:Class' / 'file.py:Class' spec.

    Args:
        name: the tissue.model value.
        base: folder that a relative 'file.py' is taken from (the scene file's); default
            the working directory.
        allow_code: import a spec's module (it runs); a spec imported so once in this
            process (:data:`TRUSTED`) needs no consent again.

    Raises:
        ValueError: unknown name, a spec without ``allow_code``, or a spec that cannot be
            imported.
    """
    if name in MODELS:
        entry = MODELS[name]
        return _import_spec(entry) if isinstance(entry, str) else entry
    if name in TRUSTED:
        return TRUSTED[name]
    if ":" in name:
        if not allow_code:
            raise ValueError(f"tissue.model {_short(name)}: {CODE_REFUSED}")
        cls = _import_spec(name, base)
        TRUSTED[name] = cls
        return cls
    raise ValueError(f"tissue.model {_short(name)}: unknown; registered forms are {', '.join(MODELS)}")


def interface_errors(cls) -> str | None:
    """What keeps ``cls`` from being a tissue form, or None.

    A form is a class with a ``linear`` attribute, ``mass`` and either the bilinear
    ``stiffness`` and ``damping`` (:class:`needle_dolfinx.physics.tissue.TissueModel`) or
    ``internal_force`` (:class:`needle_dolfinx.physics.forms.TissueForm`).
    """
    if not inspect.isclass(cls):
        return f"is a {type(cls).__name__}, not a class"
    missing = [m for m in ("mass",) if not callable(getattr(cls, m, None))]
    if not hasattr(cls, "linear") and "linear" not in getattr(cls, "__annotations__", {}):
        missing.append("linear")
    bilinear = all(callable(getattr(cls, m, None)) for m in ("stiffness", "damping"))
    if not bilinear and not callable(getattr(cls, "internal_force", None)):
        missing.append("stiffness and damping, or internal_force")
    if missing:
        return f"class {cls.__name__} lacks {', '.join(missing)} (the tissue form interface)"
    return None


def construction_error(cls, params: Mapping[str, object]) -> str | None:
    """Build ``cls`` from the scene's [tissue] values as the run will; None if it builds.

    Args:
        cls: a tissue form class.
        params: the [tissue] values but ``model``.
    """
    try:
        form = construct(cls, params)
    except Exception as e:  # a user's constructor: any error is the scene's
        return f"{cls.__name__}(...) raised {type(e).__name__}: {_short(str(e))[1:-1]}"
    if not isinstance(getattr(form, "linear", None), bool):
        return f"{cls.__name__}(...).linear must be True or False"
    return None


def is_model_name(name: str) -> bool:
    """Cheap syntax check for the scene schema: a registered name or a 'x:Class' spec."""
    return isinstance(name, str) and (name in MODELS or (":" in name and not name.endswith(":")))


def construct(cls: type, params: Mapping[str, object]):
    """Build a form from the parameters its constructor accepts (by keyword)."""
    sig = inspect.signature(cls)
    if any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
        return cls(**params)
    return cls(**{k: v for k, v in params.items() if k in sig.parameters})


# -- scene checks (light: no DOLFINx) -----------------------------------------------------
def _number_list(x) -> bool:
    return isinstance(x, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                       and math.isfinite(v) for v in x)


#: [layers] per-layer values: key -> (check, allowed).
#: The ranges are those of the [tissue] and [friction] keys (needle_dolfinx/scene/schema.py).
LAYER_CHECKS = {
    "E": (lambda x: 1e-3 <= x <= 1e15, "in [1e-3, 1e15] Pa"),
    "nu": (lambda x: -1 < x < 0.5, "in (-1, 0.5)"),
    "c": (lambda x: 0 <= x <= 1e15, "in [0, 1e15] Pa·s"),
    "nu_vis": (lambda x: -1 < x < 0.5, "in (-1, 0.5)"),
    "rho": (lambda x: 1e-3 <= x <= 1e5, "in [1e-3, 1e5] kg/m^3"),
    "E1": (lambda x: 0 <= x <= 1e15, "in [0, 1e15] Pa"),
    "tau": (lambda x: 1e-9 <= x <= 1e6, "in [1e-9, 1e6] s"),
    "K": (lambda x: 0 <= x <= 1e9, "in [0, 1e9] N/m"),
    "friction_scale": (lambda x: 0 <= x <= 1e3, "in [0, 1e3]"),
    "puncture_force": (lambda x: 0 <= x <= 1e6, "in [0, 1e6] N"),
    "cutting_force": (lambda x: 0 <= x <= 1e6, "in [0, 1e6] N"),
}


def prony_errors(t: Mapping, name: str) -> list[str]:
    """Problems of tissue.prony_g/prony_tau/ogden_alpha (one line each; empty if none)."""
    errors = []
    g, tau = t.get("prony_g", []), t.get("prony_tau", [])
    if len(g) != len(tau):
        errors.append(f"tissue.prony_g has {len(g)} values and tissue.prony_tau {len(tau)}: one "
                      f"relaxation time per term")
    if len(g) > MAX_PRONY or len(tau) > MAX_PRONY:
        errors.append(f"tissue.prony_g/prony_tau: at most {MAX_PRONY} terms, got {max(len(g), len(tau))}")
    if any(not 0 <= x <= 1e3 for x in g):
        errors.append(f"tissue.prony_g = {list(g)!r}: every value must be in [0, 1e3]")
    if any(not 1e-6 <= x <= 1e6 for x in tau):
        errors.append(f"tissue.prony_tau = {list(tau)!r}: every value must be in [1e-6, 1e6] s")
    if g and name not in PRONY and name in MODELS:
        errors.append(f"tissue.prony_g: tissue.model = {name!r} has no Prony series; use one of "
                      f"{', '.join(PRONY)}")
    if abs(t.get("ogden_alpha", 6.0)) < 0.1:
        errors.append(f"tissue.ogden_alpha = {t['ogden_alpha']!r}: must be in [-50, 50] with |α| >= 0.1")
    return errors


#: The thinnest layer, in units of mesh.h: the block's mesh must conform to every
#: interface, so a thinner layer is cut into slivers of aspect ratio above 20 (gmsh meshes
#: them, but the stiffness loses digits for nothing the mesh can resolve).
LAYER_MIN_H = 0.05
#: In 3D, the margin of the bounding-box selections of geo/tissue_box.geo, per
#: (width + depth + height): a layer must be thicker than twice it, or a selection takes
#: its neighbour's faces (measured on the 80 mm cube, eps = 24 µm: a layer of 20 µm or less
#: ends in an OpenCASCADE error or in an abort inside DOLFINx's create_mesh, 30 µm meshes).
BOX_SELECT_EPS = 1e-4


def thickness_errors(mesh: Mapping, depths) -> list[str]:
    """The layer that is too thin for the mesh, if any (one line naming layers.depths and
    the smallest thickness allowed).

    Args:
        mesh: the scene's [mesh] (h, height; in 3D width and depth).
        depths: the interfaces' depths below the top surface, increasing in (0, height).
    """
    h, H = float(mesh["h"]), float(mesh["height"])
    smallest = LAYER_MIN_H * h
    why = f"{LAYER_MIN_H:g} mesh.h"
    if mesh.get("dim", 2) == 3:
        box = 2.0 * BOX_SELECT_EPS * (float(mesh["width"]) + float(mesh["depth"]) + H)
        if box > smallest:
            smallest, why = box, f"{2 * BOX_SELECT_EPS:g} (width + depth + height) in 3D"
    levels = [0.0] + [float(d) for d in depths] + [H]
    thick = [b - a for a, b in zip(levels, levels[1:])]
    k = min(range(len(thick)), key=thick.__getitem__)
    if thick[k] >= smallest:
        return []
    where = "the top layer" if k == 0 else "the bottom layer" if k == len(thick) - 1 else f"layer {k}"
    return [f"layers.depths = {reprlib.repr(list(depths))}: {where} is {thick[k]:.4g} m thick, less than the "
            f"smallest allowed {smallest:.4g} m ({why}); make it thicker or use a smaller mesh.h"]


def model_errors(scene: Mapping, code: str = "refuse") -> list[str]:
    """Problems of the scene's tissue.model (one line each; empty if none).

    A class (registered, or named by a spec) is checked against the form interface
    (:func:`interface_errors`) and built once from the scene's values.

    Args:
        scene: the scene.
        code: for a spec that names Python code: ``refuse`` it, ``import`` and check it
            (the user's consent), or ``defer`` its import (checked later with ``import``).
    """
    t = scene["tissue"]
    name = t.get("model", "kelvin-voigt")
    if name in MODELS and isinstance(MODELS[name], str):
        return []  # the package's own forms are known good: nothing to import here
    if names_code(name) and name not in TRUSTED:
        if code == "refuse":
            return [f"tissue.model = {_short(name)}: {CODE_REFUSED}"]
        if code == "defer":
            return []
    try:
        cls = model_class(name, allow_code=True)
    except BaseException as e:  # an unknown name, or a user file that does not import
        if isinstance(e, KeyboardInterrupt):
            raise
        return [f"tissue.model = {_short(name)}: {_short(str(e))[1:-1]}"]
    why = interface_errors(cls) or construction_error(cls, {k: v for k, v in t.items() if k != "model"})
    return [f"tissue.model = {_short(name)}: {why}"] if why else []


def scene_errors(scene: Mapping, code: str = "refuse") -> list[str]:
    """Problems of the tissue.model and [layers] values (one line each; empty if none).

    Args:
        scene: the scene.
        code: how a tissue.model that names Python code is treated (:func:`model_errors`).
    """
    errors = model_errors(scene, code)
    t = scene["tissue"]
    name = t.get("model", "kelvin-voigt")
    if name in PLANE_STRAIN_ONLY and t.get("plane") != "strain":
        errors.append(f"tissue.plane = {t.get('plane')!r}: tissue.model = {name!r} supports 'strain' only")
    errors += prony_errors(t, name)
    degree = scene.get("mesh", {}).get("degree", 1)
    if name in P1_ONLY and degree != 1:
        errors.append(f"mesh.degree = {degree!r}: tissue.model = {name!r} keeps its viscous strain per "
                      f"cell, exact for P1 displacements only; use mesh.degree = 1")
    lay = scene.get("layers")
    if not lay:
        return errors
    depths = lay.get("depths", [])
    height = scene["mesh"]["height"]
    if depths:
        if len(depths) > 6:
            errors.append(f"layers.depths: at most 6 interfaces, got {len(depths)}")
        if any(not 0 < d < height for d in depths) or any(b <= a for a, b in zip(depths, depths[1:])):
            errors.append(f"layers.depths = {reprlib.repr(depths)}: must increase within (0, mesh.height = "
                          f"{height!r}) m")
        else:
            errors += thickness_errors(scene["mesh"], depths)
    n = len(depths) + 1
    for key, vals in lay.items():
        if key == "depths" or not vals:
            continue
        if len(vals) != n:
            errors.append(f"layers.{key}: {len(vals)} values for {n} layers (one per layer, top first, "
                          f"or [] for none)")
            continue
        if key in LAYER_CHECKS:
            check, allowed = LAYER_CHECKS[key]
            bad = [v for v in vals if not check(v)]
            if bad:
                errors.append(f"layers.{key} = {reprlib.repr(vals)}: every value must be {allowed}")
    law = scene.get("friction", {}).get("law")
    if lay.get("K") and law not in ("sign", "tanh"):
        errors.append(f"layers.K applies to friction.law 'sign' or 'tanh', not {law!r}; "
                      f"use layers.friction_scale")
    return errors

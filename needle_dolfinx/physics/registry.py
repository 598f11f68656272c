"""The registry of tissue forms, and the scene checks of tissue.model and [layers].

A scene names its tissue form in ``tissue.model``:

- a registered name: ``kelvin-voigt`` (the paper's, eqs. 3-4; the default), ``zener``
  (standard linear solid, :mod:`.zener`), ``neo-hookean`` (:mod:`.neo_hookean`), or any
  name added with :func:`register`;
- ``package.module:Class`` or ``path/to/file.py:Class``: a form in a file of its own,
  imported when the scene is validated (see ``demos/custom_tissue.py``).

A form class is built from the [tissue] values its constructor accepts (by keyword:
``E, nu, c, nu_vis, rho, thickness, plane, E1, tau``); with a [layers] table, the
parameters that differ between layers arrive as DG0 Functions
(:mod:`needle_dolfinx.physics.layered`), so a form that builds its coefficients with
:func:`needle_dolfinx.physics.forms.coefficient` is layered for free.

Building a scene's mesh, tissue and integrator from these is the application's
(:mod:`needle_dolfinx.simulation.builder`).

This module imports no DOLFINx at load time, so scene validation stays light.
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import sys
from pathlib import Path
from typing import Callable, Mapping

#: Registered forms: name -> "module:Class" (imported on use) or the class itself.
MODELS: dict[str, str | type] = {
    "kelvin-voigt": "needle_dolfinx.physics.tissue:KelvinVoigt",
    "zener": "needle_dolfinx.physics.zener:Zener",
    "neo-hookean": "needle_dolfinx.physics.neo_hookean:NeoHookean",
}

#: Models that only support plane strain.
PLANE_STRAIN_ONLY = ("neo-hookean",)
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


def model_class(name: str, base: Path | None = None) -> type:
    """The class of a registered name or of a 'module:Class' / 'file.py:Class' spec.

    Args:
        name: the tissue.model value.
        base: folder that a relative 'file.py' is taken from (the scene file's); default
            the working directory.

    Raises:
        ValueError: unknown name, or a spec that cannot be imported.
    """
    if name in MODELS:
        entry = MODELS[name]
        return _import_spec(entry) if isinstance(entry, str) else entry
    if ":" in name:
        return _import_spec(name, base)
    raise ValueError(f"tissue.model {name!r}: unknown; registered forms are {', '.join(MODELS)}")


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
        return f"{cls.__name__}(...) raised {type(e).__name__}: {e}"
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


def scene_errors(scene: Mapping) -> list[str]:
    """Problems of the tissue.model and [layers] values (one line each; empty if none).

    A tissue.model that is not a registered name is imported, checked against the form
    interface (:func:`interface_errors`) and built once from the scene's values.
    """
    errors = []
    t = scene["tissue"]
    name = t.get("model", "kelvin-voigt")
    if name not in MODELS:  # registered forms are known good: import only a user's file
        try:
            cls = model_class(name)
        except BaseException as e:  # an unknown name, or a user file that does not import
            if isinstance(e, KeyboardInterrupt):
                raise
            errors.append(f"tissue.model = {name!r}: {e}")
        else:
            why = interface_errors(cls) or construction_error(cls, {k: v for k, v in t.items() if k != "model"})
            if why:
                errors.append(f"tissue.model = {name!r}: {why}")
    if name in PLANE_STRAIN_ONLY and t.get("plane") != "strain":
        errors.append(f"tissue.plane = {t.get('plane')!r}: tissue.model = {name!r} supports 'strain' only")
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
            errors.append(f"layers.depths = {depths!r}: must increase within (0, mesh.height = {height!r}) m")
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
                errors.append(f"layers.{key} = {vals!r}: every value must be {allowed}")
    law = scene.get("friction", {}).get("law")
    if lay.get("K") and law not in ("sign", "tanh"):
        errors.append(f"layers.K applies to friction.law 'sign' or 'tanh', not {law!r}; "
                      f"use layers.friction_scale")
    return errors

"""Layered tissue: per-layer material and friction parameters from gmsh physical groups.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.layered`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.geometry.layered_mesh import LAYER_TAG0, layer_of_depth
from needle_dolfinx.physics import forms
from needle_dolfinx.physics.tissue import KelvinVoigt

#: Per-layer tissue parameters a [layers] table may set (lists, one value per layer).
MATERIAL_KEYS = ("E", "nu", "c", "nu_vis", "rho", "E1", "tau")
#: Per-layer friction keys: K (sign and tanh laws) and a factor on every force parameter.
FRICTION_KEYS = ("K", "friction_scale")


@dataclass(frozen=True)
class Layers:
    """Horizontal layers of the block, top first.

    Attributes:
        depths: interface depths below the top surface, m, increasing (n - 1 for n layers).
        names: layer names (default layer0, layer1, ...).
        material: parameter name -> one value per layer (overrides of the tissue's values).
        friction: "K" and/or "friction_scale" -> one value per layer.
    """

    depths: tuple = ()
    names: tuple = ()
    material: Mapping[str, tuple] = field(default_factory=dict)
    friction: Mapping[str, tuple] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.depths) + 1
        if not self.names:
            object.__setattr__(self, "names", tuple(f"layer{i}" for i in range(n)))
        for key, vals in [("names", self.names), *self.material.items(), *self.friction.items()]:
            if len(vals) != n:
                raise ValueError(f"layers.{key} has {len(vals)} values; {n} layers need {n}")
        bad = set(self.material) - set(MATERIAL_KEYS)
        if bad:
            raise ValueError(f"unknown layer parameters {sorted(bad)}; allowed {MATERIAL_KEYS}")
        bad = set(self.friction) - set(FRICTION_KEYS)
        if bad:
            raise ValueError(f"unknown layer friction keys {sorted(bad)}; allowed {FRICTION_KEYS}")

    @property
    def count(self) -> int:
        return len(self.depths) + 1

    @property
    def tags(self) -> tuple:
        """Cell tag of each layer (as written by layered_block.geo)."""
        return tuple(LAYER_TAG0 + i for i in range(self.count))

    @classmethod
    def from_scene(cls, section: Mapping) -> "Layers":
        """From a scene's [layers] table: empty lists are parameters left to [tissue]."""
        mat = {k: tuple(float(x) for x in section[k]) for k in MATERIAL_KEYS if section.get(k)}
        fr = {k: tuple(float(x) for x in section[k]) for k in FRICTION_KEYS if section.get(k)}
        return cls(depths=tuple(float(x) for x in section.get("depths", ())),
                   names=tuple(section.get("names", ()) or ()), material=mat, friction=fr)

    def values(self, name: str, default: float) -> np.ndarray:
        """The parameter's value in each layer (the default where it is not layered)."""
        if name in self.material:
            return np.asarray(self.material[name], dtype=float)
        return np.full(self.count, float(default))


def cell_layers(tissue_mesh, layers: Layers) -> np.ndarray:
    """Layer index (0 at the top) of every local cell, ghosts included, from the cell tags.

    Args:
        tissue_mesh: a layered tissue mesh (mesh, cell_tags, geometry).
        layers: the layers (their tags and depths).
    """
    msh, ct = tissue_mesh.mesh, tissue_mesh.cell_tags
    tdim = msh.topology.dim
    imap = msh.topology.index_map(tdim)
    n = imap.size_local + imap.num_ghosts
    out = np.full(n, -1, dtype=np.int32)
    for i, tag in enumerate(layers.tags):
        out[ct.find(tag)] = i
    missing = np.flatnonzero(out < 0)
    if missing.size:  # an untagged cell: the layer of its centroid's depth (y in 2D, z in 3D)
        x = msh.geometry.x
        yc = x[compat.geometry_dofmap(msh)[missing], msh.geometry.dim - 1].mean(axis=1)
        top = tissue_mesh.geometry.height
        out[missing] = layer_of_depth(layers.depths, top - yc)
    return out


def piecewise_constant(V_or_mesh, cell_layer: np.ndarray, values: Sequence[float] | np.ndarray,
                       name: str = "") -> fem.Function:
    """A DG0 Function equal to values[layer] on every cell.

    Args:
        V_or_mesh: the mesh (or any space on it).
        cell_layer: layer index per local cell (:func:`cell_layers`).
        values: one value per layer.
        name: Function name (for output).
    """
    msh = getattr(V_or_mesh, "mesh", V_or_mesh)
    Q = fem.FunctionSpace(msh, ("DG", 0))
    fn = fem.Function(Q, name=name)
    dofs = compat.dofmap_array(Q)[:, 0]  # the one dof of each cell
    fn.x.array[dofs] = np.asarray(values, dtype=float)[cell_layer[:len(dofs)]]
    fn.x.scatter_forward()
    return fn


def layered_parameters(base: Mapping[str, float], layers: Layers, tissue_mesh) -> dict:
    """``base`` with every layered parameter replaced by its DG0 field.

    Parameters whose layers all carry the same value stay numbers (no field needed).
    """
    out: dict[str, Any] = dict(base)
    cl = cell_layers(tissue_mesh, layers)
    for name in layers.material:
        vals = layers.values(name, base.get(name, 0.0))
        out[name] = (float(vals[0]) if np.all(vals == vals[0])
                     else piecewise_constant(tissue_mesh.mesh, cl, vals, name=name))
    return out


@dataclass
class LayeredKelvinVoigt(KelvinVoigt):
    """The paper's Kelvin-Voigt tissue (eqs. 3-4) with parameters that may be DG0 fields.

    Same attributes as :class:`KelvinVoigt`; E, nu, c, nu_vis and rho may be DG0 Functions
    (:func:`layered_parameters`). The forms stay bilinear: one factorization.
    """

    def _constants(self, w, *values):
        msh = w.ufl_function_space().mesh
        return [forms.coefficient(msh, x) for x in values]

    @property
    def damping_ratio(self) -> float | None:
        """κ = c/E when C = κ K in every layer, else None (the dynamics checks it)."""
        vals = [self.E, self.nu, self.c, self.nu_vis]
        if any(isinstance(v, fem.Function) for v in vals):
            E, nu, c, nv = (v.x.array if isinstance(v, fem.Function) else np.asarray(v) for v in vals)
            ratio = np.atleast_1d(np.asarray(c) / np.asarray(E))
            if np.all(np.asarray(nv) == np.asarray(nu)) and np.allclose(ratio, ratio.flat[0], rtol=1e-14):
                return float(ratio.flat[0])
            return None
        return super().damping_ratio


class LayeredFrictionLaw:
    """Friction with one law per layer, evaluated per local region by the layer of its cell.

    The LCM calls a law with the R regions' relative velocities (in the chain's order), so
    every member returns R values, region k with the law of the layer of
    ``chain.cells[k]``.

    Args:
        laws: one friction law per layer (same kind).
        cell_layer: layer index of every local cell (:func:`cell_layers`).
        cells: callable returning the current regions' cells (e.g. ``lambda: chain.cells``).
    """

    def __init__(self, laws: Sequence, cell_layer: np.ndarray, cells: Callable[[], np.ndarray]) -> None:
        if len({law.name for law in laws}) != 1:
            raise ValueError("every layer must use the same friction law")
        self.laws = list(laws)
        self.cell_layer = np.asarray(cell_layer)
        self._cells = cells
        self.name = self.laws[0].name
        #: per-region bounds differ between layers: the general active-set iteration
        self.stick_slip = "active-set"

    def region_layers(self) -> np.ndarray:
        """Layer index of each current region."""
        return self.cell_layer[np.asarray(self._cells(), dtype=np.int64)]

    def _per_region(self, fn, v: np.ndarray, *args) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        lay = self.region_layers()
        if lay.size != v.size:
            raise ValueError(f"{v.size} velocities for {lay.size} regions")
        out = np.empty_like(v)
        for i in np.unique(lay):
            k = lay == i
            out[k] = fn(self.laws[i], v[k], *(a[k] for a in args))
        return out

    def __call__(self, v_star: np.ndarray) -> np.ndarray:
        return self._per_region(lambda law, v: law(v), v_star)

    def slip(self, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        return self._per_region(lambda law, v, s: law.slip(v, s), v, np.asarray(s, dtype=float))

    def dslip(self, v: np.ndarray) -> np.ndarray:
        return self._per_region(lambda law, v: law.dslip(v), v)

    @property
    def stick(self):
        """Per-region stick bounds (R,), or None for a law without a stick branch."""
        if self.laws[0].stick is None:
            return None
        return np.array([self.laws[i].stick for i in self.region_layers()], dtype=float)


#: Force parameters of each law that ``friction_scale`` multiplies.
SCALED = {"sign": ("K",), "tanh": ("K",), "karnopp": ("C", "b", "D")}


def layer_friction_params(params: Mapping[str, float], law: str, layers: Layers) -> list[dict]:
    """The friction parameters of each layer: K replaced by layers.K (sign, tanh), then
    the force parameters multiplied by layers.friction_scale."""
    out = []
    for i in range(layers.count):
        p = dict(params)
        if "K" in layers.friction:
            if law not in ("sign", "tanh"):
                raise ValueError(f"layers.K applies to the sign and tanh laws, not {law!r}; "
                                 "use layers.friction_scale")
            p["K"] = layers.friction["K"][i]
        if "friction_scale" in layers.friction:
            for key in SCALED[law]:
                p[key] = p[key] * layers.friction["friction_scale"][i]
        out.append(p)
    return out

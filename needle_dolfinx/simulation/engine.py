"""The structures of a simulation built once and kept for the next run: a fit's engine.

More in docs/design.md, "Fit speed: build once, run many".
"""
from __future__ import annotations

from typing import Callable, Hashable

from needle_dolfinx.dynamics import Dynamics

__all__ = ["Engine"]


class Engine:
    """The mesh, the integrator (its compiled forms, matrices and factorization) and the
    needle band of the last run, reused by the next one whose scene changes only values.

    :func:`~needle_dolfinx.simulation.builder.simulation_parts` asks it for each structure
    with the key of what that structure is built from (the mesh: its geometry, layers,
    degree and communicator; the integrator: the mesh, the tissue model and its settings
    that are not numbers, Δt, ρ∞, the solver; the band: the mesh and the needle's line and
    reach). An equal key reuses the structure: the integrator is reset to rest with the new
    tissue's values (:meth:`~needle_dolfinx.dynamics.base.Dynamics.reset`, which refuses
    forms of another structure); any other key builds it anew. One of each is kept.

    Attributes:
        counts: structure -> [built, reused].
    """

    def __init__(self) -> None:
        self._kept: dict[str, tuple[Hashable, object]] = {}
        self.counts: dict[str, list[int]] = {"mesh": [0, 0], "dynamics": [0, 0], "band": [0, 0]}

    def structure(self, name: str, key: Hashable, build: Callable[[], object]):
        """The structure ``name`` kept under ``key``, or built by ``build()`` and kept."""
        kept = self._kept.get(name)
        if kept is not None and kept[0] == key:
            self.counts[name][1] += 1
            return kept[1]
        self._kept.pop(name, None)  # freed before the new one is built
        value = build()
        self._kept[name] = (key, value)
        self.counts[name][0] += 1
        return value

    def dynamics(self, key: Hashable, tissue, build: Callable[[], Dynamics]) -> Dynamics:
        """The integrator kept under ``key`` reset to rest with ``tissue``'s values, or one
        built by ``build()`` when the key differs or the reset refuses the tissue."""
        kept = self._kept.get("dynamics")
        if kept is not None and kept[0] == key and isinstance(kept[1], Dynamics) and kept[1].reset(tissue):
            self.counts["dynamics"][1] += 1
            return kept[1]
        self._kept.pop("dynamics", None)
        value = build()
        self._kept["dynamics"] = (key, value)
        self.counts["dynamics"][0] += 1
        return value

    def clear(self) -> None:
        """Drop every structure kept."""
        self._kept.clear()

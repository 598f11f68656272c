"""The shaft rows the retracting tip passes back over, their last force faded out by its travel.

Dropped at once (eq. 6 rows of LR_T's entry, eqs. 7-8), their push goes to 0 in one step,
a kick that moves by whole steps as the parameters move the points; applied as a load
φ(t) = min(1, exp(-(d_e - t_tip(t)) / ℓ)) times the rows' last forces, it fades continuously.
More in docs/design.md, "A 7-key fit in minutes" (the release on the way out).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["RowRelease", "FADED"]

#: A release whose factor is below this is forgotten.
FADED = 1e-9


class RowRelease:
    """The released shaft rows' forces, faded over the tip's travel (a load hook).

    Args:
        needle: the rigid needle (``depth(t)``).
        add_to_local: ``add_to_local(f, dofs, values)`` of the band.
        length: the release length ℓ, m (> 0).

    Attributes:
        releases: [(dofs, forces, d_e)]: each release's band dofs, the rows' last forces on
            them (N, on the tissue) and the tip's depth then (m).

    Note:
        Raises ValueError for a length that is not > 0.
    """

    def __init__(self, needle, add_to_local, length: float) -> None:
        if not length > 0:
            raise ValueError(f"RowRelease: length = {length!r} must be > 0 m")
        self.needle, self._add = needle, add_to_local
        self.length = float(length)
        self.releases: list[tuple[np.ndarray, np.ndarray, float]] = []

    def __len__(self) -> int:
        return len(self.releases)

    def leave(self, dofs: np.ndarray, force: np.ndarray, depth: float) -> None:
        """Rows that left the shaft: their last forces on their dofs, summed a dof.

        Args:
            dofs: (m, E) the rows' band dofs; force: (m, E) their forces G_k μ_k there, N.
            depth: the tip's depth at the release, m.
        """
        dofs = np.asarray(dofs, dtype=np.int64).ravel()
        if dofs.size == 0:
            return
        u, inv = np.unique(dofs, return_inverse=True)
        self.releases.append((u, np.bincount(inv, weights=np.asarray(force, float).ravel(), minlength=u.size),
                              float(depth)))

    def factors(self, t: float) -> np.ndarray:
        """φ_e at time t, one a release."""
        tip = self.needle.depth(t)
        return np.array([min(1.0, math.exp(-(d - tip) / self.length)) for _, _, d in self.releases])

    def __call__(self, t: float, f: np.ndarray) -> None:
        """Add Σ_e φ_e(t) F_e to the local load array f; forget the releases faded out."""
        if not self.releases:
            return
        phi = self.factors(t)
        for (dofs, force, _), p in zip(self.releases, phi):
            if p > FADED:
                self._add(f, dofs, p * force)
        self.releases = [r for r, p in zip(self.releases, phi) if p > FADED]

"""Shaft rows that leave as the tip passes back over their point, their last force faded out.

On retraction the chain drops LR_T once the tip is behind its entry point (eqs. 7-8) and
the shaft rows of the points it passed (eq. 6) leave the local system at once: their
forces, the tissue's push on the needle there, go to 0 in one step, the tissue springs
back within it, and the jump moves by whole steps as a parameter moves the points (the
needle force is then not continuous in the parameters). :class:`RowRelease` applies the
rows' last forces F_e = Σ_k G_k μ_k (summed on each dof: rows of near points carry large
opposite multipliers) as a load instead, faded by the tip's travel since the release,

    φ_e(t) = min(1, exp(-(d_e - t_tip(t)) / ℓ)),

d_e the tip's depth at the release, ℓ the release length: one factor of the travel for
every release, so that a row left later, which took over the force of an earlier one,
fades with it and their sum cancels as it did in the rows. Moving a release by one step
changes the load by F_e Δt |ṫ_tip| / ℓ, not by F_e. More in docs/design.md, "A 7-key fit
in minutes".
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

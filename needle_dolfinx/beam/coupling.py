"""The beam's side of the LCM's rows: what the flexible needle adds to the local system.

docs/design.md, "Flexible needle": a shaft point C_k held on the deformed centerline at its
station s_k is the row n⊥_k·(Σ w_i Δu_i - J(s_k) Δq) = r_k, so the beam's entries are
-n⊥_k^T J(s_k) (eq. 6); friction along the local tangent adds -t_k^T J(s_k) (eqs. 12-17).
The local system then sees the beam through its compliance on those rows,
Z = A_b^{-1} Y_b (one banded solve with a right-hand side a row), beside the tissue's
(A^{-1})_TT.
"""
from __future__ import annotations

import numpy as np

__all__ = ["beam_rows", "BeamCompliance"]


def beam_rows(beam, q: np.ndarray, s, directions) -> tuple[np.ndarray, np.ndarray]:
    """The beam's entries -d_k^T J(s_k) of rows along directions d_k at stations s_k.

    Args:
        beam: a ``Beam2D`` or ``Beam3D``.
        q: its dofs.
        s: the stations, (m,), m.
        directions: d_k, (m, dim): the centerline's normal (shaft rows) or tangent
            (friction rows) there.

    Returns:
        (dofs (m, 2 dpn), values (m, 2 dpn)).
    """
    dofs, J = beam.load_matrix(q, s)
    return dofs, -np.einsum("md,mdk->mk", np.atleast_2d(directions), J)


class BeamCompliance:
    """The beam's step matrix A_b factorized on its free dofs, for the rows' compliance.

    Args:
        beam: the beam (its band and dofs a node).
        A: the band of A_b (``NeedleBeam``'s step matrix, or the static tangent).

    Note:
        The base node's dofs are prescribed: rows' entries on them move nothing.
    """

    def __init__(self, beam, A: np.ndarray) -> None:
        self.beam, self.first = beam, beam.dpn
        self._lu = beam.band.factor(A, self.first)

    def columns(self, dofs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Y_b (n_free, m) of rows given as (dofs (m, k), values (m, k)), base dofs dropped."""
        m = dofs.shape[0]
        Y = np.zeros((self.beam.ndof, m))
        np.add.at(Y, (dofs.ravel(), np.repeat(np.arange(m), dofs.shape[1])), values.ravel())
        return Y[self.first:]

    def apply(self, Y: np.ndarray) -> np.ndarray:
        """A_b^{-1} Y on the free dofs (one gbtrs with Y's columns)."""
        return self.beam.band.solve(self._lu, Y)

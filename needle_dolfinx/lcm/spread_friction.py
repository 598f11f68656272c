"""The shaft friction spread over the needle's volume: one friction row a shaft node (eqs. 12-17).

Node i of :class:`~needle_dolfinx.lcm.shaft_nodes.ShaftNodes` carries the contact length
l_i = s_i l_c (its share s_i of the chain's length l_c = Σ_k l_k, eq. 11), its own relative
velocity v*_i = n·v_i - n·v_needle (eq. 13) and the force f_i = q(v*_i) l_i along n (eq. 15):
a uniformly slipping shaft gives q l_c, the line's total. More in docs/design.md,
"The shaft over the needle's radius".
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.lcm.friction_loads import FrictionLoads

__all__ = ["SpreadFriction"]


class SpreadFriction(FrictionLoads):
    """:class:`~needle_dolfinx.lcm.friction_loads.FrictionLoads` on the shaft's nodes.

    Args:
        chain, needle, law, X, state, add_to_local: as for FrictionLoads.
        nodes: the shaft's nodes (:class:`~needle_dolfinx.lcm.shaft_nodes.ShaftNodes`),
            kept up to date by the LCM.
    """

    def __init__(self, chain, needle, law, X: np.ndarray, state, add_to_local, nodes) -> None:
        super().__init__(chain, needle, law, X, state, add_to_local)
        self.nodes = nodes
        #: a row is n on one node's dofs
        self.entries = self.dim
        self.state_size = len(X)

    @property
    def state_keys(self) -> np.ndarray:
        """Each row's stick-slip state is kept at its node."""
        return self.nodes.blocks

    def nodal(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Nodal friction forces along n: (blocks, values), one a shaft node, N.

        Args:
            t: time at which the needle speed is taken (t_{n+1-α_f} in a step).
        """
        blocks = self.nodes.blocks
        if len(self.chain) == 0 or blocks.size == 0:
            self.reset_observables()
            return np.zeros(0, dtype=np.int32), np.zeros(0)
        vel = self.state.v.reshape(-1, self.dim)[blocks] @ self.n
        self.lengths = self.segment_lengths()
        self.v_star = vel - self.needle.speed(t)  # eq. 13 at the node
        self.forces = self.law(self.v_star) * self.lengths  # eq. 15
        return blocks, self.forces

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The rows g_i: (dofs (N, dim), values (N, dim)), n on node i's dofs."""
        b = self.nodes.blocks
        idx = self.dim * b[:, None] + np.arange(self.dim)
        return idx, np.tile(self.n, (len(b), 1))

    def row_values(self) -> np.ndarray:
        """The values of :meth:`rows`, flat: n a node, constant between set changes."""
        return np.tile(self.n, len(self.nodes.blocks))

    def at_node(self, block: int) -> float:
        """The last forces' load at one node, N along n; 0 if it is not on the shaft."""
        b = self.nodes.blocks
        if self.forces.size == 0 or self.forces.size != b.size:
            return 0.0
        hit = np.flatnonzero(b == block)
        return float(self.forces[hit[0]]) if hit.size else 0.0

    def segment_lengths(self) -> np.ndarray:
        """l_i = s_i l_c, l_c the chain's contact length (eq. 11, or axial: see
        :attr:`contact_length`; current coordinates), (N,)."""
        l_c = float(super().segment_lengths().sum())
        return self.nodes.shares * l_c

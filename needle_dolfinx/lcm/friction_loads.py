"""Friction as point loads on the local-region nodes (paper §IV.C.4-5, eqs. 12-17).

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.friction_loads`.
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.numerics.kernels import jit

#: How a region's contact length l_k is measured (:attr:`FrictionLoads.contact_length`):
#: "regions", eq. 11's |C_exit - C_entry|; "axial", the chain's axial length l_c (the tip's
#: depth below N_C along n) shared over the regions by their spans along n.
CONTACT_LENGTHS = ("regions", "axial")


@jit
def _row_values(weights, n):
    """(R, 2 (dim+1) dim) values ½ w_i n_d of g_k, entry (end e, node i, direction d) (eqs. 16-17)."""
    R, nv, dim = weights.shape[0], weights.shape[2], n.size
    val = np.empty((R, 2 * nv * dim))
    for k in range(R):
        for e in range(2):
            for i in range(nv):
                for d in range(dim):
                    val[k, nv * dim * e + dim * i + d] = 0.5 * weights[k, e, i] * n[d]
    return val


@jit
def _row_values_along(weights, directions):
    """:func:`_row_values` with each region's own direction t_k, (R, dim) (a bending needle)."""
    R, nv, dim = weights.shape[0], weights.shape[2], directions.shape[1]
    val = np.empty((R, 2 * nv * dim))
    for k in range(R):
        for e in range(2):
            for i in range(nv):
                for d in range(dim):
                    val[k, nv * dim * e + dim * i + d] = 0.5 * weights[k, e, i] * directions[k, d]
    return val


@jit
def _load_at(nodes, weights, forces, block):
    """Σ_k ½ f_k w over the ends' weights on ``block`` (eqs. 16-17)."""
    acc = 0.0
    for k in range(nodes.shape[0]):
        for e in range(2):
            for i in range(nodes.shape[2]):
                if nodes[k, e, i] == block:
                    acc += 0.5 * forces[k] * weights[k, e, i]
    return acc


@jit
def _lengths(nodes, weights, X, u):
    """l_k = |x_e2 - x_e1| with x_e = Σ_i w_i (X_i + u_i), current coordinates (eq. 11)."""
    R, nv, dim = nodes.shape[0], nodes.shape[2], X.shape[1]
    out = np.empty(R)
    for k in range(R):
        dx = 0.0
        dy = 0.0
        dz = 0.0
        for e, sign in ((0, -1.0), (1, 1.0)):
            for i in range(nv):
                b = nodes[k, e, i]
                w = sign * weights[k, e, i]
                dx += w * (X[b, 0] + u[dim * b])
                dy += w * (X[b, 1] + u[dim * b + 1])
                if dim == 3:
                    dz += w * (X[b, 2] + u[dim * b + 2])
        out[k] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@jit
def _along(nodes, weights, X, u, n, k, e):
    """n·x of end e of region k, x = Σ_i w_i (X_i + u_i) (current coordinates)."""
    dim = X.shape[1]
    acc = 0.0
    for i in range(nodes.shape[2]):
        b = nodes[k, e, i]
        for d in range(dim):
            acc += weights[k, e, i] * (X[b, d] + u[dim * b + d]) * n[d]
    return acc


@jit
def _axial_lengths(nodes, weights, X, u, n):
    """l_k = l_c |s_k| / Σ_j |s_j|: s_k = n·(x_e2 - x_e1) region k's span along the axis,
    l_c = max(n·(x_tip - x_NC), 0) from the first region's entry (N_C) to LR_T's tip end."""
    R = nodes.shape[0]
    out = np.zeros(R)
    if R == 0:
        return out
    s = np.empty(R)
    for k in range(R):
        s[k] = abs(_along(nodes, weights, X, u, n, k, 1) - _along(nodes, weights, X, u, n, k, 0))
    absum = s.sum()
    l_c = _along(nodes, weights, X, u, n, R - 1, 1) - _along(nodes, weights, X, u, n, 0, 0)
    if l_c > 0.0 and absum > 0.0:
        out[:] = s * (l_c / absum)
    return out


class FrictionLoads:
    """The friction of the local regions: their geometry, relative velocities and loads.

    The costly part (the region chain and its weights) is kept up to date by the
    simulation; each call is a few vectorized numpy operations on the R regions.

    Args:
        chain: the region chain (:class:`needle_dolfinx.geometry.regions.RegionChain`).
        needle: the rigid needle (axis ``n``, ``speed(t)``).
        law: friction law q(v*) in N/m (:mod:`needle_dolfinx.physics.friction`).
        X: reference coordinates per block of the chain's numbering (the band), (nb, dim).
        state: holds ``u`` and ``v``, unrolled arrays in the same numbering, read at each
            call (the simulation refreshes them every step).
        add_to_local: ``add_to_local(f, dofs, values)`` adds forces at the chain's dofs
            into a local load array, each on the process that owns it
            (:meth:`needle_dolfinx.geometry.band.NeedleBand.add_to_local`).
    """

    def __init__(self, chain, needle, law, X: np.ndarray, state, add_to_local) -> None:
        self.chain, self.needle, self.law = chain, needle, law
        self.X, self.state, self._add = X, state, add_to_local
        self.n = needle.n
        self.dim = self.n.size
        #: each region's direction t_k, (R, dim), where the needle bends; None: n for all
        self.directions: np.ndarray | None = None
        #: entries of a friction row g_k: 2 ends x (dim + 1) nodes x dim directions (eqs. 16-17)
        self.entries = 2 * (self.dim + 1) * self.dim
        #: the number of stick-slip states kept (:attr:`state_keys`); None: one a band cell
        self.state_size: int | None = None
        #: how l_k is measured, one of :data:`CONTACT_LENGTHS`
        self.contact_length = "regions"
        self.reset_observables()

    @property
    def state_keys(self) -> np.ndarray:
        """Where each friction row's stick-slip state is kept: its region's cell."""
        return self.chain.cells

    def reset_observables(self) -> None:
        """Per-region results of the last call (empty when no contact)."""
        self.lengths = np.zeros(0)
        self.v_star = np.zeros(0)
        self.forces = np.zeros(0)  # f_k along n, N (force on the tissue)

    def set_solution(self, lengths: np.ndarray, v_star: np.ndarray, forces: np.ndarray) -> None:
        """Record the per-region results of an implicit solve (for the observables)."""
        self.lengths, self.v_star, self.forces = lengths, v_star, forces

    def nodal(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Nodal friction forces along n: (blocks (R*2(dim+1),), values (R*2(dim+1),)) in N.

        Args:
            t: time at which the needle speed is taken (t_{n+1-α_f} in a step).
        """
        nodes, weights = self.chain.nodes, self.chain.weights  # (R, 2, dim + 1)
        if len(nodes) == 0:
            self.reset_observables()
            return np.zeros(0, dtype=np.int32), np.zeros(0)
        vel = self.state.v.reshape(-1, self.dim)[nodes] @ self.n  # (R, 2, dim + 1): n·v_i
        v_end = np.einsum("rek,rek->re", weights, vel)  # eqs. 12, 14
        self.lengths = self.segment_lengths()  # eq. 11
        self.v_star = v_end.mean(axis=1) - self.needle.speed(t)  # eq. 13
        self.forces = self.law(self.v_star) * self.lengths  # eq. 15
        values = 0.5 * self.forces[:, None, None] * weights  # eqs. 16-17
        return nodes.ravel(), values.ravel()

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The vectors g_k as sparse rows: (dofs (R, E), values (R, E)), E = 2 (dim + 1) dim.

        Entry (end e, node i, direction d) of region k is dof dim b_i + d with value ½ w_i n_d.
        """
        nodes, weights = self.chain.nodes, self.chain.weights
        R, dim = len(nodes), self.dim
        idx = (dim * nodes[..., None] + np.arange(dim)).reshape(R, 2 * nodes.shape[2] * dim)
        return idx, self._values(weights)

    def _values(self, weights: np.ndarray) -> np.ndarray:
        if self.directions is None:
            return _row_values(weights, self.n)
        return _row_values_along(weights, self.directions)

    def row_values(self) -> np.ndarray:
        """The values of :meth:`rows` alone, flat (R*E,): all that moves between chain changes."""
        return self._values(self.chain.weights).ravel()

    def at_node(self, block: int) -> float:
        """The last forces' nodal load at one node (eqs. 16-17), N along n; 0 if not loaded."""
        if self.forces.size == 0 or self.forces.size != len(self.chain):
            return 0.0
        return float(_load_at(self.chain.nodes, self.chain.weights, self.forces, block))

    def segment_lengths(self) -> np.ndarray:
        """Contact lengths l_k in the current configuration, (R,): eq. 11, or with
        :attr:`contact_length` "axial" the chain's axial length shared by the regions' spans."""
        if self.contact_length == "axial" and len(self.chain):
            return _axial_lengths(self.chain.nodes, self.chain.weights, self.X, self.state.u, self.n)
        return _lengths(self.chain.nodes, self.chain.weights, self.X, self.state.u)



class ExplicitFriction:
    """The paper's explicit friction: a load hook that adds the point loads of
    :meth:`FrictionLoads.nodal`, evaluated from the last state, to the right-hand side.

    The implicit path (the default) does not use it: there the local system solves the
    friction with the step from the same geometry (:meth:`FrictionLoads.rows`).

    Args:
        friction: the friction loads (geometry and law).
    """

    def __init__(self, friction: FrictionLoads) -> None:
        self.friction = friction

    def __call__(self, t: float, f: np.ndarray) -> None:
        """Add the nodal friction forces at time t to the local load array f."""
        fr = self.friction
        blocks, values = fr.nodal(t)
        if blocks.size == 0:
            return
        dofs = (fr.dim * blocks[:, None] + np.arange(fr.dim)).ravel()
        fr._add(f, dofs, (values[:, None] * fr.n).ravel())

"""The local constraints and the friction solved on the factorized tissue matrix.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.local_system`.
"""
from __future__ import annotations

import contextlib
from typing import Any, Iterator, NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph
from scipy.linalg.lapack import dpotrs as potrs, dtrtrs as trtrs

from needle_dolfinx.lcm.columns import GreensColumns, HalfColumns
from needle_dolfinx.lcm.needle_force import solve_lcp
from needle_dolfinx.numerics.kernels import jit
from needle_dolfinx.lcm.stick_slip import solve_stick_slip


#: Singular values of the constraint rows below this fraction of the largest count as zero:
#: constrained points closer than ~RANK_TOL h are one point. Kept apart, their rows'
#: difference would hold the normal displacement *gradient* across a sliver of width ε h,
#: with the targets' rounding (~1e-17 m) over ε as its target: on the paper's scene at
#: h = 0.5 mm, where the needle runs through vertices to within 1e-12..1e-6 h, a tolerance of
#: 1e-12 produced a lateral bottom force of 1.3e-3 N (against 1.6e-7 N, the mesh's own
#: asymmetry) and 0.6 % in the friction; 1e-6 keeps every constraint of the h = 2 mm scene
#: (smallest ratio 6e-5), whose results it leaves unchanged to 1e-9 (docs/design.md).
RANK_TOL = 1e-6

#: Entries of a region's friction column g_k (eqs. 16-17): 2 ends x (dim + 1) nodes x dim
#: directions, by dimension.
G_ENTRIES = {2: 12, 3: 24}
#: Entries of a shaft-constraint row (eq. 6): 2 edge nodes x 2 directions in 2D, 3 face
#: nodes x 3 directions in 3D.
C_ENTRIES = {2: 4, 3: 9}


@jit
def _relative_velocity(du_c, v, a, T, inv_f, y, y_full, c_1, k_v, k_a, speed, ge):
    """w0_k = g_k·(c_1 Δu_c + k_v v_n + k_a a_n) - n·v_needle: v*_k for zero friction (eqs. 12-14).

    Δu_c (on T) only where it moves (y, zero on fixed dofs), the known velocity part (v, a
    band arrays) on all (y_full).
    """
    R = inv_f.size // ge
    w0 = np.empty(R)
    for k in range(R):
        acc = 0.0
        for e in range(ge * k, ge * (k + 1)):
            t = inv_f[e]
            acc += c_1 * du_c[t] * y[e] + (k_v * v[T[t]] + k_a * a[T[t]]) * y_full[e]
        w0[k] = acc - speed
    return w0


@jit
def _update_friction_matrix(Q, inv_f, y, y_old, QY, W, c_1, ge):
    """W = c_1 Y^T Q Y, recomputing the columns of the regions whose rows y differ from y_old.

    QY = Q Y is kept column by column beside W; y_old is updated in place.
    """
    R = inv_f.size // ge
    nT = Q.shape[0]
    moved = np.zeros(R, dtype=np.bool_)
    for k in range(R):
        for e in range(ge * k, ge * (k + 1)):
            if y[e] != y_old[e]:  # NaN after a refresh: all columns are new
                moved[k] = True
                break
    for k in range(R):
        if not moved[k]:
            continue
        for e in range(ge * k, ge * (k + 1)):
            y_old[e] = y[e]
        for t in range(nT):
            acc = 0.0
            for e in range(ge * k, ge * (k + 1)):
                acc += Q[t, inv_f[e]] * y[e]
            QY[t, k] = acc
    for k in range(R):
        if not moved[k]:
            continue
        for j in range(R):
            acc = 0.0
            for e in range(ge * j, ge * (j + 1)):
                acc += y[e] * QY[inv_f[e], k]
            W[j, k] = c_1 * acc
    for k in range(R):  # symmetric up to round-off: keep W exactly symmetric
        if not moved[k]:
            continue
        for j in range(R):
            if moved[j] and j < k:
                w = 0.5 * (W[j, k] + W[k, j])
                W[j, k] = w
                W[k, j] = w
            elif not moved[j]:
                W[k, j] = W[j, k]


@jit
def _constraint_gap(d, val, u, ci, du_T, inv_c, moves):
    """r = d - G_c^T (u_n + Δu_0): what the constraint forces must still close (eq. 6).

    Δu_0 is on T (rows ``inv_c`` of the constraint entries); dofs that do not move have none.
    """
    m = d.size
    ce = val.shape[1]
    r = np.empty(m)
    for k in range(m):
        acc = d[k]
        for j in range(ce):
            t = inv_c[ce * k + j]
            acc -= val[k, j] * u[ci[k, j]]
            if moves[t]:
                acc -= val[k, j] * du_T[t]
        r[k] = acc
    return r


@jit
def _loads_on_T(inv_f, y, y_full, f, nT, ge):
    """(Y_f f with y, with y_full) on T: the forces that move the dofs, and all of them."""
    c_T = np.zeros(nT)
    f_T = np.zeros(nT)
    for e in range(inv_f.size):
        fk = f[e // ge]
        c_T[inv_f[e]] += y[e] * fk
        f_T[inv_f[e]] += y_full[e] * fk
    return c_T, f_T


#: Columns of G_c whose cosine with every other column is at most this are orthogonal to
#: them: their own singular direction (a node's row of the spread shaft), no SVD needed.
ORTHO_TOL = 1e-14
#: Below this many constraint columns one dense SVD and dense products beat the block
#: bookkeeping (scipy.sparse's ~2 ms a build: the line shaft's 30 rows).
DENSE_BELOW = 64


def orthonormal_basis(Yc: np.ndarray, rank_tol: float = RANK_TOL,
                      dense_below: int = DENSE_BELOW) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thin SVD G_c = U Σ V^T of the constraint columns, by blocks.

    Columns orthogonal to all others (cosine <= ORTHO_TOL) are singular directions as they
    stand (u = g/|g|, σ = |g|, v = e_j); the others are split into the groups that overlap
    (connected components of the Gram matrix's pattern) and each group's block has its own
    SVD. Directions with σ <= rank_tol σ_max are dropped.

    Args:
        Yc: the constraint rows as columns on T, (|T|, m).
        rank_tol: relative singular value below which a direction is dropped.
        dense_below: fewer columns than this: one dense SVD of Yc.

    Returns:
        (U, sig, Vt): U (|T|, k) orthonormal, sig (k,), Vt (k, m), k the numerical rank.
    """
    nT, m = Yc.shape
    if m < dense_below:
        U, sig, Vt = np.linalg.svd(Yc, full_matrices=False)
        keep = sig > rank_tol * sig.max(initial=0.0)
        return U[:, keep], sig[keep], Vt[keep]
    Y = scipy.sparse.csc_matrix(Yc)
    G = (Y.T @ Y).tocoo()
    d = np.sqrt(np.maximum(G.diagonal(), 0.0))
    off = G.row != G.col
    link = off & (np.abs(G.data) > ORTHO_TOL * d[G.row] * d[G.col])
    n_comp, label = scipy.sparse.csgraph.connected_components(
        scipy.sparse.coo_matrix((np.ones(int(link.sum())), (G.row[link], G.col[link])), shape=(m, m)),
        directed=False)
    size = np.bincount(label, minlength=n_comp)
    alone = np.flatnonzero(size[label] == 1)
    us, sigs, vts = [Yc[:, alone] / np.where(d[alone] > 0.0, d[alone], 1.0)], [d[alone]], []
    Vt1 = np.zeros((len(alone), m))
    Vt1[np.arange(len(alone)), alone] = 1.0
    vts.append(Vt1)
    for c in np.flatnonzero(size > 1):
        cols = np.flatnonzero(label == c)
        rows = np.flatnonzero(np.any(Yc[:, cols] != 0.0, axis=1))
        u, sg, vt = np.linalg.svd(Yc[np.ix_(rows, cols)], full_matrices=False)
        uu = np.zeros((nT, len(sg)))
        uu[rows] = u
        vv = np.zeros((len(sg), m))
        vv[:, cols] = vt
        us.append(uu)
        sigs.append(sg)
        vts.append(vv)
    U, sig, Vt = np.hstack(us), np.concatenate(sigs), np.vstack(vts)
    keep = sig > rank_tol * sig.max(initial=0.0)
    return U[:, keep], sig[keep], Vt[keep]


class ConstraintBasis:
    """The shaft constraints G_c^T Δu = r (eq. 6) on an orthonormal basis of their span.

    With G_c = U Σ V^T (thin SVD by blocks, :func:`orthonormal_basis`), the equations read
    U^T Δu = Σ^{-1} V^T r (they are consistent) and the constraint forces are G_c μ = U z.
    The Schur matrix U^T A^{-1} U is as well conditioned as (A^{-1})_TT however close the
    constrained points are (see the module docstring), so its Cholesky factor, Q and the
    forces are insensitive to round-off in A^{-1}.

    Args:
        Ainv: the block (A^{-1})_TT, (|T|, |T|).
        Yc: the constraint rows as columns on T, (|T|, m); the rows of dofs that do not
            move are zero.
        rank_tol: relative singular value below which a direction is dropped.
        eliminate: also Q (the tissue as the friction sees it); False: the basis and its
            Schur matrix only (a flexible needle's block joins it,
            :mod:`needle_dolfinx.lcm.beam_system`).
    """

    def __init__(self, Ainv: np.ndarray, Yc: np.ndarray, rank_tol: float = RANK_TOL,
                 eliminate: bool = True) -> None:
        U, sig, Vt = orthonormal_basis(Yc, rank_tol)
        #: (|T|, k) orthonormal basis of the constraint directions, k the numerical rank.
        self.U = U
        self._coords = Vt / sig[:, None]  # Σ^{-1} V^T, (k, m)
        # a few entries a column: the products by its pattern, unless U is small
        Us = scipy.sparse.csc_matrix(U) if U.shape[1] >= DENSE_BELOW else None
        #: A^{-1} U on T.
        self.AU = Ainv @ U if Us is None else np.ascontiguousarray((Us.T @ Ainv.T).T)
        #: the Schur matrix U^T A^{-1} U
        self.S = U.T @ self.AU if Us is None else Us.T @ self.AU
        self._chol = scipy.linalg.cho_factor(self.S, check_finite=False)
        if not eliminate:  # the basis alone (a second block joins the Schur matrix)
            return
        # S = C^T C: A U S^{-1} U^T A = X^T X with X = C^{-T} U^T A (one triangular solve)
        X = trtrs(self._chol[0], self.AU.T, lower=self._chol[1], trans=0 if self._chol[1] else 1)[0]
        #: (A^{-1})_TT with the constraints eliminated: the tissue as the friction sees it.
        self.Q = Ainv - X.T @ X

    def initial(self, r: np.ndarray) -> np.ndarray:
        """z with U z the forces that meet G_c^T Δu = r alone: solve(rhs(r)), (k,)."""
        return self.solve(self._coords @ r)

    def response(self, c: np.ndarray) -> np.ndarray:
        """The change of z that keeps the constraints under other forces c on T: solve(AU^T c)."""
        return self.solve(self.AU.T @ c)

    @property
    def rank(self) -> int:
        """Number of independent constraints."""
        return self.U.shape[1]

    def rhs(self, r: np.ndarray) -> np.ndarray:
        """The right-hand sides r (m,) of G_c^T Δu = r as those of U^T Δu, (k,)."""
        return self._coords @ r

    def solve(self, b: np.ndarray) -> np.ndarray:
        """(U^T A^{-1} U)^{-1} b."""
        # LAPACK's potrs directly: cho_solve's checks cost more than the 30 x 30 solve
        return potrs(self._chol[0], b, lower=self._chol[1])[0]

    @property
    def coordinates(self) -> np.ndarray:
        """Σ^{-1} V^T, (k, m): the rows' right-hand sides in the basis' coordinates."""
        return self._coords

    def multipliers(self, z: np.ndarray) -> np.ndarray:
        """The minimum-norm μ (m,) with G_c μ = U z."""
        return self._coords.T @ z


class LocalSystem:
    """Shaft constraints and (optionally implicit) friction enforced on each tissue solve.

    The integrator reaches it through :class:`needle_dolfinx.lcm.method.LocalConstraintMethod`
    (the :class:`needle_dolfinx.dynamics.base.LCMHook` protocol).

    Args:
        dyn: the tissue dynamics (its ``ksp``, ``halves``, ``scheme``, ``fixed_blocks``,
            ``held_dofs``, ``n_owned``, ``t``).
        band: the needle band; ``state`` holds the band arrays u, v, a at t_n.
        state: refreshed by the simulation at the start of every step.
        shaft: the shaft-constraint rows (band dofs), or None.
        friction: the friction loads (geometry of the regions), or None.
        implicit: solve friction implicitly (stick-slip); False leaves it to the explicit
            load hook, as the paper does.
    """

    def __init__(self, dyn, band, state, shaft=None, friction=None, implicit: bool = True,
                 contact=None, interfaces=()) -> None:
        self.dyn, self.band, self.state = dyn, band, state
        self.shaft, self.friction = shaft, friction
        #: the footprint's unilateral contact before puncture
        #: (:class:`needle_dolfinx.lcm.needle_force.FootprintContact`), or None
        self.contact = contact
        #: the layer interfaces' contacts (:class:`needle_dolfinx.lcm.needle_force.InterfaceContact`)
        self.interfaces = list(interfaces)
        self._ic: Any = None  # the interface contact in the system (engaged), or None
        #: the shaft-constraint forces of the last correction on the dofs ``con_dofs``, N
        self.con_T = np.zeros(0)
        self.con_dofs = np.zeros(0, dtype=np.int64)
        self.implicit = implicit and friction is not None
        #: the columns of A^{-1} on T: on the forward half of the factor where the step
        #: works on it (serial Cholesky), else full columns
        self.columns: HalfColumns | GreensColumns = (HalfColumns(dyn, band) if dyn.halves is not None
                                                     else GreensColumns(dyn, band))
        # v_{n+1} = c_1 Δu + k_v v_n + k_a a_n: the update is linear, unit inputs give it.
        self.c_1 = dyn.scheme.update(1.0, 0.0, 0.0)[0]
        self._k_v = dyn.scheme.update(0.0, 1.0, 0.0)[0]
        self._k_a = dyn.scheme.update(0.0, 0.0, 1.0)[0]
        self._dim = dim = band.dim
        self._ge = G_ENTRIES[dim] if friction is None else friction.entries
        self._ce = C_ENTRIES[dim]
        fixed = np.zeros(dim * band.num_blocks, dtype=bool)
        fixed[band.fixed_dofs(dyn.fixed_blocks, dyn.held_dofs)] = True
        self._fixed = fixed
        self.mu = np.zeros(0)
        self.iterations = 0
        # the last stick-slip state of each friction row's key (its band cell on the line)
        size = None if friction is None else friction.state_size
        self._state = np.full(band.num_cells if size is None else size, np.nan)
        self._m = self._R = 0
        self._k = 0  # footprint contact rows

    @property
    def active(self) -> bool:
        return self._m + self._R + self._k > 0 or self._ic is not None

    def refresh(self) -> None:
        """Rebuild what depends only on the active sets: call when the chain changes.

        The dofs T, their columns, (A^{-1})_TT and everything built from the constraints
        stay the same until the next change; only the friction rows (the tip's weights) move.
        """
        ge, ce = self._ge, self._ce
        ci = self.shaft.idx if self.shaft is not None else np.zeros((0, ce), dtype=np.int64)
        fi = (self.friction.rows()[0] if self.implicit and len(self.friction.chain)
              else np.zeros((0, ge), dtype=np.int64))
        self._m, self._R = len(ci), len(fi)
        ct = self.contact
        self._k = len(ct.blocks) if ct is not None and ct.engaged else 0
        if self._k and self._m + self._R:
            raise RuntimeError("LocalSystem: the footprint contact holds only before the tip enters")
        self._ic = next((ic for ic in self.interfaces if ic.engaged), None)
        if self._k:
            self._refresh_contact()
            return
        if self._ic is not None:
            self._refresh_interface(ci, fi)
            return
        T, inv = np.unique(np.concatenate([ci.ravel(), fi.ravel()]), return_inverse=True)
        self._T, self._ci = T, ci
        self._sel = self.columns.select(T)
        Ainv = self.columns.block(self._sel)  # (A^{-1})_TT
        self._moves = ~self._fixed[T]  # loads on fixed dofs count, but move nothing
        m = self._m
        self._inv_c, self._inv_f = inv[:ce * m], inv[ce * m:]
        self._moves_f = self._moves[self._inv_f]
        self._own_dofs(T)
        Yc = np.zeros((len(T), m))
        self._Q = Ainv
        if m:
            np.add.at(Yc, (self._inv_c, np.repeat(np.arange(m), ce)), self.shaft.val.ravel())
            Yc[~self._moves] = 0.0
            self._basis = ConstraintBasis(Ainv, Yc)
            self._Q = self._basis.Q
        self._Yc = Yc
        self._y = np.full(ge * self._R, np.nan)  # the friction rows Q Y_f and W were built for
        self._QY = np.zeros((len(T), self._R))
        self._W = np.zeros((self._R, self._R))

    def _refresh_interface(self, ci: np.ndarray, fi: np.ndarray) -> None:
        """T with an interface's footprint: the shaft rows, then one row per footprint node
        (n on its dofs, padded to the rows' width with zero entries), then the friction."""
        ic, dim, ce, m = self._ic, self._dim, self._ce, self._m
        k = len(ic.blocks)
        node_dofs = ic.dofs.reshape(k, dim)
        ck = np.concatenate([node_dofs, np.repeat(node_dofs[:, :1], ce - dim, axis=1)], axis=1)
        self._ck_val = np.concatenate([np.tile(ic.needle.n, (k, 1)), np.zeros((k, ce - dim))], axis=1)
        self._ck_ax0 = (ic.X[ic.blocks] - ic.needle.origin) @ ic.needle.n  # (X_i - o)·n
        ci_all = np.concatenate([ci, ck])
        T, inv = np.unique(np.concatenate([ci_all.ravel(), fi.ravel()]), return_inverse=True)
        self._T = T
        self._sel = self.columns.select(T)
        self._Ainv = self.columns.block(self._sel)
        self._moves = ~self._fixed[T]
        self._inv_c_all = inv[:ce * (m + k)].reshape(m + k, ce)
        self._ci_all = ci_all
        self._inv_f = inv[ce * (m + k):]
        self._moves_f = self._moves[self._inv_f]
        self._own_dofs(T)
        self._node_T = inv[ce * m:ce * (m + k)].reshape(k, ce)[:, :dim]  # each node's dofs in T
        self._set_rows(ic.active)

    def _own_dofs(self, T: np.ndarray) -> None:
        """The entries of T this process owns (``_own``; a slice in serial: no selection
        needed) and their local dofs (``_loc``, where it adds their forces)."""
        loc = self.band.local_dofs(T)
        self._own = (loc >= 0) & (loc < self.dyn.n_owned)
        self._loc = loc[self._own]
        if self._own.all():
            self._own = slice(None)

    def _set_rows(self, active: np.ndarray) -> None:
        """The constraint rows for the interface's active set: the shaft rows and the
        footprint nodes in contact; the friction rows' products are rebuilt on them."""
        m, ce = self._m, self._ce
        rows = np.concatenate([np.arange(m), m + np.flatnonzero(active)]).astype(np.int64)
        self._rows_active = active.copy()
        self._ci = self._ci_all[rows]
        self._inv_c = self._inv_c_all[rows].ravel()
        val = self._ck_val[active]
        self._val_rows = val if self.shaft is None else np.concatenate([self.shaft.val, val])
        n_rows = len(rows)
        Yc = np.zeros((len(self._T), n_rows))
        self._Q = self._Ainv
        if n_rows:
            np.add.at(Yc, (self._inv_c, np.repeat(np.arange(n_rows), ce)), self._val_rows.ravel())
            Yc[~self._moves] = 0.0
            self._basis = ConstraintBasis(self._Ainv, Yc)
            self._Q = self._basis.Q
        self._Yc = Yc
        self._y = np.full(self._ge * self._R, np.nan)
        self._QY = np.zeros((len(self._T), self._R))
        self._W = np.zeros((self._R, self._R))

    def _correct_interface(self, du: np.ndarray) -> "LocalLoads":
        """Shaft rows, friction and an interface's unilateral contact on the step.

        An active set on the footprint nodes: the nodes in contact are held as equality
        rows with the shaft rows (g_i = 0), the step solved as without them; a node whose
        force pulls (λ_i < 0) leaves the set, a node that penetrates (g_i < 0) joins it,
        one at a time, until neither (the set is kept for the next step: mostly one pass).
        """
        ic, dyn, st, m, R, T = self._ic, self.dyn, self.state, self._m, self._R, self._T
        t1 = dyn.t + dyn.scheme.dt
        target = ic.targets(t1)  # the tip surface over each footprint node
        du_T = self.columns.restrict(self._sel, du)
        ax_u = ic.axial(st.u)  # (x_i - o)·n at t_n
        cells = self.friction.state_keys if R else None
        state0 = self._state[cells].copy() if R else None
        n = ic.needle.n
        k = len(ic.blocks)
        for _ in range(4 * k + 8):
            if R:
                self._state[cells] = state0
            active = self._rows_active
            d_rows = target[active] - self._ck_ax0[active]
            if self.shaft is not None:
                d_rows = np.concatenate([self.shaft.d, d_rows])
            c_T, f_T, con_T, z_c = self._solve_rows(du_T, d_rows, self._val_rows)
            mu = self._basis.multipliers(z_c) if len(d_rows) else np.zeros(0)
            lam = np.zeros(k)
            lam[active] = mu[m:]
            moved = du_T + (self._Ainv @ c_T if c_T is not None else 0.0)
            moved = moved * self._moves
            gaps = ax_u + moved[self._node_T] @ n - target
            scale = max(float(np.abs(gaps).max()), float(np.abs(target - ax_u).max()), 1e-300)
            pull = np.flatnonzero(active & (lam < 0.0))
            deep = np.flatnonzero(~active & (gaps < -1e-13 * scale))
            if pull.size:
                new = active.copy()
                new[pull[np.argmin(lam[pull])]] = False
            elif deep.size:
                new = active.copy()
                new[deep[np.argmin(gaps[deep])]] = True
            else:
                break
            self._set_rows(new)
        else:
            raise RuntimeError("LocalSystem: the interface contact's active set did not settle")
        ic.active[:] = self._rows_active
        ic.lam = lam
        self.mu = mu[:m]
        con_shaft = self._Yc[:, :m] @ mu[:m] if m else np.zeros(len(T))
        con_contact = con_T - con_shaft if con_T is not None else np.zeros(len(T))
        self.con_T, self.con_dofs = con_shaft, T
        if c_T is not None:
            self.columns.apply(self._sel, c_T, du)
        own = self._own
        pulled = self._pulled_forces(self._Yc[:, :m], mu[:m])
        ext = con_contact if f_T is None else f_T + con_contact  # the needle's push: external
        if pulled is not None:
            ext, con_shaft = ext + pulled, con_shaft - pulled
        return LocalLoads(self._loc, ext[own], con_shaft[own] if m else None)

    def _pulled_forces(self, Yc: np.ndarray, mu: np.ndarray) -> np.ndarray | None:
        """The forces on T of the shaft rows that move their point onto the needle line
        this step (:attr:`ShaftConstraint.pulled`): they do work, so they count as the
        needle's load, not as a reaction. None without such rows."""
        pulled = self.shaft.pulled if self.shaft is not None else None
        if pulled is None or not pulled.any() or len(mu) != len(pulled):
            return None
        return Yc[:, pulled] @ mu[pulled]

    def _solve_rows(self, du_T: np.ndarray, d_rows: np.ndarray, val_rows: np.ndarray):
        """The friction and the constraint rows on T for the increment Δu_0 on T.

        With Δu_c = Δu_0 + A^{-1} G_c μ_0 the increment that meets the rows alone, the
        friction problem is v* = w_0 + W f (at t_{n+1}, see the module docstring), then
        μ = μ_0 - P_cc^{-1} G_c^T A^{-1} Y_f f. Y_f is sparse, 12 (2D) or 24 (3D) entries
        (dof inv_f, region rows_f) a column: its products are by hand.

        Args:
            du_T: Δu_0 on T.
            d_rows, val_rows: the rows' targets and their values on the dofs ``self._ci``.

        Returns:
            (c_T, f_T, con_T, z_c): the forces that move T (None without any), the friction
            loads on T (None without friction), the constraint forces U z on T (None without
            rows), and z.
        """
        dyn, R, T, st = self.dyn, self._R, self._T, self.state
        n_rows = len(d_rows)
        du_c = du_T
        z_c = np.zeros(0)
        c_T = None
        if n_rows:
            cb = self._basis
            r_c = _constraint_gap(d_rows, val_rows, st.u, self._ci, du_T, self._inv_c, self._moves)
            z_c = cb.initial(r_c)
            du_c = du_T + cb.AU @ z_c
        f_T = None
        if R:
            inv_f = self._inv_f
            y_full = self.friction.row_values()
            y = y_full * self._moves_f
            w0 = _relative_velocity(du_c, st.v, st.a, T, inv_f, y, y_full, self.c_1, self._k_v,
                                    self._k_a, self.friction.needle.speed(dyn.t + dyn.scheme.dt), self._ge)
            W = self._friction_matrix(y)
            length = self.friction.segment_lengths()
            cells = self.friction.state_keys
            f, v_star, state, self.iterations = solve_stick_slip(
                self.friction.law, w0, W, length, self._state[cells])
            self._state[cells] = state
            self.friction.set_solution(length, v_star, f)
            c_T, f_T = _loads_on_T(inv_f, y, y_full, f, len(T), self._ge)
            if n_rows:
                z_c = z_c - cb.response(c_T)
        con_T = None
        if n_rows:
            con_T = self._basis.U @ z_c
            c_T = con_T if c_T is None else c_T + con_T
        return c_T, f_T, con_T, z_c

    def _refresh_contact(self) -> None:
        """T = the footprint's dofs, (A^{-1})_TT and the contact's Schur matrix P = G^T A^{-1} G."""
        ct = self.contact
        T = ct.dofs
        self._T, self._ci = T, np.zeros((0, self._ce), dtype=np.int64)
        self._sel = self.columns.select(T)
        Ainv = self.columns.block(self._sel)
        self._moves = ~self._fixed[T]
        self._own_dofs(T)
        k = self._k
        G = np.zeros((len(T), k))  # node i's row: n on its dim dofs
        G[np.arange(len(T)), np.repeat(np.arange(k), self._dim)] = ct.values
        G[~self._moves] = 0.0
        self._G_contact = G
        self._P_contact = G.T @ Ainv @ G
        self._AG_contact = Ainv @ G

    def _correct_contact(self, du: np.ndarray) -> "LocalLoads":
        """The footprint's unilateral contact on the step (see :mod:`.needle_force`)."""
        ct, dyn = self.contact, self.dyn
        du_T = self.columns.restrict(self._sel, du)
        g0 = ct.gaps(self.state.u, du_T * self._moves, dyn.t + dyn.scheme.dt)
        lam = solve_lcp(self._P_contact, g0)
        ct.lam = lam
        c_T = self._G_contact @ lam
        self.columns.apply(self._sel, c_T, du)
        self.con_T, self.con_dofs = np.zeros(0), np.zeros(0, dtype=np.int64)
        # the needle's push is an external load: its work enters the ledger
        return LocalLoads(self._loc, c_T[self._own], None)

    def on_matrix_changed(self) -> None:
        """A changed (a new Newton tangent): forget the columns and rebuild from new ones."""
        self.columns.invalidate()
        self.refresh()

    @contextlib.contextmanager
    def smoothed(self, law) -> Iterator[None]:
        """The friction solved with the smooth ``law`` (a :class:`~needle_dolfinx.physics.
        friction.TanhLaw`) during the block; after it, the regions' warm start in the box
        law's terms: sliding (the force's sign) where |v*| > ``law.v_s``, sticking elsewhere."""
        fr = self.friction
        assert fr is not None  # a stall of the friction needs friction
        kept, fr.law = fr.law, law
        try:
            yield
        finally:
            fr.law = kept
            cells = fr.state_keys
            if len(cells) and len(fr.forces) == len(cells):
                self._state[cells] = np.where(np.abs(fr.v_star) > law.v_s, np.sign(fr.forces), 0.0)

    def snapshot(self) -> tuple:
        """The friction results and multipliers of the last :meth:`correct` (copies)."""
        fr = self.friction
        obs = None if fr is None else (fr.lengths.copy(), fr.v_star.copy(), fr.forces.copy())
        return obs, self.mu.copy()

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        obs, mu = snap
        if self.friction is not None and obs is not None:
            self.friction.set_solution(*obs)
        self.mu = mu

    def _friction_matrix(self, y: np.ndarray) -> np.ndarray:
        """W = c_1 Y_f^T Q Y_f for the friction rows y (R*E values on the dofs inv_f).

        Between chain changes only the regions whose ends moved (the tip's) have new rows:
        their columns of Q Y_f and their rows and columns of W are recomputed, the rest kept.
        """
        _update_friction_matrix(self._Q, self._inv_f, y, self._y, self._QY, self._W, self.c_1, self._ge)
        return self._W

    def correct(self, du: np.ndarray, u: np.ndarray) -> "LocalLoads | None":
        """Add A^{-1} Y z to the unconstrained increment in place; return the local forces.

        ``du`` is the increment as the column class holds it: Δu itself
        (:class:`GreensColumns`) or the forward half F b (:class:`HalfColumns`).
        With Δu_c = Δu_0 + A^{-1} G_c μ_0 the increment that meets the constraints alone,
        the friction problem is v* = w_0 + W f with W = c_1 Y_f^T Q Y_f, and then
        μ = μ_0 - P_cc^{-1} G_c^T A^{-1} Y_f f (all on the basis of :class:`ConstraintBasis`).
        """
        if self.implicit and len(self.friction.chain) == 0:
            self.friction.reset_observables()
        self.con_T = np.zeros(0)
        if not self.active:
            return None
        if self._k:
            return self._correct_contact(du)
        if self._ic is not None:
            return self._correct_interface(du)
        T = self._T
        du_T = self.columns.restrict(self._sel, du)  # Δu_0 on T, the same on every process
        rows = (self.shaft.d, self.shaft.val) if self._m else (np.zeros(0), np.zeros(0))
        c_T, f_T, con_T, z_c = self._solve_rows(du_T, *rows)
        if con_T is not None:
            self.mu = self._basis.multipliers(z_c)
            self.con_T, self.con_dofs = con_T, T
        assert c_T is not None  # active: constraints or friction gave forces on T
        self.columns.apply(self._sel, c_T, du)
        own = self._own
        pull = self._pulled_forces(self._Yc, self.mu) if con_T is not None else None
        if pull is not None:
            f_T = pull if f_T is None else f_T + pull
            con_T = con_T - pull
        return LocalLoads(self._loc, f_T[own] if f_T is not None else None,
                          con_T[own] if con_T is not None else None)


class LocalLoads(NamedTuple):
    """The local forces of a step on the local dofs ``idx`` this process owns, N.

    ``friction`` (G_f f) counts as an external load, ``constraint`` (G_c μ) as a reaction;
    either None if absent.
    """

    idx: np.ndarray
    friction: np.ndarray | None
    constraint: np.ndarray | None

    def dense(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(friction, constraint) as owned arrays of length n."""
        out = np.zeros((2, n))
        for row, vals in enumerate((self.friction, self.constraint)):
            if vals is not None:
                out[row, self.idx] = vals
        return out[0], out[1]

"""The local system of a flexible needle: tissue and beam solved together on the LCM's rows.

The shaft rows (eq. 6) hold the crossing points on the needle's deformed centerline,
friction (eqs. 12-17) acts along its tangent; one step is a Newton iteration on the beam's
dofs with the local problem inside, the needle's compliance added to the tissue's
(docs/design.md, "Module notes": the Schur matrices, where the tip force acts).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dpotrs as potrs

from needle_dolfinx.beam.needle_beam import BeamDidNotConverge
from needle_dolfinx.geometry.line_load import segment_weights
from needle_dolfinx.lcm.shaft_constraint import point_rows
from needle_dolfinx.lcm.local_system import (ConstraintBasis, LocalLoads, LocalSystem, _constraint_gap,
                                             _loads_on_T, _relative_velocity, _update_friction_matrix)
from needle_dolfinx.lcm.stick_slip import solve_stick_slip
from needle_dolfinx.numerics.kernels import jit

__all__ = ["BeamLocalSystem", "MERGE"]

@jit
def _row_values(J, normals, directions, vc, vf):
    """The rows' beam entries from J (stations: m points, then the R regions' 2 ends):
    -n⊥_k^T J(s_k) (eq. 6) and -½ t_k^T J(s_e) at each end (eqs. 12-17)."""
    m, dim, k2 = normals.shape[0], J.shape[1], J.shape[2]
    for r in range(m):
        for j in range(k2):
            acc = 0.0
            for d in range(dim):
                acc -= normals[r, d] * J[r, d, j]
            vc[r, j] = acc
    for r in range(directions.shape[0]):
        for e in range(2):
            st = m + 2 * r + e
            for j in range(k2):
                acc = 0.0
                for d in range(dim):
                    acc -= 0.5 * directions[r, d] * J[st, d, j]
                vf[r, k2 * e + j] = acc


@jit
def _segment_weights_2d(xc, tri, p, d, ell, w):
    """w[i] += ∫ N_i(p + s d) 2 (ell - s)/ell² ds over 0 <= s <= ell on the triangles tri
    (vertex positions in xc): each triangle's interval of s (its barycentric coordinates
    are affine in s), taken in the order of their starts, each from where the last ended
    (a segment along an edge lies in two), two Gauss points a piece (exact); a gap below
    1e-9 ell (the ends' round-off) is the next one's. Returns False where a larger gap is
    left (the segment leaves the triangles)."""
    k = tri.shape[0]
    lo, hi = np.empty(k), np.empty(k)
    lam0, slope = np.empty((k, 3)), np.empty((k, 3))
    for c in range(k):
        # eq. 7 at p, and its derivative along d: ∂/∂s (b - q) x (c - q) = d x (b - c)
        ax, ay = xc[tri[c, 0], 0] - p[0], xc[tri[c, 0], 1] - p[1]
        bx, by = xc[tri[c, 1], 0] - p[0], xc[tri[c, 1], 1] - p[1]
        cx, cy = xc[tri[c, 2], 0] - p[0], xc[tri[c, 2], 1] - p[1]
        tot = (bx * cy - by * cx) + (cx * ay - cy * ax) + (ax * by - ay * bx)
        lam0[c, 0] = (bx * cy - by * cx) / tot
        lam0[c, 1] = (cx * ay - cy * ax) / tot
        lam0[c, 2] = (ax * by - ay * bx) / tot
        slope[c, 0] = (d[0] * (by - cy) - d[1] * (bx - cx)) / tot
        slope[c, 1] = (d[0] * (cy - ay) - d[1] * (cx - ax)) / tot
        slope[c, 2] = (d[0] * (ay - by) - d[1] * (ax - bx)) / tot
        a, b = 0.0, ell
        for i in range(3):
            if slope[c, i] > 0.0:
                a = max(a, -lam0[c, i] / slope[c, i])
            elif slope[c, i] < 0.0:
                b = min(b, -lam0[c, i] / slope[c, i])
            elif lam0[c, i] < 0.0:
                b = -1.0
        lo[c], hi[c] = a, b
    order = np.argsort(lo)
    eps = 1e-9 * ell
    g0, g1 = 0.5 - 0.5 / 3.0 ** 0.5, 0.5 + 0.5 / 3.0 ** 0.5
    done = 0.0
    for c in order:
        if hi[c] <= lo[c] or hi[c] <= done:
            continue
        if lo[c] > done + eps:
            return False
        a, b = done, hi[c]  # from the last end: a round-off gap is the next triangle's
        for g in (g0, g1):
            s = a + g * (b - a)
            wq = (b - a) * (ell - s) / (ell * ell)
            for i in range(3):
                w[tri[c, i]] += wq * (lam0[c, i] + s * slope[c, i])
        done = b
    return done >= ell - eps


@jit
def _scatter(dofs, vals, z, out):
    """out += Σ_r z_r (row r): the rows' forces on the beam."""
    for r in range(dofs.shape[0]):
        for j in range(dofs.shape[1]):
            out[dofs[r, j]] += vals[r, j] * z[r]


@jit
def _gather(dofs, vals, v, out):
    """out_r = (row r)·v."""
    for r in range(dofs.shape[0]):
        acc = 0.0
        for j in range(dofs.shape[1]):
            acc += vals[r, j] * v[dofs[r, j]]
        out[r] = acc


@jit
def _dense(dofs, vals, first, out):
    """out[:, r] = row r on the dofs from ``first`` on (the base's dropped)."""
    for r in range(dofs.shape[0]):
        for j in range(dofs.shape[1]):
            i = dofs[r, j]
            if i >= first:
                out[i - first, r] += vals[r, j]


#: An iteration that cuts the coupled residual less than this fraction rebuilds the beam's
#: block (the needle's matrices kept from step to step otherwise).
REBUILD = 0.1

#: The beam's block is built anew at a step's first iterate once it is R // AGE steps old.
AGE = 20

#: Shaft points closer than MERGE h_min along the needle share one station (see _stations);
#: 0: only points at one station (a region of no length, the path through a vertex). A group
#: is frozen anew each time it gains a point, so a positive MERGE lets go of the points near
#: the tip whenever the path passes near a vertex (0.25: the path's curvature wanders by
#: ± 40 % with the path's place in the mesh; docs/design.md, "Flexible needle").
MERGE = 0.0

#: The tissue's share of the tip force (the cutting force and the bevel face's push) is a
#: line load over SPREAD (m) ahead of the tip along its tangent (``geometry.line_load``): a
#: length of its own, not the mesh's, so that two meshes take one load (it spans several
#: cells of the path's h_path: 10 at 1 mm); 0: the cutting force at the tip's barycentric
#: weights in LR_T and the face's push on the held regions' ends (_tip_shares), where it
#: pairs with the needle's at nearly the same stations and the path follows the mesh
#: (docs/design.md, "Flexible needle").
SPREAD = 10e-3

#: The weights ahead of the tip on the candidate triangles, vectorized (False: the trace).
FAST_AHEAD = True


class BeamLocalSystem(LocalSystem):
    """The local system of :mod:`needle_dolfinx.lcm.local_system` with the needle a beam.

    Args:
        dyn, band, state, shaft, friction: as :class:`LocalSystem` (friction implicit).
        needle: the :class:`~needle_dolfinx.beam.beam_needle.BeamNeedle`.
        chain: the region chain.
        max_iterations: the coupled Newton's limit.
        cuts: the scene has a cutting force (without one no tip force reaches the tissue:
            no blocks ahead of the tip in T).

    Attributes:
        iterations_total, iterations_max: the coupled Newton's iterations over the run
            and the most in one step.
        stage_force: what the stage applies to the base in the last step, at the α level,
            (dpn,) (force, moment).
        tip: the predicted tip (position, tangent) of the step, set by the LCM.
        tissue_load, tissue_load_dofs: the needle's loads on the tissue in the last step at
            the α level (rows, friction and the tip force), N, and their band dofs.
        con_T, friction_T, tip_T: the rows', friction's and the tip force's shares of
            ``tissue_load`` (on its dofs).
    """

    def __init__(self, dyn, band, state, shaft, friction, needle, chain, max_iterations: int = 30,
                 cuts: bool = True) -> None:
        super().__init__(dyn, band, state, shaft, friction, implicit=True)
        self.needle, self.chain, self.cuts = needle, chain, bool(cuts)
        self.max_iterations = int(max_iterations)
        self.builds = 0
        self.iterations_total = self.iterations_max = self.steps = 0
        self.stage_force = np.zeros(needle.elements.dpn)
        self.tip: tuple | None = None
        self._pending: tuple | None = None
        self.tissue_load, self.tissue_load_dofs = np.zeros(0), np.zeros(0, dtype=np.int64)
        self.friction_T, self.tip_T = np.zeros(0), np.zeros(0)
        self._bevel_n = np.zeros(needle.dim)
        self._bevel_ax_n = np.zeros(needle.dim)
        self._ahead_blocks = np.zeros(0, dtype=np.int64)
        self._ahead_w = np.zeros(0)
        self.ahead_misses = 0
        self._s_rows = np.zeros(0)
        self._s_ends = np.zeros((0, 2))
        self._s_pts = np.zeros(0)
        self._dirs = np.zeros((0, band.dim))
        self._mu = np.zeros(0)
        self._frozen: dict = {}  # point key -> (normals, station, depth, normals·displacement) when frozen
        self._members: dict = {}  # point key -> the keys of its station's group when frozen
        self._group = np.zeros(0, dtype=np.int64)
        self._cut: dict = {}  # cell -> the needle's tangent when its region was made
        sc = dyn.scheme
        self._af = sc.alpha_f

    @property
    def active(self) -> bool:
        return self._m > 0

    # -- stations and frozen directions -----------------------------------------------------
    def _stations(self) -> None:
        """s of each region's entry and exit from the contact lengths to the predicted tip
        (eq. 11, coordinates at t_n): the needle's material points in the regions."""
        ch = self.chain
        x = self.band.X + self.state.u.reshape(-1, self.band.dim)
        assert self.tip is not None
        lengths = ch.contact_lengths(x, self.tip[0])
        L = self.needle.length
        entry = L - np.cumsum(lengths[::-1])[::-1]
        exit_ = np.append(entry[1:], L)
        self._s_ends = np.stack([entry, exit_], axis=1)
        # Points not farther apart than MERGE h_min along the needle share their mean
        # station: held at one point of the needle, their rows' difference holds only the
        # tissue (as the rigid needle's).
        gap = np.diff(entry) > MERGE * self.band.topo.h_min
        group = np.concatenate([[0], np.cumsum(gap)])
        mean = np.bincount(group, weights=entry) / np.bincount(group)
        self._s_pts = mean[group]
        self._group = group

    def refresh(self) -> None:
        """At a chain change: the stations, the shaft rows and T (with LR_T's nodes, for the
        tip force), (A^{-1})_TT, the tissue's ConstraintBasis and friction products.

        A point's normals, a region's tangent are frozen when they are made (the needle's
        there, from the predictor): the direction the path was cut in. A point's target is
        kept as the rigid needle's is, g^T u when it was frozen, and it moves with the
        needle's displacement at its station since (:meth:`_targets`), so that no reference
        coordinate's rounding enters it."""
        ch, nd, dim = self.chain, self.needle, self._dim
        R = len(ch)
        if R:
            self._stations()
            # the needle now, where the points lie on it: station s at t_{n+1} was s + the
            # stage's travel at t_n (the needle slides along itself)
            q = nd.beam.state.q
            t1 = self.dyn.t + self.dyn.scheme.dt
            shift = nd.advance(t1)
            ends = self._s_ends + shift
            pts = ch.entry_points
            keys = [point_rows(p)[0] for p in pts]
            # a point is frozen when it is made; the points of a group sharing a station
            # (_stations) share its normal too, frozen anew when the group gains a point, so
            # that their opposite multipliers cancel on the needle
            groups: dict = {}
            for i, g in enumerate(self._group.tolist()):
                groups.setdefault(g, []).append(i)
            fresh: set = set()
            todo = []
            for members in groups.values():
                names = frozenset(keys[i] for i in members)
                if any(keys[i] not in self._frozen or self._members.get(keys[i]) != names for i in members):
                    todo.extend(members)
                    fresh.update(keys[i] for i in members if keys[i] in self._frozen)
                    for i in members:
                        self._members[keys[i]] = names
            if todo:
                s_new = self._s_pts[todo]
                nrm = nd.normals_at(nd.elements.direction(q, s_new + shift))
                disp = self._displacements(q, s_new + shift)
                for j, i in enumerate(todo):
                    self._frozen[keys[i]] = (nrm[j], float(s_new[j]), float(nd.depth(t1)), nrm[j] @ disp[j])
            live = set(keys)
            self._frozen = {key: v for key, v in self._frozen.items() if key in live}
            self._members = {key: v for key, v in self._members.items() if key in live}
            self.shaft.set_points(pts, self.state.u, normals=np.stack([self._frozen[key][0] for key in keys]),
                                  fresh=fresh)
            rows = [self._frozen[keys[i]] for i in self.shaft.point_index]
            self._s_f = np.array([r[1] for r in rows])
            self._depth_f = np.array([r[2] for r in rows])
            self._wn_f = np.array([r[3][j] for r, j in zip(rows, self.shaft.normal_index)])
            cells = ch.cells.tolist()
            new_cells = [r for r, c in enumerate(cells) if c not in self._cut]
            if new_cells:
                tan = nd.elements.direction(q, ends[new_cells].mean(axis=1))
                for j, r in enumerate(new_cells):
                    self._cut[cells[r]] = tan[j]
            self._cut = {c: self._cut[c] for c in cells}
            self._dirs = np.stack([self._cut[c] for c in cells])
        else:
            self.shaft.set_points([], self.state.u)
            self._frozen, self._cut, self._members = {}, {}, {}
            self._dirs = np.zeros((0, dim))
        fr = self.friction
        if fr is not None:
            fr.directions = self._dirs
        ge, ce = self._ge, self._ce
        ci = self.shaft.idx
        fi = fr.rows()[0] if R and fr is not None else np.zeros((0, ge), dtype=np.int64)
        self._m, self._R = len(ci), len(fi)
        # the nodes ahead of the tip carry the tissue's share of the tip force (_ahead; with
        # SPREAD = 0 the regions' ends', _tip_shares)
        self._ahead_blocks = self._ahead_candidates() if R else np.zeros(0, dtype=np.int64)
        self._ahead_cells = self._candidate_cells()
        if self._ahead_blocks.size:
            tip_dofs = (dim * self._ahead_blocks[:, None] + np.arange(dim)).ravel()
        else:
            tip_dofs = (dim * ch.nodes[..., None] + np.arange(dim)).ravel() if R else np.zeros(0, dtype=np.int64)
        T, inv = np.unique(np.concatenate([ci.ravel(), fi.ravel(), tip_dofs]), return_inverse=True)
        self._T, self._ci = T, ci
        m = self._m
        self._inv_c, self._inv_f = inv[:ce * m], inv[ce * m:ce * m + ge * self._R]
        self._inv_tip = inv[ce * m + ge * self._R:]
        if not R:
            return
        self._sel = self.columns.select(T)
        Ainv = self._Ainv = self.columns.block(self._sel)
        self._moves = ~self._fixed[T]
        self._moves_f = self._moves[self._inv_f]
        self._own_dofs(T)
        Yc = np.zeros((len(T), m))
        np.add.at(Yc, (self._inv_c, np.repeat(np.arange(m), ce)), self.shaft.val.ravel())
        Yc[~self._moves] = 0.0
        self._Yc = Yc
        self._basis = ConstraintBasis(Ainv, Yc, eliminate=False)
        b = self._basis
        self._coords = b.coordinates
        self._G_t = np.zeros((self._R, b.rank))  # Y_f^T (A^{-1})_TT U
        self._beam_parts: tuple | None = None  # the beam's block at its last build
        self._age = 0  # steps since it
        X = self.band.X.ravel()
        self._GX = (self.shaft.val * X[ci]).sum(axis=1)  # n⊥·X_C of each row
        self._rows_of = self.shaft.point_index
        self._y = np.full(ge * self._R, np.nan)
        self._AY = np.zeros((len(T), self._R))
        self._W0 = np.zeros((self._R, self._R))
        self._mu = np.zeros(m)
        self._f_last = np.zeros(self._R)

    # -- the beam's rows ----------------------------------------------------------------------
    def _locate(self) -> None:
        """The step's stations on the beam, located once: the shaft points' (m) and the
        friction regions' two ends (2 R)."""
        el = self.needle.elements
        s = np.concatenate([self._s_pts[self._rows_of], self._s_ends.ravel() if self._R else np.zeros(0)])
        self._e, self._xi = el.locate(s)
        k2, m, R = 2 * el.dpn, self._m, self._R
        dofs = el.dpn * self._e[:, None] + np.arange(k2)
        self._dofs_c = np.ascontiguousarray(dofs[:m])
        self._dofs_f = np.ascontiguousarray(dofs[m:].reshape(R, 2 * k2))

    def _beam_rows(self, q: np.ndarray):
        """The rows' beam entries at dofs q: (constraint values (m, 2 dpn), friction values
        (R, 4 dpn)) on ``_dofs_c``, ``_dofs_f``, and the points' displacements x - X (m, dim)."""
        el = self.needle.elements
        _, _, _, J, u = el.stations_located(q, self._e, self._xi)
        vc, vf = np.empty(self._dofs_c.shape), np.empty(self._dofs_f.shape)
        _row_values(J, self.shaft.row_normals, self._dirs if self._R else self._dirs[:0], vc, vf)
        return vc, vf, u[:self._m]

    def _displacements(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """x_b(s) - X(s) at dofs q, the needle extended straight beyond its tip: a point the
        tip reaches within the step is ahead of it at t_n (the predicted tip is so extended)."""
        el = self.needle.elements
        L = el.length
        disp = el.displacements(q, s)
        ahead = s > L
        if ahead.any():
            t_tip = el.direction(q, [L])[0]
            disp[ahead] += (s[ahead] - L)[:, None] * (t_tip - el.axis)[None, :]
        return disp

    def _targets(self, disp: np.ndarray, t1: float) -> np.ndarray:
        """The rows' targets: the frozen g^T u plus n⊥·(x_b(s_k, q, t1) - x_b when frozen),
        from the stations' and the stage's travel along n and the beam's displacements
        ``disp`` at the points (eq. 6 on the moving centerline)."""
        nd = self.needle
        nrm = self.shaft.row_normals
        along = (self._s_pts[self._rows_of] - self._s_f) + (nd.depth(t1) - self._depth_f)
        return self.shaft.d + (nrm @ nd.n) * along + np.einsum("md,md->m", nrm, disp) - self._wn_f

    def _tip_shares(self) -> None:
        """Where the tip force acts on the needle: its axial part, the cutting force, at the
        tip; its lateral part, the bevel face's push, spread over the face's length ℓ behind
        the tip: region r's overlap o_r with [L - ℓ, L] takes the share o_r / Σ o at its
        centroid's station. With SPREAD = 0 the tissue takes the lateral part at the regions'
        ends, split by the centroid's place between them, LR_T's tip end giving its share to
        LR_T's entry (``_tip_end_w``). The shares change continuously as the needle slides."""
        L, ell = self.needle.length, self.needle.bevel_length
        ends = self._s_ends
        lo = np.maximum(ends[:, 0], L - ell)
        hi = np.minimum(ends[:, 1], L)
        o = np.maximum(hi - lo, 0.0)
        total = o.sum()
        if total <= 0.0:  # the tip's region alone, of no length: all at the tip
            o = np.zeros(len(ends))
            o[-1], lo[-1], hi[-1], total = 1.0, L, L, 1.0
        share = o / total
        span = ends[:, 1] - ends[:, 0]
        xi = np.where(span > 0.0, (0.5 * (lo + hi) - ends[:, 0]) / np.where(span > 0.0, span, 1.0), 1.0)
        at = share > 0.0
        self.needle.bevel.stations = 0.5 * (lo + hi)[at]
        self.needle.bevel.shares = share[at]
        w = share[:, None] * np.stack([1.0 - xi, xi], axis=1)  # (R, 2): each end's share
        w[-1, 0] += w[-1, 1]
        w[-1, 1] = 0.0
        self._tip_end_w = w

    def _ahead_candidates(self) -> np.ndarray:
        """The blocks the tissue's tip load may reach until the chain next changes: those
        within 1.5 times LR_T's size of the segment over SPREAD plus that size ahead of the
        predicted tip (by distance, so that mirror images of a path get mirror images)."""
        if SPREAD <= 0.0 or not self.cuts:
            return np.zeros(0, dtype=np.int64)
        assert self.tip is not None
        topo = self.band.topo
        x = self.band.X + self.state.u.reshape(-1, self.band.dim)
        size = np.ptp(x[topo.cell_list[int(self.chain.cells[-1])]], axis=0).max()
        p, d = np.asarray(self.tip[0], dtype=float), np.asarray(self.tip[1], dtype=float)
        r = x - p
        along = np.clip(r @ d, 0.0, SPREAD + size)
        off = r - along[:, None] * d
        return np.flatnonzero(np.einsum("nd,nd->n", off, off) <= (1.5 * size) ** 2).astype(np.int64)

    def _candidate_cells(self) -> np.ndarray:
        """The band's triangles whose vertices are all candidate blocks, as positions in
        ``_ahead_blocks`` (k, 3) (2D; none in 3D: the trace's path)."""
        cand = self._ahead_blocks
        if not cand.size or self._dim != 2:
            return np.zeros((0, 3), dtype=np.int64)
        cells = self.band.topo.cells
        pos = np.searchsorted(cand, cells)
        pos = np.minimum(pos, len(cand) - 1)
        inside = (cand[pos] == cells).all(axis=1)
        return pos[inside].astype(np.int64)

    def _segment_on_candidates(self, x: np.ndarray, p: np.ndarray, d: np.ndarray, ell: float):
        """``segment_weights`` on the candidate triangles (:func:`_segment_weights_2d`): the
        weights on ``_ahead_blocks`` (Σ = 1), or None where the segment leaves them."""
        tri = self._ahead_cells
        if not tri.size:
            return None
        w = np.zeros(len(self._ahead_blocks))
        if not _segment_weights_2d(x[self._ahead_blocks], tri, p, d, ell, w):
            return None
        return w / w.sum()

    def _ahead(self) -> None:
        """The step's weights of the tissue's tip load on the candidate blocks: the P1 shape
        functions along SPREAD ahead of the predicted tip (Σ = 1; a block outside the
        candidates, the tip having moved on since the chain changed, is left out and the rest
        scaled up: ``ahead_misses`` counts those steps)."""
        cand = self._ahead_blocks
        if not cand.size:
            return
        assert self.tip is not None
        topo = self.band.topo
        x = self.band.X + self.state.u.reshape(-1, self.band.dim)
        if FAST_AHEAD:
            w = self._segment_on_candidates(x, np.asarray(self.tip[0], dtype=float),
                                            np.asarray(self.tip[1], dtype=float), SPREAD)
            if w is not None:
                self._ahead_w = w
                return
        blocks, a, _ = segment_weights(topo, x, int(self.chain.cells[-1]), self.tip[0], self.tip[1],
                                       SPREAD)
        at = np.searchsorted(cand, blocks)
        at = np.minimum(at, len(cand) - 1)
        ok = cand[at] == blocks
        if not ok.all():
            self.ahead_misses += 1
        w = np.zeros(len(cand))
        np.add.at(w, at[ok], a[ok])
        self._ahead_w = w / w.sum()

    def _tip_load(self, F: np.ndarray, F_axial: np.ndarray) -> np.ndarray:
        """The tissue's share of the tip force F (its axial part ``F_axial``): minus F along
        the segment ahead of the tip (_ahead), on the entries of the blocks ahead in T; with
        SPREAD = 0 minus the lateral part at the ends' shares (_tip_shares) and minus the
        axial one at LR_T's tip weights, on the entries of the regions' nodes."""
        if self._ahead_blocks.size:
            return -(self._ahead_w[:, None] * F).ravel()
        ch = self.chain
        out = -(self._tip_end_w[:, :, None, None] * ch.weights[..., None] * (F - F_axial))
        out[-1, 1] -= ch.weights[-1, 1][:, None] * F_axial
        return out.ravel()

    # -- one step ----------------------------------------------------------------------------
    def correct(self, du: np.ndarray, u: np.ndarray) -> LocalLoads | None:
        """The coupled step: the beam's Newton with the local problem inside; the tissue's
        increment corrected in place, the beam's step kept for :meth:`commit`."""
        t1 = self.dyn.t + self.dyn.scheme.dt
        self.con_T = np.zeros(0)
        if not self.active:
            if self.friction is not None:
                self.friction.reset_observables()
            self._alone()
            return None
        return self._coupled(du, t1)

    def _tissue_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tissue's friction rows of the step (only LR_T's tip weights move between chain
        changes): (y on the dofs that move, y on all, the regions whose rows moved), with
        Y_f^T (A^{-1})_TT Y_f and G_t = Y_f^T (A^{-1})_TT U brought up to date for them."""
        R, ge = self._R, self._ge
        if not R:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
        y_full = self.friction.row_values()
        y = y_full * self._moves_f
        moved = np.flatnonzero(~(y.reshape(R, ge) == self._y.reshape(R, ge)).all(axis=1))
        _update_friction_matrix(self._Ainv, self._inv_f, y, self._y, self._AY, self._W0, 1.0, ge)
        self._G_t[moved] = self._AY[:, moved].T @ self._basis.U
        return y, y_full, moved

    def _coupled(self, du: np.ndarray, t1: float) -> LocalLoads:
        nd, st = self.needle, self.state
        nb, el = nd.beam, nd.elements
        k, af, c1, ndof = el.dpn, self._af, self.c_1, el.ndof
        loads = nd.loads
        T, R = self._T, self._R
        du_T = self.columns.restrict(self._sel, du)
        self._stations()
        self._locate()
        self._tip_shares()
        self._ahead()
        fr = self.friction
        y, y_full, moved = self._tissue_rows()
        b = self._basis
        # the first iterate: the beam where it is in the stage's frame (its own predictor,
        # Δt v + ½ Δt² a, extrapolates the under-resolved bending modes: 1.5 mm on a 4 mm mesh)
        dq = nb.predictor()
        dq[k:] = 0.0
        q0 = nb.state.q
        speed = nd.speed(t1) * (self._dirs @ nd.n)
        v_b = self._k_v * nb.state.v + self._k_a * nb.state.a
        F_n = self._bevel_n  # the bevel's whole force at t_n (spread over its face: not f_ext's tip node)
        cells = self.chain.cells
        state0 = self._state[cells].copy()
        length = fr.segment_lengths() if R else np.zeros(0)
        v_star = np.zeros(R)
        # the tip force on the tissue (none in a step that does not cut and did not before)
        tip_loaded = nd.cutting_force != 0.0 or bool(F_n.any())
        Ainv_tip = self._Ainv[:, self._inv_tip] * self._moves[self._inv_tip] if tip_loaded else None
        mu, f = self._mu, self._f_last
        w = np.zeros(b.rank)
        last, before = np.inf, np.inf
        coupling, lagged = np.zeros(ndof), np.zeros(ndof)
        dc, df = self._dofs_c, self._dofs_f
        if self._beam_parts is not None:  # the last block with this step's tissue rows
            self._local_matrices(moved)
        self.trace = []
        it, final = 0, False
        while True:
            it += 1
            if it > self.max_iterations:
                raise BeamDidNotConverge(f"the needle and the tissue did not converge in {self.max_iterations} "
                                         f"iterations (step to t = {t1:.6g} s)")
            # the block from the first iterate when the kept one is older than AGE R steps
            # (a build costs ~R iterations; the rows drift as the needle slides)
            build = self._beam_parts is None or (it == 1 and self._age >= max(1, R // AGE))
            Rb, A, scale, f_int, f_ext = nb.evaluate(dq, loads, t1, tangent=build)
            vc, vf, disp = self._beam_rows(q0 + dq)
            coupling[:] = 0.0
            _scatter(dc, vc, mu, coupling)
            _scatter(df, vf, f, coupling)
            # the beam's balance with the last z: below tol of its largest force, done
            size = max(scale, np.abs(coupling[k:]).max())
            resid = np.abs(Rb[k:] + coupling[k:]).max() / size
            self.trace.append(resid)
            if final or (it > 1 and resid <= nb.tol):
                break
            if not build and resid > REBUILD * before:  # the kept block converges too slowly
                A = nb.evaluate(dq, loads, t1)[1]
                build = True
            if build:
                self._build(A, vc, vf)
            before = resid
            lu, vc0, vf0, dc0, df0, Yt, Yf0, Z, Zf = self._beam_parts  # type: ignore[misc]
            chol, SG, W = self._chol, self._SG, c1 * self._W
            lagged[:] = 0.0  # the kept block's rows (on their own elements) times the last z
            _scatter(dc0, vc0, mu, lagged)
            _scatter(df0, vf0, f, lagged)
            dq0 = el.band.solve(lu, Rb[k:] + coupling[k:] - lagged[k:])
            F_alpha = (1.0 - af) * nd.bevel.force + af * F_n
            Fa_alpha = (1.0 - af) * nd.bevel.axial + af * self._bevel_ax_n
            du0 = du_T + Ainv_tip @ self._tip_load(F_alpha, Fa_alpha) if Ainv_tip is not None else du_T
            r_c = _constraint_gap(self._targets(disp, t1), self.shaft.val, st.u, self._ci, du0, self._inv_c,
                                  self._moves)
            w_0 = potrs(chol[0], self._coords @ r_c - Yt.T @ dq0, lower=chol[1])[0]
            du_c = du0 + b.AU @ w_0
            dq_c = dq0 + Z @ w_0
            if R:
                vt = _relative_velocity(du_c, st.v, st.a, T, self._inv_f, y, y_full, c1,
                                        self._k_v, self._k_a, 0.0, self._ge)
                vel = np.empty(R)
                _gather(df, vf, c1 * dq + v_b, vel)
                w0 = vt - speed + vel + c1 * (Yf0.T @ dq_c)
                f, v_star, s_state, _ = solve_stick_slip(fr.law, w0, W, length, state0)
                self._state[cells] = s_state
            w = w_0 - SG @ f
            delta = dq_c + Zf @ f + Z @ (w - w_0)
            dq[k:] += delta
            mu = self._coords.T @ w
            # the corrections below tol of the step's increment: one more evaluation for
            # the forces there (the residual of a stiff beam stalls at its axial round-off)
            final, last = nb.converged(delta, dq, last)
        self._mu, self._f_last = mu, f
        self._age += 1
        self._count(it - 1)
        self._pending = (dq, f_int, f_ext, Rb, coupling.copy())
        if R:
            fr.set_solution(length, v_star, f)
        F_alpha = (1.0 - af) * nd.bevel.force + af * F_n
        Fa_alpha = (1.0 - af) * nd.bevel.axial + af * self._bevel_ax_n
        c_tip = np.zeros(len(T))
        if tip_loaded:
            np.add.at(c_tip, self._inv_tip, self._tip_load(F_alpha, Fa_alpha))
        c_f, f_T = _loads_on_T(self._inv_f, y, y_full, f, len(T), self._ge)
        con_T = b.U @ w
        self.mu = mu
        self.con_T, self.con_dofs = con_T, T
        self.tissue_load, self.tissue_load_dofs = f_T + c_tip + con_T, T  # all of them (fixed dofs too)
        self.friction_T, self.tip_T = f_T, c_tip
        self.columns.apply(self._sel, c_f + con_T + c_tip * self._moves, du)
        own = self._own
        return LocalLoads(self._loc, (f_T + c_tip)[own], con_T[own])

    def _build(self, A: np.ndarray, vc: np.ndarray, vf: np.ndarray) -> None:
        """The beam's block at this iterate: its step matrix A (band) factorized, its
        compliance on the rows (values ``vc``, ``vf``) and the local problem's matrices."""
        el = self.needle.elements
        k = el.dpn
        n_free = el.ndof - k
        lu = el.band.factor(A, k)
        Yc = np.zeros((n_free, self._m))
        _dense(self._dofs_c, vc, k, Yc)
        Yt = Yc @ self._coords.T  # Ỹ, (n_free, k)
        Yf = np.zeros((n_free, self._R))
        _dense(self._dofs_f, vf, k, Yf)
        Z = el.band.solve(lu, Yt)
        Zf = el.band.solve(lu, Yf)
        self._beam_parts = (lu, vc, vf, self._dofs_c, self._dofs_f, Yt, Yf, Z, Zf)
        self._S_b, self._G_b, self._W_b = Yt.T @ Z, Yf.T @ Z, Yf.T @ Zf
        self._chol = scipy.linalg.cho_factor(self._basis.S + self._S_b, check_finite=False)
        self.builds += 1
        self._age = 0
        self._local_matrices(None)

    def _local_matrices(self, moved: np.ndarray | None) -> None:
        """S'^{-1} G'^T and W (without c_1) of the kept beam block and this step's tissue
        rows: all regions (None), or only the rows and columns of ``moved``."""
        G = self._G_t + self._G_b
        chol = self._chol
        if moved is None:
            self._SG = potrs(chol[0], G.T, lower=chol[1])[0] if self._R else np.zeros((self._basis.rank, 0))
            W = self._W0 + self._W_b - G @ self._SG
            self._W = 0.5 * (W + W.T)
            return
        if not moved.size:
            return
        self._SG[:, moved] = potrs(chol[0], G[moved].T, lower=chol[1])[0]
        rows = self._W0[moved] + self._W_b[moved] - G[moved] @ self._SG
        self._W[moved] = rows
        self._W[:, moved] = rows.T
        # the block of the moved regions itself, symmetric
        block = rows[:, moved]
        self._W[np.ix_(moved, moved)] = 0.5 * (block + block.T)

    def _count(self, it: int) -> None:
        self.iterations = it
        self.iterations_total += it
        self.iterations_max = max(self.iterations_max, it)
        self.steps += 1

    def commit(self) -> None:
        """After the step: the beam's state at t_{n+1} and the stage's force at the α level."""
        if self._pending is None:
            return
        dq, f_int, f_ext, Rb, coupling = self._pending
        k = self.needle.elements.dpn
        self.stage_force = -(Rb[:k] + coupling[:k])
        self.needle.beam.accept(dq, f_int, f_ext)
        bevel = self.needle.bevel.force  # of the last evaluation: at the accepted state
        self._bevel_n = bevel.copy() if bevel.size else np.zeros(self.needle.dim)
        ax = self.needle.bevel.axial
        self._bevel_ax_n = ax.copy() if ax.size else np.zeros(self.needle.dim)
        self._pending = None

    def advance(self) -> None:
        """A step with the needle out of the tissue while the tissue rests: the beam alone."""
        self._alone()
        self.commit()

    def _alone(self) -> None:
        """The beam's step with no tissue on it, kept for :meth:`commit`."""
        nb = self.needle.beam
        dq = nb.trial(self.needle.loads)
        self._pending = (dq, *nb.last, nb.residual.copy(), np.zeros(nb.beam.ndof))
        self.tissue_load, self.tissue_load_dofs = np.zeros(0), np.zeros(0, dtype=np.int64)
        self._count(nb.iterations)

    def max_residual(self) -> float:
        """max |n⊥·(x_C - x_b(s))| of the shaft points at the state, m (0 without points)."""
        if not self._m:
            return 0.0
        nd = self.needle
        nb = nd.beam
        _, x_b, _, _ = nd.stations(nb.state.q, self._s_pts[self._rows_of], nb.state.t)  # absolute: the distance
        g = (self.shaft.val * self.state.u[self._ci]).sum(axis=1) + self._GX
        return float(np.abs(g - np.einsum("md,md->m", self.shaft.row_normals, x_b)).max())

    def on_matrix_changed(self) -> None:
        self.columns.invalidate()
        self.refresh()

    def snapshot(self) -> tuple:
        return (super().snapshot(), self._pending, self._mu.copy(), self._f_last.copy(), self._bevel_n.copy(),
                self._bevel_ax_n.copy())

    def restore(self, snap: tuple) -> None:
        base, self._pending, mu, f, bevel_n, axial_n = snap
        super().restore(base)
        self._mu, self._f_last, self._bevel_n, self._bevel_ax_n = mu.copy(), f.copy(), bevel_n.copy(), axial_n.copy()

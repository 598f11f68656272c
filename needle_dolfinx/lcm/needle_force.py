"""The force a needle's load cell measures: pre-puncture contact, puncture and cutting.

More in docs/design.md, "Module notes", `needle_dolfinx.lcm.needle_force`.
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.geometry.tip_shape import TipShape

__all__ = ["solve_lcp", "footprint_blocks", "interface_blocks", "interface_triangles", "FootprintContact",
           "InterfaceContact", "Cutting", "CUT_TOL", "CAP_GAP"]

#: While the tip indents an interface its region ends this fraction of an element above the
#: interface (where the axis crosses it in the current configuration), so that the region
#: stays in the upper layer.
CAP_GAP = 1e-6

#: A tip that returns to the deepest depth so far, to round-off in the motion's depths
#: (1e-17 m), cuts nothing: it must pass it by more than this, m.
CUT_TOL = 1e-12


def solve_lcp(P: np.ndarray, g0: np.ndarray, max_iter: int = 100) -> np.ndarray:
    """λ >= 0 with g = g0 + P λ >= 0 and λ·g = 0, for P symmetric positive definite.

    Active-set (principal pivoting) iterations: solve P_AA λ_A = -g0_A on the active set A,
    drop the most negative multiplier or add the most penetrated inactive row. For the few
    footprint nodes it ends in one or two iterations.

    Args:
        P: (k, k) the Schur matrix G^T A^{-1} G.
        g0: (k,) the gaps without contact forces.
        max_iter: bound on the iterations (RuntimeError past it).

    Returns:
        λ, (k,).
    """
    k = g0.size
    lam = np.zeros(k)
    if k == 0:
        return lam
    scale = max(np.abs(g0).max(), 1e-300)
    tol = 1e-13 * scale
    active = g0 < 0.0
    for _ in range(max_iter):
        lam[:] = 0.0
        A = np.flatnonzero(active)
        if A.size:
            lam[A] = np.linalg.solve(P[np.ix_(A, A)], -g0[A])
        if A.size and lam[A].min() < 0.0:
            active[A[np.argmin(lam[A])]] = False
            continue
        g = g0 + P @ lam
        g[active] = 0.0
        if g.min() < -tol:
            active[np.argmin(g)] = True
            continue
        return lam
    raise RuntimeError("solve_lcp: the active set did not settle")


def footprint_blocks(X: np.ndarray, o: np.ndarray, nc_block: int, radius: float,
                     surface_y: float, tol: float) -> np.ndarray:
    """The band blocks of the needle's footprint on the top surface (2D or 3D).

    Args:
        X: reference coordinates of the band blocks, (nb, dim).
        o: reference position of N_C, (dim,).
        nc_block: band block of N_C (always in the footprint).
        radius: the needle radius r, m.
        surface_y: the top surface's last coordinate (y in 2D, z in 3D), m.
        tol: distance below which a node counts as on the surface, m.

    Returns:
        Sorted band blocks on the surface within r of N_C (2D: |x - o_x| <= r; 3D: the
        distance in the top face's plane), N_C included.
    """
    on_top = np.abs(X[:, -1] - surface_y) <= tol
    if X.shape[1] == 2:
        dist = np.abs(X[:, 0] - o[0])
    else:
        dist = np.hypot(X[:, 0] - o[0], X[:, 1] - o[1])
    under = on_top & (dist <= radius * (1.0 + 1e-12))
    return np.union1d(np.flatnonzero(under), [nc_block]).astype(np.int64)


def interface_triangles(cells: np.ndarray, X: np.ndarray, level: float, tol: float) -> np.ndarray:
    """The triangles of a horizontal interface: the faces of the band's tetrahedra whose
    three vertices lie on it (3D).

    Args:
        cells: the band's tetrahedra as band blocks, (nc, 4).
        X: reference coordinates of the band blocks, (nb, 3).
        level: the interface's z, m.
        tol: distance below which a node counts as on the interface, m.

    Returns:
        (nt, 3) sorted block triples, each triangle once.
    """
    on = np.abs(X[:, 2] - level) <= tol
    faces = np.asarray(cells, dtype=np.int64)[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3)
    faces = np.sort(faces[on[faces].all(axis=1)], axis=1)
    return np.unique(faces, axis=0) if len(faces) else np.zeros((0, 3), dtype=np.int64)


def _barycentric(T: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Barycentric weights of the point q in the triangles T (in a plane), (nt, 3)."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    det = np.where(det == 0.0, np.inf, det)  # a degenerate triangle contains nothing
    w1 = ((q[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (q[1] - a[:, 1])) / det
    w2 = ((b[:, 0] - a[:, 0]) * (q[1] - a[:, 1]) - (q[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    return np.column_stack([1.0 - w1 - w2, w1, w2])


def interface_blocks(X: np.ndarray, o: np.ndarray, n: np.ndarray, depth: float, radius: float,
                     tol: float, cells: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The band blocks of the needle's footprint on a horizontal layer interface (2D or 3D).

    Args:
        X: reference coordinates of the band blocks, (nb, dim).
        o: reference position of N_C (on the top surface), (dim,).
        n: the needle axis (into the tissue), (dim,).
        depth: the interface's depth below the top surface, m.
        radius: the needle radius r, m.
        tol: distance below which a node counts as on the interface, m.
        cells: 3D: the band's tetrahedra as band blocks, (nc, 4), whose faces on the
            interface are its triangles; None: the Delaunay triangulation of its nodes.

    Returns:
        (blocks, edge): the sorted blocks within r of p on the interface (2D: |x - p_x|; 3D:
        the distance in the interface's plane), p where the axis crosses it, with the
        interface nodes bracketing p; and those bracketing blocks. 2D: the two nodes nearest
        to p on either side of it (the edge the axis crosses). 3D: the three corners of the
        interface triangle that contains p. One node if a node is at p (within tol).

    Raises:
        ValueError: no band node on the interface (the band does not reach it), or in 3D
            none at p and no triangle of them around p.
    """
    dim = X.shape[1]
    level = o[-1] - depth
    on = np.flatnonzero(np.abs(X[:, -1] - level) <= tol)
    if on.size == 0:
        raise ValueError(f"interface_blocks: no band node on the interface {depth!r} m deep")
    p = o + depth / -n[-1] * n
    if dim == 2:
        dx = X[on, 0] - p[0]
        under = on[np.abs(dx) <= radius * (1.0 + 1e-12)]
        left, right = on[dx <= 0], on[dx >= 0]
        edge = [b[np.argmin(np.abs(X[b, 0] - p[0]))] for b in (left, right) if b.size]
        edge_arr = np.unique(np.asarray(edge, dtype=np.int64))
        return np.union1d(under, edge_arr).astype(np.int64), edge_arr
    lat = X[on, :2] - p[:2]
    dist = np.hypot(lat[:, 0], lat[:, 1])
    under = on[dist <= radius * (1.0 + 1e-12)]
    if dist.min() <= tol:
        edge_arr = on[[int(np.argmin(dist))]].astype(np.int64)
    else:
        if cells is not None:
            tris = interface_triangles(cells, X, level, tol)
        else:
            from scipy.spatial import Delaunay  # the interface's nodes without the mesh's cells
            try:
                tris = on[Delaunay(X[on, :2]).simplices]
            except Exception:  # fewer than 3 nodes, or all on a line
                tris = np.zeros((0, 3), dtype=np.int64)
        w = _barycentric(X[tris][:, :, :2], p[:2]) if len(tris) else np.zeros((0, 3))
        inside = np.flatnonzero(w.min(axis=1) >= -1e-12) if len(tris) else np.zeros(0, dtype=np.int64)
        if inside.size == 0:
            raise ValueError(f"interface_blocks: no band triangle of the interface {depth!r} m deep "
                             f"around the axis at {p.tolist()}")
        edge_arr = np.sort(tris[inside[0]]).astype(np.int64)
    return np.union1d(under, edge_arr).astype(np.int64), edge_arr


class FootprintContact:
    """The unilateral contact of the footprint nodes with the blunt tip before puncture.

    Args:
        blocks: band blocks of the footprint (:func:`footprint_blocks`).
        X: reference coordinates of the band blocks, (nb, dim).
        needle: the rigid needle (origin o, axis n, depth(t)).
        puncture_force: the axial contact force at which the tip punctures, N (> 0).
        shape: the tip's shape (None: flat).
        centre: the footprint's centre on the axis, (dim,) (None: the needle's origin).
        along_face: hold a bevel's nodes along its face normal ν (False: along n).

    Attributes:
        lift: z_i, the tip surface's height above the apex at each footprint node, m
            (zeros for a flat tip).
        shaped: whether the tip is not flat (a flat tip skips the heights' arithmetic).
        engaged: whether the contact rows are in the local system this step.
        punctured: whether the tip has punctured the surface.
        tilted: whether the rows are a bevel's face normal ν rather than n.
        normal: ν, the direction of the contact rows (n but for a bevel's face), (dim,).
        lam: the contact forces of the last step per footprint node, N along ν.
        puncture_step: the integrator's step count at puncture (None before).
    """

    def __init__(self, blocks: np.ndarray, X: np.ndarray, needle, puncture_force: float,
                 shape: TipShape | None = None, centre: np.ndarray | None = None,
                 along_face: bool = True) -> None:
        if not puncture_force > 0:
            raise ValueError(f"FootprintContact: puncture_force must be > 0 N, got {puncture_force!r}")
        self.blocks = np.asarray(blocks, dtype=np.int64)
        self.X, self.needle = X, needle
        self.puncture_force = float(puncture_force)
        self.dim = dim = int(np.asarray(X).shape[1])
        c = needle.origin if centre is None else np.asarray(centre, dtype=float)
        self.shaped = shape is not None and shape.kind != "flat"
        self.lift = np.zeros(len(self.blocks))
        if shape is not None and self.shaped:
            self.lift = shape.heights(np.asarray(X)[self.blocks], c, needle.n, needle.radius)
        self.dofs = (dim * self.blocks[:, None] + np.arange(dim)).ravel()  # (k*dim,)
        n = np.asarray(needle.n, dtype=float)
        #: a bevel's face: the rows along ν, the gap ν·(x_i - a(t)) to its plane through the
        #: apex a(t) = o + d(t) n + (c - o)_⊥ + r e_b
        self.tilted = bool(along_face and shape is not None and shape.kind == "bevel")
        self.normal = shape.contact_normal(n) if self.tilted and shape is not None else n
        if self.tilted and shape is not None:
            co = c - needle.origin
            self._apex = co - (co @ n) * n + needle.radius * shape.apex_direction(n)
            self._cos = float(self.normal @ n)
        #: G as values on ``dofs``: node i's row is ν on its dofs
        self.values = np.tile(self.normal, len(self.blocks))
        self.engaged = False
        self.punctured = False
        self.lam = np.zeros(len(self.blocks))
        self.puncture_step: int | None = None

    @property
    def force(self) -> float:
        """Σ λ_i ν·n: the axial contact force on the tissue of the last step, N."""
        return float(self.lam.sum()) * self._cos if self.tilted else float(self.lam.sum())

    @property
    def lateral(self) -> np.ndarray:
        """The contact's resultant on the needle normal to its axis, N, (dim,) (zero but
        for a bevel's face: towards its apex)."""
        n = self.needle.n
        nu_lat = self.normal - (self.normal @ n) * n if self.tilted else np.zeros(self.dim)
        return -float(self.lam.sum()) * nu_lat

    def axial(self, u: np.ndarray) -> np.ndarray:
        """(x_i - o)·n of the footprint nodes for the band displacement u, m."""
        x = self.X[self.blocks] + u.reshape(-1, self.dim)[self.blocks]
        return (x - self.needle.origin) @ self.needle.n

    def engage(self, u: np.ndarray, v: np.ndarray | None, t1: float, dt: float) -> bool:
        """Decide whether the tip may touch the footprint during the step to t1.

        Generous: the rows join the local system once the tip is within two steps' travel
        of the surface nodes (the complementarity releases any that separate).

        Returns:
            Whether ``engaged`` changed.
        """
        if self.punctured:
            new = False
        else:
            s = self.axial(u) + self.lift if self.shaped else self.axial(u)
            reach = 2.0 * dt * abs(self.needle.speed(t1))
            if v is not None:
                reach += 2.0 * dt * float(np.abs(v.reshape(-1, self.dim)[self.blocks] @ self.needle.n).max())
            new = self.needle.depth(t1) > s.min() - reach - 1e-12
        changed = new != self.engaged
        self.engaged = new
        if not new:
            self.lam[:] = 0.0
        return changed

    def targets(self, t1: float) -> np.ndarray:
        """d(t1) - z_i: the tip surface's axial coordinate over each footprint node, m, (k,)."""
        return self.needle.depth(t1) - self.lift

    def gaps(self, u: np.ndarray, du_T: np.ndarray, t1: float) -> np.ndarray:
        """g_0 = (X_i + u_i + Δu_i - o)·n - (d(t1) - z_i), with Δu on ``dofs`` (du_T), (k,);
        a bevel's face: ν·(X_i + u_i + Δu_i - a(t1))."""
        if self.tilted:
            x = self.X[self.blocks] + u.reshape(-1, self.dim)[self.blocks] + du_T.reshape(-1, self.dim)
            return (x - self.needle.origin - self._apex) @ self.normal - self.needle.depth(t1) * self._cos
        g = self.axial(u) + du_T.reshape(-1, self.dim) @ self.needle.n - self.needle.depth(t1)
        return g + self.lift if self.shaped else g

    def end_step(self, step: int) -> bool:
        """After a step: puncture if the contact force reached the puncture force.

        Returns:
            Whether the tip punctured at this step.
        """
        if self.punctured or not self.engaged or self.force < self.puncture_force:
            return False
        self.punctured, self.puncture_step = True, int(step)
        return True


class InterfaceContact(FootprintContact):
    """The unilateral contact of a layer interface's footprint nodes with the tip inside.

    As :class:`FootprintContact`, with the rows solved together with the shaft rows and the
    friction (:class:`needle_dolfinx.lcm.local_system.LocalSystem`) by an active set.

    Args:
        blocks, edge: :func:`interface_blocks`.
        X: reference coordinates of the band blocks, (nb, dim).
        needle: the rigid needle.
        puncture_force: the interface's puncture force, N (> 0).
        depth: the interface's depth below the top surface, m.
        index: the interface's index, 0 at the top (between layers index and index + 1).
        triangles: 3D: the interface triangles (band block triples) the axis may cross
            (:func:`interface_triangles`); None: the one of ``edge``.
        shape: the tip's shape (None: flat), centred where the axis crosses the interface.

    Attributes:
        active: the footprint nodes in contact (the active set, kept from step to step).
    """

    def __init__(self, blocks: np.ndarray, edge: np.ndarray, X: np.ndarray, needle,
                 puncture_force: float, depth: float, index: int = 0,
                 triangles: np.ndarray | None = None, shape: TipShape | None = None) -> None:
        super().__init__(blocks, X, needle, puncture_force, shape,
                         needle.origin + float(depth) / -needle.n[-1] * needle.n, along_face=False)
        self.edge = np.asarray(edge, dtype=np.int64)
        self.depth = float(depth)
        self.index = int(index)
        self.active = np.zeros(len(self.blocks), dtype=bool)
        #: 3D: the interface triangles the axis may cross as the tissue deforms (those with
        #: a footprint node); default: the one of ``edge``
        tri = np.zeros((0, 3), dtype=np.int64) if triangles is None else np.asarray(triangles, dtype=np.int64)
        if self.dim == 3 and len(tri) == 0 and len(self.edge) == 3:
            tri = self.edge[None, :]
        self.triangles = tri

    def crossing(self, u: np.ndarray) -> float:
        """The axial coordinate (from o) where the axis crosses the interface in the
        configuration X + u, m.

        2D: on the edge ``edge`` (the node's axial coordinate if one). 3D: on the deformed
        triangle of ``triangles`` that contains the axis (the node's if none is given and
        ``edge`` is one node). The point on the axis has barycentric weights w with
        Σ w_i l_i = 0 for the corners' lateral coordinates l_i (along the axis' normals) and
        Σ w_i = 1; the crossing is Σ w_i a_i for their axial coordinates a_i. Weights outside
        [0, 1] (the axis has left the elements) are clipped to the nearest one's boundary.
        """
        if self.dim == 3 and len(self.triangles):
            rel = self.X[self.triangles] + u.reshape(-1, 3)[self.triangles] - self.needle.origin  # (nt, 3, 3)
            w = _barycentric(rel @ self.needle.normals.T, np.zeros(2))  # the axis: lateral 0
            t = int(np.argmax(w.min(axis=1)))  # the triangle the axis crosses (or the nearest)
            wt = np.clip(w[t], 0.0, 1.0)
            return float((wt / wt.sum()) @ (rel[t] @ self.needle.n))
        x = self.X[self.edge] + u.reshape(-1, self.dim)[self.edge]
        ax = (x - self.needle.origin) @ self.needle.n
        if len(self.edge) == 1:
            return float(ax[0])
        lat = (x - self.needle.origin) @ self.needle.normal
        w1 = lat[0] / (lat[0] - lat[1]) if lat[0] != lat[1] else 0.5
        w1 = min(max(w1, 0.0), 1.0)
        return float((1.0 - w1) * ax[0] + w1 * ax[1])

    def engage(self, u: np.ndarray, v: np.ndarray | None, t1: float, dt: float) -> bool:
        changed = super().engage(u, v, t1, dt)
        if not self.engaged:
            self.active[:] = False
        return changed


class Cutting:
    """The cutting force at the tip while it advances into uncut tissue: a load hook.

    Args:
        chain: the region chain (its tip region's cell and barycentric weights).
        needle: the rigid needle (axis n, depth(t)).
        add_to_local: ``add_to_local(f, dofs, values)`` of the needle band.
        forces: the cutting force of each layer, top first, N (one value: homogeneous).
        interfaces: the layers' interface depths below the top surface, m (len(forces) - 1).
        top: a point of the top surface (N_C's reference position): the layer of the tip is
            found from its depth below it, (o - tip)·e_y.

    Attributes:
        force: the cutting force of the current step, N (0 when not cutting).
        deepest: the deepest tip depth reached inside the tissue so far, m.
        work: Σ F_c (d_{n+1} - d_n) over the cutting steps, J: the needle's work spent on cutting.
    """

    def __init__(self, chain, needle, add_to_local, forces, interfaces=(), top=None) -> None:
        self.chain, self.needle, self._add = chain, needle, add_to_local
        self.forces = np.asarray(forces, dtype=float).ravel()
        self.interfaces = np.asarray(interfaces, dtype=float).ravel()
        if self.forces.size != self.interfaces.size + 1:
            raise ValueError(f"Cutting: {self.forces.size} forces for {self.interfaces.size + 1} layers")
        self.top = np.asarray(needle.origin if top is None else top, dtype=float)
        self.force = 0.0
        self.deepest = -np.inf
        self.work = 0.0
        self.layer = -1
        #: the tip's position when it is not on the needle's line (a bending needle), or None
        self.tip_point: np.ndarray | None = None

    def layer_of(self, depth: float) -> int:
        """The layer (0 at the top) the tip is in at this depth along the needle (or at
        ``tip_point``)."""
        tip = self.needle.origin + depth * self.needle.n if self.tip_point is None else self.tip_point
        below = float(self.top[-1] - tip[-1])  # y in 2D, z in 3D
        return int(np.searchsorted(self.interfaces, below, side="right"))

    def prepare(self, t0: float, t1: float, inside: bool, held: bool = False,
                layer_max: int | None = None) -> None:
        """Decide the cutting force of the step t0 -> t1 (after the chain's update).

        Args:
            t0, t1: the step's times.
            inside: whether the tip is in the tissue (punctured, the chain not empty).
            held: whether the tip indents an interface (it cuts nothing until it punctures).
            layer_max: the deepest layer the tip may be in (above an interface it has not
                punctured, however far the interface has been pushed); None: any.
        """
        self.force = 0.0
        if not inside or held:
            return
        d1 = self.needle.depth(t1)
        if d1 > self.deepest + CUT_TOL:
            d0 = max(self.needle.depth(t0), self.deepest)
            self.layer = self.layer_of(d1) if layer_max is None else min(self.layer_of(d1), layer_max)
            self.force = float(self.forces[self.layer])
            if np.isfinite(d0):
                self.work += self.force * (d1 - d0)
            self.deepest = d1

    def start(self, depth: float) -> None:
        """The tip enters at this depth (the surface's position at puncture)."""
        self.deepest = max(self.deepest, float(depth))

    def __call__(self, t: float, f: np.ndarray) -> None:
        """Add F_c n split to the tip element's nodes (eqs. 16-17) to the local loads f."""
        if self.force == 0.0 or len(self.chain) == 0:
            return
        nodes, w = self.chain.nodes[-1, 1], self.chain.weights[-1, 1]  # LR_T's tip end: 3 or 4 nodes
        dim = self.needle.n.size
        dofs = (dim * nodes[:, None] + np.arange(dim)).ravel()
        self._add(f, dofs, (self.force * w[:, None] * self.needle.n).ravel())

"""A 3D needle as a chain of corotational beam elements (Crisfield 1990; Battini & Pacoste 2002).

Node i has a displacement and a rotation vector ψ_i, its triad R_i = exp(ψ̂_i) R_0; each
element is the linear beam in its corotated frame. The force is exact, its tangent a central
difference over each element's 12 dofs in one compiled batch (docs/design.md, "Module notes":
the frame's spin, the force, the centerline between nodes).
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.beam import hermite
from needle_dolfinx.beam.chain import NodeChain
from needle_dolfinx.beam.rotations import expm, jacobian, jacobian_inv, logm, skew
from needle_dolfinx.beam.section import BeamSection
from needle_dolfinx.numerics.kernels import JIT, jit

__all__ = ["Beam3D"]


@jit
def _so3(p, out):
    """Fill out (3, 3) with exp(p̂), and return (I + a p̂ + b p̂²)'s a, b of J(p) (left Jacobian)."""
    t2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    th = np.sqrt(t2)
    if th < 1e-4:
        s_, c_ = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
        ja, jb = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        s_, c_ = np.sin(th) / th, (1.0 - np.cos(th)) / t2
        ja, jb = (1.0 - np.cos(th)) / t2, (th - np.sin(th)) / (t2 * th)
    _with_skew(p, s_, c_, out)
    return ja, jb


@jit
def _with_skew(p, a, b, out):
    """out = I + a p̂ + b p̂²."""
    x, y, z = p[0], p[1], p[2]
    out[0, 0] = 1.0 - b * (y * y + z * z)
    out[1, 1] = 1.0 - b * (x * x + z * z)
    out[2, 2] = 1.0 - b * (x * x + y * y)
    out[0, 1], out[1, 0] = -a * z + b * x * y, a * z + b * x * y
    out[0, 2], out[2, 0] = a * y + b * x * z, -a * y + b * x * z
    out[1, 2], out[2, 1] = -a * x + b * y * z, a * x + b * y * z


@jit
def _log(R, out):
    """out = the rotation vector of R (angle < π); returns the angle."""
    v0 = 0.5 * (R[2, 1] - R[1, 2])
    v1 = 0.5 * (R[0, 2] - R[2, 0])
    v2 = 0.5 * (R[1, 0] - R[0, 1])
    s = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = np.arctan2(s, c)
    f = 1.0 + s * s / 6.0 if s < 1e-4 else th / s
    out[0], out[1], out[2] = f * v0, f * v1, f * v2
    return th


@jit
def _mm(A, B, out, transpose_a):
    """out = A B, or A^T B (3 x 3)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += (A[k, i] if transpose_a else A[i, k]) * B[k, j]
            out[i, j] = acc


@jit
def _mv(A, v, out, transpose_a):
    """out = A v, or A^T v (3 x 3 times 3)."""
    for i in range(3):
        acc = 0.0
        for k in range(3):
            acc += (A[k, i] if transpose_a else A[i, k]) * v[k]
        out[i] = acc


@jit
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@jit
def _element_forces_loop(dX, qe, R0, l0, EA, EI_y, EI_z, GJ, out):
    """The forces on each element's 12 dofs (x_1, ψ_1, x_2, ψ_2), (n, 12): the formulas of the
    module docstring, element by element (the twin of :meth:`Beam3D._element_forces_numpy`)."""
    E = np.empty((3, 3))
    R = np.empty((2, 3, 3))
    Rr = np.empty((3, 3))
    Rb = np.empty((3, 3))
    J = np.empty((3, 3))
    th = np.empty((2, 3))
    m = np.empty((2, 3))
    M = np.empty((2, 3))
    jab = np.empty((2, 2))
    e1, e2, e3, qm, tmp, w = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    ang = np.empty(2)
    ky, kz, kt = EI_y / l0, EI_z / l0, GJ / l0
    for n in range(qe.shape[0]):
        for k in range(3):
            e1[k] = dX[n, k] + qe[n, 6 + k] - qe[n, k]
        l = np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        for k in range(3):
            e1[k] /= l
        for i in range(2):
            jab[i, 0], jab[i, 1] = _so3(qe[n, 3 + 6 * i:6 + 6 * i], E)
            _mm(E, R0, R[i], False)
        for k in range(3):
            qm[k] = 0.5 * (R[0, k, 1] + R[1, k, 1])
        _cross(e1, qm, e3)
        ne = np.sqrt(e3[0] * e3[0] + e3[1] * e3[1] + e3[2] * e3[2])
        for k in range(3):
            e3[k] /= ne
        _cross(e3, e1, e2)
        for k in range(3):
            Rr[k, 0], Rr[k, 1], Rr[k, 2] = e1[k], e2[k], e3[k]
        for i in range(2):
            _mm(Rr, R[i], Rb, True)
            ang[i] = _log(Rb, th[i])
        u = (l * l - l0 * l0) / (l + l0)
        N = EA * u / l0
        t = kt * (th[0, 0] - th[1, 0])
        m[0, 0], m[1, 0] = t, -t
        m[0, 1], m[1, 1] = ky * (4.0 * th[0, 1] + 2.0 * th[1, 1]), ky * (2.0 * th[0, 1] + 4.0 * th[1, 1])
        m[0, 2], m[1, 2] = kz * (4.0 * th[0, 2] + 2.0 * th[1, 2]), kz * (2.0 * th[0, 2] + 4.0 * th[1, 2])
        for i in range(2):  # M_i = J^{-T}(θ̄_i) m_i
            a = ang[i]
            b = 1.0 / 12.0 + a * a / 720.0 if a < 1e-4 else 1.0 / (a * a) - (1.0 + np.cos(a)) / (2.0 * a * np.sin(a))
            _with_skew(th[i], -0.5, b, J)
            _mv(J, m[i], M[i], True)
        S0, S1, S2 = M[0, 0] + M[1, 0], M[0, 1] + M[1, 1], M[0, 2] + M[1, 2]
        qa = qm[0] * e1[0] + qm[1] * e1[1] + qm[2] * e1[2]
        qb = qm[0] * e2[0] + qm[1] * e2[1] + qm[2] * e2[2]
        eta = qa / qb
        for k in range(3):
            F2 = N * e1[k] - (S2 / l) * e2[k] + ((S1 + eta * S0) / l) * e3[k]
            out[n, k], out[n, 6 + k] = -F2, F2
        c = S0 / (2.0 * qb)
        for i in range(2):  # the spin-conjugate moment, then on ψ_i: J(ψ_i)^T w_i
            for k in range(3):
                qm[k] = R[i, k, 1]
            _cross(qm, e3, tmp)
            _mv(Rr, M[i], w, False)
            for k in range(3):
                w[k] -= c * tmp[k]
            _with_skew(qe[n, 3 + 6 * i:6 + 6 * i], jab[i, 0], jab[i, 1], J)
            _mv(J, w, tmp, True)
            for k in range(3):
                out[n, 3 + 6 * i + k] = tmp[k]

def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _unit(a):
    return a / np.sqrt(_dot(a, a))[..., None]


class Beam3D(NodeChain):
    """The needle's elements and nodes in 3D: internal force, tangent, interpolation.

    Node i (station s_i = i L/n) has the dofs (u_x, u_y, u_z, ψ_x, ψ_y, ψ_z) at 6i .. 6i + 5:
    the displacement from X_i = origin + s_i axis, m, and the rotation vector of its triad,
    rad. Stateless: every method takes the dof vector q.

    Args:
        length: L, m.
        n_elements: n.
        section: the cross-section (EA, EI_z along e_2, EI_y along e_3, GJ, rho_A, rho_I).
        origin: the base's reference position, (3,), m.
        axis: from the base to the tip, (3,) (normalized here).
        normal: the section's e_2, normal to the axis (default: the first of
            :func:`needle_dolfinx.geometry.needle.axis_normals`, written out here).
        corotational: False: the small-displacement element (the tangent at q = 0).

    Note:
        Raises ValueError for n_elements < 1, length <= 0, a zero axis or a normal along it.
    """

    dim = 3
    dpn = 6

    def __init__(self, length: float, n_elements: int, section: BeamSection, origin=(0.0, 0.0, 0.0),
                 axis=(0.0, 0.0, -1.0), normal=None, corotational: bool = True) -> None:
        super().__init__(length, n_elements, section, origin, axis, corotational)
        a = self.axis
        if normal is None:  # e_1 = a x e / |a x e|, e the coordinate axis least along a
            e = np.zeros(3)
            e[int(np.argmin(np.abs(a)))] = 1.0
            normal = np.cross(a, e)
        nrm = np.asarray(normal, dtype=float)
        nrm = nrm - (nrm @ a) * a
        if not np.linalg.norm(nrm) > 1e-12:
            raise ValueError(f"Beam3D: normal {normal} is along the axis")
        nrm /= np.linalg.norm(nrm)
        self.normal = nrm
        self.binormal = np.cross(a, nrm)
        self.R0 = np.stack([a, nrm, self.binormal], axis=1)  # columns e_1, e_2, e_3
        l0 = self.l0  # the difference steps of the tangent: ~eps^(1/3) of a length and an angle
        self._h = np.r_[np.full(3, 1e-6 * l0), np.full(3, 1e-6), np.full(3, 1e-6 * l0), np.full(3, 1e-6)]
        self._K0 = self._linear_stiffness()

    # -- the element ------------------------------------------------------------------------
    def _frames(self, d, p1, p2):
        """Frame, local rotations and their auxiliaries of elements given their chords d and
        the rotation vectors of their ends."""
        l = np.sqrt(_dot(d, d))
        e1 = d / l[:, None]
        R1 = expm(p1) @ self.R0
        R2 = expm(p2) @ self.R0
        q1, q2 = R1[:, :, 1], R2[:, :, 1]
        q = 0.5 * (q1 + q2)
        e3 = _unit(np.cross(e1, q))
        e2 = np.cross(e3, e1)
        Rr = np.stack([e1, e2, e3], axis=2)
        RrT = np.swapaxes(Rr, 1, 2)
        th1, th2 = logm(RrT @ R1), logm(RrT @ R2)
        u = (l * l - self.l0 * self.l0) / (l + self.l0)
        return l, e1, e2, e3, Rr, q, q1, q2, th1, th2, u

    def _local_moments(self, th1, th2):
        sec, l0 = self.section, self.l0
        m1, m2 = np.empty_like(th1), np.empty_like(th2)
        t = sec.GJ / l0 * (th1[:, 0] - th2[:, 0])
        m1[:, 0], m2[:, 0] = t, -t
        ky, kz = sec.EI_y / l0, sec.EI_z / l0
        m1[:, 1], m2[:, 1] = ky * (4.0 * th1[:, 1] + 2.0 * th2[:, 1]), ky * (2.0 * th1[:, 1] + 4.0 * th2[:, 1])
        m1[:, 2], m2[:, 2] = kz * (4.0 * th1[:, 2] + 2.0 * th2[:, 2]), kz * (2.0 * th1[:, 2] + 4.0 * th2[:, 2])
        return m1, m2

    def _element_forces(self, qe: np.ndarray, dX: np.ndarray | None = None) -> np.ndarray:
        """The forces on the 12 dofs (x_1, ψ_1, x_2, ψ_2) of elements, (m, 12), given their dofs
        qe (m, 12) and reference chords dX (m, 3) (default: the beam's elements)."""
        dX = self._dX if dX is None else dX
        if JIT:
            sec = self.section
            out = np.empty((qe.shape[0], 12))
            _element_forces_loop(dX, qe, self.R0, self.l0, sec.EA, sec.EI_y, sec.EI_z, sec.GJ, out)
            return out
        return self._element_forces_numpy(qe, dX)

    def _element_forces_numpy(self, qe: np.ndarray, dX: np.ndarray | None = None) -> np.ndarray:
        """:meth:`_element_forces` in numpy, all elements at once (the compiled loop's twin)."""
        dX = self._dX if dX is None else dX
        p1, p2 = qe[:, 3:6], qe[:, 9:12]
        # the chord as the reference chord plus the displacements' difference: its rounding is
        # that of l_0, not of |X| (which the axial stiffness would bring into the tangent)
        l, e1, e2, e3, Rr, q, q1, q2, th1, th2, u = self._frames(dX + (qe[:, 6:9] - qe[:, 0:3]), p1, p2)
        N = self.section.EA * u / self.l0
        m1, m2 = self._local_moments(th1, th2)
        Jt = np.swapaxes(jacobian_inv(np.stack([th1, th2])), 2, 3)  # J^{-T}
        M1 = np.einsum("nij,nj->ni", Jt[0], m1)
        M2 = np.einsum("nij,nj->ni", Jt[1], m2)
        S = M1 + M2
        qa, qb = _dot(q, e1), _dot(q, e2)
        eta = qa / qb
        F2 = (N[:, None] * e1 - (S[:, 2] / l)[:, None] * e2 + ((S[:, 1] + eta * S[:, 0]) / l)[:, None] * e3)
        c = (S[:, 0] / (2.0 * qb))[:, None]
        w1 = np.einsum("nij,nj->ni", Rr, M1) - c * np.cross(q1, e3)
        w2 = np.einsum("nij,nj->ni", Rr, M2) - c * np.cross(q2, e3)
        Jp = np.swapaxes(jacobian(np.stack([p1, p2])), 2, 3)  # J(ψ)^T
        out = np.empty((len(l), 12))
        out[:, 0:3], out[:, 6:9] = -F2, F2
        out[:, 3:6] = np.einsum("nij,nj->ni", Jp[0], w1)
        out[:, 9:12] = np.einsum("nij,nj->ni", Jp[1], w2)
        return out

    def _linear_stiffness(self) -> np.ndarray:
        """The band of the small-displacement stiffness (the local 12 x 12 beam through R_0)."""
        sec, l = self.section, self.l0
        k = np.zeros((12, 12))  # local (u, v, w, θx, θy, θz) at each end
        k[np.ix_([0, 6], [0, 6])] = sec.EA / l * np.array([[1.0, -1.0], [-1.0, 1.0]])
        k[np.ix_([3, 9], [3, 9])] = sec.GJ / l * np.array([[1.0, -1.0], [-1.0, 1.0]])
        k[np.ix_([1, 5, 7, 11], [1, 5, 7, 11])] = hermite.stiffness(sec.EI_z, l)  # v with θz
        S = np.diag([1.0, -1.0, 1.0, -1.0])  # w with -θy
        k[np.ix_([2, 4, 8, 10], [2, 4, 8, 10])] = S @ hermite.stiffness(sec.EI_y, l) @ S
        return self.band.assemble(np.broadcast_to(self._to_global(k), (self.n_elements, 12, 12)).copy())

    def _to_global(self, m: np.ndarray) -> np.ndarray:
        """T^T m T for an element matrix on the local axes of the reference (R_0)."""
        T = np.zeros((12, 12))
        for k in range(4):
            T[3 * k:3 * k + 3, 3 * k:3 * k + 3] = self.R0.T
        return T.T @ m @ T

    def _element_dofs(self, q: np.ndarray) -> np.ndarray:
        Q = q.reshape(-1, 6)
        return np.concatenate([Q[:-1], Q[1:]], axis=1)

    def _scatter(self, fe: np.ndarray) -> np.ndarray:
        f = np.zeros(self.ndof)
        F = f.reshape(-1, 6)
        F[:-1] += fe[:, :6]
        F[1:] += fe[:, 6:]
        return f

    def _corotational_force(self, q: np.ndarray, tangent: bool):
        """f_int and, with ``tangent``, K_T of the corotational elements (K_T: the central
        difference of the element forces, one batch of 24 perturbed copies of each)."""
        qe = self._element_dofs(q)
        f = self._scatter(self._element_forces(qe))
        if not tangent:
            return f, None
        n = self.n_elements
        # all 24 perturbed copies of every element in one batch: rows (element, ±, dof j)
        pert = np.concatenate([np.diag(self._h), -np.diag(self._h)])  # (24, 12)
        batch = (qe[:, None, :] + pert[None]).reshape(-1, 12)
        fb = self._element_forces(batch, np.repeat(self._dX, 24, axis=0)).reshape(n, 2, 12, 12)
        Ke = np.swapaxes(fb[:, 0] - fb[:, 1], 1, 2) / (2.0 * self._h)  # column j: ∂f/∂q_j
        Ke = 0.5 * (Ke + np.swapaxes(Ke, 1, 2))  # the Hessian of the energy in q: symmetric
        return f, self.band.assemble(Ke)

    def strain_energy(self, q: np.ndarray) -> float:
        """Σ_e ½ N u + ½ (m_1·θ̄_1 + m_2·θ̄_2), J."""
        if not self.corotational:
            return 0.5 * float(q @ self.band.matvec(self._K0, q))
        qe = self._element_dofs(q)
        *_, th1, th2, u = self._frames(self._dX + (qe[:, 6:9] - qe[:, 0:3]), qe[:, 3:6], qe[:, 9:12])
        m1, m2 = self._local_moments(th1, th2)
        return float(0.5 * self.section.EA / self.l0 * (u @ u) + 0.5 * (np.sum(m1 * th1) + np.sum(m2 * th2)))

    # -- stations ---------------------------------------------------------------------------
    def _station(self, q, s):
        e, xi = self.locate(s)
        Q = q.reshape(-1, 6)
        x = self.node_positions(q)
        if self.corotational:
            d = self._dX[e] + (Q[e + 1, :3] - Q[e, :3])
            l, e1, e2, e3, _, _, _, _, th1, th2, _ = self._frames(d, Q[e, 3:], Q[e + 1, 3:])
        else:  # the reference frame; rotations relative to the chord's
            m = e.size
            e1, e2, e3 = (np.broadcast_to(v, (m, 3)) for v in (self.axis, self.normal, self.binormal))
            l = np.full(m, self.l0)
            d = (Q[e + 1, :3] - Q[e, :3]) / self.l0
            chord = np.stack([np.zeros(m), -(d @ self.binormal), d @ self.normal], axis=1)  # (twist, y, z)
            th1 = Q[e, 3:] @ self.R0 - chord
            th2 = Q[e + 1, 3:] @ self.R0 - chord
        return e, xi, x, l, e1, e2, e3, th1, th2

    def stations_located(self, q: np.ndarray, e: np.ndarray, xi: np.ndarray):
        """(elements, x, t, J, x - X) at stations given by :meth:`locate`."""
        s = (e + xi) * self.l0
        e, x, t, J = self.stations(q, s)
        return e, x, t, J, self.displacements(q, s)

    def displacements(self, q: np.ndarray, s) -> np.ndarray:
        """x(s) - X(s) at stations s, (m, 3), m, from the dofs alone (no reference
        coordinates, so without their rounding)."""
        e, xi, x, l, e1, e2, e3, th1, th2 = self._station(q, s)
        _, H2, _, H4 = hermite.shape(xi, self.l0)
        Q = q.reshape(-1, 6)
        if self.corotational:
            w2, w3 = H2 * th1[:, 2] + H4 * th2[:, 2], -(H2 * th1[:, 1] + H4 * th2[:, 1])
            return (Q[e, :3] + xi[:, None] * (Q[e + 1, :3] - Q[e, :3]) + w2[:, None] * e2
                    + w3[:, None] * e3)
        J = self.stations(q, s)[3]
        return np.einsum("mdk,mk->md", J, q[6 * e[:, None] + np.arange(12)])

    def stations(self, q: np.ndarray, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The centerline at stations s: (elements (m,), x (m, 3), unit tangents (m, 3), J (m, 3, 12)).

        J = ∂x(s)/∂q_e at fixed local rotations, on the element's dofs 6e .. 6e + 11:
        ∂x/∂x_1 = (1 - ξ) I + a P, ∂x/∂x_2 = ξ I - a P (a = (H_2 + H_4)/l, P = I - e_1 e_1^T),
        ∂x/∂ψ_i = -H ê_1 J(ψ_i) (H = H_2, H_4): a force F at s loads the nodes with J^T F.
        """
        e, xi, x, l, e1, e2, e3, th1, th2 = self._station(q, s)
        H1, H2, H3, H4 = hermite.shape(xi, self.l0)
        _, dH2, _, dH4 = hermite.shape_dxi(xi, self.l0)
        w2, w3 = H2 * th1[:, 2] + H4 * th2[:, 2], -(H2 * th1[:, 1] + H4 * th2[:, 1])
        d2, d3 = dH2 * th1[:, 2] + dH4 * th2[:, 2], -(dH2 * th1[:, 1] + dH4 * th2[:, 1])
        m = e.size
        J = np.zeros((m, 3, 12))
        E1 = skew(e1)
        Q = q.reshape(-1, 6)
        if self.corotational:
            pos = x[e] + xi[:, None] * (x[e + 1] - x[e]) + w2[:, None] * e2 + w3[:, None] * e3
            tan = (x[e + 1] - x[e]) + d2[:, None] * e2 + d3[:, None] * e3
            P = np.eye(3) - e1[:, :, None] * e1[:, None, :]
            a = ((H2 + H4) / l)[:, None, None]
            J[:, :, 0:3] = (1.0 - xi)[:, None, None] * np.eye(3) + a * P
            J[:, :, 6:9] = xi[:, None, None] * np.eye(3) - a * P
            J[:, :, 3:6] = -H2[:, None, None] * (E1 @ jacobian(Q[e, 3:]))
            J[:, :, 9:12] = -H4[:, None, None] * (E1 @ jacobian(Q[e + 1, 3:]))
        else:  # axial linear, lateral Hermite on the reference axes
            aa = np.outer(self.axis, self.axis)
            J[:, :, 0:3] = (1.0 - xi)[:, None, None] * aa + H1[:, None, None] * (np.eye(3) - aa)
            J[:, :, 6:9] = xi[:, None, None] * aa + H3[:, None, None] * (np.eye(3) - aa)
            J[:, :, 3:6] = -H2[:, None, None] * E1
            J[:, :, 9:12] = -H4[:, None, None] * E1
            dofs = 6 * e[:, None] + np.arange(12)
            pos = self.X[e] + (xi * self.l0)[:, None] * self.axis + np.einsum("mdk,mk->md", J, q[dofs])
            tan = self.l0 * e1 + (Q[e + 1, :3] - Q[e, :3]) + d2[:, None] * e2 + d3[:, None] * e3
        return e, pos, _unit(tan), J

    # -- inertia ------------------------------------------------------------------------------
    def mass(self, kind: str = "consistent") -> np.ndarray:
        """The band of the mass matrix (constant: the reference frame, a thin needle's
        rotary inertia being small).

        Args:
            kind: "consistent" or "lumped" (HRZ: ρA l/2 a node and direction, ρA l³/78 + ρI l/2
                on the lateral rotations, ρ(2I) l/2 on the twist).

        Note:
            Raises ValueError for another kind.
        """
        sec, l = self.section, self.l0
        mA, mI = sec.rho_A, sec.rho_I
        m = np.zeros((12, 12))  # local (u, v, w, θx, θy, θz) at each end
        if kind == "consistent":
            ax = mA * l / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
            m[np.ix_([0, 6], [0, 6])] = ax
            m[np.ix_([3, 9], [3, 9])] = 2.0 * mI * l / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
            rot = mI / (30.0 * l) * np.array([[36.0, 3 * l, -36.0, 3 * l], [3 * l, 4 * l * l, -3 * l, -l * l],
                                              [-36.0, -3 * l, 36.0, -3 * l], [3 * l, -l * l, -3 * l, 4 * l * l]])
            lat = hermite.mass(mA, l) + rot
            m[np.ix_([1, 5, 7, 11], [1, 5, 7, 11])] = lat  # v with θz
            S = np.diag([1.0, -1.0, 1.0, -1.0])  # w with -θy
            m[np.ix_([2, 4, 8, 10], [2, 4, 8, 10])] = S @ lat @ S
        elif kind == "lumped":
            r = mA * l ** 3 / 78.0 + 0.5 * mI * l
            m[:] = np.diag(np.tile([0.5 * mA * l] * 3 + [mI * l, r, r], 2))
        else:
            raise ValueError(f"Beam3D.mass: kind must be 'consistent' or 'lumped', got {kind!r}")
        return self.band.assemble(np.broadcast_to(self._to_global(m), (self.n_elements, 12, 12)).copy())

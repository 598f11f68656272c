"""A 2D needle as a chain of corotational Euler-Bernoulli elements (Crisfield; Battini 2002).

Each element is the linear Hermite-cubic beam (:mod:`.hermite`) in its rotating chord frame,
so rigid motions of any size leave its local deformation at zero; the element loop and the
stations' loop are compiled. The element's force, tangent and centerline: docs/design.md,
"Module notes".
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.beam import hermite
from needle_dolfinx.beam.chain import NodeChain
from needle_dolfinx.beam.section import BeamSection
from needle_dolfinx.numerics.kernels import JIT, jit

__all__ = ["Beam2D"]



@jit
def _chord(dX, Q, e, c0, s0):
    """Element e's chord (dx, dy), length l, direction (c, s) and end rotations from it,
    θ̄_i = θ_i - (β - β_0) in (-π, π]."""
    two_pi = 2.0 * np.pi
    dx = dX[e, 0] + (Q[e + 1, 0] - Q[e, 0])
    dy = dX[e, 1] + (Q[e + 1, 1] - Q[e, 1])
    l = np.sqrt(dx * dx + dy * dy)
    c, s = dx / l, dy / l
    alpha = np.arctan2(c0 * s - s0 * c, c0 * c + s0 * s)  # β - β_0
    t1 = Q[e, 2] - alpha
    t1 -= two_pi * np.floor((t1 + np.pi) / two_pi)
    t2 = Q[e + 1, 2] - alpha
    t2 -= two_pi * np.floor((t2 + np.pi) / two_pi)
    return dx, dy, l, c, s, t1, t2


@jit
def _station_loop(dX, X, Q, c0, s0, l0, elements, xis, corotational, x, t, J, u):
    """Position, unit tangent, J = ∂x/∂q_e and the displacement x - X(s) from the nodes'
    dofs (no reference coordinates in it) at each station (module docstring); the
    linear element's on the reference axes (axial linear, lateral Hermite)."""
    for m in range(elements.size):
        e, xi = elements[m], xis[m]
        x2 = xi * xi
        H1, H2 = 1.0 - 3.0 * x2 + 2.0 * x2 * xi, l0 * xi * (1.0 - xi) ** 2
        H3, H4 = 3.0 * x2 - 2.0 * x2 * xi, -l0 * x2 * (1.0 - xi)
        dH2, dH4 = l0 * (1.0 - 4.0 * xi + 3.0 * x2), l0 * (3.0 * x2 - 2.0 * xi)
        for d in range(2):
            for k in range(6):
                J[m, d, k] = 0.0
        if corotational:
            dx, dy, l, c, s, t1, t2 = _chord(dX, Q, e, c0, s0)
            w, wx = H2 * t1 + H4 * t2, dH2 * t1 + dH4 * t2
            x[m, 0] = X[e, 0] + Q[e, 0] + xi * dx - w * s
            x[m, 1] = X[e, 1] + Q[e, 1] + xi * dy + w * c
            u[m, 0] = Q[e, 0] + xi * (Q[e + 1, 0] - Q[e, 0]) - w * s
            u[m, 1] = Q[e, 1] + xi * (Q[e + 1, 1] - Q[e, 1]) + w * c
            tx, ty = dx - wx * s, dy + wx * c
            a, b = (H2 + H4) / l, w / l
            e1 = (c, s)
            e2 = (-s, c)
            for i in range(2):
                for j in range(2):
                    P = a * e2[i] * e2[j] + b * e1[i] * e2[j]
                    J[m, i, j] = P
                    J[m, i, 3 + j] = -P
                J[m, i, i] += 1.0 - xi
                J[m, i, 3 + i] += xi
        else:
            c, s = c0, s0
            u1, u2 = Q[e, 0] * c + Q[e, 1] * s, Q[e + 1, 0] * c + Q[e + 1, 1] * s
            v1, v2 = -Q[e, 0] * s + Q[e, 1] * c, -Q[e + 1, 0] * s + Q[e + 1, 1] * c
            rot = (v2 - v1) / l0
            t1, t2 = Q[e, 2] - rot, Q[e + 1, 2] - rot
            ua = (1.0 - xi) * u1 + xi * u2
            v = H1 * v1 + H2 * Q[e, 2] + H3 * v2 + H4 * Q[e + 1, 2]
            x[m, 0] = X[e, 0] + (xi * l0 + ua) * c - v * s
            x[m, 1] = X[e, 1] + (xi * l0 + ua) * s + v * c
            u[m, 0] = ua * c - v * s
            u[m, 1] = ua * s + v * c
            al, vl = l0 + u2 - u1, v2 - v1 + dH2 * t1 + dH4 * t2
            tx, ty = al * c - vl * s, al * s + vl * c
            e1 = (c, s)
            e2 = (-s, c)
            for i in range(2):
                for j in range(2):
                    J[m, i, j] = (1.0 - xi) * e1[i] * e1[j] + H1 * e2[i] * e2[j]
                    J[m, i, 3 + j] = xi * e1[i] * e1[j] + H3 * e2[i] * e2[j]
        nt = np.sqrt(tx * tx + ty * ty)
        t[m, 0], t[m, 1] = tx / nt, ty / nt
        J[m, 0, 2], J[m, 1, 2] = -H2 * s, H2 * c
        J[m, 0, 5], J[m, 1, 5] = -H4 * s, H4 * c


@jit
def _element_loop(dX, Q, c0, s0, l0, EA, EI, f, ab, bw, tangent):
    """f += Σ_e B^T (N, M_1, M_2) and, with ``tangent``, ab += the band of Σ_e K_e (the
    formulas of the module docstring, element by element)."""
    r = np.zeros(6)
    z = np.zeros(6)
    b1 = np.zeros(6)
    b2 = np.zeros(6)
    fe = np.zeros(6)
    ka, kb = EA / l0, EI / l0
    for e in range(dX.shape[0]):
        dx, dy, l, c, s, t1, t2 = _chord(dX, Q, e, c0, s0)
        N = ka * (l * l - l0 * l0) / (l + l0)
        M1, M2 = kb * (4.0 * t1 + 2.0 * t2), kb * (2.0 * t1 + 4.0 * t2)
        Ms = (M1 + M2) / l
        fe[0], fe[1], fe[2] = -c * N - s * Ms, -s * N + c * Ms, M1
        fe[3], fe[4], fe[5] = c * N + s * Ms, s * N - c * Ms, M2
        for i in range(6):
            f[3 * e + i] += fe[i]
        if not tangent:
            continue
        r[0], r[1], r[3], r[4] = -c, -s, c, s
        z[0], z[1], z[3], z[4] = s, -c, -s, c
        for i in range(6):
            b1[i] = -z[i] / l
            b2[i] = -z[i] / l
        b1[2] += 1.0
        b2[5] += 1.0
        gN, gM = N / l, Ms / l
        for j in range(6):
            col = 3 * e + j
            for i in range(6):
                ab[bw + i - j, col] += (ka * r[i] * r[j]
                                        + kb * (4.0 * b1[i] * b1[j] + 2.0 * b1[i] * b2[j]
                                                + 2.0 * b2[i] * b1[j] + 4.0 * b2[i] * b2[j])
                                        + gN * z[i] * z[j] + gM * (r[i] * z[j] + z[i] * r[j]))



class Beam2D(NodeChain):
    """The needle's elements and nodes in 2D: internal force, tangent, interpolation.

    Node i, at station s_i = i L/n from the base along the reference axis, has the dofs
    (u_x, u_y, θ) at 3i .. 3i + 2: its displacement from X_i = origin + s_i axis, m, and
    the rotation of its cross-section, rad, counterclockwise. Stateless: every method takes
    the dof vector q.

    Args:
        length: L, m.
        n_elements: n.
        section: the cross-section (its EA, EI, rho_A, rho_I).
        origin: the base's reference position, (2,), m.
        axis: from the base to the tip, (2,) (normalized here).
        corotational: False: the small-displacement element (the tangent at q = 0).

    Note:
        Raises ValueError for n_elements < 1, length <= 0 or a zero axis.
    """

    dim = 2
    dpn = 3

    def __init__(self, length: float, n_elements: int, section: BeamSection, origin=(0.0, 0.0),
                 axis=(0.0, -1.0), corotational: bool = True) -> None:
        super().__init__(length, n_elements, section, origin, axis, corotational)
        self.normal = np.array([-self.axis[1], self.axis[0]])
        self._K0 = self.internal_force(np.zeros(self.ndof), tangent=True, linear=False)[1]

    # -- kinematics ---------------------------------------------------------------------
    def _frames(self, q: np.ndarray):
        """Chord (c, s, l) and local quantities (u, θ̄_1, θ̄_2) of every element."""
        Q = q.reshape(-1, 3)
        d = self._dX + (Q[1:, :2] - Q[:-1, :2])  # rounded as l_0, not as |X|
        l = np.hypot(d[:, 0], d[:, 1])
        c, s = d[:, 0] / l, d[:, 1] / l
        c0, s0 = self.axis
        alpha = np.arctan2(c0 * s - s0 * c, c0 * c + s0 * s)  # β - β_0
        th1 = np.remainder(Q[:-1, 2] - alpha + np.pi, 2.0 * np.pi) - np.pi
        th2 = np.remainder(Q[1:, 2] - alpha + np.pi, 2.0 * np.pi) - np.pi
        u = (l * l - self.l0 * self.l0) / (l + self.l0)
        return c, s, l, u, th1, th2

    def _corotational_force(self, q: np.ndarray, tangent: bool):
        """f_int and, with ``tangent``, K_T of the corotational elements (exact)."""
        if not JIT:
            return self.internal_force_numpy(q, tangent)
        sec = self.section
        f = np.zeros(self.ndof)
        ab = self.band.zeros() if tangent else np.zeros((1, 1))
        _element_loop(self._dX, q.reshape(-1, 3), self.axis[0], self.axis[1], self.l0, sec.EA, sec.EI,
                      f, ab, self.band.b, tangent)
        return f, (ab if tangent else None)

    def internal_force_numpy(self, q: np.ndarray, tangent: bool = False):
        """:meth:`internal_force` of the corotational element in numpy, all elements at once
        (the compiled loop's twin)."""
        sec, l0 = self.section, self.l0
        c, s, l, u, th1, th2 = self._frames(q)
        N = sec.EA * u / l0
        k = sec.EI / l0
        M1, M2 = k * (4.0 * th1 + 2.0 * th2), k * (2.0 * th1 + 4.0 * th2)
        Ms = (M1 + M2) / l
        fe = np.stack([-c * N - s * Ms, -s * N + c * Ms, M1, c * N + s * Ms, s * N - c * Ms, M2], axis=1)
        f = np.zeros(self.ndof)
        F = f.reshape(-1, 3)
        F[:-1] += fe[:, :3]
        F[1:] += fe[:, 3:]
        if not tangent:
            return f, None
        zero = np.zeros_like(c)
        r = np.stack([-c, -s, zero, c, s, zero], axis=1)
        z = np.stack([s, -c, zero, -s, c, zero], axis=1)
        b1 = z / l[:, None] * -1.0
        b1[:, 2] += 1.0
        b2 = z / l[:, None] * -1.0
        b2[:, 5] += 1.0
        ka = sec.EA / l0
        Ke = (ka * r[:, :, None] * r[:, None, :]
              + k * (4.0 * b1[:, :, None] * b1[:, None, :] + 2.0 * b1[:, :, None] * b2[:, None, :]
                     + 2.0 * b2[:, :, None] * b1[:, None, :] + 4.0 * b2[:, :, None] * b2[:, None, :])
              + (N / l)[:, None, None] * z[:, :, None] * z[:, None, :]
              + (Ms / l)[:, None, None] * (r[:, :, None] * z[:, None, :] + z[:, :, None] * r[:, None, :]))
        return f, self.band.assemble(Ke)

    def strain_energy(self, q: np.ndarray) -> float:
        """Σ_e ½ EA/l_0 u² + EI/l_0 (2θ̄_1² + 2θ̄_1θ̄_2 + 2θ̄_2²), J: the elements' energy."""
        if not self.corotational:
            return 0.5 * float(q @ self.band.matvec(self._K0, q))
        sec, l0 = self.section, self.l0
        _, _, _, u, th1, th2 = self._frames(q)
        return float(0.5 * sec.EA / l0 * (u @ u)
                     + sec.EI / l0 * np.sum(2.0 * th1 * th1 + 2.0 * th1 * th2 + 2.0 * th2 * th2))

    # -- stations along the needle --------------------------------------------------------
    def stations(self, q: np.ndarray, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The centerline at stations s: (elements (m,), x (m, 2), unit tangents (m, 2), J (m, 2, 6)).

        J = ∂x(s)/∂q_e on the element's dofs 3e .. 3e + 5, exactly: a force F at s is the
        nodal load J^T F (the virtual work F·δx(s)), and a point held at s is the row J δq
        (the shaft constraint's, in the coupling).
        """
        return self._stations(q, s)[:4]

    def _stations(self, q: np.ndarray, s):
        return self.stations_located(q, *self.locate(s))

    def stations_located(self, q: np.ndarray, e: np.ndarray, xi: np.ndarray):
        """(elements, x, t, J, x - X) at stations given by :meth:`locate` (a step's fixed
        stations, located once)."""
        m = e.size
        x, t, J, u = np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2, 6)), np.empty((m, 2))
        _station_loop(self._dX, self.X, q.reshape(-1, 3), self.axis[0], self.axis[1], self.l0, e, xi,
                      self.corotational, x, t, J, u)
        return e, x, t, J, u

    def displacements(self, q: np.ndarray, s) -> np.ndarray:
        """x(s) - X(s) at stations s, (m, 2), m, from the dofs alone (no reference
        coordinates, so without their rounding)."""
        return self._stations(q, s)[4]

    # -- inertia ------------------------------------------------------------------------
    def mass(self, kind: str = "consistent") -> np.ndarray:
        """The band of the mass matrix (constant: the elements' reference frames).

        Args:
            kind: "consistent" (axial linear, lateral Hermite, ρI on the rotations) or
                "lumped" (ρA l/2 a node and direction, ρA l³/78 on the rotations: HRZ).

        Note:
            Raises ValueError for another kind.
        """
        sec, l = self.section, self.l0
        m = np.zeros((6, 6))
        if kind == "consistent":
            ax = sec.rho_A * l / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
            lat = hermite.mass(sec.rho_A, l)
            rot = sec.rho_I / (30.0 * l) * np.array([[36.0, 3 * l, -36.0, 3 * l],
                                                    [3 * l, 4 * l * l, -3 * l, -l * l],
                                                    [-36.0, -3 * l, 36.0, -3 * l],
                                                    [3 * l, -l * l, -3 * l, 4 * l * l]])
            lat = lat + rot
        elif kind == "lumped":
            ax = np.diag([0.5, 0.5]) * sec.rho_A * l
            lat = np.diag([0.5 * sec.rho_A * l, sec.rho_A * l ** 3 / 78.0 + 0.5 * sec.rho_I * l,
                           0.5 * sec.rho_A * l, sec.rho_A * l ** 3 / 78.0 + 0.5 * sec.rho_I * l])
        else:
            raise ValueError(f"Beam2D.mass: kind must be 'consistent' or 'lumped', got {kind!r}")
        # local (u_1, w_1, θ_1, u_2, w_2, θ_2) -> global through the reference axes
        iu, iw = [0, 3], [1, 2, 4, 5]
        m[np.ix_(iu, iu)] = ax
        m[np.ix_(iw, iw)] = lat
        T = np.zeros((6, 6))
        for k in (0, 3):
            T[k, k:k + 2] = self.axis
            T[k + 1, k:k + 2] = self.normal
            T[k + 2, k + 2] = 1.0
        Me = T.T @ m @ T
        return self.band.assemble(np.broadcast_to(Me, (self.n_elements, 6, 6)).copy())

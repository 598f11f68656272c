"""Strain-stiffening hyperelastic tissue (one-term Ogden, Veronda-Westmann) with Prony viscoelasticity.

Ψ = κ/2 (ln J)² + Ψ_iso(C̄) (H1), Ogden (H2), Veronda-Westmann (H3), μ and κ of (E, ν);
Prony stresses on the isochoric part (H4), integrated by (H5); a step's first residual from
the committed state (H6). More in docs/design.md,
"Module notes", `needle_dolfinx.physics.hyperelastic`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Sequence

import numpy as np
import ufl

from needle_dolfinx.physics import kinematics
from needle_dolfinx.physics.forms import Coefficients, StepKinematics
from needle_dolfinx.physics.tissue import lame

__all__ = ["Hyperelastic", "Ogden", "VerondaWestmann", "MAX_PRONY", "EPS_STRETCH", "moduli"]

#: At most this many Prony terms (g_i, τ_i).
MAX_PRONY = 3
#: The separation ε of the regularized principal stretches in (H2) (see the module notes).
EPS_STRETCH = 1e-5


def moduli(E, nu):
    """(μ, κ): shear and bulk moduli of (E, ν), Pa (numbers or UFL coefficients)."""
    lam, mu = lame(E, nu)
    return mu, lam + 2.0 * mu / 3.0


def _block(T, n: int):
    """The leading n x n block of a square UFL tensor (itself when n is its size)."""
    if T.ufl_shape[0] == n:
        return T
    return ufl.as_tensor([[T[i, j] for j in range(n)] for i in range(n)])


@dataclass
class Hyperelastic(Coefficients):
    """A decoupled hyperelastic solid (H1) with a Prony series (H4)-(H5); subclasses give
    Ψ_iso (:meth:`isochoric_energy`).

    Attributes:
        E: long-time Young's modulus, Pa (small-strain limit, with ν).
        nu: long-time Poisson ratio ν.
        prony_g: relative moduli g_i >= 0 of the Prony terms (0 to 3 of them): the
            isochoric stress of a step stretch is (1 + Σ g_i) times the long-time one at once.
        prony_tau: relaxation times τ_i > 0, s (as many as ``prony_g``).
        rho: density, kg/m^3.
        thickness: out-of-plane thickness b, m (planar 2D only).
        plane: "strain" or "axisymmetric" (2D only; a 3D displacement space is the continuum).

    Note:
        Raises ValueError for plane stress, unequal Prony lists, more than
        :data:`MAX_PRONY` terms, a negative g_i or a τ_i that is not > 0.
    """

    E: float = 20e3
    nu: float = 0.35
    prony_g: Sequence[float] = field(default_factory=tuple)
    prony_tau: Sequence[float] = field(default_factory=tuple)
    rho: float = 1000.0
    thickness: float = 0.01
    plane: str = "strain"
    linear: bool = False
    #: ∂R/∂Δu is symmetric: the stresses derive from Ψ, the Prony history is constant in a
    #: step and symmetric (the integrator factorizes it by Cholesky)
    symmetric_jacobian: ClassVar[bool] = True

    def __post_init__(self) -> None:
        kinematics.check_plane(self.plane, ("strain", "axisymmetric"), who=type(self).__name__)
        self.prony_g = tuple(float(g) for g in self.prony_g)
        self.prony_tau = tuple(float(t) for t in self.prony_tau)
        if len(self.prony_g) != len(self.prony_tau):
            raise ValueError(f"prony_g has {len(self.prony_g)} values, prony_tau {len(self.prony_tau)}: "
                             f"one relaxation time per term")
        if len(self.prony_g) > MAX_PRONY:
            raise ValueError(f"at most {MAX_PRONY} Prony terms, got {len(self.prony_g)}")
        if any(not g >= 0 for g in self.prony_g) or any(not t > 0 for t in self.prony_tau):
            raise ValueError("prony_g must be >= 0 and prony_tau > 0 s")
        self._state: Any = None

    # -- the energy -------------------------------------------------------------------
    def isochoric_energy(self, Cbar, field):
        """Ψ_iso(C̄), J per m³ (C̄ 3 x 3; coefficients on the mesh of ``field``)."""
        raise NotImplementedError

    def _setting(self, field) -> str:
        """"3d", "strain" or "axisymmetric" for the forms on ``field``."""
        return kinematics.setting(field, self.plane)

    def _F3(self, u):
        """The 3 x 3 deformation gradient of the setting (plane strain: F_33 = 1)."""
        return kinematics.embed(kinematics.deformation_gradient(u, self.plane), 1.0)

    def energy_density(self, F, field):
        """Ψ of (H1) at the 3 x 3 deformation gradient F."""
        mu, kappa = moduli(self.coef(field, "E"), self.coef(field, "nu"))
        J = ufl.det(F)
        C = F.T * F
        return 0.5 * kappa * ufl.ln(J) ** 2 + self.isochoric_energy(J ** (-2.0 / 3.0) * C, field)

    def stresses(self, F, field):
        """(S_vol, S_iso): the 3 x 3 second Piola-Kirchhoff stresses of (H1)/(H4) at F,
        S_vol = κ ln J C⁻¹ and S_iso = J^{-2/3} (S̄ - ⅓ (S̄ : C) C⁻¹), S̄ = 2 ∂Ψ_iso/∂C̄
        (Holzapfel (6.89): the derivative is taken with respect to C̄ alone)."""
        return self._stresses_and_energy(F, field)[:2]

    def _stresses_and_energy(self, F, field):
        """(S_vol, S_iso, Ψ) at F, Ψ of (H1) written on the stresses' own ln J and C̄: the
        compiled commit then computes the principal stretches' powers (and in 3D the cubic's
        roots) once for the three."""
        _, kappa = moduli(self.coef(field, "E"), self.coef(field, "nu"))
        J = ufl.det(F)
        lnJ = ufl.ln(J)
        S_iso, psi_iso, Cinv = self.isochoric_stress(F.T * F, J, lnJ, field)
        return kappa * lnJ * Cinv, S_iso, 0.5 * kappa * lnJ * lnJ + psi_iso

    def isochoric_stress(self, C, J, lnJ, field):
        """(S_iso, Ψ_iso, C⁻¹) at C (J = det F, its ln given): S̄ = 2 ∂Ψ_iso/∂C̄ by UFL's
        differentiation of :meth:`isochoric_energy` (a subclass may write it out)."""
        Cinv = ufl.inv(C)
        j23 = ufl.exp(-2.0 / 3.0 * lnJ)  # J^{-2/3}: exp and ln are cheaper than pow
        Cbar = ufl.variable(j23 * C)
        psi_iso = self.isochoric_energy(Cbar, field)
        return _isochoric(2.0 * ufl.diff(psi_iso, Cbar), C, Cinv, j23), psi_iso, Cinv

    # -- internal variables -----------------------------------------------------------
    def attach(self, V) -> None:
        """Create the state at t_n (P_n, S_iso,n and the Q_i, zero: the tissue starts
        unstrained and relaxed) on V's mesh."""
        n = kinematics.grad(ufl.TrialFunction(V), self.plane).ufl_shape[0]
        self._n = n
        self._space = kinematics.InternalSpace(V, (n, n), self.plane)
        sp = self._space
        self._P = sp.function("P_n")
        self._S = sp.function("S_iso_n")
        self._Q = [sp.function(f"Q_{i}") for i in range(len(self.prony_g))]
        self._psi = sp.scalar_function("psi_n")
        self._weights = sp.weights(self.weight_of(ufl.TrialFunction(V)))
        self._energy = 0.0
        self._commit_expr: dict[str, tuple] = {}

    def _terms(self, kin: StepKinematics, field):
        """Per Prony term (g_i, e^{-x_i}, γ_i) of (H5), UFL expressions of the step's Δt."""
        out = []
        for i in range(len(self.prony_g)):
            x = kin.dt / self.coef_item(field, "prony_tau", i)
            ex = ufl.exp(-x)
            out.append((self.coef_item(field, "prony_g", i), ex, (1.0 - ex) / x))
        return out

    def _new_state(self, kin: StepKinematics, field, internal: bool = True):
        """(P_{n+1}, S_iso,n+1, [Q_{i,n+1}], Ψ_{n+1}) as UFL expressions (natural n x n
        blocks); ``internal = False``: P_{n+1} alone, S_iso written once (the residual's kernel)."""
        n = self._n
        F = self._F3(kin.u_new)
        S_vol, S_iso, psi = self._stresses_and_energy(F, field)
        S_vol, S_iso, F = _block(S_vol, n), _block(S_iso, n), _block(F, n)
        if kin.mode == "static":  # fully relaxed: Q_i = 0
            return F * (S_vol + S_iso), S_iso, [], psi
        terms = self._terms(kin, field)
        if not internal:
            # (H4)-(H5): S = S_vol + (1 + Σ g_i γ_i) S_iso + Σ (e^{-x_i} Q_i - g_i γ_i S_iso,n)
            scale, history = 1.0, 0.0 * self._S
            for (g, ex, gam), Q in zip(terms, self._Q):
                scale = scale + g * gam
                history = history + ex * Q - g * gam * self._S
            return F * (S_vol + scale * S_iso + history), None, None, None
        Q_new = [ex * Q + g * gam * (S_iso - self._S) for (g, ex, gam), Q in zip(terms, self._Q)]
        S = S_vol + S_iso
        for Q in Q_new:
            S = S + Q
        return F * S, S_iso, Q_new, psi

    def first_piola(self, kin: StepKinematics, field):
        """P at the level the balance needs: P_{n+1-α_f} (step), relaxed P(u) (static), P_n (state)."""
        if kin.mode == "state":
            return self._P
        P_new = self._new_state(kin, field, internal=False)[0]
        if kin.mode == "static":
            return P_new
        return (1.0 - kin.alpha_f) * P_new + kin.alpha_f * self._P

    # -- the forms --------------------------------------------------------------------
    def internal_force(self, kin: StepKinematics, w, dx):
        H = kinematics.grad(w, self.plane)
        return self.weight_of(w) * ufl.inner(self.first_piola(kin, w), H) * self._space.rule(dx)

    def start_force(self, kin: StepKinematics, w, dx):
        """The internal virtual work of the step at Δu = 0 from the committed state (H6):
        P_{n+1-α_f} = P_n - (1 - α_f) F_n Σ (1 - e^{-x_i}) Q_i,n, a polynomial form in u_n
        and the stored P_n, Q_i,n (none of the residual kernel's exp and ln). Valid only
        while P_n and the Q_i are those of u_n (after a commit)."""
        H = kinematics.grad(w, self.plane)
        P = self._P
        if self._Q:
            F = _block(self._F3(kin.u_old), self._n)
            decay = sum((1.0 - ex) * Q for (_, ex, _), Q in zip(self._terms(kin, w), self._Q))
            P = P - (1.0 - kin.alpha_f) * F * decay
        return self.weight_of(w) * ufl.inner(P, H) * self._space.rule(dx)

    def mass(self, a, w, dx):
        return self.weight_of(w) * self.coef(w, "rho") * ufl.inner(a, w) * dx

    def stored_energy(self, u, dx):
        """∫ Ψ(C) (the long-time energy (H1); the Prony terms' share counts as dissipated)."""
        return self.weight_of(u) * self.energy_density(self._F3(u), u) * self._space.rule(dx)

    def commit(self, kin: StepKinematics) -> None:
        """(P_n, S_iso,n, Q_i) ← their values at t_{n+1} ((H5); static: relaxed, Q_i = 0),
        and the stored energy there: one evaluation of one compiled expression."""
        if kin.mode not in self._commit_expr:
            P, S, Q, psi = self._new_state(kin, kin.u_old)
            fns = [self._P, self._S, *self._Q[:len(Q)], self._psi]
            self._commit_expr[kin.mode] = (self._space.filler(fns, [P, S, *Q, psi]), len(Q))
        fill, nq = self._commit_expr[kin.mode]
        fill()  # every value is computed before any is written: the expression reads the state
        for Q in self._Q[nq:]:  # static: the Prony terms have relaxed
            Q.x.array[:] = 0.0
        self._energy = float(self._weights @ self._psi.x.array[:self._weights.size])

    def committed_energy(self) -> float:
        """This process's part of ∫ Ψ at the last committed state, J (the integrator sums
        the processes' parts; :meth:`stored_energy` as a form gives the same to rounding)."""
        return self._energy

    def relaxation(self, t) -> np.ndarray:
        """The isochoric relaxation function 1 + Σ g_i e^{-t/τ_i} (for float parameters)."""
        t = np.asarray(t, dtype=float)
        return 1.0 + sum(g * np.exp(-t / tau) for g, tau in zip(self.prony_g, self.prony_tau))


#: Below q = SERIES_Q m² the in-plane pair of (H2) is summed by its series (see _power_sum).
SERIES_Q = 1e-8


def _power_sum(Cbar, plane: str, beta):
    """Σ_a c_a^β over the eigenvalues c_a of the 3 x 3 C̄ (H2, β = α/2).

    Plane strain and axisymmetric: C̄ is block diagonal, its out-of-plane or hoop entry c_3
    an eigenvalue, the in-plane pair m ± √q (m = ½ (C̄_aa + C̄_bb), q = ¼ (C̄_aa - C̄_bb)² +
    C̄_ab C̄_ba). f(m + √q) + f(m - √q) is even in √q, a smooth function of q; for q below
    SERIES_Q m² it is its series 2f + f⁽²⁾ q + f⁽⁴⁾ q²/12 (the next term is < 1e-24 of the
    first), above it the closed form, whose derivatives are then well conditioned.
    3D: the regularized roots of the deviator's cubic (module notes).
    """
    if plane in ("strain", "axisymmetric") and Cbar.ufl_shape[0] == 3:
        a, b, k = (0, 1, 2) if plane == "strain" else (0, 2, 1)
        m = 0.5 * (Cbar[a, a] + Cbar[b, b])
        # C̄_ab C̄_ba, not C̄_ab²: ∂/∂C̄ of a symmetric tensor must come out symmetric
        q = 0.25 * (Cbar[a, a] - Cbar[b, b]) ** 2 + Cbar[a, b] * Cbar[b, a]
        small = ufl.lt(q, SERIES_Q * m * m)
        root = ufl.sqrt(ufl.conditional(small, SERIES_Q * m * m, q))
        exact = _power(m + root, beta) + _power(m - root, beta)
        mb, m2 = _power(m, beta), 1.0 / (m * m)
        series = mb * (2.0 + beta * (beta - 1.0) * m2 * q
                       + beta * (beta - 1.0) * (beta - 2.0) * (beta - 3.0) / 12.0 * m2 * m2 * q * q)
        return ufl.conditional(small, series, exact) + _power(Cbar[k, k], beta)
    m, D, p, r, theta = _cubic(Cbar)
    return sum(_power(m + 2.0 * p * ufl.cos(theta - 2.0 * math.pi * j / 3.0), beta) for j in range(3))


def _isochoric(Sbar, C, Cinv, j23):
    """S_iso = J^{-2/3} (S̄ - ⅓ (S̄ : C) C⁻¹) of S̄ = 2 ∂Ψ_iso/∂C̄ (Holzapfel (6.89))."""
    S_iso = j23 * (Sbar - ufl.inner(Sbar, C) / 3.0 * Cinv)
    return S_iso


def _cubic(Cbar):
    """(m, D, p, r, θ) of the deviator's cubic (module notes): C̄ = m I + D, the roots
    m + 2p cos(θ - 2πj/3) of the regularized J₂, r = cos 3θ."""
    m = ufl.tr(Cbar) / 3.0
    D = Cbar - m * ufl.Identity(3)
    J2 = 0.5 * ufl.inner(D, D) + 3.0 * EPS_STRETCH ** 2
    p = ufl.sqrt(J2 / 3.0)
    r = ufl.det(D) / (2.0 * p * (J2 / 3.0))  # p³ as p·p²: UFL's p**3 is a pow call in each derivative
    return m, D, p, r, ufl.acos(r) / 3.0


def _cubic_stress(C, lnJ, beta, k):
    """(S_iso, Ψ_iso, C⁻¹) of Ψ_iso = k (Σ c_j^β - 3) (H2) in 3D, c_j the regularized roots
    of _cubic at C̄ = J^{-2/3} C, the derivative written out:
    ∂c_j/∂C̄ = I/3 + cos θ_j D/(3p) + 2p sin θ_j/(3 sin 3θ) ∂r/∂C̄ (θ_j = θ - 2πj/3),
    ∂r/∂C̄ = dev(D²)/(2p³) - r D/(2p²) (∂ det D/∂C̄ = dev cof D = dev D², D symmetric),
    sin 3θ = √(1 - r²); cos θ_j and sin θ_j from cos θ and sin θ."""
    j23 = ufl.exp(-2.0 / 3.0 * lnJ)
    Cbar = j23 * C
    m, D, p, r, theta = _cubic(Cbar)
    ct, st = ufl.cos(theta), ufl.sin(theta)
    s3 = ufl.sqrt(1.0 - r * r)
    I = ufl.Identity(3)
    psi, A0, A1, A2 = 0.0, 0.0, 0.0, 0.0
    for j in range(3):
        cp, sp = math.cos(2.0 * math.pi * j / 3.0), math.sin(2.0 * math.pi * j / 3.0)
        cj, sj = ct * cp + st * sp, st * cp - ct * sp  # cos θ_j, sin θ_j
        c = m + 2.0 * p * cj
        f = k * ufl.exp(beta * ufl.ln(c))
        df = beta * f / c
        psi, A0, A1, A2 = psi + f, A0 + df, A1 + df * cj, A2 + df * sj
    p2 = p * p
    DD = D * D
    dr = (DD - ufl.tr(DD) / 3.0 * I) / (2.0 * p * p2) - r / (2.0 * p2) * D
    Sbar = 2.0 * (A0 / 3.0 * I + A1 / (3.0 * p) * D + 2.0 * p * A2 / (3.0 * s3) * dr)
    Cinv = ufl.inv(C)
    return _isochoric(Sbar, C, Cinv, j23), psi - 3.0 * k, Cinv


def _planar_stress(C, J, lnJ, plane: str, beta, k):
    """(S_iso, Ψ_iso, C⁻¹) of Ψ_iso = k (Σ c_a^β - 3) (H2) at a block-diagonal C (plane
    strain or axisymmetric), the derivative written out on the variables of _power_sum.

    C̄ = J^{-2/3} C has the eigenvalues c_a = J^{-2/3} ĉ_a of C: the pair ĉ_1,2 = m ± √q of
    C's in-plane block, ĉ_3 its out-of-plane (1) or hoop entry; the series' test q < SERIES_Q m²
    is the same on C as on C̄. With f_a = k c_a^β (f_2 = k³/(f_1 f_3): Π c_a = 1) and
    T = J^{-2/3} S̄ = 2 J^{-2/3} ∂Ψ_iso/∂C̄ in its components (the pair's
    g(m, q) = f(m + √q) + f(m - √q)):
    T_aa, T_bb = G_m ± 2 G_q d, T_ab = 2 G_q C_ba, T_33 = 2β f_3/ĉ_3, d = (C_aa - C_bb)/2,
    G_m = β (f_1/ĉ_1 + f_2/ĉ_2), G_q = β (f_1/ĉ_1 - f_2/ĉ_2)/(2√q) (below SERIES_Q m² the
    series' derivatives), and S_iso = T - ⅔ β Σ f_a C⁻¹ (S̄ : C̄ = 2β Σ f_a: Ψ_iso is
    homogeneous of degree β in C̄, the series too). 1/ĉ_1 = ĉ_2/det and 1/det(C) = 1/J²: no
    division but 1/J² and 1/(2√q) (or 1/m).
    """
    a, b, h = (0, 1, 2) if plane == "strain" else (0, 2, 1)
    m = 0.5 * (C[a, a] + C[b, b])
    d = 0.5 * (C[a, a] - C[b, b])
    q = d * d + C[a, b] * C[b, a]
    small = ufl.lt(q, SERIES_Q * m * m)
    root = ufl.sqrt(ufl.conditional(small, SERIES_Q * m * m, q))
    c1, c2 = m + root, m - root
    inv = 1.0 / ufl.conditional(small, m, 2.0 * root)
    det = C[a, a] * C[b, b] - C[a, b] * C[b, a]  # ĉ_1 ĉ_2
    iJ2 = 1.0 / (J * J)  # 1/det C
    ell = -2.0 / 3.0 * lnJ  # ln J^{-2/3}
    if plane == "strain":  # C_33 = 1
        inv_det, inv_h, ln3 = iJ2, 1.0, ell
    else:
        inv_det, inv_h, ln3 = C[h, h] * iJ2, det * iJ2, ufl.ln(C[h, h]) + ell
    e3 = ufl.exp(beta * ln3)
    e1 = ufl.exp(beta * (ufl.ln(ufl.conditional(small, m, c1)) + ell))  # the series reads m̄^β
    f1, f3 = k * e1, k * e3
    f2 = k / (e1 * e3)  # the closed form's f(c̄_2)
    x = q * inv * inv  # the series' q/m²
    b1, b2, b3, b4 = beta - 1.0, beta - 2.0, beta - 3.0, beta - 4.0
    g = ufl.conditional(small, f1 * (2.0 + beta * b1 * x + beta * b1 * b2 * b3 / 12.0 * x * x), f1 + f2)
    G_m = ufl.conditional(small, beta * f1 * inv * (2.0 + b1 * b2 * x + b1 * b2 * b3 * b4 / 12.0 * x * x),
                          beta * (f1 * c2 + f2 * c1) * inv_det)
    G_q = ufl.conditional(small, beta * b1 * f1 * inv * inv * (1.0 + b2 * b3 / 6.0 * x),
                          beta * (f1 * c2 - f2 * c1) * inv_det * inv)
    T = [[0.0] * 3 for _ in range(3)]
    Ci = [[0.0] * 3 for _ in range(3)]
    T[a][a], T[b][b] = G_m + 2.0 * G_q * d, G_m - 2.0 * G_q * d
    T[a][b], T[b][a] = 2.0 * G_q * C[b, a], 2.0 * G_q * C[a, b]
    T[h][h] = 2.0 * beta * f3 * inv_h
    Ci[a][a], Ci[b][b] = C[b, b] * inv_det, C[a, a] * inv_det
    Ci[a][b], Ci[b][a] = -C[a, b] * inv_det, -C[b, a] * inv_det
    Ci[h][h] = inv_h
    Cinv = ufl.as_tensor(Ci)
    return ufl.as_tensor(T) - (2.0 * beta / 3.0) * (g + f3) * Cinv, g + f3 - 3.0 * k, Cinv


def _power(x, beta):
    """x^β = e^{β ln x} for x > 0: its derivative β x^β / x reuses the exponential, where
    UFL's x**β would give a second pow (the kernels' costliest calls)."""
    return ufl.exp(beta * ufl.ln(x))


@dataclass
class Ogden(Hyperelastic):
    """One-term Ogden solid (H2) with Prony viscoelasticity; attributes as
    :class:`Hyperelastic`, and

    Attributes:
        ogden_alpha: the exponent α (≠ 0; 2 is neo-Hookean, larger stiffens sooner in
            tension).
    """

    ogden_alpha: float = 6.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not abs(self.ogden_alpha) > 0:
            raise ValueError("ogden_alpha must not be 0")

    def isochoric_energy(self, Cbar, field):
        mu, _ = moduli(self.coef(field, "E"), self.coef(field, "nu"))
        alpha = self.coef(field, "ogden_alpha")
        total = _power_sum(Cbar, self._setting(field), alpha / 2.0)
        return 2.0 * mu / alpha ** 2 * (total - 3.0)

    def isochoric_stress(self, C, J, lnJ, field):
        """(S_iso, Ψ_iso, C⁻¹) of (H2), the derivative written out: in plane strain and
        axisymmetric on the principal pair (_planar_stress), in 3D on the cubic's roots
        (_cubic_stress)."""
        plane = self._setting(field)
        mu, _ = moduli(self.coef(field, "E"), self.coef(field, "nu"))
        alpha = self.coef(field, "ogden_alpha")
        if plane not in ("strain", "axisymmetric"):
            return _cubic_stress(C, lnJ, alpha / 2.0, 2.0 * mu / alpha ** 2)
        return _planar_stress(C, J, lnJ, plane, alpha / 2.0, 2.0 * mu / alpha ** 2)


@dataclass
class VerondaWestmann(Hyperelastic):
    """Veronda-Westmann solid (H3) with Prony viscoelasticity; attributes as
    :class:`Hyperelastic`, and

    Attributes:
        vw_c2: the exponent c₂ > 0 (dimensionless; c₁ = μ/c₂ keeps the shear modulus μ).
    """

    vw_c2: float = 5.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.vw_c2 > 0:
            raise ValueError("vw_c2 must be > 0")

    def isochoric_energy(self, Cbar, field):
        mu, _ = moduli(self.coef(field, "E"), self.coef(field, "nu"))
        c2 = self.coef(field, "vw_c2")
        I1 = ufl.tr(Cbar)
        I2 = 0.5 * (I1 ** 2 - ufl.inner(Cbar, Cbar))
        return mu / c2 * (ufl.exp(c2 * (I1 - 3.0)) - 1.0) - 0.5 * mu * (I2 - 3.0)

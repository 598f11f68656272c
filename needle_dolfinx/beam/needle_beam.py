"""The needle beam in time: its state, the base held by the stage, static and dynamic solves.

Statics by Newton on the free dofs; dynamics by generalized-α with the nonlinear forces at
the intermediate level, (1 - α_f) f(q_{n+1}) + α_f f(q_n); the base node follows the stage;
a step can be retried from a snapshot (docs/design.md, "Module notes").
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
import scipy.sparse

from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.numerics.kernels import jit

__all__ = ["BeamState", "NeedleBeam", "BeamDidNotConverge"]


class BeamDidNotConverge(RuntimeError):
    """Newton on the beam stopped at its iteration limit (the state is left unchanged)."""


class BeamState(NamedTuple):
    """The beam at time t: dofs q, velocities v, accelerations a, and the forces f_int, f_ext
    that balanced at q (the α_f share of the next step)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    t: float
    f_int: np.ndarray
    f_ext: np.ndarray


class NeedleBeam:
    """A beam (:class:`~needle_dolfinx.beam.beam2d.Beam2D` or ``Beam3D``) with a state in time.

    Args:
        beam: the elements and nodes.
        scheme: the generalized-α scheme (ρ∞, Δt) of dynamic steps; None: statics only.
        mass: "consistent" or "lumped" (the beam's :meth:`mass`).
        damping: (a_M, a_K) of the Rayleigh damping C = a_M M + a_K K_0 (K_0: the tangent
            at q = 0), 1/s and s.
        tol: Newton stops when max |R| on the free dofs <= tol times the largest force
            term (internal, external, inertia), or after a correction below tol of the
            step's increment (rotations counted as L θ).
        max_iterations: Newton's limit (then :class:`BeamDidNotConverge`).

    Attributes:
        state: the current :class:`BeamState`.
        iterations: Newton iterations of the last solve.
        residual: R = f_ext - f_int - inertia of the last solve, (ndof,): on the base dofs,
            minus the force and moment the stage applies.
    """

    def __init__(self, beam, scheme: GeneralizedAlpha | None = None, mass: str = "consistent",
                 damping: tuple[float, float] = (0.0, 0.0), tol: float = 1e-10,
                 max_iterations: int = 30) -> None:
        self.beam, self.scheme = beam, scheme
        self.tol, self.max_iterations = float(tol), int(max_iterations)
        n, self.k = beam.ndof, beam.dpn
        band = beam.band
        self.M = band.zeros()
        self.C = band.zeros()
        if scheme is not None:
            self.M = beam.mass(mass)
            K0 = beam.internal_force(np.zeros(n), tangent=True, linear=True)[1]
            self.C = damping[0] * self.M + damping[1] * K0
        self._M = _csr(band, self.M)
        self._MC = band.zeros()  # c_M M + c_C C of the step's matrix
        if scheme is not None:
            c_M, c_C, _ = scheme.matrix_coefficients
            self._MC = c_M * self.M + c_C * self.C
        self._C = _csr(band, self.C) if np.any(self.C) else None
        z = np.zeros(n)
        self.state = BeamState(z, z.copy(), z.copy(), 0.0, z.copy(), z.copy())
        self._known: tuple = (None,)
        self._base = np.zeros(self.k)
        self.iterations = 0
        self.residual = np.zeros(n)
        self._round = 8.0 * np.finfo(float).eps
        self._fused = True  # the dynamic residual and matrix in one compiled pass (False: numpy)
        d = beam.dim
        self._weights = np.tile(np.r_[np.ones(d), np.full(self.k - d, beam.length)], beam.n_nodes)

    # -- the stage ------------------------------------------------------------------------
    def set_base(self, position=None, rotation=None) -> None:
        """Prescribe the base node for the next solve.

        Args:
            position: the base's position, (dim,), m (None: keep).
            rotation: 2D: the base's rotation from the reference axis, rad; 3D: its rotation
                vector ψ (3,) (R = exp(ψ̂) R_0). None: keep.
        """
        d = self.beam.dim
        if position is not None:
            self._base[:d] = np.asarray(position, dtype=float) - self.beam.X[0]
        if rotation is not None:
            self._base[d:] = rotation

    # -- solves -----------------------------------------------------------------------------
    def _loads(self, loads: Sequence, q: np.ndarray, t: float, K: np.ndarray | None = None) -> np.ndarray:
        """Σ of the loads at (q, t); their stiffness added into the band K if given."""
        f = np.zeros(self.beam.ndof)
        for load in loads:
            f += load(self.beam, q, t, K)
        return f

    def evaluate(self, dq: np.ndarray, loads: Sequence, t1: float, dynamic: bool = True,
                 tangent: bool = True):
        """The residual and step matrix at q_n + Δq (the body of one Newton iteration).

        Args:
            dq: the step's increment Δq (base dofs included).
            loads: the beam's loads (evaluated at q_n + Δq and t1).
            t1: the step's end time.
            dynamic: the generalized-α balance (False: statics, f_ext - f_int).
            tangent: also the matrix (False: A is None).

        Returns:
            (R, A, scale, f_int, f_ext): R = the α-level forces less the inertia (ndof,),
            A its band -∂R/∂Δq (the band of K_T, overwritten), the largest force term, and
            f_int, f_ext at q_n + Δq.
        """
        st, beam = self.state, self.beam
        q1 = st.q + dq
        f_int, K = beam.internal_force(q1, tangent=tangent)
        f_ext = self._loads(loads, q1, t1, K)
        if not dynamic:
            return f_ext - f_int, K, max(np.abs(f_int).max(), np.abs(f_ext).max()), f_int, f_ext
        sc = self.scheme
        assert sc is not None
        af = sc.alpha_f
        c_M, c_C, c_K = sc.matrix_coefficients
        if self._known[0] is not st:  # the parts of a_α, v_α known at t_n: once a state
            self._known = (st, *sc.known_parts(st.v, st.a))
        x_M, x_C = self._known[1:]
        if self._C is None and self._fused and K is not None:
            R = np.empty_like(dq)
            scale = _alpha_system(K, self._MC, self.M, beam.band.b, c_M, c_K, af, dq, x_M, f_int, f_ext,
                                  st.f_int, st.f_ext, R)
            return R, K, scale, f_int, f_ext
        inertia = self._M @ (c_M * dq + x_M)
        if self._C is not None:
            inertia = inertia + self._C @ (c_C * dq + x_C)
        R = (1.0 - af) * (f_ext - f_int) + af * (st.f_ext - st.f_int) - inertia
        A = None
        if K is not None:
            A = c_K * K
            A += self._MC
        return R, A, max(np.abs(f_int).max(), np.abs(f_ext).max(), np.abs(inertia).max()), f_int, f_ext

    def predictor(self) -> np.ndarray:
        """The first Δq of a step: Δt v_n + ½ Δt² a_n on the free dofs, the base to where
        :meth:`set_base` put it."""
        st, k, sc = self.state, self.k, self.scheme
        assert sc is not None
        dq = np.zeros_like(st.q)
        dq[k:] = sc.dt * st.v[k:] + 0.5 * sc.dt * sc.dt * st.a[k:]
        dq[:k] = self._base - st.q[:k]
        return dq

    def converged(self, delta: np.ndarray, dq: np.ndarray, last: float) -> tuple[bool, float]:
        """Newton's stop on the corrections (see :meth:`_newton`): (whether the error left
        after ``delta`` is below tol of the step's increment ``dq``, |delta| for the next rate)."""
        # The residual stalls at the round-off of the axial forces (~eps EA |x|/l_0), so
        # the corrections decide: with their rate ρ = |δ_k|/|δ_{k-1}| the error left is
        # ~ρ |δ_k| / (1 - ρ); below tol of the step's increment (rotations as L θ) the
        # state is kept with the forces of this evaluation (off by ~|R|).
        w, k = self._weights, self.k
        size = float(np.abs(delta * w[k:]).max())
        rho = size / last
        left = size if rho >= 1.0 or last == np.inf else size * rho / (1.0 - rho)
        return left <= max(self.tol * np.abs(dq * w).max(), self._round * self.beam.length), size

    def _newton(self, loads: Sequence, t1: float, dynamic: bool) -> np.ndarray:
        """Newton on Δq from the state; returns Δq and leaves f_int, f_ext at q_{n+1} in _last."""
        st, beam, k = self.state, self.beam, self.k
        if dynamic:
            dq = self.predictor()
        else:
            dq = np.zeros_like(st.q)
            dq[:k] = self._base - st.q[:k]
        last = np.inf  # the previous correction's size
        converged = False
        for it in range(1, self.max_iterations + 1):
            R, A, scale, f_int, f_ext = self.evaluate(dq, loads, t1, dynamic)
            r = np.abs(R[k:]).max()
            if r <= self.tol * scale or r == 0.0:
                converged = True
                break
            delta = beam.band.solve(beam.band.factor(A, k), R[k:])
            dq[k:] += delta
            converged, last = self.converged(delta, dq, last)
            if converged:
                break
        if not converged:
            raise BeamDidNotConverge(f"NeedleBeam: Newton did not converge in {self.max_iterations} "
                                     f"iterations (max |R| = {r:.3e} N of {scale:.3e} N)")
        self.iterations = it
        self.residual = R
        self._last = (f_int, f_ext)
        return dq

    def trial(self, loads: Sequence = ()) -> np.ndarray:
        """A dynamic step's Δq under ``loads`` without taking it (:meth:`accept` takes it
        with the forces of ``last``).

        Note:
            Raises :class:`BeamDidNotConverge` at Newton's limit.
        """
        assert self.scheme is not None
        return self._newton(loads, self.state.t + self.scheme.dt, dynamic=True)

    @property
    def last(self) -> tuple[np.ndarray, np.ndarray]:
        """(f_int, f_ext) of the last solve's state."""
        return self._last

    def solve_static(self, loads: Sequence = (), t: float | None = None) -> int:
        """Static equilibrium under ``loads`` with the base where :meth:`set_base` put it.

        Args:
            loads: callables ``load(beam, q, t, K)`` (:mod:`needle_dolfinx.beam.loads`).
            t: the time the loads are taken at (default: the state's).

        Returns:
            The Newton iterations.
        """
        st = self.state
        t = st.t if t is None else float(t)
        dq = self._newton(loads, t, dynamic=False)
        f_int, f_ext = self._last
        self.state = BeamState(st.q + dq, st.v, st.a, t, f_int, f_ext)
        return self.iterations

    def initialize(self, loads: Sequence = ()) -> None:
        """Before the first step: f_int, f_ext at the state's q and t, and the acceleration
        that balances them, M a = f_ext - f_int - C v on the free dofs (the base's stays)."""
        st, k = self.state, self.k
        f_int = self.beam.internal_force(st.q)[0]
        f_ext = self._loads(loads, st.q, st.t)
        a = st.a.copy()
        if self.scheme is not None:
            r = f_ext - f_int - (self._C @ st.v if self._C is not None else 0.0) - self._M @ a
            a[k:] += self.beam.band.solve(self.beam.band.factor(self.M, k), r[k:])
        self.state = st._replace(a=a, f_int=f_int, f_ext=f_ext)

    def step(self, loads: Sequence = ()) -> int:
        """One generalized-α step t_n -> t_n + Δt under ``loads`` (evaluated at t_{n+1}).

        Returns:
            The Newton iterations.

        Note:
            Raises RuntimeError without a scheme; :class:`BeamDidNotConverge` leaves the
            state as it was.
        """
        sc = self.scheme
        if sc is None:
            raise RuntimeError("NeedleBeam.step: no time scheme (give scheme=GeneralizedAlpha(...))")
        st = self.state
        t1 = st.t + sc.dt
        dq = self._newton(loads, t1, dynamic=True)
        self.accept(dq, *self._last)
        return self.iterations

    def accept(self, dq: np.ndarray, f_int: np.ndarray, f_ext: np.ndarray) -> None:
        """End a dynamic step with the increment Δq: q, v, a at t_{n+1} (Newmark), and the
        forces f_int, f_ext that balanced there."""
        sc, st = self.scheme, self.state
        assert sc is not None
        v1, a1 = sc.update(dq, st.v, st.a)
        self.state = BeamState(st.q + dq, v1, a1, st.t + sc.dt, f_int, f_ext)

    # -- retry -------------------------------------------------------------------------------
    def snapshot(self) -> tuple:
        """The state and the prescribed base (copies)."""
        st = self.state
        return (BeamState(st.q.copy(), st.v.copy(), st.a.copy(), st.t, st.f_int.copy(), st.f_ext.copy()),
                self._base.copy())

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        st, base = snap
        self.state = BeamState(st.q.copy(), st.v.copy(), st.a.copy(), st.t, st.f_int.copy(), st.f_ext.copy())
        self._base = base.copy()

    # -- observables ----------------------------------------------------------------------
    def kinetic_energy(self) -> float:
        """½ v^T M v, J."""
        v = self.state.v
        return 0.5 * float(v @ (self._M @ v))

    def strain_energy(self) -> float:
        """The elements' elastic energy at the state, J."""
        return self.beam.strain_energy(self.state.q)

    def base_force(self) -> np.ndarray:
        """The force (and moment) the stage applies to the base node in the last solve, (dpn,)."""
        return -self.residual[:self.k].copy()

    def tip_position(self) -> np.ndarray:
        """x(L), (dim,), m."""
        return self.beam.position(self.state.q, [self.beam.length])[0]

    def tip_direction(self) -> np.ndarray:
        """The unit tangent at the tip, (dim,)."""
        return self.beam.direction(self.state.q, [self.beam.length])[0]

    def _base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The base's current position and axis (the straight needle the stage would hold)."""
        beam, q = self.beam, self.state.q
        return beam.position(q, [0.0])[0], beam.direction(q, [0.0])[0]

    def tip_deflection(self, direction) -> float:
        """(x_tip - (x_base + L t_base))·b: the tip's offset from the straight needle along b, m.

        Args:
            direction: b, a unit vector normal to the base's axis (the bevel's plane).
        """
        x0, t0 = self._base_frame()
        return float((self.tip_position() - x0 - self.beam.length * t0) @ np.asarray(direction, dtype=float))

    def tip_angle(self, direction) -> float:
        """The tip tangent's angle from the base axis towards b, rad: atan2(t·b, t·t_base)."""
        t = self.tip_direction()
        t0 = self._base_frame()[1]
        return float(np.arctan2(t @ np.asarray(direction, dtype=float), t @ t0))


@jit
def _alpha_system(K, MC, M, bw, c_M, c_K, af, dq, x_M, f_int, f_ext, f_int_n, f_ext_n, R):
    """The undamped step's residual R = (1 - α_f)(f_ext - f_int) + α_f (f_ext,n - f_int,n)
    - M (c_M Δq + x_M) and its matrix K <- c_K K + c_M M (bands, in place); returns the
    largest force term (internal, external, inertia)."""
    n = dq.size
    scale = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(max(0, i - bw), min(n, i + bw + 1)):
            acc += M[bw + i - j, j] * (c_M * dq[j] + x_M[j])
        R[i] = (1.0 - af) * (f_ext[i] - f_int[i]) + af * (f_ext_n[i] - f_int_n[i]) - acc
        scale = max(scale, abs(f_int[i]), abs(f_ext[i]), abs(acc))
    for r in range(K.shape[0]):
        for j in range(n):
            K[r, j] = c_K * K[r, j] + MC[r, j]
    return scale


def _csr(band, ab: np.ndarray) -> scipy.sparse.csr_matrix:
    return scipy.sparse.csr_matrix(band.dense(ab))

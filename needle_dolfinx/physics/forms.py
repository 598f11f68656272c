"""The tissue-form interface: what a tissue model supplies, and the step it is evaluated on.

More in docs/design.md, "Module notes", `needle_dolfinx.physics.forms`.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import ufl
from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.physics import kinematics

#: The three ways a residual form is evaluated (see :class:`StepKinematics`).
MODES = ("step", "static", "state")


class StepKinematics:
    """UFL expressions of a generalized-α step in terms of the unknown increment Δu.

    Attributes (UFL expressions; the ``*_old`` and ``du`` are Functions):
        u_old, v_old, a_old: state at t_n.
        du: the unknown increment Δu = u_{n+1} - u_n.
        u_new, v_new, a_new: state at t_{n+1} (Newmark updates).
        u_alpha, v_alpha, a_alpha: x_{n+1-α_f} for u, v and x_{n+1-α_m} for a.
        dt, alpha_m, alpha_f, beta, gamma: the scheme's constants (fem.Constant, so that
            changing them does not recompile the forms).
        mode: "step" (a dynamic step), "static" (equilibrium u_new = u_old + Δu, v = a = 0;
            a model with memory takes its fully relaxed response) or "state" (the current
            state itself: u = u_old, v = v_old, Δu unused; for initial accelerations).

    Args:
        msh: the mesh (for the constants).
        u, v, a: Functions holding the state at t_n.
        du: Function holding the increment (the Newton unknown).
        scheme: :class:`needle_dolfinx.numerics.generalized_alpha.GeneralizedAlpha`.
        mode: one of :data:`MODES`.
    """

    def __init__(self, msh, u, v, a, du, scheme, mode: str = "step") -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        S = compat.ScalarType
        self.mode = mode
        self.dt = fem.Constant(msh, S(scheme.dt))
        self.alpha_m = fem.Constant(msh, S(scheme.alpha_m))
        self.alpha_f = fem.Constant(msh, S(scheme.alpha_f))
        self.beta = fem.Constant(msh, S(scheme.beta))
        self.gamma = fem.Constant(msh, S(scheme.gamma))
        self.u_old, self.v_old, self.a_old, self.du = u, v, a, du
        # A zero Constant rather than ufl.zero: grad() of it still knows its mesh.
        zero = fem.Constant(msh, compat.ScalarType((0.0,) * u.ufl_shape[0]))
        if mode == "step":
            self.u_new = u + du
            # the scheme's own formulas, on UFL objects with its constants
            self.v_new, self.a_new = scheme.update(du, v, a, coefficients=(self.beta, self.gamma, self.dt))
            self.u_alpha = u + (1.0 - self.alpha_f) * du  # mid(u_new, u, α_f), Δu kept apart
            self.v_alpha = scheme.mid(self.v_new, v, self.alpha_f)
            self.a_alpha = scheme.mid(self.a_new, a, self.alpha_m)
        elif mode == "static":
            self.u_new = self.u_alpha = u + du
            self.v_new = self.v_alpha = zero
            self.a_new = self.a_alpha = zero
        else:  # "state"
            self.u_new = self.u_alpha = u
            self.v_new = self.v_alpha = v
            self.a_new = self.a_alpha = a


@runtime_checkable
class TissueForm(Protocol):
    """A residual tissue form (advanced by NonlinearDynamics).

    Attributes:
        linear: True when ``internal_force`` is affine in the kinematics (then the Jacobian
            is constant for fixed Δt: one factorization, one correction per step).
        rho: density, kg/m^3 (a float or a DG0 Function for layers).
        thickness: out-of-plane thickness b, m; every form carries it, so forces are in N.
        plane (optional): the 2D hypothesis, "strain" (default), "stress" or
            "axisymmetric" (:mod:`needle_dolfinx.physics.kinematics`: forms weighted by 2πr,
            forces totals over the ring).

    Optional members (looked up here, by :func:`stored_energy`, :func:`attach`,
    :func:`commit` and :func:`damping_ratio`, so the integrators need not probe):
        ``stored_energy(u, dx) -> ufl.Form``: the stored (free) energy of the state u, J,
            with the model's internal variables at their current values; default none
            (the energy dict then reports 0 strain energy).
        ``attach(V) -> None``: create the internal-variable Functions on V's mesh.
        ``commit(kin) -> None``: update the internal variables from a converged step
            (kin in "step" or "static" mode, Δu solved, u_old not yet updated).
        ``committed_energy() -> float``: this process's part of the stored energy at the
            state last committed (saves the integrator assembling ``stored_energy``).
        ``start_force(kin, w, dx) -> ufl.Form``: ``internal_force`` at Δu = 0 written
            with the committed internal variables (a cheaper form of the step's first
            residual; valid while they belong to u_n, i.e. after a commit).
        ``damping_ratio``: κ when C = κ K (a bilinear form; saves one product a step).
        ``symmetric_jacobian``: True when ∂R/∂Δu is symmetric (a hyperelastic form with
            history terms constant in the step): the integrator factorizes by Cholesky.
    """

    linear: bool
    rho: object
    thickness: float

    def mass(self, a, w, dx: ufl.Measure) -> ufl.Form:
        """Mass form a_M(a, w) = ∫ b ρ a·w dx."""

    def internal_force(self, kin: StepKinematics, w, dx: ufl.Measure) -> ufl.Form:
        """Internal virtual work at the generalized-α level, linear in the test function w."""


def has_residual_form(tissue) -> bool:
    """True when the tissue supplies ``internal_force`` (a :class:`TissueForm`)."""
    return callable(getattr(tissue, "internal_force", None))


def bilinear_internal_force(tissue, kin: StepKinematics, w, dx: ufl.Measure) -> ufl.Form:
    """a_K(u_α, w) + a_C(v_α, w) of a bilinear tissue (the Kelvin-Voigt form, eq. 4)."""
    form = tissue.stiffness(kin.u_alpha, w, dx)
    if kin.mode != "static":
        form = form + tissue.damping(kin.v_alpha, w, dx)
    return form


def internal_force(tissue, kin: StepKinematics, w, dx: ufl.Measure) -> ufl.Form:
    """The tissue's internal virtual work, from ``internal_force`` or its bilinear forms."""
    if has_residual_form(tissue):
        return tissue.internal_force(kin, w, dx)
    return bilinear_internal_force(tissue, kin, w, dx)


def stored_energy(tissue, u, dx: ufl.Measure):
    """The stored energy form of the state u, or None if the tissue does not define one.

    A bilinear tissue stores ½ a_K(u, u).
    """
    fn = getattr(tissue, "stored_energy", None)
    if callable(fn):
        return fn(u, dx)
    if callable(getattr(tissue, "stiffness", None)):
        return 0.5 * tissue.stiffness(u, u, dx)
    return None


def attach(tissue, V) -> None:
    """Let a form with internal variables create them on V (its ``attach``, if any)."""
    fn = getattr(tissue, "attach", None)
    if callable(fn):
        fn(V)


def start_force(tissue, kin: StepKinematics, w, dx: ufl.Measure) -> ufl.Form | None:
    """The form's internal virtual work at Δu = 0 from its committed state (its
    ``start_force``), or None when it has none."""
    fn = getattr(tissue, "start_force", None)
    return fn(kin, w, dx) if callable(fn) else None


def commit(tissue, kin: StepKinematics) -> None:
    """Update a form's internal variables from a converged step (its ``commit``, if any)."""
    fn = getattr(tissue, "commit", None)
    if callable(fn):
        fn(kin)


def committed_energy(tissue) -> float | None:
    """This process's part of the stored energy at the state the form last committed (its
    ``committed_energy``), or None: then the integrator assembles :func:`stored_energy`."""
    fn = getattr(tissue, "committed_energy", None)
    return fn() if callable(fn) else None


def symmetric_jacobian(tissue) -> bool:
    """True when the form states that its Jacobian is symmetric (``symmetric_jacobian``):
    a hyperelastic form, so that the integrator keeps Cholesky."""
    return bool(getattr(tissue, "symmetric_jacobian", False))


def damping_ratio(tissue) -> float | None:
    """κ if the form states C = κ K (``damping_ratio``), else None."""
    return getattr(tissue, "damping_ratio", None)


# -- small UFL helpers shared by the forms ------------------------------------------------
def coefficient(msh, value):
    """A material parameter for a form: UFL expressions (e.g. DG0 layer Functions) pass
    through, numbers become ``fem.Constant`` (a zero stays in the form, and a new value
    does not compile a new kernel)."""
    if isinstance(value, ufl.core.expr.Expr):
        return value
    return fem.Constant(msh, compat.ScalarType(value))


class Coefficients:
    """Mixin for tissue dataclasses: each material parameter becomes one form coefficient
    (:func:`coefficient`), created on first use and shared by every form of the model."""

    def coef(self, field, name: str):
        """The coefficient of attribute ``name`` on the mesh of ``field`` (an argument or
        a Function of the displacement space)."""
        cache = self.__dict__.setdefault("_coefficients", {})
        if name not in cache:
            cache[name] = coefficient(field.ufl_function_space().mesh, getattr(self, name))
        return cache[name]

    def coef_item(self, field, name: str, i: int):
        """The coefficient of element i of the list-valued attribute ``name``."""
        cache = self.__dict__.setdefault("_coefficients", {})
        key = f"{name}[{i}]"
        if key not in cache:
            cache[key] = coefficient(field.ufl_function_space().mesh, getattr(self, name)[i])
        return cache[key]

    def thickness_of(self, field):
        """The out-of-plane thickness b as a coefficient in 2D; 1 in 3D (no such direction)."""
        return self.coef(field, "thickness") if field.ufl_shape[0] == 2 else 1.0

    def weight_of(self, field):
        """The measure weight of the form's setting (:func:`kinematics.weight`): b as a
        coefficient (planar 2D), 2πr (``plane = "axisymmetric"``), 1 (3D)."""
        plane = getattr(self, "plane", "strain")
        if field.ufl_shape[0] == 2 and plane != "axisymmetric":
            return self.coef(field, "thickness")
        return kinematics.weight(field, None, plane)


def deformation_gradient(u, plane: str = "strain"):
    """F = I + H(u) of the setting (:func:`kinematics.deformation_gradient`): in planar 2D
    the in-plane part (the out-of-plane stretch is 1 in plane strain), 3 × 3 with
    F_θθ = 1 + u_r/r axisymmetric."""
    return kinematics.deformation_gradient(u, plane)

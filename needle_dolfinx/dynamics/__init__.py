"""The integrators of the tissue: one interface (:class:`Dynamics`), two strategies.

- :class:`TissueDynamics`: bilinear (linear) tissue forms, matrices assembled and
  factorized once (:mod:`.linear`);
- :class:`NonlinearDynamics`: forms given by their residual, Newton (:mod:`.nonlinear`).
"""
from needle_dolfinx.dynamics.base import Dynamics, LCMHook, LoadHook, NewtonStall
from needle_dolfinx.dynamics.linear import TissueDynamics
from needle_dolfinx.dynamics.nonlinear import (NewtonError, NewtonOptions, NonlinearDynamics, Prescribed,
                                               prescribe)



def dynamics_for(V, tissue, fixed_facets, scheme, solver: str | None = None, **options) -> Dynamics:
    """The integrator a tissue form needs: :class:`TissueDynamics` for bilinear forms
    (mass, damping, stiffness), :class:`NonlinearDynamics` for a form given by its residual.

    Args:
        V: the vector function space (:func:`needle_dolfinx.vector_space`).
        tissue: the tissue form (KelvinVoigt, Zener, NeoHookean, a registered one).
        fixed_facets: the facets held fixed (the bottom: ``facet_tags.find(TAGS["bottom"])``).
        scheme: the :class:`~needle_dolfinx.numerics.generalized_alpha.GeneralizedAlpha` step.
        solver: the linear solver (None: the default for the mesh).
        options: passed to the integrator chosen.

    Returns:
        The integrator.
    """
    from needle_dolfinx.physics.forms import has_residual_form
    if tissue.linear and not has_residual_form(tissue):
        return TissueDynamics(V, tissue, fixed_facets, scheme, solver=solver, **options)
    return NonlinearDynamics(V, tissue, fixed_facets, scheme, solver=solver, **options)


__all__ = ["dynamics_for", "Dynamics", "LCMHook", "LoadHook", "TissueDynamics", "NonlinearDynamics", "NewtonError",
           "NewtonStall", "NewtonOptions", "Prescribed", "prescribe"]

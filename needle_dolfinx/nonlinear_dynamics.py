"""Alias of :mod:`needle_dolfinx.dynamics.nonlinear`, for scripts that import it here."""
from needle_dolfinx.dynamics.nonlinear import (NewtonError, NewtonOptions, NonlinearDynamics, Prescribed,
                                               prescribe)

__all__ = ["NewtonError", "NewtonOptions", "NonlinearDynamics", "Prescribed", "prescribe"]

"""The integrators of the tissue: one interface (:class:`Dynamics`), two strategies.

- :class:`TissueDynamics`: bilinear (linear) tissue forms, matrices assembled and
  factorized once (:mod:`.linear`);
- :class:`NonlinearDynamics`: forms given by their residual, Newton (:mod:`.nonlinear`).
"""
from needle_dolfinx.dynamics.base import Dynamics, LCMHook, LoadHook
from needle_dolfinx.dynamics.linear import TissueDynamics
from needle_dolfinx.dynamics.nonlinear import (NewtonError, NewtonOptions, NonlinearDynamics, Prescribed,
                                               prescribe)

__all__ = ["Dynamics", "LCMHook", "LoadHook", "TissueDynamics", "NonlinearDynamics", "NewtonError",
           "NewtonOptions", "Prescribed", "prescribe"]

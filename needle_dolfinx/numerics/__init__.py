"""Numerics: generalized-alpha time stepping and factorized linear solvers."""

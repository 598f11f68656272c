"""A scene as a running simulation: the builder, the time loop, the rows it reports and the
health checks that end a run that has lost its meaning.

:mod:`.builder` turns a scene into objects, :mod:`.loop` advances them (``Simulation``),
:mod:`.observables` makes the row of a step, :mod:`.health` judges the state.
"""
from needle_dolfinx.simulation.loop import COLUMNS, COLUMNS_3D, DivergenceError, Simulation, StepTimes

__all__ = ["COLUMNS", "COLUMNS_3D", "DivergenceError", "StepTimes", "Simulation"]

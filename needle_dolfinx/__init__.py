"""needle-dolfinx: rigid needle insertion into viscoelastic tissue with the Local Constraint Method.

Modules by topic:

- :mod:`needle_dolfinx.physics` -- tissue forms (eqs. 3-4) and friction laws (eqs. 15, 18).
- :mod:`needle_dolfinx.geometry` -- the gmsh tissue mesh, the rigid needle, the mesh
  topology in numpy, tip location (eq. 7) and the chain of local regions (eqs. 8-11).
- :mod:`needle_dolfinx.numerics` -- generalized-alpha time stepping and linear solvers.
- :mod:`needle_dolfinx.lcm` -- the Local Constraint Method: friction point loads
  (eqs. 12-17) and shaft constraints (eq. 6).
- :mod:`needle_dolfinx.dynamics` -- the assembled tissue problem stepped in time.
- :mod:`needle_dolfinx.simulation` -- the paper's algorithm as one time loop.

Every quantity is in SI units (m, s, kg, N, Pa).
"""

__version__ = "0.1.0"

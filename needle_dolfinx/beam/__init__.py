"""The flexible needle as a beam (core tier): 2D and 3D corotational Euler-Bernoulli elements,
their static and generalized-α solves, and a spring-bed tissue to steer a bevel tip in.

Pure numpy/scipy; no DOLFINx. docs/design.md, "Flexible needle", says how the beam couples
to the tissue through the LCM.
"""

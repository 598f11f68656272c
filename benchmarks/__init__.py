"""The benchmarks of ``needle-dolfinx bench`` (a package of the source checkout)."""

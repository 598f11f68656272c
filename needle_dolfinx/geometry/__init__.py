"""Geometry: the tissue mesh, the rigid needle, tip location (eq. 7) and local regions (eqs. 8-11)."""

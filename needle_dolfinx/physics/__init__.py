"""Physics: tissue forms (eqs. 3-4) and friction laws (eqs. 15, 18)."""

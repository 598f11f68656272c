"""The Local Constraint Method: friction point loads (eqs. 12-17) and shaft constraints (eq. 6)."""

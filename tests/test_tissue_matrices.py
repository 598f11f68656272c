"""The tissue matrices and the initial acceleration against independently assembled forms.

M, C and K are assembled here from the textbook stress (conftest) with the Lamé pairs of
eq. 3: the elastic pair from (E, ν), the viscous pair from (c, ν_vis), each in plane
strain and plane stress, and compared with the dynamics' own matrices entry by entry.
"""
import numpy as np
import pytest
import ufl

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.tissue_mesh import TAGS
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.tissue import KelvinVoigt

from conftest import lame_pair, stress


def _independent(V, tissue):
    """(M, C, K) as dense arrays from forms written out here."""
    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    eps = ufl.sym(ufl.grad(w))
    b = tissue.thickness
    lam, mu = lame_pair(tissue.E, tissue.nu, tissue.plane)
    lam_v, mu_v = lame_pair(tissue.c, tissue.nu_vis, tissue.plane)
    forms = (b * tissue.rho * ufl.inner(p, w) * ufl.dx,
             b * ufl.inner(stress(p, lam_v, mu_v), eps) * ufl.dx,
             b * ufl.inner(stress(p, lam, mu), eps) * ufl.dx)
    return [compat.assemble_matrix(fem.form(a)).convert("dense").getDenseArray() for a in forms]


@pytest.mark.parametrize("plane", ["strain", "stress"])
def test_matrices_use_the_elastic_and_the_viscous_pair(coarse_block, plane):
    """ν_vis ≠ ν and c ≠ E: C comes from (c, ν_vis), K from (E, ν)."""
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=5e3, nu_vis=0.1, rho=900.0, plane=plane)
    V = compat.vector_space(coarse_block.mesh)
    dyn = TissueDynamics(V, tissue, coarse_block.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(0.9, 1e-3))
    ref = _independent(V, tissue)
    for name, mat, r in zip("MCK", (dyn.M, dyn.C, dyn.K), ref):
        got = mat.convert("dense").getDenseArray()
        assert np.abs(got - r).max() <= 1e-12 * np.abs(r).max(), name
    assert tissue.damping_ratio is None  # ν_vis ≠ ν: C is not proportional to K


def test_initial_acceleration_balances_the_initial_state(coarse_block):
    """a_0 from random u_0, v_0 and loads: M a_0 + C v_0 + K u_0 = f_0 on the free dofs."""
    tissue = KelvinVoigt(E=20e3, nu=0.35, c=5e3, nu_vis=0.2)
    V = compat.vector_space(coarse_block.mesh)
    dyn = TissueDynamics(V, tissue, coarse_block.facet_tags.find(TAGS["bottom"]), GeneralizedAlpha(0.9, 1e-3))
    n = dyn.n_owned
    fixed = np.zeros(n, dtype=bool)
    fixed[(2 * dyn.fixed_blocks[:, None] + np.arange(2)).ravel()] = True
    rng = np.random.default_rng(5)
    u0, v0, f0 = rng.normal(scale=1e-3, size=n), rng.normal(scale=1e-2, size=n), rng.normal(scale=1e-2, size=n)
    u0[fixed] = v0[fixed] = 0.0
    dyn.set_state(u=u0, v=v0)
    dyn.loads.append(lambda t, f: f.__iadd__(np.pad(f0, (0, f.size - n))))
    dyn.initialize_acceleration(0.0)
    M, C, K = _independent(V, tissue)
    a0 = dyn.a.x.array[:n]
    terms = (M @ a0, C @ v0, K @ u0, f0)
    resid = (terms[0] + terms[1] + terms[2] - terms[3])[~fixed]
    size = max(np.abs(t[~fixed]).max() for t in terms)
    assert np.abs(terms[1][~fixed]).max() > 1e-3 * size  # the viscous term takes part
    assert np.abs(resid).max() <= 1e-12 * size, np.abs(resid).max() / size
    assert np.all(a0[fixed] == 0.0)

"""The flexible needle as a second block of the LCM's local system (docs/design.md,
"Flexible needle"): the shaft rows with their beam entries -n⊥^T J(s) on the block
diagonal compliance diag(K_t^{-1}, K_b^{-1}) through the LCM's own ConstraintBasis give the
saddle-point solution of tissue + needle + constraints, solved here directly.

The tissue is a stand-in with the local system's algebra: an SPD stiffness on a grid of
nodes (a random-weight graph Laplacian per component plus a ground spring), the crossing
points edge points (1 - w) P_a + w P_b of it.
"""
from __future__ import annotations

import numpy as np

from needle_dolfinx.beam.beam2d import Beam2D
from needle_dolfinx.beam.coupling import BeamCompliance, beam_rows
from needle_dolfinx.beam.section import tube
from needle_dolfinx.lcm.local_system import ConstraintBasis

L = 0.1


def tissue(n_nodes: int, rng) -> np.ndarray:
    """An SPD 2D stiffness (2 n_nodes square): a chain-and-skip graph Laplacian ⊗ I + ground."""
    Lp = np.zeros((n_nodes, n_nodes))
    for i in range(n_nodes):
        for j in (i + 1, i + 3):
            if j < n_nodes:
                w = rng.uniform(50.0, 150.0)
                Lp[[i, j], [i, j]] += w
                Lp[i, j] -= w
                Lp[j, i] -= w
    return np.kron(Lp + 5.0 * np.eye(n_nodes), np.eye(2))


def problem(beam_scale: float = 1.0, seed: int = 4):
    rng = np.random.default_rng(seed)
    # the small-displacement element: the rows are the linearization of eq. 6 at q = 0
    beam = Beam2D(L, 10, tube(75e9, 0.5e-3), origin=(0.0, L), axis=(0.0, -1.0), corotational=False)
    q0 = np.zeros(beam.ndof)
    Kb = beam.internal_force(q0, tangent=True, linear=True)[1] * beam_scale
    nt = 12
    Kt = tissue(nt, rng)
    s = np.array([0.045, 0.058, 0.066, 0.079, 0.087, 0.095])  # the embedded stations
    m = s.size
    a = rng.integers(0, nt - 1, size=m)
    w = rng.uniform(0.1, 0.9, size=m)
    n_perp = np.tile(beam.normal, (m, 1))
    Gt = np.zeros((2 * nt, m))  # the tissue's entries w_i n⊥ on the point's two nodes
    for k in range(m):
        Gt[2 * a[k]:2 * a[k] + 2, k] += (1 - w[k]) * n_perp[k]
        Gt[2 * a[k] + 2:2 * a[k] + 4, k] += w[k] * n_perp[k]
    dofs, vals = beam_rows(beam, q0, s, n_perp)
    comp = BeamCompliance(beam, Kb)
    Gb = comp.columns(dofs, vals)  # (n_free, m)
    bt = rng.normal(size=2 * nt) * 1e-3
    bb = np.zeros(beam.ndof - 3)
    bb[-3:-1] = 0.02 * beam.normal  # a lateral tip load
    d = rng.normal(size=m) * 1e-6  # the rows' targets
    problem.points = (s, a, w)  # the stations and the crossing points' edges and weights
    return beam, Kt, beam.band.dense(Kb)[3:, 3:], Gt, Gb, bt, bb, d, comp


def direct(Kt, Kb, Gt, Gb, bt, bb, d):
    """[K_t 0 G_t; 0 K_b G_b; G_t^T G_b^T 0] [u; q; μ] = [b_t; b_b; d]."""
    nt, nb, m = Kt.shape[0], Kb.shape[0], Gt.shape[1]
    A = np.zeros((nt + nb + m, nt + nb + m))
    A[:nt, :nt], A[nt:nt + nb, nt:nt + nb] = Kt, Kb
    A[:nt, nt + nb:], A[nt:nt + nb, nt + nb:] = Gt, Gb
    A[nt + nb:, :nt], A[nt + nb:, nt:nt + nb] = Gt.T, Gb.T
    x = np.linalg.solve(A, np.concatenate([bt, bb, d]))
    return x[:nt], x[nt:nt + nb], x[nt + nb:]


def monolithic(Kt, Kb_inv, Gt, Gb, bt, bb, d):
    """The local system's way: Δ = Δ_0 + A^{-1} U z on T' = tissue ∪ beam (ConstraintBasis)."""
    nt = Kt.shape[0]
    Ainv = np.zeros((nt + Kb_inv.shape[0],) * 2)
    Ainv[:nt, :nt], Ainv[nt:, nt:] = np.linalg.inv(Kt), Kb_inv
    Y = np.vstack([Gt, Gb])
    x0 = Ainv @ np.concatenate([bt, bb])
    basis = ConstraintBasis(Ainv, Y)
    x = x0 + basis.AU @ basis.initial(d - Y.T @ x0)
    return x[:nt], x[nt:], Y


def test_needle_block_in_the_local_system_is_the_saddle_point_solution():
    """Tissue and needle displacements of the monolithic local solve against the direct
    saddle-point solve to 1e-9, the rows met to 1e-12 of the displacements, and the
    beam's compliance on the rows (one banded solve) the dense inverse's."""
    beam, Kt, Kb, Gt, Gb, bt, bb, d, comp = problem()
    u_ref, q_ref, mu = direct(Kt, Kb, Gt, Gb, bt, bb, d)
    Z = comp.apply(Gb)
    assert np.abs(Z - np.linalg.solve(Kb, Gb)).max() <= 1e-10 * np.abs(Z).max()
    u, q, Y = monolithic(Kt, np.linalg.inv(Kb), Gt, Gb, bt, bb, d)
    assert np.abs(u - u_ref).max() <= 1e-9 * np.abs(u_ref).max()
    assert np.abs(q - q_ref).max() <= 1e-9 * np.abs(q_ref).max()
    x = np.concatenate([u, q])
    assert np.abs(Y.T @ x - d).max() <= 1e-12 * np.abs(x).max()
    assert np.abs(mu).max() > 0.0 and np.abs(q).max() > 1e-9  # the needle bends and takes load
    # each point moved sideways as the needle's centerline did at its station (plus its target)
    s, a, w = problem.points
    U = u.reshape(-1, 2)
    moved = ((1 - w)[:, None] * U[a] + w[:, None] * U[a + 1]) @ beam.normal
    q_full = np.concatenate([np.zeros(3), q])
    needle = (beam.position(q_full, s) - beam.position(np.zeros(beam.ndof), s)) @ beam.normal
    assert np.abs(moved - needle - d).max() <= 1e-9 * np.abs(needle).max()


def test_stiff_needle_reduces_to_the_rigid_rows():
    """EI x 1e8: the tissue meets today's rows (no beam entries, the needle's loads on the
    stage) to 1e-4 of its displacement (measured 2.2e-5: the needle keeps 1e-8 of a
    compliance on the rows ~36 times the tissue's), where the flexible needle's tissue
    differs from them by more than 10 % (7.7 times)."""
    _, Kt, Kb, Gt, Gb, bt, bb, d, _ = problem(beam_scale=1e8)
    u_stiff = monolithic(Kt, np.linalg.inv(Kb), Gt, Gb, bt, bb, d)[0]
    u_rigid = direct(Kt, np.zeros((0, 0)), Gt, np.zeros((0, Gt.shape[1])), bt, np.zeros(0), d)[0]
    assert np.abs(u_stiff - u_rigid).max() <= 1e-4 * np.abs(u_rigid).max()
    _, Kt, Kb, Gt, Gb, bt, bb, d, _ = problem()
    u_flexible = monolithic(Kt, np.linalg.inv(Kb), Gt, Gb, bt, bb, d)[0]
    assert np.abs(u_flexible - u_rigid).max() > 0.1 * np.abs(u_rigid).max()

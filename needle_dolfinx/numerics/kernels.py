"""Compiled loops for the per-step vector work of the dynamics (numba), with numpy twins.

More in docs/design.md, "Module notes", `needle_dolfinx.numerics.kernels`.
"""
from __future__ import annotations

import os

import numpy as np

try:
    if os.environ.get("NEEDLE_JIT", "1") == "0":
        raise ImportError("disabled by NEEDLE_JIT=0")
    import numba
except ImportError:  # the numpy twins do the work
    numba = None

#: True when the compiled loops are in use.
JIT = numba is not None


def jit(fn):
    """Compile a small loop with numba (cached on disk) if it is available, else keep it.

    For loops over the few local unknowns (regions, constraint points): interpreted, they
    are slower but still correct, so they need no numpy twin.
    """
    return numba.njit(cache=True, nogil=True)(fn) if JIT else fn


def _inline(fn):
    """A helper of the compiled loops, inlined into them."""
    return numba.njit(inline="always")(fn) if JIT else fn


# -- numpy twins (the reference arithmetic) -----------------------------------------------
def rhs_numpy(b, f, S, w, fixed) -> None:
    """b = f - Σ_j w_j S_j (j < 5) on the owned dofs, then zero on the fixed dofs.

    ``f`` empty: no loads (they are all zero; skipping them saves a pass).
    """
    if f.size:
        np.copyto(b, f[:b.size])
    else:
        b[:] = 0.0
    for j in range(w.size):
        b -= w[j] * S[j]
    b[fixed] = 0.0


def increments_numpy(M, du, r, cm, scale, given, kappa, S) -> None:
    """S[5] = M Δu; S[given] = (r - c_M M Δu) scale; then S[6] = κ S[7] if κ ≥ 0.

    ``r`` is A Δu on the free rows (right-hand side plus local loads, minus c_K K Δu when
    the given product is C Δu): the given product comes out of the solve. Its fixed rows
    are the caller's. ``M`` is a :class:`~needle_dolfinx.numerics.products.SparseProduct`.
    """
    M(du, S[5])
    np.multiply(r - cm * S[5], scale, out=S[given])
    if kappa >= 0.0:
        np.multiply(S[7], kappa, out=S[6])


def newmark_numpy(u, v, a, du, f, S, c) -> np.ndarray:
    """Newmark update of (u, v, a) and of the carried products (rows 0-4 of S), in place.

    With c = (u_v, u_a, v_v, v_a, a_v, a_a, dt(1-γ), dt γ), the update coefficients of
    :meth:`GeneralizedAlpha.update` (x_{n+1} = c_Δu Δu + c_v v_n + c_a a_n for x = v, a):
    a_{n+1} = u_a Δu + v_a v_n + a_a a_n, v_{n+1} = v_n + dt((1-γ) a_n + γ a_{n+1}),
    u_{n+1} = u_n + Δu; the products alike (M v_{n+1} = v_v M v_n + a_v M a_n + u_v M Δu...,
    from rows 5-7: M Δu, C Δu, K Δu).

    Returns:
        [Δu·f, Δu·C v_n, Δu·C v_{n+1}, v_{n+1}·M v_{n+1}, u_{n+1}·K u_{n+1}] over the owned dofs.
    """
    uv, ua, vv, va, av, aa, g0, g1 = c
    n = S.shape[1]
    out = np.empty(5)
    duo = du[:n]
    out[0] = duo @ f[:n]
    out[1] = duo @ S[2]
    a_new = ua * du + va * v + aa * a
    v += g0 * a + g1 * a_new
    a[:] = a_new
    u += du
    for X, dX in ((0, 5), (2, 6)):  # M and C rows alike
        x_v, x_a = S[X].copy(), S[X + 1].copy()
        S[X] = vv * x_v + av * x_a + uv * S[dX]
        S[X + 1] = va * x_v + aa * x_a + ua * S[dX]
    S[4] += S[7]
    out[2] = duo @ S[2]
    out[3] = v[:n] @ S[0]
    out[4] = u[:n] @ S[4]
    return out


# -- compiled loops -------------------------------------------------------------------------
def _rhs_loop(b, f, S, w, fixed):
    w0, w1, w2, w3, w4 = w[0], w[1], w[2], w[3], w[4]  # unrolled: one pass, vectorized
    if f.size:
        for i in range(b.size):
            b[i] = f[i] - w0 * S[0, i] - w1 * S[1, i] - w2 * S[2, i] - w3 * S[3, i] - w4 * S[4, i]
    else:
        for i in range(b.size):
            b[i] = -w0 * S[0, i] - w1 * S[1, i] - w2 * S[2, i] - w3 * S[3, i] - w4 * S[4, i]
    for i in fixed:
        b[i] = 0.0


@_inline
def _mass_row(indptr, indices, data, du, b):
    """(M Δu)_{2b}, (M Δu)_{2b+1} from row b of M_s (M = M_s ⊗ I_2)."""
    m0 = 0.0
    m1 = 0.0
    for p in range(indptr[b], indptr[b + 1]):
        j = indices[p]
        m0 += data[p] * du[2 * j]
        m1 += data[p] * du[2 * j + 1]
    return m0, m1


def _increments_loop(indptr, indices, data, du, r, cm, scale, given, kappa, S):
    for i in range(indptr.size - 1):
        m0, m1 = _mass_row(indptr, indices, data, du, i)
        S[5, 2 * i] = m0
        S[5, 2 * i + 1] = m1
        S[given, 2 * i] = (r[2 * i] - cm * m0) * scale
        S[given, 2 * i + 1] = (r[2 * i + 1] - cm * m1) * scale
    if kappa >= 0.0:
        for k in range(S.shape[1]):
            S[6, k] = kappa * S[7, k]


@_inline
def _mass_row3(indptr, indices, data, du, b):
    """(M Δu)_{3b}, (M Δu)_{3b+1}, (M Δu)_{3b+2} from row b of M_s (M = M_s ⊗ I_3)."""
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for p in range(indptr[b], indptr[b + 1]):
        j = indices[p]
        m0 += data[p] * du[3 * j]
        m1 += data[p] * du[3 * j + 1]
        m2 += data[p] * du[3 * j + 2]
    return m0, m1, m2


def _increments3_loop(indptr, indices, data, du, r, cm, scale, given, kappa, S):
    """:func:`_increments_loop` for three components a node."""
    for b in range(indptr.size - 1):
        m = _mass_row3(indptr, indices, data, du, b)
        for d in range(3):
            i = 3 * b + d
            S[5, i] = m[d]
            S[given, i] = (r[i] - cm * m[d]) * scale
    if kappa >= 0.0:
        for k in range(S.shape[1]):
            S[6, k] = kappa * S[7, k]


@_inline
def _advance(i, u, v, a, du, f, S, c, mdu, cdu, kdu):
    """One owned dof of the Newmark update (rows 0-4 of S in place); its terms of the sums.

    Returns the terms as a tuple, so that the compiled caller keeps the sums in registers.
    """
    d = du[i]
    a0 = a[i]
    a1 = c[1] * d + c[3] * v[i] + c[5] * a0
    v1 = v[i] + c[6] * a0 + c[7] * a1
    u1 = u[i] + d
    a[i] = a1
    v[i] = v1
    u[i] = u1
    mv, ma, cv, ca = S[0, i], S[1, i], S[2, i], S[3, i]
    mv1 = c[2] * mv + c[4] * ma + c[0] * mdu
    cv1 = c[2] * cv + c[4] * ca + c[0] * cdu
    S[0, i] = mv1
    S[1, i] = c[3] * mv + c[5] * ma + c[1] * mdu
    S[2, i] = cv1
    S[3, i] = c[3] * cv + c[5] * ca + c[1] * cdu
    ku1 = S[4, i] + kdu
    S[4, i] = ku1
    return d * f[i], d * cv, d * cv1, v1 * mv1, u1 * ku1


def _advance_ghosts(u, v, a, du, c, n):
    for i in range(n, u.size):  # ghosts: the state only
        a0 = a[i]
        a1 = c[1] * du[i] + c[3] * v[i] + c[5] * a0
        v[i] = v[i] + c[6] * a0 + c[7] * a1
        a[i] = a1
        u[i] += du[i]


def _newmark_loop(u, v, a, du, f, S, c):
    s0 = s1 = s2 = s3 = s4 = 0.0
    for i in range(S.shape[1]):
        t0, t1, t2, t3, t4 = _advance(i, u, v, a, du, f, S, c, S[5, i], S[6, i], S[7, i])
        s0 += t0
        s1 += t1
        s2 += t2
        s3 += t3
        s4 += t4
    _advance_ghosts(u, v, a, du, c, S.shape[1])
    return np.array([s0, s1, s2, s3, s4])


def _newmark_given_k_loop(indptr, indices, data, u, v, a, du, f, r, S, c, cm, scale, kappa, w):
    """:func:`_newmark_loop` with the increment's products made on the fly: M Δu through M_s,
    K Δu = (r - c_M M Δu) scale from the solve, C Δu = κ K Δu (fixed rows: the caller's).

    Also leaves the state part of the next right-hand side in r: r = -Σ_j w_j S_j (j < 5,
    :func:`rhs` without loads), while the new products are at hand.
    """
    s0 = s1 = s2 = s3 = s4 = 0.0
    w0, w1, w2, w3, w4 = w[0], w[1], w[2], w[3], w[4]
    for b in range(indptr.size - 1):
        m0, m1 = _mass_row(indptr, indices, data, du, b)
        for i, mdu in ((2 * b, m0), (2 * b + 1, m1)):
            kdu = (r[i] - cm * mdu) * scale
            t0, t1, t2, t3, t4 = _advance(i, u, v, a, du, f, S, c, mdu, kappa * kdu, kdu)
            s0 += t0
            s1 += t1
            s2 += t2
            s3 += t3
            s4 += t4
            r[i] = -w0 * S[0, i] - w1 * S[1, i] - w2 * S[2, i] - w3 * S[3, i] - w4 * S[4, i]
    _advance_ghosts(u, v, a, du, c, S.shape[1])
    return np.array([s0, s1, s2, s3, s4])


def _newmark_given_k3_loop(indptr, indices, data, u, v, a, du, f, r, S, c, cm, scale, kappa, w):
    """:func:`_newmark_given_k_loop` for three components a node."""
    s0 = s1 = s2 = s3 = s4 = 0.0
    w0, w1, w2, w3, w4 = w[0], w[1], w[2], w[3], w[4]
    for b in range(indptr.size - 1):
        m = _mass_row3(indptr, indices, data, du, b)
        for d in range(3):
            i = 3 * b + d
            mdu = m[d]
            kdu = (r[i] - cm * mdu) * scale
            t0, t1, t2, t3, t4 = _advance(i, u, v, a, du, f, S, c, mdu, kappa * kdu, kdu)
            s0 += t0
            s1 += t1
            s2 += t2
            s3 += t3
            s4 += t4
            r[i] = -w0 * S[0, i] - w1 * S[1, i] - w2 * S[2, i] - w3 * S[3, i] - w4 * S[4, i]
    _advance_ghosts(u, v, a, du, c, S.shape[1])
    return np.array([s0, s1, s2, s3, s4])


if JIT:
    _njit = numba.njit(cache=True, nogil=True)
    _advance_ghosts = _njit(_advance_ghosts)
    _rhs_c, _newmark_c = _njit(_rhs_loop), _njit(_newmark_loop)
    # by block size (components a node): the mass row's accumulators stay in registers
    _increments_c = {2: _njit(_increments_loop), 3: _njit(_increments3_loop)}
    _newmark_given_k_c = {2: _njit(_newmark_given_k_loop), 3: _njit(_newmark_given_k3_loop)}


# -- the entry points the dynamics calls ------------------------------------------------------
def rhs(b: np.ndarray, f: np.ndarray, S: np.ndarray, w: np.ndarray, fixed: np.ndarray) -> None:
    """b = f - Σ_j w_j S_j on the owned dofs, zero on ``fixed`` (the generalized-α rhs).

    An empty ``f`` stands for loads that are all zero (one pass fewer).
    """
    (_rhs_c if JIT else rhs_numpy)(b, f, S, w, fixed)


def increments(M, du: np.ndarray, r: np.ndarray, cm: float, scale: float, given: int,
               kappa: float, S: np.ndarray) -> None:
    """See :func:`increments_numpy`; ``kappa`` < 0 means C Δu is not κ K Δu.

    Compiled when M acts on the bs components alike through its scalar block (M = M_s ⊗ I_bs,
    :class:`~needle_dolfinx.numerics.products.SparseProduct` with ``bs`` 2 or 3).
    """
    Ms = M.scalar_block(M.bs) if JIT and M.bs in (2, 3) else None
    if Ms is not None:
        _increments_c[M.bs](Ms.indptr, Ms.indices, Ms.data, du, r, cm, scale, given, kappa, S)
    else:
        increments_numpy(M, du, r, cm, scale, given, kappa, S)


def newmark(u: np.ndarray, v: np.ndarray, a: np.ndarray, du: np.ndarray, f: np.ndarray,
            S: np.ndarray, c: np.ndarray) -> np.ndarray:
    """See :func:`newmark_numpy`."""
    return (_newmark_c if JIT else newmark_numpy)(u, v, a, du, f, S, c)


def newmark_given_k(M, u: np.ndarray, v: np.ndarray, a: np.ndarray, du: np.ndarray, f: np.ndarray,
                    r: np.ndarray, S: np.ndarray, c: np.ndarray, cm: float, scale: float,
                    kappa: float, w: np.ndarray) -> np.ndarray | None:
    """:func:`increments` (K Δu given, C = κ K) and :func:`newmark` in one pass, if compiled.

    Returns None (nothing done) unless the loops are compiled and M = M_s ⊗ I_bs (bs 2 or 3);
    the rows C v, C a, K u of S on the fixed dofs (where r is not A Δu) are then the
    caller's, and so are those rows of the next right-hand side, left in r as -Σ_j w_j S_j.
    """
    Ms = M.scalar_block(M.bs) if JIT and M.bs in (2, 3) else None
    if Ms is None:
        return None
    return _newmark_given_k_c[M.bs](Ms.indptr, Ms.indices, Ms.data, u, v, a, du, f, r, S, c, cm,
                                    scale, kappa, w)


@jit
def bottom_reaction(S, old, fixed, on_fixed, c, kappa, w_new, w_old, f, f_con, bs):
    """The support's force on the tissue per direction, and the fused pass's fixed rows.

    The unconstrained residual of the fixed rows at the generalized-α level,
    Σ_fixed (1-α_m) M a + (1-α_f)(C v + K u) at t_{n+1} and α_m, α_f at t_n (``w_new``,
    ``w_old`` over rows M a, C v, K u) minus the loads f and f_con there. ``old`` holds
    rows 1-4 of S (M a, C v, C a, K u) at t_n on ``fixed`` (all x dofs, then all y). If
    ``on_fixed`` (K Δu on the fixed rows) is not empty, rows C v, C a, K u there are first
    completed from it (:func:`newmark_given_k` leaves them), with C Δu = κ K Δu.
    """
    out = np.zeros(bs)
    k = fixed.size
    if k == 0:
        return out
    per = k // bs
    for j in range(k):
        i = fixed[j]
        if on_fixed.size:
            cf = kappa * on_fixed[j]
            S[2, i] = c[2] * old[1, j] + c[4] * old[2, j] + c[0] * cf
            S[3, i] = c[3] * old[1, j] + c[5] * old[2, j] + c[1] * cf
            S[4, i] = old[3, j] + on_fixed[j]
        out[j // per] += (w_new[0] * S[1, i] + w_new[1] * S[2, i] + w_new[2] * S[4, i]
                          + w_old[0] * old[0, j] + w_old[1] * old[1, j] + w_old[2] * old[3, j]
                          - f[i] - f_con[i])
    return out


@jit
def csr_matvec(indptr, indices, data, x):
    """y = A x for a CSR matrix with few rows (the fixed rows of K)."""
    y = np.zeros(indptr.size - 1)
    for i in range(indptr.size - 1):
        acc = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            acc += data[p] * x[indices[p]]
        y[i] = acc
    return y


def max_block_norm(x: np.ndarray, bs: int) -> float:
    """max over blocks of |x_block| (Euclidean) for an unrolled array; 0 if empty."""
    if JIT:
        return float(np.sqrt(_max_block_norm2(x, bs)))
    return float(np.sqrt((x.reshape(-1, bs) ** 2).sum(axis=1)).max(initial=0.0))


def _max_block_norm2_loop(x, bs):
    out = 0.0
    for b in range(x.size // bs):
        acc = 0.0
        for d in range(bs):
            acc += x[bs * b + d] * x[bs * b + d]
        out = max(out, acc)
    return out


_max_block_norm2 = numba.njit(cache=True, nogil=True)(_max_block_norm2_loop) if JIT else None

"""Every column of the time series against a value computed here, in 2D and in 3D.

One run a dimension on the asymmetric cases of tests/asym.py (a 60 x 45 mm block with the
axis at 110°; a 50 x 36 x 42 mm box with the axis tilted 20° at azimuth 130°, N_C off the
centre), in soft tissue (E = 4 kPa: N_C moves 0.3-0.9 mm with the needle), a blunt tip
(puncture.force) and a cutting force, the probe 4 mm down the axis, in, held, partly out.
After every step the test reads the DOLFINx fields u, v, a and computes each column from
them, from the scene's geometry or from a closed form, with matrices M, C, K assembled
from forms written out here (conftest.lame_pair):

| column | independent value |
|---|---|
| t | (k + 1) Δt |
| tip_depth | depth0 + speed (min(t, t_in) - clip(t - t_in - t_hold, 0, t_out)) |
| contact_length | abs(tip - (X_NC + u_NC)), u_NC read from u at the vertex (x_contact, [y_contact,] H) |
| n_regions | the cells of the deformed mesh the segment N_C..tip crosses (clipped against each cell) |
| regions_length | the sum of those cells' clipped lengths |
| friction_total | Σ_free n·R_α - the cutting force (R_α = M a_α + C v_α + K u_α) |
| friction_nc | n·R_α at N_C's dofs (steps whose tip cell does not hold N_C) |
| rel_velocity_probe | v at the probe's vertex · n - the motion's speed |
| bottom_force_x/y(/z) | Σ over the bottom's dofs of (M a + C v + K u) at t_{n+1}, per component |
| kinetic_energy, strain_energy | ½ vᵀ M v, ½ uᵀ K u |
| dissipated_energy | Σ ½ Δu·C (v_n + v_{n+1}) |
| external_work | Σ Δu·R_α over the free dofs (the constraint forces do no work) |
| needle_force | Σ_free n·R_α (friction, contact and cutting act along n, the shaft rows across it) |
| contact_force | Σ_free n·R_α up to the puncture, 0 after |
| cutting_force | cutting.force while the tip passes its deepest depth after the puncture, else 0 |
| needle_force_lateral | 3D: abs(P⊥ Σ_free R_α); 2D: -n⊥·Σ_free R_α, n⊥ = (-n_y, n_x) |
| punctured | 1 from the first step whose Σ n·R_α reaches puncture.force |
| needle_work | Σ needle_force_{n+1} (d_{n+1} - d_n) |
| cutting_work | Σ F_c (d_{n+1} - max(d_n, deepest)) over the cutting steps |
| constraint_residual | ≤ 1e-12 m, and a known lateral offset of N_C read back (its own test) |
| solved | whether the integrator's step count grew |
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import ufl
from dolfinx import fem

from asym import asym_block, asym_box, contact_point, scene_axis
from conftest import lame_pair
from needle_dolfinx import Simulation, compat
from needle_dolfinx.lcm.shaft_constraint import point_rows
from needle_dolfinx.simulation import COLUMNS, COLUMNS_3D

SOFT = {"E": 4e3, "c": 400.0}  # c/E = 0.1 s
F_PUNCTURE, F_CUT, K_FRICTION = 0.04, 0.01, 30.0


def _forms(scene, V):
    """M, C, K of the scene's Kelvin-Voigt tissue, from forms written out here."""
    t, dim = scene["tissue"], V.mesh.topology.dim
    b = t["thickness"] if dim == 2 else 1.0

    def sigma(w, modulus, nu):
        lam, mu = lame_pair(modulus, nu)  # plane strain in 2D, the full λ in 3D
        g = ufl.grad(w)
        return lam * ufl.tr(g) * ufl.Identity(dim) + mu * (g + g.T)

    p, w = ufl.TrialFunction(V), ufl.TestFunction(V)
    eps = ufl.sym(ufl.grad(w))
    forms = (b * t["rho"] * ufl.inner(p, w) * ufl.dx,
             b * ufl.inner(sigma(p, t["c"], t["nu_vis"]), eps) * ufl.dx,
             b * ufl.inner(sigma(p, t["E"], t["nu"]), eps) * ufl.dx)
    return [compat.assemble_matrix(fem.form(f)) for f in forms]


def _clip(x: np.ndarray, cells: np.ndarray, a: np.ndarray, b: np.ndarray):
    """The segment a..b clipped against each simplex (cells, vertex coordinates x): the
    parameters (lo, hi) of the part inside, from the half-spaces of its faces (Cyrus-Beck)."""
    P = x[cells]  # (nc, d+1, d)
    d = P.shape[2]
    lo, hi = np.zeros(len(P)), np.ones(len(P))
    seg = b - a
    for k in range(d + 1):
        face = np.delete(P, k, axis=1)  # the face opposite vertex k
        if d == 2:
            e = face[:, 1] - face[:, 0]
            nrm = np.column_stack([-e[:, 1], e[:, 0]])
        else:
            nrm = np.cross(face[:, 1] - face[:, 0], face[:, 2] - face[:, 0])
        # orient the normal towards vertex k: inside is (p - face_0)·nrm >= 0
        nrm *= np.sign(np.einsum("ij,ij->i", P[:, k] - face[:, 0], nrm))[:, None]
        f0 = np.einsum("ij,ij->i", a - face[:, 0], nrm)
        df = nrm @ seg
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -f0 / df
        lo = np.where(df > 0, np.maximum(lo, s), lo)
        hi = np.where(df < 0, np.minimum(hi, s), hi)
        lo = np.where((df == 0) & (f0 < 0), 2.0, lo)  # parallel and outside
    return lo, hi


class Independent:
    """After each step: every column from the fields, the geometry and closed forms."""

    def __init__(self, sim: Simulation, scene) -> None:
        self.sim, self.scene = sim, scene
        V = sim.V
        self.dim = dim = V.mesh.topology.dim
        self.M, self.C, self.K = _forms(scene, V)
        self.n_own = V.dofmap.index_map.size_local * dim
        X = V.tabulate_dof_coordinates()[:, :dim]
        self.X = X
        self.cells = V.dofmap.list.array.reshape(-1, dim + 1)
        self.o, self.n = contact_point(scene), scene_axis(scene)
        tol = 1e-9
        nc = np.flatnonzero(np.linalg.norm(X - self.o, axis=1) < tol)
        assert len(nc) == 1, "N_C is one vertex"
        self.nc = int(nc[0])
        probe = np.asarray(scene["lcm"]["probe"], float)
        self.probe = int(np.argmin(np.linalg.norm(X - probe, axis=1)))
        bottom = np.flatnonzero(np.abs(X[:, -1]) < tol)
        self.bottom = [dim * bottom + k for k in range(dim)]
        free = np.ones(dim * len(X), bool)
        free[np.concatenate(self.bottom)] = False
        self.free = free
        rho = scene["time"]["rho_inf"]  # Chung-Hulbert
        self.am, self.af = (2 * rho - 1) / (rho + 1), rho / (rho + 1)
        self.dt = scene["time"]["dt"]
        self.prev = [np.zeros(dim * len(X)) for _ in range(3)]
        self.rows: list[dict] = []
        self.ind: dict[str, list] = {}
        self.acc = {"dissipated": 0.0, "work": 0.0, "needle_work": 0.0, "cutting_work": 0.0}
        self.punctured = False
        self.deepest = -math.inf
        self.k = 0
        self.steps = 0

    def _mult(self, A, x):
        y, xv = A.createVecLeft(), A.createVecRight()
        xv.array[:] = x[:self.n_own]
        A.mult(xv, y)
        return y.array.copy()

    def depth(self, t: float) -> float:
        m, d0 = self.scene["motion"], self.scene["needle"]["depth0"]
        t_in, t_hold = m["t_insert"], m["t_insert"] + m["t_hold"]
        return d0 + m["speed"] * (min(t, t_in) - min(max(t - t_hold, 0.0), m["t_retract"]))

    def speed(self, t: float) -> float:
        """The phases' speed at t, each phase [t_k, t_{k+1}) (at a corner the next one's)."""
        m = self.scene["motion"]
        t_in, t_hold = m["t_insert"], m["t_insert"] + m["t_hold"]
        if t < t_in:
            return m["speed"]
        return -m["speed"] if t_hold <= t < t_hold + m["t_retract"] else 0.0

    def __call__(self, row: dict) -> None:
        sim, dim, n = self.sim, self.dim, self.n
        self.k += 1
        t = self.k * self.dt
        d1, d0 = self.depth(t), self.depth(t - self.dt)
        u1, v1, a1 = (f.x.array[:self.n_own].copy() for f in (sim.dyn.u, sim.dyn.v, sim.dyn.a))
        u0, v0, a0 = self.prev
        mid = lambda new, old, al: (1 - al) * new + al * old  # noqa: E731
        R = (self._mult(self.M, mid(a1, a0, self.am)) + self._mult(self.C, mid(v1, v0, self.af))
             + self._mult(self.K, mid(u1, u0, self.af)))
        Rn = R.copy()
        Rn[~self.free] = 0.0
        res = Rn.reshape(-1, dim).sum(axis=0)  # Σ_free R_α by component
        axial = float(res @ n)
        r1 = self._mult(self.M, a1) + self._mult(self.C, v1) + self._mult(self.K, u1)
        du = u1 - u0
        self.acc["dissipated"] += 0.5 * du @ (self._mult(self.C, v0) + self._mult(self.C, v1))
        self.acc["work"] += float(du[self.free] @ R[self.free])
        tip = self.o + d1 * n
        # the chain is traced in the configuration of t_n (its regions, their lengths, the
        # cutting decision); the row's contact length is read at t_{n+1}
        x0 = self.X + u0.reshape(-1, dim)
        nc0 = x0[self.nc]
        x_nc = self.X[self.nc] + u1[dim * self.nc:dim * self.nc + dim]
        inside = self.punctured and (tip - nc0) @ n > 0
        lengths, tip_cell = np.zeros(0), -1
        if inside:
            lo, hi = _clip(x0, self.cells, nc0, tip)
            lengths = np.maximum(hi - lo, 0.0) * float(np.linalg.norm(tip - nc0))
            tip_cell = int(np.argmax(np.where(lengths > 0, hi, -1.0)))
        cross = lengths > 1e-9 * self.scene["mesh"]["h_path"]
        cut = 0.0
        if inside and d1 > self.deepest + 1e-12:  # inside, past the deepest depth since the puncture
            cut = F_CUT
            self.acc["cutting_work"] += F_CUT * (d1 - max(d0, self.deepest))
            self.deepest = d1
        punctures_now = not self.punctured and axial >= F_PUNCTURE
        contact = axial if not self.punctured else 0.0
        friction = axial - cut if self.punctured else 0.0
        tip_holds_nc = tip_cell >= 0 and self.nc in self.cells[tip_cell]
        if dim == 3:
            lateral = float(np.linalg.norm(res - (res @ n) * n))
        else:
            lateral = -float(res @ np.array([-n[1], n[0]]))
        self.acc["needle_work"] += axial * (d1 - d0)
        ind = {
            "t": t, "tip_depth": d1,
            "contact_length": float(np.linalg.norm(tip - x_nc)) if inside and (tip - x_nc) @ n > 0 else 0.0,
            "n_regions": int(cross.sum()), "regions_length": float(lengths.sum()),
            "friction_total": friction,
            "friction_nc": float(R[dim * self.nc:dim * self.nc + dim] @ n) if self.punctured else 0.0,
            "rel_velocity_probe": float(v1[dim * self.probe:dim * self.probe + dim] @ n) - self.speed(row["t"]),
            "kinetic_energy": 0.5 * v1 @ self._mult(self.M, v1),
            "strain_energy": 0.5 * u1 @ self._mult(self.K, u1),
            "dissipated_energy": self.acc["dissipated"], "external_work": self.acc["work"],
            "needle_force": axial, "contact_force": contact, "cutting_force": cut,
            "needle_force_lateral": lateral, "punctured": int(self.punctured or punctures_now),
            "needle_work": self.acc["needle_work"], "cutting_work": self.acc["cutting_work"],
            "solved": sim.dyn.steps - self.steps,
            "tip_holds_nc": tip_holds_nc, "inside": inside,
        }
        for j, name in enumerate("xyz"[:dim]):
            ind[f"bottom_force_{name}"] = float(r1[self.bottom[j]].sum())
        if punctures_now:
            self.punctured = True
            self.deepest = d1
        for key, val in ind.items():
            self.ind.setdefault(key, []).append(val)
        self.rows.append(row)
        self.prev = [u1, v1, a1]
        self.steps = sim.dyn.steps

    def arrays(self):
        cols = {k: np.array([r[k] for r in self.rows], dtype=float) for k in self.rows[0]}
        return cols, {k: np.array(v, dtype=float) for k, v in self.ind.items()}


def _scene(dim: int):
    sections = dict(tissue=SOFT, friction={"law": "sign", "K": K_FRICTION},
                    puncture={"force": F_PUNCTURE}, cutting={"force": F_CUT})
    if dim == 2:
        s = asym_block(**sections)
        probe = contact_point(s) + 0.004 * scene_axis(s)
    else:
        s = asym_box(needle={"radius": 2.5e-3}, **sections)
        probe = contact_point(s) + 0.004 * scene_axis(s)
    s["lcm"]["probe"] = probe.tolist()
    return s


@pytest.fixture(scope="module", params=[2, 3], ids=["2d", "3d"])
def run(request):
    scene = _scene(request.param)
    sim = Simulation.from_scene(scene)
    rec = Independent(sim, scene)
    sim.run(on_step=rec)
    cols, ind = rec.arrays()
    return request.param, sim, cols, ind


def _scale(x) -> float:
    return max(float(np.abs(x).max()), 1e-300)


def test_the_case_is_not_trivial(run):
    dim, sim, c, ind = run
    assert list(c) == list(COLUMNS if dim == 2 else COLUMNS_3D)
    inside = ind["inside"] > 0
    assert inside.sum() > 80 and c["punctured"].max() == 1 and (c["contact_force"] > 0).sum() >= 2
    # N_C moves with the needle: the contact length is neither 0 nor the travel
    lag = (c["tip_depth"] - c["contact_length"])[inside]
    assert lag.max() > 3e-4, lag.max()
    assert c["n_regions"].max() >= 5 and (c["cutting_force"] > 0).sum() > 20
    assert np.abs(c["rel_velocity_probe"][inside]).max() > 1e-3
    assert c["needle_force_lateral"][inside].std() > 0


EXACT = {"t": 1e-12, "tip_depth": 1e-12, "n_regions": 0, "cutting_force": 0, "punctured": 0, "solved": 0}
# relative to the column's largest value: round-off of sums over the mesh (1e-9), the
# clipped lengths (1e-9 m on ~10 mm), the α-level equation's solve residual (1e-7)
RELATIVE = {"contact_length": 1e-9, "regions_length": 1e-8, "rel_velocity_probe": 1e-8,
            "kinetic_energy": 1e-8, "strain_energy": 1e-8, "dissipated_energy": 1e-8,
            "external_work": 1e-6, "needle_force": 1e-6, "contact_force": 1e-6,
            "friction_total": 1e-6, "needle_force_lateral": 1e-6, "needle_work": 1e-6,
            "cutting_work": 1e-9, "bottom_force_x": 1e-6, "bottom_force_y": 1e-6, "bottom_force_z": 1e-6}


@pytest.mark.parametrize("column", sorted(set(COLUMNS_3D) - {"constraint_residual", "friction_nc"}))
def test_column_against_its_independent_value(run, column):
    dim, sim, c, ind = run
    if column not in c:
        pytest.skip(f"{column} is a 3D column")
    got, ref = c[column], ind[column]
    if column in EXACT:
        bad = np.flatnonzero(np.abs(got - ref) > EXACT[column])
    else:
        bad = np.flatnonzero(np.abs(got - ref) > RELATIVE[column] * _scale(ref))
    assert _scale(ref) > 0 and np.abs(ref).max() > 0, f"{column}: trivially zero"
    assert bad.size == 0, (column, bad[:5], got[bad[:5]], ref[bad[:5]])


def test_friction_at_nc_is_the_axial_load_on_its_node(run):
    dim, sim, c, ind = run
    use = (ind["inside"] > 0) & (ind["tip_holds_nc"] == 0) & (c["n_regions"] > 0)
    assert use.sum() > 50 and np.abs(ind["friction_nc"][use]).max() > 1e-3
    np.testing.assert_allclose(c["friction_nc"][use], ind["friction_nc"][use], rtol=0,
                               atol=1e-6 * _scale(ind["friction_nc"][use]))


def test_constraint_residual_reads_a_known_offset(run):
    """The residual column is round-off in the run (the points held on the line); an
    offset δ given to N_C's node (the chain's first point, a vertex: weight 1) reads back as
    its distance from the line: abs(n⊥·δ) in 2D, abs(δ - (δ·n) n) over N_C's two rows in 3D."""
    dim, sim, c, ind = run
    assert (c["constraint_residual"] <= 1e-12).all(), c["constraint_residual"].max()
    n = sim.needle.n
    delta = 1e-6 * (np.array([0.3, -0.8]) if dim == 2 else np.array([0.3, -0.8, 0.5]))
    across = float(np.linalg.norm(delta - (delta @ n) * n))
    shaft, st = sim.lcm.shaft, sim.lcm.refresh_state()
    _, blocks, weights = point_rows(sim.chain.entry_points[0])
    assert len(sim.chain) > 0 and {b for b, w in zip(blocks, weights) if w == 1.0} == {sim.nc_block}
    b = sim.nc_block
    saved = st.u.copy()
    st.u[dim * b:dim * b + dim] += delta
    try:
        r = shaft.residual(st.u)
        first = float(np.hypot(r[0], r[1])) if dim == 3 else abs(float(r[0]))
        assert first == pytest.approx(across, rel=1e-9)
        assert sim.lcm.max_residual() == pytest.approx(np.abs(r).max(), rel=1e-12)
        assert sim.lcm.max_residual() >= across / math.sqrt(dim - 1) * (1 - 1e-9)
    finally:
        st.u[:] = saved

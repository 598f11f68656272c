"""The consistent line load along a segment of the mesh (geometry/line_load.py): its weights
reproduce the load's resultant and its first moment (P1 reproduces linear functions, so
Σ a_i X_i = ∫ x(s) w(s) ds = p + ℓ/3 d for w = 2 (ℓ - s)/ℓ²), sit on the vertices of the
cells the segment crosses (found here by sampling the segment), and shorten the segment
where it leaves the mesh."""
import numpy as np
import pytest

from needle_dolfinx.geometry.line_load import segment_weights
from needle_dolfinx.lcm.beam_system import _segment_weights_2d
from needle_dolfinx.geometry.tip import barycentric
from needle_dolfinx.geometry.topology import CellTopology


def grid(nx: int, ny: int, w: float, h: float) -> CellTopology:
    """nx x ny rectangles w x h, each split along its rising diagonal (w != h: skewed cells)."""
    X = np.array([[i * w, j * h] for j in range(ny + 1) for i in range(nx + 1)])
    cells = []
    for j in range(ny):
        for i in range(nx):
            v = j * (nx + 1) + i
            cells += [[v, v + 1, v + nx + 2], [v, v + nx + 2, v + nx + 1]]
    return CellTopology.from_arrays(np.array(cells), X)


def cell_of(topo, X, p):
    lam = barycentric(X, topo.cells, np.arange(len(topo.cells)), np.broadcast_to(p, (len(topo.cells), 2)))
    return int(np.argmax(lam.min(axis=1)))


@pytest.mark.parametrize("angle_deg", [-70.0, -90.0, -115.0])
def test_weights_reproduce_the_resultant_and_its_moment(angle_deg):
    topo = grid(6, 8, 1.3e-3, 0.9e-3)
    X = topo.X
    p = np.array([3.71e-3, 6.53e-3])
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    ell = 4.2e-3
    blocks, a, covered = segment_weights(topo, X, cell_of(topo, X, p), p, d, ell)
    assert covered == ell
    assert a.sum() == pytest.approx(1.0, abs=1e-14) and a.min() > -1e-14
    assert np.allclose(a @ X[blocks], p + ell / 3.0 * d, rtol=0.0, atol=1e-15)
    # the support: the vertices of the cells that samples of the segment fall in
    s = np.linspace(1e-9, ell * (1 - 1e-9), 4001)
    crossed = {cell_of(topo, X, p + si * d) for si in s}
    support = set(np.unique(topo.cells[sorted(crossed)]).tolist())
    assert set(blocks[a > 1e-12].tolist()) <= support and set(blocks.tolist()) <= support


@pytest.mark.parametrize("x0, angle_deg", [(3.71e-3, -70.0), (3.71e-3, -115.0), (2.6e-3, -90.0)])
def test_the_compiled_pass_reproduces_the_resultant_and_its_moment(x0, angle_deg):
    """``BeamLocalSystem``'s pass over candidate triangles: the same closed forms, also for
    a segment along the grid's vertical edges (x0 = 2 w: it lies in two triangles at once),
    and False where the segment leaves the triangles given."""
    topo = grid(6, 8, 1.3e-3, 0.9e-3)
    X = topo.X
    p = np.array([x0, 6.53e-3])
    d = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
    ell = 4.2e-3
    w = np.zeros(len(X))
    assert _segment_weights_2d(X, topo.cells.astype(np.int64), p, d, ell, w)
    assert w.sum() == pytest.approx(1.0, abs=1e-14) and w.min() > -1e-14
    assert np.allclose(w @ X, p + ell / 3.0 * d, rtol=0.0, atol=1e-15)
    if angle_deg != -90.0:  # the trace's own weights (on an edge it takes one side's cells)
        blocks, a, _ = segment_weights(topo, X, cell_of(topo, X, p), p, d, ell)
        assert np.abs(w[blocks] - a).max() < 1e-12 and abs(w.sum() - w[blocks].sum()) < 1e-14
    lower = topo.cells[X[topo.cells].mean(axis=1)[:, 1] < 4.5e-3]  # the segment ends below them
    assert not _segment_weights_2d(X, lower.astype(np.int64), p, d, ell, np.zeros(len(X)))


def test_inside_one_cell_it_is_the_point_a_third_along():
    """Within one triangle the weights are the barycentric coordinates of p + ℓ/3 d."""
    topo = grid(2, 2, 2e-3, 3e-3)
    X = topo.X
    p, d, ell = np.array([0.3e-3, 2.2e-3]), np.array([0.6, -0.8]), 0.5e-3
    c = cell_of(topo, X, p)
    assert cell_of(topo, X, p + ell * d) == c
    blocks, a, _ = segment_weights(topo, X, c, p, d, ell)
    lam = barycentric(X, topo.cells, c, p + ell / 3.0 * d)
    order = np.argsort(topo.cells[c])
    assert np.allclose(a, lam[order], rtol=0.0, atol=1e-15) and blocks.tolist() == sorted(topo.cells[c].tolist())


def test_a_segment_leaving_the_mesh_is_shortened():
    topo = grid(4, 4, 1e-3, 1e-3)
    X = topo.X
    p, d = np.array([2.1e-3, 1.3e-3]), np.array([0.0, -1.0])
    blocks, a, covered = segment_weights(topo, X, cell_of(topo, X, p), p, d, 4e-3)
    assert covered == 1e-3  # 4 mm halved twice: the first length inside (1.3 mm to the edge)
    assert np.allclose(a @ X[blocks], p + covered / 3.0 * d, rtol=0.0, atol=1e-15)


def box_grid(n: tuple, size: tuple) -> CellTopology:
    """n = (nx, ny, nz) boxes of size (a, b, c), each cut into six tetrahedra around its
    diagonal from (0, 0, 0) to (a, b, c) (a != b != c: skewed cells)."""
    nx, ny, nz = n
    a, b, c = size
    X = np.array([[i * a, j * b, k * c] for k in range(nz + 1) for j in range(ny + 1) for i in range(nx + 1)])
    idx = lambda i, j, k: (k * (ny + 1) + j) * (nx + 1) + i  # noqa: E731
    cells = []
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                v = [idx(i + di, j + dj, k + dk) for dk in (0, 1) for dj in (0, 1) for di in (0, 1)]
                # the six tetrahedra of the cube through its diagonal v0 - v7 (Kuhn's)
                for p1, p2 in ((1, 3), (3, 2), (2, 6), (6, 4), (4, 5), (5, 1)):
                    cells.append([v[0], v[p1], v[p2], v[7]])
    return CellTopology.from_arrays(np.array(cells), X)


@pytest.mark.parametrize("d", [(0.2, -0.3, -0.93), (-0.45, 0.1, -0.887)])
def test_in_3d_the_weights_reproduce_the_resultant_and_its_moment(d):
    """The same closed form on tetrahedra: Σ a_i = 1 and Σ a_i X_i = p + ℓ/3 d, along a
    segment crossing several cells obliquely."""
    topo = box_grid((5, 4, 6), (1.1e-3, 1.3e-3, 0.9e-3))
    X = topo.X
    d = np.asarray(d) / np.linalg.norm(d)
    p = np.array([2.63e-3, 2.41e-3, 4.87e-3])
    lam = barycentric(X, topo.cells, np.arange(len(topo.cells)), np.broadcast_to(p, (len(topo.cells), 3)))
    cell = int(np.argmax(lam.min(axis=1)))
    ell = 3.1e-3
    blocks, a, covered = segment_weights(topo, X, cell, p, d, ell)
    assert covered == ell
    assert a.sum() == pytest.approx(1.0, abs=1e-14) and a.min() > -1e-14
    assert np.allclose(a @ X[blocks], p + ell / 3.0 * d, rtol=0.0, atol=1e-15)
    assert (a > 1e-6).sum() > 8  # several cells crossed, not one

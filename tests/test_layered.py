"""Layered tissue: layers from gmsh physical groups with their own parameters.

- Two-layer bar under uniaxial load: a layered block (interface 30 mm below the top,
  stiff over soft) in uniaxial strain (sides on rollers, bottom on rollers, uniform top
  traction σ_0) is two springs in series: u_y is piecewise linear in y with slopes
  σ_0/M_i (M = λ + 2μ = E(1-ν)/((1+ν)(1-2ν)), the constrained modulus), and the top
  moves σ_0 (t_1/M_1 + t_2/M_2). Checked at every node to 1e-10, with the Kelvin-Voigt
  form solved by plain DOLFINx + LU and through NonlinearDynamics' static solve, and with
  the Zener form's relaxed response (moduli E_∞ per layer).
- The LCM on a layered mesh: in a stiff tissue the local regions' contact lengths sum to
  the insertion depth (1e-6) while the needle crosses both interfaces, and each region's
  friction is its own layer's K times its length.
"""
from __future__ import annotations

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dolfinx import fem

from needle_dolfinx import compat
from needle_dolfinx.geometry.layered_mesh import build_layered_mesh
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry
from needle_dolfinx.dynamics import NonlinearDynamics, prescribe
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.layered import (LayeredKelvinVoigt, Layers, cell_layers, layered_parameters)
from needle_dolfinx.physics.zener import Zener

from conftest import H, lame_pair, solve_linear, top_traction_vector

D = 0.03  # interface depth, m: top layer t_1 = D, bottom layer t_2 = H - D
LAYERS = Layers(depths=(D,), names=("stiff", "soft"),
                material={"E": (60e3, 15e3), "nu": (0.3, 0.45)})
SIGMA0, B = -500.0, 0.01  # top traction (compression), Pa; thickness, m


@pytest.fixture(scope="module")
def layered_block():
    return build_layered_mesh(BlockGeometry(h=0.01), LAYERS.depths, comm=MPI.COMM_SELF)


def series_springs(y: np.ndarray) -> np.ndarray:
    """u_y(y) of the two-layer bar, from the series-springs picture (independent)."""
    M = []
    for E, nu in zip(LAYERS.material["E"], LAYERS.material["nu"]):
        lam, mu = lame_pair(E, nu)
        M.append(lam + 2 * mu)
    y_i = H - D  # interface height
    return np.where(y <= y_i, SIGMA0 * y / M[1], SIGMA0 * y_i / M[1] + SIGMA0 * (y - y_i) / M[0])


def check_bar(V, u: np.ndarray) -> float:
    X = V.tabulate_dof_coordinates()[:, :2]
    uu = u.reshape(-1, 2)
    ref = series_springs(X[:, 1])
    top = abs(series_springs(np.array([H]))[0])
    return max(np.abs(uu[:, 1] - ref).max(), np.abs(uu[:, 0]).max()) / top


def test_layer_tags_and_fields(layered_block):
    """Cells carry their layer's tag; a layered parameter becomes its DG0 field."""
    cl = cell_layers(layered_block, LAYERS)
    msh = layered_block.mesh
    yc = msh.geometry.x[compat.geometry_dofmap(msh), 1].mean(axis=1)
    assert set(np.unique(cl)) == {0, 1}
    assert np.all((H - yc[cl == 0]) < D) and np.all((H - yc[cl == 1]) > D)
    p = layered_parameters({"E": 1.0, "nu": 0.3, "c": 5.0}, LAYERS, layered_block)
    assert isinstance(p["E"], fem.Function) and p["c"] == 5.0
    assert np.allclose(p["E"].x.array[cl == 0], 60e3) and np.allclose(p["E"].x.array[cl == 1], 15e3)


def test_two_layer_bar_series_springs(layered_block):
    msh, ft = layered_block.mesh, layered_block.facet_tags
    V = compat.vector_space(msh, 1)
    params = layered_parameters({"E": 20e3, "nu": 0.35, "c": 2e3, "nu_vis": 0.35, "rho": 1000.0},
                                LAYERS, layered_block)
    tissue = LayeredKelvinVoigt(**params, thickness=B)
    rollers = [prescribe(V, 0, facets=ft.find(TAGS["left"])),
               prescribe(V, 0, facets=ft.find(TAGS["right"])),
               prescribe(V, 1, facets=ft.find(TAGS["bottom"]))]

    # 1. The form alone, solved by plain DOLFINx assembly and LU.
    w, p = ufl.TestFunction(V), ufl.TrialFunction(V)
    t = fem.Constant(msh, np.array([0.0, SIGMA0], dtype=compat.ScalarType))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    bcs = [fem.dirichletbc(compat.ScalarType(0.0), r.dofs, V.sub(r.component)) for r in rollers]
    uh = fem.Function(V)
    solve_linear(tissue.stiffness(p, w, ufl.dx(domain=msh)), B * ufl.inner(t, w) * ds(TAGS["top"]), bcs, uh)
    err_form = check_bar(V, uh.x.array)

    # 2. The same through the dynamics' static solve.
    dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), GeneralizedAlpha(0.9, 1e-3),
                            prescribed=rollers)
    F = top_traction_vector(V, ft, (0.0, SIGMA0), B)
    dyn.loads.append(lambda t, f: f.__iadd__(F))
    dyn.equilibrate()
    err_dyn = check_bar(V, dyn.u.x.array)
    print(f"two-layer bar: max nodal error / top displacement = {err_form:.2e} (form), {err_dyn:.2e} (dynamics)")
    assert err_form < 1e-10 and err_dyn < 1e-10, (err_form, err_dyn)
    # the layers matter: a homogeneous bar of either material is far off
    lam, mu = lame_pair(60e3, 0.3)
    assert np.abs(uh.x.array[1::2]).max() > 1.2 * abs(SIGMA0) * H / (lam + 2 * mu)


def test_two_layer_zener_relaxed_is_series_springs(layered_block):
    """Zener with layered E_∞: its relaxed (static) response is the same series springs."""
    ft = layered_block.facet_tags
    V = compat.vector_space(layered_block.mesh, 1)
    params = layered_parameters({"E": 1.0, "nu": 0.3, "E1": 10e3, "tau": 0.1, "rho": 1000.0},
                                LAYERS, layered_block)
    tissue = Zener(**params, thickness=B)
    rollers = [prescribe(V, 0, facets=ft.find(TAGS["left"])),
               prescribe(V, 0, facets=ft.find(TAGS["right"])),
               prescribe(V, 1, facets=ft.find(TAGS["bottom"]))]
    dyn = NonlinearDynamics(V, tissue, np.zeros(0, dtype=np.int32), GeneralizedAlpha(0.9, 1e-3),
                            prescribed=rollers)
    F = top_traction_vector(V, ft, (0.0, SIGMA0), B)
    dyn.loads.append(lambda t, f: f.__iadd__(F))
    dyn.equilibrate()
    err = check_bar(V, dyn.u.x.array)
    print(f"two-layer Zener (relaxed): {err:.2e}")
    assert err < 1e-10, err


# -- the LCM across layer boundaries --------------------------------------------------------
def layered_scene(angle: float, h: float, h_path: float):
    from needle_dolfinx.scene import from_dict
    return from_dict({
        "needle": {"depth0": -2e-3, "angle_deg": angle},
        "mesh": {"width": 0.04, "height": 0.04, "x_contact": 0.02, "h": h, "h_path": h_path},
        # stiff tissue: the regions' lengths follow the line exactly; skin 2 mm, fat 6 mm
        "tissue": {"E": 20e12, "c": 2e3},
        "layers": {"depths": [0.002, 0.008], "names": ["skin", "fat", "muscle"],
                   "E": [40e12, 10e12, 20e12], "K": [120.0, 30.0, 60.0]},
        "motion": {"speed": 0.04, "t_insert": 0.5, "t_hold": 0.0, "t_retract": 0.0, "t_rest": 0.0},
        "time": {"dt": 5e-3, "t_end": 0.5, "rho_inf": 0.9},
        "output": {"interval": 0.0, "figures": False},
    })


@pytest.mark.parametrize("angle, h, h_path", [(90.0, 4e-3, 0.0), (60.0, 3e-3, 1.5e-3)])
def test_lcm_region_lengths_sum_to_depth_across_layers(angle, h, h_path):
    """As tests/test_lcm_physics.py::test_region_lengths_sum_to_depth_in_stiff_tissue,
    on the layered mesh, with per-layer friction K."""
    from needle_dolfinx.simulation import Simulation
    sim = Simulation.from_scene(layered_scene(angle, h, h_path))
    # chain cells are needle-band cells: map the per-cell layers into band order
    layers = sim.band.cell_data(cell_layers(sim.tissue_mesh, Layers(depths=(0.002, 0.008))))
    K = np.array([120.0, 30.0, 60.0])
    depths, lengths, seen, fric = [], [], set(), []
    for _ in range(sim.n_steps):
        sim.step()
        if len(sim.chain):
            depths.append(sim.needle.depth(sim.dyn.t))
            lengths.append(sim.chain.contact_lengths(sim.current_coordinates(),
                                                     sim.needle.tip(sim.dyn.t)).sum())
            cells = sim.chain.cells
            seen |= set(layers[cells].tolist())
            # sliding into rigid tissue while the needle moves (it sticks once it stops):
            # each region's friction is its own layer's K times its length
            fr = sim.friction
            if sim.needle.speed(sim.dyn.t) > 0:
                expected = K[layers[cells]] * fr.lengths
                fric.append(np.abs(fr.forces - expected).max() / expected.max())
    depths, lengths = np.array(depths), np.array(lengths)
    rel = np.abs(lengths - depths) / depths
    print(f"angle {angle}: {len(sim.chain)} regions over layers {sorted(seen)}, "
          f"max |Σl - depth|/depth = {rel.max():.2e}, max friction error {max(fric):.2e}")
    assert seen == {0, 1, 2}, "the needle must cross both interfaces"
    assert rel.max() < 1e-6, rel.max()
    assert max(fric) < 1e-6, max(fric)


# -- scenes -----------------------------------------------------------------------------------
@pytest.mark.parametrize("bad, words", [
    ({"layers": {"depths": [0.012, 0.002]}}, ["layers.depths", "increase"]),
    ({"layers": {"depths": [0.01], "E": [1e4]}}, ["layers.E", "2 layers"]),
    ({"layers": {"depths": [0.01], "nu": [0.3, 0.6]}}, ["layers.nu", "(-1, 0.5)"]),
    ({"layers": {"depths": [0.01], "K": [1.0, 2.0]}, "friction": {"law": "karnopp"}}, ["layers.K", "friction_scale"]),
    ({"tissue": {"model": "maxwell"}}, ["tissue.model"]),
    ({"tissue": {"model": "neo-hookean", "plane": "stress"}}, ["tissue.plane", "strain"]),
    ({"tissue": {"model": "no_such_file.py:Form"}}, ["tissue.model", "not found"]),
])
def test_scene_rejects_bad_layers_and_models(bad, words):
    from needle_dolfinx.scene import SceneError, from_dict
    with pytest.raises(SceneError) as err:
        from_dict(bad, allow_code=True)
    assert all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize("name, dynamics, tissue", [
    ("layered.toml", "TissueDynamics", "LayeredKelvinVoigt"),
    ("sls.toml", "NonlinearDynamics", "Zener"),
    ("neohookean.toml", "NonlinearDynamics", "NeoHookean"),
])
def test_shipped_scenes_build_their_model(name, dynamics, tissue):
    """The shipped scenes select mesh, form and integrator through the registry."""
    from needle_dolfinx.scene import load
    from needle_dolfinx.simulation import Simulation
    sim = Simulation.from_scene(load(name, ["time.t_end=0.02"]))
    assert type(sim.dyn).__name__ == dynamics and type(sim.tissue).__name__ == tissue
    if name == "layered.toml":
        assert sim.tissue_mesh.layer_tags == (11, 12, 13)
        assert type(sim.friction.law).__name__ == "LayeredFrictionLaw"
    for _ in range(sim.n_steps):
        sim.step()
    if name != "neohookean.toml":
        assert sim.dyn.factorizations == 1  # linear forms: one factorization

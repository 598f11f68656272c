"""Helpers of the flexible-needle tests: a needle beam in a block built by hand.

``crossed_block`` is a structured block of crossed triangles, mirror-symmetric about its
vertical midline x = W/2 (N_C is its top vertex there), so that a symmetric tip stays on
the midline to round-off and a bevel turned by 180° mirrors the path. ``insertion`` builds
a simulation on it or on the gmsh block the scenes use.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from dolfinx import mesh as dmesh

from needle_dolfinx import compat
from needle_dolfinx.beam.beam_needle import BeamNeedle
from needle_dolfinx.beam.bevel import duty_cycle
from needle_dolfinx.beam.section import tube
from needle_dolfinx.dynamics import TissueDynamics
from needle_dolfinx.geometry.needle import MotionPhase
from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.lcm.method import LocalConstraintMethod
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics.friction import SignLaw
from needle_dolfinx.physics.tissue import KelvinVoigt
from needle_dolfinx.simulation.builder import needle_band
from needle_dolfinx.simulation.loop import Simulation

#: The tests' needle: a 0.5 mm nitinol wire (E = 60 GPa, 6450 kg/m^3).
NITINOL = dict(youngs_modulus=6.0e10, outer_diameter=0.5e-3, inner_diameter=0.0, density=6450.0)


def crossed_block(width: float, height: float, nx: int, ny: int, comm=MPI.COMM_WORLD):
    """A width x height block of nx x ny crossed squares (nx even: N_C = (W/2, H) a vertex),
    and its bottom facets."""
    if nx % 2:
        raise ValueError("crossed_block: nx must be even (N_C on the midline is a vertex)")
    msh = dmesh.create_rectangle(comm, [np.zeros(2), np.array([width, height])], [nx, ny],
                                 dmesh.CellType.triangle, diagonal=dmesh.DiagonalType.crossed)
    bottom = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[1], 0.0))
    return msh, bottom


def insertion(depth: float, speed: float = 0.01, dt: float = 2e-3, E: float = 2.0e4, c: float = 2.0e3,
              K: float = 5.0, cutting: float = 0.05, bevel_deg: float = 20.0, azimuth_deg: float = 0.0,
              EI_scale: float = 1.0, length: float = 0.06, elements: int = 24, guide: float = 0.01,
              duty: float = 0.0, period: float = 0.5, mesh: str = "crossed", width: float = 0.04,
              height: float = 0.06, h: float = 1e-3, h_far: float = 4e-3, band: float = 8e-3,
              depth0: float = -1e-3, mirror: bool = False, rho_inf: float = 0.9, hold: float = 0.0,
              retract: float = 0.0, path_depth: float = 0.0, comm=MPI.COMM_WORLD) -> Simulation:
    """A straight-down insertion of the nitinol wire (its EI times ``EI_scale``) into a
    Kelvin-Voigt block (ν = 0.45), friction by eq. 18 and a cutting force, ``depth`` deep.

    ``mesh``: "crossed" (h x h squares, mirror-symmetric) or "gmsh" (h_far, h along the path
    over ``path_depth``, 0: 1.2 ``depth``, and ``band`` to each side);
    ``mirror``: the mesh's mirror image x -> W - x (its cells are the mirrored cells);
    ``rho_inf``: the scheme's spectral radius; ``hold``, ``retract``: s held at the depth,
    then s pulled out at ``speed`` (0: the insertion alone).
    """
    scheme = GeneralizedAlpha(rho_inf, dt)
    if mesh == "crossed":
        msh, bottom = crossed_block(width, height, int(round(width / h)), int(round(height / h)), comm)
    else:
        geom = BlockGeometry(width=width, height=height, x_contact=width / 2, h=h_far, h_path=h,
                             path_depth=path_depth or 1.2 * depth, path_width=band)
        block = build_tissue_mesh(geom, comm)
        msh, bottom = block.mesh, block.facet_tags.find(TAGS["bottom"])
    if mirror:
        x = msh.geometry.x
        x[:, 0] = width - x[:, 0]
    V = compat.vector_space(msh)
    tissue = KelvinVoigt(E=E, nu=0.45, c=c, nu_vis=0.45, rho=1000.0, thickness=0.01)
    dyn = TissueDynamics(V, tissue, bottom, scheme)
    t_in = (depth - depth0) / speed
    section = tube(NITINOL["youngs_modulus"] * EI_scale, NITINOL["outer_diameter"], NITINOL["inner_diameter"],
                   density=NITINOL["density"])
    o = np.array([width / 2, height])
    spin = duty_cycle(period, duty) if duty > 0 else None
    phases = [MotionPhase(speed, t_in)] + [MotionPhase(v, t) for v, t in ((0.0, hold), (-speed, retract)) if t > 0]
    needle = BeamNeedle(o, 90.0, section, length, elements, scheme, radius=0.25e-3,
                        phases=phases, depth0=depth0, bevel_deg=bevel_deg,
                        bevel_azimuth_deg=azimuth_deg, spin=spin, guide=guide)
    return coupled(dyn, needle, h, height, band, K, cutting, round((t_in + hold + retract) / dt) * dt)


def coupled(dyn, needle: BeamNeedle, h: float, height: float, band: float, K: float, cutting: float,
            t_end: float) -> Simulation:
    """The needle in the tissue through the LCM: its band, chain, friction (eq. 18, implicit),
    shaft rows and cutting force."""
    nb = needle_band(dyn.V, needle, h, height, width=band)
    chain = RegionChain(nb.topo, needle.origin, needle.n, nb.nearest_block(needle.origin))
    lcm = LocalConstraintMethod(dyn, nb, chain, needle)
    lcm.add_friction(SignLaw(K=K), implicit=True)
    lcm.add_shaft_constraint()
    if cutting > 0:
        lcm.add_cutting([cutting])
    lcm.finalize()
    return Simulation(dyn, needle, lcm, t_end=t_end)


def momentum_misfit(sim: Simulation) -> tuple[float, float, int]:
    """Run ``sim`` to its end checking the needle's momentum at the α level each step: the
    tissue's force on it (minus the sum of the loads the LCM put on the tissue, per
    component) + the stage's (the base's reaction, ``stage_force``, and the guide sleeve's,
    the external loads less the bevel's) - Σ M a_α (the beam's consistent mass times the
    α-level accelerations). Returns (the largest misfit, the largest of these forces, the
    steps checked)."""
    nd, loc = sim.needle, sim.lcm.local
    nb, dim = nd.beam, nd.dim
    k = nb.beam.dpn
    am, af = sim.scheme.alpha_m, sim.scheme.alpha_f
    M = nb._M  # the consistent mass (csr)
    worst, scale, checked = 0.0, 0.0, 0
    for _ in range(sim.n_steps):
        a_n, f_ext_n, bevel_n = nb.state.a.copy(), nb.state.f_ext.copy(), nd.bevel.force.copy()
        sim.step()
        if not loc.tissue_load.size:
            continue
        comp = loc.tissue_load_dofs % dim
        tissue = -np.array([loc.tissue_load[comp == c].sum() for c in range(dim)])
        f_ext = (1 - af) * nb.state.f_ext + af * f_ext_n
        F_bevel = (1 - af) * nd.bevel.force + af * (bevel_n if bevel_n.size else 0.0)
        ext = f_ext.reshape(-1, k)[:, :dim].sum(axis=0) - F_bevel  # the guide's
        inertia = (M @ ((1 - am) * nb.state.a + am * a_n)).reshape(-1, k)[:, :dim].sum(axis=0)
        stage = loc.stage_force[:dim]
        scale = max(scale, np.abs(tissue).max(), np.abs(ext).max(), np.abs(stage).max(), np.abs(inertia).max())
        worst = max(worst, np.abs(tissue + ext + stage - inertia).max())
        checked += 1
    return worst, scale, checked


def run(sim: Simulation, every: int = 1) -> dict:
    """Run to the end; every ``every`` steps the tip (position, stage depth) and the
    centerline's lateral offsets are recorded: {"depth", "tip", "deflection", "angle"}."""
    nd = sim.needle
    out: dict = {"depth": [], "tip": [], "deflection": [], "angle": []}
    for k in range(sim.n_steps):
        sim.step()
        if (k + 1) % every == 0 or k + 1 == sim.n_steps:
            out["depth"].append(nd.depth(sim.dyn.t))
            out["tip"].append(nd.tip_position())
            out["deflection"].append(nd.tip_deflection())
            out["angle"].append(nd.tip_angle())
    return {k: np.array(v) for k, v in out.items()}


def box_block(width: float, depth: float, height: float, h: float, comm=MPI.COMM_WORLD):
    """A width x depth x height box of structured tetrahedra of size ~h (N_C = (W/2, D/2, H)
    a vertex: even cell counts across), and its bottom facets."""
    n = [2 * max(1, int(round(s / (2 * h)))) for s in (width, depth)] + [max(1, int(round(height / h)))]
    msh = dmesh.create_box(comm, [np.zeros(3), np.array([width, depth, height])], n, dmesh.CellType.tetrahedron)
    bottom = dmesh.locate_entities_boundary(msh, 2, lambda x: np.isclose(x[2], 0.0))
    return msh, bottom


def insertion3d(depth: float, speed: float = 0.01, dt: float = 2e-3, E: float = 2.0e4, c: float = 2.0e3,
                K: float = 5.0, cutting: float = 0.05, bevel_deg: float = 20.0, azimuth_deg: float = 0.0,
                length: float = 0.03, elements: int = 12, guide: float = 0.005, duty: float = 0.0,
                period: float = 0.2, size: tuple = (0.02, 0.016, 0.024), h: float = 2e-3,
                band: float = 4e-3, depth0: float = -1e-3, mirror: bool = False,
                comm=MPI.COMM_WORLD) -> Simulation:
    """``insertion`` in 3D: the wire straight down into a Kelvin-Voigt box of structured
    tetrahedra (``size`` = W x D x H, N_C the top face's centre), ``depth`` deep; ``mirror``:
    the mesh's mirror image x -> W - x."""
    width, dep, height = size
    scheme = GeneralizedAlpha(0.9, dt)
    msh, bottom = box_block(width, dep, height, h, comm)
    if mirror:
        x = msh.geometry.x
        x[:, 0] = width - x[:, 0]
    V = compat.vector_space(msh)
    tissue = KelvinVoigt(E=E, nu=0.45, c=c, nu_vis=0.45, rho=1000.0)
    dyn = TissueDynamics(V, tissue, bottom, scheme)
    t_in = (depth - depth0) / speed
    section = tube(NITINOL["youngs_modulus"], NITINOL["outer_diameter"], NITINOL["inner_diameter"],
                   density=NITINOL["density"])
    o = np.array([width / 2, dep / 2, height])
    spin = duty_cycle(period, duty) if duty > 0 else None
    needle = BeamNeedle(o, 0.0, section, length, elements, scheme, radius=0.25e-3,
                        phases=[MotionPhase(speed, t_in)], depth0=depth0, bevel_deg=bevel_deg,
                        bevel_azimuth_deg=azimuth_deg, spin=spin, guide=guide)
    return coupled(dyn, needle, h, height, band, K, cutting, round(t_in / dt) * dt)

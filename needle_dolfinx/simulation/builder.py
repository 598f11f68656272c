"""From a scene to the objects of a simulation: mesh, tissue, integrator, needle, LCM.

More in docs/design.md, "Module notes", `needle_dolfinx.simulation.builder`.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from needle_dolfinx import compat
from needle_dolfinx.beam.beam_needle import BeamNeedle
from needle_dolfinx.beam.bevel import duty_cycle
from needle_dolfinx.beam.section import tube
from needle_dolfinx.dynamics import Dynamics, NewtonOptions, NonlinearDynamics, Prescribed, dynamics_for
from needle_dolfinx.geometry.axisym_mesh import TAGS as AXIS_TAGS, AxisymGeometry, build_axisym_mesh
from needle_dolfinx.geometry.band import NeedleBand
from needle_dolfinx.geometry.layered_mesh import build_layered_mesh
from needle_dolfinx.geometry.needle import Motion, MotionPhase, Needle, PhasedMotion, paper_motion
from needle_dolfinx.geometry.regions import RegionChain
from needle_dolfinx.geometry.tip_shape import TipShape
from needle_dolfinx.geometry.tissue_box import (CYLINDER_TAGS, BoxGeometry, CylinderGeometry, build_tissue_box,
                                                build_tissue_cylinder)
from needle_dolfinx.geometry.tissue_mesh import TAGS, BlockGeometry, build_tissue_mesh
from needle_dolfinx.lcm import beam_system
from needle_dolfinx.lcm.method import LocalConstraintMethod
from needle_dolfinx.logs import log
from needle_dolfinx.scene.motion_table import scene_table_motion
from needle_dolfinx.simulation.engine import Engine
from needle_dolfinx.scene.schema import AXISYMMETRIC, Scene
from needle_dolfinx.numerics.generalized_alpha import GeneralizedAlpha
from needle_dolfinx.physics import registry
from needle_dolfinx.physics.friction import make_law
from needle_dolfinx.physics.layered import (Layers, LayeredFrictionLaw, LayeredKelvinVoigt, cell_layers,
                                            layer_friction_params, layered_parameters)

__all__ = ["simulation_parts", "block_geometry", "box_geometry", "axisym_geometry", "travel", "build_mesh",
           "build_tissue", "build_dynamics", "friction_law", "build_friction_law", "motion_phases", "scene_motion",
           "layers_of", "needle_band", "interface_points", "tip_shape"]

#: [layers] keys that neither layer the mesh nor the material.
NOT_MATERIAL = ("names", "puncture_force", "cutting_force")

#: Parameters of each friction law in the [friction] table.
LAW_PARAMS = {"sign": ("K",), "tanh": ("K", "v_s"), "karnopp": ("C", "b", "D", "dv")}


def motion_phases(m: dict) -> list[MotionPhase]:
    """The scene's insert-hold-retract-rest motion."""
    return paper_motion(m["speed"], m["t_insert"], m["t_hold"], m["t_retract"], m["t_rest"])


def friction_law(f: dict):
    """The scene's friction law, or None for 'none'."""
    if f["law"] == "none":
        return None
    return make_law(f["law"], **{k: f[k] for k in LAW_PARAMS[f["law"]]})


def layers_of(scene) -> Layers | None:
    """The scene's :class:`needle_dolfinx.physics.layered.Layers`, or None without [layers]."""
    lay = scene.get("layers")
    if not lay or not (lay.get("depths") or any(lay.get(k) for k in lay if k not in NOT_MATERIAL)):
        return None
    return Layers.from_scene(lay)


def scene_motion(scene) -> Motion:
    """The scene's motion: its table (``motion.table``) or its phases."""
    if scene.motion.table:
        return scene_table_motion(scene)
    return PhasedMotion(motion_phases(scene["motion"]), scene.needle.depth0)


def block_geometry(scene, motion: Motion | None = None) -> BlockGeometry:
    """The block, its contact point and the refined needle path of a scene.

    Args:
        scene: the scene.
        motion: the motion that replaces the scene's phases (a table), or None: the
            refined path is 1.2 times the needle's travel (:func:`travel`).
    """
    ms = scene.mesh
    # a bending needle's path leaves the straight line: refined as wide as the LCM's band
    wide = max(BlockGeometry.path_width, scene.lcm.band_width) if scene.needle.model == "beam" else None
    return BlockGeometry(width=ms.width, height=ms.height, x_contact=ms.x_contact,
                         h=ms.h, h_path=ms.h_path, theta_deg=scene.needle.angle_deg,
                         path_depth=1.2 * travel(scene, motion), points=interface_points(scene),
                         **({} if wide is None else {"path_width": wide}))


def travel(scene, motion: Motion | None = None) -> float:
    """How far the needle travels into the block, m: motion.speed × motion.t_insert of the
    scene's phases; for a motion object its deepest depth less its starting depth when that
    is above the surface (so that a table of the phases' corners meshes the same block as
    the phases, and the mesh does not move with ``needle.depth0`` of a tip starting above
    the surface), at least one element."""
    ms, mo = scene.mesh, scene.motion
    if motion is None:
        return mo.speed * mo.t_insert
    return max(float(motion.max_depth) - min(float(motion.depth(0.0)), 0.0), ms.h)


def interface_points(scene) -> tuple:
    """Where the needle's axis crosses each layer interface with a puncture force > 0, as
    mesh vertices (the centre of the tip's footprint on it, as N_C is on the surface)."""
    lay = scene.get("layers", {})
    forces = (lay.get("puncture_force") or [])[1:]
    ms, th = scene["mesh"], np.radians(scene.needle.angle_deg)
    return tuple((ms["x_contact"] + float(d) * np.cos(th) / np.sin(th), ms["height"] - float(d))
                 for f, d in zip(forces, lay.get("depths", [])) if f > 0)


def axisym_geometry(scene, motion: Motion | None = None) -> AxisymGeometry:
    """The axisymmetric block of a scene: radius mesh.width, the shaft line r = needle.radius
    refined over 1.2 times the needle's travel (:func:`travel`: a tip starting above the
    surface meshes the same block whatever its ``needle.depth0``).

    Args:
        scene: the scene.
        motion: the motion that replaces the scene's phases (a table), or None: the phases.
    """
    ms = scene.mesh
    return AxisymGeometry(radius=ms.width, height=ms.height, needle_radius=scene.needle.radius,
                          h=ms.h, h_path=ms.h_path, path_depth=1.2 * travel(scene, motion))


def tip_shape(scene) -> TipShape | None:
    """The scene's needle.tip (None: flat, whose contact keeps the plain arithmetic)."""
    needle = scene.needle
    if needle.tip == "flat":
        return None
    return TipShape(needle.tip, needle.tip_angle_deg, needle.bevel_azimuth_deg)


def box_geometry(scene, motion: Motion | None = None) -> BoxGeometry | CylinderGeometry:
    """The 3D box, its contact point, the refined needle path and the layers of a scene.

    Args:
        scene: the scene.
        motion: the motion that replaces the scene's phases (a table), or None: the
            refined path is 1.2 times the needle's travel (:func:`travel`).
    """
    ms = scene.mesh
    layers = layers_of(scene)
    if ms.shape == "cylinder":  # needle.shaft = 'radius': the tube at the needle's radius
        tube = scene.needle.radius if scene.needle.shaft == "radius" else 0.0
        return CylinderGeometry(radius=ms.width, height=ms.height, h=ms.h, h_path=ms.h_path,
                                theta_deg=scene.needle.tilt_deg, phi_deg=scene.needle.azimuth_deg,
                                path_depth=1.2 * travel(scene, motion), tube_radius=tube,
                                tube_depth=1.2 * travel(scene, motion))
    return BoxGeometry(width=ms.width, depth=ms.depth, height=ms.height,
                       x_contact=ms.x_contact, y_contact=ms.y_contact, h=ms.h,
                       h_path=ms.h_path, theta_deg=scene.needle.tilt_deg, phi_deg=scene.needle.azimuth_deg,
                       path_depth=1.2 * travel(scene, motion),
                       depths=tuple(layers.depths) if layers is not None else (),
                       points=tuple(k for k, f in enumerate((scene.get("layers", {}).get("puncture_force")
                                                             or [])[1:]) if f > 0))


def build_mesh(scene, geom: BlockGeometry | BoxGeometry | CylinderGeometry | AxisymGeometry, comm):
    """The tissue mesh: the layered block when the scene has [layers], else the plain one;
    in 3D the box (layered or not) or the cylinder; the axisymmetric half-plane."""
    if isinstance(geom, BoxGeometry):
        return build_tissue_box(geom, comm)
    if isinstance(geom, CylinderGeometry):
        return build_tissue_cylinder(geom, comm)
    if isinstance(geom, AxisymGeometry):
        return build_axisym_mesh(geom, comm)
    layers = layers_of(scene)
    if layers is None:
        return build_tissue_mesh(geom, comm)
    return build_layered_mesh(geom, layers.depths, comm)


def build_tissue(scene, tissue_mesh):
    """The scene's tissue form, with DG0 fields for the layered parameters."""
    params = {k: v for k, v in scene["tissue"].items() if k != "model"}
    if scene["mesh"].get("dim") == AXISYMMETRIC:  # the forms' third 2D hypothesis
        params["plane"] = "axisymmetric"
    name = scene["tissue"].get("model", "kelvin-voigt")
    cls = registry.model_class(name, allow_code=isinstance(scene, Scene) and scene.allow_code)
    layers = layers_of(scene)
    if layers is not None and layers.material:
        params = layered_parameters(params, layers, tissue_mesh)
        if name == "kelvin-voigt":
            cls = LayeredKelvinVoigt
    return registry.construct(cls, params)


def build_dynamics(V, tissue, fixed_facets, scheme, solver=None, held=(), newton_rtol: float | None = None) -> Dynamics:
    """TissueDynamics for bilinear linear forms, NonlinearDynamics for residual forms
    (:func:`needle_dolfinx.dynamics.dynamics_for`).

    ``held``: (component, local dofs) pairs held at zero (u_r on the axisymmetric axis);
    ``newton_rtol``: a nonlinear form's step tolerance (``NewtonOptions.kept_rtol``; None:
    its default)."""
    from needle_dolfinx.physics.forms import has_residual_form
    if tissue.linear and not has_residual_form(tissue):
        return dynamics_for(V, tissue, fixed_facets, scheme, solver=solver, held=held)
    newton = NewtonOptions() if newton_rtol is None else NewtonOptions(kept_rtol=newton_rtol)
    return NonlinearDynamics(V, tissue, fixed_facets, scheme, solver=solver, newton=newton,
                             prescribed=[Prescribed(c, np.asarray(d, dtype=np.int32), 0.0) for c, d in held])


def axis_held(V, tissue_mesh) -> list[tuple[int, np.ndarray]]:
    """u_r = 0 on the axis of the axisymmetric half-plane (its facets tagged "axis")."""
    facets = tissue_mesh.facet_tags.find(AXIS_TAGS["axis"])
    return [(0, np.asarray(fem.locate_dofs_topological(V.sub(0), 1, facets), dtype=np.int32))]


def build_friction_law(scene, law, tissue_mesh, chain, make: Callable[[dict], object], band=None):
    """Per-layer friction (layers.K, layers.friction_scale) around the scene's law.

    Args:
        scene: the scene.
        law: the scene's friction law (None: no friction).
        tissue_mesh: the (layered) mesh.
        chain: the region chain, whose cells select each region's layer.
        make: builds a law from a [friction] table (:func:`friction_law`).
        band: the needle band when the chain's cells are band cells (the simulation's
            case): the layer of each band cell is then looked up through it.

    Returns:
        ``law`` itself without per-layer friction, else a LayeredFrictionLaw.
    """
    layers = layers_of(scene)
    if law is None or layers is None or not layers.friction:
        return law
    per_layer = layer_friction_params(scene["friction"], scene.friction.law, layers)
    layer_of_cell = cell_layers(tissue_mesh, layers)
    if band is not None:
        layer_of_cell = band.cell_data(layer_of_cell)
    return LayeredFrictionLaw([make(p) for p in per_layer], layer_of_cell, lambda: chain.cells)


def needle_band(V, needle: Needle, h: float, height: float, width: float = 0.0) -> NeedleBand:
    """The band of cells along the needle path that the LCM tracks (the same on every process).

    Args:
        V: the displacement space.
        needle: the needle (its line and ``max_depth``).
        h: element size, m.
        height: block height, m (the band reaches a quarter of it behind N_C).
        width: half-width of the band, m; 0: 4 h (the tip must stay inside it).
    """
    ahead = needle.max_depth + 2 * h
    if isinstance(needle, BeamNeedle):  # the tissue's tip load over SPREAD ahead of the tip
        ahead += beam_system.SPREAD
    return NeedleBand(V, needle.origin, needle.n, ahead=ahead, back=0.25 * height, width=width or 4.0 * h)


def build_needle(scene, origin: np.ndarray, motion: Motion, scheme: GeneralizedAlpha) -> Needle:
    """The scene's needle on its axis through N_C: rigid, or a beam (``needle.model``)."""
    nd = scene.needle
    planar = scene.mesh.dim in (2, AXISYMMETRIC)  # the axisymmetric needle: vertical in the r-z plane
    angle = nd.angle_deg if planar else nd.tilt_deg
    azimuth = 0.0 if planar else nd.azimuth_deg
    if nd.model == "rigid":
        return Needle(origin=origin, angle_deg=angle, radius=nd.radius, motion=motion, azimuth_deg=azimuth)
    section = tube(nd.youngs_modulus, nd.outer_diameter, nd.inner_diameter, density=nd.density)
    mo = scene.motion
    spin = duty_cycle(mo.spin_period, mo.duty_cycle) if mo.duty_cycle > 0 else None
    return BeamNeedle(origin, angle, section, nd.length, nd.elements, scheme, radius=nd.radius,
                      motion=motion, azimuth_deg=azimuth, bevel_deg=nd.bevel_deg,
                      bevel_azimuth_deg=nd.bevel_azimuth_deg, spin=spin, guide=nd.guide_length)


def shaft_band_width(scene, needle: Needle, h_band: float) -> float:
    """lcm.band_width, or with needle.shaft = 'radius' the band's half-width that holds the
    nodes within the radius and their cells (max(4 h, r + 2 h)); 0: the default 4 h."""
    if scene.lcm.band_width or scene.needle.shaft != "radius":
        return scene.lcm.band_width
    return max(4.0 * h_band, needle.radius + 2.0 * h_band)


def add_shaft(scene, lcm: LocalConstraintMethod, law, tissue_mesh=None) -> None:
    """The shaft on the LCM: on the needle's line or its radius (needle.shaft; on the tube's
    surface where ``tissue_mesh`` has one), its friction (``law``, None: none) and its rows
    (lcm.shaft_constraint)."""
    if scene.needle.shaft == "radius":
        geom = tissue_mesh.geometry if tissue_mesh is not None else None
        tube = isinstance(geom, CylinderGeometry) and geom.tube_radius > 0.0
        lcm.spread_over_radius(lcm.band.facet_blocks(tissue_mesh.mesh, tissue_mesh.facet_tags.find(
            CYLINDER_TAGS["tube"])) if tube else None)
    if law is not None:
        lcm.add_friction(law, implicit=scene.friction.implicit, contact_length=scene.lcm.contact_length)
    if scene.lcm.shaft_constraint:
        lcm.add_shaft_constraint()
    if scene.lcm.release_length > 0:
        lcm.add_row_release(scene.lcm.release_length)


def probe_block(band: NeedleBand, p: np.ndarray, h: float) -> int:
    """The band block nearest to p; the probe must lie in the needle band."""
    b = band.nearest_block(p)
    if np.linalg.norm(band.X[b] - p) > 2.0 * h:
        raise ValueError(f"lcm.probe = {p.tolist()}: must lie within lcm.band_width of the "
                         f"needle path (nearest band node {band.X[b].tolist()})")
    return b


def add_needle_forces(scene, lcm: LocalConstraintMethod, surface_y: float,
                      centre: np.ndarray | None = None) -> None:
    """[puncture] and [cutting] (with their per-layer values) on the LCM, the tip's shape on
    the footprints (centred at ``centre`` on the top surface; None: N_C)."""
    lay = scene.get("layers", {})
    f_p = lay.get("puncture_force") or [scene.puncture.force]
    shape = tip_shape(scene)
    if f_p[0] > 0:
        lcm.add_puncture(float(f_p[0]), surface_y, shape=shape, centre=centre)
    if any(f > 0 for f in f_p[1:]):  # the interfaces': the tip indents each until its force
        ms = scene.mesh
        lcm.add_interface_puncture([float(f) for f in f_p[1:]], [float(d) for d in lay["depths"]],
                                   ms.h_path if ms.h_path > 0 else ms.h, shape=shape)
    cut = lay.get("cutting_force")
    depths = lay.get("depths", []) if cut else []
    forces = cut or [scene.cutting.force]
    if any(f > 0 for f in forces):
        lcm.add_cutting([float(f) for f in forces], [float(d) for d in depths])


def simulation_parts(scene, comm=MPI.COMM_WORLD, motion: Motion | None = None, engine: Engine | None = None) -> dict:
    """The arguments of :class:`needle_dolfinx.simulation.Simulation` for a validated scene.

    Args:
        scene: the scene; validated again here (a scene changed after its validation is
            checked as it is now), its path with the motion that runs.
        comm: the communicator.
        motion: a motion that replaces the scene's own (its phases or table); None: the
            motion the scene was validated with (``checked_motion``), else its own.
        engine: keeps the mesh, the integrator and the band for the next call, and gives
            back those of the last one where this scene changes only values
            (:class:`~needle_dolfinx.simulation.engine.Engine`); None: all built anew.

    Returns:
        ``dyn, needle, lcm`` (finalized), ``t_end, rest_tol, probe_block, comm,
        tissue_mesh, scene``, by name.

    Raises:
        SceneError: the scene or the motion does not validate (one line).
    """
    from needle_dolfinx import scene as sc
    if motion is None and isinstance(scene, sc.Scene):
        motion = scene.checked_motion
    scene = sc.from_dict(scene, motion=motion)
    motion = scene.checked_motion
    if engine is None or not any(built for built, _ in engine.counts.values()):
        compat.silence_jit()
        for c in compat.release_stale_jit():
            log.warning(f"the JIT module {c.name}, claimed over {compat.STALE_JIT_S / 60:.0f} min ago and "
                        f"never built, marked failed (it compiles afresh)")
    keep = engine if engine is not None else Engine()
    ms, tm, sv = scene.mesh, scene.time, scene.solver
    axi = ms.dim == AXISYMMETRIC
    dim = 2 if axi else ms.dim
    if motion is None and scene.motion.table:
        motion = scene_motion(scene)
    geom: BlockGeometry | BoxGeometry | CylinderGeometry | AxisymGeometry
    if axi:
        geom = axisym_geometry(scene, motion)
    elif dim == 2:
        geom = block_geometry(scene, motion)
    else:
        geom = box_geometry(scene, motion)
    layers = layers_of(scene)
    mesh_key = (ms.dim, geom, None if layers is None else tuple(layers.depths), ms.degree, comm)

    def mesh_and_space():
        tm_ = build_mesh(scene, geom, comm)
        return tm_, compat.vector_space(tm_.mesh, ms.degree)
    tissue_mesh, V = keep.structure("mesh", mesh_key, mesh_and_space)
    tissue = build_tissue(scene, tissue_mesh)
    scheme = GeneralizedAlpha(tm.rho_inf, tm.dt)
    solver = None if sv.kind == "auto" else sv.kind
    settings = tuple(sorted((k, v) for k, v in scene["tissue"].items() if not isinstance(v, float)))
    dyn = keep.dynamics((mesh_key, settings, repr(scene.get("layers")) if layers is not None else None,
                         tm.rho_inf, tm.dt, sv.kind, sv.newton_rtol), tissue,
                        lambda: build_dynamics(V, tissue, tissue_mesh.facet_tags.find(TAGS["bottom"]), scheme,
                                               solver=solver, held=axis_held(V, tissue_mesh) if axi else (),
                                               newton_rtol=sv.newton_rtol))
    motion = scene_motion(scene) if motion is None else motion
    needle = build_needle(scene, geom.contact_point, motion, scheme)
    # in 3D the cells along the path have the size h_path: a band of 4 h would hold most
    # of a coarse box
    h_band = ms.h if dim == 2 or ms.h_path == 0.0 else ms.h_path
    band_width = shaft_band_width(scene, needle, h_band)
    band_key = (mesh_key, tuple(needle.origin), tuple(needle.n), needle.max_depth, h_band, ms.height,
                band_width)
    band = keep.structure("band", band_key, lambda: needle_band(V, needle, h_band, ms.height, band_width))
    chain = RegionChain.for_needle(band, needle)
    lcm = LocalConstraintMethod(dyn, band, chain, needle)
    law = build_friction_law(scene, friction_law(scene["friction"]), tissue_mesh, chain, friction_law,
                             band=band)
    add_shaft(scene, lcm, law, tissue_mesh)
    add_needle_forces(scene, lcm, ms.height, geom.axis_point if isinstance(geom, AxisymGeometry) else None)
    lcm.finalize()
    probe = scene.lcm.probe
    return dict(dyn=dyn, needle=needle, lcm=lcm, t_end=tm.t_end, rest_tol=sv.rest_tol,
                probe_block=None if probe == "N_C" else probe_block(band, np.asarray(probe, float), h_band),
                comm=comm, tissue_mesh=tissue_mesh, scene=scene)

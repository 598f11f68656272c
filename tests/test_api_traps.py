"""The Python API without traps: the integrator chosen from the form (and a one-line
TypeError for a residual form given to TissueDynamics), the chain and the block made from
the needle (its angle given once), the function space from the package's face."""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

import needle_dolfinx as nd


@pytest.fixture(scope="module")
def block():
    needle = nd.Needle(origin=(0.025, 0.03), angle_deg=65.0, radius=0.5e-3,
                       motion=nd.TableMotion([0.0, 1.0], [0.0, 0.01]))
    geom = nd.BlockGeometry.for_needle(needle, width=0.05, height=0.03, h=0.005, path_depth=0.012)
    tm = nd.build_tissue_mesh(geom, MPI.COMM_SELF)
    return needle, geom, tm, nd.vector_space(tm.mesh)


def test_the_block_reads_the_needles_angle_and_origin(block):
    needle, geom, _, _ = block
    assert geom.theta_deg == 65.0 and geom.x_contact == 0.025 and geom.height == 0.03
    assert np.allclose(geom.contact_point, needle.origin)
    off = nd.Needle(origin=(0.025, 0.029), angle_deg=65.0)
    with pytest.raises(ValueError, match="not on the top edge"):
        nd.BlockGeometry.for_needle(off, width=0.05, height=0.03)


def test_the_integrator_follows_the_form(block):
    _, _, tm, V = block
    bottom, scheme = tm.facet_tags.find(nd.TAGS["bottom"]), nd.GeneralizedAlpha(0.8, 0.004)
    assert type(nd.dynamics_for(V, nd.KelvinVoigt(), bottom, scheme)) is nd.TissueDynamics
    assert type(nd.dynamics_for(V, nd.Zener(), bottom, scheme)) is nd.NonlinearDynamics
    with pytest.raises(TypeError) as e:
        nd.TissueDynamics(V, nd.Zener(), bottom, scheme)
    line = str(e.value)
    assert "\n" not in line and "NonlinearDynamics" in line and "Zener" in line, line


def test_the_chain_of_a_needle_starts_at_its_origin(block):
    needle, geom, _, V = block
    band = nd.needle_band(V, needle, h=0.005, height=0.03)
    chain = nd.RegionChain.for_needle(band, needle)
    by_hand = nd.RegionChain(band.topo, needle.origin, needle.n, band.nearest_block(geom.contact_point))
    assert chain.nc_block == by_hand.nc_block
    assert np.linalg.norm(band.X[chain.nc_block] - needle.origin) < 1e-12  # N_C is a vertex
    assert np.allclose(chain.n, needle.n) and np.allclose(chain.o, needle.origin)

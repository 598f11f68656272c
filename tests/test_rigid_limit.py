"""The rigid limit of the flexible needle: a beam too stiff to bend reproduces the rigid
needle's time series, every column, on the paper's scenes (docs/design.md, "Flexible needle").

The beam's differences from the rigid needle fall as 1/EI (its compliance under the shaft
rows' loads); with E = 1e18 Pa on a 10 mm section (EI = 4.9e8 N m², 2.7e12 x the 0.5 mm
nitinol wire's) they are below 5e-10 of each column's scale in the reduced runs and 8e-8
(needle_force_lateral) in paper.toml's own (NEEDLE_FULL; on a 5 mm section 1.4e-6 there).
"""
import numpy as np
import pytest

from conftest import FULL

from needle_dolfinx import scene as sc
from needle_dolfinx.scene.schema import SCENES_DIR
from needle_dolfinx.simulation import Simulation

#: The stiff beam: the scene's needle as a beam of 40 elements, 60 mm long.
STIFF = ["needle.model='beam'", "needle.youngs_modulus=1e18", "needle.outer_diameter=1e-2",
         "needle.length=0.06", "needle.elements=40"]

#: (scene, its overrides, the insertion's end in s): fast.toml is paper.toml coarsened;
#: oblique.toml's 60° needle off-centre and layered.toml's three layers on fast.toml's mesh.
CASES = {
    "paper": ("fast", [], 1.0),
    "oblique": ("fast", ["needle.angle_deg=60.0", "mesh.x_contact=0.03"], 1.0),
    "layered": ("layered", ["mesh.h_path=0.0", "time.dt=0.004"], 1.0),
}
if FULL:
    CASES = {"paper": ("paper", [], 2.0), "oblique": ("oblique", [], 2.0), "layered": ("layered", [], 2.0)}


def series(name: str, overrides: list[str]) -> dict[str, np.ndarray]:
    s = sc.load(SCENES_DIR / f"{name}.toml", overrides=overrides + ["output.interval=0"])
    sim = Simulation.from_scene(s)
    rows: list[dict] = []
    sim.run(on_step=rows.append)
    return {c: np.array([r[c] for r in rows], dtype=float) for c in rows[0]}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_stiff_beam_reproduces_the_rigid_needle(case):
    """Each column of the rigid needle's series (the paper's columns) against the stiff
    beam's, step by step, within 1e-6 of the column's largest magnitude; the shaft rows'
    residual, ~1e-17 m in both, within 1e-12 m (its scale is round-off)."""
    name, extra, t_end = CASES[case]
    ov = extra + [f"time.t_end={t_end}"]
    rigid, beam = series(name, ov), series(name, ov + STIFF)
    assert rigid["tip_depth"].max() > 5e-3
    assert_beam_matches_rigid(rigid, beam)


def assert_beam_matches_rigid(rigid: dict, beam: dict) -> None:
    """Every column of the stiff beam's series within 1e-6 of the rigid needle's largest
    magnitude, step by step; the shaft rows' residual (round-off) within 1e-12 m; the
    friction and a lateral force acting."""
    assert len(rigid["t"]) == len(beam["t"])
    assert np.abs(rigid["needle_force"]).max() > 0.05  # the friction acts
    checked = 0
    for col, a in rigid.items():
        b = beam[col]
        if col == "constraint_residual":
            assert np.abs(b).max() <= 1e-12 and np.abs(a).max() <= 1e-12
            continue
        scale = np.abs(a).max()
        assert np.abs(a - b).max() <= 1e-6 * scale, (col, np.abs(a - b).max(), scale)
        checked += 1
    assert checked >= 20
    assert np.abs(rigid["needle_force_lateral"]).max() > 1e-4  # a lateral force to compare

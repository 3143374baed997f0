"""The fluid fraction changes smoothly inside a macro step (demInterFoam exchange mode).

The DEM sends alphaSolid of the bodies at the END of each macro step; the solver interpolates
it linearly in time from the field at the start, so the change of eps over a macro step of
m fluid steps enters continuity (ddt(eps) + div(eps phi) = 0) at its mean rate in every fluid
step. Before, eps jumped in the first fluid step: a source m times the mean rate, a pressure
and velocity spike once per macro step (the mini slope bench measured a maximum Courant number
of 0.007 at m = 1 and 0.15 at m = 2, and runs that blew up at m = 2 and 5).

Test: a seeded cloud of 24 spheres of 5 mm falls through still water in a closed periodic
slice (no free surface, the "divided" map, whose eps changes in steps as spheres cross cell
faces); the same scene runs at m = 1 and m = 5 with the same fluid step. The largest Courant
number of the fluid over the run must not grow with m (within 50 %), and the spheres' mean
settling velocity at the end must agree within 5 %.
"""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import scene_from_dict

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parents[1] / "coupling" / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)
_COURANT = re.compile(r"^Courant Number mean: \S+ max: (\S+)", re.MULTILINE)


def _scene(steps_per_macro):
    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    data["particles"]["bodies"] = clouds.cloud_bodies(
        24, 11, (0.03, 0.01, 0.10), (0.17, 0.09, 0.17)
    )
    data["time"]["end"] = 0.08
    data["time"]["output_interval"] = 0.02
    data["fluid_properties"]["water_level"] = 0.2
    c = data["coupled"]
    c["free_surface"] = False
    c["void_fraction"] = "divided"
    c["fluid_dt"] = 5e-4
    c["fluid_steps_per_macro"] = steps_per_macro
    return scene_from_dict(data, SCENES / "coupled_cloud_slice.toml")


def _run(tmp_path, m):
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    out = tmp_path / f"m{m}"
    h5 = CoupledRun(_scene(m), out, vtk=False).run()
    log = (out / "fluid" / "log.demInterFoam").read_text()
    courant = np.array([float(x) for x in _COURANT.findall(log)])
    particles = read_particle_file(h5)
    return courant, particles.velocity[-1, :, 2].mean()


@pytest.mark.openfoam
def test_eps_change_is_spread_over_the_macro_step(tmp_path, solver_built):
    co1, w1 = _run(tmp_path, 1)
    co5, w5 = _run(tmp_path, 5)
    assert len(co1) >= 150 and len(co5) >= 150
    assert w1 < -0.05  # the cloud settles
    assert co1.max() > 0.0
    assert co5.max() < 1.5 * co1.max(), (co1.max(), co5.max())
    assert w5 == pytest.approx(w1, rel=0.05)

"""A coupled run with ``time.until_rest`` stops once its deposit is at rest (real demInterFoam).

A seeded cloud of 5 mm spheres falls through the free surface of the coupled slice and settles
on the floor. Serial and concurrent, the run must stop at the first output frame after the
deposit has been at rest for ``time.rest_hold`` (the kinetic energy of the frames in
particles.h5 says when that is), long before ``time.end``; the solver must take "stop" there
and exit 0 (a concurrent run sends no message ahead at that frame, else the solver would be
working on it), the last checkpoint is that frame's with its fluid time folder, and the run
marker records the rest.
"""

from __future__ import annotations

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import scene_from_dict
from dem.output import read_particle_file
from dem.rest import kinetic_energy, rest_threshold

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parent / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)

pytestmark = pytest.mark.openfoam

END, HOLD, OUTPUT = 1.5, 0.05, 0.01


def _settling_cloud(concurrent):
    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    data["particles"]["bodies"] = clouds.cloud_bodies(6, 3)
    data["time"].update(end=END, output_interval=OUTPUT, until_rest=True, rest_hold=HOLD)
    data["coupled"]["concurrent"] = concurrent
    data["run"] = {"checkpoint_interval": 0.5}
    return scene_from_dict(data, SCENES / "coupled_cloud_slice.toml")


@pytest.mark.parametrize("concurrent", [False, True], ids=["serial", "concurrent"])
def test_a_coupled_run_until_rest_stops_once_the_deposit_is_at_rest(
    tmp_path, concurrent, solver_built
):
    from coupling.runs.checkpoint import load_checkpoint
    from coupling.runs.coupled_driver import CoupledRun

    out = tmp_path / "run"
    run = CoupledRun(_settling_cloud(concurrent), out, vtk=False)
    run.run()
    assert run.solver.returncode == 0
    marker = json.loads((out / "gravelfoam-run.json").read_text())
    assert marker["status"] == "finished"
    since, stop = marker["at_rest"]["at_rest_since"], marker["at_rest"]["stopped_at"]
    assert stop < END - 0.5, "6 small spheres settle through 14 cm of water well within 1 s"
    assert stop - since == pytest.approx(HOLD, abs=OUTPUT + 1e-9)

    frames = read_particle_file(out / "particles.h5")
    assert frames.time[-1] == pytest.approx(stop)
    _, e_rest = rest_threshold(frames.mass, 0.005, 9.81)
    ke = np.array([kinetic_energy(frames.mass, v) for v in frames.velocity])
    k_since = int(np.argmin(np.abs(frames.time - since)))
    assert (ke[k_since:] < e_rest).all() and ke[k_since - 1] >= e_rest
    assert frames.position[-1, :, 2].max() < 0.01, "every sphere is on the floor"

    # the final checkpoint is the stop's, with the solver's time folder of that step
    meta = load_checkpoint(out / "checkpoint.npz")["meta"]
    n_stop = round(stop / run.dt_macro)
    assert meta["macro_step"] == n_stop
    assert (out / "fluid" / meta["fluid_time"] / "uniform" / "demExchange").is_file()
    assert float(meta["fluid_time"]) == pytest.approx(stop)
    summary = json.loads((out / "timings.json").read_text())
    assert summary["n_macro_steps"] == n_stop

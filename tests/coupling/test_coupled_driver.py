"""The coupled CFD-DEM driver against the real demInterFoam (small cases, seconds each).

* a 1 mm sphere settling at Re ~ 1 in a closed box of viscous liquid, cells 20 d (unresolved),
  reaches the Schiller-Naumann terminal velocity within 3 %;
* a seeded cloud of spheres falling through a free surface in a periodic slice: the fluid's
  reaction equals minus the particles' drag in every macro step (recomputed here from the
  messages sent), particles.h5 and the fluid time folders are written, the solver exits 0
  after "stop";
* an exception in the middle of a run stops the solver (no orphan process), and a solver
  killed from outside is reported as a FoamAppError naming demInterFoam, the signal and
  its log (the fault cases with resume are in tests/reliability/test_coupled_faults.py).
"""

from __future__ import annotations

import importlib.util
import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import load_scene, scene_from_dict

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parents[1] / "coupling" / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)


def _cloud_scene(n=24, seed=7, **time):
    """The slice scene with a seeded, non-overlapping cloud of 5 mm spheres."""
    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    data["particles"]["bodies"] = clouds.cloud_bodies(n, seed)
    data["time"].update(time)
    return scene_from_dict(data, SCENES / "coupled_cloud_slice.toml")


def _group_alive(pid):
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.openfoam
def test_single_sphere_reaches_schiller_naumann_terminal_velocity(tmp_path, solver_built):
    from coupling.physics.checks import terminal_velocity
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    scene = load_scene(SCENES / "coupled_settling_sphere.toml")
    fp = scene.fluid_properties
    d = float(scene.particles.diameter[0])
    w = terminal_velocity(d, scene.material.density, fp.density, fp.viscosity)
    re = fp.density * d * w / fp.viscosity
    assert 0.8 < re < 1.2
    # closed form check of the balance the test relies on (Schiller-Naumann at this Re)
    weight = (scene.material.density - fp.density) * 9.81 * np.pi / 6 * d**3
    drag = 3 * np.pi * fp.viscosity * d * w * (1 + 0.15 * re**0.687)
    assert abs(weight - drag) < 1e-9 * weight

    run = CoupledRun(scene, tmp_path / "run")
    h5 = run.run()
    particles = read_particle_file(h5)
    vz = particles.velocity[:, 0, 2]
    # tau_p = 4.5 ms: after 0.04 s (9 tau_p) the sphere is at its terminal velocity
    late = particles.time >= 0.04
    assert late.sum() >= 3
    np.testing.assert_allclose(-vz[late], w, rtol=0.03)
    assert np.abs(-vz[late] / w - 1).max() < 0.01  # measured: 0.013 %
    summary = json.loads((tmp_path / "run" / "timings.json").read_text())
    assert summary["newton3_max_rel_error"] < 1e-6
    assert summary["dem_steps_per_macro"] * summary["n_macro_steps"] > 1000
    # the solver's CPU time is measured (it ran the whole loop) and gives the coupling loss;
    # their sizes are bench numbers, not asserted: on a loaded machine the serial solver gets
    # less than its core (the old bounds, CPU > 0.2 loop and loss < 0.8, depended on that)
    t = summary["totals"]
    assert 0.0 < t["fluid_cpu_s"] < t["loop_s"]  # one serial process within the loop
    loss = 1.0 - (t["dem_s"] + t["fluid_cpu_s"]) / t["loop_s"]
    assert summary["coupling_loss"] == pytest.approx(loss, abs=1e-12)
    assert 0.0 <= summary["coupling_loss"] < 1.0  # DEM and solver take turns in a serial run


@pytest.mark.openfoam
@pytest.mark.parametrize(
    ("viscosity", "re_range", "end", "late"),
    [(0.5, (1e-3, 1e-2), 0.12, 0.04), (3e-3, (25.0, 45.0), 0.25, 0.15)],
    ids=["stokes", "re30"],
)
def test_single_sphere_terminal_velocity_at_low_and_intermediate_re(
    tmp_path, solver_built, viscosity, re_range, end, late
):
    """The same 1 mm sphere in liquids of 0.5 Pa s (Re = 0.003: Stokes) and 3 mPa s (Re = 34:
    Schiller-Naumann's correction +55 %), cells 20 d, released from rest; ``late`` is over
    7 response times (with the added mass) after the release."""
    from coupling.physics.checks import terminal_velocity
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    data = tomllib.loads((SCENES / "coupled_settling_sphere.toml").read_text())
    data["fluid_properties"]["viscosity"] = viscosity
    data["time"].update(end=end, output_interval=0.01)
    scene = scene_from_dict(data, SCENES / "coupled_settling_sphere.toml")
    fp = scene.fluid_properties
    d = float(scene.particles.diameter[0])
    w = terminal_velocity(d, scene.material.density, fp.density, fp.viscosity)
    re = fp.density * d * w / fp.viscosity
    assert re_range[0] < re < re_range[1]
    stokes = (scene.material.density - fp.density) * 9.81 * d * d / (18.0 * fp.viscosity)
    h5 = CoupledRun(scene, tmp_path / "run", vtk=False).run()
    p = read_particle_file(h5)
    sel = p.time >= late
    assert sel.sum() >= 5
    speed = -p.velocity[sel, 0, 2]
    assert np.abs(speed / w - 1.0).max() < 0.03
    if re < 0.1:  # Schiller-Naumann is Stokes there
        assert np.abs(speed / stokes - 1.0).max() < 0.03
    else:  # far from Stokes: the test tells the drag laws apart
        assert w < 0.7 * stokes


@pytest.mark.openfoam
def test_cloud_newton_third_law_outputs_and_clean_stop(tmp_path, solver_built, monkeypatch):
    import coupling.runs.coupled_driver as drv
    from coupling.foam.case import time_directories
    from coupling.foam.exchange import ExchangeChannel
    from dem.output import read_particle_file

    sent = []
    seen_u = {}
    real_read = ExchangeChannel.read_step
    real_exchange = drv.momentum_exchange

    def read_step(self, step, timeout, peer=None):
        header, fields = real_read(self, step, timeout, peer)
        if self.folder.name == "to_dem":
            seen_u[step] = fields["U"].copy()
        return header, fields

    def momentum_exchange(cell_map, beta, velocity, cell_volume):
        ksl, us = real_exchange(cell_map, beta, velocity, cell_volume)
        sent.append((cell_map, beta.copy(), velocity.copy(), cell_volume, ksl, us))
        return ksl, us

    monkeypatch.setattr(ExchangeChannel, "read_step", read_step)
    monkeypatch.setattr(drv, "momentum_exchange", momentum_exchange)

    scene = _cloud_scene()
    run = drv.CoupledRun(scene, tmp_path / "run")
    h5 = run.run()
    assert len(sent) == run.n_macro == 50
    moving = 0
    for n, (cmap, beta, v, vol, ksl, us) in enumerate(sent):
        u = seen_u[n]
        reaction = ((ksl * vol)[:, None] * (us - u)).sum(axis=0)
        drag = (beta[:, None] * (cmap.gather(u) - v)).sum(axis=0)
        if np.linalg.norm(drag) > 1e-6:
            moving += 1
        np.testing.assert_allclose(reaction, -drag, rtol=1e-6, atol=1e-9 * np.abs(drag).max())
    assert moving > 40  # the spheres that reached the water feel a drag in most steps

    particles = read_particle_file(h5)
    np.testing.assert_allclose(particles.time, np.arange(6) * 0.01, atol=1e-12)
    z = particles.position[:, :, 2]
    assert (z[-1] < z[0]).all()  # all fell
    times = [t for t, _ in time_directories(tmp_path / "run" / "fluid")]
    np.testing.assert_allclose(times, np.arange(6) * 0.01, atol=1e-9)
    log = (tmp_path / "run" / "fluid" / "log.demInterFoam").read_text()
    assert "Exchange: stop received at step 50" in log
    assert run.solver.returncode == 0
    assert not _group_alive(run.solver.pid)

    summary = json.loads((tmp_path / "run" / "timings.json").read_text())
    per = summary["per_macro_step"]
    assert set(per) >= {"dem_s", "fluid_wait_s", "exchange_io_s", "mapping_s"}
    # the split is consistent (its size is a bench number, not a test: it depends on the load)
    tot = summary["totals"]
    step_wall = tot["dem_s"] + tot["fluid_wait_s"] + tot["exchange_io_s"] + tot["mapping_s"]
    overhead = (tot["exchange_io_s"] + tot["mapping_s"]) / step_wall
    assert 0.0 < summary["overhead_fraction"] < 1.0
    assert summary["overhead_fraction"] == pytest.approx(overhead, rel=1e-12)
    marker = json.loads((tmp_path / "run" / "gravelfoam-run.json").read_text())
    assert marker["status"] == "finished" and "overhead_fraction" in marker
    # the water the spheres entered moves (two-way coupling), the air above stays light
    u = seen_u[max(seen_u)]
    assert np.abs(u).max() > 1e-4


@pytest.mark.openfoam
def test_exception_mid_run_stops_the_solver(tmp_path, solver_built, monkeypatch):
    import coupling.runs.coupled_driver as drv

    real = drv.CoupledRun._macro_step

    def failing(self, n, *args):
        if n == 3:
            raise RuntimeError("injected failure at macro step 3")
        return real(self, n, *args)

    monkeypatch.setattr(drv.CoupledRun, "_macro_step", failing)
    run = drv.CoupledRun(_cloud_scene(n=4), tmp_path / "run")
    with pytest.raises(RuntimeError, match="injected failure"):
        run.run()
    assert run.solver.returncode is not None
    assert not _group_alive(run.solver.pid)
    marker = json.loads((tmp_path / "run" / "gravelfoam-run.json").read_text())
    assert marker["status"] == "failed"


@pytest.mark.openfoam
def test_solver_killed_from_outside_is_reported(tmp_path, solver_built, monkeypatch):
    import signal

    import coupling.runs.coupled_driver as drv
    from coupling.foam.errors import ExchangePeerDied, FoamAppError

    real = drv.CoupledRun._macro_step

    def kill_then_step(self, n, sim, vf, ends, solver):
        if n == 2:
            os.killpg(solver.pid, signal.SIGKILL)
            solver._proc.wait()
        return real(self, n, sim, vf, ends, solver)

    monkeypatch.setattr(drv.CoupledRun, "_macro_step", kill_then_step)
    run = drv.CoupledRun(_cloud_scene(n=4), tmp_path / "run", exchange_timeout=30)
    with pytest.raises(FoamAppError) as info:
        run.run()
    text = str(info.value)
    assert text.startswith("demInterFoam: was killed by SIGKILL (status -9) while the DEM ")
    assert "exchange step 3" in text and "--- last lines of log.demInterFoam ---" in text
    assert isinstance(info.value.__cause__, ExchangePeerDied)
    assert info.value.returncode == -9
    assert not _group_alive(run.solver.pid)

"""Concurrent (pipelined) coupling, ``coupled.concurrent = true``, against the real solver.

In a concurrent run the DEM sends the particle fields of t_n as soon as it reaches t_n (Ksl
from the drag coefficients of the step before), before it reads the fluid's fields of t_n, so
demInterFoam and the DEM work on the same macro step at once and the fluid finds its next
message waiting. The tests check
that this is what happens (the order of the messages and the DEM steps), that Newton's third
law holds for what is sent, that the trajectory stays close to the serial run's (the fluid
sees the particles one macro step late), that a single sphere still reaches the
Schiller-Naumann terminal velocity, and that an interrupted concurrent run resumes bit for
bit. Resolved mode refuses it (the config error is in tests/reliability/test_bad_scene.py).
"""

from __future__ import annotations

import json
import os
import signal
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import load_scene, scene_from_dict
from dem.output import read_particle_file

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"

pytestmark = pytest.mark.openfoam


def _cloud(concurrent, n=6, seed=11, checkpoint=0.0):
    """The cloud slice with ``n`` 5 mm spheres on a seeded jittered grid 1-1.5 cm above the
    free surface (0.14 m), 60 ms: they fall into the water."""
    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    rng = np.random.default_rng(seed)
    grid = np.array([(x, y) for x in (0.05, 0.1, 0.15) for y in (0.03, 0.07)])[:n]
    pos = np.column_stack([grid + rng.uniform(-0.005, 0.005, grid.shape), np.full(n, 0.15)])
    pos[:, 2] += rng.uniform(0.0, 0.005, n)
    data["particles"]["bodies"] = [
        {"position": [float(v) for v in p], "diameter": 0.005} for p in pos
    ]
    data["time"].update(end=0.06, output_interval=0.005)
    data["coupled"]["concurrent"] = concurrent
    data["run"] = {"checkpoint_interval": checkpoint}
    return scene_from_dict(data, SCENES / "coupled_cloud_slice.toml")


def _record_order(monkeypatch):
    """Log ("send", n) for each exchange message to the fluid and ("dem", t) per DEM call."""
    from coupling.foam.exchange import ExchangeChannel
    from dem.simulation import Simulation

    events = []
    real_write, real_step = ExchangeChannel.write_step, Simulation.step
    real_read = ExchangeChannel.read_step

    def write_step(self, step, t, fields, **kw):
        if self.folder.name == "to_fluid" and kw.get("command") is None:
            events.append(("send", step))
        return real_write(self, step, t, fields, **kw)

    def read_step(self, step, *args, **kw):
        if self.folder.name == "to_dem":
            events.append(("read", step))
        return real_read(self, step, *args, **kw)

    def step(self, n=1):
        events.append(("dem", self.time))
        return real_step(self, n)

    monkeypatch.setattr(ExchangeChannel, "write_step", write_step)
    monkeypatch.setattr(ExchangeChannel, "read_step", read_step)
    monkeypatch.setattr(Simulation, "step", step)
    return events


@pytest.fixture(scope="module")
def serial_cloud(tmp_path_factory, solver_built):
    from coupling.runs.coupled_driver import CoupledRun

    out = tmp_path_factory.mktemp("serial") / "run"
    CoupledRun(_cloud(False), out, vtk=False).run()
    return read_particle_file(out / "particles.h5")


def test_concurrent_run_sends_before_the_dem_advances(tmp_path, monkeypatch, serial_cloud):
    from coupling.runs.coupled_driver import CoupledRun

    events = _record_order(monkeypatch)
    run = CoupledRun(_cloud(True), tmp_path / "run", vtk=False)
    h5 = run.run()
    dt_macro = run.dt_macro
    # each message n goes out while the DEM is still at t_n: before its steps of macro step n
    sends = [i for i, e in enumerate(events) if e[0] == "send"]
    assert len(sends) == run.n_macro == 60
    for n, i in enumerate(sends):
        assert events[i] == ("send", n)
        nxt = next(e for e in events[i + 1 :] if e[0] == "dem")
        assert nxt[1] == pytest.approx(n * dt_macro, abs=1e-12)
        # message n (n >= 1) goes out as soon as the DEM reaches t_n, before the fluid's
        # fields of t_n are read: the fluid never waits for the mapping
        if n >= 1:
            assert i < events.index(("read", n)), n
            assert events[i - 1][0] == "dem"
    summary = json.loads((tmp_path / "run" / "timings.json").read_text())
    assert summary["newton3_max_rel_error"] < 1e-6
    # close to the serial run: the one-step lag changes the settling by little
    conc = read_particle_file(h5)
    assert np.array_equal(conc.time, serial_cloud.time)
    drop = serial_cloud.position[0, :, 2] - serial_cloud.position[-1, :, 2]
    assert drop.min() > 0.01  # they fell through the surface into the water
    diff = np.abs(conc.position - serial_cloud.position).max()
    assert 0.0 < diff < 1e-3 * drop.max()  # measured: 1e-5 of the drop


def test_serial_run_sends_after_the_dem_advanced(tmp_path, monkeypatch, solver_built):
    from coupling.runs.coupled_driver import CoupledRun

    events = _record_order(monkeypatch)
    run = CoupledRun(_cloud(False), tmp_path / "run", vtk=False)
    run.run()
    sends = [i for i, e in enumerate(events) if e[0] == "send"]
    for n, i in enumerate(sends):
        prev = events[i - 1]  # the last DEM step of macro step n
        assert prev[0] == "dem" and prev[1] == pytest.approx((n + 1) * run.dt_macro - run.dt)


def test_concurrent_single_sphere_reaches_terminal_velocity(tmp_path, solver_built):
    from coupling.physics.checks import terminal_velocity
    from coupling.runs.coupled_driver import CoupledRun
    from coupling.scene.toml_write import dumps_toml

    data = tomllib.loads((SCENES / "coupled_settling_sphere.toml").read_text())
    data["coupled"]["concurrent"] = True
    path = tmp_path / "scene.toml"
    path.write_text(dumps_toml(data))
    scene = load_scene(path)
    fp = scene.fluid_properties
    d = float(scene.particles.diameter[0])
    w = terminal_velocity(d, scene.material.density, fp.density, fp.viscosity)
    h5 = CoupledRun(scene, tmp_path / "run", vtk=False).run()
    p = read_particle_file(h5)
    late = p.time >= 0.04
    assert late.sum() >= 3
    assert np.abs(-p.velocity[late, 0, 2] / w - 1.0).max() < 0.03


def test_interrupted_concurrent_run_resumes_bit_for_bit(tmp_path, solver_built):
    import coupling.runs.coupled_driver as drv
    from coupling.runs.dem_driver import RunInterrupted

    scene = _cloud(True, checkpoint=0.01)
    ref_out = tmp_path / "reference"
    drv.CoupledRun(scene, ref_out, vtk=False).run()
    ref = read_particle_file(ref_out / "particles.h5")

    out = tmp_path / "out"
    real = drv.CoupledRun._macro_step

    def ctrl_c(self, n, *args):
        if n == 13:
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, n, *args)

    run = drv.CoupledRun(scene, out, vtk=False)
    drv.CoupledRun._macro_step = ctrl_c
    try:
        with pytest.raises(RunInterrupted):
            run.run()
    finally:
        drv.CoupledRun._macro_step = real
    resumed = drv.CoupledRun(scene, out, resume=True, vtk=False)
    resumed.run()
    assert resumed.first_step == 14
    got = read_particle_file(out / "particles.h5")
    assert np.array_equal(got.time, ref.time)
    assert np.array_equal(got.position, ref.position)
    assert np.array_equal(got.velocity, ref.velocity)

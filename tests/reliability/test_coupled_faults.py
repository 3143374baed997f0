"""Coupled runs (demInterFoam + DEM) keep what they computed.

* a run stopped by SIGINT (in the process, and Ctrl-C to the command line) stops the solver
  cleanly (exit 0 after "stop", its time folder written), writes a final checkpoint, and
  ``--resume`` continues the *same* trajectory: particle positions and velocities of every
  later frame, and the fluid fields of the last time folder, equal the uninterrupted run's;
* the solver killed with SIGKILL mid-run: an error naming demInterFoam, the signal and its
  log tail (exit status 5 on the command line), the last checkpoint kept, no process left,
  and ``--resume`` (from the run folder alone) gives the uninterrupted run again;
* the solver diverging: a speed above ``run.max_speed`` produced by the real solver (a
  Courant explosion forced by a huge momentum source in one cell), a NaN in a received field
  (p), and a NaN inside the solver (it traps the floating-point exception and dies): each is
  caught at the first bad exchange step, naming the step, time, field and cell, with the
  frames and checkpoint before it kept;
* ``run.stop_on_leave = "remove"`` in a coupled run: a body leaving the fluid domain is
  removed, the run goes on, and the solid volume sent to the fluid stays that of the bodies
  in the domain (the void-fraction map is not broken).

Scene: ``scenes/examples/coupled_cloud_slice.toml`` (a periodic 0.2 x 0.1 x 0.2 m slice, 500
cells of 2 cm, free surface at 0.14 m) with six 5 mm spheres, 30 macro steps of 1 ms, a frame
every 5 ms and a checkpoint every 10 ms: a few seconds per run.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.runs.checkpoint import CHECKPOINT, load_checkpoint
from coupling.scene.schema import load_scene
from coupling.scene.toml_write import dumps_toml
from dem.output import read_particle_file

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes" / "examples"

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parents[1] / "coupling" / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)
MARKER = "gravelfoam-run.json"

pytestmark = pytest.mark.openfoam


def write_scene(folder: Path, n=6, seed=7, bodies=None, **run) -> Path:
    """The cloud slice with ``n`` seeded 5 mm spheres, 30 ms, as a scene file in ``folder``."""
    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    if bodies is None:
        bodies = clouds.cloud_bodies(n, seed, (0.03, 0.01, 0.10), (0.17, 0.09, 0.16))
    data["particles"]["bodies"] = bodies
    data["time"].update(end=0.03, output_interval=0.005)
    data["run"] = {"checkpoint_interval": 0.01, **run}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scene.toml"
    path.write_text(dumps_toml(data))
    return path


def _coupled(scene_path, out, **kwargs):
    from coupling.runs.coupled_driver import CoupledRun

    kwargs.setdefault("vtk", False)
    return CoupledRun(load_scene(scene_path), out, **kwargs)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, solver_built):
    """The uninterrupted run: (run folder, particle file)."""
    root = tmp_path_factory.mktemp("coupled_reference")
    out = root / "out"
    _coupled(write_scene(root), out).run()
    return out, read_particle_file(out / "particles.h5")


def _assert_same_run(out, reference):
    """Every frame and the last fluid fields equal the reference run's (bit for bit)."""
    from coupling.foam.fields import read_internal_field

    ref_out, ref = reference
    run = read_particle_file(out / "particles.h5")
    assert np.array_equal(run.time, ref.time)
    # measured: identical to the last bit (the restart reads binary fields and restores
    # the solver's exact time and time step); the bound is what "to round-off" would allow
    assert np.abs(run.position - ref.position).max() <= 1e-12
    assert np.array_equal(run.position, ref.position)
    assert np.array_equal(run.velocity, ref.velocity)
    assert np.array_equal(run.quaternion, ref.quaternion)
    for name in ("U", "p_rgh", "alpha.water", "alphaSolid"):
        a = read_internal_field(out / "fluid" / "0.03" / name)
        b = read_internal_field(ref_out / "fluid" / "0.03" / name)
        assert np.array_equal(a, b), name
    assert np.abs(read_internal_field(out / "fluid" / "0.03" / "U")).max() > 1e-5  # it moved


def _solver_pids(case_dir: Path) -> list[int]:
    """Live demInterFoam processes working on ``case_dir`` (from /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and any(a.endswith(b"demInterFoam") for a in argv[:1]):
            if str(case_dir.resolve()).encode() in argv:
                pids.append(int(entry.name))
    return pids


def _group_alive(pgid):
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


# --------------------------------------------------------------------------- SIGINT


def test_sigint_stops_solver_writes_checkpoint_and_resume_is_the_same_run(tmp_path, reference):
    import coupling.runs.coupled_driver as drv
    from coupling.runs.dem_driver import RunInterrupted

    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    real = drv.CoupledRun._macro_step

    def ctrl_c(self, n, *args):
        if n == 13:  # arrives while the DEM works on step 13: the run stops before step 14
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, n, *args)

    run = _coupled(scene, out)
    drv.CoupledRun._macro_step = ctrl_c
    try:
        with pytest.raises(RunInterrupted) as info:
            run.run()
    finally:
        drv.CoupledRun._macro_step = real
    assert info.value.exit_code == 130
    assert "macro step 14" in str(info.value) and "--resume" in str(info.value)
    assert run.solver.returncode == 0  # it got "stop", wrote its time folder and exited
    assert not _group_alive(run.solver.pid) and not _solver_pids(out / "fluid")
    assert json.loads((out / MARKER).read_text())["status"] == "interrupted"
    meta = load_checkpoint(out / CHECKPOINT)["meta"]
    assert meta["macro_step"] == 14 and meta["fluid_time"] == "0.014"
    state = (out / "fluid" / "0.014" / "uniform" / "demExchange").read_text()
    assert "step            14;" in state
    log = (out / "fluid" / "log.demInterFoam").read_text()
    assert "Exchange: stop received at step 14" in log
    assert read_particle_file(out / "particles.h5").time[-1] == pytest.approx(0.01)

    resumed = _coupled(scene, out, resume=True)
    resumed.run()
    assert resumed.first_step == 14 and len(resumed.history) == 16
    assert (
        "Exchange: restart at step 14, time 0.014"
        in (out / "fluid" / "log.demInterFoam").read_text()
    )
    assert json.loads((out / MARKER).read_text())["status"] == "finished"
    _assert_same_run(out, reference)


def test_ctrl_c_on_the_command_line_then_resume_the_folder(tmp_path, reference, cli, wait_for_file):
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    wait_for_file(out / CHECKPOINT, proc)  # the checkpoint at 10 ms: the run is under way
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "SIGINT" in err and "--resume" in err and "Traceback" not in err
    assert not _group_alive(proc.pid) and not _solver_pids(out / "fluid")
    meta = load_checkpoint(out / CHECKPOINT)["meta"]
    assert meta["macro_step"] >= 10

    resumed = cli("run", out, "--resume")  # the run folder alone is enough
    _, err = resumed.communicate(timeout=180)
    assert resumed.returncode == 0, err
    assert f"macro step {meta['macro_step']}" in err
    _assert_same_run(out, reference)


# --------------------------------------------------------------------------- solver killed


def test_solver_killed_is_reported_with_its_log_and_resume_is_the_same_run(
    tmp_path, reference, cli, wait_for_file
):
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    wait_for_file(out / CHECKPOINT, proc)
    pids = _solver_pids(out / "fluid")
    assert len(pids) == 1
    os.kill(pids[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 5, err
    assert "fluid solver fault: demInterFoam: was killed by SIGKILL" in err
    assert "--- last lines of log.demInterFoam ---" in err and "Time = " in err
    assert "last checkpoint (macro step 10" in err and "--resume" in err
    assert "Traceback" not in err
    assert not _group_alive(proc.pid) and not _solver_pids(out / "fluid")
    assert json.loads((out / MARKER).read_text())["status"] == "failed"
    assert load_checkpoint(out / CHECKPOINT)["meta"]["macro_step"] == 10
    killed = read_particle_file(out / "particles.h5")
    assert killed.time[-1] >= 0.01 and np.all(np.isfinite(killed.position))

    resumed = cli("run", out, "--resume")
    _, err = resumed.communicate(timeout=180)
    assert resumed.returncode == 0, err
    _assert_same_run(out, reference)
    assert not list((out / "fluid" / "exchange" / "to_fluid").iterdir())


# --------------------------------------------------------------------------- divergence


def test_courant_explosion_in_the_solver_stops_at_the_first_bad_step(tmp_path, monkeypatch):
    import coupling.runs.coupled_driver as drv
    from coupling.foam.fields import read_internal_field

    real = drv.momentum_exchange
    calls = []

    def blow_up(cell_map, beta, velocity, cell_volume):
        ksl, us = real(cell_map, beta, velocity, cell_volume)
        calls.append(1)
        if len(calls) == 5:  # the message of step 4: drive one cell's water at 500 m/s
            ksl[123] = 1e6
            us[123] = (500.0, 0.0, 0.0)
        return ksl, us

    monkeypatch.setattr(drv, "momentum_exchange", blow_up)
    out = tmp_path / "out"
    run = _coupled(write_scene(tmp_path), out)
    with pytest.raises(drv.FluidDiverged) as info:
        run.run()
    err = info.value
    assert (err.step, err.field) == (5, "U") and err.time == pytest.approx(0.005)
    assert "at exchange step 5, t = 0.005 s" in str(err)
    assert "above run.max_speed = 50 m/s" in str(err) and f"in cell {err.cell}" in str(err)
    # the bad cell is the forced one or its neighbour (cells 2 cm, x fastest)
    assert abs(err.cell - 123) in (0, 1, 10, 50)
    assert len(run.history) == 5  # the DEM never used the fields of step 5
    u = read_internal_field(out / "fluid" / "0.005" / "U")  # the diverged fields, kept
    assert np.sqrt((u**2).sum(axis=1)).max() > 50.0
    frames = read_particle_file(out / "particles.h5")
    assert frames.time[-1] == pytest.approx(0.005) and np.all(np.isfinite(frames.position))
    assert run.solver.returncode == 0 and not _group_alive(run.solver.pid)
    assert json.loads((out / MARKER).read_text())["status"] == "failed"


def test_nan_in_a_received_field_names_step_field_and_cell(tmp_path, monkeypatch, reference):
    import coupling.runs.coupled_driver as drv
    from coupling.foam.exchange import ExchangeChannel

    real = ExchangeChannel.read_step

    def poisoned(self, step, timeout, peer=None):
        header, fields = real(self, step, timeout, peer)
        if self.folder.name == "to_dem" and step == 12:
            fields["p"][200] = np.nan
        return header, fields

    monkeypatch.setattr(ExchangeChannel, "read_step", poisoned)
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    run = _coupled(scene, out)
    with pytest.raises(drv.FluidDiverged) as info:
        run.run()
    err = info.value
    assert (err.step, err.field, err.cell) == (12, "p", 200)
    assert "p = nan (1 cells not finite) in cell 200" in str(err)
    assert "centre 0.01, 0.01, 0.09 m" in str(err)  # cell 200 = (0, 0, 4) of 10 x 5 x 10
    assert "last checkpoint (macro step 10" in str(err)
    assert len(run.history) == 12 and not _group_alive(run.solver.pid)
    monkeypatch.undo()
    _coupled(scene, out, resume=True).run()
    _assert_same_run(out, reference)


def test_nan_inside_the_solver_is_a_clear_error(tmp_path, monkeypatch):
    import coupling.runs.coupled_driver as drv
    from coupling.foam.errors import FoamAppError

    real = drv.momentum_exchange
    calls = []

    def nan_source(cell_map, beta, velocity, cell_volume):
        ksl, us = real(cell_map, beta, velocity, cell_volume)
        calls.append(1)
        if len(calls) == 3:
            ksl[123] = np.nan
        return ksl, us

    monkeypatch.setattr(drv, "momentum_exchange", nan_source)
    out = tmp_path / "out"
    run = _coupled(write_scene(tmp_path), out)
    with pytest.raises(FoamAppError) as info:
        run.run()
    text = str(info.value)
    # OpenFOAM traps the invalid operation (trapFpe) and dies with a stack trace
    assert text.startswith("demInterFoam: was killed by SIGFPE")
    assert "exchange step 3" in text and "sigFpe" in text
    assert "no checkpoint was written" in text
    assert not _group_alive(run.solver.pid) and not _solver_pids(out / "fluid")


# --------------------------------------------------------------------------- leaving bodies


def test_remove_on_leave_keeps_the_void_fraction_of_the_bodies_in_the_domain(
    tmp_path, monkeypatch, solver_built
):
    from coupling.foam.exchange import ExchangeChannel

    bodies = [
        {"position": [0.1, 0.05, 0.12], "diameter": 0.005},
        # flies out through the end at x = 0.2 (no DEM wall there) in ~10 ms
        {"position": [0.17, 0.05, 0.15], "diameter": 0.005, "velocity": [4.0, 0.0, 0.0]},
        {"position": [0.05, 0.05, 0.13], "diameter": 0.005},
    ]
    sent = {}
    real = ExchangeChannel.write_step

    def record(self, step, time, fields, end_time=None, command="advance", write=False):
        if self.folder.name == "to_fluid" and "alphaSolid" in fields:
            sent[step] = float(fields["alphaSolid"].sum() * 0.02**3)
        return real(self, step, time, fields, end_time, command, write)

    monkeypatch.setattr(ExchangeChannel, "write_step", record)
    out = tmp_path / "out"
    run = _coupled(write_scene(tmp_path, bodies=bodies, stop_on_leave="remove"), out)
    run.run()
    frames = read_particle_file(out / "particles.h5")
    t_r = frames.removed_at[1]
    assert 0.005 < t_r < 0.02 and np.isnan(frames.removed_at[[0, 2]]).all()
    gone = frames.time >= t_r
    assert np.isnan(frames.position[gone, 1]).all()
    assert np.isfinite(frames.position[~gone, 1]).all()
    assert np.isfinite(frames.position[:, [0, 2]]).all()
    log = (out / "run.log").read_text()
    assert f"body 1 left the domain at t = {t_r:.6g} s, position (0.2" in log
    v = np.pi / 6 * 0.005**3
    step_out = round(t_r / 1e-3) - 1  # the macro step that ended at t_r
    # the message of step n holds the bodies at t_{n+1}: three bodies before, two after
    assert sent[step_out] == pytest.approx(2 * v, rel=1e-6)
    assert sent[len(sent) - 1] == pytest.approx(2 * v, rel=1e-6)
    summary = json.loads((out / "timings.json").read_text())
    assert summary["newton3_max_rel_error"] < 1e-6


def test_a_resumed_resolved_run_is_the_straight_run(tmp_path, solver_built):
    """Resolved mode keeps the rigid velocities sent one and two exchanges ago; the checkpoint
    carries them (before, the resumed run's positions were off by 5.5e-6 m 0.02 s later)."""
    import coupling.runs.coupled_driver as drv
    from coupling.runs.dem_driver import RunInterrupted
    from coupling.scene.schema import scene_from_dict

    path = ROOT / "scenes" / "examples" / "resolved_settling_sphere.toml"
    data = tomllib.loads(path.read_text())
    data["domain"]["upper"] = [0.04, 0.04, 0.06]
    data["particles"]["bodies"] = [{"position": [0.02, 0.02, 0.045], "diameter": 0.01}]
    data["time"].update(end=0.06, output_interval=0.02)
    data["fluid_properties"].update(water_level=0.06)
    data["coupled"].update(cell_size=0.0025)
    data["run"] = {"checkpoint_interval": 0.02}
    scene = scene_from_dict(data, path)
    drv.CoupledRun(scene, tmp_path / "straight", vtk=False).run()
    real = drv.CoupledRun._macro_step

    def ctrl_c(self, n, *args):
        if n == 10:
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, n, *args)

    drv.CoupledRun._macro_step = ctrl_c
    try:
        with pytest.raises(RunInterrupted):
            drv.CoupledRun(scene, tmp_path / "resumed", vtk=False).run()
    finally:
        drv.CoupledRun._macro_step = real
    meta = load_checkpoint(tmp_path / "resumed" / CHECKPOINT)["meta"]
    assert len(meta["resolved_history"]["targets"]) == 2
    drv.CoupledRun(scene, tmp_path / "resumed", vtk=False, resume=True).run()
    a = read_particle_file(tmp_path / "straight" / "particles.h5")
    b = read_particle_file(tmp_path / "resumed" / "particles.h5")
    assert np.array_equal(a.time, b.time)
    assert np.array_equal(a.position, b.position), np.abs(a.position - b.position).max()
    assert np.array_equal(a.velocity, b.velocity)

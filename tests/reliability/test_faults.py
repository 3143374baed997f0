"""Faults lose nothing: checkpoint/restart is exact, and SIGINT, SIGKILL, a DEM fault and a full
disk each leave readable files and a run that can go on.

Scenes are small (a dozen bodies, E = 5e6 Pa, a few thousand steps); the runs that are killed
go through the real command line in a subprocess.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from coupling.runs.checkpoint import (
    CHECKPOINT,
    PREVIOUS,
    CheckpointError,
    bodies_from_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    restore_simulation,
    save_checkpoint,
)
from coupling.runs.dem_driver import DemRun
from coupling.scene.schema import load_scene
from coupling.scene.toml_write import dumps_toml
from dem.output import read_particle_file
from dem.simulation import ParticleFault

ROOT = Path(__file__).resolve().parents[2]
MARKER = "gravelfoam-run.json"


def _bodies(nx=4, nz=3, d=0.04, shapes=("sphere", "gravel1")):
    """A loose stack of bodies on a grid (spacing 1.1 d), shapes alternating."""
    out = []
    i = 0
    for iz in range(nz):
        for ix in range(nx):
            x = 0.04 + 1.1 * d * ix + (0.01 if iz % 2 else 0.0)
            out.append(
                {
                    "position": [x, 0.1, 0.025 + 1.1 * d * iz],
                    "diameter": d,
                    "shape": shapes[i % len(shapes)],
                    "velocity": [0.3 * ((i % 3) - 1), 0.0, 0.0],
                }
            )
            i += 1
    return out


BASE = {
    "name": "faults",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.6, 0.2, 0.4]},
    "material": {"youngs_modulus": 5e6, "friction": 0.5},
    "walls": [
        {"name": "floor", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
        {"name": "back", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [1.0, 0.0, 0.0]},
        # closed box: a body leaving the domain would stop the run (run.stop_on_leave)
        {"name": "end", "kind": "plane", "point": [0.6, 0.0, 0.0], "normal": [-1.0, 0.0, 0.0]},
        {"name": "left", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 1.0, 0.0]},
        {"name": "right", "kind": "plane", "point": [0.0, 0.2, 0.0], "normal": [0.0, -1.0, 0.0]},
        {
            "name": "gate",
            "kind": "rectangle",
            "origin": [0.3, 0.0, 0.0],
            "edge_u": [0.0, 0.2, 0.0],
            "edge_v": [0.0, 0.0, 0.4],
            "remove_at": 0.05,
        },
    ],
    "particles": {"source": "explicit", "bodies": _bodies()},
    "neighbours": {"sort_every": 1},
    "time": {"end": 0.2, "output_interval": 0.02},
    "run": {"checkpoint_interval": 0.04},
}


def write_scene(folder: Path, edits: dict | None = None, name: str = "scene.toml") -> Path:
    """Write BASE with top-level sections updated by ``edits`` ({section: {key: value}})."""
    data = copy.deepcopy(BASE)
    for key, value in (edits or {}).items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(dumps_toml(data))
    return path


def _sim(scene_path):
    run = DemRun(load_scene(scene_path), scene_path.parent / "unused", vtk=False)
    (bodies, spheres), _ = run._bodies()
    return run, run.simulation(bodies, spheres)


def _group_gone(pgid):
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


# --------------------------------------------------------------------------- checkpoint/restart


def test_restored_run_continues_the_same_trajectory_bit_for_bit(tmp_path):
    scene = write_scene(tmp_path)
    _, ref = _sim(scene)
    n = 300
    ref.step(2 * n)

    _, first = _sim(scene)
    first.step(n)
    ck = save_checkpoint(first, tmp_path, meta={"note": "half way"})
    data = load_checkpoint(ck)
    # the state is not trivial: sorted bodies, springs in the list and on walls, gate open
    assert not np.array_equal(data["body_body_id"], np.arange(first.bodies.n))
    assert np.count_nonzero(data["nl_hist"]) > 0
    assert np.count_nonzero(data["wall_hist"]) > 0
    assert int(data["nl_n_builds"]) > 1
    assert data["meta"]["note"] == "half way"

    _, fresh = _sim(scene)  # a fresh simulation of the same scene, then the checkpoint
    meta = restore_simulation(fresh, data)
    assert meta["format_version"] == 1
    assert fresh.time == first.time and fresh.n_steps == n
    fresh.step(n)

    assert fresh.n_steps == ref.n_steps == 2 * n
    assert fresh.neighbours.n_builds == ref.neighbours.n_builds
    a, b = ref.snapshot(), fresh.snapshot()
    for key in a:
        assert np.max(np.abs(a[key] - b[key])) <= 1e-12, key
        assert np.array_equal(a[key], b[key]), key  # in fact bit for bit
    assert np.array_equal(ref.neighbours.hist, fresh.neighbours.hist)


def test_a_simulation_can_be_built_from_the_checkpoint_alone(tmp_path):
    scene = write_scene(tmp_path)
    run, sim = _sim(scene)
    sim.step(200)
    data = load_checkpoint(save_checkpoint(sim, tmp_path))
    rebuilt = run.simulation(*bodies_from_checkpoint(data))
    restore_simulation(rebuilt, data)
    sim.step(100)
    rebuilt.step(100)
    assert np.array_equal(sim.snapshot()["position"], rebuilt.snapshot()["position"])


def test_checkpoint_keeps_the_previous_one_and_falls_back_to_it(tmp_path):
    scene = write_scene(tmp_path)
    _, sim = _sim(scene)
    sim.step(10)
    save_checkpoint(sim, tmp_path)
    sim.step(10)
    save_checkpoint(sim, tmp_path)
    assert int(load_checkpoint(tmp_path / PREVIOUS)["n_steps"]) == 10
    path, data = latest_checkpoint(tmp_path)
    assert path.name == CHECKPOINT and int(data["n_steps"]) == 20
    # a torn newest file (as a crash on a non-atomic copy would leave) -> the previous one
    raw = (tmp_path / CHECKPOINT).read_bytes()
    (tmp_path / CHECKPOINT).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        load_checkpoint(tmp_path / CHECKPOINT)
    path, data = latest_checkpoint(tmp_path)
    assert path.name == PREVIOUS and int(data["n_steps"]) == 10
    (tmp_path / PREVIOUS).unlink()
    assert latest_checkpoint(tmp_path) is None


def test_checkpoint_of_another_scene_is_refused(tmp_path):
    scene = write_scene(tmp_path)
    _, sim = _sim(scene)
    data = load_checkpoint(save_checkpoint(sim, tmp_path))
    other = write_scene(tmp_path / "b", {"particles": {"bodies": _bodies(nx=3)}})
    _, sim_b = _sim(other)
    with pytest.raises(CheckpointError, match="number of bodies 12 in the checkpoint, 9 here"):
        restore_simulation(sim_b, data)


def test_a_failed_checkpoint_write_leaves_the_old_one(tmp_path, monkeypatch):
    scene = write_scene(tmp_path)
    _, sim = _sim(scene)
    sim.step(5)
    save_checkpoint(sim, tmp_path)
    before = (tmp_path / CHECKPOINT).read_bytes()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", full)
    sim.step(5)
    with pytest.raises(OSError) as info:
        save_checkpoint(sim, tmp_path)
    assert info.value.errno == errno.ENOSPC
    assert (tmp_path / CHECKPOINT).read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT, "scene.toml"]


# --------------------------------------------------------------------------- the driver


def _long_scene(folder, **run):
    """~4000 steps with a checkpoint every 0.1 s; long enough to be killed half way."""
    edits = {"time": {"end": 1.0, "output_interval": 0.05}, "run": {"checkpoint_interval": 0.1}}
    edits["run"].update(run)
    return write_scene(folder, edits)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """The uninterrupted run of the long scene."""
    root = tmp_path_factory.mktemp("reference")
    scene = _long_scene(root)
    DemRun(load_scene(scene), root / "out", vtk=False).run()
    return read_particle_file(root / "out" / "particles.h5")


def _assert_same_run(run, ref):
    assert np.array_equal(run.time, ref.time)
    assert np.array_equal(run.position, ref.position)
    assert np.array_equal(run.quaternion, ref.quaternion)
    assert np.array_equal(run.velocity, ref.velocity)


def test_sigkill_then_resume_gives_the_uninterrupted_run(
    tmp_path, reference_run, cli, wait_for_file
):
    scene = _long_scene(tmp_path)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    wait_for_file(out / CHECKPOINT, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    killed = read_particle_file(out / "particles.h5")  # readable after the kill
    assert 1 <= killed.n_frames < reference_run.n_frames
    assert np.all(np.isfinite(killed.position))
    assert json.loads((out / MARKER).read_text())["status"] == "running"

    refused = cli("run", scene, "--out", out)  # neither --resume nor --overwrite
    _, err = refused.communicate(timeout=60)
    assert refused.returncode == 2 and "--resume" in err and "--overwrite" in err

    resumed = cli("run", scene, "--out", out, "--resume")
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    assert "resuming from checkpoint" in err
    _assert_same_run(read_particle_file(out / "particles.h5"), reference_run)
    assert json.loads((out / MARKER).read_text())["status"] == "finished"


def test_sigint_stops_cleanly_with_a_checkpoint_and_exit_130(
    tmp_path, reference_run, cli, wait_for_file
):
    scene = _long_scene(tmp_path)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    wait_for_file(out / CHECKPOINT, proc)
    first = load_checkpoint(out / CHECKPOINT)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "SIGINT" in err and "--resume" in err and "Traceback" not in err
    assert _group_gone(proc.pid), "a process of the run outlived it"
    marker = json.loads((out / MARKER).read_text())
    assert marker["status"] == "interrupted"
    final = load_checkpoint(out / CHECKPOINT)
    assert int(final["n_steps"]) > int(first["n_steps"])  # the stop wrote a fresh checkpoint
    stopped = read_particle_file(out / "particles.h5")
    assert stopped.time[-1] <= float(final["time"])

    resumed = cli("run", scene, "--out", out, "--resume")
    _, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    _assert_same_run(read_particle_file(out / "particles.h5"), reference_run)


def test_resume_without_a_checkpoint_is_refused(tmp_path, cli):
    scene = write_scene(tmp_path, {"run": {"checkpoint_interval": 0.0}})
    out = tmp_path / "out"
    DemRun(load_scene(scene), out, vtk=False).run()
    proc = cli("run", scene, "--out", out, "--resume")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "holds no complete checkpoint" in err and "checkpoint_interval" in err


def test_resume_with_another_scene_is_refused(tmp_path, cli):
    scene = write_scene(tmp_path)
    out = tmp_path / "out"
    DemRun(load_scene(scene), out, vtk=False).run()
    other = write_scene(tmp_path, {"material": {"friction": 0.3}}, name="other.toml")
    proc = cli("run", other, "--out", out, "--resume")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "written for another scene" in err


# --------------------------------------------------------------------------- DEM faults


def _unsafe_scene(folder):
    """Two bodies driven into each other with a step 40 times the safe one."""
    bodies = [
        {"position": [0.2, 0.1, 0.2], "diameter": 0.04, "velocity": [2.0, 0.0, 0.0]},
        {"position": [0.245, 0.1, 0.2], "diameter": 0.04, "velocity": [-2.0, 0.0, 0.0]},
    ]
    edits = {
        "particles": {"bodies": bodies},
        "time": {"dt": 0.01, "allow_unsafe_dt": True, "end": 0.2, "output_interval": 0.01},
        "run": {"max_speed": 20.0, "checkpoint_interval": 0.0},
        "gravity": [0.0, 0.0, 0.0],
    }
    return write_scene(folder, edits)


def test_unsafe_dt_faults_at_the_first_bad_step(tmp_path):
    scene = _unsafe_scene(tmp_path)
    run, sim = _sim(scene)
    first_bad = None
    for k in range(1, 200):
        try:
            sim.step(1)
        except ParticleFault:
            first_bad = k
            break
        speeds = np.linalg.norm(sim.bodies.velocity, axis=1)
        assert np.all(speeds <= 20.0)  # the check passed for a reason
    assert first_bad is not None
    out = tmp_path / "out"
    with pytest.raises(ParticleFault) as info:
        DemRun(load_scene(scene), out, vtk=False).run()
    fault = info.value
    assert fault.step == first_bad
    assert fault.body_id in (0, 1)
    assert f"body {fault.body_id}" in str(fault) and "position" in str(fault)
    assert "bound 20.0 m/s" in str(fault)
    saved = read_particle_file(out / "particles.h5")
    assert saved.n_frames == first_bad  # frames 0 .. first_bad - 1, one per step
    assert np.all(np.isfinite(saved.position)) and np.all(np.isfinite(saved.velocity))
    assert json.loads((out / MARKER).read_text())["status"] == "failed"


def test_dem_fault_through_thecli(tmp_path, cli):
    scene = _unsafe_scene(tmp_path)
    proc = cli("run", scene, "--out", tmp_path / "out")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 3, err
    assert "DEM fault: body" in err and "velocity" in err and "Traceback" not in err
    marker = json.loads((tmp_path / "out" / MARKER).read_text())
    assert marker["status"] == "failed" and "has speed" in marker["error"]


def test_nan_state_names_the_body_in_user_order(tmp_path):
    # six bodies apart, listed right to left: the first spatial sort reverses them
    bodies = [
        {"position": [0.5 - 0.08 * i, 0.1, 0.2], "diameter": 0.04, "velocity": [0.3, 0.0, 0.0]}
        for i in range(6)
    ]
    scene = write_scene(tmp_path, {"particles": {"bodies": bodies}, "gravity": [0, 0, 0]})
    _, sim = _sim(scene)
    sim.step(100)
    assert np.array_equal(sim.bodies.body_id, np.arange(6)[::-1])
    k = 1  # internal index 1 holds the user's body 4
    sim.bodies.velocity[k, 2] = np.nan
    with pytest.raises(ParticleFault, match=r"body 4 has speed inf m/s .* at step 101") as info:
        sim.step(1)
    assert info.value.body_id == 4 and info.value.step == 101


# --------------------------------------------------------------------------- full disk


def _mount_tmpfs(path: Path, size: str):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    path.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip()}")


def test_full_disk_stops_with_a_clear_message_and_resumes(tmp_path, reference_run, cli):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "2M")
    try:
        scene = _long_scene(tmp_path)
        out = disk / "out"
        filler = disk / "filler"
        filler.write_bytes(b"\0" * (2 * 1024 * 1024 - 160 * 1024))  # ~160 kB left
        proc = cli("run", scene, "--out", out)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 4, err
        assert "No space left on device" in err and "--resume" in err
        assert "Traceback" not in err
        kept = read_particle_file(out / "particles.h5")
        assert kept.n_frames >= 1 and np.all(np.isfinite(kept.position))
        found = latest_checkpoint(out)
        assert found is not None
        assert not list(out.glob(".*.tmp")), "a temporary file was left behind"

        filler.unlink()
        resumed = cli("run", scene, "--out", out, "--resume")
        _, err = resumed.communicate(timeout=120)
        assert resumed.returncode == 0, err
        _assert_same_run(read_particle_file(out / "particles.h5"), reference_run)
    finally:
        subprocess.run(["umount", str(disk)], check=False)

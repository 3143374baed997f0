"""``run.stop_on_leave = "remove"``: bodies leaving the domain are deleted, the run goes on.

A box open at its far end (x = 0.6 m): ten gravel clumps and spheres rest on the floor, two
are thrown out through the open end. Checked: each leaving body is logged with its id,
position and time; ``particles.h5`` keeps all twelve bodies, with ``/bodies/removed_at`` and
NaN rows from the removal on; the post-processing reader and the ParaView export leave the
removed bodies out; a run stopped after a removal resumes to the same frames; the contact
history of the bodies left survives a removal; if every body leaves, the run stops.
"""

from __future__ import annotations

import copy
import os
import re
import signal

import numpy as np
import pytest

from coupling.runs.checkpoint import load_checkpoint
from coupling.runs.dem_driver import DemRun, DomainLeft, RunInterrupted
from coupling.scene.schema import load_scene
from coupling.scene.toml_write import dumps_toml
from dem.particle_file import read_particle_file


def _bodies():
    out = []
    for i in range(10):  # two layers on the floor, near the closed end
        x = 0.05 + 0.045 * (i % 5)
        z = 0.021 + 0.042 * (i // 5)
        out.append(
            {"position": [x, 0.1, z], "diameter": 0.04, "shape": ("sphere", "gravel1")[i % 2]}
        )
    # thrown out of the open end; body 11 a bit later than body 10
    out.append({"position": [0.5, 0.1, 0.1], "diameter": 0.04, "velocity": [3.0, 0.0, 0.0]})
    out.append({"position": [0.4, 0.1, 0.2], "diameter": 0.04, "velocity": [2.5, 0.0, 0.0]})
    return out


SCENE = {
    "name": "leave",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.6, 0.2, 0.4]},
    "material": {"youngs_modulus": 5e6, "friction": 0.5},
    "walls": [
        {"name": "floor", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]},
        {"name": "back", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [1.0, 0.0, 0.0]},
        {"name": "left", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 1.0, 0.0]},
        {"name": "right", "kind": "plane", "point": [0.0, 0.2, 0.0], "normal": [0.0, -1.0, 0.0]},
    ],
    "particles": {"source": "explicit", "bodies": _bodies()},
    "neighbours": {"sort_every": 1},
    "time": {"end": 0.3, "output_interval": 0.02},
    "run": {"checkpoint_interval": 0.04, "stop_on_leave": "remove"},
}


def write_scene(folder, edits=None):
    data = copy.deepcopy(SCENE)
    for key, value in (edits or {}).items():
        data[key].update(value)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scene.toml"
    path.write_text(dumps_toml(data))
    return path


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """The uninterrupted run with ParaView files: (run folder, its stderr)."""
    root = tmp_path_factory.mktemp("leave")
    out = root / "out"
    run = DemRun(load_scene(write_scene(root)), out, vtk=True)
    lines = []
    run.log = lines.append
    run.run()
    return out, lines


def test_leaving_bodies_are_removed_logged_and_nan_in_the_file(straight):
    out, lines = straight
    f = read_particle_file(out / "particles.h5")
    assert f.n_bodies == 12 and f.n_frames == 16
    removed = f.removed_at
    assert np.isnan(removed[:10]).all()
    # body 10 starts 0.1 m from the end at 3 m/s and goes once 0.04 m past it (the margin):
    # ~0.047 s, seen at the next frame; body 11 ~0.1 m further back at 2.5 m/s
    assert removed[10] == f.time[3] and removed[11] == f.time[5]
    assert f.time[3] == pytest.approx(0.06, abs=3e-4)
    for k, t in enumerate(f.time):
        gone = removed <= t
        assert np.isnan(f.position[k][gone]).all() and np.isnan(f.velocity[k][gone]).all()
        assert np.isfinite(f.position[k][~gone]).all()
        assert np.array_equal(f.present(k), ~gone)
    # the frame before the removal shows the body out of the domain
    k = int(np.searchsorted(f.time, removed[10])) - 1
    assert f.position[k, 10, 0] > 0.6
    found = [s for s in lines if s.startswith("body 10 left the domain")]
    assert len(found) == 1
    x = float(re.search(r"position \(([0-9.]+),", found[0]).group(1))
    assert x > 0.64 and f"at t = {removed[10]:.6g} s" in found[0]
    assert any(s.startswith(f"body 11 left the domain at t = {removed[11]:.6g} s") for s in lines)
    assert "10 of 12 bodies remain in the run" in lines
    # the bodies left carry on in the box
    assert (f.position[-1, :10, 0] < 0.6).all() and (f.position[-1, :10, 2] > 0.0).all()


def test_readers_and_paraview_leave_removed_bodies_out(straight):
    from postprocess.runfile import RunFile

    out, _ = straight
    with RunFile(out / "particles.h5") as run:
        assert np.isnan(run.removed_at[:10]).all() and run.removed_at[10] == run.time[3]
        first, last = run.frame(0), run.frame(-1)
        assert first.present.all() and last.present.sum() == 10
        spheres_first = run.member_spheres(first)
        spheres_last = run.member_spheres(last)
        assert set(np.unique(spheres_last.body)) == set(range(10))
        assert np.isfinite(spheres_last.centres).all()
        n_gone = sum(len(run.shapes[run.shape_names[run.shape_index[b]]][1]) for b in (10, 11))
        assert spheres_first.radii.size - spheres_last.radii.size == n_gone
    vtp = sorted((out / "vtk").glob("particles_*.vtp"))
    points = [int(re.search(r'NumberOfPoints="(\d+)"', p.read_text()).group(1)) for p in vtp]
    assert points[0] - points[-1] == n_gone


def test_resume_after_a_removal_gives_the_same_frames(tmp_path, straight, monkeypatch):
    scene = load_scene(write_scene(tmp_path))
    out = tmp_path / "out"
    real = DemRun._advance

    def ctrl_c(self, sim, t_next, fluid):
        if sim.time > 0.13:  # both bodies are gone
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, sim, t_next, fluid)

    monkeypatch.setattr(DemRun, "_advance", ctrl_c)
    with pytest.raises(RunInterrupted):
        DemRun(scene, out, vtk=False).run()
    monkeypatch.undo()
    data = load_checkpoint(out / "checkpoint.npz")
    assert data["body_position"].shape[0] == 10  # the state of ten bodies ...
    assert np.isfinite(data["removed_at"][10:]).all()  # ... and who left when
    DemRun(scene, out, vtk=False, resume=True).run()
    a = read_particle_file(out / "particles.h5")
    b = read_particle_file(straight[0] / "particles.h5")
    assert np.array_equal(a.time, b.time)
    assert np.array_equal(a.removed_at, b.removed_at, equal_nan=True)
    for name in ("position", "velocity", "quaternion", "angular_velocity"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name


def test_removal_keeps_the_contact_history_of_the_others(tmp_path):
    run = DemRun(load_scene(write_scene(tmp_path)), tmp_path / "unused", vtk=False)
    sim = run.simulation(*run._bodies()[0])
    sim.step(400)  # the layers are in contact, springs loaded

    def springs(sim):
        nl, s, b = sim.neighbours, sim.spheres, sim.bodies
        rows = np.repeat(np.arange(s.n), np.diff(nl.row_start))
        orig = sim.original_ids(b.body_id)  # internal body -> original id
        out = {}
        for i, j, h in zip(rows, nl.neighbours, nl.hist, strict=True):
            if np.any(h):
                key = (int(orig[s.body[i]]), int(orig[s.body[j]]))
                out.setdefault(key, []).append(tuple(h))
        return {k: sorted(v) for k, v in out.items()}

    before = springs(sim)
    assert len(before) >= 5
    keep = sim.remove_bodies([3, 11])  # a body in the pile and the flying one
    assert keep.sum() == 10 and sim.bodies.n == 10 and sim.n_original == 12
    assert np.array_equal(np.sort(sim.bodies.body_id), np.arange(10))
    assert np.array_equal(sim.original_ids(), [0, 1, 2, 4, 5, 6, 7, 8, 9, 10])
    after = springs(sim)
    assert after == {k: v for k, v in before.items() if 3 not in k and 11 not in k}
    snap = sim.snapshot()
    assert np.isnan(snap["position"][[3, 11]]).all()
    assert np.isfinite(snap["position"][[0, 1, 2, 4, 10]]).all()
    assert sim.removed_at[3] == sim.time and np.isnan(sim.removed_at[0])
    sim.step(200)  # and the rest steps on
    assert np.isfinite(sim.bodies.position).all()


def test_run_stops_when_every_body_left(tmp_path):
    bodies = [{"position": [0.5, 0.1, 0.1], "diameter": 0.04, "velocity": [3.0, 0.0, 0.0]}]
    scene = load_scene(write_scene(tmp_path, {"particles": {"bodies": bodies}}))
    with pytest.raises(
        DomainLeft, match=r"all bodies left the domain by t = 0\.060\d* s \(first ids \[0\]\)"
    ):
        DemRun(scene, tmp_path / "out", vtk=False).run()

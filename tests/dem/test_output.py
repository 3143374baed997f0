"""Tests of the particle run file (HDF5), its kill safety and resume, and the ParaView export."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from dem.output import PvdCollection, export_paraview, member_spheres, write_vtp
from dem.particle_file import (
    FORMAT_VERSION,
    ParticleFileBusyError,
    ParticleFileWriter,
    read_particle_file,
)

REPO = Path(__file__).resolve().parents[2]

SHAPES = {
    "sphere": (np.zeros((1, 3)), np.array([0.5])),
    "rod": (np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]]), np.array([0.35, 0.35])),
    "tri": (
        np.array([[0.2, 0.1, 0.0], [-0.1, 0.2, 0.05], [0.0, -0.2, -0.1]]),
        np.array([0.3, 0.32, 0.28]),
    ),
}


def _unit_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _random_run(seed, n_bodies, n_frames):
    rng = np.random.default_rng(seed)
    static = dict(
        diameter=rng.uniform(0.02, 0.06, n_bodies),
        mass=rng.uniform(0.01, 0.3, n_bodies),
        shape_index=rng.integers(0, len(SHAPES), n_bodies),
        shapes=SHAPES,
    )
    frames = [
        dict(
            time=0.01 * (i + 1) + rng.uniform(0, 1e-3),
            position=rng.normal(size=(n_bodies, 3)),
            velocity=rng.normal(size=(n_bodies, 3)),
            quaternion=_unit_quaternions(rng, n_bodies),
            angular_velocity=rng.normal(size=(n_bodies, 3)),
        )
        for i in range(n_frames)
    ]
    return static, frames


def _write(path, static, frames, attrs=None, resume=False):
    attrs = {"scene": '{"name": "test"}'} if attrs is None else attrs
    with ParticleFileWriter(path, **static, attrs=attrs, resume=resume) as w:
        for fr in frames:
            w.append(**fr)
        return w.n_frames


def test_round_trip_is_bit_for_bit(tmp_path):
    static, frames = _random_run(seed=1, n_bodies=11, n_frames=6)
    path = tmp_path / "run.h5"
    assert _write(path, static, frames, attrs={"scene": "a = 1", "dt": 1.6e-4, "seed": 7}) == 6
    run = read_particle_file(path)
    assert run.n_frames == 6 and run.n_bodies == 11
    np.testing.assert_array_equal(run.time, [fr["time"] for fr in frames])
    for name in ("position", "velocity", "quaternion", "angular_velocity"):
        expected = np.stack([fr[name] for fr in frames])
        got = getattr(run, name)
        assert got.dtype == np.float64
        assert np.array_equal(got, expected), name  # exact, not approximate
    for name in ("diameter", "mass", "shape_index"):
        np.testing.assert_array_equal(getattr(run, name), static[name])
    assert run.shape_names == ["sphere", "rod", "tri"]
    for name, (off, rad) in SHAPES.items():
        np.testing.assert_array_equal(run.shapes[name][0], off)
        np.testing.assert_array_equal(run.shapes[name][1], rad)
    assert run.attrs["scene"] == "a = 1" and run.attrs["dt"] == 1.6e-4 and run.attrs["seed"] == 7
    assert run.attrs["format_version"] == FORMAT_VERSION
    assert run.attrs["created_by"].startswith("gravelfoam")
    fr = run.frame(-2)
    assert fr.index == 4 and fr.time == frames[4]["time"]
    np.testing.assert_array_equal(fr.quaternion, frames[4]["quaternion"])
    with pytest.raises(IndexError):
        run.frame(6)


def test_layout_units_and_chunking(tmp_path):
    static, frames = _random_run(seed=2, n_bodies=5, n_frames=3)
    path = tmp_path / "run.h5"
    _write(path, static, frames)
    units = {
        "time": "s",
        "bodies/position": "m",
        "bodies/velocity": "m/s",
        "bodies/quaternion": "1",
        "bodies/angular_velocity": "rad/s",
        "bodies/diameter": "m",
        "bodies/mass": "kg",
        "bodies/shape": "1",
        "shapes/names": "1",
    }
    with h5py.File(path, "r") as f:
        for name, unit in units.items():
            assert f[name].attrs["units"] == unit, name
        for name, k in [("position", 3), ("velocity", 3), ("quaternion", 4)]:
            ds = f["bodies"][name]
            assert ds.shape == (3, 5, k) and ds.maxshape == (None, 5, k)
            assert ds.chunks == (1, 5, k) and ds.dtype == np.float64
        assert f["time"].maxshape == (None,) and f["time"].chunks == (1,)
        assert [s.decode() for s in f["shapes/names"][()]] == list(SHAPES)
        assert h5py.check_string_dtype(f["shapes/names"].dtype).length is None
        assert np.issubdtype(f["bodies/shape"].dtype, np.integer)
        for name in SHAPES:
            assert f[f"shapes/{name}/sphere_offsets"].attrs["units"] == "1"
            assert f[f"shapes/{name}/sphere_radii"].shape == (len(SHAPES[name][1]),)
        assert set(f.attrs) >= {"scene", "format_version", "created_by"}


def test_reader_sees_frames_while_writer_is_open(tmp_path):
    static, frames = _random_run(seed=3, n_bodies=4, n_frames=3)
    path = tmp_path / "live.h5"
    with ParticleFileWriter(path, **static, attrs={"scene": "x"}) as w:
        w.append(**frames[0])
        w.append(**frames[1])
        run = read_particle_file(path)
        assert run.n_frames == 2
        np.testing.assert_array_equal(run.position[1], frames[1]["position"])
        w.append(**frames[2])
        assert read_particle_file(path).n_frames == 3


def test_second_writer_on_a_live_file_is_refused(tmp_path):
    static, frames = _random_run(seed=8, n_bodies=3, n_frames=2)
    path = tmp_path / "busy.h5"
    with ParticleFileWriter(path, **static, attrs={"scene": "x"}) as w:
        w.append(**frames[0])
        for resume in (True, False):
            with pytest.raises(ParticleFileBusyError):
                ParticleFileWriter(path, **static, attrs={"scene": "x"}, resume=resume)
        w.append(**frames[1])
    assert read_particle_file(path).n_frames == 2
    assert sorted(os.listdir(tmp_path)) == ["busy.h5"]  # lock file removed on close


def test_append_rejects_bad_input(tmp_path):
    static, frames = _random_run(seed=4, n_bodies=3, n_frames=2)
    with ParticleFileWriter(tmp_path / "r.h5", **static, attrs={"scene": "x"}) as w:
        w.append(**frames[0])
        with pytest.raises(ValueError, match="after the last"):
            w.append(**frames[0])
        with pytest.raises(ValueError, match="position"):
            w.append(**{**frames[1], "position": np.zeros((2, 3))})
        assert w.n_frames == 1
    with pytest.raises(ValueError, match="shape name"):
        ParticleFileWriter(
            tmp_path / "s.h5", **{**static, "shapes": {"../x": SHAPES["sphere"]}}, attrs={}
        )


# A writer in a child process; frame i holds values computable from i, so the parent can check
# every frame exactly after killing it.
_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from dem.particle_file import ParticleFileWriter

    path, n, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    shapes = {"rod": (np.array([[0.3, 0, 0], [-0.3, 0, 0]]), np.array([0.35, 0.35]))}
    base = np.arange(n * 3, dtype=np.float64).reshape(n, 3)

    def frame(i):
        q = np.zeros((n, 4)); q[:, 0] = 1.0; q[:, 1] = i
        return dict(time=0.5 * i, position=base + i, velocity=base - i, quaternion=q,
                    angular_velocity=base * i)

    w = ParticleFileWriter(path, diameter=np.full(n, 0.04), mass=np.full(n, 0.1),
                           shape_index=np.zeros(n, dtype=int), shapes=shapes,
                           attrs={"scene": "kill"})
    for i in range(100000):
        if mode == "partial" and i == 3:
            for ds in w._series.values():  # half of an append: body series one frame ahead
                ds.resize(i + 1, axis=0)
                ds[i] = 99.0
            w._file.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        w.append(**frame(i))
        print(i, flush=True)
    """
)


def _expected_frame(i, n):
    base = np.arange(n * 3, dtype=np.float64).reshape(n, 3)
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    q[:, 1] = i
    return dict(
        time=0.5 * i, position=base + i, velocity=base - i, quaternion=q, angular_velocity=base * i
    )


def _start_child(path, n, mode):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), str(n), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


def _check_complete_frames(path, n, at_least):
    run = read_particle_file(path)
    assert run.n_frames >= at_least
    series = ("position", "velocity", "quaternion", "angular_velocity")
    assert {getattr(run, s).shape[0] for s in series} == {run.n_frames}
    for i in range(run.n_frames):
        exp = _expected_frame(i, n)
        assert run.time[i] == exp["time"]
        for s in series:
            assert np.array_equal(getattr(run, s)[i], exp[s]), (i, s)
    return run


def _resume_and_check(path, n, n_before):
    """Resume the killed file, append one frame, and check the file is clean and consistent."""
    static = dict(
        diameter=np.full(n, 0.04),
        mass=np.full(n, 0.1),
        shape_index=np.zeros(n, dtype=int),
        shapes={"rod": (np.array([[0.3, 0, 0], [-0.3, 0, 0]]), np.array([0.35, 0.35]))},
    )
    with ParticleFileWriter(path, **static, attrs={"scene": "kill"}, resume=True) as w:
        assert w.n_frames == n_before
        w.append(**_expected_frame(n_before, n))
    with h5py.File(path, "r") as f:  # plain (non-SWMR) open works again: flags are clear
        lengths = {
            f[k].shape[0]
            for k in (
                "time",
                "bodies/position",
                "bodies/velocity",
                "bodies/quaternion",
                "bodies/angular_velocity",
            )
        }
        assert lengths == {n_before + 1}
    _check_complete_frames(path, n, n_before + 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sigkill_mid_loop_keeps_every_committed_frame(tmp_path, seed):
    n = 3000  # about 300 kB a frame, so that a kill often lands inside an append
    path = tmp_path / "killed.h5"
    child = _start_child(path, n, "loop")
    rng = np.random.default_rng(seed)
    want = int(rng.integers(3, 10))
    last = -1
    try:
        while last < want:
            line = child.stdout.readline()
            assert line, f"child writer died early: {child.stderr.read()[-2000:]}"
            last = int(line)
        time.sleep(rng.uniform(0.0, 0.01))
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    run = _check_complete_frames(path, n, at_least=last + 1)
    _resume_and_check(path, n, run.n_frames)


def test_sigkill_inside_an_append_trims_the_partial_frame(tmp_path):
    n = 50
    path = tmp_path / "partial.h5"
    child = _start_child(path, n, "partial")
    _, err = child.communicate(timeout=120)
    assert child.returncode == -signal.SIGKILL, err[-2000:]
    with h5py.File(path, "r", swmr=True) as f:  # the raw file holds the partial frame
        assert f["time"].shape[0] == 3 and f["bodies/position"].shape[0] == 4
    run = _check_complete_frames(path, n, at_least=3)
    assert run.n_frames == 3
    _resume_and_check(path, n, 3)


def test_resume_appends_and_checks_static_data(tmp_path):
    static, frames = _random_run(seed=5, n_bodies=6, n_frames=5)
    path = tmp_path / "r.h5"
    _write(path, static, frames[:3])
    assert _write(path, static, frames[3:], resume=True) == 5
    run = read_particle_file(path)
    np.testing.assert_array_equal(run.position, np.stack([fr["position"] for fr in frames]))
    bad_diameter = {**static, "diameter": static["diameter"] * 1.0001}
    with pytest.raises(ValueError, match="diameter"):
        ParticleFileWriter(path, **bad_diameter, attrs={"scene": '{"name": "test"}'}, resume=True)
    with pytest.raises(ValueError, match="scene"):
        ParticleFileWriter(path, **static, attrs={"scene": "other"}, resume=True)
    bad_shape = {**static, "shapes": {**SHAPES, "rod": (SHAPES["rod"][0], np.array([0.3, 0.3]))}}
    with pytest.raises(ValueError, match="rod"):
        ParticleFileWriter(path, **bad_shape, attrs={}, resume=True)
    assert read_particle_file(path).n_frames == 5  # failed resumes changed nothing
    # restart from a checkpoint at the time of frame 2: frames 3 and 4 are dropped
    with ParticleFileWriter(
        path, **static, attrs={}, resume=True, keep_until=frames[2]["time"]
    ) as w:
        assert w.n_frames == 3
        w.append(**{**frames[4], "time": frames[2]["time"] + 1e-3})
    run = read_particle_file(path)
    np.testing.assert_array_equal(
        run.time, [fr["time"] for fr in frames[:3]] + [frames[2]["time"] + 1e-3]
    )
    np.testing.assert_array_equal(run.velocity[3], frames[4]["velocity"])
    # resume of a missing file starts a new one
    assert _write(tmp_path / "new.h5", static, frames[:2], resume=True) == 2


def test_member_spheres_of_rotated_clumps():
    # Body 0: a rod rotated 90 degrees about z; body 1: a sphere; body 2: a three-sphere clump
    # rotated 120 degrees about (1, 1, 1)/sqrt(3), which maps (x, y, z) to (z, x, y).
    shapes = {
        "sphere": (np.zeros((1, 3)), np.array([0.5])),
        "rod": (np.array([[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]]), np.array([0.3, 0.4])),
        "tri": (
            np.array([[0.1, 0.2, 0.3], [0.0, 0.0, -0.2], [-0.3, 0.1, 0.0]]),
            np.array([0.2, 0.25, 0.3]),
        ),
    }
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    position = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [-1.0, 0.5, 0.0]])
    quaternion = np.array([[c, 0.0, 0.0, s], [1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    diameter = np.array([0.04, 0.02, 0.1])
    centres, radii, body = member_spheres(
        position, quaternion, diameter, np.array([1, 0, 2]), shapes
    )
    expected = np.array(
        [
            [1.0, 2.01, 3.0],  # (0.01, 0, 0) turned to (0, 0.01, 0)
            [1.0, 1.99, 3.0],
            [0.0, 0.0, 0.0],
            [-1.0 + 0.03, 0.5 + 0.01, 0.02],  # (0.01, 0.02, 0.03) -> (0.03, 0.01, 0.02)
            [-1.0 - 0.02, 0.5, 0.0],  # (0, 0, -0.02) -> (-0.02, 0, 0)
            [-1.0, 0.5 - 0.03, 0.01],  # (-0.03, 0.01, 0) -> (0, -0.03, 0.01)
        ]
    )
    np.testing.assert_allclose(centres, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(radii, [0.012, 0.016, 0.01, 0.02, 0.025, 0.03], rtol=1e-15)
    np.testing.assert_array_equal(body, [0, 0, 1, 2, 2, 2])


def test_write_vtp_loads_back_with_pyvista(tmp_path):
    pv = pytest.importorskip("pyvista")
    rng = np.random.default_rng(6)
    centres, radii = rng.normal(size=(20, 3)), rng.uniform(0.01, 0.02, 20)
    velocity = rng.normal(size=(20, 3))
    path = tmp_path / "p.vtp"
    write_vtp(path, centres, radii, {"velocity": velocity, "body_id": np.arange(20)})
    mesh = pv.read(path)
    assert mesh.n_points == 20 and mesh.n_verts == 20
    np.testing.assert_array_equal(mesh.points, centres)
    np.testing.assert_array_equal(mesh.point_data["radius"], radii)
    np.testing.assert_array_equal(mesh.point_data["velocity"], velocity)
    np.testing.assert_array_equal(mesh.point_data["body_id"], np.arange(20))
    assert sorted(os.listdir(tmp_path)) == ["p.vtp"]  # no temporary file left behind
    with pytest.raises(ValueError):
        write_vtp(tmp_path / "q.vtp", centres, radii[:-1])


def test_pvd_lists_every_time_in_order(tmp_path):
    pvd = PvdCollection(tmp_path / "c.pvd")
    for t in [0.3, 0.1, 0.2]:
        pvd.add(t, tmp_path / "sub" / f"f{t}.vtp")
    pvd.add(0.2, tmp_path / "sub" / "g.vtp")  # same time again: replaced, not duplicated
    root = ET.parse(tmp_path / "c.pvd").getroot()
    entries = [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]
    assert entries == [(0.1, "sub/f0.1.vtp"), (0.2, "sub/g.vtp"), (0.3, "sub/f0.3.vtp")]
    reopened = PvdCollection(tmp_path / "c.pvd")  # a resumed run keeps the earlier entries
    reopened.add(0.4, tmp_path / "h.vtp")
    assert [t for t, _ in PvdCollection(tmp_path / "c.pvd").entries] == [0.1, 0.2, 0.3, 0.4]


def test_export_paraview_writes_a_frame_per_time(tmp_path):
    pv = pytest.importorskip("pyvista")
    static, frames = _random_run(seed=7, n_bodies=8, n_frames=4)
    path = tmp_path / "run.h5"
    _write(path, static, frames)
    run = read_particle_file(path)
    pvd = export_paraview(run, tmp_path / "vtk")
    root = ET.parse(pvd).getroot()
    times = [float(d.get("timestep")) for d in root.iter("DataSet")]
    assert times == [fr["time"] for fr in frames]
    files = [pvd.parent / d.get("file") for d in root.iter("DataSet")]
    fr = frames[2]
    centres, radii, body = member_spheres(
        fr["position"], fr["quaternion"], static["diameter"], static["shape_index"], SHAPES
    )
    mesh = pv.read(files[2])
    np.testing.assert_array_equal(mesh.points, centres)
    np.testing.assert_array_equal(mesh.point_data["radius"], radii)
    np.testing.assert_array_equal(mesh.point_data["body_id"], body)
    np.testing.assert_array_equal(mesh.point_data["diameter"], static["diameter"][body])
    np.testing.assert_array_equal(mesh.point_data["shape"], static["shape_index"][body])
    # rigid-body velocity at each member sphere centre, v + omega x r
    arm = centres - fr["position"][body]
    v = fr["velocity"][body] + np.cross(fr["angular_velocity"][body], arm)
    np.testing.assert_allclose(mesh.point_data["velocity"], v, rtol=0, atol=1e-14)

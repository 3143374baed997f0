"""A ``particles.h5`` that cannot be read is refused at once; a killed writer's file reads again.

Truncated files made HDF5's SWMR reader retry for minutes (``gravelfoam post`` hung with no
output); foreign and empty files gave tracebacks; a file left by a writer killed with SIGKILL
opened only in SWMR mode. Now ``gravelfoam post`` ends with exit 2 and one line
``gravelfoam: error: <file> ...`` saying what is wrong and writes nothing, and the first
gravelfoam reader of a killed writer's file clears the writer's stale flags, after which plain
h5py reads it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from coupling.runs.cli import main
from dem.h5check import lookup3, read_superblock
from dem.particle_file import ParticleFileWriter, read_particle_file
from postprocess.runfile import RunFile

ROOT = Path(__file__).resolve().parents[2]
SERIES = ("position", "velocity", "quaternion", "angular_velocity")
SHAPES = {"sphere": (np.zeros((1, 3)), np.array([0.5]))}


def _static(n):
    return dict(
        diameter=np.full(n, 0.01),
        mass=np.full(n, 1e-3),
        shape_index=np.zeros(n, dtype=int),
        shapes=SHAPES,
    )


def _frame(i, n):
    base = np.arange(3 * n, dtype=np.float64).reshape(n, 3)
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    return dict(
        time=0.01 * i, position=base + i, velocity=base - i, quaternion=q, angular_velocity=base
    )


def _write_run(path, n_frames=8, n=300):
    with ParticleFileWriter(path, **_static(n), attrs={"scene": "probe"}) as w:
        for i in range(n_frames):
            w.append(**_frame(i, n))
    return path


def _tree_hash(folder):
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(Path(folder).rglob("*"))
        if p.is_file()
    } | {str(p.relative_to(folder)) + "/": "" for p in Path(folder).rglob("*") if p.is_dir()}


def _post_process(folder, timeout=60):
    """``gravelfoam post FOLDER`` in a child process (a hang shows as TimeoutExpired)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "coupling.runs.cli", "post", str(folder)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )
    return proc.returncode, proc.stderr, time.monotonic() - start


def _assert_refused(code, err, *words):
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("gravelfoam: error: "), err
    for word in words:
        assert word in lines[0], (word, lines[0])


def test_post_refuses_a_truncated_file_at_once(tmp_path):
    full = _write_run(tmp_path / "full.h5")
    size = full.stat().st_size
    for cut in (20, size // 20, size // 2, size - 1):  # inside the superblock ... last byte
        folder = tmp_path / f"cut{cut}"
        folder.mkdir()
        shutil.copyfile(full, folder / "particles.h5")
        os.truncate(folder / "particles.h5", cut)
        before = _tree_hash(folder)
        code, err, seconds = _post_process(folder)
        _assert_refused(code, err, str(folder / "particles.h5"), "truncated")
        assert seconds < 30
        assert _tree_hash(folder) == before  # nothing written, the file untouched


_READ_BOTH = textwrap.dedent(
    """
    import sys
    from dem.particle_file import read_particle_file
    from postprocess.runfile import RunFile
    for path in sys.argv[1:]:
        for reader in (read_particle_file, RunFile):
            try:
                reader(path)
                print("read", path)
            except ValueError as exc:
                print(type(exc).__name__, exc)
    """
)


def test_both_readers_refuse_a_truncated_file_without_hanging(tmp_path):
    full = _write_run(tmp_path / "full.h5")
    paths = []
    for cut in (1000, full.stat().st_size // 3):
        paths.append(tmp_path / f"cut{cut}.h5")
        shutil.copyfile(full, paths[-1])
        os.truncate(paths[-1], cut)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", _READ_BOTH, *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=ROOT,
    )
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0 and len(lines) == 4, proc.stderr[-2000:]
    for line, path in zip(lines, [p for p in paths for _ in range(2)], strict=True):
        assert line.startswith(f"ParticleFileError {path} is truncated: "), line


def _foreign_cases(tmp_path):
    """(file maker, words the message must hold) for files that are not a readable run."""

    def zero_bytes(path):
        path.write_bytes(b"")

    def text(path):
        path.write_text("time,x\n0,1\n")

    def other_hdf5(path):
        with h5py.File(path, "w") as f:
            f["x"] = np.arange(3.0)

    def newer_version(path):
        _write_run(path)
        with h5py.File(path, "r+") as f:
            f.attrs["format_version"] = 2

    def missing_series(path):
        _write_run(path)
        with h5py.File(path, "r+") as f:
            del f["bodies/velocity"]

    def no_frames(path):
        ParticleFileWriter(path, **_static(4), attrs={"scene": "probe"}).close()

    return [
        (zero_bytes, ["is empty (0 bytes)"]),
        (text, ["is not an HDF5 file"]),
        (other_hdf5, ["not a gravelfoam particle run file", "format_version"]),
        (newer_version, ["format_version 2", "reads format_version 1"]),
        (missing_series, ["not a gravelfoam particle run file", "/bodies/velocity"]),
        (no_frames, ["holds no frames"]),
    ]


def test_post_refuses_foreign_and_empty_files_with_exit_2(tmp_path, capsys):
    for k, (make, words) in enumerate(_foreign_cases(tmp_path)):
        folder = tmp_path / f"case{k}"
        folder.mkdir()
        make(folder / "particles.h5")
        before = _tree_hash(folder)
        code = main(["post", str(folder)])
        _assert_refused(code, capsys.readouterr().err, str(folder / "particles.h5"), *words)
        assert _tree_hash(folder) == before, make.__name__


_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from dem.particle_file import ParticleFileWriter

    path, n = sys.argv[1], int(sys.argv[2])
    base = np.arange(3 * n, dtype=np.float64).reshape(n, 3)
    q = np.zeros((n, 4)); q[:, 0] = 1.0
    static = dict(diameter=np.full(n, 0.01), mass=np.full(n, 1e-3),
                  shape_index=np.zeros(n, dtype=int),
                  shapes={"sphere": (np.zeros((1, 3)), np.array([0.5]))})
    w = ParticleFileWriter(path, **static, attrs={"scene": "probe"})
    for i in range(100000):
        w.append(time=0.01 * i, position=base + i, velocity=base - i, quaternion=q,
                 angular_velocity=base)
        print(i, flush=True)
    """
)


def _killed_writer_file(path, n=2000, frames=5):
    """Run a writer in a child, read while it is alive, then SIGKILL it; returns frames read."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path), str(n)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    try:
        last = -1
        while last < frames:
            line = child.stdout.readline()
            assert line, child.stderr.read()[-2000:]
            last = int(line)
        live = read_particle_file(path)  # the project's reader beside a live writer ...
        assert live.n_frames >= frames
        assert int(child.stdout.readline()) == last + 1  # ... which goes on writing
        assert read_superblock(path, strict=False).open_for_writing  # flags left alone
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=30)
    # what a killed writer leaves (rarely, killed between HDF5's writes of the new end-of-file
    # address and of the data reaching it, also shorter than its superblock says)
    with pytest.raises(OSError, match="already open for write|truncated file"):
        h5py.File(path, "r")
    return live.n_frames


def test_a_killed_writers_file_reads_with_plain_h5py_once_gravelfoam_opened_it(tmp_path):
    n = 2000
    path = tmp_path / "particles.h5"
    _killed_writer_file(path, n)
    with h5py.File(path, "r", swmr=True) as f:  # the frames as the killed writer left them
        raw = {name: f[name][()] for name in ["time"] + [f"bodies/{s}" for s in SERIES]}
    with RunFile(path) as run:  # what `gravelfoam post` opens
        n_frames = run.n_frames
        assert n_frames >= 5
        for i in (0, n_frames - 1):
            fr = run.frame(i)
            assert fr.time == _frame(i, n)["time"]
            assert np.array_equal(fr.position, _frame(i, n)["position"])
    with h5py.File(path, "r") as f:  # plain HDF5 reads it now, and the same bytes
        for name, value in raw.items():
            assert np.array_equal(f[name][()], value), name
    run = read_particle_file(path)
    assert run.n_frames == n_frames
    with ParticleFileWriter(path, **_static(n), attrs={"scene": "probe"}, resume=True) as w:
        assert w.n_frames == n_frames
        w.append(**_frame(n_frames, n))
    assert read_particle_file(path).n_frames == n_frames + 1


def _set_stored_end(path, eof):
    """Rewrite the end-of-file address in a version-3 superblock (checksum included)."""
    sb = read_superblock(path, strict=False)
    with open(path, "r+b") as fh:
        block = bytearray(fh.read(sb.length))
        block[sb.eof_at : sb.eof_at + 8] = struct.pack("<Q", eof)
        block[-4:] = struct.pack("<I", lookup3(bytes(block[:-4])))
        fh.seek(0)
        fh.write(block)


def test_the_stale_flags_are_cleared_also_when_data_lie_past_the_stored_end(tmp_path):
    """A writer killed while HDF5 had written a chunk beyond the end-of-file address stored in
    the superblock (seen once in 60 random kills) leaves that chunk outside the file for a
    plain reader: the stored end must become the file's size when the flags are cleared."""
    n = 2000
    path = tmp_path / "particles.h5"
    _killed_writer_file(path, n)
    with h5py.File(path, "r", swmr=True) as f:
        time_values = f["time"][()]
        last_chunk = f["time"].id.get_chunk_info(time_values.shape[0] - 1).byte_offset
    sb = read_superblock(path)
    assert sb.version == 3 and sb.open_for_writing and last_chunk < sb.file_size
    _set_stored_end(path, last_chunk)  # the stored end moved before the last /time chunk
    assert read_superblock(path).eof == last_chunk
    run = read_particle_file(path)
    np.testing.assert_array_equal(run.time, time_values[: run.n_frames])
    sb = read_superblock(path)
    assert not sb.open_for_writing and sb.eof == sb.file_size
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["time"][()], time_values)


def test_a_killed_file_shorter_than_its_superblock_says_is_read_and_resumed_unchanged(tmp_path):
    """A writer killed between HDF5's write of a new end-of-file address and of the data that
    reach it leaves a file shorter than its superblock says, with every committed frame
    inside: it is read (in plain mode, through a patched view of its superblock, changing
    nothing) and resumed; a truncated copy of a killed file, whose frames lie past its end,
    is refused at once."""
    n = 2000
    path = tmp_path / "run" / "particles.h5"
    path.parent.mkdir()
    _killed_writer_file(path, n)
    sb = read_superblock(path, strict=False)
    assert sb.open_for_writing and sb.eof <= sb.file_size
    _set_stored_end(path, sb.file_size + 4096)  # as if a frame's allocation were not written
    truncated = tmp_path / "copy" / "particles.h5"
    truncated.parent.mkdir()
    shutil.copyfile(path, truncated)
    os.truncate(truncated, sb.file_size // 2)
    before = _tree_hash(path.parent)
    run = read_particle_file(path)
    n_frames = run.n_frames
    assert n_frames >= 5 and np.array_equal(run.position[-1], _frame(n_frames - 1, n)["position"])
    with RunFile(path) as again:
        assert again.n_frames == n_frames
    assert _tree_hash(path.parent) == before  # read without any change
    with ParticleFileWriter(path, **_static(n), attrs={"scene": "probe"}, resume=True) as w:
        assert w.n_frames == n_frames
        w.append(**_frame(n_frames, n))
    with h5py.File(path, "r") as f:  # rewritten cleanly
        assert f["time"].shape == (n_frames + 1,)
        np.testing.assert_array_equal(f["bodies/velocity"][-1], _frame(n_frames, n)["velocity"])
    before = _tree_hash(truncated.parent)
    code, err, seconds = _post_process(truncated.parent)
    _assert_refused(code, err, str(truncated), "truncated")
    assert seconds < 30 and _tree_hash(truncated.parent) == before

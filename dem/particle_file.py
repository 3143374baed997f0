"""The particle run file ``particles.h5``: its layout, its writer and its reader, in one place.

Layout (format version 1; every dataset has a ``units`` attribute, ``"1"`` = dimensionless)::

    /time                      (T,)      float64  s
    /bodies/position           (T, N, 3) float64  m        centre of mass
    /bodies/velocity           (T, N, 3) float64  m/s      centre-of-mass velocity
    /bodies/quaternion         (T, N, 4) float64  1        (w, x, y, z), body to world frame
    /bodies/angular_velocity   (T, N, 3) float64  rad/s    world frame
    /bodies/diameter           (N,)      float64  m        volume-equivalent diameter
    /bodies/mass               (N,)      float64  kg
    /bodies/shape              (N,)      int32    1        index into /shapes/names
    /bodies/removed_at         (N,)      float64  s        removal time, NaN = never removed
    /shapes/names              (S,)      variable-length UTF-8 strings
    /shapes/<name>/sphere_offsets (k, 3) float64  1        body frame, divided by the diameter
    /shapes/<name>/sphere_radii   (k,)   float64  1        divided by the diameter
    root attributes: scene (the resolved scene, a JSON/TOML string), format_version (int),
                     created_by (str), plus any attribute the caller adds (the drivers add
                     dt, units and n_bed_bodies: the first n_bed_bodies bodies form a movable bed)

Member sphere ``j`` of a body at ``x`` with orientation ``q`` and diameter ``d`` sits at
``x + R(q) (d * offset_j)`` and has the radius ``d * radius_j``.

All time series are float64 (no float32 anywhere), chunked one frame per chunk and extendable
along T. The file uses the HDF5 1.10 file format (readable by HDF5 1.10 and newer).

Removed bodies (``run.stop_on_leave = "remove"``). The body count N is fixed for the whole
file. A body removed from the simulation at time ``t_r`` keeps its index: ``removed_at[i] =
t_r`` and its rows of every time series are NaN in the frames at and after ``t_r`` (a body
is *present* in frame k iff ``removed_at`` is NaN or ``time[k] < removed_at``; see
:meth:`ParticleRun.present`). ``removed_at`` is rewritten with each frame; files written
before it existed read as "none removed".

Robustness. The file is created complete with its static datasets under a temporary name and
renamed into place (:func:`dem.atomic_write.replace_atomically`), then written in HDF5
single-writer/multiple-reader (SWMR) mode, which keeps the file on disk consistent at every
moment. :meth:`ParticleFileWriter.append` writes the body datasets and flushes, then extends
``/time`` and flushes again: ``/time`` is the commit marker, so a frame counts only once its
``/time`` entry exists. A writer killed with SIGKILL (or a crashed machine whose page cache
reached the disk) leaves a file that opens in SWMR read mode and holds every frame appended
before the last completed flush; body datasets may hold one trailing partial frame, which the
reader ignores and ``resume=True`` trims. A killed file still carries HDF5's "open for
writing" flags, which make plain HDF5 programs refuse it; the first gravelfoam reader that
opens it while no writer is alive clears them in place (:mod:`dem.h5check`), and so does a
resume (or, where that cannot be done, it rewrites the committed frames into a clean file);
after either, any HDF5 program reads it. Readers may open the file while a run is writing it
(SWMR read) and see the frames committed so far. A live writer holds an exclusive lock on the
hidden sidecar ``.<name>.lock`` (removed on close), so a second writer or a resume of a file
still being written fails with :class:`ParticleFileBusyError`. Appends hand the data to the
operating system; they do not ``fsync``.

Reading. :class:`ParticleRun` is the one reader: the DEM side gets it from
:func:`read_particle_file` (no file held open: each read of a time series opens the file
again), post-processing holds it open (``hold_open=True``, what
:class:`postprocess.runfile.RunFile` does). Readers never hang and refuse what they cannot read
with :class:`ParticleFileError` (a ``ValueError``) naming the file and the problem: a file
that is missing, empty (0 bytes), not HDF5, truncated (shorter than its HDF5 superblock says),
damaged, of another layout or ``format_version``, or without a single frame.

This module needs only the standard library, NumPy, h5py, :mod:`dem.h5check` and
:mod:`dem.atomic_write` (no Numba), so that :mod:`postprocess` can read run files without the
DEM engine.
"""

import fcntl
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from dem.atomic_write import replace_atomically
from dem.h5check import (
    ParticleFileError,
    clear_stale_flags,
    open_killed_run_file,
    open_run_file,
    read_superblock,
    writer_lock_path,
)

__all__ = [
    "FORMAT_VERSION",
    "FRAME_DATASETS",
    "SERIES",
    "SHAPE_NAME",
    "ParticleFileBusyError",
    "ParticleFileError",
    "ParticleFileWriter",
    "ParticleFrame",
    "ParticleRun",
    "check_layout",
    "check_particle_file",
    "open_particle_file",
    "read_particle_file",
]

#: The layout version the reader reads and the writer writes.
FORMAT_VERSION = 1
#: The body time series: name (under ``/bodies``) to (components per body, units).
SERIES = {
    "position": (3, "m"),
    "velocity": (3, "m/s"),
    "quaternion": (4, "1"),
    "angular_velocity": (3, "rad/s"),
}
#: The datasets whose first axis counts frames; a frame is committed once all of them hold it.
FRAME_DATASETS = ("time", *(f"bodies/{name}" for name in SERIES))

#: What a shape name (a group under ``/shapes``) must match.
SHAPE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")

_LIBVER = ("v110", "v110")
_READ_ERRORS = (OSError, RuntimeError, KeyError, TypeError, ValueError)


# ---------------------------------------------------------------------- layout checks


def _dataset(f, name):
    obj = f.get(name)
    return obj if isinstance(obj, h5py.Dataset) else None


def _committed_frames(f):
    """Number of complete frames: entries of /time that every body series also holds."""
    return min(f[name].shape[0] for name in FRAME_DATASETS)


def _shape_names(f):
    return [n.decode() if isinstance(n, bytes) else str(n) for n in f["shapes/names"][()]]


def check_layout(f, path, *, need_frames=True):
    """Check that an open file has the particle run layout of :data:`FORMAT_VERSION`.

    Parameters
    ----------
    f : h5py.File
    path : Path
        For the messages.
    need_frames : bool, optional
        Refuse a file with no committed frame.

    Returns
    -------
    int
        Committed frames: entries of ``/time`` that every body series also holds.

    Raises
    ------
    ParticleFileError
        No or another ``format_version``, missing datasets, inconsistent shapes, unreadable
        static data, or no frame.
    """
    foreign = f"{path} is not a gravelfoam particle run file"
    try:
        version = f.attrs.get("format_version")
        if isinstance(version, np.generic):
            version = version.item()
        if version is None:
            raise ParticleFileError(f"{foreign}: it has no format_version attribute")
        if isinstance(version, bool) or not isinstance(version, int):
            raise ParticleFileError(f"{foreign}: format_version is {version!r}, not an integer")
        if version != FORMAT_VERSION:
            raise ParticleFileError(
                f"{path} has format_version {version}; this gravelfoam reads format_version "
                f"{FORMAT_VERSION} only"
            )
        names = ["time", "bodies/diameter", "bodies/mass", "bodies/shape", "shapes/names"]
        names += [f"bodies/{s}" for s in SERIES]
        missing = [f"/{n}" for n in names if _dataset(f, n) is None]
        if missing:
            raise ParticleFileError(f"{foreign}: no dataset {', '.join(missing)}")
        n_bodies = f["bodies/diameter"].shape[0] if f["bodies/diameter"].ndim == 1 else -1
        bad = [f"/{n}" for n in ("time", "shapes/names") if f[n].ndim != 1]
        bad += [f"/bodies/{n}" for n in ("mass", "shape") if f[f"bodies/{n}"].shape != (n_bodies,)]
        bad += [
            f"/bodies/{s}"
            for s, (k, _) in SERIES.items()
            if f[f"bodies/{s}"].ndim != 3 or f[f"bodies/{s}"].shape[1:] != (n_bodies, k)
        ]
        removed = _dataset(f, "bodies/removed_at")
        if removed is not None and removed.shape != (n_bodies,):
            bad.append("/bodies/removed_at")
        if n_bodies < 1 or bad:
            raise ParticleFileError(
                f"{foreign}: shapes of {', '.join(bad) or '/bodies/diameter'} do not fit "
                f"{n_bodies} bodies"
            )
        shapes = _shape_names(f)
        for name in shapes:
            off = _dataset(f, f"shapes/{name}/sphere_offsets")
            rad = _dataset(f, f"shapes/{name}/sphere_radii")
            if off is None or rad is None or off.ndim != 2 or off.shape[1] != 3:
                raise ParticleFileError(f"{foreign}: shape {name!r} has no valid sphere table")
            if rad.shape != (off.shape[0],) or not rad.shape[0]:
                raise ParticleFileError(f"{foreign}: shape {name!r} has no valid sphere table")
        index = f["bodies/shape"][()]
        if not np.issubdtype(index.dtype, np.integer) or (
            index.size and (index.min() < 0 or index.max() >= len(shapes))
        ):
            raise ParticleFileError(
                f"{foreign}: /bodies/shape does not index the {len(shapes)} shapes"
            )
        n = _committed_frames(f)
    except ParticleFileError:
        raise
    except _READ_ERRORS as exc:
        raise ParticleFileError(f"{path} cannot be read: {exc}") from None
    if need_frames and n == 0:
        raise ParticleFileError(
            f"{path} holds no frames (no output time was written: the run stopped before its "
            "first frame, or is just starting)"
        )
    return n


def open_particle_file(path, *, repair=True):
    """Open a run file read-only, checked and without any risk of a hang.

    See :func:`dem.h5check.open_run_file`; the layout is not checked here
    (:func:`check_layout`).

    Parameters
    ----------
    path : str or Path
    repair : bool, optional
        Clear the stale flags of a killed writer. False: change nothing.

    Returns
    -------
    h5py.File
    """
    return open_run_file(path, frame_datasets=FRAME_DATASETS, repair=repair)


# ---------------------------------------------------------------------- writer


def _default_created_by():
    try:
        from importlib.metadata import version

        return f"gravelfoam {version('gravelfoam')}"
    except Exception:  # not installed: still a valid file
        return "gravelfoam"


def _static_arrays(diameter, mass, shape_index, shapes):
    """Validate and normalise the per-body constants and the shape templates."""
    diameter = np.asarray(diameter, dtype=np.float64).reshape(-1)
    n = diameter.shape[0]
    if n == 0:
        raise ValueError("a particle file needs at least one body")
    mass = np.asarray(mass, dtype=np.float64)
    shape_index = np.asarray(shape_index)
    if mass.shape != (n,) or shape_index.shape != (n,):
        raise ValueError(
            f"diameter, mass and shape_index must all be (N,); got {diameter.shape}, "
            f"{mass.shape}, {shape_index.shape}"
        )
    if not np.issubdtype(shape_index.dtype, np.integer):
        raise ValueError(f"shape_index must be integer, got dtype {shape_index.dtype}")
    if not shapes:
        raise ValueError("at least one shape is needed (a sphere is a shape with one sphere)")
    clean = {}
    for name, (off, rad) in shapes.items():
        if not isinstance(name, str) or not SHAPE_NAME.fullmatch(name):
            raise ValueError(f"shape name {name!r} must match {SHAPE_NAME.pattern}")
        off = np.asarray(off, dtype=np.float64)
        rad = np.asarray(rad, dtype=np.float64)
        if off.ndim != 2 or off.shape[1] != 3 or rad.shape != (off.shape[0],) or not rad.size:
            raise ValueError(
                f"shape {name!r}: need sphere_offsets (k, 3) and sphere_radii (k,) with k >= 1, "
                f"got {off.shape} and {rad.shape}"
            )
        clean[name] = (off, rad)
    if shape_index.min() < 0 or shape_index.max() >= len(clean):
        raise ValueError(f"shape_index must lie in [0, {len(clean)}) for the {len(clean)} shapes")
    return diameter, mass, shape_index.astype(np.int32), clean


def _check_attrs(attrs):
    out = {}
    for key, value in (attrs or {}).items():
        if isinstance(value, np.generic):
            value = value.item()
        if not isinstance(key, str) or not isinstance(value, str | int | float):
            raise ValueError(
                f"attribute {key!r}: values must be str, int or float (encode structures as "
                f"JSON), got {type(value).__name__}"
            )
        out[key] = value
    return out


def _read_shapes(f):
    """Shape templates ``{name: (offsets (k, 3), radii (k,))}`` in ``/shapes/names`` order."""
    return {
        n: (
            np.asarray(f[f"shapes/{n}/sphere_offsets"][()], dtype=np.float64),
            np.asarray(f[f"shapes/{n}/sphere_radii"][()], dtype=np.float64),
        )
        for n in _shape_names(f)
    }


def _read_attrs(f):
    out = {}
    for key, value in f.attrs.items():
        if isinstance(value, bytes):
            value = value.decode()
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


class ParticleFileBusyError(RuntimeError):
    """Another live writer holds the run file."""


class _WriterLock:
    """An exclusive ``flock`` on the hidden sidecar ``.<name>.lock`` while a writer is alive.

    HDF5 drops its own file lock in SWMR write mode (so readers can open the file), so this
    lock is what stops a second writer, or a resume, from replacing a file being written.
    The kernel releases it when the process dies, however it dies.
    """

    def __init__(self, path):
        self.path = writer_lock_path(path)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            self._fd = None
            raise ParticleFileBusyError(
                f"{path} is being written by another live writer (lock {self.path})"
            ) from None

    def release(self):
        if self._fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self._fd)
            self._fd = None


class ParticleFileWriter:
    """Write a particle run file frame by frame (a context manager).

    Parameters
    ----------
    path : str or Path
        The ``.h5`` file. Without ``resume`` an existing file is replaced.
    diameter : ndarray, shape (N,)
        Volume-equivalent body diameters, m.
    mass : ndarray, shape (N,)
        Body masses, kg.
    shape_index : ndarray of int, shape (N,)
        Index of each body's shape in the insertion order of ``shapes``.
    shapes : dict of str to (ndarray (k, 3), ndarray (k,))
        Shape templates: member sphere offsets (body frame) and radii, divided by the diameter.
        Names must match ``[A-Za-z0-9_][A-Za-z0-9_.+-]*``.
    attrs : dict of str to str, int or float
        Root attributes; should hold ``scene`` (the resolved scene text). ``format_version`` is
        set by the writer, ``created_by`` defaults to the package name and version.
    resume : bool, optional
        Open an existing file (a missing one is created), check that its static datasets and
        the attributes it already has equal the given ones, drop a trailing partial frame, and
        append after its last frame. A file left by a killed writer first has its stale flags
        cleared in place (:func:`dem.h5check.clear_stale_flags`) or, where that cannot be done
        (a file shorter than its superblock says), is rewritten cleanly (its complete frames
        copied to a temporary file renamed into place). A truncated or foreign file is refused
        with :class:`ParticleFileError` before anything is written.
    keep_until : float, optional
        With ``resume``: also drop the frames later than this time, s (a run restarted from a
        checkpoint at that time then appends its own frames after it).

    Raises
    ------
    ParticleFileBusyError
        If another writer (in any process) has the same file open.
    ParticleFileError
        With ``resume``: the existing file is not HDF5, truncated, damaged, or of another
        layout or format version.
    """

    def __init__(
        self, path, *, diameter, mass, shape_index, shapes, attrs, resume=False, keep_until=None
    ):
        self.path = Path(path)
        self._keep_until = None if keep_until is None else float(keep_until)
        self._diameter, self._mass, self._shape_index, self._shapes = _static_arrays(
            diameter, mass, shape_index, shapes
        )
        self._attrs = _check_attrs(attrs)
        if self._attrs.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
            raise ValueError(f"this writer writes format_version {FORMAT_VERSION} only")
        self._attrs["format_version"] = FORMAT_VERSION
        self._attrs.setdefault("created_by", _default_created_by())
        self._file = None
        self._lock = _WriterLock(self.path)
        try:
            if resume and self.path.exists():
                self._file = self._open_resumed()
            else:
                replace_atomically(self.path, self._create)
                self._file = h5py.File(self.path, "r+", libver=_LIBVER)
            self._series = {k: self._file["bodies"][k] for k in SERIES}
            self._removed = self._file["bodies"]["removed_at"]
            self._time = self._file["time"]
            self._n = self._time.shape[0]
            self._last_time = float(self._time[-1]) if self._n else -np.inf
            self._file.swmr_mode = True
        except BaseException:
            self.close()
            raise

    @property
    def n_bodies(self):
        """Number of bodies N."""
        return self._diameter.shape[0]

    @property
    def n_frames(self):
        """Number of frames committed to the file."""
        return self._n

    def _create(self, tmp):
        """Write a new file with the static datasets and no frame to ``tmp``."""
        n = self.n_bodies
        with h5py.File(tmp, "w", libver=_LIBVER) as f:
            for key, value in self._attrs.items():
                f.attrs[key] = value
            f.create_dataset(
                "time", shape=(0,), maxshape=(None,), chunks=(1,), dtype=np.float64
            ).attrs["units"] = "s"
            bodies = f.create_group("bodies")
            for name, (k, units) in SERIES.items():
                bodies.create_dataset(
                    name,
                    shape=(0, n, k),
                    maxshape=(None, n, k),
                    chunks=(1, n, k),
                    dtype=np.float64,
                ).attrs["units"] = units
            bodies.create_dataset("diameter", data=self._diameter).attrs["units"] = "m"
            bodies.create_dataset("mass", data=self._mass).attrs["units"] = "kg"
            bodies.create_dataset("shape", data=self._shape_index).attrs["units"] = "1"
            bodies.create_dataset("removed_at", data=np.full(n, np.nan)).attrs["units"] = "s"
            shapes = f.create_group("shapes")
            names = shapes.create_dataset(
                "names", data=list(self._shapes), dtype=h5py.string_dtype("utf-8")
            )
            names.attrs["units"] = "1"
            for name, (off, rad) in self._shapes.items():
                g = shapes.create_group(name)
                g.create_dataset("sphere_offsets", data=off).attrs["units"] = "1"
                g.create_dataset("sphere_radii", data=rad).attrs["units"] = "1"

    def _copy_committed(self, tmp):
        """Copy the committed frames of the file of a killed writer to a clean file ``tmp``."""
        with (
            open_killed_run_file(
                self.path, frame_datasets=FRAME_DATASETS, repair=False, writer_lock_held=True
            ) as src,
            h5py.File(tmp, "w", libver=_LIBVER) as dst,
        ):
            check_layout(src, self.path, need_frames=False)
            n = _committed_frames(src)
            for key, value in src.attrs.items():
                dst.attrs[key] = value

            def copy(name, obj):
                parent = name.rpartition("/")[0]
                if isinstance(obj, h5py.Group):
                    group = dst.require_group(name)
                    for key, value in obj.attrs.items():
                        group.attrs[key] = value
                elif name in FRAME_DATASETS:  # the frames of the killed writer's last append go
                    ds = dst.create_dataset(
                        name, data=obj[:n], maxshape=obj.maxshape, chunks=obj.chunks
                    )
                    for key, value in obj.attrs.items():
                        ds.attrs[key] = value
                else:
                    if parent:
                        dst.require_group(parent)
                    src.copy(obj, dst, name=name)

            src.visititems(copy)

    def _open_resumed(self):
        sb = read_superblock(self.path, strict=False)  # no HDF5, damaged: refused untouched
        if sb.open_for_writing:  # left by a killed writer (this one holds the writer lock)
            if not clear_stale_flags(self.path, writer_lock_held=True):
                # shorter than its superblock says, or not writable: rewrite it cleanly
                replace_atomically(self.path, self._copy_committed)
        else:
            read_superblock(self.path)  # a truncated file is refused before any write
        f = h5py.File(self.path, "r+", libver=_LIBVER)
        try:
            check_layout(f, self.path, need_frames=False)
            self._check_matches(f)
            n = _committed_frames(f)
            if self._keep_until is not None:
                n = int(np.searchsorted(f["time"][:n], self._keep_until, side="right"))
            for name in FRAME_DATASETS:
                if f[name].shape[0] != n:
                    f[name].resize(n, axis=0)
            bodies = f["bodies"]
            if "removed_at" not in bodies:  # a file of an older writer
                ds = bodies.create_dataset("removed_at", data=np.full(self.n_bodies, np.nan))
                ds.attrs["units"] = "s"
            elif self._keep_until is not None:  # removals after the kept frames are undone
                removed = bodies["removed_at"][()]
                removed[removed > self._keep_until] = np.nan
                bodies["removed_at"][...] = removed
            for key, value in self._attrs.items():
                if key not in f.attrs:
                    f.attrs[key] = value
            f.flush()
        except BaseException:
            f.close()
            raise
        return f

    def _check_matches(self, f):
        got = {
            "/bodies/diameter": f["bodies/diameter"][()],
            "/bodies/mass": f["bodies/mass"][()],
            "/bodies/shape": f["bodies/shape"][()],
        }
        want = {
            "/bodies/diameter": self._diameter,
            "/bodies/mass": self._mass,
            "/bodies/shape": self._shape_index,
        }
        for key in got:
            if got[key].shape != want[key].shape or not np.array_equal(got[key], want[key]):
                raise ValueError(f"resume: {self.path}: {key} differs from the given one")
        shapes = _read_shapes(f)
        if list(shapes) != list(self._shapes):
            raise ValueError(
                f"resume: {self.path}: shapes {list(shapes)} differ from {list(self._shapes)}"
            )
        for name, (off, rad) in self._shapes.items():
            if not (np.array_equal(off, shapes[name][0]) and np.array_equal(rad, shapes[name][1])):
                raise ValueError(f"resume: {self.path}: shape {name!r} differs from the given one")
        existing = _read_attrs(f)
        for key, value in self._attrs.items():
            if key != "created_by" and key in existing and existing[key] != value:
                raise ValueError(
                    f"resume: {self.path}: attribute {key!r} is {existing[key]!r} in the file, "
                    f"given {value!r}"
                )

    def _body_array(self, name, value):
        k = SERIES[name][0]
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.n_bodies, k):
            raise ValueError(f"{name} must have shape ({self.n_bodies}, {k}), got {arr.shape}")
        return arr

    def append(self, time, position, velocity, quaternion, angular_velocity, removed_at=None):
        """Append one output frame and flush it to disk.

        Parameters
        ----------
        time : float
            Output time, s; must exceed the previous frame's time.
        position : ndarray, shape (N, 3)
            Centres of mass, m.
        velocity : ndarray, shape (N, 3)
            Centre-of-mass velocities, m/s.
        quaternion : ndarray, shape (N, 4)
            Orientations (w, x, y, z), body to world frame; stored as given.
        angular_velocity : ndarray, shape (N, 3)
            Angular velocities in the world frame, rad/s.
        removed_at : ndarray, shape (N,), optional
            Removal time of each body, s (NaN: present); rows of bodies removed at or before
            ``time`` should be NaN in the series. Omitted: unchanged.
        """
        if self._file is None:
            raise ValueError(f"{self.path}: the writer is closed")
        time = float(time)
        if not np.isfinite(time) or time <= self._last_time:
            raise ValueError(
                f"frame time {time} must be finite and after the last one ({self._last_time})"
            )
        values = dict(
            position=position,
            velocity=velocity,
            quaternion=quaternion,
            angular_velocity=angular_velocity,
        )
        arrays = {name: self._body_array(name, v) for name, v in values.items()}
        if removed_at is not None:
            removed_at = np.asarray(removed_at, dtype=np.float64)
            if removed_at.shape != (self.n_bodies,):
                raise ValueError(f"removed_at must have shape ({self.n_bodies},)")
        i = self._n
        if removed_at is not None:
            self._removed[...] = removed_at
        for name, arr in arrays.items():
            ds = self._series[name]
            ds.resize(i + 1, axis=0)
            ds[i] = arr
        self._file.flush()  # body data on disk before /time commits the frame
        self._time.resize(i + 1, axis=0)
        self._time[i] = time
        self._file.flush()
        self._n = i + 1
        self._last_time = time

    def close(self):
        """Close the file and release the writer lock (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------- reader


@dataclass(frozen=True)
class ParticleFrame:
    """The state of all bodies at one output time.

    Attributes
    ----------
    index : int
    time : float
        s.
    position, velocity, angular_velocity : ndarray, shape (N, 3)
        m, m/s, rad/s (world frame).
    quaternion : ndarray, shape (N, 4)
        (w, x, y, z), body to world.
    present : ndarray of bool, shape (N,) or None
        Bodies in the run at this time (False: removed, rows NaN); None means all.
    """

    index: int
    time: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray
    present: np.ndarray | None = None


class ParticleRun:
    """A particle run file opened for reading: static data loaded, time series read when asked.

    Only the frames committed when the file was opened count (``n_frames``); a trailing
    partial frame of a killed writer is left out.

    Parameters
    ----------
    path : str or Path
        The ``particles.h5`` file.
    hold_open : bool, optional
        Keep the file open until :meth:`close` (or the end of a ``with`` block); reads after
        that raise ``ValueError``. False (what :func:`read_particle_file` gives): no file is
        held, and each read of a time series opens the file again, checked (a writer may
        resume the file meanwhile).

    Raises
    ------
    ParticleFileError
        The file is missing, empty, not HDF5, truncated, damaged, of another layout or
        format version, or holds no frame.

    Attributes
    ----------
    path : Path
    time : ndarray, shape (T,)
        Output times of the committed frames, s.
    diameter, mass : ndarray, shape (N,)
        Volume-equivalent diameters, m; masses, kg.
    shape_index : ndarray of int64, shape (N,)
        Index into ``shape_names``.
    shapes : dict of str to (ndarray (k, 3), ndarray (k,))
        Member sphere offsets (body frame) and radii of each shape, relative to the diameter,
        in ``/shapes/names`` order.
    attrs : dict
        Root attributes (``scene``, ``format_version``, ``created_by``, ...).
    removed_at : ndarray, shape (N,)
        Time each body was removed from the run, s; NaN for bodies never removed (all NaN for
        files without ``/bodies/removed_at``).
    """

    def __init__(self, path, *, hold_open=False):
        self.path = Path(path)
        self._hold_open = bool(hold_open)
        self._file = None
        f = open_particle_file(self.path)
        try:
            n = check_layout(f, self.path)
            self.time = np.asarray(f["time"][:n], dtype=np.float64)
            self.diameter = np.asarray(f["bodies/diameter"][()], dtype=np.float64)
            self.mass = np.asarray(f["bodies/mass"][()], dtype=np.float64)
            self.shape_index = np.asarray(f["bodies/shape"][()], dtype=np.int64)
            self.removed_at = (
                np.asarray(f["bodies/removed_at"][()], dtype=np.float64)
                if "bodies/removed_at" in f
                else np.full(self.diameter.shape[0], np.nan)
            )
            self.shapes = _read_shapes(f)
            self.attrs = _read_attrs(f)
        except BaseException as exc:
            f.close()
            if isinstance(exc, _READ_ERRORS) and not isinstance(exc, ParticleFileError):
                raise ParticleFileError(f"{self.path} cannot be read: {exc}") from None
            raise
        if self._hold_open:
            self._file = f
        else:
            f.close()

    def __repr__(self):
        return (
            f"{type(self).__name__}(path={str(self.path)!r}, n_frames={self.n_frames}, "
            f"n_bodies={self.n_bodies})"
        )

    # ------------------------------------------------------------------ file handling
    def close(self):
        """Close the file held open (idempotent; nothing to do without ``hold_open``)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @contextmanager
    def _opened(self):
        """The open file: the one held, or one opened for this read."""
        if self._file is not None:
            yield self._file
        elif self._hold_open:
            raise ValueError(f"{self.path}: file is closed")
        else:
            with open_particle_file(self.path) as f:
                yield f

    # ------------------------------------------------------------------ static data
    @property
    def n_frames(self):
        """Number of committed frames T."""
        return self.time.shape[0]

    @property
    def n_bodies(self):
        """Number of bodies N."""
        return self.diameter.shape[0]

    @property
    def shape_names(self):
        """Shape names in index order."""
        return list(self.shapes)

    def frame_index(self, i):
        """Normalise a frame index (negative counts from the end); raise IndexError if out."""
        i = int(i)
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range for {self.n_frames} frames")
        return i % self.n_frames

    def frame_at_time(self, t):
        """Index of the last frame with time <= ``t`` (0 if ``t`` precedes every frame)."""
        return max(int(np.searchsorted(self.time, t, side="right")) - 1, 0)

    def present(self, i):
        """Bodies in the run at frame ``i`` (not yet removed): bool array, shape (N,)."""
        t = self.time[self.frame_index(i)]
        return ~(self.removed_at <= t)

    # ------------------------------------------------------------------ time series
    def frames(self, indices=None):
        """Yield :class:`ParticleFrame` objects, reading one frame at a time from one open file.

        Parameters
        ----------
        indices : iterable of int, optional
            Frame indices (negative counts from the end); all frames by default.
        """
        indices = range(self.n_frames) if indices is None else indices
        with self._opened() as f:
            b = f["bodies"]
            for i in indices:
                i = self.frame_index(i)
                arrays = [np.asarray(b[name][i], dtype=np.float64) for name in SERIES]
                yield ParticleFrame(i, float(self.time[i]), *arrays, present=self.present(i))

    def frame(self, i):
        """The :class:`ParticleFrame` of frame ``i`` (negative counts from the end)."""
        return next(self.frames([i]))

    def series(self, name, bodies=None, frames=None):
        """Read a body time series for some bodies and frames.

        Parameters
        ----------
        name : {"position", "velocity", "quaternion", "angular_velocity"}
        bodies : ndarray of int, optional
            Body indices (all by default).
        frames : slice, optional
            Frames (all committed frames by default).

        Returns
        -------
        ndarray, shape (T', N', k)
            m, m/s, 1 or rad/s (see the layout).
        """
        if name not in SERIES:
            raise ValueError(f"unknown series {name!r}; choose one of {tuple(SERIES)}")
        frames = slice(0, self.n_frames) if frames is None else frames
        start, stop, step = frames.indices(self.n_frames)
        with self._opened() as f:
            ds = f["bodies"][name]
            if bodies is None:
                return np.asarray(ds[start:stop:step], dtype=np.float64)
            bodies = np.asarray(bodies, dtype=np.int64)
            if bodies.size == 0:
                return np.empty((len(range(start, stop, step)), 0, ds.shape[2]))
            order = np.argsort(bodies)
            uniq, inverse = np.unique(bodies[order], return_inverse=True)
            data = np.asarray(ds[start:stop:step, uniq, :], dtype=np.float64)
        out = np.empty((data.shape[0], bodies.size, data.shape[2]))
        out[:, order, :] = data[:, inverse, :]
        return out

    @cached_property
    def position(self):
        """Centres of mass of every committed frame, m, shape (T, N, 3)."""
        return self.series("position")

    @cached_property
    def velocity(self):
        """Centre-of-mass velocities, m/s, shape (T, N, 3)."""
        return self.series("velocity")

    @cached_property
    def quaternion(self):
        """Orientations (w, x, y, z), body to world, shape (T, N, 4)."""
        return self.series("quaternion")

    @cached_property
    def angular_velocity(self):
        """World-frame angular velocities, rad/s, shape (T, N, 3)."""
        return self.series("angular_velocity")


def read_particle_file(path):
    """Read a particle run file (also one being written, or left by a killed writer).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    ParticleRun
        Holding no open file.

    Raises
    ------
    ParticleFileError
        The file is missing, empty, not HDF5, truncated, damaged, of another layout or
        format version, or holds no frame.
    """
    return ParticleRun(path)


def check_particle_file(path):
    """Check that a particle run file can be read and holds a frame, changing nothing.

    Unlike :func:`read_particle_file` it does not clear the flags of a killed writer (the file
    is then read through a patched view of its superblock,
    :func:`dem.h5check.open_killed_run_file`), so a command refused afterwards leaves it as it
    was.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    int
        The number of committed frames.

    Raises
    ------
    ParticleFileError
        As :func:`read_particle_file`.
    """
    path = Path(path)
    with open_particle_file(path, repair=False) as f:
        return check_layout(f, path)

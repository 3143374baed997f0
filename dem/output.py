"""Particle run files: one HDF5 file per run, extendable over output times, safe against kills.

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
                     created_by (str), plus any attribute the caller adds

All time series are float64 (no float32 anywhere), chunked one frame per chunk and extendable
along T. The file uses the HDF5 1.10 file format (readable by HDF5 1.10 and newer).

Removed bodies (``run.stop_on_leave = "remove"``). The body count N is fixed for the whole
file. A body removed from the simulation at time ``t_r`` keeps its index: ``removed_at[i] =
t_r`` and its rows of every time series are NaN in the frames at and after ``t_r`` (a body
is *present* in frame k iff ``removed_at`` is NaN or ``time[k] < removed_at``; see
:meth:`ParticleRun.present`). ``removed_at`` is rewritten with each frame; files written
before it existed read as "none removed".

Robustness. The file is created complete with its static datasets under a temporary name and
renamed into place, then written in HDF5 single-writer/multiple-reader (SWMR) mode, which keeps
the file on disk consistent at every moment. :meth:`ParticleFileWriter.append` writes the body
datasets and flushes, then extends ``/time`` and flushes again: ``/time`` is the commit marker,
so a frame counts only once its ``/time`` entry exists. A writer killed with SIGKILL (or a
crashed machine whose page cache reached the disk) leaves a file that opens in SWMR read mode
and holds every frame appended before the last completed flush; body datasets may hold one
trailing partial frame, which :func:`read_particle_file` ignores and ``resume=True`` trims. A
killed file still carries HDF5's "open for writing" flags, which make plain HDF5 programs
refuse it; the first gravelfoam reader that opens it (:func:`read_particle_file`,
:class:`postprocess.runfile.RunFile`, ``gravelfoam post``) while no writer is alive clears
them in place (:mod:`dem.h5check`), and so does a resume (or, where that cannot be done, it
rewrites the committed frames into a clean file); after either, any HDF5 program reads it.
Readers may open the file while a run is writing it (SWMR read) and see the frames committed
so far. A live writer holds an exclusive lock on the hidden sidecar ``.<name>.lock`` (removed
on close), so a second writer or a resume of a file still being written fails with
:class:`ParticleFileBusyError`. Flushes hand the data to the operating system; they do not
``fsync``.

Readers never hang and refuse what they cannot read with :class:`ParticleFileError` (a
``ValueError``) naming the file and the problem: a file that is missing, empty (0 bytes), not
HDF5, truncated (shorter than its HDF5 superblock says), damaged, of another layout or
``format_version``, or without a single frame (see :mod:`dem.h5check`).
"""

import fcntl
import os
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import h5py
import numpy as np

from dem.h5check import (
    FORMAT_VERSION,
    ParticleFileError,
    check_layout,
    clear_stale_flags,
    open_killed_run_file,
    open_run_file,
    read_superblock,
    writer_lock_path,
)
from dem.vtk_export import PvdCollection, member_spheres, write_vtp

__all__ = [
    "FORMAT_VERSION",
    "ParticleFileBusyError",
    "ParticleFileError",
    "ParticleFileWriter",
    "ParticleFrame",
    "ParticleRun",
    "PvdCollection",
    "check_particle_file",
    "export_paraview",
    "member_spheres",
    "read_particle_file",
    "write_vtp",
]

_LIBVER = ("v110", "v110")
_SERIES = {  # name: (components per body, units)
    "position": (3, "m"),
    "velocity": (3, "m/s"),
    "quaternion": (4, "1"),
    "angular_velocity": (3, "rad/s"),
}
_SHAPE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")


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
        if not isinstance(name, str) or not _SHAPE_NAME.fullmatch(name):
            raise ValueError(f"shape name {name!r} must match {_SHAPE_NAME.pattern}")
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


def _open_for_reading(path):
    """Open a run file read-only (:func:`dem.h5check.open_run_file`: checked, never hangs)."""
    return open_run_file(path)


def _committed_frames(f):
    """Number of complete frames: entries of /time that every body series also holds."""
    return min([f["time"].shape[0]] + [f["bodies"][k].shape[0] for k in _SERIES])


def _read_shapes(f):
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["shapes/names"][()]]
    return {
        n: (f[f"shapes/{n}/sphere_offsets"][()], f[f"shapes/{n}/sphere_radii"][()]) for n in names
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
                self._create()
                self._file = h5py.File(self.path, "r+", libver=_LIBVER)
            self._series = {k: self._file["bodies"][k] for k in _SERIES}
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

    def _create(self):
        n = self.n_bodies
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with h5py.File(tmp, "w", libver=_LIBVER) as f:
                for key, value in self._attrs.items():
                    f.attrs[key] = value
                f.create_dataset(
                    "time", shape=(0,), maxshape=(None,), chunks=(1,), dtype=np.float64
                ).attrs["units"] = "s"
                bodies = f.create_group("bodies")
                for name, (k, units) in _SERIES.items():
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
            os.replace(tmp, self.path)
        finally:
            if tmp.exists():
                tmp.unlink()

    def _rewrite_clean(self):
        """Copy the committed frames of a file whose writer was killed into a clean file of the
        same name (when its stale flags cannot be cleared in place)."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        series = {"time"} | {f"bodies/{k}" for k in _SERIES}
        try:
            with (
                open_killed_run_file(self.path, repair=False, writer_lock_held=True) as src,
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
                    elif name in series:  # the frames of the killed writer's last append go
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
            os.replace(tmp, self.path)
        finally:
            if tmp.exists():
                tmp.unlink()

    def _open_resumed(self):
        sb = read_superblock(self.path, strict=False)  # no HDF5, damaged: refused untouched
        if sb.open_for_writing:  # left by a killed writer (this one holds the writer lock)
            if not clear_stale_flags(self.path, writer_lock_held=True):
                self._rewrite_clean()  # shorter than its superblock says, or not writable
        else:
            read_superblock(self.path)  # a truncated file is refused before any write
        f = h5py.File(self.path, "r+", libver=_LIBVER)
        try:
            check_layout(f, self.path, need_frames=False)
            self._check_matches(f)
            n = _committed_frames(f)
            if self._keep_until is not None:
                n = int(np.searchsorted(f["time"][:n], self._keep_until, side="right"))
            for ds in [f["time"]] + [f["bodies"][k] for k in _SERIES]:
                if ds.shape[0] != n:
                    ds.resize(n, axis=0)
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
        k = _SERIES[name][0]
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


@dataclass(frozen=True)
class ParticleFrame:
    """The state of all bodies at one output time (arrays as in :class:`ParticleRun`)."""

    index: int
    time: float
    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray


@dataclass(frozen=True, eq=False)
class ParticleRun:
    """A particle run file as read: static data loaded, time series read on first use.

    Only the frames committed when the file was read count (``n_frames``); a trailing partial
    frame of a killed writer is left out. Time series are read from the file on first access
    (the whole series) or per frame with :meth:`frame` and :meth:`frames`.

    Attributes
    ----------
    path : Path
    time : ndarray, shape (T,)
        Output times, s.
    diameter, mass : ndarray, shape (N,)
        Volume-equivalent diameters, m; masses, kg.
    shape_index : ndarray of int32, shape (N,)
        Index into ``shape_names``.
    shapes : dict of str to (ndarray (k, 3), ndarray (k,))
        Shape templates, relative to the diameter, in ``/shapes/names`` order.
    attrs : dict
        Root attributes (``scene``, ``format_version``, ``created_by``, ...).
    removed_at : ndarray, shape (N,)
        Time each body was removed from the run, s; NaN for bodies never removed.
    """

    path: Path
    time: np.ndarray
    diameter: np.ndarray
    mass: np.ndarray
    shape_index: np.ndarray
    shapes: dict = field(repr=False)
    attrs: dict = field(repr=False)
    removed_at: np.ndarray = field(default=None, repr=False)

    def present(self, i):
        """Which bodies are in frame ``i`` (not yet removed): bool array, shape (N,)."""
        t = self.time[self._check_index(i)]
        removed = self.removed_at
        if removed is None:
            return np.ones(self.n_bodies, dtype=bool)
        return ~(removed <= t)

    @property
    def n_frames(self):
        """Number of complete frames T."""
        return self.time.shape[0]

    @property
    def n_bodies(self):
        """Number of bodies N."""
        return self.diameter.shape[0]

    @property
    def shape_names(self):
        """Shape names in index order."""
        return list(self.shapes)

    def _series(self, name):
        with _open_for_reading(self.path) as f:
            return f["bodies"][name][: self.n_frames]

    @cached_property
    def position(self):
        """Centres of mass, m, shape (T, N, 3)."""
        return self._series("position")

    @cached_property
    def velocity(self):
        """Centre-of-mass velocities, m/s, shape (T, N, 3)."""
        return self._series("velocity")

    @cached_property
    def quaternion(self):
        """Orientations (w, x, y, z), shape (T, N, 4)."""
        return self._series("quaternion")

    @cached_property
    def angular_velocity(self):
        """World-frame angular velocities, rad/s, shape (T, N, 3)."""
        return self._series("angular_velocity")

    def _check_index(self, i):
        i = int(i)
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range for {self.n_frames} frames")
        return i % self.n_frames

    def frames(self, indices=None):
        """Yield :class:`ParticleFrame` objects, reading one frame at a time from one open file.

        Parameters
        ----------
        indices : iterable of int, optional
            Frame indices (negative counts from the end); all frames by default.
        """
        indices = range(self.n_frames) if indices is None else indices
        with _open_for_reading(self.path) as f:
            b = f["bodies"]
            for i in indices:
                i = self._check_index(i)
                yield ParticleFrame(i, float(self.time[i]), *(b[name][i] for name in _SERIES))

    def frame(self, i):
        """The :class:`ParticleFrame` of frame ``i`` (negative counts from the end)."""
        return next(self.frames([i]))


def read_particle_file(path):
    """Read a particle run file (also one being written, or left by a killed writer).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    ParticleRun

    Raises
    ------
    ParticleFileError
        The file is missing, empty, not HDF5, truncated, damaged, of another layout or
        format version, or holds no frame.
    """
    path = Path(path)
    with _open_for_reading(path) as f:
        n = check_layout(f, path)
        b = f["bodies"]
        return ParticleRun(
            path=path,
            time=f["time"][:n],
            diameter=b["diameter"][()],
            mass=b["mass"][()],
            shape_index=b["shape"][()],
            shapes=_read_shapes(f),
            attrs=_read_attrs(f),
            removed_at=(
                b["removed_at"][()]
                if "removed_at" in b
                else np.full(b["diameter"].shape[0], np.nan)
            ),
        )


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
    with open_run_file(path, repair=False) as f:
        return check_layout(f, path)


def export_paraview(run, folder, *, stem="particles", every=1):
    """Write one ``.vtp`` of member spheres per output frame and a ``.pvd`` collection.

    Point arrays: ``radius`` (m), ``body_id``, ``shape`` (index into the run's shape names),
    ``diameter`` (m, of the body), ``velocity`` (m/s, the rigid-body velocity at the sphere
    centre, ``v + omega x (c - x)``). Bodies removed from the run are left out of the frames
    they are absent from.

    Parameters
    ----------
    run : ParticleRun
    folder : str or Path
        Output folder (created if missing).
    stem : str, optional
        File name stem: ``<stem>_<frame:06d>.vtp`` and ``<stem>.pvd``.
    every : int, optional
        Write every ``every``-th frame.

    Returns
    -------
    Path
        The ``.pvd`` file.
    """
    if not _SHAPE_NAME.fullmatch(stem) or int(every) < 1:
        raise ValueError(f"stem {stem!r} must match {_SHAPE_NAME.pattern}; every must be >= 1")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    pvd = PvdCollection(folder / f"{stem}.pvd")
    for fr in run.frames(range(0, run.n_frames, int(every))):
        centres, radii, body = member_spheres(
            fr.position, fr.quaternion, run.diameter, run.shape_index, run.shapes
        )
        shown = run.present(fr.index)[body]
        if not shown.all():
            centres, radii, body = centres[shown], radii[shown], body[shown]
        arm = centres - fr.position[body]
        velocity = fr.velocity[body] + np.cross(fr.angular_velocity[body], arm)
        vtp = folder / f"{stem}_{fr.index:06d}.vtp"
        write_vtp(
            vtp,
            centres,
            radii,
            {
                "body_id": body.astype(np.int64),
                "shape": run.shape_index[body].astype(np.int32),
                "diameter": run.diameter[body],
                "velocity": velocity,
            },
        )
        pvd.add(fr.time, vtp)
    return pvd.path

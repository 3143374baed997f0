"""Read a particle run file (HDF5) lazily and expand rigid bodies into their member spheres.

The layout is the DEM's (format version 1)::

    /time (T,) s, /bodies/position (T, N, 3) m, /bodies/velocity (T, N, 3) m/s,
    /bodies/quaternion (T, N, 4) (w, x, y, z) body to world, /bodies/angular_velocity (T, N, 3)
    rad/s world frame, /bodies/diameter (N,) m, /bodies/mass (N,) kg, /bodies/shape (N,) index
    into /shapes/names, /shapes/<name>/sphere_offsets (k, 3) and sphere_radii (k,) relative to
    the diameter, root attribute ``scene`` (TOML or JSON text); optional
    /bodies/removed_at (N,) s: time a body was removed from the run (NaN = never).

Removed bodies (``run.stop_on_leave = "remove"``) keep their index; their rows are NaN in
the frames at and after their removal time. :attr:`Frame.present` says which bodies a frame
holds, and :meth:`RunFile.member_spheres` leaves the absent ones out (so sums over member
spheres, e.g. solid volume, count only the bodies still in the run).

Only the small static arrays are read on opening; a frame's time series are read when asked
for. A frame counts only if ``/time`` and every body series hold it (a writer killed mid-frame
leaves a partial frame that is ignored). The file is opened and checked by
:func:`dem.h5check.open_run_file` and :func:`dem.h5check.check_layout`: in HDF5 SWMR read mode
while its writer is alive (so a run that is still being written can be post-processed), with
the stale flags of a killed writer cleared, and never with a risk of a hang: a truncated,
foreign (another layout or ``format_version``) or empty (no frame) file is refused with
:class:`dem.h5check.ParticleFileError` naming the file and the problem.

This module reads files only; of the DEM it imports only :mod:`dem.h5check` (h5py and the
standard library, no Numba).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem.h5check import ParticleFileError, check_layout, open_run_file
from dem.quaternion import rotate_vectors

__all__ = ["Frame", "MemberSpheres", "ParticleFileError", "RunFile", "rotate_vectors"]

_SERIES = ("position", "velocity", "quaternion", "angular_velocity")


@dataclass(frozen=True)
class Frame:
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


@dataclass(frozen=True)
class MemberSpheres:
    """Member spheres of all bodies of one frame, in the world frame.

    Attributes
    ----------
    centres : ndarray, shape (M, 3)
        m; the spheres of one body are contiguous, bodies in file order.
    radii : ndarray, shape (M,)
        m.
    body : ndarray of int64, shape (M,)
        Index of the body each sphere belongs to.
    """

    centres: np.ndarray
    radii: np.ndarray
    body: np.ndarray


class RunFile:
    """A particle run file opened for reading (a context manager).

    Parameters
    ----------
    path : str or Path
        The ``particles.h5`` file.

    Raises
    ------
    FileNotFoundError
        No such file.
    dem.h5check.ParticleFileError
        Empty, not HDF5, truncated, damaged, of another layout or format version, or no frame.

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
        Member sphere offsets and radii of each shape, relative to the diameter.
    scene_text : str
        The root attribute ``scene`` ("" when absent).
    removed_at : ndarray, shape (N,)
        Time each body was removed from the run, s; NaN for bodies never removed (all NaN
        for files without ``/bodies/removed_at``).
    n_bed_bodies : int
        The first ``n_bed_bodies`` bodies form a movable bed (root attribute; 0 when absent).
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"particle run file {self.path} not found")
        self._file = open_run_file(self.path)
        f = self._file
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
            names = [x.decode() if isinstance(x, bytes) else str(x) for x in f["shapes/names"][()]]
            self.shapes = {
                name: (
                    np.asarray(f[f"shapes/{name}/sphere_offsets"][()], dtype=np.float64),
                    np.asarray(f[f"shapes/{name}/sphere_radii"][()], dtype=np.float64),
                )
                for name in names
            }
            scene = f.attrs.get("scene", "")
            self.scene_text = scene.decode() if isinstance(scene, bytes) else str(scene)
            self.n_bed_bodies = int(f.attrs.get("n_bed_bodies", 0))
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            self.close()
            if isinstance(exc, ParticleFileError):
                raise
            raise ParticleFileError(f"{self.path} cannot be read: {exc}") from None
        except BaseException:
            self.close()
            raise
        self._tables = None

    # ------------------------------------------------------------------ basic properties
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

    @property
    def body_volume(self):
        """Body volumes from the volume-equivalent diameters, m^3, shape (N,)."""
        return np.pi / 6.0 * self.diameter**3

    def close(self):
        """Close the HDF5 file (idempotent)."""
        if getattr(self, "_file", None) is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ frames
    def frame_index(self, i):
        """Normalise a frame index (negative counts from the end); raise IndexError if out."""
        i = int(i)
        if not -self.n_frames <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range for {self.n_frames} frames")
        return i % self.n_frames

    def frame(self, i):
        """Read frame ``i`` (negative counts from the end).

        Returns
        -------
        Frame
        """
        if self._file is None:
            raise ValueError(f"{self.path}: file is closed")
        i = self.frame_index(i)
        b = self._file["bodies"]
        arrays = [np.asarray(b[s][i], dtype=np.float64) for s in _SERIES]
        return Frame(i, float(self.time[i]), *arrays, present=self.present(i))

    def present(self, i):
        """Bodies in the run at frame ``i`` (not yet removed): bool array, shape (N,)."""
        t = self.time[self.frame_index(i)]
        return ~(self.removed_at <= t)

    def frame_at_time(self, t):
        """Index of the last frame with time <= ``t`` (0 if ``t`` precedes every frame)."""
        return max(int(np.searchsorted(self.time, t, side="right")) - 1, 0)

    # ------------------------------------------------------------------ member spheres
    def _shape_tables(self):
        if self._tables is None:
            counts = np.array([r.shape[0] for _, r in self.shapes.values()], dtype=np.int64)
            start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
            offsets = np.concatenate([o.reshape(-1, 3) for o, _ in self.shapes.values()])
            radii = np.concatenate([r.reshape(-1) for _, r in self.shapes.values()])
            self._tables = counts, start, offsets, radii
        return self._tables

    def member_spheres(self, frame):
        """World positions and radii of the member spheres of every body in a frame.

        Sphere ``j`` of a body at ``x`` with orientation ``q`` and diameter ``d`` sits at
        ``x + R(q) (d * offset_j)`` with radius ``d * radius_j``.

        Parameters
        ----------
        frame : Frame or int
            A frame, or its index.

        Returns
        -------
        MemberSpheres
            Bodies absent from the frame (removed) contribute no spheres.
        """
        if not isinstance(frame, Frame):
            frame = self.frame(frame)
        counts, start, offsets, radii = self._shape_tables()
        per_body = counts[self.shape_index]
        if frame.present is not None and not frame.present.all():
            per_body = np.where(frame.present, per_body, 0)
        body = np.repeat(np.arange(self.n_bodies, dtype=np.int64), per_body)
        first = np.cumsum(per_body) - per_body
        local = np.arange(body.shape[0], dtype=np.int64) - first[body]
        template = start[self.shape_index[body]] + local
        d = self.diameter[body]
        arm = rotate_vectors(frame.quaternion[body], offsets[template] * d[:, None])
        return MemberSpheres(frame.position[body] + arm, radii[template] * d, body)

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
        """
        if name not in _SERIES:
            raise ValueError(f"unknown series {name!r}; choose one of {_SERIES}")
        if self._file is None:
            raise ValueError(f"{self.path}: file is closed")
        ds = self._file["bodies"][name]
        frames = slice(0, self.n_frames) if frames is None else frames
        start, stop, step = frames.indices(self.n_frames)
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

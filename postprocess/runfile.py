"""A particle run file held open for post-processing, and its bodies as member spheres.

The file's layout and its reader are :mod:`dem.particle_file` (:class:`RunFile` is its
:class:`~dem.particle_file.ParticleRun` held open, so that the many frames an analysis reads
come from one open file). What this module adds is what post-processing needs on top: the
scene text and the movable bed's body count from the root attributes, body volumes, and the
expansion of bodies into world-frame member spheres (:meth:`RunFile.member_spheres`). Bodies
removed from the run (``run.stop_on_leave = "remove"``) keep their index and have NaN rows
from their removal on; :attr:`Frame.present` says which bodies a frame holds, and
:meth:`RunFile.member_spheres` leaves the absent ones out (so sums over member spheres, e.g.
solid volume, count only the bodies still in the run).

The rotation here is NumPy (:func:`rotate_vectors`, the convention of :mod:`dem.quaternion`),
so that post-processing never imports the Numba DEM engine.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem.particle_file import ParticleFileError, ParticleRun
from dem.particle_file import ParticleFrame as Frame

__all__ = ["Frame", "MemberSpheres", "ParticleFileError", "RunFile", "rotate_vectors"]


def rotate_vectors(q, v):
    """Rotate many body-frame vectors to the world frame (NumPy; no Numba).

    The same arithmetic, in the same order, as :func:`dem.quaternion.rotate`:
    ``t = 2 q_vec x v``, ``v' = v + w t + q_vec x t``.

    Parameters
    ----------
    q : ndarray, shape (N, 4)
        Unit quaternions (w, x, y, z), body to world.
    v : ndarray, shape (N, 3)
        Body-frame vectors.

    Returns
    -------
    ndarray, shape (N, 3)
        World-frame vectors.
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    u = q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + q[:, :1] * t + np.cross(u, t)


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


class RunFile(ParticleRun):
    """A particle run file opened for reading and held open (a context manager).

    Everything of :class:`dem.particle_file.ParticleRun` (static data, :meth:`frame`,
    :meth:`frames`, :meth:`series`, :meth:`present`, :meth:`frame_at_time`), plus the
    attributes below and :meth:`member_spheres`.

    Parameters
    ----------
    path : str or Path
        The ``particles.h5`` file.

    Raises
    ------
    FileNotFoundError
        No such file.
    dem.particle_file.ParticleFileError
        Empty, not HDF5, truncated, damaged, of another layout or format version, or no frame.

    Attributes
    ----------
    scene_text : str
        The root attribute ``scene`` ("" when absent).
    n_bed_bodies : int
        The first ``n_bed_bodies`` bodies form a movable bed (root attribute; 0 when absent).
    """

    def __init__(self, path):
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"particle run file {path} not found")
        super().__init__(path, hold_open=True)
        try:
            self.scene_text = str(self.attrs.get("scene", ""))
            self.n_bed_bodies = int(self.attrs.get("n_bed_bodies", 0))
        except (TypeError, ValueError) as exc:
            self.close()
            raise ParticleFileError(f"{self.path} cannot be read: {exc}") from None
        self._tables = None

    @property
    def body_volume(self):
        """Body volumes from the volume-equivalent diameters, m^3, shape (N,)."""
        return np.pi / 6.0 * self.diameter**3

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

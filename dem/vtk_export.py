"""Member spheres of rigid clumps and their ParaView files (``.vtp`` per time, ``.pvd`` index).

A body's shape is stored relative to its volume-equivalent diameter ``d``: member sphere ``j``
of a body at ``x`` with orientation ``q`` sits at ``x + R(q) (d * offset_j)`` and has the radius
``d * radius_j``. :func:`member_spheres` expands bodies into spheres this way,
:func:`write_vtp` writes one sphere cloud as VTK XML PolyData (points with vertex cells and
point arrays; show it in ParaView with the *Point Gaussian* representation scaled by
``radius``, or a *Glyph* filter with a sphere scaled by ``radius`` and a scale factor of 2), and
:class:`PvdCollection` keeps the ``.pvd`` file that lists the ``.vtp`` files by time. Every file
is written to a temporary name in its final folder and renamed into place, so ParaView never
reads a half-written file.
"""

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from dem.atomic_write import replace_atomically, write_text_atomic
from dem.quaternion import rotate_vectors


def _shape_tables(shapes, names):
    """Flatten the shape templates named in order ``names`` into CSR-style arrays."""
    counts = np.empty(len(names), dtype=np.int64)
    offsets, radii = [], []
    for s, name in enumerate(names):
        off, rad = shapes[name]
        off = np.asarray(off, dtype=np.float64).reshape(-1, 3)
        rad = np.asarray(rad, dtype=np.float64).reshape(-1)
        if off.shape[0] != rad.shape[0] or rad.shape[0] == 0:
            raise ValueError(
                f"shape {name!r}: sphere_offsets {off.shape} and sphere_radii {rad.shape} "
                "must describe the same k >= 1 spheres"
            )
        counts[s] = rad.shape[0]
        offsets.append(off)
        radii.append(rad)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    return counts, start, np.concatenate(offsets), np.concatenate(radii)


def member_spheres(position, quaternion, diameter, shape_index, shapes):
    """Expand rigid bodies into their member spheres in the world frame.

    Parameters
    ----------
    position : ndarray, shape (N, 3)
        Body centres of mass, m.
    quaternion : ndarray, shape (N, 4)
        Unit quaternions (w, x, y, z), body frame to world frame.
    diameter : ndarray, shape (N,)
        Volume-equivalent body diameters, m.
    shape_index : ndarray of int, shape (N,)
        Index of each body's shape in the order of ``shapes`` (insertion order).
    shapes : dict of str to (ndarray (k, 3), ndarray (k,))
        Per shape: member sphere offsets from the centre of mass in the body frame and member
        sphere radii, both divided by the body diameter (dimensionless).

    Returns
    -------
    centres : ndarray, shape (M, 3)
        Member sphere centres, m. Spheres of one body are contiguous, bodies in input order.
    radii : ndarray, shape (M,)
        Member sphere radii, m.
    body_of_sphere : ndarray of int64, shape (M,)
        Index of the body each sphere belongs to.
    """
    position = np.asarray(position, dtype=np.float64).reshape(-1, 3)
    n = position.shape[0]
    quaternion = np.asarray(quaternion, dtype=np.float64).reshape(n, 4)
    diameter = np.asarray(diameter, dtype=np.float64).reshape(n)
    shape_index = np.asarray(shape_index).reshape(n).astype(np.int64)
    names = list(shapes)
    if n and (shape_index.min() < 0 or shape_index.max() >= len(names)):
        raise ValueError(f"shape_index must lie in [0, {len(names)}) for the {len(names)} shapes")
    if not names:
        empty = np.empty(0, dtype=np.float64)
        return empty.reshape(0, 3), empty, np.empty(0, dtype=np.int64)
    counts, start, offsets, radii = _shape_tables(shapes, names)
    per_body = counts[shape_index]
    body_of_sphere = np.repeat(np.arange(n, dtype=np.int64), per_body)
    first_of_body = np.cumsum(per_body) - per_body
    local = np.arange(body_of_sphere.shape[0], dtype=np.int64) - first_of_body[body_of_sphere]
    template = start[shape_index[body_of_sphere]] + local
    d = diameter[body_of_sphere]
    arm = rotate_vectors(quaternion[body_of_sphere], offsets[template] * d[:, None])
    return position[body_of_sphere] + arm, radii[template] * d, body_of_sphere


def write_vtp(path, centres, radii, point_data=None):
    """Write spheres as a VTK XML PolyData file (binary, compressed), atomically.

    Parameters
    ----------
    path : str or Path
        Target file; must end in ``.vtp``.
    centres : ndarray, shape (M, 3)
        Sphere centres, m (the points; each gets one vertex cell).
    radii : ndarray, shape (M,)
        Sphere radii, m; stored as the point array ``radius``.
    point_data : dict of str to ndarray (M,) or (M, 3), optional
        Further point arrays (e.g. ``body_id``, ``shape``, ``diameter``, ``velocity``).
    """
    path = Path(path)
    if path.suffix != ".vtp":
        raise ValueError(f"{path}: a VTK PolyData file must end in .vtp")
    centres = np.asarray(centres, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    if centres.ndim != 2 or centres.shape[1] != 3 or radii.shape != (centres.shape[0],):
        raise ValueError(
            f"centres must be (M, 3) and radii (M,); got {centres.shape}, {radii.shape}"
        )
    arrays = {"radius": radii}
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if values.shape[:1] != (centres.shape[0],) or values.ndim > 2:
            raise ValueError(f"point array {name!r} has shape {values.shape}; need (M,) or (M, k)")
        arrays[name] = values
    import pyvista as pv  # lazy: reading run files must not need VTK

    cloud = pv.PolyData(centres)
    for name, values in arrays.items():
        cloud.point_data[name] = values
    replace_atomically(path, lambda tmp: cloud.save(tmp, binary=True), ".vtp")


class PvdCollection:
    """A ParaView ``.pvd`` collection that lists one data file per time, sorted by time.

    The ``.pvd`` is rewritten atomically after every :meth:`add`, so it is valid while a run
    is still going. Entries of an existing ``.pvd`` at ``path`` are kept (a resumed run goes on
    appending to the same collection).

    Parameters
    ----------
    path : str or Path
        The ``.pvd`` file.
    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.suffix != ".pvd":
            raise ValueError(f"{self.path}: a ParaView collection must end in .pvd")
        self._entries = {}
        if self.path.exists():
            self._entries = self._read(self.path)

    @staticmethod
    def _read(path):
        root = ET.parse(path).getroot()
        return {float(ds.get("timestep")): ds.get("file") for ds in root.iter("DataSet")}

    @property
    def entries(self):
        """List of ``(time, file)`` pairs in time order; files relative to the ``.pvd`` folder."""
        return sorted(self._entries.items())

    def add(self, time, vtp_path):
        """Add (or replace) the data file of one output time and rewrite the ``.pvd``.

        Parameters
        ----------
        time : float
            Output time, s.
        vtp_path : str or Path
            The data file; stored relative to the folder of the ``.pvd``.
        """
        time = float(time)
        if not np.isfinite(time):
            raise ValueError(f"time must be finite, got {time}")
        rel = os.path.relpath(Path(vtp_path).resolve(), self.path.parent.resolve())
        self._entries[time] = Path(rel).as_posix()
        lines = [
            '<?xml version="1.0"?>',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>",
        ]
        for t, f in self.entries:
            lines.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        text = "\n".join(lines)
        write_text_atomic(self.path, text)

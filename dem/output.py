"""ParaView export of a particle run file, and the DEM side's import point for that file.

The run file itself (``particles.h5``: its layout, writer and reader) is
:mod:`dem.particle_file`, which needs no Numba so that :mod:`postprocess` can read it; its
public names are re-exported here for the drivers. What this module adds is
:func:`export_paraview`, which expands the bodies of every frame into their member spheres
(:func:`dem.vtk_export.member_spheres`, a Numba kernel) and writes one ``.vtp`` per frame and
a ``.pvd`` collection.
"""

from pathlib import Path

import numpy as np

from dem.particle_file import (
    FORMAT_VERSION,
    SHAPE_NAME,
    ParticleFileBusyError,
    ParticleFileError,
    ParticleFileWriter,
    ParticleFrame,
    ParticleRun,
    check_particle_file,
    read_particle_file,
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
    if not SHAPE_NAME.fullmatch(stem) or int(every) < 1:
        raise ValueError(f"stem {stem!r} must match {SHAPE_NAME.pattern}; every must be >= 1")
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

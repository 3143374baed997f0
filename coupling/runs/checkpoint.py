"""DEM checkpoints: the complete state of a :class:`dem.simulation.Simulation` in one file.

A checkpoint is ``checkpoint.npz`` in the run folder (uncompressed NumPy archive). It holds
every array the next step reads, so a simulation restored from it continues the same
trajectory bit for bit:

* bodies: all :class:`dem.state.BodyState` arrays (``body_*``, including ``body_id``, the
  user order after spatial sorts);
* spheres: the :class:`dem.state.SphereTable` arrays (``sphere_*``) and the placed member
  spheres (``sph_pos``, ``sph_vel``, ``sph_omega``);
* the Verlet list: ``nl_row_start``, ``nl_neighbours``, ``nl_hist`` (tangential/rolling
  springs), ``nl_ref_pos`` and ``nl_n_builds``;
* ``wall_hist``, ``wall_table`` (gate state), ``force``/``torque`` (the loads of the second
  half kick), the external loads ``ext_force``, ``ext_torque``, ``beta``, ``fluid_vel``;
* removed bodies (``run.stop_on_leave = "remove"``): ``removed_at`` (N,) per original body
  (s, NaN while present) and ``user_diameter``, ``user_mass``, ``user_shape`` (N,), the
  static data of all original bodies (checkpoints without them, written before any body
  could be removed, restore as "none removed");
* scalars: ``time`` (s), ``n_steps``, ``builds_since_sort``, ``dt`` (s); and ``meta``, a JSON
  text with the format version and whatever the caller adds (the DEM driver stores the scene
  text and the index of the next output frame; the coupled driver the scene text, the macro
  step and the fluid time folder of the checkpoint).

Writing is atomic: the archive goes to a temporary file in the same folder, is fsync'ed, the
previous checkpoint is renamed to ``checkpoint.prev.npz`` and the new one renamed into place
(then the folder is fsync'ed). A kill at any moment leaves at least one complete checkpoint;
:func:`latest_checkpoint` returns the newest one that loads. A failed write (e.g. a full
disk) removes its temporary file and leaves the existing checkpoints as they were.

Restoring (:func:`restore_simulation`) needs a Simulation built for the same scene (same
material, walls, dt, skin and number of bodies and spheres); the checks raise
:class:`CheckpointError` naming what differs.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

CHECKPOINT = "checkpoint.npz"
PREVIOUS = "checkpoint.prev.npz"
FORMAT_VERSION = 1

_BODY_FIELDS = (
    "position",
    "velocity",
    "quaternion",
    "omega_body",
    "mass",
    "inertia",
    "diameter",
    "shape",
    "body_id",
)
_SPHERE_FIELDS = ("first", "body", "offset", "radius")
_SIM_ARRAYS = (
    "sph_pos",
    "sph_vel",
    "sph_omega",
    "wall_hist",
    "wall_table",
    "force",
    "torque",
    "ext_force",
    "ext_torque",
    "beta",
    "fluid_vel",
)
_NL_ARRAYS = ("row_start", "neighbours", "hist", "ref_pos")
_USER_STATIC = ("diameter", "mass", "shape")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not fit the simulation it is restored into."""


def checkpoint_arrays(sim, meta=None):
    """All state arrays of a simulation, as saved (copies).

    Parameters
    ----------
    sim : dem.simulation.Simulation
    meta : dict, optional
        JSON-serialisable data stored with the state.

    Returns
    -------
    dict of str to ndarray
    """
    out = {}
    for name in _BODY_FIELDS:
        out["body_" + name] = np.array(getattr(sim.bodies, name))
    for name in _SPHERE_FIELDS:
        out["sphere_" + name] = np.array(getattr(sim.spheres, name))
    for name in _SIM_ARRAYS:
        out[name] = np.array(getattr(sim, name))
    nl = sim.neighbours
    if nl.row_start is None or nl.ref_pos is None:
        raise CheckpointError("the neighbour list was never built: nothing to checkpoint")
    for name in _NL_ARRAYS:
        out["nl_" + name] = np.array(getattr(nl, name))
    out["nl_n_builds"] = np.array(nl.n_builds, dtype=np.int64)
    out["removed_at"] = np.array(sim.removed_at)
    for name in _USER_STATIC:
        out["user_" + name] = np.array(sim.user_static[name])
    out["time"] = np.array(sim.time, dtype=np.float64)
    out["n_steps"] = np.array(sim.n_steps, dtype=np.int64)
    out["builds_since_sort"] = np.array(sim._builds_since_sort, dtype=np.int64)
    out["dt"] = np.array(sim.dt, dtype=np.float64)
    info = {"format_version": FORMAT_VERSION, **(meta or {})}
    out["meta"] = np.array(json.dumps(info, sort_keys=True))
    return out


def _fsync_dir(folder):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(sim, folder, meta=None):
    """Write ``folder/checkpoint.npz`` atomically, keeping the previous one as ``.prev``.

    Parameters
    ----------
    sim : dem.simulation.Simulation
    folder : str or Path
        Run folder (must exist).
    meta : dict, optional
        JSON-serialisable data stored with the state.

    Returns
    -------
    Path
        The checkpoint file.

    Raises
    ------
    OSError
        If writing fails (the existing checkpoints are then untouched).
    """
    folder = Path(folder)
    arrays = checkpoint_arrays(sim, meta)
    target = folder / CHECKPOINT
    tmp = folder / f".{CHECKPOINT}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        if target.exists():
            os.replace(target, folder / PREVIOUS)
        os.replace(tmp, target)
    except OSError as exc:
        if exc.filename is None:  # e.g. from inside the zip writer: name the file
            raise OSError(exc.errno, exc.strerror or str(exc), str(target)) from exc
        raise
    finally:
        if tmp.exists():
            tmp.unlink()
    _fsync_dir(folder)
    return target


def load_checkpoint(path):
    """Read a checkpoint file into a dict of arrays (``meta`` decoded to a dict).

    Raises
    ------
    CheckpointError
        If the file is missing, truncated, or lacks a required array.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    required = (
        ["body_" + n for n in _BODY_FIELDS]
        + ["sphere_" + n for n in _SPHERE_FIELDS]
        + list(_SIM_ARRAYS)
        + ["nl_" + n for n in _NL_ARRAYS]
        + ["nl_n_builds", "time", "n_steps", "builds_since_sort", "dt", "meta"]
    )
    missing = [k for k in required if k not in out]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    try:
        out["meta"] = json.loads(str(out["meta"]))
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable meta data: {exc}") from exc
    version = out["meta"].get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format_version {version!r}; this version reads {FORMAT_VERSION}"
        )
    return out


def latest_checkpoint(folder):
    """The newest complete checkpoint of a run folder.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    (Path, dict) or None
        The file and its contents (as :func:`load_checkpoint`), ``checkpoint.npz`` first and
        ``checkpoint.prev.npz`` if the first is missing or unreadable; None if neither loads.
    """
    folder = Path(folder)
    for name in (CHECKPOINT, PREVIOUS):
        path = folder / name
        if not path.is_file():
            continue
        try:
            return path, load_checkpoint(path)
        except CheckpointError:
            continue
    return None


def checkpoint_to_resume(folder, scene_text, scene_path):
    """The newest complete checkpoint of a run folder, checked against the scene to resume.

    Parameters
    ----------
    folder : Path
        Run folder.
    scene_text : str
        The resolved scene as TOML text; it must equal the checkpoint's ``meta["scene"]``.
    scene_path : str or Path
        The scene file, for the message.

    Returns
    -------
    (Path, dict)
        As :func:`latest_checkpoint`.

    Raises
    ------
    coupling.runs.run_folder.RunFolderError
        No complete checkpoint, one written for another scene, or a ``particles.h5`` that
        cannot be continued (truncated, foreign, no frame: :func:`dem.output.check_particle_file`,
        which changes nothing).
    """
    from coupling.runs.run_folder import RunFolderError
    from dem.output import ParticleFileError, check_particle_file

    found = latest_checkpoint(folder)
    if found is None:
        raise RunFolderError(
            f"--resume: {folder} holds no complete checkpoint (set "
            "run.checkpoint_interval > 0 to write them); use --overwrite to start again"
        )
    path, data = found
    if data["meta"].get("scene") != scene_text:
        raise RunFolderError(
            f"--resume: the checkpoint {path} was written for another scene (or other "
            f"settings) than {scene_path}; resume with the same scene file"
        )
    particles = Path(folder) / "particles.h5"
    if particles.exists():
        try:
            check_particle_file(particles)
        except ParticleFileError as exc:
            raise RunFolderError(
                f"--resume: {exc}; the run cannot be continued: use --overwrite to start again"
            ) from None
    return path, data


def bodies_from_checkpoint(data):
    """The bodies and spheres of a checkpoint, to build a Simulation for restoring into.

    Parameters
    ----------
    data : dict
        As returned by :func:`load_checkpoint`.

    Returns
    -------
    (dem.state.BodyState, dem.state.SphereTable)
    """
    from dem.state import BodyState, SphereTable

    bodies = BodyState(**{n: np.array(data["body_" + n]) for n in _BODY_FIELDS})
    spheres = SphereTable(**{n: np.array(data["sphere_" + n]) for n in _SPHERE_FIELDS})
    return bodies, spheres


def _check_fits(sim, data):
    problems = []
    if float(data["dt"]) != sim.dt:
        problems.append(f"dt {float(data['dt']):.6g} s in the checkpoint, {sim.dt:.6g} s here")
    checks = {
        "number of bodies": (data["body_position"].shape[0], sim.bodies.n),
        "number of spheres": (data["sphere_radius"].shape[0], sim.spheres.n),
        "wall table": (data["wall_table"].shape, sim.wall_table.shape),
        "contact history width": (data["nl_hist"].shape[1], sim.neighbours.history_width),
    }
    for what, (got, want) in checks.items():
        if got != want:
            problems.append(f"{what} {got} in the checkpoint, {want} here")
    # column 12 of the wall table (gate in place) is state; the geometry columns must match
    if not problems and not np.array_equal(data["wall_table"][:, :12], sim.wall_table[:, :12]):
        problems.append("wall geometry differs")
    if problems:
        raise CheckpointError(
            "the checkpoint does not fit this simulation (another scene?): " + "; ".join(problems)
        )


def restore_simulation(sim, data):
    """Overwrite a simulation's state with a checkpoint's (in place).

    Parameters
    ----------
    sim : dem.simulation.Simulation
        Built for the same scene, e.g. from :func:`bodies_from_checkpoint`.
    data : dict
        As returned by :func:`load_checkpoint`.

    Returns
    -------
    dict
        The checkpoint's meta data.

    Raises
    ------
    CheckpointError
        If the checkpoint does not fit the simulation.
    """
    _check_fits(sim, data)
    for name in _BODY_FIELDS:
        setattr(sim.bodies, name, np.ascontiguousarray(data["body_" + name]))
    for name in _SPHERE_FIELDS:
        setattr(sim.spheres, name, np.ascontiguousarray(data["sphere_" + name]))
    for name in _SIM_ARRAYS:
        setattr(sim, name, np.ascontiguousarray(data[name]))
    nl = sim.neighbours
    for name in _NL_ARRAYS:
        setattr(nl, name, np.ascontiguousarray(data["nl_" + name]))
    nl.n_builds = int(data["nl_n_builds"])
    if "removed_at" in data:
        sim.removed_at = np.array(data["removed_at"], dtype=np.float64)
        sim.user_static = {n: np.array(data["user_" + n]) for n in _USER_STATIC}
    sim.time = float(data["time"])
    sim.n_steps = int(data["n_steps"])
    sim._builds_since_sort = int(data["builds_since_sort"])
    return dict(data["meta"])

"""The output folder of a run: refuse to clobber another run, lock against a second writer.

A run folder is marked by ``gravelfoam-run.json`` (a JSON object: scene name, status, time of
the last update, the resolved scene's digest, and what the run adds). A folder that exists
and holds anything else is refused; one that holds another run is refused unless
``overwrite`` (its run files are then removed) or ``resume``. While a run is going, an
exclusive ``flock`` on ``.lock`` refuses a second process writing into the same folder.

A refused command leaves the folder as it was (only ``.lock`` is created if it was missing):

* a marker that is not valid JSON, not an object, or has no string ``scene`` and ``status``
  is refused (also with ``overwrite``: nothing is deleted);
* ``resume`` needs an existing folder with a marker of the same scene name, and leaves the
  marker as it was until the driver has checked that the run can be continued and calls
  :meth:`RunFolder.mark_running`: a resume refused before that (no or another scene's
  checkpoint, a broken particle file) neither marks the run "failed" nor writes its scene.
"""

import fcntl
import json
import os
import shutil
import time
from pathlib import Path

from dem.atomic_write import write_text_atomic

MARKER = "gravelfoam-run.json"


class RunFolderError(RuntimeError):
    """The output folder cannot be used as asked."""


def read_marker(folder):
    """The run marker of a folder, checked.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    dict
        With string values for ``"scene"`` and ``"status"``.

    Raises
    ------
    RunFolderError
        The marker cannot be read, is not valid JSON or not a JSON object, or lacks a string
        ``scene`` or ``status``.
    """
    path = Path(folder) / MARKER
    hint = "repair or remove it by hand, or choose another --out"
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise RunFolderError(f"cannot read the run marker {path}: {why}") from None
    try:
        info = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RunFolderError(f"the run marker {path} is not valid JSON ({exc}): {hint}") from None
    if not isinstance(info, dict):
        kind = {list: "an array", str: "a string", bool: "a boolean"}.get(type(info), "a number")
        kind = "null" if info is None else kind
        raise RunFolderError(f"the run marker {path} holds {kind}, not a JSON object: {hint}")
    bad = [repr(k) for k in ("scene", "status") if not isinstance(info.get(k), str)]
    if bad:
        raise RunFolderError(f"the run marker {path} has no string {' and '.join(bad)}: {hint}")
    return info


class RunFolder:
    """An output folder, locked while the run is alive (a context manager).

    Parameters
    ----------
    path : str or Path
    scene_name : str
    overwrite, resume : bool
    scene_digest : str, optional
        :func:`coupling.scene.schema.scene_digest` of the scene run, kept in every marker
        written (``gravelfoam case`` compares it to tell a finished run of the same scene
        from a changed one).
    """

    def __init__(self, path, scene_name, *, overwrite=False, resume=False, scene_digest=None):
        self.path = Path(path).resolve()
        self.scene_name = scene_name
        self.scene_digest = scene_digest
        self.overwrite = overwrite
        self.resume = resume
        self._lock_fd = None
        self._status = None

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close("finished")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("interrupted")
        else:
            self.close(getattr(exc, "run_status", "failed"), error=str(exc)[-2000:])

    def open(self):
        """Check, prepare and lock the folder; a refusal leaves it as it was.

        Without ``resume`` the marker says "running" at once; with ``resume`` it is left as it
        was until :meth:`mark_running`.
        """
        p = self.path
        if p.exists() and not p.is_dir():
            raise RunFolderError(f"output {p} exists and is not a folder")
        marker = p / MARKER
        if self.resume:
            if not p.is_dir():
                raise RunFolderError(
                    f"--resume: output folder {p} does not exist, so there is no run to "
                    "continue: start it without --resume"
                )
            if not marker.exists():
                raise RunFolderError(
                    f"--resume: {p} holds no gravelfoam run ({MARKER} is missing), so there is "
                    "no run to continue"
                )
            info = read_marker(p)
            if info["scene"] != self.scene_name:
                raise RunFolderError(
                    f"--resume: {p} holds a run of another scene ({info['scene']!r}, not "
                    f"{self.scene_name!r}): resume it with its own scene file, or with "
                    f"`gravelfoam run {p} --resume`"
                )
        elif p.exists() and any(p.iterdir()):
            if not marker.exists():
                raise RunFolderError(
                    f"output folder {p} is not empty and holds no gravelfoam run: "
                    "choose another --out"
                )
            info = read_marker(p)
            if not self.overwrite:
                raise RunFolderError(
                    f"output folder {p} holds another run (scene {info.get('scene')!r}, "
                    f"status {info.get('status')!r}): pass --resume to continue it or "
                    "--overwrite to replace it"
                )
        p.mkdir(parents=True, exist_ok=True)
        self._lock_fd = os.open(p / ".lock", os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise RunFolderError(f"another process is running in {p} (lock held)") from None
        if self.overwrite and not self.resume:
            for child in p.iterdir():
                if child.name == ".lock":
                    continue
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child)
                else:
                    child.unlink()
        if not self.resume:
            self.write_marker("running")

    def mark_running(self):
        """Mark the run "running": a resume calls it once the run was found resumable.

        Until then (and if it is never called) :meth:`close` leaves the marker as it was.
        """
        self.write_marker("running")

    def write_marker(self, status, **extra):
        """Atomically write the run marker with ``status``."""
        info = {"scene": self.scene_name, "status": status, "updated": time.time()}
        if self.scene_digest is not None:
            info["scene_digest"] = self.scene_digest
        info.update(extra)
        write_text_atomic(self.path / MARKER, json.dumps(info, indent=1))
        self._status = status

    def close(self, status, **extra):
        """Write the final status (keeping the extras of an earlier marker with the same
        status) and release the lock; a resume not yet marked running leaves the marker."""
        if self._lock_fd is not None:
            try:
                if self._status is not None and (status != self._status or extra):
                    self.write_marker(status, **extra)
            finally:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
                self._lock_fd = None

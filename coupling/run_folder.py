"""The output folder of a run: refuse to clobber another run, lock against a second writer.

A run folder is marked by ``gravelfoam-run.json`` (scene name, start time, status). A folder
that exists and holds anything else is refused; one that holds another run is refused unless
``overwrite`` (its run files are then removed) or ``resume``. While a run is going, an
exclusive ``flock`` on ``.lock`` refuses a second process writing into the same folder.
"""

import fcntl
import json
import os
import shutil
import time
from pathlib import Path

MARKER = "gravelfoam-run.json"


class RunFolderError(RuntimeError):
    """The output folder cannot be used as asked."""


class RunFolder:
    """An output folder, locked while the run is alive (a context manager).

    Parameters
    ----------
    path : str or Path
    scene_name : str
    overwrite, resume : bool
    """

    def __init__(self, path, scene_name, *, overwrite=False, resume=False):
        self.path = Path(path).resolve()
        self.scene_name = scene_name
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
        """Check, prepare and lock the folder."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise RunFolderError(f"output {p} exists and is not a folder")
        marker = p / MARKER
        if p.exists() and any(p.iterdir()):
            if not marker.exists():
                raise RunFolderError(
                    f"output folder {p} is not empty and holds no gravelfoam run: "
                    "choose another --out"
                )
            if not (self.overwrite or self.resume):
                info = json.loads(marker.read_text())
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
        self.write_marker("running")

    def write_marker(self, status, **extra):
        """Atomically write the run marker with ``status``."""
        info = {"scene": self.scene_name, "status": status, "updated": time.time(), **extra}
        self._status = status
        tmp = self.path / (MARKER + ".tmp")
        try:
            tmp.write_text(json.dumps(info, indent=1))
            os.replace(tmp, self.path / MARKER)
        finally:
            if tmp.exists():
                tmp.unlink()

    def close(self, status, **extra):
        """Write the final status (keeping the extras of an earlier marker with the same
        status) and release the lock."""
        if self._lock_fd is not None:
            try:
                if status != self._status or extra:
                    self.write_marker(status, **extra)
            finally:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
                self._lock_fd = None

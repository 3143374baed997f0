"""Atomic file writes: a reader sees the old file or the new one, never half of one.

The data go to ``<path>.tmp`` in the same folder, are flushed to disk (``fsync``) and then
renamed over ``path`` with :func:`os.replace`, which is atomic on POSIX file systems.
This module sits in the bottom layer (:mod:`dem`) so that every other package can use it.
"""

import os
from pathlib import Path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through ``<path>.tmp``, ``fsync`` and :func:`os.replace`.

    Parameters
    ----------
    path : path-like
        Destination file; its folder must exist.
    data : bytes
        The whole new content.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))

"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every durable result of the project (scene copies, markers, stamps, OpenFOAM dictionaries and
fields, reports, figures, ParaView files) is written through this module: the data go to a
hidden temporary sibling ``.<name>.<pid>.tmp<suffix>`` in the same folder, are flushed to disk
(``fsync``) and renamed over the destination with :func:`os.replace`, which is atomic on POSIX
file systems; a failure removes the temporary file. The pid keeps two writers of one folder
apart. It sits in the bottom layer (:mod:`dem`) so that every other package can use it. (The
exchange with the fluid solver renames its message headers by a fixed name that both peers
know, without ``fsync``: that is a step of the protocol, see ``docs/exchange_protocol.md``.)
"""

import csv
import io
import json
import os
from collections.abc import Callable
from pathlib import Path


def replace_atomically(
    path: str | os.PathLike, write: Callable[[Path], object], suffix: str = ""
) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, fsync it, rename it over ``path``.

    Parameters
    ----------
    path : path-like
        Destination file; its folder must exist.
    write : callable
        Writes the whole new content to the path it is given.
    suffix : str, optional
        Ending of the temporary name (e.g. ``".png"`` for a writer that picks the format from
        the name).

    Returns
    -------
    Path
        The destination.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{suffix}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`replace_atomically`)."""
    return replace_atomically(path, lambda tmp: tmp.write_bytes(data))


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, data, indent: int = 1) -> Path:
    """Write ``data`` as JSON (``indent`` spaces) to ``path`` atomically."""
    return write_text_atomic(path, json.dumps(data, indent=indent))


def write_csv_atomic(path: str | os.PathLike, rows, fieldnames=None) -> Path:
    """Write ``rows`` (dicts, one per line) as CSV with a header to ``path`` atomically.

    ``fieldnames`` defaults to the keys of the first row; the dialect is the csv module's
    default (``\r\n`` line ends), as :class:`csv.DictWriter` writes to a file.
    """
    rows = list(rows)
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=list(fieldnames or rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return write_text_atomic(path, table.getvalue())

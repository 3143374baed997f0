"""Open a particle run file so that no read can hang, and refuse files that cannot be read.

HDF5 trusts a file opened in single-writer/multiple-reader (SWMR) read mode: it skips its check
that the file is as long as its superblock says (the file may still grow) and retries a
metadata read that fails its checksum, again and again with growing pauses (the writer may be
half-way through a write). On a truncated file that meant over 300 s without a word
(``gravelfoam post``); reading past the end of the file may also return zeros without an
error. So :func:`open_run_file` looks at the first bytes of the file itself and uses SWMR mode
only beside a live writer:

* no HDF5 signature (at byte 0, 512, 1024, 2048, ...): not an HDF5 file;
* the superblock (versions 0 to 3) unreadable or, for versions 2 and 3, its checksum wrong:
  damaged;
* the file shorter than the end-of-file address in its superblock: truncated (an incomplete
  copy or download).

A version-3 superblock carries status flags: "open for writing" (and "for SWMR writing"),
set by the writer and cleared when it closes the file. A writer killed with SIGKILL leaves
them set, and plain HDF5 programs then refuse the file ("file is already open for write").
A file with these flags is opened like this:

* its gravelfoam writer is alive (it holds an exclusive ``flock`` on the sidecar
  ``.<name>.lock``, :func:`writer_lock_path`): SWMR read, which sees the frames committed so
  far. Beside a live writer the file is briefly shorter than its superblock says, about 0.6 %
  of the time (measured: HDF5 writes the new end-of-file address before the data that reach
  it), so no length check is made there;
* no live writer, the file as long as its superblock says: the stale flags are cleared in
  place (:func:`clear_stale_flags`, what ``h5clear -s`` does: flags of write access off, the
  end-of-file address set to the file's size when that is larger, as a killed writer may have
  written a chunk past it (seen once in 130 kills); checksum recomputed; the superblock written
  with one ``pwrite`` and fsync'ed) while holding the sidecar lock and an exclusive ``flock`` on
  the file itself (so that no gravelfoam writer and no other HDF5 program that locks files has
  it open); the file is then opened plainly, and every later program reads it too;
* no live writer, and the flags cannot be cleared (``repair=False``, a read-only file or
  folder, the file open elsewhere) or the file is shorter than its superblock says (a writer
  killed between those two writes, or a truncated copy of such a file): the file is opened in
  plain mode through :class:`PatchedSuperblockFile`, which shows HDF5 the superblock with the
  flags cleared and the end at the file's real length, and changes nothing on disk. A read
  past the end then fails at once instead of hanging; a shorter file is refused unless every
  committed frame lies inside it.

A file open for writing by a *foreign* SWMR writer (not gravelfoam's, so without the
sidecar lock) cannot be told from a killed one: do not point gravelfoam at it.

This module knows nothing of the run file's layout (:mod:`dem.particle_file` checks it): the
callers name the datasets whose first axis counts frames (``frame_datasets``), all that the
check of a file shorter than its superblock says needs. Every refusal is a
:class:`ParticleFileError` naming the file and what is wrong with it.

This module needs only the standard library and h5py (no Numba), so that :mod:`postprocess`
may use it.
"""

import fcntl
import io
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import h5py

__all__ = [
    "ParticleFileError",
    "PatchedSuperblockFile",
    "Superblock",
    "clear_stale_flags",
    "lookup3",
    "open_killed_run_file",
    "open_run_file",
    "read_superblock",
    "writer_alive",
    "writer_lock_path",
]

_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_WRITE_ACCESS = 0x01  # superblock v3 status flags (HDF5 H5F_SUPER_WRITE_ACCESS)
_SWMR_WRITE_ACCESS = 0x04  # H5F_SUPER_SWMR_WRITE_ACCESS
_MASK32 = 0xFFFFFFFF
#: How long a reader waits for a live writer that has the file open but not yet in SWMR mode.
LIVE_WRITER_WAIT_S = 2.0


class ParticleFileError(ValueError):
    """A file that is not a readable particle run file; the message names it and why."""


@dataclass(frozen=True)
class Superblock:
    """What the first bytes of an HDF5 file say.

    Attributes
    ----------
    offset : int
        Byte where the superblock starts (0, or after a user block).
    version : int
        Superblock version (0 to 3).
    size_of_offsets : int
        Bytes of a file address.
    flags : int
        File consistency flags (status flags of versions 2 and 3; 0 for older versions).
    eof : int
        End-of-file address as stored (HDF5 compares it with the file's length).
    eof_at : int
        Byte offset of the stored end-of-file address.
    file_size : int
        Length of the file, bytes.
    """

    offset: int
    version: int
    size_of_offsets: int
    flags: int
    eof: int
    eof_at: int
    file_size: int

    @property
    def open_for_writing(self):
        """True when the status flags say a writer has the file open (or was killed)."""
        return self.version >= 3 and bool(self.flags & (_WRITE_ACCESS | _SWMR_WRITE_ACCESS))

    @property
    def swmr_writing(self):
        """True when the status flags say the writer is in SWMR mode."""
        return self.version >= 3 and bool(self.flags & _SWMR_WRITE_ACCESS)

    @property
    def length(self):
        """Bytes of the superblock (versions 2 and 3: including the checksum)."""
        return self.eof_at + 2 * self.size_of_offsets + 4 - self.offset


def _rot(x, k):
    return ((x << k) | (x >> (32 - k))) & _MASK32


def lookup3(data, initval=0):
    """Bob Jenkins' lookup3 ``hashlittle``, the checksum of HDF5's metadata.

    Parameters
    ----------
    data : bytes
    initval : int, optional

    Returns
    -------
    int
        The 32-bit hash.
    """
    n = len(data)
    a = b = c = (0xDEADBEEF + n + initval) & _MASK32
    i = 0
    while n > 12:
        x, y, z = struct.unpack_from("<III", data, i)
        a, b, c = (a + x) & _MASK32, (b + y) & _MASK32, (c + z) & _MASK32
        a = ((a - c) & _MASK32) ^ _rot(c, 4)
        c = (c + b) & _MASK32
        b = ((b - a) & _MASK32) ^ _rot(a, 6)
        a = (a + c) & _MASK32
        c = ((c - b) & _MASK32) ^ _rot(b, 8)
        b = (b + a) & _MASK32
        a = ((a - c) & _MASK32) ^ _rot(c, 16)
        c = (c + b) & _MASK32
        b = ((b - a) & _MASK32) ^ _rot(a, 19)
        a = (a + c) & _MASK32
        c = ((c - b) & _MASK32) ^ _rot(b, 4)
        b = (b + a) & _MASK32
        i += 12
        n -= 12
    if n == 0:
        return c
    x, y, z = struct.unpack("<III", bytes(data[i:]).ljust(12, b"\0"))
    a, b, c = (a + x) & _MASK32, (b + y) & _MASK32, (c + z) & _MASK32
    c = ((c ^ b) - _rot(b, 14)) & _MASK32
    a = ((a ^ c) - _rot(c, 11)) & _MASK32
    b = ((b ^ a) - _rot(a, 25)) & _MASK32
    c = ((c ^ b) - _rot(b, 16)) & _MASK32
    a = ((a ^ c) - _rot(c, 4)) & _MASK32
    b = ((b ^ a) - _rot(a, 14)) & _MASK32
    c = ((c ^ b) - _rot(b, 24)) & _MASK32
    return c


def _read_block(fd, offset, size, path):
    block = os.pread(fd, size, offset)
    if len(block) < size:
        raise ParticleFileError(
            f"{path} is truncated: it ends inside its HDF5 superblock ({offset + len(block)} "
            "bytes); it cannot be read"
        )
    return block


def _parse_superblock(fd, path):
    size = os.fstat(fd).st_size
    if size == 0:
        raise ParticleFileError(f"{path} is empty (0 bytes): not a particle run file")
    offset = 0
    while offset + len(_SIGNATURE) <= size:
        if os.pread(fd, len(_SIGNATURE), offset) == _SIGNATURE:
            break
        offset = 512 if offset == 0 else 2 * offset
    else:
        raise ParticleFileError(
            f"{path} is not an HDF5 file (no HDF5 signature found): not a particle run file"
        )
    head = _read_block(fd, offset, 16, path)
    version = head[8]
    if version >= 2:
        n_off = head[9]
        if version > 3 or n_off not in (2, 4, 8, 16):
            raise ParticleFileError(f"{path}: unknown HDF5 superblock (version {version})")
        block = _read_block(fd, offset, 12 + 4 * n_off + 4, path)
        stored = struct.unpack_from("<I", block, 12 + 4 * n_off)[0]
        if lookup3(block[: 12 + 4 * n_off]) != stored:
            raise ParticleFileError(
                f"{path}: its HDF5 superblock is damaged (checksum mismatch); it cannot be read"
            )
        flags, eof_at = block[11], offset + 12 + 2 * n_off
    elif version in (0, 1):
        n_off = head[13]
        if n_off not in (2, 4, 8, 16):
            raise ParticleFileError(f"{path}: damaged HDF5 superblock (size of offsets {n_off})")
        flags, eof_at = 0, offset + (24 if version == 0 else 28) + 2 * n_off
    else:
        raise ParticleFileError(f"{path}: damaged HDF5 superblock (version {version})")
    eof = int.from_bytes(_read_block(fd, eof_at, n_off, path), "little")
    return Superblock(offset, version, n_off, flags, eof, eof_at, size)


def _truncated(path, sb):
    return ParticleFileError(
        f"{path} is truncated: {sb.file_size} bytes on disk, but its HDF5 superblock says "
        f"the file ends at byte {sb.eof} (an incomplete copy or download, or a full disk?); "
        "it cannot be read"
    )


def read_superblock(path, *, strict=True):
    """Read an HDF5 file's superblock and, with ``strict``, check that the file is complete.

    Parameters
    ----------
    path : str or Path
    strict : bool, optional
        Refuse a file shorter than its superblock says (truncated).

    Returns
    -------
    Superblock

    Raises
    ------
    ParticleFileError
        The file is missing, unreadable, empty, not HDF5, has a damaged superblock, or (with
        ``strict``) is truncated.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        raise ParticleFileError(f"particle run file {path} not found") from None
    except OSError as exc:
        raise ParticleFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        if not os.path.isfile(path):
            raise ParticleFileError(f"{path} is not a file")
        sb = _parse_superblock(fd, path)
    except OSError as exc:
        raise ParticleFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if strict and sb.file_size < sb.eof:
        raise _truncated(path, sb)
    return sb


def _patched_superblock(block, sb):
    """The superblock ``block`` (version 3) with the write flags off and the end at the size."""
    block = bytearray(block)
    block[11] = sb.flags & ~(_WRITE_ACCESS | _SWMR_WRITE_ACCESS) & 0xFF
    at = sb.eof_at - sb.offset
    block[at : at + sb.size_of_offsets] = sb.file_size.to_bytes(sb.size_of_offsets, "little")
    block[-4:] = struct.pack("<I", lookup3(bytes(block[:-4])))
    return bytes(block)


def writer_lock_path(path):
    """The sidecar ``.<name>.lock`` a live run file writer holds locked."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


def writer_alive(path):
    """True while a gravelfoam writer (in any process, this one included) has ``path`` open.

    Parameters
    ----------
    path : str or Path
        The run file.

    Returns
    -------
    bool
    """
    try:
        fd = os.open(writer_lock_path(path), os.O_RDONLY)
    except OSError:  # no sidecar: the writer closed the file, or never was gravelfoam's
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def clear_stale_flags(path, *, writer_lock_held=False):
    """Clear the "open for writing" flags a killed writer left in a file's superblock.

    Done only when no gravelfoam writer is alive (the sidecar lock is free and is held here
    meanwhile), no other program holds an HDF5 lock on the file (an exclusive ``flock`` on it
    is taken meanwhile), and the file is not shorter than its superblock says. The end-of-file
    address becomes the file's size where that is larger (the data of a frame the killed
    writer had written past it), as ``h5clear -s --increment=0`` does.

    Parameters
    ----------
    path : str or Path
    writer_lock_held : bool, optional
        The caller is the (resuming) writer and holds the sidecar lock itself.

    Returns
    -------
    bool
        True when the flags were cleared (or were clear); False when the file is in use, is
        shorter than its superblock says, or cannot be written (read-only file or folder).
    """
    path = Path(path)
    lock = writer_lock_path(path)
    lock_fd, created = None, False
    try:
        if not writer_lock_held:
            try:
                lock_fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
                created = True
            except FileExistsError:
                lock_fd = os.open(lock, os.O_RDONLY)
            fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fd = os.open(path, os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            sb = _parse_superblock(fd, path)  # again, under the locks
            if not sb.open_for_writing:
                return True
            if sb.file_size < sb.eof:
                return False
            block = _patched_superblock(_read_block(fd, sb.offset, sb.length, path), sb)
            if os.pwrite(fd, block, sb.offset) != len(block):
                return False
            os.fsync(fd)
            return True
        finally:
            os.close(fd)
    except (BlockingIOError, ParticleFileError, OSError):
        return False
    finally:
        if lock_fd is not None:
            if created:
                lock.unlink(missing_ok=True)
            os.close(lock_fd)


class PatchedSuperblockFile(io.RawIOBase):
    """A read-only view of a file whose superblock is shown patched (the file is not changed).

    Parameters
    ----------
    path : Path
    sb : Superblock
        The superblock as read; the view shows it with the write flags off and the end of the
        file at its real length (see :func:`_patched_superblock`).
    """

    def __init__(self, path, sb):
        super().__init__()
        self._fd = os.open(path, os.O_RDONLY)
        self._pos = 0
        self._size = sb.file_size
        self._at = sb.offset
        try:
            self._patch = _patched_superblock(_read_block(self._fd, sb.offset, sb.length, path), sb)
        except BaseException:
            os.close(self._fd)
            raise

    def readable(self):
        """True."""
        return True

    def seekable(self):
        """True."""
        return True

    def seek(self, offset, whence=io.SEEK_SET):
        """Move to ``offset`` (from the start, the current position or the end)."""
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def tell(self):
        """The current position."""
        return self._pos

    def readinto(self, buffer):
        """Read into ``buffer`` from the current position; returns the bytes read."""
        data = os.pread(self._fd, len(buffer), self._pos)
        lo = max(self._pos, self._at)
        hi = min(self._pos + len(data), self._at + len(self._patch))
        if lo < hi:
            data = bytearray(data)
            data[lo - self._pos : hi - self._pos] = self._patch[lo - self._at : hi - self._at]
        buffer[: len(data)] = data
        self._pos += len(data)
        return len(data)

    def close(self):
        """Close the file descriptor (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        super().close()


class _ViewedFile(h5py.File):
    """An h5py file on a :class:`PatchedSuperblockFile` that closes the view with itself."""

    def __init__(self, view):
        super().__init__(view, "r")
        self._view = view

    def close(self):
        """Close the HDF5 file and the view."""
        try:
            super().close()
        finally:
            self._view.close()


def _h5_open(path, swmr):
    try:
        return h5py.File(path, "r", swmr=swmr)
    except OSError as exc:
        raise ParticleFileError(f"{path} cannot be opened as an HDF5 file: {exc}") from None


def _committed_chunks_inside(f, sb, path, frame_datasets):
    """Raise unless every chunk of the committed frames lies inside the file."""
    n = min(f[name].shape[0] for name in frame_datasets)
    for name in frame_datasets:
        outside = []

        def visit(info, outside=outside):
            if info.chunk_offset[0] < n and info.byte_offset + info.size > sb.file_size:
                outside.append(info.chunk_offset[0])

        f[name].id.chunk_iter(visit)
        if outside:
            raise ParticleFileError(
                f"{path} is truncated: {sb.file_size} bytes on disk, but its HDF5 superblock "
                f"says {sb.eof}, and frame {min(outside)} of /{name} lies past the end; it "
                "cannot be read"
            )


def open_killed_run_file(path, *, frame_datasets, repair=True, writer_lock_held=False):
    """Open a run file whose writer died with its "open for writing" flags set.

    Parameters
    ----------
    path : str or Path
    frame_datasets : sequence of str
        The datasets whose first axis counts frames; a frame is committed once all of them
        hold it. A file shorter than its superblock says is read only if every chunk of the
        committed frames lies inside it.
    repair : bool, optional
        Clear the flags in place where that is safe (:func:`clear_stale_flags`).
    writer_lock_held : bool, optional
        The caller holds the writer's sidecar lock (a resuming writer).

    Returns
    -------
    h5py.File
        Opened in plain (non-SWMR) mode: directly, or through a
        :class:`PatchedSuperblockFile`.

    Raises
    ------
    ParticleFileError
        Not HDF5, damaged, or truncated (a committed frame lies past the end of the file).
    """
    path = Path(path)
    if repair and clear_stale_flags(path, writer_lock_held=writer_lock_held):
        return _h5_open(path, swmr=False)  # the flags are clear now (or were by then)
    sb = read_superblock(path, strict=False)
    if not sb.open_for_writing:  # cleared meanwhile by another reader
        if sb.file_size < sb.eof:
            raise _truncated(path, sb)
        return _h5_open(path, swmr=False)
    view = PatchedSuperblockFile(path, sb)
    try:
        f = _ViewedFile(view)
    except OSError as exc:
        view.close()
        raise ParticleFileError(f"{path} cannot be opened as an HDF5 file: {exc}") from None
    if sb.file_size < sb.eof:
        try:
            _committed_chunks_inside(f, sb, path, frame_datasets)
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            f.close()
            if isinstance(exc, ParticleFileError):
                raise
            raise _truncated(path, sb) from None
    return f


def open_run_file(path, *, frame_datasets, repair=True):
    """Open a particle run file read-only without any risk of a hang (see the module text).

    Parameters
    ----------
    path : str or Path
    frame_datasets : sequence of str
        The datasets whose first axis counts frames (see :func:`open_killed_run_file`).
    repair : bool, optional
        Clear the stale flags of a killed writer (so that plain HDF5 programs read the file
        again). False: change nothing.

    Returns
    -------
    h5py.File

    Raises
    ------
    ParticleFileError
        Missing, empty, not HDF5, damaged, truncated, or still being opened by its writer.
    """
    path = Path(path)
    sb = read_superblock(path, strict=False)
    if not sb.open_for_writing:
        if sb.file_size < sb.eof:
            raise _truncated(path, sb)
        return _h5_open(path, swmr=False)
    if not writer_alive(path):
        return open_killed_run_file(path, frame_datasets=frame_datasets, repair=repair)
    deadline = time.monotonic() + LIVE_WRITER_WAIT_S  # a live writer is soon in SWMR mode
    while sb.open_for_writing and not sb.swmr_writing and time.monotonic() < deadline:
        time.sleep(0.02)
        sb = read_superblock(path, strict=False)
    if sb.open_for_writing and not sb.swmr_writing:
        raise ParticleFileError(
            f"{path} is being opened by its writer (not yet for SWMR reading); try again"
        )
    return _h5_open(path, swmr=sb.swmr_writing)

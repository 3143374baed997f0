"""File-based exchange between the DEM (Python) and the coupled OpenFOAM solver demInterFoam.

Once per macro step each side writes one message into its sub-folder of the exchange folder:
the DEM ``to_fluid`` (alphaSolid, Us, Ksl), the solver ``to_dem`` (U, p, gradp, alpha.water;
resolved mode adds solidForcing, and forceDensity with the penalty forcing). A message is the
channel's data file ``fields.bin`` (float64, rewritten in place) and a JSON header written
last; the reader deletes the header as its receipt, and a named pipe wakes it. This module
holds both channels (:class:`ExchangeChannel`) and each side's endpoints.

The protocol: docs/exchange_protocol.md
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import stat
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from coupling.foam.errors import (
    ExchangeFormatError,
    ExchangeOutOfOrder,
    ExchangePeerDied,
    ExchangeTimeout,
)

TO_FLUID = "to_fluid"
TO_DEM = "to_dem"
#: Commands a message may carry.
COMMANDS = ("advance", "stop")
#: Required fields DEM -> fluid: name -> number of components.
TO_FLUID_FIELDS: dict[str, int] = {"alphaSolid": 1, "Us": 3, "Ksl": 1}
#: Required fields fluid -> DEM.
TO_DEM_FIELDS: dict[str, int] = {"U": 3, "p": 1, "gradp": 3, "alpha.water": 1}
#: Optional fields fluid -> DEM (resolved mode).
TO_DEM_OPTIONAL_FIELDS: dict[str, int] = {"forceDensity": 3, "solidForcing": 3}
#: Smallest and largest poll interval of a waiting reader, s, and the interval as a
#: fraction of the time waited so far (a geometric back-off of factor g oversleeps up to
#: g - 1 of the wait: 50 % at 1.5, a macro step's worth at 2).
POLL_FIRST_S = 1e-3
POLL_MAX_S = 50e-3
POLL_FRACTION = 0.1


#: The wake-up pipe in each channel folder.
WAKE_PIPE = "wake.fifo"


class WakePipe:
    """The wake-up hint of one channel folder: a named pipe, one byte per message.

    Parameters
    ----------
    folder : Path
        The channel folder; the pipe ``folder/wake.fifo`` is made if missing.

    Attributes
    ----------
    fd : int or None
        The pipe opened read-write and non-blocking, or None when it could not be made or
        the name is taken by something that is not a pipe (then readers only poll).
    """

    def __init__(self, folder: Path):
        self.path = Path(folder) / WAKE_PIPE
        self.fd = None
        self._poller = None
        try:
            os.mkfifo(self.path, 0o600)
        except FileExistsError:
            pass
        except OSError:
            return
        try:
            if stat.S_ISFIFO(os.lstat(self.path).st_mode):
                self.fd = os.open(self.path, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
                self._poller = select.poll()  # poll, not select: no FD_SETSIZE limit
                self._poller.register(self.fd, select.POLLIN)
        except OSError:
            self.fd = None

    def signal(self) -> None:
        """Wake the reader (a full pipe already holds wakes enough: the byte is dropped)."""
        if self.fd is not None:
            try:
                os.write(self.fd, b"\x01")
            except OSError:
                pass

    def wait(self, timeout: float) -> None:
        """Block until a byte arrives or ``timeout`` s pass, then drain the pipe."""
        if self.fd is None:
            time.sleep(timeout)
            return
        if self._poller.poll(max(0, math.ceil(1e3 * timeout))):
            self.drain()

    def drain(self) -> None:
        """Read every pending byte (non-blocking)."""
        if self.fd is None:
            return
        try:
            while os.read(self.fd, 4096):
                pass
        except OSError:  # BlockingIOError once empty
            pass

    def close(self, remove: bool = False) -> None:
        """Close the pipe; with ``remove``, delete it too (the peer's open end keeps working)."""
        if self.fd is not None:
            self._poller = None
            os.close(self.fd)
            self.fd = None
        if remove:
            try:
                if stat.S_ISFIFO(os.lstat(self.path).st_mode):
                    os.unlink(self.path)
            except OSError:
                pass

    def __del__(self):
        self.close()


def poll_interval(waited):
    """Sleep before the next poll after ``waited`` s of waiting, s (1-50 ms, a tenth of it)."""
    return min(POLL_MAX_S, max(POLL_FIRST_S, POLL_FRACTION * waited))


_FIELD_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*")
_HEADER_NAME = re.compile(r"step\.(\d{8})\.json")
_FLOAT = np.dtype("<f8")


class Peer(Protocol):
    """What the reader needs from the process on the other side (e.g. LongRunningSolver)."""

    def poll(self) -> int | None:
        """Exit status if the process ended, else None."""

    def log_tail(self, n: int = 30) -> str:
        """Last lines of the process log."""


@dataclass(frozen=True)
class StepHeader:
    """The JSON header of one message.

    Attributes
    ----------
    step : int
        Macro step number n.
    time : float
        Time t_n of the fields, s.
    n_cells : int
        Cell count of the undecomposed mesh.
    fields : dict of str to list of int
        Field name -> array shape (``[N]`` or ``[N, 3]``).
    command : str
        ``"advance"`` or ``"stop"``.
    end_time : float or None
        Target time t_{n+1} of the fluid advance, s (``to_fluid`` only).
    write : bool
        Ask the solver to write its time folder at ``end_time`` (``to_fluid`` only).
    """

    step: int
    time: float
    n_cells: int
    fields: dict[str, list[int]] = field(default_factory=dict)
    command: str = "advance"
    end_time: float | None = None
    write: bool = False

    def to_json(self) -> dict:
        """Return the header as the JSON object of the protocol."""
        out = {"step": self.step, "time": self.time}
        if self.end_time is not None:
            out["end_time"] = self.end_time
        out.update(n_cells=self.n_cells, fields=self.fields, command=self.command)
        if self.write:
            out["write"] = True
        return out

    @classmethod
    def from_json(cls, obj: Mapping, source: str = "header") -> StepHeader:
        """Build a header from its JSON object, checking types."""
        try:
            step = obj["step"]
            n_cells = obj["n_cells"]
            fields = obj["fields"]
            command = obj.get("command", "advance")
            t = float(obj["time"])
            end = obj.get("end_time")
            write = obj.get("write", False)
        except (KeyError, TypeError, ValueError) as exc:
            raise ExchangeFormatError(f"{source}: malformed exchange header: {exc!r}") from exc
        if not isinstance(step, int) or not isinstance(n_cells, int) or n_cells < 0:
            raise ExchangeFormatError(f"{source}: step and n_cells must be integers")
        if command not in COMMANDS:
            raise ExchangeFormatError(f"{source}: unknown command {command!r}")
        if not isinstance(fields, dict) or not all(
            isinstance(s, list) and all(isinstance(d, int) for d in s) for s in fields.values()
        ):
            raise ExchangeFormatError(f"{source}: 'fields' must map names to integer shapes")
        if not isinstance(write, bool):
            raise ExchangeFormatError(f"{source}: 'write' must be true or false")
        end = None if end is None else float(end)
        return cls(step, t, n_cells, dict(fields), command, end, write)


def step_header_name(step: int) -> str:
    """Return the header file name of macro step ``step`` (``step.<n:08d>.json``)."""
    return f"step.{step:08d}.json"


#: The data file of a channel, rewritten in place by each message.
DATA_FILE = "fields.bin"


def validate_field_name(name: str) -> str:
    """Return ``name`` if it is a safe field name (e.g. ``alpha.water``), else raise."""
    if not isinstance(name, str) or _FIELD_NAME.fullmatch(name) is None:
        raise ExchangeFormatError(f"invalid exchange field name {name!r}")
    return name


def _write_atomic(path: Path, data: bytes | memoryview) -> None:
    """Write ``data`` to ``path`` through ``<path>.tmp`` and an atomic rename.

    Not :mod:`dem.atomic_write`: a message header is renamed from the fixed name both peers
    know (``<header>.tmp``, cleared on restart) and without ``fsync`` (once per macro step; a
    crash loses the exchange folder's messages anyway, the checkpoint is what survives).
    """
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def _write_in_place(path: Path, chunks: list[memoryview]) -> None:
    """Write ``chunks`` one after another over the start of ``path``, cut to their size."""
    size = sum(c.nbytes for c in chunks)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        written = os.pwritev(fd, chunks, 0)
        if written != size:
            raise OSError(f"{path}: wrote {written} of {size} bytes")
        if os.fstat(fd).st_size != size:
            os.ftruncate(fd, size)
    finally:
        os.close(fd)


def exchange_dir_for_case(case_dir: Path, exchange_dir: str | Path | None = None) -> Path:
    """Return the exchange folder of a case: ``exchange_dir`` (relative to it) or ``exchange``.

    Parameters
    ----------
    case_dir : Path
        The OpenFOAM case folder.
    exchange_dir : str, Path or None
        The ``exchangeDir`` value of ``constant/couplingProperties``: absolute, or relative to
        the case; ``None`` gives ``<case>/exchange``.
    """
    case_dir = Path(case_dir)
    if exchange_dir is None:
        return case_dir / "exchange"
    text = str(exchange_dir)
    if not text or "\0" in text or any(c in text for c in "\n;\"'"):
        raise ValueError(f"invalid exchange folder {exchange_dir!r}")
    path = Path(text)
    return path if path.is_absolute() else case_dir / path


class ExchangeChannel:
    """One direction of the exchange: a folder one side writes and the other reads.

    Parameters
    ----------
    folder : Path
        The message folder (``E/to_fluid`` or ``E/to_dem``); created if missing.
    n_cells : int
        Cell count of the undecomposed mesh; every field has this many rows.
    required : dict of str to int
        Fields every ``"advance"`` message must hold, name -> components (1 or 3).
    optional : dict of str to int
        Fields a message may hold in addition.
    with_end_time : bool
        True for ``to_fluid`` (headers carry ``end_time``), False for ``to_dem``.
    """

    def __init__(
        self,
        folder: Path,
        n_cells: int,
        required: Mapping[str, int],
        optional: Mapping[str, int] | None = None,
        *,
        with_end_time: bool = False,
    ):
        if not isinstance(n_cells, int) or n_cells < 1:
            raise ValueError(f"n_cells must be a positive integer, got {n_cells!r}")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.n_cells = n_cells
        self.required = {validate_field_name(k): int(v) for k, v in required.items()}
        self.optional = {validate_field_name(k): int(v) for k, v in (optional or {}).items()}
        self.with_end_time = with_end_time
        self.wake = WakePipe(self.folder)

    def close(self, remove: bool = False) -> None:
        """Close the wake-up pipe; with ``remove`` (the end of a run) delete it and the data
        file too, so that a finished run leaves an empty folder."""
        self.wake.close(remove=remove)
        if remove:
            (self.folder / DATA_FILE).unlink(missing_ok=True)

    # -------------------------------------------------------------------- writing

    def _shape(self, name: str) -> tuple[int, ...]:
        """Return the array shape of a known field."""
        ncomp = self.required.get(name, self.optional.get(name))
        if ncomp is None:
            known = sorted({*self.required, *self.optional})
            raise ExchangeFormatError(f"unknown field {name!r} for {self.folder} (known {known})")
        return (self.n_cells,) if ncomp == 1 else (self.n_cells, ncomp)

    def write_step(
        self,
        step: int,
        time: float,
        fields: Mapping[str, np.ndarray],
        end_time: float | None = None,
        command: str = "advance",
        write: bool = False,
    ) -> StepHeader:
        """Write the message of macro step ``step``: the data file, then the header.

        Parameters
        ----------
        step : int
            Macro step number n (>= 0).
        time : float
            Time t_n of the fields, s.
        fields : mapping of str to ndarray
            Field arrays ``(n_cells,)`` or ``(n_cells, 3)``; all required fields for
            ``"advance"``, any subset (usually none) for ``"stop"``.
        end_time : float or None
            t_{n+1}, s; required in ``to_fluid`` advance messages, refused in ``to_dem``.
        command : {"advance", "stop"}
            What the reader should do next.
        write : bool
            ``to_fluid`` only: ask the solver to write its time folder at ``end_time``.

        Returns
        -------
        StepHeader
            The header written.
        """
        if not isinstance(step, int) or isinstance(step, bool) or step < 0:
            raise ValueError(f"step must be a non-negative integer, got {step!r}")
        if command not in COMMANDS:
            raise ValueError(f"command must be one of {COMMANDS}, got {command!r}")
        if not math.isfinite(time):
            raise ValueError(f"time must be finite, got {time!r}")
        if self.with_end_time:
            if command == "advance" and (end_time is None or not end_time > time):
                raise ValueError(f"advance needs end_time > time ({time}), got {end_time!r}")
        elif end_time is not None or write:
            raise ValueError(f"{self.folder.name} messages carry no end_time and no write flag")
        if command == "advance":
            missing = sorted(set(self.required) - set(fields))
            if missing:
                raise ExchangeFormatError(f"step {step}: missing fields {missing}")
        shapes: dict[str, list[int]] = {}
        chunks = []
        for name in fields:
            self._shape(validate_field_name(name))  # unknown names are refused here
        for name in (*self.required, *self.optional):  # the channel's order
            if name not in fields:
                continue
            shape = self._shape(name)
            arr = np.ascontiguousarray(fields[name], dtype=_FLOAT)
            if arr.shape != shape:
                raise ExchangeFormatError(
                    f"step {step}: field {name!r} has shape {arr.shape}, expected {shape}"
                )
            chunks.append(memoryview(arr).cast("B"))
            shapes[name] = list(shape)
        unread = self.pending_steps()
        if unread:
            raise ExchangeFormatError(
                f"step {step}: step {unread[0]} in {self.folder} is still unread; the data "
                "file is rewritten in place, so a message cannot be written ahead of the reader"
            )
        if chunks:
            _write_in_place(self.folder / DATA_FILE, chunks)
        end = None if end_time is None else float(end_time)
        header = StepHeader(step, float(time), self.n_cells, shapes, command, end, bool(write))
        payload = json.dumps(header.to_json()).encode()
        _write_atomic(self.folder / step_header_name(step), payload)
        self.wake.signal()
        return header

    # -------------------------------------------------------------------- reading

    def pending_steps(self) -> list[int]:
        """Return the step numbers whose headers are present in the folder, sorted."""
        steps = []
        for entry in os.scandir(self.folder):
            match = _HEADER_NAME.fullmatch(entry.name)
            if match:
                steps.append(int(match.group(1)))
        return sorted(steps)

    def wait_taken(self, step: int, timeout: float, peer: Peer | None = None) -> None:
        """Wait until the reader has taken this channel's message ``step`` (its header gone).

        A writer that sends its next message before reading the peer's answer (the
        pipelined coupling) calls this first: the data file is rewritten in place. Usually
        the header is long gone; otherwise it looks every 0.1 ms.

        Raises
        ------
        ExchangePeerDied
            If ``peer`` exited with the message still there.
        ExchangeTimeout
            If the message is still there after ``timeout`` s.
        """
        header = self.folder / step_header_name(step)
        deadline = time.monotonic() + timeout
        while header.exists():
            if peer is not None and peer.poll() is not None:
                raise ExchangePeerDied(
                    f"peer exited with status {peer.poll()} before taking step {step} from "
                    f"{self.folder}",
                    peer.log_tail(30),
                    peer.poll(),
                )
            if time.monotonic() > deadline:
                raise ExchangeTimeout(f"step {step} in {self.folder} not taken within {timeout} s")
            time.sleep(1e-4)

    def _check_peer(self, peer: Peer | None, step: int, header: Path) -> None:
        """Raise ExchangePeerDied if ``peer`` exited and the awaited header is absent."""
        if peer is None:
            return
        code = peer.poll()
        if code is not None and not header.exists():
            raise ExchangePeerDied(
                f"peer exited with status {code} while {self.folder} waited for step {step}",
                peer.log_tail(30),
                code,
            )

    def wait_for_step(self, step: int, timeout: float, peer: Peer | None = None) -> Path:
        """Wait until the header of ``step`` exists and return its path.

        Raises
        ------
        ExchangeOutOfOrder
            If another step's header is present while ``step`` is missing.
        ExchangePeerDied
            If ``peer`` exited first.
        ExchangeTimeout
            If nothing arrived within ``timeout`` s.
        """
        header = self.folder / step_header_name(step)
        start = time.monotonic()
        deadline = start + timeout
        while True:
            # wakes that came before the header we look for now are spent here: drained
            # before the look, a wake cannot be lost between the look and the wait
            self.wake.drain()
            if header.exists():
                return header
            others = [s for s in self.pending_steps() if s != step]
            if others:
                raise ExchangeOutOfOrder(step, others[0], str(self.folder))
            self._check_peer(peer, step, header)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if header.exists():
                    return header
                raise ExchangeTimeout(
                    f"no step {step} in {self.folder} within {timeout} s"
                    + ("" if peer is None else f"\n--- peer log ---\n{peer.log_tail(30)}")
                )
            self.wake.wait(min(poll_interval(time.monotonic() - start), remaining))

    def read_step(
        self, expected_step: int, timeout: float, peer: Peer | None = None
    ) -> tuple[StepHeader, dict[str, np.ndarray]]:
        """Wait for, read, check and delete the message of ``expected_step``.

        Parameters
        ----------
        expected_step : int
            Macro step number n the reader expects.
        timeout : float
            Longest wait, s.
        peer : Peer or None
            The writing process (e.g. a LongRunningSolver), polled while waiting.

        Returns
        -------
        header : StepHeader
            The message header.
        fields : dict of str to ndarray
            Float64 arrays ``(n_cells,)`` or ``(n_cells, 3)``.

        Raises
        ------
        ExchangeTimeout, ExchangeOutOfOrder, ExchangePeerDied, ExchangeFormatError
        """
        path = self.wait_for_step(expected_step, timeout, peer)
        try:
            header = StepHeader.from_json(json.loads(path.read_bytes()), str(path))
        except json.JSONDecodeError as exc:
            raise ExchangeFormatError(f"{path}: header is not valid JSON: {exc}") from exc
        if header.step != expected_step:
            raise ExchangeOutOfOrder(expected_step, header.step, str(self.folder))
        if header.n_cells != self.n_cells:
            raise ExchangeFormatError(
                f"{path}: n_cells {header.n_cells} differs from the mesh's {self.n_cells}"
            )
        if header.command == "advance":
            missing = sorted(set(self.required) - set(header.fields))
            if missing:
                raise ExchangeFormatError(f"{path}: missing fields {missing}")
            if self.with_end_time and header.end_time is None:
                raise ExchangeFormatError(f"{path}: advance message without end_time")
        fields: dict[str, np.ndarray] = {}
        sizes = []
        for name, shape in header.fields.items():
            expected = list(self._shape(validate_field_name(name)))
            if shape != expected:
                raise ExchangeFormatError(f"{path}: field {name!r} shape {shape} != {expected}")
            sizes.append(math.prod(shape))
        if sizes:
            data_path = self.folder / DATA_FILE
            try:
                data = np.fromfile(data_path, dtype=_FLOAT)
            except FileNotFoundError as exc:
                raise ExchangeFormatError(f"{path}: data file {data_path.name} missing") from exc
            if data.size != sum(sizes):
                raise ExchangeFormatError(
                    f"{data_path}: {data.nbytes} bytes, expected {sum(sizes) * 8} "
                    f"({', '.join(header.fields)})"
                )
            offset = 0
            for (name, shape), size in zip(header.fields.items(), sizes, strict=True):
                fields[name] = data[offset : offset + size].reshape(shape)
                offset += size
        path.unlink(missing_ok=True)  # the receipt: the writer may now rewrite the data
        return header, fields

    def clear(self) -> int:
        """Delete every message and temporary file in the folder; return how many files."""
        count = 0
        for entry in os.scandir(self.folder):
            if entry.is_file() and entry.name.endswith((".json", ".bin", ".tmp")):
                os.unlink(entry.path)
                count += 1
        return count


@dataclass
class ExchangeEndpoints:
    """Both channels of an exchange folder, seen from one side.

    Attributes
    ----------
    outgoing : ExchangeChannel
        The channel this side writes.
    incoming : ExchangeChannel
        The channel this side reads.
    """

    outgoing: ExchangeChannel
    incoming: ExchangeChannel

    def close(self, remove: bool = False) -> None:
        """Close both channels (deleting their pipes and data files with ``remove``)."""
        self.outgoing.close(remove)
        self.incoming.close(remove)


def to_fluid_channel(exchange_dir: Path, n_cells: int) -> ExchangeChannel:
    """Return the DEM -> fluid channel ``<exchange_dir>/to_fluid``."""
    return ExchangeChannel(
        Path(exchange_dir) / TO_FLUID, n_cells, TO_FLUID_FIELDS, with_end_time=True
    )


def to_dem_channel(exchange_dir: Path, n_cells: int) -> ExchangeChannel:
    """Return the fluid -> DEM channel ``<exchange_dir>/to_dem``."""
    return ExchangeChannel(
        Path(exchange_dir) / TO_DEM, n_cells, TO_DEM_FIELDS, TO_DEM_OPTIONAL_FIELDS
    )


def dem_endpoints(exchange_dir: Path, n_cells: int) -> ExchangeEndpoints:
    """Return the DEM side's channels: writes ``to_fluid``, reads ``to_dem``."""
    return ExchangeEndpoints(
        to_fluid_channel(exchange_dir, n_cells), to_dem_channel(exchange_dir, n_cells)
    )


def fluid_endpoints(exchange_dir: Path, n_cells: int) -> ExchangeEndpoints:
    """Return the fluid side's channels (for Python stand-ins of the solver in tests)."""
    return ExchangeEndpoints(
        to_dem_channel(exchange_dir, n_cells), to_fluid_channel(exchange_dir, n_cells)
    )

"""The DEM side of the exchange with a decomposed solver: one channel pair per processor.

demInterFoam on N MPI ranks opens its exchange folder relative to its own case path, so
rank r reads and writes ``<case>/processor<r>/exchange/{to_fluid,to_dem}`` with the fields
of its own cells only (the same protocol and message layout as one rank: see
:mod:`coupling.foam.exchange` and docs/exchange_protocol.md). This module presents those N
channel pairs to the coupled driver as one pair in the undecomposed cell order: a message
sent is split by ``cellProcAddressing`` (written by decomposePar) and written to every
rank's folder; a message received is read from every rank's folder and assembled.

Why per processor and not gathered by the master rank: each rank then waits for its own
message with the same poll-and-wake-pipe wait as a single rank, so no rank sits in a
spinning MPI receive while the DEM works (a master-gathered exchange keeps every other
rank in ``MPI_Recv``, which busy-polls a core in Open MPI's default settings), and the
solver needs no scatter/gather code of its own. The measured cost of the split and
assembly is in docs/coupled_mpi.md.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from coupling.foam.errors import ExchangeFormatError
from coupling.foam.exchange import (
    ExchangeChannel,
    Peer,
    StepHeader,
    dem_endpoints,
    exchange_dir_for_case,
)
from coupling.foam.fields import (
    gather_decomposed,
    processor_dirs,
    read_cell_proc_addressing,
    scatter_decomposed,
)


class _Split:
    """Per-processor channels of one direction and the cells each holds."""

    def __init__(self, channels: list[ExchangeChannel], addressing: list[np.ndarray]):
        self.channels = channels
        self.addressing = addressing
        self.n_cells = int(sum(a.size for a in addressing))

    def close(self, remove: bool = False) -> None:
        for channel in self.channels:
            channel.close(remove)

    def clear(self) -> int:
        """Delete every message and temporary file of every rank; return how many files."""
        return sum(channel.clear() for channel in self.channels)

    def pending_steps(self) -> list[int]:
        """Steps with a header waiting in any rank's folder, sorted."""
        return sorted({s for channel in self.channels for s in channel.pending_steps()})


class DecomposedOutgoing(_Split):
    """The DEM -> fluid direction of a decomposed case (:class:`ExchangeChannel`'s writer API)."""

    def write_step(
        self,
        step: int,
        time: float,
        fields: Mapping[str, np.ndarray],
        end_time: float | None = None,
        command: str = "advance",
        write: bool = False,
    ) -> StepHeader:
        """Split ``fields`` (undecomposed ``(C,)`` or ``(C, 3)``) by rank and write each rank's
        message (same step, time, command and write flag); returns the rank-0 header with the
        undecomposed cell count."""
        parts = {}
        for name, values in fields.items():
            values = np.asarray(values)
            if values.shape[0] != self.n_cells:
                raise ExchangeFormatError(
                    f"field {name!r} has {values.shape[0]} rows, the mesh {self.n_cells} cells"
                )
            parts[name] = scatter_decomposed(values, self.addressing)
        headers = []
        for rank, channel in enumerate(self.channels):
            headers.append(
                channel.write_step(
                    step,
                    time,
                    {name: split[rank] for name, split in parts.items()},
                    end_time=end_time,
                    command=command,
                    write=write,
                )
            )
        first = headers[0]
        return StepHeader(
            first.step,
            first.time,
            self.n_cells,
            first.fields,
            first.command,
            first.end_time,
            first.write,
        )

    def wait_taken(self, step: int, timeout: float, peer: Peer | None = None) -> None:
        """Wait until every rank has taken its message ``step`` (one deadline for all)."""
        deadline = time.monotonic() + timeout
        for channel in self.channels:
            channel.wait_taken(step, max(0.0, deadline - time.monotonic()), peer)


class DecomposedIncoming(_Split):
    """The fluid -> DEM direction of a decomposed case (:class:`ExchangeChannel`'s reader API)."""

    def wait_for_step(self, step: int, timeout: float, peer: Peer | None = None) -> Path:
        """Wait until every rank's header of ``step`` exists (one deadline for all); returns
        the last rank's header path."""
        deadline = time.monotonic() + timeout
        path = None
        for channel in self.channels:
            path = channel.wait_for_step(step, max(0.0, deadline - time.monotonic()), peer)
        return path

    def read_step(
        self, expected_step: int, timeout: float, peer: Peer | None = None
    ) -> tuple[StepHeader, dict[str, np.ndarray]]:
        """Read every rank's message of ``expected_step`` and assemble its fields.

        Returns
        -------
        header : StepHeader
            Rank 0's header with the undecomposed cell count and field shapes.
        fields : dict of str to ndarray
            ``(C,)`` or ``(C, 3)`` in undecomposed cell order.

        Raises
        ------
        ExchangeFormatError
            If the ranks' headers disagree on the time, command or fields (plus every error
            of :meth:`ExchangeChannel.read_step`).
        """
        deadline = time.monotonic() + timeout
        headers, parts = [], []
        for channel in self.channels:
            h, f = channel.read_step(expected_step, max(0.0, deadline - time.monotonic()), peer)
            headers.append(h)
            parts.append(f)
        first = headers[0]
        for rank, h in enumerate(headers[1:], start=1):
            if (
                h.time != first.time
                or h.command != first.command
                or set(h.fields) != set(first.fields)
            ):
                raise ExchangeFormatError(
                    f"exchange step {expected_step}: processor{rank} sent time {h.time}, "
                    f"command {h.command!r}, fields {sorted(h.fields)}; processor0 sent "
                    f"{first.time}, {first.command!r}, {sorted(first.fields)}"
                )
        fields = {
            name: gather_decomposed([p[name] for p in parts], self.addressing)
            for name in first.fields
        }
        shapes = {name: list(values.shape) for name, values in fields.items()}
        header = StepHeader(
            first.step,
            first.time,
            self.n_cells,
            shapes,
            first.command,
            first.end_time,
            first.write,
        )
        return header, fields


class DecomposedEndpoints:
    """The DEM side of a decomposed case's exchange (the interface of
    :class:`coupling.foam.exchange.ExchangeEndpoints`).

    Parameters
    ----------
    case_dir : Path
        The decomposed case (``processor<r>`` folders with ``constant/polyMesh/
        cellProcAddressing``).
    exchange_dir : str or Path or None
        The case's ``exchangeDir``, relative (inside each processor folder, as the solver
        resolves it; an absolute one raises ValueError, as the solver refuses it).

    Attributes
    ----------
    outgoing : DecomposedOutgoing
    incoming : DecomposedIncoming
    addressing : list of ndarray
        Per rank, the undecomposed index of each local cell.
    """

    def __init__(self, case_dir: Path, exchange_dir: str | Path | None = None):
        if exchange_dir is not None and Path(exchange_dir).is_absolute():
            raise ValueError(
                f"exchange folder {exchange_dir} is absolute: one folder for every rank (the "
                "solver refuses it in parallel); give it relative to the case"
            )
        case_dir = Path(case_dir)
        self.addressing = read_cell_proc_addressing(case_dir)
        procs = processor_dirs(case_dir)
        ends = [
            dem_endpoints(exchange_dir_for_case(proc, exchange_dir), int(addr.size))
            for proc, addr in zip(procs, self.addressing, strict=True)
        ]
        self.outgoing = DecomposedOutgoing([e.outgoing for e in ends], self.addressing)
        self.incoming = DecomposedIncoming([e.incoming for e in ends], self.addressing)

    @property
    def n_procs(self) -> int:
        """Number of ranks (processor folders)."""
        return len(self.addressing)

    def close(self, remove: bool = False) -> None:
        """Close every rank's channels (deleting their pipes and data files with ``remove``)."""
        self.outgoing.close(remove)
        self.incoming.close(remove)


def decomposed_channel_folders(
    case_dir: Path, exchange_dir: str | Path | None = None
) -> list[Path]:
    """Every rank's ``to_fluid`` and ``to_dem`` folder of a decomposed case (existing or not)."""
    out = []
    for proc in processor_dirs(case_dir):
        base = exchange_dir_for_case(proc, exchange_dir)
        out += [base / "to_fluid", base / "to_dem"]
    return out

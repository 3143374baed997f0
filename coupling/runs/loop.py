"""The one time loop of a run: advance to each output time, then call the frame's callbacks.

Every run driver (DEM-only and coupled) goes through :class:`TimeLoop`. For each output frame
``k`` from the first still to write to the last:

1. ``advance(k)`` brings the run to frame k's time (the driver's stepper: DEM steps in chunks
   with the fluid loads of :mod:`coupling.runs.fluid_forces`, or macro steps of the coupled
   exchange); it returns True when a stop signal (SIGINT/SIGTERM, :mod:`coupling.runs.signals`)
   came first, and the loop then calls ``on_signal(k)``, which writes a final checkpoint and
   raises (``k`` is the frame the run would have written next);
2. the frame's callbacks, in the order the driver lists them; each gets the :class:`Frame`.
   The DEM driver's order (:meth:`coupling.runs.dem_driver.DemRun.frame_callbacks`): remove
   bodies that left the domain, write the output frame, stop for bodies that left, progress
   line, rest watch, checkpoint, stop at rest;
3. if a callback set :attr:`Frame.stop` (the deposit is at rest), the loop ends after this frame;
4. after the last frame, ``finish()`` if the driver gave one (the coupled run's stop of the
   solver and its final checkpoint).

The stop signals are armed for the whole loop (``finish`` included), so a signal during output
or a checkpoint is seen at the next frame's advance, never as a KeyboardInterrupt in the middle
of a write.

:class:`CheckpointSchedule` holds the one rule for when a checkpoint falls due: at the first
output frame at or past each multiple of ``run.checkpoint_interval``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol


@dataclass
class Frame:
    """One output frame of the loop, handed to each callback.

    Attributes
    ----------
    index : int
        The frame's index k (0 = the start).
    last : bool
        The run's last frame (``time.end``).
    at_rest : bool
        Set by the rest watch: the deposit has been at rest for ``time.rest_hold``.
    stop : bool
        Set by a callback: the loop ends after this frame's callbacks.
    """

    index: int
    last: bool
    at_rest: bool = False
    stop: bool = False


class StopFlag(Protocol):
    """What the loop needs of :class:`coupling.runs.signals.StopSignals`."""

    armed: bool


class TimeLoop:
    """Advance frame by frame and call the frame callbacks in a fixed order.

    Parameters
    ----------
    advance : callable
        ``advance(k) -> bool``: bring the run to frame ``k``'s time; True if a stop signal
        came first.
    callbacks : sequence of callable
        ``callback(frame)``, called in this order after each frame's advance.
    signals : StopFlag
        Armed for the whole loop.
    on_signal : callable
        ``on_signal(k)`` after an advance that a signal stopped; it must raise.
    finish : callable, optional
        ``finish()`` once after the last frame (also after a stop at rest).
    """

    def __init__(
        self,
        advance: Callable[[int], bool],
        callbacks: Sequence[Callable[[Frame], None]],
        signals: StopFlag,
        on_signal: Callable[[int], None],
        finish: Callable[[], None] | None = None,
    ):
        self.advance = advance
        self.callbacks = tuple(callbacks)
        self.signals = signals
        self.on_signal = on_signal
        self.finish = finish

    def run(self, first: int, last: int) -> Frame | None:
        """Frames ``first`` to ``last`` (inclusive); returns the last frame done (None if none)."""
        frame = None
        self.signals.armed = True
        try:
            for k in range(first, last + 1):
                if self.advance(k):
                    self.on_signal(k)
                    raise RuntimeError("on_signal must raise")  # pragma: no cover
                frame = Frame(k, last=k == last)
                for callback in self.callbacks:
                    callback(frame)
                if frame.stop:
                    break
            if self.finish is not None:
                self.finish()
        finally:
            self.signals.armed = False
        return frame


class CheckpointSchedule:
    """When a checkpoint falls due: at the first output frame at or past each multiple of
    ``interval`` (s) after the one of the last checkpoint (or of the start).

    Parameters
    ----------
    interval : float
        ``run.checkpoint_interval``, s (<= 0: never due).
    t_start : float
        The run's (or the resumed run's) start time, s.
    """

    def __init__(self, interval: float, t_start: float):
        self.interval = float(interval)
        self.index = self._index(t_start) if self.interval > 0 else 0

    def _index(self, t: float) -> int:
        return math.floor(t / self.interval + 1e-9)

    @property
    def enabled(self) -> bool:
        """True if the run writes checkpoints at all."""
        return self.interval > 0

    def due(self, t: float) -> bool:
        """True if a checkpoint falls due at time ``t`` (s)."""
        return self.interval > 0 and self._index(t) > self.index

    def taken(self, t: float) -> None:
        """Record a checkpoint at time ``t`` (s)."""
        if self.interval > 0:
            self.index = self._index(t)

"""SIGINT and SIGTERM during a run: a flag while it is safe to finish the step, else at once.

One handler for every run driver (DEM-only, coupled, fluid-only). While ``armed`` (the time
loop, where the driver looks at :attr:`StopSignals.signum` between steps and stops cleanly
with a final checkpoint) a signal only sets the flag; outside it (packing, set-up) it raises
the driver's interruption at once, as Python's default handler raises KeyboardInterrupt.
Installed in the main thread only (Python allows handlers nowhere else).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable


def _keyboard_interrupt(signum: int) -> BaseException:
    return KeyboardInterrupt()


class StopSignals:
    """Context manager that owns the SIGINT/SIGTERM handlers of one run.

    Parameters
    ----------
    interrupt : callable, optional
        ``interrupt(signum)`` returns the exception raised by a signal while not ``armed``
        (default: KeyboardInterrupt).
    """

    def __init__(self, interrupt: Callable[[int], BaseException] = _keyboard_interrupt):
        self.signum: int | None = None
        self.armed = False
        self._interrupt = interrupt
        self._previous: dict[int, object] = {}

    def _handler(self, signum, frame):
        if self.signum is None:
            self.signum = signum
        if not self.armed:
            raise self._interrupt(signum)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

"""Progress lines with an ETA for long runs (to stderr, at most every few seconds)."""

import sys
import time


class Progress:
    """Report the progress of a run from simulated time.

    Parameters
    ----------
    label : str
    t_start, t_end : float
        Simulated time span, s.
    every : float
        Wall seconds between lines.
    stream : file, optional
    """

    def __init__(self, label, t_start, t_end, every=5.0, stream=None):
        self.label = label
        self.t0 = t_start
        self.t1 = t_end
        self.every = every
        self.stream = stream or sys.stderr
        self.wall0 = time.monotonic()
        self._last = -1e9

    def restart(self, t_start):
        """Start the ETA clock now, from simulated time ``t_start`` (after set-up)."""
        self.t0 = t_start
        self.wall0 = time.monotonic()

    def update(self, t, extra="", force=False):
        """Print a line if ``every`` seconds passed since the last one (or ``force``)."""
        now = time.monotonic()
        if not force and now - self._last < self.every:
            return
        self._last = now
        done = (t - self.t0) / max(self.t1 - self.t0, 1e-300)
        elapsed = now - self.wall0
        eta = elapsed * (1.0 - done) / done if done > 0 else float("nan")
        print(
            f"[{self.label}] t = {t:.4g} / {self.t1:.4g} s ({100 * done:5.1f} %), "
            f"wall {elapsed:7.1f} s, ETA {eta:7.1f} s {extra}",
            file=self.stream,
            flush=True,
        )

    def message(self, text):
        """Print a free-form line."""
        print(f"[{self.label}] {text}", file=self.stream, flush=True)

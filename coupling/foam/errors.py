"""Exception classes of the OpenFOAM environment, runner, field I/O and exchange modules.

Every error that names an external program carries the program name and the tail of its
log, so a failed run is never silent. The hierarchy lets callers catch all OpenFOAM
problems (:class:`FoamError`) or all coupling-exchange problems (:class:`ExchangeError`)
at once.
"""

from __future__ import annotations


class FoamError(RuntimeError):
    """Base class of every OpenFOAM-related error raised by gravelfoam."""


class FoamNotInstalledError(FoamError):
    """OpenFOAM (or the project's compiled solver) is not installed where expected."""


class FoamAppError(FoamError):
    """An OpenFOAM application failed, timed out, or could not be started.

    Parameters
    ----------
    app : str
        Name of the application (e.g. ``"blockMesh"``).
    message : str
        What went wrong (exit status, timeout, ...).
    log_tail : str
        The last lines of the application's ``log.<app>`` file ("" if none).
    returncode : int or None
        Exit status; ``None`` for a timeout or a failure to start.
    """

    def __init__(self, app: str, message: str, log_tail: str = "", returncode: int | None = None):
        self.app = app
        self.log_tail = log_tail
        self.returncode = returncode
        text = f"{app}: {message}"
        if log_tail:
            text += f"\n--- last lines of log.{app} ---\n{log_tail}"
        super().__init__(text)


class FoamFormatError(FoamError, ValueError):
    """An OpenFOAM file could not be parsed (unexpected token, size mismatch, ...)."""


class ExchangeError(RuntimeError):
    """Base class of the coupling exchange-protocol errors."""


class ExchangeTimeout(ExchangeError, TimeoutError):
    """The expected message did not arrive within the timeout."""


class ExchangeOutOfOrder(ExchangeError):
    """A message with another step number than the expected one was found."""

    def __init__(self, expected: int, found: int, folder: str):
        self.expected = expected
        self.found = found
        super().__init__(
            f"exchange out of order in {folder}: expected step {expected}, found step {found}"
        )


class ExchangePeerDied(ExchangeError):
    """The peer process exited while this side was waiting for its message.

    Parameters
    ----------
    message : str
        Description (which step was awaited, the peer's exit status).
    log_tail : str
        The last lines of the peer's log ("" if unknown).
    returncode : int or None
        Exit status of the peer.
    """

    def __init__(self, message: str, log_tail: str = "", returncode: int | None = None):
        self.log_tail = log_tail
        self.returncode = returncode
        text = message
        if log_tail:
            text += f"\n--- last lines of the peer log ---\n{log_tail}"
        super().__init__(text)


class ExchangeFormatError(ExchangeError, ValueError):
    """A message is malformed: bad header, wrong field size, unknown field."""

"""Run OpenFOAM applications on a case folder: one-shot, decomposed (MPI) and long-running.

Every application is started without a shell, with the environment of
:func:`coupling.foam.env.foam_environment`, as ``<app> -case <case_dir> <args...>`` (plus
``mpirun -np N ... -parallel`` for ``n_procs > 1``). Standard output and error go to
``<case_dir>/log.<app>``. A non-zero exit or a timeout raises
:class:`coupling.foam.errors.FoamAppError`, which names the application and quotes the last lines
of its log.

Each child runs in its own session (process group), so a timeout or
:meth:`LongRunningSolver.stop` terminates the whole group (``mpirun`` and all its ranks) and
leaves no orphans. As root, Open MPI refuses to start unless ``--allow-run-as-root`` is given;
``--oversubscribe`` lets a case use more ranks than cores (useful on small machines).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

from coupling.foam.env import find_app, foam_environment
from coupling.foam.errors import FoamAppError, FoamNotInstalledError
from dem.atomic_write import write_text_atomic

_APP_NAME = re.compile(r"[A-Za-z0-9_]+")
#: Number of log lines quoted in error messages.
LOG_TAIL_LINES = 30
_TAIL_BYTES = 64 * 1024
#: Decomposition methods :func:`decompose` accepts.
DECOMPOSITION_METHODS = ("simple", "hierarchical", "scotch")


def validate_app_name(app: str) -> str:
    """Return ``app`` if it is a bare application name (``[A-Za-z0-9_]+``), else raise.

    Raises
    ------
    ValueError
        If the name is empty, not a string, or contains anything else (path separators, ...).
    """
    if not isinstance(app, str) or _APP_NAME.fullmatch(app) is None:
        raise ValueError(f"invalid OpenFOAM application name {app!r} (allowed: [A-Za-z0-9_]+)")
    return app


def _validate_args(args: Sequence[str]) -> list[str]:
    """Return ``args`` as a list after checking each one is a string without NUL characters."""
    if isinstance(args, str | bytes):
        raise TypeError("args must be a sequence of strings, not a single string")
    out = []
    for arg in args:
        if not isinstance(arg, str):
            raise TypeError(f"application argument {arg!r} is not a string")
        if "\0" in arg:
            raise ValueError(f"application argument {arg!r} contains a NUL character")
        out.append(arg)
    return out


_ENV_NAME = re.compile(r"[A-Z][A-Z0-9_]*")


def _validate_env(env: Mapping[str, str] | None) -> dict[str, str]:
    """Return the extra environment as a dict; raise for a bad name or value."""
    out = {}
    for name, value in (env or {}).items():
        if not isinstance(name, str) or _ENV_NAME.fullmatch(name) is None:
            raise ValueError(f"environment variable name {name!r} is not [A-Z][A-Z0-9_]*")
        if not isinstance(value, str) or "\0" in value or "\n" in value:
            raise ValueError(f"environment variable {name}: bad value {value!r}")
        out[name] = value
    return out


def _validate_case_dir(case_dir: Path) -> Path:
    """Return the absolute case folder; raise if it does not exist."""
    case = Path(case_dir).resolve()
    if not case.is_dir():
        raise FileNotFoundError(f"OpenFOAM case folder {case} does not exist")
    return case


def _validate_n_procs(n_procs: int | None) -> int:
    """Return the number of MPI ranks (1 for ``None``); raise for a non-positive count."""
    if n_procs is None:
        return 1
    if isinstance(n_procs, bool) or not isinstance(n_procs, int) or n_procs < 1:
        raise ValueError(f"n_procs must be a positive integer, got {n_procs!r}")
    return n_procs


def mpirun_prefix(n_procs: int, env: dict[str, str]) -> list[str]:
    """Return the ``mpirun`` command prefix for ``n_procs`` local ranks.

    Parameters
    ----------
    n_procs : int
        Number of MPI ranks.
    env : dict
        Environment whose ``PATH`` is searched for ``mpirun``.
    """
    try:
        mpirun = find_app("mpirun", env)
    except FoamNotInstalledError as exc:
        raise FoamNotInstalledError(f"mpirun not found (install openmpi-bin): {exc}") from exc
    prefix = [str(mpirun), "-np", str(n_procs), "--oversubscribe"]
    if os.geteuid() == 0:
        prefix.append("--allow-run-as-root")
    return prefix


def build_command(
    app: str, case_dir: Path, args: Sequence[str] = (), n_procs: int | None = None
) -> list[str]:
    """Return the argument vector that runs ``app`` on ``case_dir`` (validated, no shell).

    Parameters
    ----------
    app : str
        Bare application name.
    case_dir : Path
        Existing case folder.
    args : sequence of str
        Extra arguments, passed verbatim.
    n_procs : int or None
        MPI ranks; ``> 1`` wraps the command in ``mpirun`` and adds ``-parallel``.
    """
    validate_app_name(app)
    extra = _validate_args(args)
    case = _validate_case_dir(case_dir)
    n = _validate_n_procs(n_procs)
    env = foam_environment()
    cmd = [str(find_app(app, env)), "-case", str(case), *extra]
    if n > 1:
        cmd = [*mpirun_prefix(n, env), *cmd, "-parallel"]
    return cmd


def read_log_tail(log_path: Path, n_lines: int = LOG_TAIL_LINES) -> str:
    """Return the last ``n_lines`` lines of a log file ("" if it does not exist)."""
    try:
        with open(log_path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - _TAIL_BYTES))
            data = fh.read()
    except OSError:
        return ""
    lines = data.decode("utf-8", "replace").splitlines()
    return "\n".join(lines[-n_lines:]) if n_lines > 0 else ""


def _kill_group(pgid: int, sig: int) -> bool:
    """Send ``sig`` to process group ``pgid``; return False if the group no longer exists."""
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False
    return True


def _terminate_group(proc: subprocess.Popen, timeout: float) -> None:
    """SIGTERM the process group of ``proc``, SIGKILL it after ``timeout`` s, reap the leader."""
    pgid = proc.pid
    if proc.poll() is None:
        _kill_group(pgid, signal.SIGTERM)
        try:
            proc.wait(timeout=max(0.0, timeout))
        except subprocess.TimeoutExpired:
            pass
    # Members of the group (e.g. MPI ranks) may outlive the leader: kill what is left.
    _kill_group(pgid, signal.SIGKILL)
    proc.wait()


def run_app(
    app: str,
    case_dir: Path,
    args: Sequence[str] = (),
    *,
    n_procs: int | None = None,
    timeout: float | None = None,
) -> Path:
    """Run an OpenFOAM application to completion on a case; log to ``<case_dir>/log.<app>``.

    Parameters
    ----------
    app : str
        Bare application name (``[A-Za-z0-9_]+``), found on the OpenFOAM ``PATH``.
    case_dir : Path
        Existing case folder.
    args : sequence of str
        Extra command-line arguments (strings, no shell interpretation).
    n_procs : int or None
        MPI ranks; ``> 1`` runs ``mpirun -np n_procs ... -parallel`` (the case must be
        decomposed first, see :func:`decompose`).
    timeout : float or None
        Wall-clock limit in s; on expiry the whole process group is killed.

    Returns
    -------
    Path
        The log file ``<case_dir>/log.<app>``.

    Raises
    ------
    FoamAppError
        Non-zero exit status, timeout, or failure to start; quotes the log tail.
    FoamNotInstalledError
        If OpenFOAM or the application is not installed.
    """
    cmd = build_command(app, case_dir, args, n_procs)
    case = Path(cmd[cmd.index("-case") + 1])
    log_path = case / f"log.{app}"
    env = {**foam_environment(), "PWD": str(case)}  # OpenFOAM warns if PWD is not cwd
    with open(log_path, "wb") as log:
        try:
            proc = subprocess.Popen(
                cmd,
                cwd=case,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        except OSError as exc:
            raise FoamAppError(app, f"could not be started: {exc}") from exc
        try:
            returncode = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            _terminate_group(proc, timeout=2.0)
            raise FoamAppError(
                app, f"timed out after {timeout} s (case {case})", read_log_tail(log_path)
            ) from None
        except BaseException:
            _terminate_group(proc, timeout=2.0)
            raise
    if returncode != 0:
        raise FoamAppError(
            app,
            f"exited with status {returncode} (case {case})",
            read_log_tail(log_path),
            returncode,
        )
    return log_path


def _simple_split(n_procs: int) -> tuple[int, int, int]:
    """Return a near-cubic factorisation (nx, ny, nz) of ``n_procs`` with nx >= ny >= nz."""
    best = (n_procs, 1, 1)
    for nz in range(1, n_procs + 1):
        if n_procs % nz:
            continue
        for ny in range(nz, n_procs // nz + 1):
            if (n_procs // nz) % ny:
                continue
            nx = n_procs // (nz * ny)
            if nx >= ny and max(nx, ny, nz) < max(best):
                best = (nx, ny, nz)
    return best


def decompose_par_dict_text(
    n_procs: int, method: str = "simple", n: tuple[int, int, int] | None = None
) -> str:
    """Return the text of a ``system/decomposeParDict``.

    Parameters
    ----------
    n_procs : int
        Number of subdomains.
    method : {"simple", "hierarchical", "scotch"}
        Decomposition method. Debian's v1912 package ships only a stub of the scotch
        library ("Attempted to use <scotch> without the scotchDecomp library loaded"), so the
        default is ``simple``; ``scotch`` works only with a real libscotchDecomp.
    n : tuple of int or None
        Subdomains per direction for ``simple``/``hierarchical`` (product must equal
        ``n_procs``); ``None`` picks a near-cubic split.
    """
    n_procs = _validate_n_procs(n_procs)
    if method not in DECOMPOSITION_METHODS:
        raise ValueError(f"decomposition method {method!r} not in {DECOMPOSITION_METHODS}")
    lines = [
        "FoamFile",
        "{",
        "    version     2.0;",
        "    format      ascii;",
        "    class       dictionary;",
        '    location    "system";',
        "    object      decomposeParDict;",
        "}",
        "",
        f"numberOfSubdomains {n_procs};",
        "",
        f"method          {method};",
        "",
    ]
    if method in ("simple", "hierarchical"):
        split = _simple_split(n_procs) if n is None else tuple(int(v) for v in n)
        if len(split) != 3 or split[0] * split[1] * split[2] != n_procs or min(split) < 1:
            raise ValueError(f"simple split {split} does not multiply to {n_procs}")
        lines += ["coeffs", "{", f"    n           ({split[0]} {split[1]} {split[2]});"]
        if method == "hierarchical":
            lines.append("    order       xyz;")
        lines += ["}", ""]
    return "\n".join(lines) + "\n"


def decompose(
    case_dir: Path,
    n_procs: int,
    method: str = "simple",
    *,
    n: tuple[int, int, int] | None = None,
    timeout: float | None = None,
) -> Path:
    """Write ``system/decomposeParDict`` and run ``decomposePar -force`` on the case.

    Parameters
    ----------
    case_dir : Path
        Case folder with a mesh and initial fields.
    n_procs : int
        Number of subdomains (processor folders).
    method : {"simple", "hierarchical", "scotch"}
        Decomposition method (see :func:`decompose_par_dict_text`).
    n : tuple of int or None
        Split per direction for ``simple``/``hierarchical``.
    timeout : float or None
        Wall-clock limit in s.

    Returns
    -------
    Path
        The log ``log.decomposePar``.
    """
    case = _validate_case_dir(case_dir)
    text = decompose_par_dict_text(n_procs, method, n)
    write_text_atomic(case / "system" / "decomposeParDict", text)
    return run_app("decomposePar", case, ["-force"], timeout=timeout)


def reconstruct(case_dir: Path, args: Sequence[str] = (), *, timeout: float | None = None) -> Path:
    """Run ``reconstructPar`` on a decomposed case (``args`` e.g. ``["-latestTime"]``).

    Returns
    -------
    Path
        The log ``log.reconstructPar``.
    """
    return run_app("reconstructPar", case_dir, args, timeout=timeout)


class LongRunningSolver:
    """An OpenFOAM solver running in the background for a whole coupled run.

    The solver runs in its own process group with output in ``<case_dir>/log.<app>``;
    :meth:`stop` ends the whole group (SIGTERM, then SIGKILL), and so does garbage
    collection or interpreter exit if the caller forgot. Use as a context manager::

        with LongRunningSolver("demInterFoam", case) as solver:
            ...  # exchange messages, check solver.is_alive

    Parameters
    ----------
    app : str
        Bare application name.
    case_dir : Path
        Existing case folder.
    args : sequence of str
        Extra command-line arguments.
    n_procs : int or None
        MPI ranks (``> 1``: ``mpirun ... -parallel`` on a decomposed case).
    append_log : bool
        Append to ``log.<app>`` instead of replacing it (a restarted run keeps the log of
        the run before).
    env : mapping of str to str or None
        Variables added to the OpenFOAM environment of the solver (names
        ``[A-Z][A-Z0-9_]*``, values without NUL or newline).
    """

    def __init__(
        self,
        app: str,
        case_dir: Path,
        args: Sequence[str] = (),
        n_procs: int | None = None,
        append_log: bool = False,
        env: Mapping[str, str] | None = None,
    ):
        self.app = validate_app_name(app)
        self.case_dir = _validate_case_dir(case_dir)
        self.args = _validate_args(args)
        self.n_procs = _validate_n_procs(n_procs)
        self.log_path = self.case_dir / f"log.{app}"
        self.append_log = bool(append_log)
        self.extra_env = _validate_env(env)
        self._proc: subprocess.Popen | None = None
        self._log = None
        self._finalizer: weakref.finalize | None = None
        self.start_time: float | None = None

    @property
    def pid(self) -> int | None:
        """Process id of the started command (``mpirun`` in parallel), or ``None``."""
        return None if self._proc is None else self._proc.pid

    @property
    def returncode(self) -> int | None:
        """Exit status once the process has ended, else ``None``."""
        return self.poll()

    def start(self) -> LongRunningSolver:
        """Start the solver; return ``self``.

        Raises
        ------
        RuntimeError
            If it was already started.
        FoamAppError
            If the program cannot be started.
        """
        if self._proc is not None:
            raise RuntimeError(f"{self.app} was already started")
        cmd = build_command(self.app, self.case_dir, self.args, self.n_procs)
        self._log = open(self.log_path, "ab" if self.append_log else "wb")  # noqa: SIM115
        if self.append_log and self._log.tell() > 0:
            self._log.write(f"\n--- gravelfoam: {self.app} restarted ---\n".encode())
            self._log.flush()
        try:
            self._proc = subprocess.Popen(
                cmd,
                cwd=self.case_dir,
                env={**foam_environment(), **self.extra_env, "PWD": str(self.case_dir)},
                stdin=subprocess.DEVNULL,
                stdout=self._log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        except OSError as exc:
            self._log.close()
            raise FoamAppError(self.app, f"could not be started: {exc}") from exc
        self.start_time = time.monotonic()
        self._finalizer = weakref.finalize(self, _terminate_group, self._proc, 1.0)
        return self

    def poll(self) -> int | None:
        """Return the exit status if the solver has ended, else ``None`` (also before start)."""
        return None if self._proc is None else self._proc.poll()

    @property
    def is_alive(self) -> bool:
        """True while the started solver process is running."""
        return self._proc is not None and self._proc.poll() is None

    def log_tail(self, n: int = LOG_TAIL_LINES) -> str:
        """Return the last ``n`` lines of ``log.<app>``."""
        if self._log is not None and not self._log.closed:
            self._log.flush()
        return read_log_tail(self.log_path, n)

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the solver to exit by itself and return its status.

        Raises
        ------
        FoamAppError
            If it does not exit within ``timeout`` s (the solver is then stopped).
        """
        if self._proc is None:
            raise RuntimeError(f"{self.app} was not started")
        try:
            code = self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise FoamAppError(
                self.app, f"did not exit within {timeout} s; stopped", self.log_tail()
            ) from None
        self._close_log()
        return code

    def check_success(self) -> None:
        """Raise :class:`FoamAppError` with the log tail if the solver exited non-zero."""
        code = self.poll()
        if code is not None and code != 0:
            raise FoamAppError(self.app, f"exited with status {code}", self.log_tail(), code)

    def stop(self, timeout: float = 10.0) -> int | None:
        """Stop the solver: SIGTERM to its process group, SIGKILL after ``timeout`` s.

        Returns
        -------
        int or None
            The exit status (negative signal number if killed), ``None`` if never started.
        """
        if self._proc is None:
            return None
        _terminate_group(self._proc, timeout)
        if self._finalizer is not None:
            self._finalizer.detach()
        self._close_log()
        return self._proc.returncode

    def _close_log(self) -> None:
        """Close the log file handle held for the child."""
        if self._log is not None and not self._log.closed:
            self._log.close()

    def __enter__(self) -> LongRunningSolver:
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = "not started" if self._proc is None else f"pid {self._proc.pid}"
        return f"LongRunningSolver({self.app!r}, {str(self.case_dir)!r}, {state})"

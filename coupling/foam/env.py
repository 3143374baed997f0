"""The process environment that OpenFOAM v1912 (Debian package) applications need.

Debian installs the binaries in ``/usr/bin``, the libraries in ``/usr/lib`` and the etc files in
``/usr/share/openfoam/etc``. The binaries find their etc files (``controlDict``, ``cellModels``,
...) through ``WM_PROJECT_DIR``; without it every application stops with "Could not find
mandatory etc entry". The packaged ``etc/bashrc`` is only partly usable (it calls
``bin/foamEtcFile``, which Debian does not ship), so the environment is built in two stages:

1. ``etc/bashrc`` is sourced by ``bash --noprofile --norc -c`` with a fixed command string and
   the resulting environment is read back NUL-separated (``env -0``); if that fails, the plain
   ``export NAME=value`` lines of the file are parsed instead.
2. The variables the broken helper scripts failed to set are filled in explicitly
   (``WM_PROJECT_DIR``, ``FOAM_API``, ``FOAM_ETC``, ``FOAM_APPBIN``, ``FOAM_LIBBIN``), and the
   project-local build folder of the coupled solver is prepended: ``build/foam/bin`` to
   ``PATH`` (also ``FOAM_USER_APPBIN``) and ``build/foam/lib`` to ``LD_LIBRARY_PATH`` (also
   ``FOAM_USER_LIBBIN``).

The result is computed once per process (cached) and every call returns a fresh copy, so no
caller can change what the next one gets. Variables ``WM_*``/``FOAM_*`` inherited from the
calling shell (e.g. another OpenFOAM sourced by the user) are dropped first.
"""

from __future__ import annotations

import functools
import getpass
import os
import re
import shutil
import subprocess
from pathlib import Path

from coupling.foam.errors import FoamNotInstalledError

#: Installation folder of the Debian OpenFOAM package (its ``etc`` lives below).
OPENFOAM_PROJECT_DIR = Path("/usr/share/openfoam")
#: Folder of the packaged OpenFOAM binaries.
OPENFOAM_APPBIN = Path("/usr/bin")
#: Folder of the packaged OpenFOAM libraries.
OPENFOAM_LIBBIN = Path("/usr/lib")
#: API level of the packaged release (v1912).
OPENFOAM_API = "1912"
#: An application that every OpenFOAM installation has; used to detect the installation.
PROBE_APP = "blockMesh"

# Fixed command string: the bashrc path arrives as $1 and the positional parameters are then
# cleared, because etc/bashrc forwards "$@" to its helpers as configuration overrides.
_SOURCE_COMMAND = 'f="$1"; set --; . "$f" >/dev/null 2>&1; env -0'
_EXPORT_LINE = re.compile(r"^\s*export\s+([A-Z_][A-Z0-9_]*)=([A-Za-z0-9_.+-]*)\s*(?:#.*)?$")
_INSTALL_HINT = "run `make openfoam`"


def project_root() -> Path:
    """Return the root folder of the gravelfoam checkout (the folder holding ``coupling``)."""
    return Path(__file__).resolve().parents[2]


def foam_build_dir() -> Path:
    """The OpenFOAM build folder: ``<build>/foam`` (:func:`coupling.foam.paths.build_dir`)."""
    from coupling.foam.paths import build_dir

    return build_dir() / "foam"


def user_appbin() -> Path:
    """Return the folder of the project's compiled OpenFOAM applications (``build/foam/bin``)."""
    return foam_build_dir() / "bin"


def user_libbin() -> Path:
    """Return the folder of the project's compiled OpenFOAM libraries (``build/foam/lib``)."""
    return foam_build_dir() / "lib"


def _login_name() -> str:
    """Return the login name of the current user ("user" if it cannot be determined)."""
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "user"


def _prepend_path(value: str | None, folder: Path) -> str:
    """Return the ``:``-separated search path ``value`` with ``folder`` first (no duplicate)."""
    parts = [p for p in (value or "").split(":") if p and p != str(folder)]
    return ":".join([str(folder), *parts])


def _clean_base_environment(base: dict[str, str]) -> dict[str, str]:
    """Drop inherited OpenFOAM variables (``WM_*``, ``FOAM_*``) from a copy of ``base``."""
    return {k: v for k, v in base.items() if not k.startswith(("WM_", "FOAM_"))}


def _source_bashrc(bashrc: Path, base: dict[str, str]) -> dict[str, str] | None:
    """Source ``bashrc`` in a clean bash and return the environment it leaves, or ``None``."""
    bash = shutil.which("bash", path=base.get("PATH", os.defpath))
    if bash is None:
        return None
    try:
        proc = subprocess.run(
            [bash, "--noprofile", "--norc", "-c", _SOURCE_COMMAND, "gravelfoam-env", str(bashrc)],
            env=base,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            timeout=60,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    env: dict[str, str] = {}
    for entry in proc.stdout.split(b"\0"):
        name, sep, value = entry.decode("utf-8", "surrogateescape").partition("=")
        if sep and name and not name.startswith("BASH_FUNC_"):
            env[name] = value
    for transient in ("_", "SHLVL", "PWD", "OLDPWD"):
        env.pop(transient, None)
    return env


def _parse_bashrc_exports(bashrc: Path, base: dict[str, str]) -> dict[str, str]:
    """Fallback: apply the literal ``export NAME=value`` lines of ``bashrc`` to ``base``."""
    env = dict(base)
    for line in bashrc.read_text(errors="replace").splitlines():
        match = _EXPORT_LINE.match(line)
        if match:
            env[match.group(1)] = match.group(2)
    return env


def build_foam_environment(
    project_dir: Path = OPENFOAM_PROJECT_DIR,
    base: dict[str, str] | None = None,
    appbin: Path = OPENFOAM_APPBIN,
    libbin: Path = OPENFOAM_LIBBIN,
    build_dir: Path | None = None,
) -> dict[str, str]:
    """Build (uncached) the OpenFOAM environment; see :func:`foam_environment`.

    Parameters
    ----------
    project_dir : Path
        OpenFOAM installation folder holding ``etc/bashrc`` (``WM_PROJECT_DIR``).
    base : dict or None
        Starting environment; ``None`` uses ``os.environ``.
    appbin, libbin : Path
        Folders of the installed OpenFOAM binaries and libraries.
    build_dir : Path or None
        Project-local build folder with ``bin``/``lib``; ``None`` uses :func:`foam_build_dir`.

    Returns
    -------
    dict of str to str
        The complete environment for OpenFOAM subprocesses.

    Raises
    ------
    FoamNotInstalledError
        If ``etc/bashrc``, ``etc/controlDict`` or the probe application is missing.
    """
    project_dir = Path(project_dir)
    bashrc = project_dir / "etc" / "bashrc"
    if not bashrc.is_file() or not (project_dir / "etc" / "controlDict").is_file():
        raise FoamNotInstalledError(
            f"OpenFOAM etc files not found under {project_dir}/etc; {_INSTALL_HINT}"
        )
    clean = _clean_base_environment(dict(os.environ if base is None else base))
    env = _source_bashrc(bashrc, clean)
    if env is None:
        env = _parse_bashrc_exports(bashrc, clean)
    build_dir = foam_build_dir() if build_dir is None else Path(build_dir)
    bin_dir, lib_dir = build_dir / "bin", build_dir / "lib"
    env.update(
        WM_PROJECT="OpenFOAM",
        WM_PROJECT_DIR=str(project_dir),
        FOAM_API=env.get("FOAM_API") or OPENFOAM_API,
        FOAM_ETC=str(project_dir / "etc"),
        FOAM_APPBIN=str(appbin),
        FOAM_LIBBIN=str(libbin),
        FOAM_USER_APPBIN=str(bin_dir),
        FOAM_USER_LIBBIN=str(lib_dir),
    )
    env.setdefault("WM_PROJECT_VERSION", "v" + OPENFOAM_API)
    user = env.get("USER") or env.get("LOGNAME") or _login_name()
    home = env.get("HOME") or str(Path.home())
    env["WM_PROJECT_USER_DIR"] = str(Path(home) / "OpenFOAM" / f"{user}-v{OPENFOAM_API}")
    env["PATH"] = _prepend_path(_prepend_path(env.get("PATH", os.defpath), appbin), bin_dir)
    env["LD_LIBRARY_PATH"] = _prepend_path(env.get("LD_LIBRARY_PATH"), lib_dir)
    if shutil.which(PROBE_APP, path=env["PATH"]) is None:
        raise FoamNotInstalledError(
            f"OpenFOAM application {PROBE_APP!r} not found on PATH={env['PATH']}; {_INSTALL_HINT}"
        )
    return env


@functools.cache
def _cached_environment() -> tuple[tuple[str, str], ...]:
    """Return the default environment as an immutable tuple (built once per process)."""
    return tuple(sorted(build_foam_environment().items()))


def foam_environment() -> dict[str, str]:
    """Return the environment for OpenFOAM v1912 subprocesses (built once per process).

    Returns
    -------
    dict of str to str
        A fresh copy of the cached environment: ``WM_PROJECT_DIR=/usr/share/openfoam``, the
        variables of ``etc/bashrc``, and the project's ``build/foam/bin`` / ``build/foam/lib``
        first on ``PATH`` / ``LD_LIBRARY_PATH`` (``FOAM_USER_APPBIN`` / ``FOAM_USER_LIBBIN``).

    Raises
    ------
    FoamNotInstalledError
        If OpenFOAM is not installed ("... run `make openfoam`").
    """
    return dict(_cached_environment())


def find_app(app: str, env: dict[str, str] | None = None) -> Path:
    """Return the full path of an OpenFOAM application (project build first, then the system).

    Parameters
    ----------
    app : str
        Application name, e.g. ``"blockMesh"`` or the coupled solver's name.
    env : dict or None
        Environment whose ``PATH`` is searched; ``None`` uses :func:`foam_environment`.

    Raises
    ------
    FoamNotInstalledError
        If the application is not found ("... run `make openfoam`").
    """
    env = foam_environment() if env is None else env
    found = shutil.which(app, path=env.get("PATH", ""))
    if found is None:
        raise FoamNotInstalledError(f"OpenFOAM application {app!r} not found; {_INSTALL_HINT}")
    return Path(found)

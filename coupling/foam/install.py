"""Idempotent set-up of OpenFOAM v1912 and the coupled solver ``demInterFoam``.

``python -m coupling.foam.install`` (called by ``make openfoam``) does, step by step and only
what is missing:

1. ``openfoam``: install Debian's ``openfoam`` package when ``/usr/bin/interFoam`` or
   ``/usr/share/openfoam/etc/bashrc`` is missing (root only; otherwise an error naming the
   command to run).
2. ``source``: fetch the Debian *source* package of exactly the installed version into
   ``build/openfoam-src/``. Debian's binary package ships neither headers nor wmake; the source
   tree provides both. When no ``deb-src`` entry for the suite that provides ``openfoam`` is
   configured, one is added in ``/etc/apt/sources.list.d/gravelfoam-deb-src.sources``, derived
   from ``apt-cache policy openfoam`` (same URI, suite and component, same ``Signed-By`` as the
   existing ``deb`` entry) -- no mirror host is hard-coded.
3. ``wmakeTools``: build wmake's helper programs (``lemon``, ``wmkdepend``) under
   ``wmake/src``.
4. ``lnInclude``: ``wmakeLnIncludeAll`` over ``src/`` so that headers are found.
5. ``wmake``: compile ``foamcase_templates/solver/demInterFoam`` (copied to
   ``build/foam/src/demInterFoam`` so that no object files land in the template folder) into
   ``build/foam/bin/demInterFoam``, linked against the installed libraries in ``/usr/lib``.

Each step leaves a stamp, written atomically once the step has completed (and removed before
the step is redone); a second run checks the stamps and the hash of the solver sources and
returns in about a second. A set-up killed half-way is repaired by the next one: the step
without its stamp is done again from a clean state (the source tree unpacked afresh, the wmake
tools rebuilt from an empty folder, ``wmakeLnIncludeAll -update``, wmake retried from a clean
object folder if the reused objects fail). Every external program writes
``build/foam/log.<step>``; a failure raises :class:`FoamSetupError` naming the step and quoting
the log tail.

Two set-ups at once (``make case`` and ``make test`` in two terminals) would work in the same
folders; :func:`setup` and the rebuild of :func:`ensure_solver` therefore hold an exclusive
``flock`` on ``build/foam_setup.lock``. The second one says that it waits (naming the other's
process id), waits, then checks the stamps and finds the work done. The kernel drops the lock
of a killed set-up.

The wmake environment is built here as a plain dictionary (no ``etc/bashrc`` is sourced): the
values mirror the Debian build (``debian/rules``: linux64, Gcc, double precision, 32-bit labels,
Opt, system OpenMPI) so that the solver is ABI-compatible with the installed libraries.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from coupling.foam.paths import build_dir, templates_dir
from dem.atomic_write import write_text_atomic

PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""Where relative paths in messages start (a checkout's root)."""
SOLVER_NAME = "demInterFoam"
SOLVER_TEMPLATE_DIR = templates_dir() / "solver" / SOLVER_NAME
BUILD_DIR = build_dir()
FOAM_BUILD_DIR = BUILD_DIR / "foam"
SOURCE_PARENT_DIR = BUILD_DIR / "openfoam-src"
#: Name of the lock file in ``BUILD_DIR`` that one set-up at a time holds.
SETUP_LOCK_NAME = "foam_setup.lock"

DEB_PACKAGE = "openfoam"
INSTALLED_BINARY = Path("/usr/bin/interFoam")
INSTALLED_BASHRC = Path("/usr/share/openfoam/etc/bashrc")
INSTALLED_LIBDIR = Path("/usr/lib")
DEB_SRC_FILE = Path("/etc/apt/sources.list.d/gravelfoam-deb-src.sources")
APT_SOURCES_DIR = Path("/etc/apt/sources.list.d")
APT_SOURCES_LIST = Path("/etc/apt/sources.list")

WM_ARCH = "linux64"
WM_COMPILER = "Gcc"
WM_OPTIONS = "linux64GccDPInt32Opt"
LOG_TAIL_LINES = 30


class FoamSetupError(RuntimeError):
    """OpenFOAM or the coupled solver is missing or could not be set up.

    The message names the failed step, quotes the tail of its log, and says to run
    ``make openfoam`` (which calls ``python -m coupling.foam.install``).
    """

    def __init__(self, message: str):
        super().__init__(f"{message}\nRun `make openfoam` (python -m coupling.foam.install).")


@dataclass(frozen=True)
class InstalledPackage:
    """Version information of the installed Debian ``openfoam`` binary package.

    Attributes
    ----------
    version : str
        Binary version, e.g. ``1912.200626-1+b1`` (may carry a binNMU suffix).
    source_name : str
        Name of the source package, e.g. ``openfoam``.
    source_version : str
        Version of the source package, e.g. ``1912.200626-1``.
    """

    version: str
    source_name: str
    source_version: str

    @property
    def upstream_version(self) -> str:
        """Upstream part of the source version (no epoch, no Debian revision)."""
        version = self.source_version.split(":", 1)[-1]
        return version.rsplit("-", 1)[0] if "-" in version else version


def solver_path() -> Path:
    """Path of the compiled coupled solver.

    Returns
    -------
    pathlib.Path
        ``<project>/build/foam/bin/demInterFoam`` (it may not exist yet).
    """
    return FOAM_BUILD_DIR / "bin" / SOLVER_NAME


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(f"[foam_setup] {message}", flush=True)


def _tail(path: Path, n_lines: int = LOG_TAIL_LINES) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n_lines:])


def _shown(path: Path) -> Path:
    """``path`` relative to the checkout when it lies in it, else as it is."""
    try:
        return path.relative_to(PROJECT_ROOT)
    except ValueError:
        return path


def _write_atomic(path: Path, text: str) -> None:
    """Write a stamp or an apt source file atomically, readable by every user (0644)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)
    os.chmod(path, 0o644)


@contextlib.contextmanager
def setup_lock(quiet: bool = False):
    """Hold the exclusive set-up lock ``build/foam_setup.lock``, waiting for it if needed.

    The holder writes its process id into the file; a second set-up prints (on stderr, also
    when ``quiet``) that it waits for that process, and blocks until the lock is free (the
    kernel frees it when the holder exits, however it exits).

    Parameters
    ----------
    quiet : bool
        Suppress the message once the lock was obtained after a wait.

    Yields
    ------
    pathlib.Path
        The lock file, held until the ``with`` block ends.

    Raises
    ------
    FoamSetupError
        When the lock file cannot be created or opened.
    """
    path = BUILD_DIR / SETUP_LOCK_NAME
    try:
        BUILD_DIR.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            writable = True
        except PermissionError:  # made by root: locking needs no write access
            fd = os.open(path, os.O_RDONLY)
            writable = False
    except OSError as exc:
        raise FoamSetupError(f"cannot open the set-up lock {path}: {exc.strerror}") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            who = f" (process {holder})" if holder.isdigit() else ""
            print(
                f"[foam_setup] another set-up{who} holds {path}: waiting for it to finish",
                file=sys.stderr,
                flush=True,
            )
            fcntl.flock(fd, fcntl.LOCK_EX)
            _log("the other set-up has finished; checking what is left to do", quiet)
        if writable:  # overwritten, then cut: a waiter never reads an empty file meanwhile
            pid = f"{os.getpid()}\n".encode()
            os.pwrite(fd, pid, 0)
            os.ftruncate(fd, len(pid))
        yield path
    finally:
        os.close(fd)


def _run_step(
    step: str,
    args: list[str],
    cwd: Path,
    env: dict[str, str] | None = None,
    quiet: bool = False,
) -> None:
    """Run one external program, logging to ``build/foam/log.<step>``.

    Raises
    ------
    FoamSetupError
        When the program cannot be started or exits non-zero; the message names the step and
        the program and quotes the tail of the log.
    """
    FOAM_BUILD_DIR.mkdir(parents=True, exist_ok=True)
    log_path = FOAM_BUILD_DIR / f"log.{step}"
    _log(f"{step}: {' '.join(args)}  (log: {_shown(log_path)})", quiet)
    with open(log_path, "w") as log:
        try:
            result = subprocess.run(
                args, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, check=False
            )
        except OSError as exc:
            raise FoamSetupError(f"step '{step}': cannot start {args[0]}: {exc}") from exc
    if result.returncode != 0:
        raise FoamSetupError(
            f"step '{step}': {args[0]} failed with exit code {result.returncode}; "
            f"tail of {log_path}:\n{_tail(log_path)}"
        )


def _capture(args: list[str]) -> str:
    result = subprocess.run(args, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise FoamSetupError(f"{args[0]} failed: {result.stderr.strip() or result.stdout}")
    return result.stdout


def _is_root() -> bool:
    return os.geteuid() == 0


# --------------------------------------------------------------------------- step 1: openfoam


def ensure_openfoam_installed(quiet: bool = False) -> None:
    """Install Debian's ``openfoam`` package when its solver or etc files are missing.

    Raises
    ------
    FoamSetupError
        When not root and the package is missing (the message gives the command to run).
    """
    if INSTALLED_BINARY.is_file() and INSTALLED_BASHRC.is_file():
        _log(f"openfoam: installed ({INSTALLED_BINARY})", quiet)
        return
    if not _is_root():
        raise FoamSetupError(
            "step 'openfoam': OpenFOAM is not installed; as root run:\n"
            "  apt-get update && apt-get install -y openfoam"
        )
    _run_step("aptUpdate", ["apt-get", "update"], cwd=PROJECT_ROOT, quiet=quiet)
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    _run_step("aptInstall", ["apt-get", "install", "-y", DEB_PACKAGE], PROJECT_ROOT, env, quiet)


def ensure_build_tools(quiet: bool = False) -> None:
    """Install the compiler and ``dpkg-source`` when missing (root only)."""
    missing = [tool for tool in ("g++", "make", "dpkg-source") if shutil.which(tool) is None]
    if not missing:
        return
    if not _is_root():
        raise FoamSetupError(
            f"step 'buildTools': missing {', '.join(missing)}; as root run:\n"
            "  apt-get install -y build-essential dpkg-dev"
        )
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    _run_step(
        "aptInstallTools",
        ["apt-get", "install", "-y", "build-essential", "dpkg-dev"],
        PROJECT_ROOT,
        env,
        quiet,
    )


def installed_package() -> InstalledPackage:
    """Query dpkg for the installed ``openfoam`` version and its source package."""
    fmt = "${Version}\t${source:Package}\t${source:Version}"
    out = _capture(["dpkg-query", "-W", f"-f={fmt}", DEB_PACKAGE]).strip()
    version, source_name, source_version = out.split("\t")
    return InstalledPackage(version, source_name, source_version)


# --------------------------------------------------------------------------- step 2: source


def parse_policy_origin(policy: str, version: str) -> tuple[str, str, str] | None:
    """URI, suite and component of the first archive listing ``version`` in ``apt-cache policy``.

    Parameters
    ----------
    policy : str
        Output of ``apt-cache policy <package>``.
    version : str
        The installed version.

    Returns
    -------
    tuple of str or None
        ``(uri, suite, component)``, or None when no archive provides that version.
    """
    in_version = False
    for line in policy.splitlines():
        stripped = line.strip()
        version_match = re.match(r"^(\*\*\*\s+)?(\S+)\s+-?\d+$", stripped)
        if version_match:
            in_version = version_match.group(2) == version
            continue
        if not in_version:
            continue
        origin = re.match(r"^-?\d+\s+(\S+://\S+)\s+(\S+)\s+\S+\s+Packages$", stripped)
        if origin:
            uri, dist = origin.group(1), origin.group(2)
            suite, _, component = dist.partition("/")
            return uri, suite, component or "main"
    return None


def _apt_origin_of_installed(version: str) -> tuple[str, str, str]:
    """URI, suite and component that provide ``openfoam=<version>`` (from apt-cache policy)."""
    origin = parse_policy_origin(_capture(["apt-cache", "policy", DEB_PACKAGE]), version)
    if origin is not None:
        return origin
    raise FoamSetupError(
        f"step 'source': apt-cache policy lists no archive for {DEB_PACKAGE}={version}; "
        "cannot derive the deb-src entry"
    )


def _signed_by_for(uri: str) -> str | None:
    """The ``Signed-By`` keyring of an existing apt entry for ``uri``, if any."""
    candidates = sorted(APT_SOURCES_DIR.glob("*.sources")) + sorted(APT_SOURCES_DIR.glob("*.list"))
    if APT_SOURCES_LIST.is_file():
        candidates.append(APT_SOURCES_LIST)
    norm = uri.rstrip("/")
    for path in candidates:
        if path == DEB_SRC_FILE:
            continue
        text = path.read_text(errors="replace")
        if path.suffix == ".sources":
            for stanza in re.split(r"\n\s*\n", text):
                fields = dict(
                    (m.group(1).lower(), m.group(2).strip())
                    for m in re.finditer(r"^([A-Za-z-]+):\s*(.*)$", stanza, re.M)
                )
                uris = [u.rstrip("/") for u in fields.get("uris", "").split()]
                if norm in uris and "signed-by" in fields:
                    return fields["signed-by"]
        else:
            for line in text.splitlines():
                m = re.match(r"^\s*deb\s+\[([^\]]*)\]\s+(\S+)", line)
                if m and m.group(2).rstrip("/") == norm:
                    opt = re.search(r"signed-by=(\S+)", m.group(1))
                    if opt:
                        return opt.group(1)
    return None


def _source_available(pkg: InstalledPackage) -> bool:
    result = subprocess.run(
        ["apt-cache", "showsrc", pkg.source_name], capture_output=True, text=True, check=False
    )
    return result.returncode == 0 and f"Version: {pkg.source_version}" in result.stdout


def ensure_deb_src(pkg: InstalledPackage, quiet: bool = False) -> None:
    """Make sure apt knows the source package of the installed version.

    Adds a ``deb-src`` stanza for the suite that provides the installed binary and runs
    ``apt-get update`` when needed.
    """
    if _source_available(pkg):
        return
    uri, suite, component = _apt_origin_of_installed(pkg.version)
    stanza = ["Types: deb-src", f"URIs: {uri}", f"Suites: {suite}", f"Components: {component}"]
    signed_by = _signed_by_for(uri)
    if signed_by:
        stanza.append(f"Signed-By: {signed_by}")
    text = "# written by gravelfoam coupling/foam/install.py\n" + "\n".join(stanza) + "\n"
    if not _is_root():
        raise FoamSetupError(
            "step 'source': apt has no deb-src entry for the installed openfoam; as root write "
            f"{DEB_SRC_FILE} with\n{text}and run apt-get update"
        )
    if not DEB_SRC_FILE.is_file() or DEB_SRC_FILE.read_text() != text:
        _log(f"source: adding deb-src for {uri} {suite} {component} in {DEB_SRC_FILE}", quiet)
        _write_atomic(DEB_SRC_FILE, text)
    _run_step("aptUpdate", ["apt-get", "update"], cwd=PROJECT_ROOT, quiet=quiet)
    if not _source_available(pkg):
        raise FoamSetupError(
            f"step 'source': source package {pkg.source_name}={pkg.source_version} "
            "is still unknown to apt after apt-get update"
        )


def source_tree(pkg: InstalledPackage | None = None) -> Path:
    """Folder of the unpacked OpenFOAM source tree for the installed version."""
    pkg = pkg or installed_package()
    return SOURCE_PARENT_DIR / f"{pkg.source_name}-{pkg.upstream_version}"


def _stamp(name: str) -> Path:
    return FOAM_BUILD_DIR / f"stamp.{name}"


def _stamp_ok(name: str, content: str) -> bool:
    path = _stamp(name)
    return path.is_file() and path.read_text() == content


def ensure_source(pkg: InstalledPackage, quiet: bool = False) -> Path:
    """Fetch and unpack the Debian source package of the installed version.

    Returns
    -------
    pathlib.Path
        The source tree (``build/openfoam-src/openfoam-<upstream version>``).
    """
    tree = source_tree(pkg)
    key = f"{pkg.source_name}={pkg.source_version}\n"
    if _stamp_ok("source", key) and (tree / "wmake" / "wmake").is_file():
        _log(f"source: present ({_shown(tree)})", quiet)
        return tree
    ensure_build_tools(quiet)
    ensure_deb_src(pkg, quiet)
    for stale in ("source", "wmakeTools", "lnInclude", "solver"):  # redone from here on
        _stamp(stale).unlink(missing_ok=True)
    if tree.exists():
        shutil.rmtree(tree)
    SOURCE_PARENT_DIR.mkdir(parents=True, exist_ok=True)
    _run_step(
        "aptSource",
        ["apt-get", "source", f"{pkg.source_name}={pkg.source_version}"],
        cwd=SOURCE_PARENT_DIR,
        quiet=quiet,
    )
    if not (tree / "wmake" / "wmake").is_file():
        raise FoamSetupError(f"step 'aptSource': no wmake in the unpacked tree {tree}")
    _write_atomic(_stamp("source"), key)
    return tree


# --------------------------------------------------------------------------- wmake environment


def wmake_environment(tree: Path) -> dict[str, str]:
    """Environment for wmake: the source tree's headers and rules, the installed libraries.

    Parameters
    ----------
    tree : pathlib.Path
        Unpacked OpenFOAM source tree.

    Returns
    -------
    dict of str to str
        A copy of ``os.environ`` with the ``WM_*`` and ``FOAM_*`` variables set.
    """
    env = {k: v for k, v in os.environ.items() if not k.startswith(("WM_", "FOAM_"))}
    env.pop("MAKEFLAGS", None)
    env.update(
        WM_PROJECT="OpenFOAM",
        WM_PROJECT_VERSION="v1912",
        WM_PROJECT_DIR=str(tree),
        WM_DIR=str(tree / "wmake"),
        WM_ARCH=WM_ARCH,
        WM_COMPILER=WM_COMPILER,
        WM_COMPILER_TYPE="system",
        WM_COMPILER_LIB_ARCH="64",
        WM_PRECISION_OPTION="DP",
        WM_LABEL_SIZE="32",
        WM_LABEL_OPTION="Int32",
        WM_COMPILE_OPTION="Opt",
        WM_OPTIONS=WM_OPTIONS,
        WM_MPLIB="SYSTEMOPENMPI",
        WM_OSTYPE="POSIX",
        FOAM_MPI="openmpi-system",
        FOAM_SRC=str(tree / "src"),
        FOAM_APP=str(tree / "applications"),
        FOAM_SOLVERS=str(tree / "applications" / "solvers"),
        FOAM_UTILITIES=str(tree / "applications" / "utilities"),
        FOAM_LIBBIN=str(INSTALLED_LIBDIR),
        FOAM_APPBIN="/usr/bin",
        FOAM_USER_APPBIN=str(FOAM_BUILD_DIR / "bin"),
        FOAM_USER_LIBBIN=str(FOAM_BUILD_DIR / "lib"),
        PATH=f"{tree / 'wmake'}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}",
    )
    return env


# --------------------------------------------------------------------------- steps 3 and 4


def ensure_wmake_tools(tree: Path, quiet: bool = False) -> None:
    """Build wmake's helper programs (``lemon``, ``wmkdepend``) under ``wmake/src``."""
    tools = tree / "platforms" / "tools" / f"{WM_ARCH}{WM_COMPILER}"
    if _stamp_ok("wmakeTools", str(tree)) and (tools / "wmkdepend").is_file():
        _log("wmakeTools: present", quiet)
        return
    _stamp("wmakeTools").unlink(missing_ok=True)
    if tools.exists():  # a killed build may have left a truncated program that make trusts
        shutil.rmtree(tools)
    _run_step(
        "wmakeTools",
        ["sh", str(tree / "wmake" / "src" / "Allmake")],
        cwd=tree / "wmake" / "src",
        env=wmake_environment(tree),
        quiet=quiet,
    )
    if not (tools / "wmkdepend").is_file():
        raise FoamSetupError(f"step 'wmakeTools': {tools / 'wmkdepend'} was not built")
    _write_atomic(_stamp("wmakeTools"), str(tree))


def ensure_lninclude(tree: Path, quiet: bool = False) -> None:
    """Run ``wmakeLnIncludeAll`` over ``src/`` (header links for every library)."""
    probe = tree / "src" / "finiteVolume" / "lnInclude" / "fvCFD.H"
    if _stamp_ok("lnInclude", str(tree)) and probe.exists():
        _log("lnInclude: present", quiet)
        return
    _stamp("lnInclude").unlink(missing_ok=True)
    _run_step(  # -update: without it a half-filled lnInclude folder of a killed run is kept
        "wmakeLnIncludeAll",
        [str(tree / "wmake" / "wmakeLnIncludeAll"), "-update", str(tree / "src")],
        cwd=tree,
        env=wmake_environment(tree),
        quiet=quiet,
    )
    if not probe.exists():
        raise FoamSetupError(f"step 'wmakeLnIncludeAll': {probe} missing afterwards")
    _write_atomic(_stamp("lnInclude"), str(tree))


# --------------------------------------------------------------------------- step 5: solver


def solver_sources_hash(template_dir: Path = SOLVER_TEMPLATE_DIR) -> str:
    """SHA-256 over the relative paths and contents of the solver sources.

    Parameters
    ----------
    template_dir : pathlib.Path
        Folder with the solver's ``*.C``/``*.H`` files and ``Make/``.

    Returns
    -------
    str
        Hex digest (64 characters).
    """
    if not template_dir.is_dir():
        raise FoamSetupError(f"solver sources not found: {template_dir}")
    digest = hashlib.sha256()
    for path in sorted(p for p in template_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(template_dir)
        if rel.parts[0] == "Make" and len(rel.parts) > 2:  # wmake object folders, if any
            continue
        digest.update(str(rel).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _source_names(folder: Path) -> set[str]:
    """Relative paths of the solver's source files (wmake's object folder excluded)."""
    skip = folder / "Make" / WM_OPTIONS
    return {
        str(p.relative_to(folder))
        for p in folder.rglob("*")
        if p.is_file() and skip not in p.parents
    }


def _solver_key(tree: Path) -> str:
    return f"{solver_sources_hash()}\n{tree}\n"


def solver_is_current() -> bool:
    """True when the binary exists and was built from the current solver sources."""
    stamp = _stamp("solver")
    if not (solver_path().is_file() and stamp.is_file()):
        return False
    lines = stamp.read_text().splitlines()
    return len(lines) == 2 and stamp.read_text() == _solver_key(Path(lines[1]))


def build_solver(tree: Path, quiet: bool = False) -> Path:
    """Copy the solver sources to ``build/foam/src`` and compile them with wmake."""
    if solver_is_current():
        _log(f"wmake: {SOLVER_NAME} up to date ({_shown(solver_path())})", quiet)
        return solver_path()
    key = _solver_key(tree)
    _stamp("solver").unlink(missing_ok=True)  # the binary is about to change
    work = FOAM_BUILD_DIR / "src" / SOLVER_NAME
    work.parent.mkdir(parents=True, exist_ok=True)
    # keep wmake's object folder from the previous build (incremental compile) unless files
    # were added or removed: stale dependency files would then name missing headers
    objects = work / "Make" / WM_OPTIONS
    keep = FOAM_BUILD_DIR / "src" / f".{SOLVER_NAME}.objects"
    if keep.exists():
        shutil.rmtree(keep)
    if objects.is_dir() and _source_names(work) == _source_names(SOLVER_TEMPLATE_DIR):
        objects.rename(keep)
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(SOLVER_TEMPLATE_DIR, work)
    if keep.exists():
        keep.rename(objects)
    solver_path().parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    wmake = [str(tree / "wmake" / "wmake")]
    try:
        _run_step("wmake", wmake, cwd=work, env=wmake_environment(tree), quiet=quiet)
    except FoamSetupError:
        if not objects.is_dir():
            raise
        _log("wmake: failed with reused objects; retrying from a clean object folder", quiet)
        shutil.rmtree(objects)
        _run_step("wmake", wmake, cwd=work, env=wmake_environment(tree), quiet=quiet)
    if not solver_path().is_file():
        raise FoamSetupError(
            f"step 'wmake': {solver_path()} not produced; tail of log.wmake:\n"
            f"{_tail(FOAM_BUILD_DIR / 'log.wmake')}"
        )
    _write_atomic(_stamp("solver"), key)
    _log(f"wmake: built {solver_path()} in {time.perf_counter() - start:.1f} s", quiet)
    return solver_path()


def ensure_solver(quiet: bool = False) -> Path:
    """Path of an up-to-date ``demInterFoam``, recompiling when its sources changed.

    Needs no root and no network: only the last step (wmake) is repeated, in the source tree
    that ``make openfoam`` prepared.

    Parameters
    ----------
    quiet : bool
        Suppress progress messages.

    Returns
    -------
    pathlib.Path
        Path of the executable.

    Raises
    ------
    FoamSetupError
        When OpenFOAM, the source tree or wmake are not set up, or the compile fails.
    """
    if solver_is_current():
        return solver_path()
    with setup_lock(quiet):
        return _rebuild_solver(quiet)


def _rebuild_solver(quiet: bool) -> Path:
    """The body of :func:`ensure_solver`, under the set-up lock."""
    if solver_is_current():  # another set-up built it while this one waited
        return solver_path()
    if not (INSTALLED_BINARY.is_file() and INSTALLED_BASHRC.is_file()):
        raise FoamSetupError("OpenFOAM (Debian package openfoam) is not installed")
    stamp = _stamp("lnInclude")
    if not stamp.is_file():
        raise FoamSetupError("the OpenFOAM source tree and wmake are not prepared")
    tree = Path(stamp.read_text())
    if not (tree / "wmake" / "wmake").is_file():
        raise FoamSetupError(f"OpenFOAM source tree {tree} is missing")
    return build_solver(tree, quiet=quiet)


def setup(quiet: bool = False) -> Path:
    """Run all set-up steps under the set-up lock; each is skipped when its stamp says it is done.

    Returns
    -------
    pathlib.Path
        Path of the compiled solver.
    """
    with setup_lock(quiet):
        return _setup_steps(quiet)


def _setup_steps(quiet: bool) -> Path:
    """The steps of :func:`setup`, in order."""
    ensure_openfoam_installed(quiet)
    pkg = installed_package()
    _log(f"openfoam: version {pkg.version} (source {pkg.source_name} {pkg.source_version})", quiet)
    tree = ensure_source(pkg, quiet)
    ensure_wmake_tools(tree, quiet)
    ensure_lninclude(tree, quiet)
    return build_solver(tree, quiet)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point: ``python -m coupling.foam.install [--quiet]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        path = setup(quiet=args.quiet)
    except FoamSetupError as exc:
        print(f"[foam_setup] ERROR: {exc}", file=sys.stderr)
        return 1
    _log(f"done in {time.perf_counter() - start:.1f} s: {path}", args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The one place that sets the Numba JIT flags for every DEM kernel.

``kernel`` is for serial kernels, ``parallel_kernel`` for kernels with ``prange`` loops.
Both cache their machine code on disk so test runs and scene runs start quickly.

Numba's cache is keyed on the modification time of the file that defines a kernel only, so a
kernel that inlines a function from another file (every wall and pair loop inlines
:func:`dem.contact.contact_force`) would keep stale machine code after that other file
changed. The cache therefore lives in a folder named by a hash of every file that defines or
inlines a kernel (:func:`kernel_sources`: all of ``dem`` and the kernel files of the other
packages): any change to any of them starts a fresh cache.

It also picks Numba's threading layer (see below).
"""

import hashlib
import os
from pathlib import Path

import numba
from numba import njit

PROJECT_PACKAGES = ("dem", "coupling", "postprocess")
"""The project's packages, side by side in one folder (checkout or site-packages)."""


def kernel_sources(root=None):
    """Every source file whose change can change compiled kernels, sorted, shape (n,) of Path.

    All of :mod:`dem` (recursively), and each file of the other project packages that
    mentions ``numba`` or ``dem.jit``: those define kernels, and a kernel inlines kernels of
    other files (the void-fraction kernels inline ``coupling/physics/cell_index.py``).

    Parameters
    ----------
    root : Path, optional
        Folder that holds the packages (default: the one this file's package sits in).
    """
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)
    files = sorted((root / "dem").rglob("*.py"))
    for name in PROJECT_PACKAGES[1:]:
        for path in sorted((root / name).rglob("*.py")):
            text = path.read_text(encoding="utf-8", errors="replace")
            if "numba" in text or "dem.jit" in text:
                files.append(path)
    return files


def source_hash(root=None):
    """Hex digest (16 characters) of the paths and bytes of :func:`kernel_sources`."""
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)
    digest = hashlib.sha1()
    for path in kernel_sources(root):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _cache_dir():
    """``$GRAVELFOAM_NUMBA_CACHE``, else ``<build>/numba-cache`` of a writable checkout
    (``$GRAVELFOAM_BUILD_DIR`` when set), else ``$XDG_CACHE_HOME/gravelfoam/numba``; then
    the :func:`source_hash` subfolder. An installed package never writes into site-packages.
    """
    base = os.environ.get("GRAVELFOAM_NUMBA_CACHE")
    root = Path(__file__).resolve().parent.parent
    if base is None and os.environ.get("GRAVELFOAM_BUILD_DIR"):
        base = Path(os.environ["GRAVELFOAM_BUILD_DIR"]).expanduser() / "numba-cache"
    if base is None and (root / "pyproject.toml").is_file() and os.access(root, os.W_OK):
        base = root / "build" / "numba-cache"
    if base is None:
        cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        base = Path(cache) / "gravelfoam" / "numba"
    return str(Path(base) / source_hash())


numba.config.CACHE_DIR = _cache_dir()

# Threading layer: with TBB (numba's first choice when present) a prange over two equal-work
# chunks ran on one thread (2 threads: 260 ns per particle-step, as slow as 1); OpenMP runs
# both (125 ns). Prefer OpenMP, keep the others as fallbacks; an explicit
# NUMBA_THREADING_LAYER in the environment still wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_COMMON = {
    "cache": True,
    "nogil": True,
    "error_model": "numpy",
    "boundscheck": False,
    # fused multiply-add only: keeps NaN/inf semantics and determinism, ~12 % off the pair loop
    "fastmath": {"contract"},
}

kernel = njit(**_COMMON)
parallel_kernel = njit(parallel=True, **_COMMON)

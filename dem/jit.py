"""The one place that sets the Numba JIT flags for every DEM kernel.

``kernel`` is for serial kernels, ``parallel_kernel`` for kernels with ``prange`` loops.
Both cache their machine code on disk so test runs and scene runs start quickly.

Numba's cache is keyed on the modification time of the file that defines a kernel only, so a
kernel that inlines a function from another file (every wall and pair loop inlines
:func:`dem.contact.contact_force`) would keep stale machine code after that other file
changed. The cache therefore lives in a folder named by a hash of the whole ``dem`` source
tree: any change to any DEM file starts a fresh cache.

It also picks Numba's threading layer (see below).
"""

import hashlib
import os
from pathlib import Path

import numba
from numba import njit


def _source_hash():
    digest = hashlib.sha1()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _cache_dir():
    base = os.environ.get("GRAVELFOAM_NUMBA_CACHE")
    if base is None:
        repo_build = Path(__file__).resolve().parent.parent / "build"
        base = repo_build / "numba-cache"
        if not os.access(repo_build.parent, os.W_OK):
            base = Path.home() / ".cache" / "gravelfoam" / "numba"
    return str(Path(base) / _source_hash())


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

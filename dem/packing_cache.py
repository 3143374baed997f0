"""A cache of rain packings, keyed by everything the packing depends on.

A rain packing (:class:`dem.packing.RainPacker`) is deterministic: the same inputs on the same
machine and code give the same bodies bit for bit. So a packing can be stored once and reused
by every later run whose packing inputs are the same (the same scene run again after a change
of its time span, fluid or output; the knobs of a speed-against-error study that run the
failure from one packed state). The key is a SHA-256 over:

* every argument of the packer: the :class:`dem.packing.RainPacking` (sizes, fractions, seed,
  region, sets, settling criteria), the shape templates (their geometry, not the fit's
  diagnostics, which hold wall times), the contact material, the packing's
  DEM step, the domain, the walls (the gate included), gravity, periodicity, the neighbour
  skin;
* the source hash of the kernels (:func:`dem.jit.source_hash`, which covers all of ``dem``),
  the Numba and NumPy versions and the machine's architecture, so a change of code or of the
  compiled kernels never reuses a packing made by another.

Values are fed exactly (floats as their bytes, arrays as dtype, shape and bytes), never as
rounded text. A file that cannot be read is ignored (and replaced by the next store).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import platform
import zipfile
from pathlib import Path

import numpy as np

from dem.atomic_write import replace_atomically

#: Arrays of a stored packing (the packer's output).
ARRAYS = ("position", "quaternion", "diameter", "shape")


def _feed(h, obj):
    """Feed ``obj`` into the hash ``h`` exactly and unambiguously (type-tagged, recursive)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(b"D" + type(obj).__name__.encode())
        for f in dataclasses.fields(obj):
            h.update(b"k" + f.name.encode())
            _feed(h, getattr(obj, f.name))
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(b"A" + a.dtype.str.encode() + repr(a.shape).encode())
        h.update(a.tobytes())
    elif isinstance(obj, bool | np.bool_):
        h.update(b"b1" if obj else b"b0")
    elif isinstance(obj, int | np.integer):
        h.update(b"i" + str(int(obj)).encode())
    elif isinstance(obj, float | np.floating):
        h.update(b"f" + np.float64(obj).tobytes())
    elif isinstance(obj, str):
        h.update(b"s" + str(len(obj)).encode() + b":" + obj.encode("utf-8", "surrogatepass"))
    elif obj is None:
        h.update(b"N")
    elif isinstance(obj, dict):
        h.update(b"M" + str(len(obj)).encode())
        for k in sorted(obj, key=str):
            _feed(h, str(k))
            _feed(h, obj[k])
    elif isinstance(obj, list | tuple):
        h.update(b"L" + str(len(obj)).encode())
        for v in obj:
            _feed(h, v)
    elif hasattr(obj, "__dict__"):
        h.update(b"O" + type(obj).__name__.encode())
        _feed(h, {k: v for k, v in vars(obj).items() if not k.startswith("_")})
    else:
        raise TypeError(f"packing key: cannot hash a {type(obj).__name__}")


def packing_key(packing, templates, material, dt, lower, upper, walls, gravity, periodic_y, skin):
    """The cache key (hex SHA-256) of a packer's inputs (the arguments of ``RainPacker``)."""
    import numba

    from dem.jit import source_hash

    h = hashlib.sha256()
    inputs = {
        "packing": packing,
        "templates": [_template_geometry(t) for t in templates],
        "material": material,
        "dt": float(dt),
        "lower": np.asarray(lower, np.float64),
        "upper": np.asarray(upper, np.float64),
        "walls": list(walls),
        "gravity": np.asarray(gravity, np.float64),
        "periodic_y": bool(periodic_y),
        "skin": None if skin is None else float(skin),
        "code": source_hash(),
        "numba": numba.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
    }
    _feed(h, inputs)
    return h.hexdigest()


def _template_geometry(template):
    """A clump template's fields but its ``report`` (fit diagnostics with wall times, which
    differ from process to process and do not change the bodies)."""
    if dataclasses.is_dataclass(template):
        return {
            f.name: getattr(template, f.name)
            for f in dataclasses.fields(template)
            if f.name != "report"
        }
    return template


class PackingCache:
    """Packings stored as ``<folder>/<key>.npz``.

    Parameters
    ----------
    folder : str or Path
        Created at the first store.
    """

    def __init__(self, folder):
        self.folder = Path(folder)

    def path(self, key):
        return self.folder / f"{key}.npz"

    def load(self, key):
        """The stored packing of ``key`` (the packer's dict), or None (absent or unreadable)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                out = {name: np.array(data[name]) for name in ARRAYS}
                out["n_bed"] = int(data["n_bed"])
                out["report"] = json.loads(str(data["report"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None
        n = len(out["diameter"])
        if out["position"].shape != (n, 3) or out["quaternion"].shape != (n, 4):
            return None
        return out

    def store(self, key, packed):
        """Store a packing (the packer's dict) under ``key``, atomically; returns the path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        arrays = {name: np.asarray(packed[name]) for name in ARRAYS}
        report = json.dumps(_plain(packed["report"]), sort_keys=True)

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, n_bed=np.int64(packed["n_bed"]), report=np.array(report), **arrays)

        return replace_atomically(self.path(key), write, suffix=".npz")


def _plain(value):
    """JSON-ready copy of a packing report (numpy scalars to Python, non-finite to None)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value

"""The shipped clump templates: one reader and one writer of ``dem/data/clump_templates.json``.

Why the templates are data: the layout optimisation of :func:`dem.shapes.build_template` is a
non-convex fit of ``4 k`` numbers, and its result is chaotic in the last bits of its input.
Scaling the target axes by ``1 + 1e-13`` moves member centres by 0.01-0.93 ``d`` (measured
for the four Table-2 shapes at k = 3, 5, 8, 12), so two machines whose numpy, scipy or CPU
round differently build different clumps, and the same scene becomes different physics (a
different smallest member, hence a different safe time step). The templates are therefore
optimised once, written here with every float in its exact decimal form (Python's ``repr``
round-trips float64), and only loaded at run time; ``python -m dem.template_rebuild
--rebuild`` regenerates the file and ``--check`` compares a fresh optimisation with it.

File layout (JSON object)::

    {"format": "gravelfoam-clump-templates", "version": 1,
     "generated": {"date": ..., "numpy": ..., "scipy": ..., "numba": ..., "python": ...},
     "k_range": [2, 64],
     "templates": {"gravel1": {"2": RECORD, ...}, ...}}

with ``RECORD = {"sphere_offsets": [[x, y, z], ...], "sphere_radii": [...], "volume": V,
"inertia": [Ix, Iy, Iz], "extents": [ex, ey, ez], "volume_error": e, "report": {...}}``
(lengths relative to ``d``, see :class:`dem.shapes.ClumpTemplate`).
"""

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from dem.atomic_write import write_text_atomic

DATA_FILE = Path(__file__).resolve().parent / "data" / "clump_templates.json"
"""The shipped template table (package data)."""

FORMAT = "gravelfoam-clump-templates"
VERSION = 1
K_RANGE = (2, 64)
"""Member counts shipped for every gravel shape (``k = 1`` is the plain sphere)."""


class TemplateDataError(RuntimeError):
    """The shipped template file is missing, foreign or lacks a requested template."""


def record_of(template) -> dict:
    """JSON-ready record of a :class:`dem.shapes.ClumpTemplate` (exact floats)."""
    report = {}
    for key, value in template.report.items():
        report[key] = list(value) if isinstance(value, tuple) else value
    return {
        "sphere_offsets": np.asarray(template.sphere_offsets, dtype=float).tolist(),
        "sphere_radii": np.asarray(template.sphere_radii, dtype=float).tolist(),
        "volume": float(template.volume),
        "inertia": np.asarray(template.inertia, dtype=float).tolist(),
        "extents": np.asarray(template.extents, dtype=float).tolist(),
        "volume_error": float(template.volume_error),
        "report": report,
    }


@lru_cache(maxsize=4)
def _read(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise TemplateDataError(f"the clump template table {path} is missing") from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TemplateDataError(f"the clump template table {path} is unreadable: {exc}") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise TemplateDataError(f"{path} is not a {FORMAT} file")
    if data.get("version") != VERSION:
        raise TemplateDataError(
            f"{path} has format version {data.get('version')!r}; this code reads {VERSION}"
        )
    return data


def load_record(name: str, k: int, path: Path = DATA_FILE) -> dict:
    """The shipped record of shape ``name`` with ``k`` members.

    Parameters
    ----------
    name : str
        A gravel shape name (``"gravel1"`` ... ``"gravel4"``).
    k : int
        Member count in :data:`K_RANGE`.
    path : Path, optional
        Template table to read (default: the shipped one).

    Returns
    -------
    dict
        The record (see the module docstring); the caller must not modify it.

    Raises
    ------
    TemplateDataError
        When the file is missing or foreign, or holds no such template.
    """
    data = _read(Path(path))
    try:
        return data["templates"][name][str(int(k))]
    except KeyError as exc:
        lo, hi = data.get("k_range", K_RANGE)
        raise TemplateDataError(
            f"no shipped clump template {name!r} with {k} spheres in {path} "
            f"(shipped: k in [{lo}, {hi}])"
        ) from exc


def write_table(data: dict, path: Path = DATA_FILE) -> None:
    """Write the template table atomically (one template per line block, exact floats)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=1, sort_keys=True) + "\n")
    _read.cache_clear()

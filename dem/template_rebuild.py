"""Regenerate the shipped clump template table, or compare a fresh optimisation with it.

``python -m dem.template_rebuild --rebuild [--k K ...]`` optimises the templates
(:func:`dem.shapes.build_template`, about 10 min for all 4 x 63) and writes
``dem/data/clump_templates.json`` through :mod:`dem.template_data`; ``--check`` reports how far
a fresh optimisation on this machine lies from the shipped members (zero only with the
library versions and CPU that wrote the table: the fit is chaotic in the last bits).
"""

import argparse
import datetime
import json
import platform
import sys
import time

import numpy as np

from dem.shape_table import SHAPE_NAMES
from dem.shapes import build_template
from dem.template_data import (
    DATA_FILE,
    FORMAT,
    K_RANGE,
    VERSION,
    load_record,
    record_of,
    write_table,
)


def build_table(names, k_values, progress=print) -> dict:
    """Optimise every template afresh (minutes) and return the file's JSON object.

    Parameters
    ----------
    names : sequence of str
        Gravel shape names.
    k_values : sequence of int
        Member counts.
    progress : callable, optional
        Called with one line per template.
    """
    import numba
    import scipy

    templates: dict = {}
    t0 = time.perf_counter()
    total = len(names) * len(k_values)
    done = 0
    for name in names:
        templates[name] = {}
        for k in k_values:
            t = build_template(name, int(k))
            templates[name][str(int(k))] = record_of(t)
            done += 1
            elapsed = time.perf_counter() - t0
            eta = elapsed / done * (total - done)
            progress(
                f"{name} k={k:2d}: extents error {t.report['max_extents_error']:.2e}, "
                f"smallest member {t.report['min_radius']:.4f} d  "
                f"[{done}/{total}, ETA {eta:.0f} s]"
            )
    return {
        "format": FORMAT,
        "version": VERSION,
        "generated": {
            "date": datetime.date.today().isoformat(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "numba": numba.__version__,
            "machine": platform.machine(),
        },
        "k_range": [int(min(k_values)), int(max(k_values))],
        "templates": templates,
    }


def compare_members(record: dict, template) -> float:
    """Largest difference of member centres or radii between a record and a template, ``d``."""
    off = np.asarray(record["sphere_offsets"]) - np.asarray(template.sphere_offsets)
    rad = np.asarray(record["sphere_radii"]) - np.asarray(template.sphere_radii)
    if off.shape != np.shape(template.sphere_offsets):
        return float("inf")
    return float(max(np.abs(off).max(), np.abs(rad).max()))


def main(argv=None) -> int:
    """``python -m dem.template_data --rebuild | --check [--k K ...]``."""
    parser = argparse.ArgumentParser(
        prog="python -m dem.template_rebuild",
        description="Regenerate the shipped clump templates, or compare a fresh optimisation "
        "with them.",
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--rebuild", action="store_true", help="optimise all and rewrite the file")
    mode.add_argument(
        "--check", action="store_true", help="optimise and report the member differences"
    )
    parser.add_argument(
        "--k",
        type=int,
        nargs="+",
        help="member counts (default: the shipped range; with --rebuild the others are kept)",
    )
    args = parser.parse_args(argv)
    names = SHAPE_NAMES[1:]
    ks = args.k or list(range(K_RANGE[0], K_RANGE[1] + 1))
    if args.rebuild:
        fresh = build_table(names, ks)
        if args.k and DATA_FILE.is_file():
            # only the named k: the others keep their shipped records
            data = json.loads(DATA_FILE.read_text(encoding="utf-8"))
            for name in names:
                data["templates"][name].update(fresh["templates"][name])
            data["generated"] = fresh["generated"]
            fresh = data
        write_table(fresh)
        print(f"wrote {DATA_FILE}")
        return 0
    worst = 0.0
    for name in names:
        for k in ks:
            diff = compare_members(load_record(name, k), build_template(name, k))
            worst = max(worst, diff)
            print(f"{name} k={k:2d}: largest member difference {diff:.3e} d")
    print(f"largest member difference of a fresh optimisation: {worst:.3e} d")
    return 0


if __name__ == "__main__":
    sys.exit(main())

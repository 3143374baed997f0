"""Paired knob comparison: one setting against another, run from the same packings, seed by seed.

A knob that does not change the packing (the fluid, its cell, kernel or coupling interval, the
end time) is measured by running the same scene with both settings over N packing seeds
(``gravelfoam case ... --seeds N``: the packing cache gives both settings the same bodies, seed
for seed) and taking the per-seed differences, so the packing's own spread cancels. This script
reads two such ensembles (post-processed run folders ``<name>_seed<s>/results/metrics.json``)
and prints, per scene pair, the mean difference ``variant - reference`` with its Student-t 95 %
interval (:func:`postprocess.twin.paired_differences`), the CPU time of each side from the run
markers, and a verdict against the resolving targets of the speed-against-error table: a
tan(phi) change of 0.02 and a runout change of 3 %.

Usage::

    python bench/paired.py REF_ROOT VAR_ROOT --pair VAR_NAME=REF_NAME [--pair ...] --seeds 1 2 3

(each name is the scene's, its folders ``<name>_seed<s>``; a name holding ``{s}`` is the
folder name with the seed put in, e.g. ``quick_spheres_seed{s}_quiescent_twin``), and

e.g. the coupling interval of the default pair (2 ms against 1 ms)::

    gravelfoam case scenes/quick_spheres.toml scenes/quick_gravel.toml --out A --seeds 3
    gravelfoam case dt2ms/quick_spheres_dt2ms.toml dt2ms/quick_gravel_dt2ms.toml --out B \\
        --seeds 3 --no-twin
    python bench/paired.py A B --pair quick_spheres_dt2ms=quick_spheres \\
        --pair quick_gravel_dt2ms=quick_gravel --seeds 1 2 3
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from postprocess.twin import paired_differences  # noqa: E402

#: The table's resolving targets: an interval half-width below these resolves a knob.
TAN_TARGET = 0.02
RUNOUT_TARGET = 0.03  # relative


def _metrics(folder):
    with (folder / "results" / "metrics.json").open(encoding="utf-8") as f:
        return json.load(f)


def _loop_cpu_s(folder):
    """Seconds of a run without its packing, from the run marker: the DEM's time plus, for a
    coupled run, the solver's CPU time (NaN when the marker has no DEM time)."""
    with (folder / "gravelfoam-run.json").open(encoding="utf-8") as f:
        marker = json.load(f)
    t = marker.get("timings") or {}
    return float(t.get("dem_s", math.nan)) + float(t.get("fluid_cpu_s", 0.0))


def _folder(root, name, seed):
    """``root/<name>_seed<seed>``, or ``root/<name with {s} replaced by the seed>``."""
    return root / (name.format(s=seed) if "{s}" in name else f"{name}_seed{seed}")


def verdict(mean, ci, sd, target):
    """``safe`` / ``not safe`` / ``unresolved`` of a mean difference with its half-width; an
    unresolved one with the pairs a "safe" would need if the mean and the per-pair SD stayed
    (the smallest ``n`` with ``t(0.975, n - 1) sd / sqrt(n) < target - |mean|``)."""
    if not math.isfinite(ci):
        return "unresolved (one pair)"
    if abs(mean) + ci < target:
        return "safe"
    if abs(mean) - ci > target:
        return "not safe"
    if abs(mean) < target:
        from scipy import stats

        n = 2
        while stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n) >= target - abs(mean) and n < 1000:
            n += 1
        return f"unresolved (about {n} pairs would resolve it)"
    return "unresolved"


def compare(ref_root, var_root, pairs, seeds):
    """Markdown lines of every pair of scenes."""
    lines = []
    for var, ref in pairs:
        a = [_folder(ref_root, ref, s) for s in seeds]
        b = [_folder(var_root, var, s) for s in seeds]
        p = paired_differences([_metrics(f) for f in b], [_metrics(f) for f in a])
        runout = sum(_metrics(f)["runout_tip"] for f in a) / len(a)
        cpu_a = [_loop_cpu_s(f) for f in a]
        cpu_b = [_loop_cpu_s(f) for f in b]
        tan, run = p["tan_repose"], p["runout_tip"]
        lines += [
            f"### {var.replace('{s}', '<s>')} - {ref.replace('{s}', '<s>')} ({tan['n']} pairs, "
            f"seeds {', '.join(map(str, seeds))})",
            "",
            f"* CPU of the run (DEM + solver, without packing): {sum(cpu_b) / len(b):.0f} s "
            f"against {sum(cpu_a) / len(a):.0f} s (the variant runs x{sum(cpu_a) / sum(cpu_b):.2f} "
            "as fast)",
            f"* tan(phi): {tan['mean']:+.3f} +- {tan['ci95']:.3f} (per seed "
            f"{', '.join(f'{v:+.3f}' for v in tan['values'])}): "
            f"{verdict(tan['mean'], tan['ci95'], tan['sd'], TAN_TARGET)} against {TAN_TARGET}",
            f"* runout: {run['mean']:+.3f} +- {run['ci95']:.3f} m (per seed "
            f"{', '.join(f'{v:+.3f}' for v in run['values'])}): "
            f"{verdict(run['mean'], run['ci95'], run['sd'], RUNOUT_TARGET * runout)} against "
            f"{100 * RUNOUT_TARGET:g} % = {RUNOUT_TARGET * runout:.3f} m"
            + (" (a run not at rest: lower bounds)" if run["lower_bound"] else ""),
            "",
        ]
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ref_root", type=Path)
    ap.add_argument("var_root", type=Path)
    ap.add_argument("--pair", action="append", required=True, metavar="VAR=REF")
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    args = ap.parse_args(argv)
    pairs = [tuple(p.split("=", 1)) for p in args.pair]
    print("\n".join(compare(args.ref_root, args.var_root, pairs, args.seeds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

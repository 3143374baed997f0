"""Where gravelfoam's DEM step spends its time, phase by phase, on a bench bed.

Runs a bed of ``bench/bench_dem.py`` (``collapse``: the paper slice's block with its gate gone,
the flowing case; ``spheres``: the settled 32,000-sphere bed) for ``--steps`` steps after 20
steps of warm-up (JIT compilation, the first rebuild), with every kernel that
:class:`dem.simulation.Simulation` calls wrapped by a wall-clock timer: the half kick, the
drift, the sphere placement, the rebuild test, the list rebuild (with the spatial sort), the
refresh of what follows from the list (pair work ranges, wall candidates), the pair forces,
the wall forces, the gather + half kick + speed check, and the state check; the rebuild's
row is split into its kernels (binning, pair search, compaction, history carried over and
renumbered) and the spatial sort. The timers cost
about 1 microsecond per call, under 1 ns per particle-step on these beds; what they do not
cover is reported as "Python between the kernels". Prints ns per particle-step per phase and
per rebuild, and writes ``docs/bench/dem_profile_<bed>_<threads>t.md`` with the date, the
commit, the command and the load.

Usage: ``python bench/profile_dem.py [--bed collapse] [--steps 4000] [--threads 1]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_dem  # noqa: E402
import liggghts_peer as lp  # noqa: E402
import provenance  # noqa: E402

import dem.neighbours as neighbours_module  # noqa: E402
import dem.simulation as simulation_module  # noqa: E402
from dem.atomic_write import write_text_atomic  # noqa: E402

#: Kernels called by name from :mod:`dem.simulation`, with the phase each one is.
KERNELS = {
    "kick": "half kick",
    "drift": "drift",
    "place_spheres": "sphere placement",
    "pair_forces": "pair forces",
    "wall_forces": "wall forces",
    "gather_and_kick": "gather + half kick + speed check",
}
#: Kernels of the list rebuild, from :mod:`dem.neighbours`: parts of the rebuild phase.
REBUILD_KERNELS = {
    "bin_spheres": "binning into cells",
    "_scan_pairs": "pair search",
    "compact_rows": "row compaction",
    "carry_history": "history carried over",
    "remap_history": "history renumbered after a sort",
}
#: Methods of the Simulation (or its neighbour list) timed as phases.
METHODS = {
    "_rebuild": "list rebuild (with spatial sort)",
    "_refresh_derived": "refresh after a rebuild (work ranges, wall candidates)",
    "_check_state": "state check",
}


def _timed(fn, totals, name):
    """``fn`` with its wall time added to ``totals[name]`` on every call."""

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] = totals.get(name, 0.0) + time.perf_counter() - t

    return wrapper


def profile(bed_file, n_steps, n_threads):
    """Phase wall times (s) of ``n_steps`` steps of a stored bed.

    Returns
    -------
    dict
        ``phases`` (name to s), ``wall_s``, ``n_spheres``, ``n_steps``, ``rebuilds``,
        ``pairs_per_sphere``.
    """
    sim = bench_dem.gravelfoam_simulation(bed_file, n_threads)
    sim.step(20)  # JIT compilation and the first rebuild out of the profile
    totals = {}
    parts = {}
    saved = {name: getattr(simulation_module, name) for name in KERNELS}
    saved_nl = {name: getattr(neighbours_module, name) for name in REBUILD_KERNELS}
    try:
        for name, phase in KERNELS.items():
            setattr(simulation_module, name, _timed(saved[name], totals, phase))
        for name, part in REBUILD_KERNELS.items():
            setattr(neighbours_module, name, _timed(saved_nl[name], parts, part))
        for name, phase in METHODS.items():
            setattr(sim, name, _timed(getattr(sim, name), totals, phase))
        sim._spatial_sort = _timed(sim._spatial_sort, parts, "spatial sort")
        nl = sim.neighbours
        nl.needs_rebuild = _timed(nl.needs_rebuild, totals, "rebuild test")
        builds0 = nl.n_builds
        t0 = time.perf_counter()
        sim.step(n_steps)
        wall = time.perf_counter() - t0
    finally:
        for name, fn in saved.items():
            setattr(simulation_module, name, fn)
        for name, fn in saved_nl.items():
            setattr(neighbours_module, name, fn)
    return {
        "phases": totals,
        "rebuild_parts": parts,
        "wall_s": wall,
        "n_spheres": sim.spheres.n,
        "n_steps": n_steps,
        "rebuilds": nl.n_builds - builds0,
        "pairs_per_sphere": nl.n_pairs / sim.spheres.n,
    }


def _table(result):
    """Markdown rows: phase, ns per particle-step, share of the step."""
    scale = 1e9 / (result["n_steps"] * result["n_spheres"])
    phases = dict(sorted(result["phases"].items(), key=lambda kv: -kv[1]))
    phases["Python between the kernels"] = result["wall_s"] - sum(result["phases"].values())
    rows = ["| phase | ns per particle-step | share |", "|---|---|---|"]
    for name, s in phases.items():
        rows.append(f"| {name} | {s * scale:.1f} | {100 * s / result['wall_s']:.1f} % |")
        if name != METHODS["_rebuild"]:
            continue
        parts = dict(sorted(result["rebuild_parts"].items(), key=lambda kv: -kv[1]))
        parts["rest of the rebuild (allocation, Python)"] = s - sum(parts.values())
        for part, t in parts.items():
            share = 100 * t / result["wall_s"]
            rows.append(f"| - of which {part} | {t * scale:.1f} | {share:.1f} % |")
    rows.append(f"| **step** | **{result['wall_s'] * scale:.1f}** | 100 % |")
    return rows


def main(argv=None):
    """Profile one bed and write its table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bed", choices=("collapse", "spheres"), default="collapse")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    bench_dem.WORK.mkdir(parents=True, exist_ok=True)
    if args.bed == "collapse":
        bed = bench_dem.make_collapse_bed(bench_dem.WORK)
    else:
        if not lp.liggghts_available():
            print(
                "the settled bed is made by LIGGGHTS: apt-get install -y liggghts", file=sys.stderr
            )
            return 2
        bed = lp.make_settled_bed(bench_dem.WORK)
    load0 = os.getloadavg()[0]
    result = profile(bed, args.steps, args.threads)
    load1 = os.getloadavg()[0]
    per_rebuild = (
        1e9
        * result["phases"].get(METHODS["_rebuild"], 0.0)
        / max(result["rebuilds"], 1)
        / result["n_spheres"]
    )
    command = " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        f"# Where the DEM step's time goes: {args.bed} bed, {args.threads} thread(s)",
        "",
        provenance.generated(f"python bench/profile_dem.py {command}", load0, load1)
        + f". {result['n_spheres']} spheres, "
        f"{result['n_steps']} steps after 20 of warm-up, {result['rebuilds']} list rebuilds "
        f"(one per {result['n_steps'] / max(result['rebuilds'], 1):.0f} steps, "
        f"{per_rebuild:.0f} ns per sphere each), {result['pairs_per_sphere']:.2f} listed pairs "
        "per sphere. Wall time of each phase (`bench/profile_dem.py`).",
        "",
        *_table(result),
        "",
    ]
    out = bench_dem.DOCS / f"dem_profile_{args.bed}_{args.threads}t.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

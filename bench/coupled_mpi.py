"""Strong scaling of the coupled fluid from 1 to 2 MPI ranks on about 200,000 cells.

The scene is the default coupled spheres scene (``scenes/quick_spheres.toml``: 4 m x 0.3 m x
2.2 m, VOF water and air, the kernel void fraction 0.24 m wide) with ``coupled.cell_size =
0.025`` m (160 x 12 x 88 = 168,960 cells; the cell size must divide the domain) and a short
end time, run with the serial exchange order (the DEM waits while the fluid advances, so the
ranks have the cores to themselves) on ``coupled.n_procs`` = 1 and 2, alternately,
``--repeats`` times each, every run from the same cached packing. Per run, from
``timings.json``: the DEM's wait for the fluid per macro step (the fluid's wall time per
coupling step; the median over the macro steps after the first two, which hold the solver's
start), the solver's CPU time over all ranks, the exchange's reading and writing per macro
step (on 2 ranks it includes splitting and assembling the messages by
``cellProcAddressing``), decomposePar and reconstructPar. The table gives the median over
the repeats, the speed-up and the parallel efficiency, with the load average before and
after. Writes ``docs/bench/coupled_mpi.{csv,md}``.

``--concurrent`` runs the concurrent exchange order instead (the DEM works on the next macro
step while the fluid advances, so on 2 ranks three processes share the cores): the number that
counts is then the macro step's wall time (the DEM's work, its wait for the fluid, the
exchange, the mapping and the output of that step); writes
``docs/bench/coupled_mpi_concurrent.{csv,md}``.

Usage: ``python bench/coupled_mpi.py [--repeats 2] [--end 0.04] [--concurrent] [--root
FOLDER]`` (``make bench-mpi``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import provenance  # noqa: E402

from coupling.foam.case import cell_count  # noqa: E402
from coupling.runs.coupled_driver import TIMING_KEYS, CoupledRun  # noqa: E402
from coupling.scene.schema import scene_from_dict  # noqa: E402
from dem.atomic_write import write_csv_atomic, write_text_atomic  # noqa: E402

DOCS = ROOT / "docs" / "bench"
SCENE = ROOT / "scenes" / "quick_spheres.toml"
CELL_SIZE = 0.025
#: Macro steps left out at the start of each run (the solver's start, the first solve).
SKIP_STEPS = 2


def scene(n_procs, end, concurrent=False):
    """The quick spheres scene on ``n_procs`` fluid ranks at :data:`CELL_SIZE`."""
    data = tomllib.loads(SCENE.read_text())
    data["name"] = f"quick_spheres_np{n_procs}"
    data["time"]["end"] = end
    data["time"]["output_interval"] = end
    data["run"] = {"checkpoint_interval": 0.0}
    data["coupled"].update(cell_size=CELL_SIZE, n_procs=n_procs, concurrent=concurrent)
    return scene_from_dict(data, SCENE)


def one_run(n_procs, end, folder, concurrent=False):
    """Run once; return the row of numbers of :func:`measure`."""
    run = CoupledRun(scene(n_procs, end, concurrent), folder, overwrite=True, vtk=False)
    t0 = time.monotonic()
    run.run()
    wall = time.monotonic() - t0
    summary = json.loads((Path(folder) / "timings.json").read_text())
    steps = summary["steps"][SKIP_STEPS:]
    totals = summary["totals"]
    return {
        "n_procs": n_procs,
        "macro_steps": len(summary["steps"]),
        "fluid_s_per_step": statistics.median(s["fluid_wait_s"] for s in steps),
        "step_s": statistics.median(sum(s.get(k, 0.0) for k in TIMING_KEYS) for s in steps),
        "dem_s_per_step": statistics.median(s["dem_s"] for s in steps),
        "exchange_s_per_step": statistics.median(s["exchange_io_s"] for s in steps),
        "mapping_s_per_step": statistics.median(s["mapping_s"] for s in steps),
        "solver_cpu_s": totals["fluid_cpu_s"],
        "loop_s": totals["loop_s"],
        "case_s": totals["case_s"],
        "reconstruct_s": totals.get("reconstruct_s", 0.0),
        "wall_s": wall,
    }


def _median_rows(rows, key):
    out = {}
    for n in sorted({r["n_procs"] for r in rows}):
        mine = [r for r in rows if r["n_procs"] == n]
        med = {k: statistics.median(r[k] for r in mine) for k in mine[0]}
        med["n_procs"] = n
        med["repeats"] = len(mine)
        med["spread"] = max(r[key] for r in mine) - min(r[key] for r in mine)
        out[n] = med
    return out


def write(rows, load, args, n_cells):
    """Write the csv of every run and the markdown table of the medians."""
    DOCS.mkdir(parents=True, exist_ok=True)
    stem = "coupled_mpi_concurrent" if args.concurrent else "coupled_mpi"
    write_csv_atomic(DOCS / f"{stem}.csv", rows)
    key = "step_s" if args.concurrent else "fluid_s_per_step"
    med = _median_rows(rows, key)
    base = med[1][key]
    order = "concurrent" if args.concurrent else "serial"
    flag = " --concurrent" if args.concurrent else ""
    lines = [
        f"# Coupled fluid on MPI ranks: strong scaling 1 -> 2 ranks, {order} exchange order",
        "",
        provenance.generated(
            f"python bench/coupled_mpi.py --repeats {args.repeats} --end {args.end}{flag}", *load
        )
        + ". Scene: "
        f"`scenes/quick_spheres.toml` with `coupled.cell_size = {CELL_SIZE}` ({n_cells} "
        f"cells), {order} exchange order, every run from the same cached packing; medians over "
        "the repeats (runs alternate 1, 2, 1, 2 ranks), per macro step over the steps after "
        f"the first {SKIP_STEPS}. Speed-up and spread are of the "
        + ("macro step's wall time." if args.concurrent else "fluid's wall time."),
        "",
        "| ranks | macro step wall s | fluid wait s per step | DEM s per step | speed-up "
        "| efficiency | spread over repeats, s | exchange s per step | mapping s per step "
        "| solver CPU s (all ranks) | loop s | decompose + case s | reconstruct s | repeats |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, m in med.items():
        speed = base / m[key]
        lines.append(
            f"| {n} | {m['step_s']:.4g} | {m['fluid_s_per_step']:.4g} | "
            f"{m['dem_s_per_step']:.3g} | {speed:.2f} | {speed / n:.2f} | "
            f"{m['spread']:.2g} | {m['exchange_s_per_step']:.3g} | "
            f"{m['mapping_s_per_step']:.3g} | {m['solver_cpu_s']:.1f} | {m['loop_s']:.1f} | "
            f"{m['case_s']:.1f} | {m['reconstruct_s']:.1f} | {m['repeats']} |"
        )
    write_text_atomic(DOCS / f"{stem}.md", "\n".join(lines) + "\n")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--end", type=float, default=0.04, help="simulated time per run, s")
    ap.add_argument("--root", type=Path, default=None, help="run folders (default: a temp)")
    ap.add_argument(
        "--concurrent", action="store_true", help="the concurrent exchange order (see above)"
    )
    args = ap.parse_args(argv)
    root = args.root or Path(tempfile.mkdtemp(prefix="bench_mpi_"))
    load0 = os.getloadavg()[0]
    rows = []
    for k in range(args.repeats):
        for n in (1, 2):
            row = one_run(n, args.end, root / f"np{n}_r{k}", args.concurrent)
            print(json.dumps(row), flush=True)
            rows.append(row)
    print("\n".join(write(rows, (load0, os.getloadavg()[0]), args, bench_cells())))
    return 0


def bench_cells():
    """The fluid cell count of the bench scene."""
    return math.prod(cell_count(e, CELL_SIZE) for e in scene(1, 0.01).domain.extent)


if __name__ == "__main__":
    sys.exit(main())

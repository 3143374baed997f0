"""Resolved settling sphere at 4, 8 and 12 cells per diameter: error against the reference and cost.

Each resolution runs ``scenes/examples/resolved_settling_sphere.toml`` rescaled by
:func:`coupling.physics.settling_validation.settling_scene` (cell size d / n, fluid step at particle
Courant number 0.35) with the coupled driver (resolved mode, demInterFoam on one rank). The
terminal velocity is the mean speed over the plateau window
(:data:`coupling.physics.settling_validation.WINDOW`), against the Schiller-Naumann velocity
times the
square-box wall factor (:func:`coupling.physics.settling_validation.reference`).

Cost: the wall time of the run, the solver's CPU time (the last ``ExecutionTime`` of
``log.demInterFoam``), the CPU time of this process plus its children
(``time.process_time`` + ``resource.getrusage(RUSAGE_CHILDREN)``), cells and fluid steps
(``Time =`` lines of the log); the machine is shared, so the 1-minute load average at the
start and end of each run is recorded beside the times.

Writes ``docs/bench/resolved_settling.csv`` and ``docs/bench/resolved_settling.md``
(atomically); run folders go to ``out/bench/resolved_settling/n<N>``.
Usage: ``python bench/resolved_settling.py [--cells 4 8 12] [--end S] [--shift CELLS]``.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import re
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from coupling.physics.settling_validation import WINDOW, plateau, reference, settling_scene  # noqa: E402
from coupling.runs.coupled_driver import CoupledRun  # noqa: E402
from dem.output import read_particle_file  # noqa: E402

OUT = ROOT / "out" / "bench" / "resolved_settling"
DOCS = ROOT / "docs" / "bench"
COLUMNS = (
    "cells_per_d",
    "n_cells",
    "fluid_steps",
    "w_measured",
    "w_reference",
    "error",
    "plateau_drift",
    "wall_s",
    "solver_cpu_s",
    "total_cpu_s",
    "solver_us_per_cell_step",
    "load_start",
    "load_end",
)


def _children_cpu():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _solver_log_numbers(log_path):
    """(last ExecutionTime in s, number of time steps) of ``log.demInterFoam``."""
    text = Path(log_path).read_text()
    cpu = re.findall(r"^ExecutionTime = ([0-9.eE+-]+) s", text, flags=re.MULTILINE)
    steps = re.findall(r"^Time = ", text, flags=re.MULTILINE)
    return (float(cpu[-1]) if cpu else math.nan), len(steps)


def run_one(cells_per_d, end=None, shift=None, out=OUT):
    """Run one resolution; returns its row (dict of :data:`COLUMNS`)."""
    scene = settling_scene(cells_per_d, end=end)
    ref = reference(scene)
    folder = Path(out) / f"n{cells_per_d:g}"
    run = CoupledRun(scene, folder, overwrite=True, vtk=False)
    if shift is not None:
        run.resolved.shift = float(shift)
    load0 = os.getloadavg()[0]
    cpu0 = time.process_time() + _children_cpu()
    t0 = time.monotonic()
    h5 = run.run()
    wall = time.monotonic() - t0
    cpu = time.process_time() + _children_cpu() - cpu0
    load1 = os.getloadavg()[0]
    particles = read_particle_file(h5)
    pl = plateau(particles.time, particles.position[:, 0, 2], WINDOW)
    solver_cpu, steps = _solver_log_numbers(folder / "fluid" / "log.demInterFoam")
    n_cells = int(run._grid(folder / "fluid").n_cells)
    return {
        "cells_per_d": cells_per_d,
        "n_cells": n_cells,
        "fluid_steps": steps,
        "w_measured": pl.w,
        "w_reference": ref.w,
        "error": pl.w / ref.w - 1.0,
        "plateau_drift": pl.drift,
        "wall_s": wall,
        "solver_cpu_s": solver_cpu,
        "total_cpu_s": cpu,
        "solver_us_per_cell_step": 1e6 * solver_cpu / max(1, n_cells * steps),
        "load_start": load0,
        "load_end": load1,
    }


def _atomic_write(path, text):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def to_csv(rows):
    """The rows as CSV text."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def to_markdown(rows, ref, shift, box):
    """The rows as the Markdown report (``box``: the box extents in diameters, (3,))."""
    lines = [
        "# Resolved settling sphere: error and cost against cells per diameter",
        "",
        "Written by `python bench/resolved_settling.py` (scene "
        "`scenes/examples/resolved_settling_sphere.toml`, d = 10 mm, rho_s / rho_f = 2, "
        f"mu = 0.25 Pa s, closed box {box[0]:g} d x {box[1]:g} d x {box[2]:g} d, one fluid "
        "rank; discussion in `docs/coupling_validation.md`, section 4). Reference: "
        f"Schiller-Naumann w_inf = {ref.w_unbounded:.4f} m/s (Re = {ref.re_unbounded:.2f}) "
        f"times Di Felice's wall factor {ref.wall_factor:.4f} at d / D_eq = {ref.d_over_D:.4f} "
        f"(square box as a tube of 1.106 x its side): w_ref = {ref.w:.4f} m/s "
        f"({ref.w_side_as_diameter:.4f} m/s with the side as the tube diameter). Terminal "
        f"velocity: mean speed over t = {WINDOW[0]:g}-{WINDOW[1]:g} s; drift = change of the "
        f"speed across that window. Forcing map grown by {shift:.3f} cells.",
        "",
        "| cells per d | cells | fluid steps | w (m/s) | error | drift | wall (s) "
        "| solver CPU (s) | us per cell-step | load start / end |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cells_per_d']:g} | {r['n_cells']} | {r['fluid_steps']} "
            f"| {r['w_measured']:.4f} | {100 * r['error']:+.1f} % "
            f"| {100 * r['plateau_drift']:+.2f} % "
            f"| {r['wall_s']:.0f} | {r['solver_cpu_s']:.0f} | {r['solver_us_per_cell_step']:.2f} "
            f"| {r['load_start']:.1f} / {r['load_end']:.1f} |"
        )
    lines += [
        "",
        "Wall times depend on the load of the shared 2-core machine (other jobs ran beside "
        "these runs); the solver CPU time is the steadier cost measure.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None):
    """Run the resolutions and write the report."""
    from coupling.physics.resolved_forces import SURFACE_SHIFT

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=float, nargs="+", default=[4, 8, 12])
    parser.add_argument("--end", type=float, default=None, help="simulated time, s")
    parser.add_argument("--shift", type=float, default=None, help="forcing-map growth, cells")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--docs", type=Path, default=DOCS)
    args = parser.parse_args(argv)
    rows = []
    for n in args.cells:
        n = int(n) if float(n).is_integer() else n
        row = run_one(n, end=args.end, shift=args.shift, out=args.out)
        print(
            f"n = {n}: w = {row['w_measured']:.5f} m/s, error {100 * row['error']:+.2f} %, "
            f"wall {row['wall_s']:.0f} s, solver CPU {row['solver_cpu_s']:.0f} s",
            flush=True,
        )
        rows.append(row)
    scene = settling_scene(rows[0]["cells_per_d"])
    ref = reference(scene)
    box = [float(e) / float(scene.particles.diameter[0]) for e in scene.domain.extent]
    shift = SURFACE_SHIFT if args.shift is None else args.shift
    _atomic_write(args.docs / "resolved_settling.csv", to_csv(rows))
    _atomic_write(args.docs / "resolved_settling.md", to_markdown(rows, ref, shift, box))
    return rows


if __name__ == "__main__":
    main()

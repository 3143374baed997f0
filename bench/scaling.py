"""Scaling: wall time per simulated second against particle count and against fluid cells.

DEM: a dense bed of N monodisperse spheres (d = 70 mm, the paper's mean size, rho = 2650
kg/m3, E = 5e7 Pa as in the quick scenes, e = 0.7, mu = 0.5) on a simple cubic lattice of
spacing 0.999 d (every sphere touches its six lattice neighbours, as in a settled bed), with
small seeded random velocities, a floor, end walls and periodic sides, under gravity. The
time step is the scenes' automatic one (20 % of the Rayleigh time); each N runs on one Numba
thread for a fixed number of sphere-steps (about 3e7, at least 100 steps), timed as process
CPU time of the loop alone (JIT and the first rebuild excluded). N = 1e3 ... 3e5.

Fluid: demInterFoam (mode none; interFoam when the solver is not built) on the paper's
8 m x 1 m x 3 m channel with 2.5 m of water at cell sizes 0.2 ... 0.05 m (2.7k ... 192k
cells), CPU time per fluid step from the solver's own log over at least 1e6 cell-steps
(:func:`coupling.foam.solver_cost.measure_solver_cost`), and per simulated second at the
paper's fluid step of 5e-4 s.

Both fits are least squares of log(cost) against log(size): cost ~ size^k; k close to 1 is
linear scaling. Writes ``docs/bench/scaling.{csv,md}`` and prints the table.
Usage: ``python bench/scaling.py [--quick] [--dem-only | --fluid-only]``.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from coupling.foam.solver_cost import COST_DT, measure_solver_cost  # noqa: E402
from dem.material import ContactMaterial, safe_time_step  # noqa: E402
from dem.simulation import Simulation  # noqa: E402
from dem.state import build_bodies, sphere_template  # noqa: E402
from dem.walls import Wall  # noqa: E402

DOCS = ROOT / "docs" / "bench"
DIAMETER = 0.07
SPHERE_COUNTS = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000)
CELL_SIZES = (0.2, 0.14, 0.1, 0.07, 0.05)
SPHERE_STEPS = 3e7
FLUID_CELL_STEPS = 1e6


def lattice_bed(n, diameter=DIAMETER, seed=1):
    """Sphere centres of a simple cubic bed of about ``n`` spheres.

    The bed is 10 spheres wide (periodic y), 20 high and as long as ``n`` needs.

    Returns
    -------
    positions : ndarray, shape (m, 3)
        m >= n centres, m.
    lower, upper : ndarray, shape (3,)
        The domain box, m.
    """
    a = 0.999 * diameter
    ny, nz = 10, 20
    nx = max(2, int(np.ceil(n / (ny * nz))))
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    pos = np.column_stack([ix.ravel(), iy.ravel(), iz.ravel()]) * a + 0.5 * diameter
    rng = np.random.default_rng(seed)
    pos[:, [0, 2]] += rng.uniform(-1e-4, 1e-4, (len(pos), 2)) * diameter
    lower = np.zeros(3)
    upper = np.array([nx * a + 0.5 * diameter, ny * a, (nz + 5) * a])
    return pos, lower, upper


def dem_cost(n, seed=1, sphere_steps=SPHERE_STEPS):
    """CPU cost of the DEM on a bed of about ``n`` spheres (one thread).

    ``sphere_steps`` sets the timed work: steps = max(100, sphere_steps / n_spheres).

    Returns
    -------
    dict
        ``n_spheres``, ``steps``, ``dt`` (s), ``cpu_ns_per_particle_step``,
        ``cpu_s_per_simulated_s``, ``pairs_per_sphere``, ``rebuilds``.
    """
    material = ContactMaterial(2650.0, 5e7, 0.33, 0.7, 0.5, 0.5)
    pos, lower, upper = lattice_bed(n, seed=seed)
    m = len(pos)
    bodies, spheres = build_bodies(
        pos, np.full(m, DIAMETER), np.zeros(m), [sphere_template()], material.density
    )
    rng = np.random.default_rng(seed)
    bodies.velocity[:] = rng.normal(0.0, 0.01, (m, 3))
    mass = material.density * np.pi / 6.0 * DIAMETER**3
    dt = safe_time_step(material, 0.5 * DIAMETER, mass, 1.0).dt_safe
    walls = [
        Wall("floor", "plane", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), friction=0.5),
        Wall("upstream", "plane", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), friction=0.5),
        Wall("downstream", "plane", tuple(upper), (-1.0, 0.0, 0.0), friction=0.5),
    ]
    sim = Simulation(
        bodies,
        spheres,
        material,
        dt,
        lower,
        upper,
        walls=walls,
        periodic_y=True,
        skin=0.1 * DIAMETER,
        n_threads=1,
    )
    sim.step(20)  # JIT compilation and the first neighbour build out of the timing
    steps = max(100, int(sphere_steps / m))
    builds0 = sim.neighbours.n_builds
    cpu0 = time.process_time()
    sim.step(steps)
    cpu = time.process_time() - cpu0
    return {
        "n_spheres": m,
        "steps": steps,
        "dt": dt,
        "cpu_ns_per_particle_step": 1e9 * cpu / (steps * m),
        "cpu_s_per_simulated_s": cpu / (steps * dt),
        "pairs_per_sphere": sim.neighbours.n_pairs / m,
        "rebuilds": sim.neighbours.n_builds - builds0,
    }


def fluid_cost(cell_size, parent, solver):
    """CPU cost of the fluid solver at one cell size (see module docstring)."""
    # ExecutionTime is printed to 0.01 s: at least ~1e6 cell-steps keep that below 0.5 %
    n_cells_estimate = (8.0 / cell_size) * (1.0 / cell_size) * (3.0 / cell_size)
    steps = max(6, math.ceil(FLUID_CELL_STEPS / n_cells_estimate))
    c = measure_solver_cost(parent, cell_size, steps=steps, solver=solver)
    c["steps"] = steps
    c["cell_size"] = cell_size
    c["cpu_s_per_simulated_s"] = c["seconds_per_step"] / COST_DT
    return c


def fitted_exponent(size, cost):
    """k of cost ~ size^k (least squares in log-log)."""
    return float(np.polyfit(np.log(size), np.log(cost), 1)[0])


def _solver():
    try:
        from coupling.foam.install import solver_path

        return "demInterFoam" if solver_path().is_file() else "interFoam"
    except Exception:  # no build tree: the stock solver
        return "interFoam"


CSV_KEYS = ("part", "size", "cost_per_step_s", "cpu_s_per_simulated_s", "detail")


def _row(part, size, per_step, per_simulated_s, detail):
    return dict(zip(CSV_KEYS, (part, size, per_step, per_simulated_s, detail), strict=True))


def _previous_rows(keep_parts):
    """Rows of ``docs/bench/scaling.csv`` whose part starts with one of ``keep_parts``."""
    path = DOCS / "scaling.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        if r["part"].startswith(keep_parts):
            r["size"] = int(r["size"])
            r["cost_per_step_s"] = float(r["cost_per_step_s"])
            r["cpu_s_per_simulated_s"] = float(r["cpu_s_per_simulated_s"])
            out.append(r)
    return out


def _exponents(rows):
    """{part: fitted exponent} over the rows of each part."""
    parts = dict.fromkeys(r["part"] for r in rows)
    k = {}
    for part in parts:
        mine = [r for r in rows if r["part"] == part]
        if len(mine) >= 2:
            k[part] = fitted_exponent(
                [r["size"] for r in mine], [r["cpu_s_per_simulated_s"] for r in mine]
            )
    return k


def _write(rows, load):
    DOCS.mkdir(parents=True, exist_ok=True)
    tmp = DOCS / "scaling.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_KEYS)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, DOCS / "scaling.csv")
    lines = [
        "# Scaling: cost against particle count and fluid cells",
        "",
        f"Generated by `python bench/scaling.py`; load average {load[0]:.2f} at the start and "
        f"{load[1]:.2f} at the end of the last part run (2-core machine; CPU time, not wall "
        "time, so a busy machine changes the numbers less). The fluid rows are at a fixed "
        f"step of {COST_DT} s; a Courant-limited step shrinks with the cell, so a fixed "
        "Courant number adds a factor cells^(1/3) per simulated second.",
        "",
        "| part | size | CPU s per step | CPU s per simulated s | detail |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['part']} | {r['size']} | {r['cost_per_step_s']:.4g} | "
            f"{r['cpu_s_per_simulated_s']:.4g} | {r['detail']} |"
        )
    lines.append("")
    for part, k in _exponents(rows).items():
        lines.append(f"{part}: cost per simulated second ~ size^{k:.3f} (least squares, log-log).")
    tmp = DOCS / "scaling.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, DOCS / "scaling.md")


def dem_rows(counts):
    """Measure the DEM at every sphere count; returns the table rows."""
    rows = []
    for n in counts:
        r = dem_cost(n)
        print(
            f"DEM {r['n_spheres']:>7} spheres: {r['cpu_ns_per_particle_step']:.0f} ns per "
            f"particle-step, {r['cpu_s_per_simulated_s']:.1f} CPU s per simulated s "
            f"({r['steps']} steps, {r['pairs_per_sphere']:.2f} pairs per sphere)",
            flush=True,
        )
        detail = (
            f"{r['cpu_ns_per_particle_step']:.0f} ns/particle-step, dt {r['dt']:.3g} s, "
            f"{r['pairs_per_sphere']:.2f} pairs/sphere"
        )
        per_step = r["cpu_ns_per_particle_step"] * 1e-9 * r["n_spheres"]
        rows.append(
            _row("DEM (spheres)", r["n_spheres"], per_step, r["cpu_s_per_simulated_s"], detail)
        )
    return rows


def fluid_rows(sizes):
    """Measure the fluid solver at every cell size; returns the table rows."""
    solver = _solver()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in sizes:
            r = fluid_cost(c, Path(tmp), solver)
            print(
                f"fluid {r['n_cells']:>7} cells ({c} m): {r['us_per_cell_step']:.2f} us per "
                f"cell-step, {r['cpu_s_per_simulated_s']:.0f} CPU s per simulated s "
                f"({r['steps']} steps)",
                flush=True,
            )
            detail = f"{r['us_per_cell_step']:.2f} us/cell-step, cell {c} m, {r['steps']} steps"
            rows.append(
                _row(
                    f"fluid ({solver})",
                    r["n_cells"],
                    r["seconds_per_step"],
                    r["cpu_s_per_simulated_s"],
                    detail,
                )
            )
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N up to 3e4, cells down to 0.1 m")
    part = ap.add_mutually_exclusive_group()
    part.add_argument("--dem-only", action="store_true", help="keep the table's fluid rows")
    part.add_argument("--fluid-only", action="store_true", help="keep the table's DEM rows")
    args = ap.parse_args(argv)
    counts = [n for n in SPHERE_COUNTS if not args.quick or n <= 30_000]
    sizes = [c for c in CELL_SIZES if not args.quick or c >= 0.1]
    load0 = os.getloadavg()[0]
    if args.fluid_only:
        rows = _previous_rows(("DEM",)) + fluid_rows(sizes)
    elif args.dem_only:
        rows = dem_rows(counts) + _previous_rows(("fluid",))
    else:
        rows = dem_rows(counts) + fluid_rows(sizes)
    for part, k in _exponents(rows).items():
        print(f"{part}: cost ~ size^{k:.3f}", flush=True)
    _write(rows, (load0, os.getloadavg()[0]))
    print(f"wrote {DOCS / 'scaling.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""DEM speed: gravelfoam against LIGGGHTS 3.8 on the same settled beds, side by side.

Beds (made and settled by LIGGGHTS once, cached under ``out/bench/liggghts``): 32,000
monodisperse spheres, d = 2 mm, E = 5 MPa, nu = 0.3, e = 0.5, mu = 0.5, rho = 2500 kg/m3,
dt = 1e-5 s, skin 0.1 d, six walls; and 6,400 five-sphere clumps (32,000 spheres). Both codes
start from the same positions at rest and run the same number of steps; each is timed on
its own loop only (set-up and JIT compilation excluded), with 1 and 2 threads / MPI ranks.
Each pair of runs is repeated (3 times by default, who goes first alternating): LIGGGHTS'
own time varied by +-10 % between single runs on this virtual machine, as much as the
difference being measured. Prints the medians of ns per particle-step (particle = sphere)
and of the ratio LIGGGHTS / gravelfoam (> 1: gravelfoam is faster) with the ranges, and
writes ``docs/bench/dem_vs_liggghts.{csv,md}``.

Usage: ``python bench/bench_dem.py [--steps N] [--repeats K] [--quick]``.
"""

import argparse
import csv
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import liggghts_peer as lp  # noqa: E402

from dem.material import ContactMaterial  # noqa: E402
from dem.shapes import union_mass_properties  # noqa: E402
from dem.simulation import Simulation  # noqa: E402
from dem.state import build_bodies, sphere_template  # noqa: E402
from dem.walls import Wall  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / "out" / "bench" / "liggghts"
DOCS = ROOT / "docs" / "bench"


class _ClumpTemplate:
    """A rigid template from member offsets (relative to the member diameter)."""

    def __init__(self, offsets_rel, radius_rel):
        self.sphere_offsets = np.asarray(offsets_rel, float)
        self.sphere_radii = np.full(len(offsets_rel), radius_rel)
        vol, centroid, tensor = union_mass_properties(self.sphere_offsets, self.sphere_radii)
        assert np.allclose(centroid, 0.0, atol=1e-9)
        eig = np.linalg.eigvalsh(tensor)
        assert np.allclose(eig, eig[0], rtol=1e-6)  # the tetrahedral clump is isotropic
        self.volume = vol
        self.inertia = eig


def _material(p):
    return ContactMaterial(
        p.density, p.youngs_modulus, p.poisson_ratio, p.restitution, p.friction, p.friction
    )


def _walls(lo, hi):
    walls = []
    for k in range(3):
        n = np.zeros(3)
        n[k] = 1.0
        walls.append(Wall(f"lo{k}", "plane", tuple(lo), tuple(n), friction=0.5))
        walls.append(Wall(f"hi{k}", "plane", tuple(hi), tuple(-n), friction=0.5))
    return walls


def gravelfoam_simulation(bed_file, n_threads):
    """A Simulation of the stored bed, at rest, with the bed's contact parameters."""
    bed = lp.load_bed(bed_file)
    p = lp.bed_parameters(bed_file)
    d = bed["diameter"]
    if bed["params"]["kind"] == "spheres":
        pos = bed["positions"]
        b, s = build_bodies(
            pos, np.full(len(pos), d), np.zeros(len(pos)), [sphere_template()], p.density
        )
    else:
        tpl = _ClumpTemplate(bed["template_offsets"] / d, 0.5)
        n = len(bed["body_origin"])
        b, s = build_bodies(
            bed["body_origin"],
            np.full(n, d),
            np.zeros(n),
            [tpl],
            p.density,
            quaternion=bed["body_quaternion"],
        )
    return Simulation(
        b,
        s,
        _material(p),
        p.timestep,
        bed["box_lo"],
        bed["box_hi"],
        walls=_walls(bed["box_lo"], bed["box_hi"]),
        skin=p.skin_fraction * d,
        n_threads=n_threads,
    )


def time_gravelfoam(bed_file, n_steps, n_threads):
    """Loop time of gravelfoam on a bed; returns a dict like ``lp.time_liggghts``."""
    sim = gravelfoam_simulation(bed_file, n_threads)
    sim.step(20)  # JIT compilation and first rebuild out of the timing
    builds0 = sim.neighbours.n_builds
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    sim.step(n_steps)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    n = sim.spheres.n
    return {
        "ns_per_particle_step": 1e9 * wall / (n_steps * n),
        "cpu_ns_per_particle_step": 1e9 * cpu / (n_steps * n),
        "wall_s": wall,
        "n_particles": n,
        "n_steps": n_steps,
        "threads": n_threads,
        "rebuilds": sim.neighbours.n_builds - builds0,
        "pairs_per_sphere": sim.neighbours.n_pairs / n,
    }


def main(argv=None):
    """Run the comparison and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument(
        "--repeats", type=int, default=3, help="pairs of runs per bed and thread count (median)"
    )
    ap.add_argument("--quick", action="store_true", help="spheres only, 1 thread/rank")
    args = ap.parse_args(argv)
    if not lp.liggghts_available():
        print("LIGGGHTS is not installed: apt-get install -y liggghts", file=sys.stderr)
        return 2
    WORK.mkdir(parents=True, exist_ok=True)
    beds = {"spheres 32k": lp.make_settled_bed(WORK)}
    if not args.quick:
        beds["5-sphere clumps 6.4k"] = lp.make_settled_clump_bed(WORK)
    threads = (1,) if args.quick else (1, 2)
    rows = []
    for label, bed in beds.items():
        for k in threads:
            if k > numba.config.NUMBA_NUM_THREADS:
                continue
            gs, ls, ratios = [], [], []
            for rep in range(args.repeats):
                # alternate who goes first: a slow spell of the machine hits both codes
                if rep % 2 == 0:
                    g = time_gravelfoam(bed, args.steps, k)
                    lig = lp.time_liggghts(bed, args.steps, k, WORK / f"bench_{label[:6]}_np{k}")
                else:
                    lig = lp.time_liggghts(bed, args.steps, k, WORK / f"bench_{label[:6]}_np{k}")
                    g = time_gravelfoam(bed, args.steps, k)
                gs.append(g["ns_per_particle_step"])
                ls.append(lig["ns_per_particle_step"])
                ratios.append(ls[-1] / gs[-1])
            ratio = float(np.median(ratios))
            rows.append(
                {
                    "bed": label,
                    "threads_or_ranks": k,
                    "gravelfoam_ns": round(float(np.median(gs)), 1),
                    "liggghts_ns": round(float(np.median(ls)), 1),
                    "speed_ratio_liggghts_over_gravelfoam": round(ratio, 3),
                    "ratio_min": round(min(ratios), 3),
                    "ratio_max": round(max(ratios), 3),
                    "repeats": args.repeats,
                    "gravelfoam_rebuilds": g["rebuilds"],
                    "gravelfoam_pairs_per_sphere": round(g["pairs_per_sphere"], 2),
                    "steps": args.steps,
                }
            )
            print(
                f"{label:22s} {k} thr/rank: gravelfoam {np.median(gs):7.1f} ns "
                f"({min(gs):.1f}-{max(gs):.1f}), LIGGGHTS {np.median(ls):7.1f} ns "
                f"({min(ls):.1f}-{max(ls):.1f}) per particle-step, ratio {ratio:5.2f} "
                f"({min(ratios):.2f}-{max(ratios):.2f}, {args.repeats} pairs)",
                flush=True,
            )
    DOCS.mkdir(parents=True, exist_ok=True)
    with open(DOCS / "dem_vs_liggghts.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with open(DOCS / "dem_vs_liggghts.md", "w") as fh:
        fh.write("| " + " | ".join(rows[0]) + " |\n|" + "---|" * len(rows[0]) + "\n")
        for r in rows:
            fh.write("| " + " | ".join(str(v) for v in r.values()) + " |\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""DEM speed: gravelfoam against LIGGGHTS 3.8 on the same settled beds, side by side.

Beds (made and settled by LIGGGHTS once, cached under ``out/bench/liggghts``): 32,000
monodisperse spheres, d = 2 mm, E = 5 MPa, nu = 0.3, e = 0.5, mu = 0.5, rho = 2500 kg/m3,
dt = 1e-5 s, skin 0.1 d, six walls; and 6,400 five-sphere clumps (32,000 spheres). A flowing
collapse besides the settled beds: the packed 2 m x 2 m block of the paper-geometry slice
(``scenes/slope_spheres_paper_slice_coupled.toml`` run dry: 8,890 spheres of 40-120 mm in a
0.3 m periodic slice, E = 5e7 Pa, the scene's own DEM step and skin; packed by gravelfoam, or
reused from the packing cache) with its gate gone, for ``--collapse-steps`` steps (1 s of the
collapse by default, the fast phase, where list rebuilds are frequent); the one difference
from the scene is that gravelfoam's dashpot uses the Hertz mapping of the restitution
(``damping_mapping = "hertz"``), as LIGGGHTS' ``hertz`` model does. Both codes start from
the same positions at rest and run the same number of steps; each is timed on
its own loop only (set-up and JIT compilation excluded), with 1 and 2 threads / MPI ranks.
Each pair of runs is repeated (3 times by default, who goes first alternating): LIGGGHTS'
own time varied by +-10 % between single runs on this virtual machine, as much as the
difference being measured. Prints the medians of ns per particle-step (particle = sphere)
and of the ratio LIGGGHTS / gravelfoam (> 1: gravelfoam is faster) with the ranges, and
writes ``docs/bench/dem_vs_liggghts.{csv,md}``.

Usage: ``python bench/bench_dem.py [--steps N] [--collapse-steps N] [--repeats K] [--quick]
[--beds NAME ...]``.
"""

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import liggghts_peer as lp  # noqa: E402
import provenance  # noqa: E402

from dem.atomic_write import write_csv_atomic, write_text_atomic  # noqa: E402
from dem.material import ContactMaterial  # noqa: E402
from dem.shapes import union_mass_properties  # noqa: E402
from dem.simulation import Simulation  # noqa: E402
from dem.state import build_bodies, sphere_template  # noqa: E402
from dem.walls import Wall  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
#: The scene whose packed block collapses in the flowing bed (run dry).
COLLAPSE_SCENE = ROOT / "scenes" / "slope_spheres_paper_slice_coupled.toml"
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


def collapse_scene():
    """:data:`COLLAPSE_SCENE` dry (``fluid = "none"``): its packing is the coupled scene's."""
    from coupling.scene.schema import scene_from_dict

    data = tomllib.loads(COLLAPSE_SCENE.read_text())
    data["fluid"] = "none"
    for key in ("coupled", "fluid_properties"):
        data.pop(key, None)
    return scene_from_dict(data, COLLAPSE_SCENE)


def _collapse_run():
    """The bodies of the scene's packed block (packed, or reused from the packing cache) and its
    :class:`coupling.runs.dem_driver.DemRun` set for the bench: no gate, the Hertz dashpot
    mapping (set after the packing, whose cache key holds the walls and the material)."""
    from coupling.runs.dem_driver import DemRun

    run = DemRun(collapse_scene(), Path(tempfile.gettempdir()) / "bench_collapse_unused")
    (bodies, spheres), _ = run.bodies()
    run.walls = [w for w in run.walls if math.isinf(w.remove_at)]
    run.material = dataclasses.replace(run.material, damping_mapping="hertz")
    return run, bodies, spheres


def make_collapse_bed(work):
    """Pack the scene's block (or reuse its cached packing) and store it for both codes."""
    run, bodies, spheres = _collapse_run()
    if spheres.n != bodies.position.shape[0] or np.abs(spheres.offset).max() > 1e-9:
        raise SystemExit(
            f"the collapse scene must be of single spheres ({spheres.n} spheres, "
            f"{bodies.position.shape[0]} bodies, largest offset {np.abs(spheres.offset).max()} m)"
        )
    pos = np.asarray(bodies.position)
    diam = 2.0 * np.asarray(spheres.radius)
    m, s = run.material, run.scene
    if m.rolling_friction != 0.0 or any(w.friction != m.friction for w in run.walls):
        raise SystemExit("the collapse scene must have one friction and no rolling resistance")
    planes = []
    for w in run.walls:
        if w.kind != "plane" or np.count_nonzero(w.normal) != 1:
            raise SystemExit(f"wall {w.name}: the collapse bed takes axis-aligned planes only")
        axis = int(np.flatnonzero(w.normal)[0])
        planes.append((axis, float(w.point[axis])))
    params = lp.GranularParameters(
        m.youngs_modulus,
        m.poisson_ratio,
        m.restitution,
        m.friction,
        m.density,
        run.dt,
        s.neighbours.skin,
    )
    return lp.save_collapse_bed(
        work, pos, diam, s.domain.lower, s.domain.upper, planes, params, COLLAPSE_SCENE.name
    )


def gravelfoam_simulation(bed_file, n_threads):
    """A Simulation of the stored bed, at rest, with the bed's contact parameters."""
    bed = lp.load_bed(bed_file)
    if bed["params"]["kind"] == "collapse":
        run, bodies, spheres = _collapse_run()
        if not np.array_equal(2.0 * np.asarray(spheres.radius), bed["diameters"]):
            raise SystemExit(f"{bed_file} is not this scene's packing: run the bench again")
        return run.simulation(bodies, spheres, n_threads=n_threads)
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
    ap.add_argument(
        "--collapse-steps", type=int, default=14000, help="steps of the flowing collapse"
    )
    ap.add_argument("--quick", action="store_true", help="spheres only, 1 thread/rank")
    ap.add_argument(
        "--beds",
        nargs="+",
        choices=("spheres", "clumps", "collapse"),
        default=("spheres", "clumps", "collapse"),
        help="which beds to time (default all)",
    )
    args = ap.parse_args(argv)
    if not lp.liggghts_available():
        print("LIGGGHTS is not installed: apt-get install -y liggghts", file=sys.stderr)
        return 2
    WORK.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    beds, steps = {}, {}
    if "spheres" in args.beds:
        beds["spheres 32k"] = lp.make_settled_bed(WORK)
    if "clumps" in args.beds and not args.quick:
        beds["5-sphere clumps 6.4k"] = lp.make_settled_clump_bed(WORK)
    if "collapse" in args.beds and not args.quick:
        beds["collapse, paper slice, 8.9k spheres"] = make_collapse_bed(WORK)
        steps["collapse, paper slice, 8.9k spheres"] = args.collapse_steps
    threads = (1,) if args.quick else (1, 2)
    rows = []
    for label, bed in beds.items():
        for k in threads:
            if k > numba.config.NUMBA_NUM_THREADS:
                continue
            gs, ls, ratios = [], [], []
            for rep in range(args.repeats):
                # alternate who goes first: a slow spell of the machine hits both codes
                n_steps = steps.get(label, args.steps)
                work = WORK / f"bench_{label[:6]}_np{k}"
                if rep % 2 == 0:
                    g = time_gravelfoam(bed, n_steps, k)
                    lig = lp.time_liggghts(bed, n_steps, k, work)
                else:
                    lig = lp.time_liggghts(bed, n_steps, k, work)
                    g = time_gravelfoam(bed, n_steps, k)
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
                    "liggghts_rebuilds": lig.get("rebuilds"),
                    "steps": n_steps,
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
    every = set(args.beds) == {"spheres", "clumps", "collapse"} and not args.quick
    stem = "dem_vs_liggghts" if every else "dem_vs_liggghts_" + "_".join(sorted(args.beds))
    write_csv_atomic(DOCS / f"{stem}.csv", rows)
    command = "python bench/bench_dem.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = [
        f"{provenance.generated(command, load0, os.getloadavg()[0])}, {lp.liggghts_version()}.",
        "",
        "| " + " | ".join(rows[0]) + " |",
        "|" + "---|" * len(rows[0]),
        *("| " + " | ".join(str(v) for v in r.values()) + " |" for r in rows),
    ]
    write_text_atomic(DOCS / f"{stem}.md", "\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

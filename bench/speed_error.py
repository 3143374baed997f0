"""Speed against error: what each shortcut of the slope scenes costs and changes.

A mini version of the quick slope (0.5 m x 0.5 m block in a 0.3 m periodic slice, 2 m
channel, quiescent water, 3 s) is run once per setting of one knob, the others at their
defaults; each run is timed (wall s, packing excluded) and post-processed with
``postprocess.metrics.analyse_run``. The reference of each knob is its most faithful setting
in the sweep; the error of a setting is the change of each metric against that reference.
Knobs: stiffness E (the paper's 5e10 Pa is too slow for this bench on 2 cores: the stiffest
run here is 5e9), the DEM step as a fraction of the Rayleigh time, member spheres per gravel
clump, and the fluid model (dry against quiescent water).

Writes ``docs/bench/speed_error.{csv,md}`` and a Pareto plot ``docs/bench/speed_error.png``.
Usage: ``python bench/speed_error.py [--only KNOB]``.
"""

import argparse
import copy
import csv
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "bench" / "speed_error"
DOCS = ROOT / "docs" / "bench"
METRICS = ("tan_repose", "runout_tip", "surface_dm_mm", "moving_layer_porosity_after")


def _mini(base_scene):
    """The mini slope scene (a dict) from a quick scene file."""
    s = tomllib.loads(Path(base_scene).read_text())
    s["domain"]["upper"] = [2.0, 0.3, 1.2]
    for w in s["walls"]:
        if w["name"] == "downstream_end":
            w["point"] = [2.0, 0.0, 0.0]
        if w["name"] == "gate":
            w["origin"] = [0.5, 0.0, 0.0]
            w["edge_v"] = [0.0, 0.0, 1.2]
    pk = s["particles"]["packing"]
    pk["region_upper"] = [0.5, 0.3, 0.5]
    pk["fill_height"] = 0.5
    s["time"]["end"] = 3.0
    s["time"]["output_interval"] = 0.1
    s["fluid_properties"]["water_level"] = 1.2
    s["run"]["checkpoint_interval"] = 0.0
    return s


def _rayleigh_dt(scene, fraction):
    """An explicit DEM step = fraction x the Rayleigh time of the smallest member sphere."""
    from coupling.config import scene_from_dict
    from coupling.scene_build import contact_material, shape_set
    from dem.material import rayleigh_time

    sc = scene_from_dict(scene, "bench")
    mat = contact_material(sc)
    shapes = shape_set(sc)
    r = min(float(t.sphere_radii.min()) for t in shapes.templates) * min(sc.particles.diameters)
    return fraction * rayleigh_time(r, mat.density, mat.shear_modulus, mat.poisson_ratio)


def variants():
    """(knob, label, is_reference, scene dict) of every bench run."""
    sph = _mini(ROOT / "scenes" / "quick_spheres.toml")
    grv = _mini(ROOT / "scenes" / "quick_gravel.toml")
    out = []
    for e in (5e7, 5e8, 5e9):
        s = copy.deepcopy(sph)
        s["material"]["youngs_modulus"] = e
        s["name"] = f"spheres_E{e:.0e}".replace("+", "")
        out.append(("stiffness (spheres)", f"E = {e:.0e} Pa", e == 5e9, s))
    for f in (0.1, 0.2, 0.3, 0.4):
        s = copy.deepcopy(sph)
        s["time"]["dt"] = _rayleigh_dt(s, f)
        s["time"]["allow_unsafe_dt"] = True
        s["name"] = f"spheres_dt{int(f * 100)}"
        out.append(("dt / Rayleigh time (spheres)", f"{f}", f == 0.1, s))
    for k in (3, 5, 8):
        s = copy.deepcopy(grv)
        s["particles"]["spheres_per_clump"] = k
        s["name"] = f"gravel_k{k}"
        out.append(("spheres per clump (gravel)", f"k = {k}", k == 8, s))
    for fluid in ("quiescent", "none"):
        s = copy.deepcopy(sph)
        s["fluid"] = fluid
        s["name"] = f"spheres_fluid_{fluid}"
        out.append(("fluid model (spheres)", fluid, fluid == "quiescent", s))
    return out


def run_one(scene_dict):
    """Run one scene dict; returns (metrics dict, DEM wall seconds) or raises."""
    from coupling.config import load_scene
    from coupling.dem_driver import DemRun
    from coupling.toml_write import dumps_toml
    from postprocess.metrics import analyse_run

    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{scene_dict['name']}.toml"
    path.write_text(dumps_toml(scene_dict))
    run_dir = OUT / scene_dict["name"]
    run = DemRun(load_scene(path), run_dir, overwrite=True, vtk=False)
    run.run()
    analysis = analyse_run(run_dir)
    try:
        return dict(analysis.metrics), run.timings["dem_s"]
    finally:
        analysis.close()


def main(argv=None):
    """Run the sweep and write the table and the plot."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="run only the knob whose name starts with this")
    args = ap.parse_args(argv)
    rows = []
    refs = {}
    todo = [v for v in variants() if not args.only or v[0].startswith(args.only)]
    for knob, label, is_ref, scene in todo:
        t0 = time.monotonic()
        try:
            metrics, wall = run_one(scene)
            status = "ok"
        except Exception as exc:  # an unstable setting is a result, not a crash
            metrics, wall, status = {}, time.monotonic() - t0, f"failed: {exc}"[:200]
        row = {
            "knob": knob,
            "setting": label,
            "reference": is_ref,
            "wall_s": round(wall, 1),
            "status": status,
        }
        for m in METRICS:
            v = metrics.get(m)
            row[m] = None if v is None else round(float(v), 4)
        rows.append(row)
        if is_ref:
            refs[knob] = row
        print(row, flush=True)
    for row in rows:
        ref = refs.get(row["knob"])
        row["speed_gain"] = (
            round(ref["wall_s"] / row["wall_s"], 2) if ref and row["wall_s"] else None
        )
        for m in METRICS:
            a, b = row[m], ref[m] if ref else None
            row[f"d_{m}"] = None if a is None or b is None else round(a - b, 4)
    DOCS.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(DOCS / "speed_error.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    with open(DOCS / "speed_error.md", "w") as fh:
        fh.write("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n")
        for r in rows:
            fh.write("| " + " | ".join("" if r[k] is None else str(r[k]) for k in keys) + " |\n")
    _plot(rows)
    return 0


def _plot(rows):
    """Pareto-style plot: speed gain against the change of tan(phi), one line per knob."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for knob in dict.fromkeys(r["knob"] for r in rows):
        pts = [r for r in rows if r["knob"] == knob and r["d_tan_repose"] is not None]
        if not pts:
            continue
        ax.plot(
            [r["speed_gain"] for r in pts], [abs(r["d_tan_repose"]) for r in pts], "o-", label=knob
        )
        for r in pts:
            ax.annotate(r["setting"], (r["speed_gain"], abs(r["d_tan_repose"])), fontsize=7)
    ax.set_xscale("log")
    ax.set_xlabel("speed gain against the knob's reference (wall-time ratio)")
    ax.set_ylabel("|change of tan(phi)| against the reference")
    ax.set_title("speed against error, mini slope (0.5 m block, 0.3 m slice)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(DOCS / "speed_error.png", dpi=110)


if __name__ == "__main__":
    sys.exit(main())

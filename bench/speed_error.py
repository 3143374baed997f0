"""Speed against error: what each shortcut of the slope scenes costs and changes.

A mini version of the quick slope (0.5 m x 0.5 m block in a 0.3 m periodic slice, 2 m
channel, 3 s) is run per setting of one knob, the others at their defaults (the DEM-only
knobs with ``--seeds`` packings each, default 3, and their metrics averaged), and each run
is post-processed with ``postprocess.metrics.analyse_run``. The reference of each knob is its
most faithful setting; the error of a setting is the change of each metric against it. Knobs
(``--only KEY`` runs one, see ``--list``):

* ``seed-spheres``, ``seed-gravel``: the realisation noise, the reference scene packed with
  other seeds (``particles.seed``); its standard deviation prices every other knob: a change
  counts as larger than the noise when ``|d| > 2 sqrt(sigma_a^2 / n_a + sigma_b^2 / n_b)``
  (two realisations, about 95 %), ``n`` the seeds averaged on each side;
* ``stiffness`` (E = 5e10 Pa, the paper's, down to 5e7), ``dt`` (the DEM step as a fraction
  of the Rayleigh time, with ``time.allow_unsafe_dt``), ``clump`` (member spheres per gravel);
* ``rolling``: spheres with rolling resistance against the gravel clumps: the listed
  ``material.rolling_friction`` values, then the value interpolated to the gravel's tan(phi)
  (the calibrated one) is run too;
* ``fluid``: dry against quiescent water; ``coupled``: demInterFoam (unresolved, kernel void
  fraction) at two cell sizes against quiescent water and dry, all on one packing (the DEM
  step is fixed to ``fluid_dt / 7`` so that every coupled variant packs the same bodies);
  ``interval``: fluid steps per macro step; ``free-surface``: VOF surface on or off;
  ``concurrent``: serial against pipelined DEM and fluid (``coupled.concurrent``), whose gain
  is in wall time (the CPU work is the same), so both run fresh, one after the other, and
  mean something only on an otherwise idle machine (the load is recorded). The coupled
  scenes have a 1.0 m high box with the water at 0.8 m (0.3 m above the block).

Cost: the wall time and the CPU time of the run without its packing: ``time.process_time`` of
this process plus ``resource.getrusage(RUSAGE_CHILDREN)`` (the OpenFOAM programs); the speed
gain is the CPU-time ratio (the machine is shared: the wall time depends on the load, which
``os.getloadavg`` records at the start and end of each run). The DEM runs on one Numba thread
(``--threads``): on a loaded 2-core machine two OpenMP threads wait for each other.

Results are merged per knob into ``docs/bench/speed_error.json`` (rerunning one knob keeps
the others), from which ``docs/bench/speed_error.{csv,md,png}`` are regenerated. The packing
time is measured by wrapping the driver's ``bodies`` call of each run.
Usage: ``python bench/speed_error.py [--only KEY[,KEY]] [--seeds N] [--reuse] [--report]``.
"""

import argparse
import copy
import csv
import hashlib
import json
import math
import os
import platform
import resource
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "bench" / "speed_error"
DOCS = ROOT / "docs" / "bench"
RESULTS = DOCS / "speed_error.json"
METRICS = (
    "tan_repose",
    "runout_tip",
    "surface_dm_mm",
    "moving_layer_porosity_after",
    "time_to_rest",
)
#: Short column names of the metrics in the Markdown table.
SHORT = {
    "tan_repose": "tan(phi)",
    "runout_tip": "runout m",
    "surface_dm_mm": "surface d_m mm",
    "moving_layer_porosity_after": "porosity",
    "time_to_rest": "t_rest s",
}
NOISE_SEEDS = {"spheres": (1, 2, 3, 4, 5), "gravel": (1, 2, 3)}
#: Coupled base: fluid step, s, and DEM steps per fluid step (fixes the DEM step).
FLUID_DT = 5e-4
DEM_PER_FLUID = 7


@dataclass
class Variant:
    """One setting of one knob.

    Attributes
    ----------
    key, knob, setting : str
        Knob key (``--only``), its title, the setting's label.
    reference : bool
        The knob's most faithful setting.
    scene : dict
        The scene (seed of the first run; other seeds replace ``particles.seed``).
    noise : tuple of str
        Realisation-noise groups (``"spheres"``, ``"gravel"``) of this setting.
    seeds : tuple of int
        Seeds run and averaged.
    value : float or None
        Numeric value of the setting (rolling calibration).
    """

    key: str
    knob: str
    setting: str
    reference: bool
    scene: dict
    noise: tuple = ("spheres",)
    seeds: tuple = (1,)
    value: float | None = None
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- scenes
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
    s.pop("description", None)
    return s


def _coupled_base(sph, cell_size=0.1):
    """The mini spheres scene with a 1.0 m box, water at 0.8 m and the coupled table."""
    s = copy.deepcopy(sph)
    s["domain"]["upper"][2] = 1.0
    for w in s["walls"]:
        if w["name"] == "gate":
            w["edge_v"] = [0.0, 0.0, 1.0]
    s["fluid_properties"]["water_level"] = 0.8
    s["time"]["dt"] = FLUID_DT / DEM_PER_FLUID
    s["fluid"] = "coupled"
    s["coupled"] = {
        "mode": "unresolved",
        "cell_size": cell_size,
        "fluid_dt": FLUID_DT,
        "fluid_steps_per_macro": 1,
        "free_surface": True,
        "void_fraction": "kernel",
        "kernel_width": 0.2,
        "eps_min": 0.3,
    }
    return s


def _rayleigh_dt(scene, fraction):
    """An explicit DEM step = fraction x the Rayleigh time of the smallest member sphere."""
    from coupling.scene.build import contact_material, shape_set
    from coupling.scene.schema import scene_from_dict
    from dem.material import rayleigh_time

    sc = scene_from_dict(scene, "bench")
    mat = contact_material(sc)
    shapes = shape_set(sc)
    r = min(float(t.sphere_radii.min()) for t in shapes.templates) * min(sc.particles.diameters)
    return fraction * rayleigh_time(r, mat.density, mat.shear_modulus, mat.poisson_ratio)


def _with(scene, name, **changes):
    """A copy of ``scene`` named ``name`` with ``section.key`` changes (``a__b=v``)."""
    s = copy.deepcopy(scene)
    s["name"] = name
    for path, value in changes.items():
        keys = path.split("__")
        d = s
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return s


#: Knob keys in the order of the table, and their titles.
KNOBS = {
    "seed-spheres": "realisation (seed), spheres",
    "seed-gravel": "realisation (seed), gravel k = 8",
    "stiffness": "stiffness (spheres)",
    "dt": "dt / Rayleigh time (spheres)",
    "clump": "spheres per clump (gravel)",
    "rolling": "spheres + rolling resistance vs gravel k = 8",
    "fluid": "fluid model (spheres)",
    "coupled": "fluid model, coupled (spheres)",
    "interval": "coupling interval (coupled, 0.1 m cells)",
    "free-surface": "free surface (coupled, 0.1 m cells)",
    "concurrent": "serial against concurrent DEM/fluid (coupled, 0.05 m cells)",
}
#: Seeds of the E = 5e10 Pa runs at most (each costs about 15 spheres runs).
PAPER_E_SEEDS = 3
#: Rolling-resistance values run before the calibrated one.
ROLLING = (0.05, 0.1, 0.2)


def variants(seeds=1):
    """Every bench setting, a list of :class:`Variant` (the calibrated rolling one is added
    after its knob's other runs, see :func:`calibrated_rolling`).

    Parameters
    ----------
    seeds : int
        Seeds averaged per setting of the DEM-only knobs (the realisation knobs have their
        own, the coupled knobs one).
    """
    sph = _mini(ROOT / "scenes" / "quick_spheres_quiescent.toml")
    grv = _mini(ROOT / "scenes" / "quick_gravel_quiescent.toml")
    sd = tuple(range(1, seeds + 1))
    out = []
    k = "seed-spheres"
    for seed in NOISE_SEEDS["spheres"]:
        s = _with(sph, f"spheres_seed{seed}", particles__seed=seed)
        out.append(Variant(k, KNOBS[k], f"seed {seed}", seed == 1, s))
    k = "seed-gravel"
    for seed in NOISE_SEEDS["gravel"]:
        s = _with(grv, f"gravel_k8_seed{seed}", particles__seed=seed)
        s["particles"]["spheres_per_clump"] = 8
        out.append(Variant(k, KNOBS[k], f"seed {seed}", seed == 1, s, noise=("gravel",)))
    k = "stiffness"
    for e in (5e10, 5e9, 5e8, 5e7):
        tag = f"{e:.0e}".replace("+", "")
        s = _with(sph, f"spheres_E{tag}", material__youngs_modulus=e)
        n = sd if e != 5e10 else sd[:PAPER_E_SEEDS]
        out.append(Variant(k, KNOBS[k], f"E = {tag} Pa", e == 5e10, s, seeds=n))
    k = "dt"
    for f in (0.1, 0.2, 0.3, 0.4, 0.6, 0.8):
        s = _with(sph, f"spheres_dt{int(f * 100)}", time__allow_unsafe_dt=True)
        s["time"]["dt"] = _rayleigh_dt(s, f)
        out.append(Variant(k, KNOBS[k], f"{f}", f == 0.1, s, seeds=sd))
    k = "clump"
    for n in (3, 5, 8):
        s = _with(grv, f"gravel_k{n}", particles__spheres_per_clump=n)
        out.append(Variant(k, KNOBS[k], f"k = {n}", n == 8, s, noise=("gravel",), seeds=sd))
    k = "rolling"
    s = _with(grv, "gravel_k8", particles__spheres_per_clump=8)
    out.append(Variant(k, KNOBS[k], "gravel k = 8", True, s, noise=("gravel",), seeds=sd))
    for mu in (0.0, *ROLLING):
        s = _with(sph, f"spheres_mur{round(1000 * mu):04d}", material__rolling_friction=mu)
        out.append(Variant(k, KNOBS[k], f"spheres, mu_r = {mu:g}", False, s, seeds=sd, value=mu))
    k = "fluid"
    for fluid in ("quiescent", "none"):
        s = _with(sph, f"spheres_fluid_{fluid}", fluid=fluid)
        out.append(Variant(k, KNOBS[k], fluid, fluid == "quiescent", s, seeds=sd))
    k = "coupled"
    cpl = _coupled_base(sph)
    for h in (0.05, 0.1):
        s = _with(cpl, f"coupled_h{int(h * 1000)}mm", coupled__cell_size=h)
        out.append(Variant(k, KNOBS[k], f"coupled, cells {h} m", h == 0.05, s))
    for fluid in ("quiescent", "none"):
        s = _with(cpl, f"coupledbox_{fluid}", fluid=fluid)
        s.pop("coupled")
        out.append(Variant(k, KNOBS[k], f"{fluid} (same packing)", False, s))
    k = "interval"
    for m in (1, 2, 5, 20, 50):
        s = _with(cpl, f"coupled_h100mm_m{m}", coupled__fluid_steps_per_macro=m)
        out.append(Variant(k, KNOBS[k], f"{m} fluid steps / macro", m == 1, s))
    k = "free-surface"
    for fs in (True, False):
        s = _with(cpl, f"coupled_h100mm_fs{int(fs)}", coupled__free_surface=fs)
        out.append(Variant(k, KNOBS[k], "on" if fs else "off (lid, box full)", fs, s))
    k = "concurrent"
    for conc in (False, True):
        s = _with(cpl, f"coupled_h50mm_conc{int(conc)}", coupled__cell_size=0.05)
        if conc:
            s["coupled"]["concurrent"] = True
        out.append(Variant(k, KNOBS[k], "concurrent" if conc else "serial", not conc, s))
    return out


def calibrated_rolling(rows, template):
    """The rolling value whose tan(phi) matches the gravel reference, as a Variant (or None).

    Linear interpolation of tan(phi) against mu_r between the two run values that bracket
    the gravel's (extrapolated from the last two when none do), limited to [0, 1].
    """
    ref = next((r for r in rows if r["key"] == "rolling" and r["reference"]), None)
    pts = sorted(
        (r["value"], r["tan_repose"])
        for r in rows
        if r["key"] == "rolling" and r["value"] is not None and r["tan_repose"] is not None
    )
    if ref is None or ref["tan_repose"] is None or len(pts) < 2:
        return None
    target = ref["tan_repose"]
    pick = None
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        if (y0 - target) * (y1 - target) <= 0 and y1 != y0:
            pick = (x0, y0, x1, y1)
    if pick is None:
        (x0, y0), (x1, y1) = pts[-2], pts[-1]
        pick = (x0, y0, x1, y1)
    x0, y0, x1, y1 = pick
    mu = x0 if y1 == y0 else x0 + (target - y0) * (x1 - x0) / (y1 - y0)
    mu = round(min(1.0, max(0.0, mu)), 3)
    name = f"spheres_mur{round(1000 * mu):04d}_cal"
    s = _with(template.scene, name, material__rolling_friction=mu)
    return Variant(
        "rolling",
        template.knob,
        f"spheres, mu_r = {mu:g} (calibrated)",
        False,
        s,
        seeds=template.seeds,
        value=None,
        extra={"calibrated_mu_r": mu, "target_tan_repose": target},
    )


# --------------------------------------------------------------------------- running
def _scene_key(scene):
    """Hash of a scene dict without its name (equal scenes share one run)."""
    from coupling.scene.toml_write import dumps_toml

    body = {k: v for k, v in scene.items() if k != "name"}
    return hashlib.sha1(dumps_toml(body).encode()).hexdigest()[:16]


def _cpu():
    """CPU seconds of this process and of its waited-for children."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time(), ch.ru_utime + ch.ru_stime


def run_one(scene_dict):
    """Run one scene dict; returns its record (metrics, timings, status).

    Wall and CPU time are those of the run without the packing; CPU is this process's
    ``process_time`` plus the children's (OpenFOAM) user + system time.
    """
    from coupling.runs.dem_driver import DemRun
    from coupling.scene.schema import load_scene
    from coupling.scene.toml_write import dumps_toml
    from postprocess.metrics import analyse_run

    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{scene_dict['name']}.toml"
    path.write_text(dumps_toml(scene_dict))
    run_dir = OUT / scene_dict["name"]
    rec = {
        "name": scene_dict["name"],
        "scene_key": _scene_key(scene_dict),
        "end_s": float(scene_dict["time"]["end"]),
        "load_start": round(os.getloadavg()[0], 2),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    pack = {"wall": 0.0, "cpu": 0.0}
    w0, (c0, k0) = time.monotonic(), _cpu()
    run = None
    try:
        scene = load_scene(path)
        if scene.fluid == "coupled":
            from coupling.runs.coupled_driver import CoupledRun

            run = CoupledRun(scene, run_dir, overwrite=True, vtk=False)
            dem = run.dem
        else:
            run = dem = DemRun(scene, run_dir, overwrite=True, vtk=False)
        bodies = dem.bodies

        def timed_bodies():
            a, b = time.monotonic(), time.process_time()
            try:
                return bodies()
            finally:
                pack["wall"] = time.monotonic() - a
                pack["cpu"] = time.process_time() - b

        dem.bodies = timed_bodies
        run.run()
        rec["status"] = "ok"
    except Exception as exc:  # an unstable or refused setting is a result, not a crash
        name = type(exc).__name__
        rec["status"] = ("refused" if "Stability" in name else "failed") + f": {name}: {exc}"
    w1, (c1, k1) = time.monotonic(), _cpu()
    rec["load_end"] = round(os.getloadavg()[0], 2)
    rec["packing_wall_s"] = round(pack["wall"], 2)
    rec["wall_s"] = round(w1 - w0 - pack["wall"], 2)
    rec["fluid_cpu_s"] = round(k1 - k0, 2)
    rec["cpu_s"] = round((c1 - c0) - pack["cpu"] + (k1 - k0), 2)
    if getattr(run, "history", None):
        summ = run.summary()
        rec["coupled"] = {
            "totals": {k: round(v, 2) for k, v in summ["totals"].items()},
            "n_macro_steps": summ["n_macro_steps"],
            "dem_steps_per_macro": summ["dem_steps_per_macro"],
            "overhead_fraction": round(summ["overhead_fraction"], 4),
            "exchange_and_wait_fraction": round(summ["exchange_and_wait_fraction"], 4),
            "newton3_max_rel_error": summ["newton3_max_rel_error"],
            "checks": [f"{c['name']}: {c['level']}" for c in summ["checks"]],
            "concurrent": bool(run.cfg.concurrent),
        }
    if run is not None and getattr(run, "findings", None):
        rec["checks"] = [f"{f.name} {f.level}: {f.message}" for f in run.findings]
    rec["n_steps"] = _n_steps(run_dir)
    rec["max_courant"] = _max_courant(run_dir)
    if rec["status"] == "ok" or (run_dir / "particles.h5").is_file():
        try:
            analysis = analyse_run(run_dir)
            try:
                m = analysis.metrics
                rec["n_bodies"] = int(m["n_bodies"])
                rec["t_end"] = float(m["t_end"])
                for k in METRICS:
                    v = m.get(k)
                    rec[k] = None if v is None or not math.isfinite(v) else round(float(v), 4)
            finally:
                analysis.close()
        except Exception as exc:  # a run that stopped too early may have no metrics
            rec["analysis"] = f"{type(exc).__name__}: {exc}"[:300]
    if rec["status"] != "ok":
        rec["status"] = rec["status"][:400]
    return rec


def _max_courant(run_dir):
    """Largest fluid Courant number in ``run_dir/fluid/log.demInterFoam`` (None: no log)."""
    path = Path(run_dir) / "fluid" / "log.demInterFoam"
    if not path.is_file():
        return None
    best = 0.0
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("Courant Number mean:"):
                try:
                    best = max(best, float(line.split("max:")[1]))
                except (IndexError, ValueError):
                    continue
    return best


def _n_steps(run_dir):
    """DEM steps of a finished run, from its run marker (None when absent)."""
    try:
        return int(json.loads((Path(run_dir) / "gravelfoam-run.json").read_text())["n_steps"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


class Runner:
    """Runs scenes once per content (memo by scene key), optionally reusing stored records."""

    def __init__(self, stored=None):
        # a stored failure is not reused: it may have been the bench's, not the setting's
        ok = ("ok", "refused")
        self.memo = {k: r for k, r in (stored or {}).items() if r["status"].startswith(ok)}
        self.ran = []

    def record(self, scene):
        key = _scene_key(scene)
        if key not in self.memo:
            print(f"== run {scene['name']} (load {os.getloadavg()[0]:.2f})", flush=True)
            rec = run_one(scene)
            print(json.dumps(rec), flush=True)
            self.memo[key] = rec
            self.ran.append(key)
        return self.memo[key]


def _mean(values):
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else None


def _std(values):
    vals = [v for v in values if v is not None]
    if len(vals) < 2:
        return None
    m = sum(vals) / len(vals)
    return math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))


def measure(variant, runner):
    """The table row of one variant: its runs (one per seed) averaged."""
    recs = []
    for seed in variant.seeds:
        s = variant.scene
        if seed != 1:
            s = _with(s, f"{s['name']}_seed{seed}", particles__seed=seed)
        recs.append(runner.record(s))
    row = {
        "key": variant.key,
        "knob": variant.knob,
        "setting": variant.setting,
        "reference": variant.reference,
        "noise": "+".join(variant.noise),
        "value": variant.value,
        "runs": [r["name"] for r in recs],
        **variant.extra,
    }
    return aggregate(row, recs)


def aggregate(row, recs):
    """Fill ``row`` from its runs' records: counts, mean costs and metrics over the seeds.

    A setting whose runs all failed has no metrics (the frames before the failure are not a
    result); ``time_to_rest`` is a mean only when every seed came to rest.
    """
    ok = [r for r in recs if r["status"] == "ok"]
    bad = [r for r in recs if r["status"] != "ok"]
    row.update(
        {
            "seeds": len(ok),
            "status": "ok" if not bad else (bad[-1]["status"] if not ok else "partly ok"),
            "n_bodies": _mean([r.get("n_bodies") for r in ok]),
            "end_s": recs[0]["end_s"],
            "wall_s": _mean([r["wall_s"] for r in ok]),
            "cpu_s": _mean([r["cpu_s"] for r in ok]),
            "fluid_cpu_s": _mean([r["fluid_cpu_s"] for r in ok]),
            "n_steps": _mean([r.get("n_steps") for r in ok]),
            "wall_over_cpu": _mean([r["wall_s"] / r["cpu_s"] for r in ok if r["cpu_s"]]),
            "load": [recs[0]["load_start"], recs[-1]["load_end"]],
            "failed_while_packing": bool(bad) and all(r["wall_s"] < 0.05 for r in bad),
            "max_courant": recs[0].get("max_courant"),
        }
    )
    for m in METRICS:
        vals = [r.get(m) for r in ok]
        if m == "time_to_rest" and any(v is None for v in vals):
            vals = []
        row[m] = _mean(vals)
        row[f"sd_{m}"] = _std(vals)
    for extra in ("coupled", "checks"):
        if extra in recs[0]:
            row[extra] = recs[0][extra]
    return row


# --------------------------------------------------------------------------- derived numbers
def noise_of(rows):
    """Per noise group and metric: mean, std (n - 1), range and n over the seed runs."""
    out = {}
    for group, key in (("spheres", "seed-spheres"), ("gravel", "seed-gravel")):
        rs = [r for r in rows if r["key"] == key and r["status"] == "ok"]
        if len(rs) < 2:
            continue
        out[group] = {}
        for m in METRICS:
            vals = [r[m] for r in rs if r[m] is not None]
            out[group][m] = {
                "mean": _mean(vals),
                "std": _std(vals),
                "range": (max(vals) - min(vals)) if vals else None,
                "n": len(vals),
            }
    return out


def derive(rows, noise):
    """Speed gain (CPU ratio), changes against the reference, noise threshold per row."""
    refs = {r["key"]: r for r in rows if r["reference"]}
    for row in rows:
        dem_cpu = (row["cpu_s"] or 0.0) - (row["fluid_cpu_s"] or 0.0)
        work = (row.get("n_steps") or 0) * (row.get("n_bodies") or 0)
        row["ns_per_body_step"] = round(1e9 * dem_cpu / work, 1) if work and dem_cpu else None
        ref = refs.get(row["key"])
        ok = ref and ref["cpu_s"] and row["cpu_s"]
        row["speed_gain"] = round(ref["cpu_s"] / row["cpu_s"], 2) if ok else None
        ok_w = ref and ref["wall_s"] and row["wall_s"]
        row["speed_gain_wall"] = round(ref["wall_s"] / row["wall_s"], 2) if ok_w else None
        above = []
        for m in METRICS:
            a, b = row[m], ref[m] if ref else None
            d = None if a is None or b is None else a - b
            row[f"d_{m}"] = d
            groups = row["noise"].split("+")
            ref_groups = ref["noise"].split("+") if ref else groups
            var = 0.0
            known = True
            for gs, n in ((groups, row["seeds"] or 1), (ref_groups, (ref or row)["seeds"] or 1)):
                sig = [noise.get(g, {}).get(m, {}).get("std") for g in gs]
                if any(s is None for s in sig):
                    known = False
                    continue
                var += max(s * s for s in sig) / n
            thr = 2.0 * math.sqrt(var) if known else None
            row[f"thr_{m}"] = thr
            if row["reference"] or d is None or thr is None:
                continue
            if abs(d) > thr:
                above.append(SHORT[m])
        if row["reference"]:
            row["vs_noise"] = "reference"
        elif row["status"] not in ("ok", "partly ok"):
            row["vs_noise"] = "-"
        elif row["key"].startswith("seed-"):
            row["vs_noise"] = "(noise sample)"
        else:
            row["vs_noise"] = ", ".join(above) if above else "none above noise"
    return rows


# --------------------------------------------------------------------------- writing
CSV_KEYS = (
    "knob",
    "setting",
    "reference",
    "seeds",
    "status",
    "n_bodies",
    "end_s",
    "cpu_s",
    "fluid_cpu_s",
    "wall_s",
    "speed_gain",
    "speed_gain_wall",
    "n_steps",
    "ns_per_body_step",
    "wall_over_cpu",
    *METRICS,
    *(f"d_{m}" for m in METRICS),
    *(f"thr_{m}" for m in METRICS),
    "vs_noise",
)


def _fmt(v, digits=4):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    return str(v)


def write_csv(rows, path):
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_KEYS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k), 6) if k != "reference" else r[k] for k in CSV_KEYS})
    os.replace(tmp, path)


def _row_md(r, first):
    cells = [
        r["knob"] if first else "",
        r["setting"],
        _fmt(r["reference"]),
        _fmt(r["seeds"]),
        _fmt(r["cpu_s"], 3),
        _fmt(r["wall_s"], 3),
        _fmt(r["speed_gain"], 3),
        _fmt(r.get("speed_gain_wall"), 3),
    ]
    for m in METRICS:
        v, d = r[m], r[f"d_{m}"]
        txt = _fmt(v, 3)
        if d is not None and not r["reference"]:
            txt += f" ({d:+.3g})"
        cells.append(txt)
    status = r["status"]
    cells.append(r["vs_noise"] if status in ("ok", "partly ok") else status.split(":")[0])
    return "| " + " | ".join(cells) + " |"


def write_md(rows, noise, meta, path):
    """The Markdown report (recommendations, noise, the table, coupled details, notes)."""
    lines = ["# Speed against error (mini slope)", ""]
    lines += recommendations(rows, noise)
    lines += [
        "",
        "## How it was measured",
        "",
        "Mini slope: 0.5 m x 0.5 m block of the quick scenes' five sizes (40-120 mm, "
        f"{meta.get('bodies', '')} bodies) in a 0.3 m periodic slice, 2 m channel "
        "(downstream wall at 2 m), 3 s after "
        "the gate is removed; spheres E = 5e7 Pa, quiescent water, auto DEM step unless the "
        "knob says otherwise. The reference of each knob is its most faithful setting "
        "(marked); the change against it is in brackets. Costs are those of the run without "
        "its packing: CPU s = DEM process CPU time + the OpenFOAM programs' CPU time; the "
        "speed gain is the reference's CPU time over the setting's. `vs noise` lists the "
        "metrics whose change is larger than 2 sqrt(sigma_a^2/n_a + sigma_b^2/n_b), sigma the "
        "realisation noise of the particle kind (the seed knobs), n the seeds averaged. "
        "The coupled knobs run one packing for all their settings (same seed and DEM "
        "step), so their differences come from the dynamics alone; they are judged against "
        "the same seed noise, which is probably an upper bound of theirs (one coupled run "
        "per setting: not measured). t_rest is the time to rest after the gate opened, "
        "blank when a seed had not come to rest by the end.",
        "",
        "All runs of the table: "
        + (
            "{runs} runs, {wall_min:.0f} min of wall time ({packing_wall_min:.0f} min of it "
            "packing), {cpu_min:.0f} min of CPU time without the packing.".format(**meta["total"])
            if meta.get("total")
            else ""
        ),
        "",
        f"Machine: {meta.get('machine', '')}; {meta.get('threads', 1)} Numba thread(s). "
        "Load (1-minute load average, 2 cores; another long DEM job held one core) at the "
        "start / end of the last sweep of each knob:",
        "",
    ]
    for key, title in KNOBS.items():
        info = meta.get("knobs", {}).get(key)
        if info:
            lines.append(
                f"* {title}: {info['load'][0]:.2f} / {info['load'][1]:.2f} "
                f"({info['date']}, {info['wall_min']:.1f} min of runs)"
            )
    lines += ["", "## Realisation noise (same scene, other packing seeds)", ""]
    lines.append("| kind | metric | mean | std | range | seeds |")
    lines.append("|---|---|---|---|---|---|")
    for group, per in noise.items():
        for m, st in per.items():
            lines.append(
                f"| {group} | {SHORT[m]} | {_fmt(st['mean'], 4)} | {_fmt(st['std'], 3)} | "
                f"{_fmt(st['range'], 3)} | {st['n']} |"
            )
    lines += ["", "## The table", ""]
    head = ["knob", "setting", "ref", "seeds", "CPU s", "wall s", "speed gain (CPU)"]
    head += ["speed gain (wall)"]
    head += [SHORT[m] for m in METRICS] + ["vs noise"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for i, r in enumerate(rows):
        lines.append(_row_md(r, i == 0 or rows[i - 1]["key"] != r["key"]))
    lines += ["", "## Per knob: larger than the noise?", ""]
    lines += verdicts(rows)
    lines += coupled_details(rows)
    lines += failures(rows)
    lines += ["", "## Notes", ""] + [f"* {n}" for n in notes(rows)]
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def _get(rows, key, setting=None, ref=False):
    for r in rows:
        if r["key"] == key and (r["reference"] if ref else r["setting"] == setting):
            return r
    return None


def _change(r, m, digits=2, unit=""):
    d = r.get(f"d_{m}") if r else None
    if d is None:
        return "n/a"
    thr = r.get(f"thr_{m}")
    tag = "" if thr is None else (" (noise)" if abs(d) <= thr else "")
    return f"{d:+.{digits}g}{unit}{tag}"


def _gain(r):
    g = r.get("speed_gain") if r else None
    return "n/a" if g is None else f"x{g:.3g}"


def _metrics_text(r, keys=("tan_repose", "runout_tip", "moving_layer_porosity_after")):
    names = {
        "tan_repose": "tan(phi)",
        "runout_tip": "runout",
        "surface_dm_mm": "surface d_m",
        "moving_layer_porosity_after": "porosity",
    }
    units = {"runout_tip": " m", "surface_dm_mm": " mm"}
    return ", ".join(f"{names[m]} {_change(r, m, unit=units.get(m, ''))}" for m in keys)


ALL4 = ("tan_repose", "runout_tip", "surface_dm_mm", "moving_layer_porosity_after")


def _summary(r, keys=ALL4, against=""):
    """'gain against X; changes' of a row, the changes within the noise marked."""
    if r is None:
        return "n/a"
    if r["status"] not in ("ok", "partly ok"):
        return r["status"].split(":")[0]
    vs = f" against {against}" if against else ""
    return f"{_gain(r)}{vs}; {_metrics_text(r, keys)}"


def _above(r, m):
    """+1 / -1 when the change of ``m`` is above the noise (its sign), 0 when within."""
    d, thr = (r or {}).get(f"d_{m}"), (r or {}).get(f"thr_{m}")
    if d is None or thr is None or abs(d) <= thr:
        return 0
    return 1 if d > 0 else -1


def _right_wrong(r, keys=ALL4):
    """'right: ...; wrong: ...' from the noise flags of a row."""
    words = {
        "tan_repose": ("steeper slope", "flatter slope", "the repose angle"),
        "runout_tip": ("longer runout", "shorter runout", "the runout"),
        "surface_dm_mm": ("coarser surface", "finer surface", "the surface d_m"),
        "moving_layer_porosity_after": ("looser layer", "denser layer", "the porosity"),
    }
    right = [words[m][2] for m in keys if _above(r, m) == 0]
    wrong = [words[m][0 if _above(r, m) > 0 else 1] for m in keys if _above(r, m) != 0]
    out = f"right (within the noise): {', '.join(right) or 'nothing'}"
    return out + (f"; wrong: {', '.join(wrong)}" if wrong else "")


def recommendations(rows, noise):
    """The "recommended settings" paragraph; the choices are fixed, the numbers are read
    from the table (speed gain in CPU time, change against the knob's reference)."""
    get = {
        "e7": ("stiffness", "E = 5e07 Pa"),
        "e9": ("stiffness", "E = 5e09 Pa"),
        "dt2": ("dt", "0.2"),
        "dt4": ("dt", "0.4"),
        "dt6": ("dt", "0.6"),
        "dt8": ("dt", "0.8"),
        "k3": ("clump", "k = 3"),
        "k5": ("clump", "k = 5"),
        "q": ("coupled", "quiescent (same packing)"),
        "h10": ("coupled", "coupled, cells 0.1 m"),
        "fs": ("free-surface", "off (lid, box full)"),
        "m2": ("interval", "2 fluid steps / macro"),
        "m5": ("interval", "5 fluid steps / macro"),
        "m20": ("interval", "20 fluid steps / macro"),
    }
    g = {k: _get(rows, *v) for k, v in get.items()}
    cal = next((r for r in rows if r["key"] == "rolling" and "calibrated" in r["setting"]), None)
    e10 = _get(rows, "stiffness", ref=True)
    sn = noise.get("spheres", {}).get("tan_repose", {}).get("std")
    gn = noise.get("gravel", {}).get("tan_repose", {}).get("std")
    mu = cal["setting"].split("=")[1].split("(")[0].strip() if cal else "n/a"
    fs_gain = (g["fs"] or {}).get("speed_gain") or 0.0
    lines = ["## Recommended settings", ""]
    lines.append(
        "Measured on the mini slope (0.5 m block, 3 s): speed gain in CPU time against the "
        "most faithful setting of each knob, then the change of tan(phi), runout, surface "
        "d_m and moving-layer porosity, means over the seeds; '(noise)' marks a change "
        "within the realisation noise (packings with other seeds: tan(phi) std "
        f"{_fmt(sn, 2)} for spheres, {_fmt(gn, 2)} for gravel; one mini run against another "
        f"resolves tan(phi) only to about +-{_fmt(2 * math.sqrt(2) * sn if sn else None, 2)})."
    )
    lines += [
        "",
        "**Quick runs** (design, sweeps):",
        "",
        f"* `material.youngs_modulus = 5e7` ({_summary(g['e7'], against='5e10 Pa')}).",
        "* DEM step: `time.steps_per_contact = 10` (0.2 of the Rayleigh time on these sizes; "
        f"the default 20 gives 0.1): {_summary(g['dt2'])}; 0.4 of the Rayleigh time: "
        f"{_summary(g['dt4'], ('tan_repose', 'runout_tip'))}; 0.6: "
        f"{_summary(g['dt6'], ('tan_repose', 'runout_tip'))}; 0.8: "
        + ("blows up (while packing)" if g["dt8"] and g["dt8"]["seeds"] == 0 else "runs")
        + ".",
        "* Gravel with `particles.spheres_per_clump = 5` "
        f"({_summary(g['k5'], against='k = 8')}; "
        f"k = 3: {_summary(g['k3'], ('tan_repose', 'moving_layer_porosity_after'))}).",
        f"* Or spheres with `material.rolling_friction = {mu}`, calibrated to the gravel's "
        f"tan(phi) from 0.05, 0.1 and 0.2 ({_summary(cal, against='gravel k = 8')}): "
        f"{_right_wrong(cal)}.",
        '* `fluid = "quiescent"` instead of the coupled fluid '
        f"({_summary(g['q'], against='coupled, 0.05 m cells, same packing')}): "
        f"{_right_wrong(g['q'])}.",
        "",
        "**Paper-scale runs**:",
        "",
        "* Gravel clumps of k = 8 and the paper's E = 5e10 Pa: "
        f"{_fmt((e10 or {}).get('cpu_s'), 3)} s CPU per mini run against "
        f"{_fmt((g['e7'] or {}).get('cpu_s'), 3)} s at 5e7 (E = 5e9: {_summary(g['e9'])})"
        + (
            "; the mini slope sees no stiffness effect above the noise down to 5e7: the "
            "packing matters more than the stiffness here."
            if all(
                r["vs_noise"] == "none above noise"
                for r in rows
                if r["key"] == "stiffness" and not r["reference"]
            )
            else "."
        ),
        '* Coupled unresolved fluid (`coupled.void_fraction = "kernel"`, cells about the '
        "particle size): 0.1 m cells instead of 0.05 m give "
        f"{_summary(g['h10'])}"
        + (
            ": not converged at 0.1 m, use 0.05 m or finer."
            if any(_above(g["h10"], m) for m in ALL4)
            else " (within the noise)."
        ),
        "* `coupled.fluid_steps_per_macro = 1`: "
        + "; ".join(
            f"{k[1:]}: "
            + (
                g[k]["status"].split(":")[0]
                if g[k] and g[k]["seeds"] == 0
                else _summary(g[k], ("tan_repose", "runout_tip"))
            )
            for k in ("m2", "m5", "m20")
        )
        + " (see the coupling interval note below).",
        "* `coupled.free_surface`: "
        + ("off for a submerged block (" if fs_gain >= 1.1 else "turning it off gains nothing (")
        + _summary(g["fs"])
        + ").",
    ]
    return lines


def verdicts(rows):
    """One line per knob: which settings change which metric by more than the noise."""
    out = []
    for key, title in KNOBS.items():
        rs = [r for r in rows if r["key"] == key and not r["reference"]]
        if not rs:
            continue
        if key.startswith("seed-"):
            continue
        parts = []
        for r in rs:
            if r["status"] not in ("ok", "partly ok"):
                parts.append(f"{r['setting']}: {r['status'].split(':')[0]}")
            else:
                parts.append(f"{r['setting']}: {r['vs_noise']}")
                if key == "concurrent" and r.get("speed_gain_wall"):
                    parts[-1] += f" (wall time x{r['speed_gain_wall']:.3g})"
        out.append(f"* **{title}**: " + "; ".join(parts) + ".")
    return out


def coupling_loss(coupled, fluid_cpu_s):
    """:func:`coupling.runs.coupled_driver.coupling_loss` of a stored record (None for records of
    older bench versions, which lack the loop time or the mode)."""
    from coupling.runs.coupled_driver import coupling_loss as loss

    t = coupled.get("totals", {})
    if fluid_cpu_s is None or "concurrent" not in coupled or not t.get("loop_s"):
        return None
    return loss(t["loop_s"], t.get("dem_s", 0.0), fluid_cpu_s, coupled["concurrent"])


def coupled_details(rows):
    """Timing split and checks of the coupled runs."""
    rs = [r for r in rows if r.get("coupled")]
    if not rs:
        return []
    out = ["", "## Coupled runs: where the time goes", ""]
    out.append(
        "Wall-time split of the DEM process (fluid wait = waiting for demInterFoam), the "
        "coupling overhead (exchange I/O + mapping over the macro steps' wall time), the "
        "coupling loss (the share of the loop's wall time beyond the two solvers' own work: "
        "1 - (DEM s + fluid CPU s) / loop s serial, 1 - max(DEM s, fluid CPU s) / loop s "
        "concurrent; it holds the exchange, the mapping and every wait for a message), the "
        "OpenFOAM CPU time, the largest fluid Courant number in the solver log, and the "
        "worst relative Newton-third-law residual of the exchange."
    )
    out.append("")
    out.append(
        "| run | status | macro steps | DEM steps / macro | DEM s | fluid wait s | "
        "exchange I/O s | mapping s | overhead | coupling loss | fluid CPU s | max Courant | "
        "Newton-3 error |"
    )
    out.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    seen = set()
    for r in rs:
        name = r["runs"][0]
        if name in seen:
            continue
        seen.add(name)
        c, t = r["coupled"], r["coupled"]["totals"]
        loss = coupling_loss(c, r.get("fluid_cpu_s"))
        out.append(
            f"| {name} | {r['status'].split(':')[0]} | {c['n_macro_steps']} | "
            f"{c['dem_steps_per_macro']} | "
            f"{t['dem_s']:.1f} | {t['fluid_wait_s']:.1f} | {t['exchange_io_s']:.1f} | "
            f"{t['mapping_s']:.1f} | {100 * c['overhead_fraction']:.1f} % | "
            f"{'-' if loss is None else f'{100 * loss:.1f} %'} | "
            f"{_fmt(r['fluid_cpu_s'], 3)} | {_fmt(r.get('max_courant'), 2)} | "
            f"{c['newton3_max_rel_error']:.1e} |"
        )
    return out


def failures(rows):
    """The messages of refused or failed settings."""
    rs = [r for r in rows if r["status"] not in ("ok",)]
    if not rs:
        return []
    out = ["", "## Refused or failed settings", ""]
    for r in rs:
        out.append(f"* {r['knob']}, {r['setting']}: `{r['status']}`")
    return out


def notes(rows):
    """Remarks with their numbers: load, threads, E = 5e10, dry runout, coupled waiting."""
    out = []
    ratios = sorted(r["wall_over_cpu"] for r in rows if r.get("wall_over_cpu"))
    if ratios:
        out.append(
            f"Wall / CPU time of the runs: {ratios[0]:.2f} to {ratios[-1]:.2f} (median "
            f"{ratios[len(ratios) // 2]:.2f}): the machine was shared with other jobs, so the "
            "wall times say more about the load than about the setting; the speed gains use "
            "CPU time. The DEM ran on one Numba thread: an earlier version of this table, on "
            "two OpenMP threads of the loaded machine, timed the very same run (E = 5e7, "
            "quiescent, seed 1) at 12.4 s once and 192 s another time."
        )
    seeds = [r for r in rows if r["key"] == "seed-spheres" and r["cpu_s"]]
    if len(seeds) > 1:
        c = [r["cpu_s"] for r in seeds]
        out.append(
            f"CPU time of one spheres run over the 5 seeds: {min(c):.1f}-{max(c):.1f} s "
            f"({100 * (max(c) - min(c)) / min(c):.0f} % spread), "
            f"{_fmt(seeds[0].get('ns_per_body_step'), 3)} ns per body-step."
        )
    e10 = _get(rows, "stiffness", ref=True)
    if e10 and e10["status"] in ("ok", "partly ok"):
        out.append(
            f"E = 5e10 Pa (the paper's) fits the bench: {_fmt(e10['n_steps'], 3)} DEM steps "
            f"for 3 s, {_fmt(e10['cpu_s'], 3)} s CPU per mini run "
            f"({_fmt(e10['ns_per_body_step'], 3)} ns per body-step), {e10['seeds']} seed(s)."
        )
    dry = [r for r in rows if r["setting"].startswith("none") and r["runout_tip"]]
    if dry and max(r["runout_tip"] for r in dry) >= 1.99:
        out.append(
            "Dry runs (fluid none) reach the downstream wall at 2 m: their runout is capped "
            "there, so its change is a lower bound."
        )
    cpl = [r for r in rows if r.get("coupled") and r["status"] == "ok"]
    if cpl:
        wait = sum(r["coupled"]["totals"]["fluid_wait_s"] for r in cpl)
        fcpu = sum(r["fluid_cpu_s"] or 0.0 for r in cpl)
        out.append(
            f"Coupled runs: the DEM side waited {wait:.0f} s of wall time for the fluid "
            f"against {fcpu:.0f} s of fluid CPU time in all (the OpenFOAM programs, "
            "blockMesh and setFields included): the rest is the load and the exchange's "
            "polling back-off (1 ms doubling to 50 ms on both sides), which is why the CPU "
            "time is the cost compared here."
        )
    ms = {int(r["setting"].split()[0]): r for r in rows if r["key"] == "interval"}
    bad = {m: r for m, r in ms.items() if r["status"].startswith("failed")}
    if bad:
        cour = ", ".join(
            f"{_fmt(r.get('max_courant'), 2)} (m = {m})"
            for m, r in sorted(ms.items())
            if r.get("max_courant") is not None
        )
        what = "; ".join(
            f"m = {m}: {r['status'].split(': ', 1)[1].split(': position')[0].split(';')[0]}"
            for m, r in bad.items()
        )
        out.append(
            "Coupling interval m > 1 breaks the mini slope, a solver matter: demInterFoam "
            "sets eps = max(1 - alphaSolid, eps_min) from the macro step's new alphaSolid "
            "at every fluid step, so the whole change of eps over the macro step enters "
            "continuity (d eps / dt) in the first of its m fluid steps, at m times the mean "
            "rate, and none in the others. The fluid velocity spikes in that first step "
            "(largest fluid Courant number "
            + cour
            + "; log.demInterFoam shows the spike once per macro step) and the particles "
            "see the spiked field. Failures: "
            + what
            + ". Interpolating alphaSolid linearly in time over the macro step (old and new "
            "field) would spread the source evenly; it is not done here (solver code)."
        )
    dt = [r for r in rows if r["key"] == "dt" and r["status"].startswith("failed")]
    if dt:
        out.append(
            "DEM step: "
            + ", ".join(r["setting"] for r in dt)
            + " of the Rayleigh time fails"
            + (" already while packing" if all(r.get("failed_while_packing") for r in dt) else "")
            + " (a body above the speed bound); the largest step that ran is "
            + max(
                (r["setting"] for r in rows if r["key"] == "dt" and r["status"] == "ok"), key=float
            )
            + "."
        )
    return out


def plot(rows, noise, path):
    """Pareto-style plot: CPU speed gain against |change of tan(phi)|, one line per knob."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for key, title in KNOBS.items():
        if key.startswith("seed-"):
            continue
        pts = [
            r for r in rows if r["key"] == key and r["d_tan_repose"] is not None and r["speed_gain"]
        ]
        if not pts:
            continue
        pts.sort(key=lambda r: r["speed_gain"])
        ax.plot(
            [r["speed_gain"] for r in pts],
            [abs(r["d_tan_repose"]) for r in pts],
            "o-",
            label=title,
        )
        for r in pts:
            if not r["reference"]:
                ax.annotate(r["setting"], (r["speed_gain"], abs(r["d_tan_repose"])), fontsize=6)
    sn = noise.get("spheres", {}).get("tan_repose", {}).get("std")
    if sn:
        three = 2 * math.sqrt(2 / 3) * sn
        ax.axhspan(0, three, color="0.85", zorder=0)
        ax.axhline(2 * math.sqrt(2) * sn, color="0.5", ls="--", lw=0.8, zorder=0)
        ax.text(
            0.01,
            three,
            "spheres noise, 3 seeds against 3",
            transform=ax.get_yaxis_transform(),
            fontsize=7,
            va="bottom",
        )
        ax.text(
            0.01,
            2 * math.sqrt(2) * sn,
            "one run against one",
            transform=ax.get_yaxis_transform(),
            fontsize=7,
            va="bottom",
        )
    ax.set_xscale("log")
    ax.set_xlabel("speed gain against the knob's reference (CPU-time ratio)")
    ax.set_ylabel("|change of tan(phi)| against the reference")
    ax.set_title("speed against error, mini slope (0.5 m block, 0.3 m slice)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- main
def _load_results():
    if RESULTS.is_file():
        return json.loads(RESULTS.read_text())
    return {"rows": [], "records": {}, "meta": {"knobs": {}, "notes": []}}


def _selected(spec):
    if not spec:
        return list(KNOBS)
    keys = []
    for part in spec.split(","):
        part = part.strip()
        hit = [k for k in KNOBS if k == part]
        hit = hit or [k for k, t in KNOBS.items() if t.startswith(part) or k.startswith(part)]
        if not hit:
            raise SystemExit(f"--only {part!r}: no such knob; knobs: {', '.join(KNOBS)}")
        keys += [k for k in hit if k not in keys]
    return keys


def main(argv=None):
    """Run the selected knobs, merge them into the stored results, write table and plot."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated knob keys (or title prefixes) to run")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per setting of DEM knobs")
    ap.add_argument("--threads", type=int, default=1, help="Numba threads of the DEM")
    ap.add_argument("--reuse", action="store_true", help="reuse stored runs of equal scenes")
    ap.add_argument("--report", action="store_true", help="only rewrite CSV/MD/PNG")
    ap.add_argument("--list", action="store_true", help="list the knobs and their settings")
    args = ap.parse_args(argv)
    if args.list:
        for v in variants(args.seeds):
            print(f"{v.key:14s} {v.setting:32s} {'ref' if v.reference else ''}")
        return 0
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    store = _load_results()
    meta = store["meta"]
    meta["threads"] = args.threads
    meta["machine"] = (
        f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    )
    if not args.report:
        keys = _selected(args.only)
        runner = Runner(store["records"] if args.reuse else None)
        all_v = variants(args.seeds)
        new_rows = []
        for key in keys:
            t0, load0 = time.monotonic(), os.getloadavg()[0]
            todo = [v for v in all_v if v.key == key]
            rows_k = [measure(v, runner) for v in todo]
            if key == "rolling" and todo:
                extra = calibrated_rolling(rows_k, todo[-1])
                if extra is not None:
                    rows_k.append(measure(extra, runner))
            new_rows += rows_k
            meta["knobs"][key] = {
                "load": [round(load0, 2), round(os.getloadavg()[0], 2)],
                "date": time.strftime("%Y-%m-%d %H:%M"),
                "wall_min": (time.monotonic() - t0) / 60.0,
            }
            # merge after every knob: an interrupted sweep keeps what it finished
            rows = [r for r in store["rows"] if r["key"] != key] + rows_k
            order = list(KNOBS)
            rows.sort(key=lambda r: order.index(r["key"]) if r["key"] in order else len(order))
            store["rows"] = rows
            for k in runner.ran:
                store["records"][k] = runner.memo[k]
            _save(store)
            _write_all(store)
    _write_all(store)
    return 0


def _save(store):
    DOCS.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(store, indent=1))
    os.replace(tmp, RESULTS)


def _backfill(store):
    """Complete the stored records (step counts, Courant numbers from the run folders) and
    aggregate every row again from its records, so the table follows the rules of
    :func:`aggregate` whatever version of the bench wrote the row."""
    by_name = {}
    for rec in store["records"].values():
        if rec.get("n_steps") is None:
            rec["n_steps"] = _n_steps(OUT / rec["name"])
        if "max_courant" not in rec:
            rec["max_courant"] = _max_courant(OUT / rec["name"])
        by_name[rec["name"]] = rec
    for row in store["rows"]:
        recs = [by_name.get(n) for n in row["runs"]]
        if all(r is not None for r in recs) and recs:
            aggregate(row, recs)


def _write_all(store):
    """Derived numbers, then CSV, Markdown and plot from the stored rows."""
    rows = store["rows"]
    if not rows:
        return
    _backfill(store)
    used = {n for r in rows for n in r["runs"]}
    recs = [r for r in store["records"].values() if r["name"] in used]
    store["meta"]["total"] = {
        "runs": len(recs),
        "wall_min": sum(r["wall_s"] + r["packing_wall_s"] for r in recs) / 60.0,
        "cpu_min": sum(r["cpu_s"] for r in recs) / 60.0,
        "packing_wall_min": sum(r["packing_wall_s"] for r in recs) / 60.0,
    }
    noise = noise_of(rows)
    derive(rows, noise)
    nb = [r["n_bodies"] for r in rows if r.get("n_bodies")]
    store["meta"]["bodies"] = f"{min(nb):.0f}-{max(nb):.0f}" if nb else "?"
    DOCS.mkdir(parents=True, exist_ok=True)
    write_csv(rows, DOCS / "speed_error.csv")
    write_md(rows, noise, store["meta"], DOCS / "speed_error.md")
    plot(rows, noise, DOCS / "speed_error.png")


if __name__ == "__main__":
    sys.exit(main())

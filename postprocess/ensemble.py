"""Ensembles of runs that differ only in the packing seed: mean, standard error and per-seed values.

``gravelfoam case --seeds N`` runs every scene N times (packing seeds ``seed .. seed+N-1``) and
post-processes each run; this module reads their ``results/metrics.json`` and writes
``ROOT/ensemble.json`` and ``ROOT/ensemble.md``:

* for each scene and metric: the per-seed values, their mean, the standard error of the mean
  ``SE = s / sqrt(n)`` (``s`` the sample standard deviation, ``n`` the seeds with a finite
  value) and the 95 % interval ``mean +- t(0.975, n - 1) SE`` (Student's t);
* tan(phi) also with its analysis spread: the mean over seeds of the half range of the fit
  window family (:data:`postprocess.surface.FIT_WINDOWS`), next to the realisation spread;
* two scenes (spheres and gravel): the difference of the means with
  ``SE = sqrt(SE_a^2 + SE_b^2)`` (the packings are independent) and its 95 % interval
  (Welch-Satterthwaite degrees of freedom), and the ratio of their tan(phi) means (the
  paper's 1.5) with its delta-method SE and a t interval (the smaller n - 1 degrees of freedom);
* the paper's value where the comparison is like for like (tan(phi) for any block, the
  paper says it does not change with the block; the runout for the paper's 2 m block, its 1 m
  block or its movable bed, matched to the run's block; time to rest and surface d_m only for a
  2 m block on a fixed bed), and whether the difference is larger than the 95 % interval.
  Everything else is shown as "not comparable" with the reason.

Coupled scenes with quiescent-water twins (``twins``): the twins are scenes of the ensemble
too, and each coupled scene also gets its paired differences to its twin, seed by seed
(:func:`postprocess.twin.paired_differences`). The spheres-gravel difference is taken
between the two scenes that are not twins.

A difference inside the interval is written "within uncertainty": it is not a finding.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy import stats

from dem.atomic_write import write_text_atomic
from postprocess.report import jsonable, load_reference

__all__ = ["METRICS", "summarise", "ensemble", "write_ensemble"]

#: (key in metrics.json, label, digits) of the metrics an ensemble reports.
METRICS = (
    ("initial_porosity", "initial porosity (column)", 3),
    ("tan_repose", "tan(phi)", 3),
    ("repose_deg", "phi (deg)", 3),
    ("runout_tip", "runout tip from the back face (m)", 3),
    ("time_to_rest", "time to rest after the gate (s)", 3),
    ("packed_dm_mm", "d_m packed (mm)", 3),
    ("surface_dm_initial_mm", "d_m surface layer before (mm)", 3),
    ("surface_dm_mm", "d_m surface layer after (mm)", 3),
    ("moving_layer_porosity_before", "moving-layer porosity before", 3),
    ("moving_layer_porosity_after", "moving-layer porosity after", 3),
    ("dzdx_small_mean", "dz/dx small group", 3),
    ("dzdx_large_mean", "dz/dx large group", 3),
)

RESULTS_DIR = "results"
METRICS_FILE = "metrics.json"


def summarise(values):
    """Mean, standard error and 95 % interval of per-seed values.

    Parameters
    ----------
    values : sequence of float or None
        One per seed; None and non-finite values are left out (``n`` counts the rest).

    Returns
    -------
    dict
        ``values`` (as given, None for missing), ``n``, ``mean``, ``sd``, ``se``, ``ci95``
        (half-width; NaN below two values).
    """
    vals = [None if v is None or not math.isfinite(float(v)) else float(v) for v in values]
    x = np.array([v for v in vals if v is not None], dtype=np.float64)
    n = int(x.size)
    mean = float(np.mean(x)) if n else float("nan")
    sd = float(np.std(x, ddof=1)) if n > 1 else float("nan")
    se = sd / math.sqrt(n) if n > 1 else float("nan")
    ci = float(stats.t.ppf(0.975, n - 1) * se) if n > 1 else float("nan")
    return {"values": vals, "n": n, "mean": mean, "sd": sd, "se": se, "ci95": ci}


def _difference(a, b):
    """b - a of two summaries, with its standard error and Welch 95 % interval."""
    if a["n"] < 2 or b["n"] < 2:
        return {"diff": b["mean"] - a["mean"], "se": float("nan"), "ci95": float("nan")}
    va, vb = a["se"] ** 2, b["se"] ** 2
    se = math.sqrt(va + vb)
    den = va * va / (a["n"] - 1) + vb * vb / (b["n"] - 1)
    dof = (va + vb) ** 2 / den if den > 0 else float(a["n"] + b["n"] - 2)
    return {"diff": b["mean"] - a["mean"], "se": se, "ci95": float(stats.t.ppf(0.975, dof) * se)}


def _paper(metrics, ref, key):
    """(paper value or None, note) for a like-for-like comparison of ``key``."""
    kind = metrics.get("kind")
    node = ref.get("results", {}).get(kind, {}) if kind in ("spheres", "gravel") else {}
    blk = metrics["block"]
    length = blk["x1"] - blk["x0"]
    paper_block = abs(length - 2.0) < 0.1 and abs(blk["height"] - 2.0) < 0.1
    one_metre = abs(length - 1.0) < 0.05 and abs(blk["height"] - 1.0) < 0.05
    movable = metrics.get("bed_height", 0.0) > 0.0
    if not node:
        return None, "no paper value for this kind"
    if key == "tan_repose":
        return node.get("tan_repose"), "same for the paper's blocks"
    if key == "repose_deg":
        return node.get("repose_deg"), "same for the paper's blocks"
    if key == "runout_tip":
        if movable and paper_block:
            return node.get("runout_tip_movable_bed"), "paper's movable bed"
        if movable:
            return None, "paper's movable bed is under its 2 m block: not comparable"
        if one_metre:
            return node.get("runout_tip_1m_block"), "paper's 1 m block"
        if paper_block:
            return node.get("runout_tip"), "paper's 2 m block"
        return None, f"no paper value for a {length:.3g} m block"
    if key in ("time_to_rest", "surface_dm_mm"):
        if paper_block and not movable:
            return node.get(key), "paper's 2 m block"
        return None, "paper gives it for the 2 m block on a fixed bed only: not comparable"
    return None, ""


def _read_metrics(folder):
    path = Path(folder) / RESULTS_DIR / METRICS_FILE
    with path.open(encoding="utf-8") as f:
        return json.load(f)


def ensemble(members, reference=None, twins=None):
    """The ensemble summary of scenes run over several seeds.

    Parameters
    ----------
    members : dict of str to list of Path
        Scene name to the run folders of its seeds (each post-processed: it holds
        ``results/metrics.json``).
    reference : dict, optional
        The paper's numbers (:func:`postprocess.report.load_reference`).
    twins : dict of str to str, optional
        Coupled scene name to its quiescent twin's name (both in ``members``).

    Returns
    -------
    dict
        ``paired`` (coupled scene name to its twin's name and
        :func:`postprocess.twin.paired_differences`);
        ``scenes``: per scene ``folders``, ``kind``, ``metrics`` (key to :func:`summarise`
        plus ``paper``, ``paper_note``, ``paper_diff``, ``beyond_uncertainty``) and
        ``tan_window_half_range`` (summary over seeds); ``difference`` (two scenes only): key
        to :func:`_difference` of the second scene minus the first, with ``beyond_uncertainty``.
    """
    from postprocess.twin import paired_differences

    ref = reference or {}
    twins = dict(twins or {})
    out = {"scenes": {}, "difference": None, "paired": {}}
    summaries = []
    twin_names = set(twins.values())
    for name, folders in members.items():
        runs = [_read_metrics(f) for f in folders]
        first = runs[0]
        scene = {"folders": [str(f) for f in folders], "kind": first.get("kind"), "metrics": {}}
        for key, _, _ in METRICS:
            summ = summarise([r.get(key) for r in runs])
            paper, note = _paper(first, ref, key)
            summ["paper"], summ["paper_note"] = paper, note
            if paper is not None and summ["n"] >= 2:
                diff = summ["mean"] - float(paper)
                summ["paper_diff"] = diff
                summ["beyond_uncertainty"] = bool(abs(diff) > summ["ci95"])
            else:
                summ["paper_diff"] = None if paper is None else summ["mean"] - float(paper)
                summ["beyond_uncertainty"] = None
            scene["metrics"][key] = summ
        halves = []
        for r in runs:
            lo, hi = r.get("tan_repose_window_min"), r.get("tan_repose_window_max")
            ok = lo is not None and hi is not None
            halves.append(0.5 * (hi - lo) if ok else None)
        scene["tan_window_half_range"] = summarise(halves)
        at_rest = [r.get("time_to_rest") is not None for r in runs]
        scene["seeds_at_rest"] = int(sum(at_rest))
        out["scenes"][name] = scene
        if name not in twin_names:
            summaries.append(scene)
    for name, twin in twins.items():
        coupled = [_read_metrics(f) for f in members[name]]
        still = [_read_metrics(f) for f in members[twin]]
        out["paired"][name] = {"twin": twin, "differences": paired_differences(coupled, still)}
    if len(summaries) == 2:
        a, b = summaries
        diff = {}
        for key, _, _ in METRICS:
            d = _difference(a["metrics"][key], b["metrics"][key])
            d["beyond_uncertainty"] = bool(abs(d["diff"]) > d["ci95"]) if d["ci95"] > 0 else None
            diff[key] = d
        out["difference"] = diff
        out["tan_ratio"] = _ratio(a["metrics"]["tan_repose"], b["metrics"]["tan_repose"], 1.5)
    return out


def _ratio(a, b, paper):
    """b / a of two summaries' means with its delta-method SE and a 95 % interval (Student's t
    with the smaller ensemble's n - 1 degrees of freedom: conservative)."""
    r = b["mean"] / a["mean"] if a["mean"] else float("nan")
    if a["n"] < 2 or b["n"] < 2:
        return {"ratio": r, "se": float("nan"), "ci95": float("nan"), "beyond_uncertainty": None}
    se = abs(r) * math.sqrt((a["se"] / a["mean"]) ** 2 + (b["se"] / b["mean"]) ** 2)
    ci = float(stats.t.ppf(0.975, min(a["n"], b["n"]) - 1) * se)
    return {"ratio": r, "se": se, "ci95": ci, "beyond_uncertainty": bool(abs(r - paper) > ci)}


def _fmt(v, digits=3):
    if v is None or not math.isfinite(float(v)):
        return "n/a"
    return f"{float(v):.{digits}g}"


def _verdict(flag):
    return {True: "yes", False: "within uncertainty", None: "-"}[flag]


def _markdown(summary, root):
    from postprocess.twin import paired_section

    twin_names = {p["twin"] for p in summary.get("paired", {}).values()}
    names = list(summary["scenes"])
    pair = [n for n in names if n not in twin_names]
    lines = [
        "# Ensemble over packing seeds",
        "",
        f"Run folders under `{root}`. Each value: mean +- 95 % interval (t-distribution over "
        "the seeds), with the standard error (SE) and the per-seed values below. A difference "
        "is a finding only where it is larger than its 95 % interval.",
        "",
    ]
    for name in names:
        sc = summary["scenes"][name]
        n_runs = len(sc["folders"])
        lines += [
            f"## {name} ({sc['kind']}, {n_runs} seeds, {sc['seeds_at_rest']} at rest)",
            "",
            "| metric | mean +- 95 % | SE | per seed | paper | paper - mean beyond uncertainty? |",
            "|---|---|---|---|---|---|",
        ]
        for key, label, digits in METRICS:
            m = sc["metrics"][key]
            per_seed = ", ".join(_fmt(v, digits) for v in m["values"])
            paper = "-" if m["paper"] is None else f"{_fmt(m['paper'], digits)} ({m['paper_note']})"
            if m["paper"] is None and m["paper_note"]:
                paper = m["paper_note"]
            lines.append(
                f"| {label} | {_fmt(m['mean'], digits)} +- {_fmt(m['ci95'], 2)} | "
                f"{_fmt(m['se'], 2)} | {per_seed} | {paper} | {_verdict(m['beyond_uncertainty'])} |"
            )
        w = sc["tan_window_half_range"]
        t = sc["metrics"]["tan_repose"]
        lines += [
            "",
            f"tan(phi) spread: realisation SD {_fmt(t['sd'], 2)} over the seeds; analysis "
            f"spread (half range over the fit windows) {_fmt(w['mean'], 2)} on average.",
            "",
        ]
    if summary["difference"] is not None:
        a, b = pair
        lines += [
            f"## {b} - {a}",
            "",
            "| metric | difference +- 95 % | SE | beyond uncertainty? |",
            "|---|---|---|---|",
        ]
        for key, label, digits in METRICS:
            d = summary["difference"][key]
            lines.append(
                f"| {label} | {_fmt(d['diff'], digits)} +- {_fmt(d['ci95'], 2)} | "
                f"{_fmt(d['se'], 2)} | {_verdict(d['beyond_uncertainty'])} |"
            )
        ta = summary["scenes"][a]["metrics"]["tan_repose"]["values"]
        tb = summary["scenes"][b]["metrics"]["tan_repose"]["values"]
        ratios = [y / x for x, y in zip(ta, tb, strict=False) if x and y]
        if ratios:
            r = summary["tan_ratio"]
            lines += [
                "",
                f"tan(phi) ratio {b}/{a}: {_fmt(r['ratio'])} +- {_fmt(r['ci95'], 2)} (ratio of "
                f"the means, SE {_fmt(r['se'], 2)} by the delta method; the paper: 1.5, "
                f"{'beyond' if r['beyond_uncertainty'] else 'within'} the interval); per seed "
                "offset: " + ", ".join(_fmt(x) for x in ratios),
            ]
    if summary.get("paired"):
        lines += ["", "## Does each scene need the CFD? Coupled against quiescent twins", ""]
        for name, p in summary["paired"].items():
            lines += paired_section(name, p["twin"], p["differences"])
    return "\n".join(lines) + "\n"


def write_ensemble(root, members, reference=None, twins=None):
    """Write ``ROOT/ensemble.json`` and ``ROOT/ensemble.md`` (atomically).

    Parameters
    ----------
    root : str or Path
    members : dict of str to list of Path
        As :func:`ensemble`.
    reference : str or Path, optional
        The paper's reference TOML (default: the shipped one).
    twins : dict of str to str, optional
        As :func:`ensemble`.

    Returns
    -------
    Path
        ``ROOT/ensemble.md``.
    """
    root = Path(root)
    summary = ensemble(members, load_reference(reference), twins)
    text = json.dumps(jsonable(summary), indent=1, allow_nan=False)
    write_text_atomic(root / "ensemble.json", text)
    return write_text_atomic(root / "ensemble.md", _markdown(summary, root))

"""A coupled run beside its quiescent-water twin: does this scene need the CFD?

The twin (:func:`coupling.runs.case.quiescent_twin`) is the same scene, packing and end time
in still water. Each metric of the coupled run is set beside the twin's and their difference
``coupled - twin`` is judged against what is known of its uncertainty:

* one pair (``--seeds 1``): the analysis spread only, where the metric has one (tan(phi): the
  range of the window-by-window differences over the fit-window family
  :data:`postprocess.surface.FIT_WINDOWS`; dz/dx: twice the standard errors of the two group
  means). The realisation spread (how much another packing moves the difference) is not
  measured by one pair, and the verdict says so: a difference larger than the analysis
  spread is "larger than the analysis spread", not a finding;
* several seeds (:func:`paired_differences`): the per-seed differences of the same packings
  (a paired comparison: the packing's own effect cancels), their mean, standard error and the
  Student-t 95 % interval; a difference whose interval excludes zero is "beyond
  uncertainty", otherwise "within uncertainty".

A metric that is a lower bound in either run (the runout of a deposit not at rest) is flagged.
The two runs must share the packing: their initial porosity and packed d_m are compared and a
mismatch is stated on top of the section.
"""

from __future__ import annotations

import math

import numpy as np

from postprocess.ensemble import summarise

__all__ = ["TWIN_METRICS", "pair_rows", "paired_differences", "pair_section", "paired_section"]

#: (key in metrics.json, label, digits) of the metrics set beside the twin's.
TWIN_METRICS = (
    ("tan_repose", "tan(phi)", 3),
    ("repose_deg", "phi (deg)", 3),
    ("runout_tip", "runout tip from the back face (m)", 3),
    ("surface_dm_mm", "d_m surface layer after (mm)", 3),
    ("moving_layer_porosity_after", "moving-layer porosity after", 3),
    ("dzdx_small_mean", "dz/dx small group", 3),
    ("dzdx_large_mean", "dz/dx large group", 3),
    ("dzdx_large_minus_small", "dz/dx large - small", 3),
    ("final_cluster_kinetic_energy", "deposit kinetic energy at the end (J)", 3),
)

#: Relative difference of initial porosity and packed d_m above which two runs are not twins.
SAME_PACKING_RTOL = 1e-6


def _num(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v if math.isfinite(v) else float("nan")


def _fmt(v, digits=3):
    v = _num(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def _analysis_spread(key, coupled, twin):
    """(low, high) of the difference over the analysis choices, or None."""
    if key == "tan_repose":
        a, b = coupled.get("tan_repose_windows"), twin.get("tan_repose_windows")
        if a is not None and b is not None and len(a) == len(b):
            d = np.array([_num(x) - _num(y) for x, y in zip(a, b, strict=True)])
            d = d[np.isfinite(d)]
            if d.size:
                return float(d.min()), float(d.max())
    if key in ("dzdx_small_mean", "dzdx_large_mean", "dzdx_large_minus_small"):
        se = math.hypot(_num(coupled.get(key + "_se")), _num(twin.get(key + "_se")))
        if math.isfinite(se):
            d = _num(coupled.get(key)) - _num(twin.get(key))
            return d - 2.0 * se, d + 2.0 * se
    return None


def _lower_bound(key, m):
    return key == "runout_tip" and not math.isfinite(_num(m.get("time_to_rest")))


def same_packing(coupled, twin):
    """Whether the two runs start from the same packed state (porosity and d_m equal)."""
    for key in ("initial_porosity", "packed_dm_mm", "n_bodies"):
        a, b = _num(coupled.get(key)), _num(twin.get(key))
        if not (math.isfinite(a) and math.isfinite(b)):
            return False
        if abs(a - b) > SAME_PACKING_RTOL * max(abs(a), abs(b), 1e-30):
            return False
    return True


def pair_rows(coupled, twin):
    """One row per metric of one coupled run and its twin.

    Parameters
    ----------
    coupled, twin : dict
        The two runs' ``metrics.json`` contents.

    Returns
    -------
    list of dict
        ``key``, ``label``, ``digits``, ``coupled``, ``twin``, ``diff`` (coupled - twin),
        ``spread`` ((low, high) of the difference over the analysis choices, or None),
        ``verdict`` (str) and ``flags`` (list of str).
    """
    rows = []
    for key, label, digits in TWIN_METRICS:
        a, b = _num(coupled.get(key)), _num(twin.get(key))
        diff = a - b
        spread = _analysis_spread(key, coupled, twin)
        flags = []
        if _lower_bound(key, coupled):
            flags.append("coupled run not at rest: lower bound")
        if _lower_bound(key, twin):
            flags.append("twin not at rest: lower bound")
        if not math.isfinite(diff):
            verdict = "n/a"
        elif spread is None:
            verdict = "realisation spread not measured (one pair: run --seeds 3)"
        elif spread[0] > 0.0 or spread[1] < 0.0:
            verdict = (
                "larger than the analysis spread; realisation spread not measured "
                "(one pair: run --seeds 3)"
            )
        else:
            verdict = "within the analysis spread"
        rows.append(
            {
                "key": key,
                "label": label,
                "digits": digits,
                "coupled": a,
                "twin": b,
                "diff": diff,
                "spread": spread,
                "verdict": verdict,
                "flags": flags,
            }
        )
    return rows


def pair_section(coupled, twin, twin_folder=None):
    """Markdown lines of a coupled run's report: the metrics beside its twin's.

    Parameters
    ----------
    coupled, twin : dict
        ``metrics.json`` of the coupled run and of its quiescent twin.
    twin_folder : path-like, optional
        Named in the text.

    Returns
    -------
    list of str
    """
    where = f" (`{twin_folder}`)" if twin_folder is not None else ""
    lines = [
        "## Does this scene need the CFD? The quiescent-water twin",
        "",
        f"The twin{where} is this scene with the same packing and end time in still water "
        '(`fluid = "quiescent"`: buoyancy, drag against still water and added mass, no '
        "fluid solved). Difference = coupled - twin.",
        "",
    ]
    if not same_packing(coupled, twin):
        lines += [
            "**The two runs do not start from the same packing** (initial porosity "
            f"{_fmt(coupled.get('initial_porosity'), 6)} against "
            f"{_fmt(twin.get('initial_porosity'), 6)}, {coupled.get('n_bodies')} against "
            f"{twin.get('n_bodies')} bodies): the difference mixes the fluid's effect with "
            "the packing's.",
            "",
        ]
    lines += [
        "| metric | coupled | quiescent twin | difference | over the analysis choices | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in pair_rows(coupled, twin):
        d = r["digits"]
        spread = f"{_fmt(r['spread'][0], d)} to {_fmt(r['spread'][1], d)}" if r["spread"] else "-"
        verdict = r["verdict"] + "".join(f"; {f}" for f in r["flags"])
        lines.append(
            f"| {r['label']} | {_fmt(r['coupled'], d)} | {_fmt(r['twin'], d)} | "
            f"{_fmt(r['diff'], d)} | {spread} | {verdict} |"
        )
    lines.append("")
    return lines


def paired_differences(coupled_list, twin_list):
    """Per-seed paired differences coupled - twin, with mean, SE and 95 % interval.

    Parameters
    ----------
    coupled_list, twin_list : list of dict
        ``metrics.json`` of the coupled runs and of their twins, seed by seed.

    Returns
    -------
    dict
        Per metric key: ``values`` (per seed, None where either is missing), ``n``, ``mean``,
        ``sd``, ``se``, ``ci95`` (half-width, NaN below two pairs), ``beyond`` (True when the
        interval excludes zero, None below two pairs), ``lower_bound`` (True when any run of
        the metric is a lower bound); and ``same_packing`` (list of bool per seed).
    """
    if len(coupled_list) != len(twin_list):
        raise ValueError(f"{len(coupled_list)} coupled runs against {len(twin_list)} twins")
    out = {
        "same_packing": [same_packing(c, t) for c, t in zip(coupled_list, twin_list, strict=True)]
    }
    for key, _, _ in TWIN_METRICS:
        vals = []
        bound = False
        for c, t in zip(coupled_list, twin_list, strict=True):
            d = _num(c.get(key)) - _num(t.get(key))
            vals.append(d if math.isfinite(d) else None)
            bound = bound or _lower_bound(key, c) or _lower_bound(key, t)
        summ = summarise(vals)
        ci = summ["ci95"]
        beyond = bool(abs(summ["mean"]) > ci) if summ["n"] > 1 and math.isfinite(ci) else None
        out[key] = {**summ, "beyond": beyond, "lower_bound": bound}
    return out


def paired_section(name, twin_name, paired):
    """Markdown lines of an ensemble: one coupled scene's paired differences to its twin."""
    n = max((paired[k]["n"] for k, _, _ in TWIN_METRICS), default=0)
    lines = [
        f"### {name} against its quiescent twin {twin_name} (paired by seed, {n} pairs)",
        "",
        "Difference = coupled - twin of the same packing, mean +- 95 % interval (Student t "
        "over the pairs); beyond uncertainty when the interval excludes zero.",
        "",
    ]
    if not all(paired["same_packing"]):
        lines += [f"**Some pairs do not share their packing**: {paired['same_packing']}.", ""]
    lines += [
        "| metric | mean difference | 95 % interval | per seed | verdict |",
        "|---|---|---|---|---|",
    ]
    for key, label, d in TWIN_METRICS:
        p = paired[key]
        if p["beyond"] is None:
            verdict = "one pair: not resolved"
        else:
            verdict = "beyond uncertainty" if p["beyond"] else "within uncertainty"
        if p["lower_bound"]:
            verdict += "; a run not at rest: runout a lower bound"
        per = ", ".join(_fmt(v, d) for v in p["values"])
        lines.append(
            f"| {label} | {_fmt(p['mean'], d)} | +- {_fmt(p['ci95'], 2)} | {per} | {verdict} |"
        )
    lines.append("")
    return lines

"""The run report: ``metrics.json`` and a Markdown page that sets every number beside the paper's.

``metrics.json`` is the :class:`~postprocess.metrics.RunAnalysis` metrics plus its time series,
NaN written as ``null``, written atomically. The Markdown report (``report.md``) has one table:
metric, this run, the other run (when a pair of runs is given, e.g. spheres against gravel),
and the paper's value from the reference TOML (``results.spheres`` or ``results.gravel`` by
the run's kind, ``setup`` for the packing). The paper's block is 2 m; for a scaled scene the
paper's lengths are also shown multiplied by the block's x scale (the paper's own 1 m block
halves the runout: 2.5 m against 5.0 m, 2.1 m against 4.3 m). The reference file is optional:
without it the paper column stays empty.
"""

import json
import math
import os
import tomllib
from pathlib import Path

import numpy as np

from dem.atomic_write import write_text_atomic

__all__ = [
    "DEFAULT_REFERENCE",
    "load_reference",
    "write_metrics_json",
    "write_report",
    "jsonable",
]

DEFAULT_REFERENCE = Path(__file__).resolve().parent / "paper_results.toml"
"""The paper's numbers, shipped with the package."""


def load_reference(path=None):
    """Read the paper's reference numbers; {} when the file is missing or unreadable.

    Parameters
    ----------
    path : str or Path, optional
        Default: ``postprocess/paper_results.toml``, shipped with the package.

    Returns
    -------
    dict
    """
    path = Path(DEFAULT_REFERENCE if path is None else path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def jsonable(value):
    """Convert numpy values and NaN/inf (to None) recursively for strict JSON."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_metrics_json(analysis, folder, figures=()):
    """Write ``metrics.json`` (metrics, series, figure names) atomically into ``folder``.

    Returns
    -------
    Path
    """
    data = dict(analysis.metrics)
    data["figures"] = list(figures)
    data["series"] = analysis.series
    text = json.dumps(jsonable(data), indent=1, allow_nan=False)
    return write_text_atomic(Path(folder) / "metrics.json", text + "\n")


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"


def _paper(ref, kind, key):
    node = ref.get("results", {}).get(kind, {}) if kind in ("spheres", "gravel") else {}
    return node.get(key)


def _paper_block(m):
    """True when the run's block has the paper's length and height (2 m x 2 m)."""
    sx, _, sz = m["block"]["scale_xyz"]
    return abs(sx - 1.0) < 0.05 and abs(sz - 1.0) < 0.05


def _at_rest(m):
    v = m.get("time_to_rest")
    return v is not None and isinstance(v, int | float) and math.isfinite(v)


def _flagged(value, flags):
    """``value`` with its flags in brackets (flags that are empty are left out)."""
    flags = [f for f in flags if f]
    return f"{value} ({'; '.join(flags)})" if flags else value


def _rows(m, ref):
    """(label, value text, key, paper text) of the report table.

    Every paper value that is not a like-for-like comparison says so in its cell: values the
    paper gives only for its 2 m block (time to rest, surface d_m) when this block is not the
    paper's, fixed-bed values on a movable bed, a runout from a deposit that is not at rest, a
    size-biased surface count, and dz/dx groups too small to compare.
    """
    kind = m["kind"]
    setup = ref.get("setup", {})
    sx = m["block"]["scale_xyz"][0]
    c_paper = setup.get("initial_volume_concentration")
    blk = m["block"]
    one_metre_block = abs(blk["x1"] - blk["x0"] - 1.0) < 0.05 and abs(blk["height"] - 1.0) < 0.05
    movable_bed = m.get("bed_height", 0.0) > 0.0
    paper_block = _paper_block(m)
    at_rest = _at_rest(m)
    scale_flag = (
        None
        if paper_block
        else f"paper's 2 m block, no value for a {_fmt(blk['x1'] - blk['x0'])} m block: "
        "not comparable"
    )
    bed_flag = "paper's fixed bed" if movable_bed else None
    if movable_bed and _paper(ref, kind, "runout_tip_movable_bed") is not None:
        # the paper's movable-bed variant (0.2 m bed under its 2 m block)
        runout = _paper(ref, kind, "runout_tip_movable_bed")
        runout_text = f"{_fmt(runout)} (paper's movable bed)"
        if abs(sx - 1.0) > 1e-6:
            runout_text += f" (x {sx:.3g} = {_fmt(runout * sx)})"
    elif one_metre_block and _paper(ref, kind, "runout_tip_1m_block") is not None:
        # the paper ran a 1 m x 1 m block too: compare with that, not a scaled 2 m block
        runout = _paper(ref, kind, "runout_tip_1m_block")
        runout_text = f"{_fmt(runout)} (paper's 1 m block)"
    else:
        runout = _paper(ref, kind, "runout_tip")
        runout_text = _fmt(runout)
        if runout is not None and abs(sx - 1.0) > 1e-6:
            runout_text += f" (x {sx:.3g} = {_fmt(runout * sx)})"
    tan_text = f"{_fmt(m['tan_repose'])} +- {_fmt(m['tan_repose_se'], 2)} (fit)"
    lo, hi = m.get("tan_repose_window_min"), m.get("tan_repose_window_max")
    if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
        tan_text += f"; {_fmt(lo)}-{_fmt(hi)} over the {len(m['tan_repose_windows'])} windows"
    if at_rest:
        rest_text, runout_value = _fmt(m["time_to_rest"]), _fmt(m["runout_tip"])
    else:
        ratio = m["final_cluster_kinetic_energy"] / m["rest_kinetic_energy"]
        rest_text = (
            f"not at rest by t = {_fmt(m['t_end'])} s (kinetic energy {_fmt(ratio, 2)} x the "
            "rest threshold)"
        )
        runout_value = f"{_fmt(m['runout_tip'])} (lower bound: not at rest)"
    dm_paper = _paper(ref, kind, "surface_dm_mm")
    seen_bias = "grains seen from above read an unsorted surface 6-10 mm coarse"
    paper_dm = (
        _flagged(_fmt(dm_paper), [scale_flag, "the paper's estimator is not stated"])
        if dm_paper is not None
        else "-"
    )
    n_min = m.get("dzdx_min_group", 20)
    counts = {g: m.get(f"dzdx_{g}_count", 0) for g in ("small", "large")}

    def dzdx(group):
        if counts[group] >= n_min:
            return f"{_fmt(m[f'dzdx_{group}_mean'])} (n = {counts[group]})"
        return f"not compared: n = {counts[group]} < {n_min} grains"

    dzdx_paper = "> small" if ref else "-"
    if ref and min(counts.values()) < n_min:
        dzdx_paper = f"> small (not testable here: a group has fewer than {n_min} grains)"
    return [
        (
            "initial volume concentration",
            _fmt(m["initial_concentration"]),
            "initial_concentration",
            _fmt(c_paper),
        ),
        (
            "tan(phi), angle of repose",
            tan_text,
            "tan_repose",
            _fmt(_paper(ref, kind, "tan_repose")),
        ),
        ("phi (deg)", _fmt(m["repose_deg"]), "repose_deg", _fmt(_paper(ref, kind, "repose_deg"))),
        ("runout tip from the back face (m)", runout_value, "runout_tip", runout_text),
        (
            "time to rest after the gate (s)",
            rest_text,
            "time_to_rest",
            _flagged(_fmt(_paper(ref, kind, "time_to_rest")), [scale_flag, bed_flag])
            if _paper(ref, kind, "time_to_rest") is not None
            else "-",
        ),
        (
            "d_m packed material (mm)",
            _fmt(m["packed_dm_mm"]),
            "packed_dm_mm",
            _fmt(setup.get("mean_diameter_mm")),
        ),
        (
            "d_m surface layer before (mm)",
            _fmt(m["surface_dm_initial_mm"]),
            "surface_dm_initial_mm",
            _flagged(_fmt(setup.get("mean_diameter_mm")), ["packed"])
            if setup.get("mean_diameter_mm") is not None
            else "-",
        ),
        (
            "d_m surface layer after (mm)",
            _fmt(m["surface_dm_mm"]),
            "surface_dm_mm",
            paper_dm,
        ),
        (
            "d_m seen from above, before / after (mm)",
            f"{_fmt(m.get('surface_dm_seen_initial_mm'))} / {_fmt(m.get('surface_dm_seen_mm'))}",
            "surface_dm_seen_mm",
            _flagged("-", [seen_bias]) if dm_paper is not None else "-",
        ),
        (
            "moving-layer porosity before",
            _fmt(m["moving_layer_porosity_before"]),
            "moving_layer_porosity_before",
            _flagged(_fmt(1.0 - c_paper), ["1 - the paper's initial column concentration"])
            if c_paper
            else "-",
        ),
        (
            "moving-layer porosity after",
            _fmt(m["moving_layer_porosity_after"]),
            "moving_layer_porosity_after",
            "> before" if ref else "-",
        ),
        ("dz/dx small group, mean", dzdx("small"), "dzdx_small_mean", "-"),
        ("dz/dx large group, mean", dzdx("large"), "dzdx_large_mean", dzdx_paper),
    ]


def _definitions(m):
    """The report's definitions paragraph (the module docstrings hold the full text)."""
    return (
        "Definitions (calibrated on known answers, tests/postprocess/test_calibration.py; "
        "the postprocess module docstrings give them in full): surface profile = mean height "
        "of the grains seen from above in x-bins of half the largest diameter, across the "
        "centre strip (the whole width of a periodic slice); tan(phi) = least-squares slope "
        "over the bins between the x where the fitted line crosses 80 % and 20 % of the pile "
        "height, with its spread over the 9 windows {10, 20, 30} % x {70, 80, 90} % (the fit's "
        "own error understates the run-to-run spread); runout = front of the largest "
        f"contact-connected cluster (gap {_fmt(m['cluster_gap'])} m"
        + (
            ", contacts across the periodic boundary included"
            if m.get("cluster_periodic_y")
            else ""
        )
        + f"; it holds {_fmt(100 * m['cluster_volume_fraction'])} % of the solid volume; the "
        f"farthest grain is at x = {_fmt(m['farthest_particle_x'])} m); at rest when that "
        f"cluster's kinetic energy stays below {_fmt(m['rest_kinetic_energy'])} J (rms speed "
        f"{_fmt(m['rest_velocity'])} m/s), a runout before that is a lower bound; surface d_m = "
        "volume-weighted mean diameter of the surface layer: the grains whose centres lie within "
        "one largest diameter below the highest centre of their d_max x d_max tile (slope "
        "removed) in the paper's 1-3 m window (scaled); it reads an unsorted surface's packed "
        "d_m within 2 mm, while the grains seen from above (shown beside it) read it 6-10 "
        "mm coarse; moving layer = the paper's 0.3 m (scaled) below the free surface (where the "
        "concentration falls to half the layer's own), the solid from its bottom to one d_max "
        "above the surface over its occupied volume (bins cut by walls or the gate count only "
        "their inside); section means likewise stop at the free surface; a dz/dx group of "
        "fewer than "
        f"{m.get('dzdx_min_group', 20)} grains is not compared."
    )


def write_report(analysis, folder, reference=None, other=None, figures=(), other_figures=None):
    """Write ``report.md`` into ``folder``.

    Parameters
    ----------
    analysis : RunAnalysis
    folder : Path
        The run's ``results`` folder.
    reference : dict, optional
        :func:`load_reference` output ({} or None: no paper column values).
    other : RunAnalysis, optional
        The other run of a pair.
    figures : sequence of str
        Figure file names in ``folder``.
    other_figures : (Path, sequence of str), optional
        The other run's results folder and figure names (linked from this report).

    Returns
    -------
    Path
    """
    ref = reference or {}
    folder = Path(folder)
    m = analysis.metrics
    om = other.metrics if other is not None else None
    lines = [
        f"# Slope-failure run: {m['scene_name'] or analysis.folder.name}",
        "",
        f"Run folder `{analysis.folder}`; {m['kind']} ({', '.join(m['shapes'])}), "
        f"{m['n_bodies']} bodies, {m['n_frames']} frames to t = {_fmt(m['t_end'])} s, gate "
        f"removed at {_fmt(m['gate_time'])} s. Block {_fmt(m['block']['x1'] - m['block']['x0'])}"
        f" m x {_fmt(m['block']['width'])} m x {_fmt(m['block']['height'])} m (paper: 2 x 1 x 2 "
        "m); the paper's windows are scaled with it.",
        "",
    ]
    head = "| metric | this run |"
    rule = "|---|---|"
    if om is not None:
        head += f" other run ({om['kind']}) |"
        rule += "---|"
    paper_name = "paper" if ref else "paper (no reference file)"
    lines += [head + f" {paper_name} ({m['kind']}) |", rule + "---|"]
    other_rows = {key: val for _, val, key, _ in _rows(om, ref)} if om is not None else {}
    for label, val, key, paper in _rows(m, ref):
        row = f"| {label} | {val} |"
        if om is not None:
            row += f" {other_rows[key]} |"
        lines.append(row + f" {paper} |")
    lines.append("")
    if om is not None:
        t = {m["kind"]: m["tan_repose"], om["kind"]: om["tan_repose"]}
        if "spheres" in t and "gravel" in t and t["spheres"] and np.isfinite(t["spheres"] or 0):
            paper_ratio = ref.get("results", {}).get("qualitative", {})
            paper_ratio = paper_ratio.get("tan_ratio_gravel_to_sphere")
            w = {m["kind"]: m.get("tan_repose_windows"), om["kind"]: om.get("tan_repose_windows")}
            spread = ""
            if w["spheres"] and w["gravel"] and len(w["spheres"]) == len(w["gravel"]):
                with np.errstate(invalid="ignore", divide="ignore"):
                    r = np.array(w["gravel"], dtype=float) / np.array(w["spheres"], dtype=float)
                r = r[np.isfinite(r)]
                if r.size:
                    spread = (
                        f"; {_fmt(r.min())}-{_fmt(r.max())} over the same fit windows "
                        "(window by window)"
                    )
            lines += [
                f"tan(phi) gravel / spheres: {_fmt(t['gravel'] / t['spheres'])}{spread} "
                f"(paper: {_fmt(paper_ratio)}).",
                "",
            ]
    lines += [
        _definitions(m),
        "",
        "## Figures",
        "",
    ]
    for name in figures:
        lines += [f"![{name}]({name})", ""]
    if other is not None and other_figures is not None:
        other_folder, other_names = other_figures
        rel = Path(os.path.relpath(Path(other_folder).resolve(), folder.resolve()))
        for name in other_names:
            lines += [f"![other run: {name}]({(rel / name).as_posix()})", ""]
    return write_text_atomic(folder / "report.md", "\n".join(lines))

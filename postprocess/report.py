"""The run report: ``metrics.json`` and a Markdown page that sets every number beside the paper's.

``metrics.json`` is the :class:`~postprocess.metrics.RunAnalysis` metrics plus its time series,
NaN written as ``null``, written atomically. The Markdown report (``report.md``) has one table:
metric, this run, the other run (when a pair of runs is given, e.g. spheres against gravel),
and the paper's value from the reference TOML (``results.spheres`` or ``results.gravel`` by
the run's kind, ``setup`` for the packing). The paper's block is 2 m; for a scaled scene the
paper's lengths are also shown multiplied by the block's x scale (the paper's own 1 m block
halves the runout: 2.5 m against 5.0 m, 2.1 m against 4.3 m). The reference file is optional:
without it the paper column stays empty.

Scale-aware comparisons. A paper value is matched to the run's block: the reference key with
``_movable_bed`` for a run on a movable bed, with ``_1m_block`` for a 1 m long, 1 m high block,
else the 2 m block's; a matched value is labelled with its source, a 2 m value set beside any
other block (or a fixed-bed value beside a movable bed) is flagged "not comparable" (the
runout, which the paper shows to scale with the block, is shown scaled instead). The paper has
1 m values only for the runout, so time to rest and surface d_m of a 1 m block are flagged.

dz/dx. Each tracked group's time mean is given with its standard error and its count ``n``; a
group of fewer than :data:`postprocess.sorting.MIN_GROUP` grains is shown "not conclusive", and
the comparison "large > small" is then flagged, not stated. With both groups large enough the
difference large - small is called a finding only when it exceeds twice its standard error.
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


def _one_metre_block(m):
    """True when the run's block is 1 m long and 1 m high (the paper's second block)."""
    blk = m["block"]
    return abs(blk["x1"] - blk["x0"] - 1.0) < 0.05 and abs(blk["height"] - 1.0) < 0.05


def _matched_paper(ref, kind, key, m):
    """The paper's value of ``key`` matched to the run's block and bed.

    Returns
    -------
    value : float or None
    source : str or None
        "paper's movable bed" or "paper's 1 m block" when a variant matched, else None (the
        paper's 2 m block on a fixed bed).
    """
    if m.get("bed_height", 0.0) > 0.0:
        v = _paper(ref, kind, f"{key}_movable_bed")
        if v is not None:
            return v, "paper's movable bed"
    if _one_metre_block(m):
        v = _paper(ref, kind, f"{key}_1m_block")
        if v is not None:
            return v, "paper's 1 m block"
    return _paper(ref, kind, key), None


def _comparable(ref, kind, key, m, notes=()):
    """Paper cell of a value that the paper gives per block (time to rest, surface d_m).

    A value matched to the run's block is labelled with its source; the 2 m block's value set
    beside another block, or a fixed bed's beside a movable bed, is flagged; ``notes`` follow.
    """
    value, source = _matched_paper(ref, kind, key, m)
    if value is None:
        return "-"
    length = m["block"]["x1"] - m["block"]["x0"]
    flags = [source]
    if source != "paper's 1 m block" and not _paper_block(m):
        flags.append(f"paper's 2 m block, no value for a {_fmt(length)} m block: not comparable")
    if m.get("bed_height", 0.0) > 0.0 and source != "paper's movable bed":
        flags.append("paper's fixed bed: not comparable")
    return _flagged(_fmt(value), [*flags, *notes])


def _group_n(m, group):
    return int(m.get(f"dzdx_{group}_count") or 0)


def _dzdx_value(m, group):
    """This run's cell of a dz/dx group: time mean +- SE (n), 'not conclusive' below MIN_GROUP."""
    n, n_min = _group_n(m, group), m.get("dzdx_min_group", 20)
    mean = m.get(f"dzdx_{group}_mean_unchecked", m.get(f"dzdx_{group}_mean"))
    se = m.get(f"dzdx_{group}_mean_se_unchecked")
    text = _fmt(mean)
    if se is not None and math.isfinite(se):
        text += f" +- {_fmt(se, 2)}"
    if n >= n_min:
        return f"{text} (n = {n})"
    return f"{text} (n = {n}, fewer than {n_min}: not conclusive)"


def _dzdx_difference(m):
    """This run's cell of dz/dx large - small and what it shows."""
    n_min = m.get("dzdx_min_group", 20)
    diff = m.get("dzdx_large_minus_small_unchecked")
    se = m.get("dzdx_large_minus_small_se_unchecked")
    if diff is None or not math.isfinite(diff):
        return "-"
    text = f"{_fmt(diff)} +- {_fmt(se, 2)}" if se is not None and math.isfinite(se) else _fmt(diff)
    n = {g: _group_n(m, g) for g in ("small", "large")}
    if min(n.values()) < n_min:
        return (
            f"{text} (n = {n['small']} / {n['large']}, a group has fewer than {n_min} grains: "
            "'large > small' not conclusive)"
        )
    if se is None or not math.isfinite(se):
        return f"{text} (no spread: not resolved)"
    if diff > 2.0 * se:
        return f"{text}: large > small (more than 2 SE)"
    if diff < -2.0 * se:
        return f"{text}: large < small (more than 2 SE)"
    return f"{text}: within 2 SE, not resolved"


def _rows(m, ref):
    """(label, value text, key, paper text) of the report table.

    Every paper value that is not a like-for-like comparison says so in its cell: values the
    paper gives only for its 2 m block (time to rest, surface d_m) when this block is not the
    paper's, fixed-bed values on a movable bed, a runout from a deposit that is not at rest, a
    size-biased surface count, dz/dx groups too small to conclude from, and the qualitative
    "large > small" of the paper's 2 m block set beside another block.
    """
    kind = m["kind"]
    setup = ref.get("setup", {})
    sx = m["block"]["scale_xyz"][0]
    c_paper = setup.get("initial_volume_concentration")
    at_rest = _at_rest(m)
    # the runout scales with the block (the paper's 1 m block halves it): a 2 m value (or the
    # movable bed's, under a 2 m block) is shown scaled with the block length
    runout, runout_source = _matched_paper(ref, kind, "runout_tip", m)
    runout_text = _fmt(runout)
    if runout_source:
        runout_text += f" ({runout_source})"
    if runout is not None and runout_source != "paper's 1 m block" and abs(sx - 1.0) > 1e-6:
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
    dm_paper = _matched_paper(ref, kind, "surface_dm_mm", m)[0]
    seen_bias = "grains seen from above read an unsorted surface 6-10 mm coarse"
    paper_dm = _comparable(ref, kind, "surface_dm_mm", m, ["the paper's estimator is not stated"])
    dzdx_paper = "-"
    if ref:
        dzdx_paper = _flagged(
            "> 0: large > small", [None if _paper_block(m) else "paper's 2 m block"]
        )
    d_mm = {g: m.get(f"dzdx_{g}_d_mm") for g in ("small", "large")}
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
            _comparable(ref, kind, "time_to_rest", m),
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
        (
            f"dz/dx small group ({_fmt(d_mm['small'])} mm), time mean",
            _dzdx_value(m, "small"),
            "dzdx_small_mean",
            "-",
        ),
        (
            f"dz/dx large group ({_fmt(d_mm['large'])} mm), time mean",
            _dzdx_value(m, "large"),
            "dzdx_large_mean",
            "-",
        ),
        (
            "dz/dx large - small",
            _dzdx_difference(m),
            "dzdx_large_minus_small",
            dzdx_paper,
        ),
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
        "their inside); section means likewise stop at the free surface; " + _dzdx_definition(m)
    )


def _dzdx_definition(m):
    """The dz/dx part of the definitions: the group rule and this run's window."""
    n_min = m.get("dzdx_min_group", 20)
    win = m.get("tracking_window") or {}
    text = (
        "dz/dx groups = the grains of the smallest and the largest class that start (at the "
        "gate removal) in the paper's window x = 0.8-1.2 m, z = 1.6-2.0 m (scaled with the "
        "block; the block's top layer at its mid-length), taken across the whole channel "
        "width and grown about its centre and top (x = 1.0 -+ 0.2 s m, z above 2.0 - 0.4 s m, "
        f"s = 1, 1.25, ..., 5, the whole block) until both groups hold {n_min} grains or more"
    )
    s = m.get("tracking_window_growth")
    if s is not None and win.get("x") and win.get("z"):
        frac = m.get("tracking_window_block_fraction")
        text += (
            f"; here s = {_fmt(s)}: x = {_fmt(win['x'][0])}-{_fmt(win['x'][1])} m, "
            f"z above {_fmt(win['z'][0])} m ({_fmt(100 * frac, 2)} % of the block's length "
            f"x height), n = {_group_n(m, 'small')} / {_group_n(m, 'large')}"
        )
    return (
        text + "; dz/dx = mean(dz) / mean(dx) of a group, averaged over the frames from the "
        "gate removal to rest, +- its standard error over the grains (delta method of a ratio "
        "estimator; the frames follow the same grains and are not counted as independent); "
        f"a group of fewer than {n_min} grains is not conclusive and 'large > small' is then "
        "not stated; a difference within 2 standard errors is not resolved."
    )


def write_report(
    analysis, folder, reference=None, other=None, figures=(), other_figures=None, sections=()
):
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
    sections : sequence of str
        Markdown lines of further sections, set after the definitions and before the
        figures (e.g. :func:`postprocess.twin.pair_section`).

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
    lines += [_definitions(m), ""]
    lines += list(sections)
    lines += [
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

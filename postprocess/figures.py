"""PNG figures of one run, after the paper's Figures 3-10 (matplotlib, Agg backend).

Each ``draw_*`` function builds one figure from a :class:`~postprocess.metrics.RunAnalysis` and
returns it; :func:`write_all_figures` draws them all and writes each atomically (temporary
file, then rename). Conventions, which tests/postprocess/test_figures.py checks on every
figure of a synthetic run:

* layout: matplotlib's constrained layout, legends of the whole figure placed outside the
  panels; no label, title or legend reaches past the canvas;
* every axis of every panel has a label with its unit in brackets ("(-)" for a ratio);
* size classes take the paper's colours (40 mm blue, 50 mm red, 70 mm light blue, 90 mm green,
  120 mm yellow; further classes take spare colours); runs take one colour each, the same in
  every comparison figure (:func:`run_colours`: spheres purple, gravel brown, none of them a
  class colour);
* snapshots (Figure 5) at 0, 0.5, 1 and 2 s after the gate removal and at the last frame, each
  the nearest output frame, titled with its own time; times past the end of the run are left
  out.

Files: ``fig03_initial_concentration.png``, ``fig04_repose.png``, ``fig05_snapshots.png``,
``fig06_surface_top.png``, ``fig07_size_distribution.png``, ``fig08_dzdx.png``,
``fig09_sections.png``, ``fig10_section_concentration.png``, ``tip_position.png`` and, for a
pair of runs, the comparison (surface profiles, dz/dx and tip of both runs) under the name
the caller gives, ``compare_surface.png`` from the command line.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from dem.atomic_write import replace_atomically  # noqa: E402
from postprocess.sorting import MIN_GROUP, exposed_bodies, sorting_window  # noqa: E402
from postprocess.surface import centre_strip  # noqa: E402

__all__ = [
    "FIGURE_NAMES",
    "RUN_COLOURS",
    "SNAPSHOT_TIMES",
    "class_colours",
    "run_colours",
    "snapshot_frames",
    "figure_drawers",
    "draw_comparison",
    "write_all_figures",
    "comparison_figure",
]

FIGURE_NAMES = (
    "fig03_initial_concentration.png",
    "fig04_repose.png",
    "fig05_snapshots.png",
    "fig06_surface_top.png",
    "fig07_size_distribution.png",
    "fig08_dzdx.png",
    "fig09_sections.png",
    "fig10_section_concentration.png",
    "tip_position.png",
)
_PAPER_COLOURS = {40: "tab:blue", 50: "tab:red", 70: "lightskyblue", 90: "tab:green", 120: "gold"}
_SPARE_CLASS_COLOURS = ("tab:pink", "tab:olive", "tab:cyan", "darkkhaki", "salmon")
RUN_COLOURS = {"spheres": "tab:purple", "gravel": "tab:brown"}
"""Colour of a run by its kind (the first run of each kind; later ones take spare colours)."""
_SPARE_RUN_COLOURS = ("black", "tab:gray", "teal", "navy", "maroon")
SNAPSHOT_TIMES = (0.0, 0.5, 1.0, 2.0)
"""Times after the gate removal of the snapshots (s), followed by the last frame."""
_DPI = 90


def class_colours(classes):
    """One colour per size class (the paper's for 40, 50, 70, 90, 120 mm).

    Parameters
    ----------
    classes : sequence of float
        Class diameters, m.

    Returns
    -------
    list of str
    """
    spare = iter(_SPARE_CLASS_COLOURS)
    out = []
    for d in classes:
        key = int(round(d * 1000))
        out.append(_PAPER_COLOURS.get(key) or next(spare, "black"))
    return out


def run_colours(runs):
    """One colour per run, the same whatever the order the runs are given in.

    The runs are ordered by their keys; the first run of a kind in :data:`RUN_COLOURS` takes
    that kind's colour, every other run the next spare colour. A run therefore has the same
    colour in every comparison figure of a pair, in either run's folder.

    Parameters
    ----------
    runs : sequence of tuple
        A sortable key per run: ``(kind, name)``, or ``(kind, name, folder)`` to tell apart two
        runs of one kind and name.

    Returns
    -------
    list of str
        Colours, in the order of ``runs``.
    """
    keys = [tuple(str(v) for v in r) for r in runs]
    order = sorted(range(len(keys)), key=lambda i: keys[i])
    spare = iter(_SPARE_RUN_COLOURS)
    taken, out = set(), [None] * len(keys)
    for i in order:
        kind = keys[i][0]
        if kind in RUN_COLOURS and kind not in taken:
            out[i] = RUN_COLOURS[kind]
            taken.add(kind)
        else:
            out[i] = next(spare, "black")
    return out


def _run_key(a):
    m = a.metrics
    return (m["kind"], m["scene_name"] or a.folder.name, str(a.folder))


def snapshot_frames(time, initial_frame, gate_time, times=SNAPSHOT_TIMES):
    """Frames of the snapshots: the nearest frame to each time after the gate, and the last.

    Parameters
    ----------
    time : ndarray, shape (T,)
        Frame times, s, ascending.
    initial_frame : int
        The last frame at or before the gate removal (the snapshots start there).
    gate_time : float
        s.
    times : sequence of float
        Wanted times after the gate removal, s; those past the last frame are left out.

    Returns
    -------
    ndarray of int
        Distinct frames, ascending; the last frame is always the last of them.
    """
    t = np.asarray(time, dtype=np.float64)
    i0, last = int(initial_frame), t.size - 1
    out = []
    for dt in times:
        want = gate_time + float(dt)
        if want > t[last] + 1e-9:
            continue
        out.append(i0 + int(np.argmin(np.abs(t[i0:] - want))))
    out.append(last)
    return np.unique(np.array(out, dtype=np.int64))


def _save(fig, path):
    path = Path(path)
    try:
        replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=_DPI), ".png")
    finally:
        plt.close(fig)
    return path.name


def _figure(width, height, nrows=1, ncols=1, **kwargs):
    """A figure in constrained layout and its axes (a 2-D array when ``squeeze`` is False)."""
    return plt.subplots(nrows, ncols, figsize=(width, height), layout="constrained", **kwargs)


def _label(a):
    m = a.metrics
    return f"{m['scene_name'] or a.folder.name} ({m['kind']})"


def _side_view(ax, a, frame_index, strip=None):
    """Member spheres in the centre strip, side view (x-z), coloured by class."""
    run, g = a.run, a.geometry
    sph = run.member_spheres(frame_index)
    yr = centre_strip(g) if strip is None else strip
    sel = (sph.centres[:, 1] >= yr[0]) & (sph.centres[:, 1] <= yr[1])
    cls = g.class_of(run.diameter[sph.body[sel]])
    colours = np.array(class_colours(g.classes), dtype=object)[cls]
    w = 2.0 * sph.radii[sel]
    coll = EllipseCollection(
        w,
        w,
        np.zeros_like(w),
        units="xy",
        offsets=sph.centres[sel][:, [0, 2]],
        offset_transform=ax.transData,
        facecolors=list(colours),
        edgecolors="none",
    )
    coll.set_in_layout(False)  # clipped to the panel; the layout need not measure each grain
    ax.add_collection(coll)
    ax.set_xlim(g.domain_lower[0], g.domain_upper[0])
    ax.set_ylim(g.floor_z, g.base_z + 1.15 * g.block_height)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")


def _side_view_height(g):
    """Height (in) of one side-view panel 8 in wide: the equal-aspect plot plus its labels."""
    aspect = (g.base_z + 1.15 * g.block_height - g.floor_z) / (
        g.domain_upper[0] - g.domain_lower[0]
    )
    return 7.0 * float(aspect) + 0.8


def _class_legend(fig, a):
    colours = class_colours(a.geometry.classes)
    handles = [
        plt.Line2D([], [], marker="o", ls="", color=c, label=f"{d * 1000:.0f} mm")
        for d, c in zip(a.geometry.classes, colours, strict=True)
    ]
    fig.legend(handles=handles, loc="outside upper center", fontsize=8, ncol=len(handles))


def draw_initial_concentration(a):
    """Figure 3: vertical concentration profile of the packed block."""
    p = a.profiles["initial_column"]
    fig, ax = _figure(4.5, 5)
    ax.plot(p.concentration, p.z - a.geometry.floor_z, lw=1, color="k")
    ax.axvline(0.7, color="0.5", ls=":", label="paper: 0.7")
    c0 = a.metrics["initial_concentration"]
    ax.axvline(c0, color="k", ls="--", label=f"this run: {c0:.3f}")
    ax.set_xlim(0, 1)
    ax.set_xlabel("volume concentration (-)")
    ax.set_ylabel("z above floor (m)")
    ax.set_title("initial, 0.6 m x 0.6 m column (scaled)", fontsize=9)
    ax.legend(fontsize=8)
    return fig


def draw_repose(a, paper_tan=None):
    """Figure 4: surface profile at the centre, fitted slope and its range."""
    s0, s1, fit = a.profiles["surface_initial"], a.profiles["surface_final"], a.profiles["repose"]
    g = a.geometry
    fig, ax = _figure(8, 3.6)
    ax.plot(s0.x, s0.z - g.floor_z, color="0.6", ls="--", label="initial surface")
    ax.plot(s1.x, s1.z - g.floor_z, color="k", marker=".", ms=3, lw=0.8, label="final surface")
    if fit.n_points >= 3 and np.isfinite(fit.tan_phi):
        xs = np.array(fit.x_range)
        ax.plot(
            xs,
            fit.intercept - fit.tan_phi * xs - g.floor_z,
            color="tab:red",
            lw=2,
            label=f"fit tan(phi) = {fit.tan_phi:.3f} +- {fit.tan_phi_se:.3f}",
        )
        if paper_tan:
            xm = xs.mean()
            zm = fit.intercept - fit.tan_phi * xm
            ax.plot(
                xs,
                zm - paper_tan * (xs - xm) - g.floor_z,
                color="tab:blue",
                ls=":",
                label=f"paper tan(phi) = {paper_tan}",
            )
    for z in fit.z_range:
        if np.isfinite(z):
            ax.axhline(z - g.floor_z, color="0.8", lw=0.6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z_s above floor (m)")
    ax.set_title(
        "mean surface seen from above, channel centre (fit between 80 % and 20 % of the height)",
        fontsize=9,
    )
    ax.legend(fontsize=7)
    return fig


def draw_snapshots(a):
    """Figure 5: side views of the centre strip over time, coloured by size class."""
    g, time = a.geometry, a.run.time
    frames = snapshot_frames(time, a.profiles["initial_frame"], g.gate_time)
    height = _side_view_height(g) * len(frames) + 0.4
    fig, axes = _figure(8, height, len(frames), 1, squeeze=False)
    t_rest = a.metrics.get("time_to_rest")
    for ax, i in zip(axes[:, 0], frames, strict=True):
        _side_view(ax, a, int(i))
        title = f"t - t_gate = {time[i] - g.gate_time:.2f} s"
        if i == frames[-1]:
            title += " (last frame"
            if t_rest is not None and np.isfinite(t_rest):
                title += f"; at rest from {t_rest:.2f} s"
            title += ")"
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
    _class_legend(fig, a)
    return fig


def draw_surface_top(a):
    """Figure 6: the slope surface seen from above in the sorting window, by size class."""
    run, g = a.run, a.geometry
    wx, wy = sorting_window(g)
    spacing = 0.25 * float(np.min(run.diameter))
    sph = run.member_spheres(-1)
    _, hits = exposed_bodies(sph, wx, wy, spacing)
    nx = np.arange(wx[0] + 0.5 * spacing, wx[1], spacing).size
    ny = np.arange(wy[0] + 0.5 * spacing, wy[1], spacing).size
    img = np.full(hits.size, np.nan)
    ok = hits >= 0
    img[ok] = g.class_of(run.diameter[hits[ok]])
    fig, ax = _figure(8, 3.4)
    if nx and ny:
        ax.imshow(
            img.reshape(nx, ny).T,
            origin="lower",
            extent=(*wx, *wy),
            cmap=ListedColormap(class_colours(g.classes)),
            vmin=-0.5,
            vmax=g.classes.size - 0.5,
            interpolation="nearest",
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("final surface from above (sorting window)", fontsize=9)
    _class_legend(fig, a)
    return fig


def draw_size_distribution(a):
    """Figure 7: volume fractions per class: packed, initial surface, final surface."""
    m = a.metrics
    cls = np.array(m["classes_mm"])
    pos = np.arange(cls.size)
    fig, ax = _figure(6, 3.8)
    rows = [
        ("packed", m["packed_fractions"], m["packed_dm_mm"], "0.75"),
        ("surface before", m["surface_fractions_initial"], m["surface_dm_initial_mm"], "0.45"),
        ("surface after", m["surface_fractions"], m["surface_dm_mm"], "k"),
    ]
    for k, (name, frac, dm, colour) in enumerate(rows):
        ax.bar(
            pos + (k - 1) * 0.27,
            np.nan_to_num(np.asarray(frac, dtype=float)),
            width=0.27,
            color=colour,
            label=f"{name}: d_m = {dm:.1f} mm",
        )
    ax.set_xticks(pos, [f"{c:.0f}" for c in cls])
    ax.set_xlabel("class diameter (mm)")
    ax.set_ylabel("volume fraction (-)")
    ax.legend(fontsize=7)
    return fig


def _group_label(m, group):
    n, d = m[f"dzdx_{group}_count"], m[f"dzdx_{group}_d_mm"]
    text = f"D = {d:.0f} mm (n = {n}"
    if n < m.get("dzdx_min_group", MIN_GROUP):
        text += ", not conclusive"
    return text + ")"


def draw_dzdx(a):
    """Figure 8: mean(dz) / mean(dx) of the small and the large tracked groups, +- 1 SE."""
    s, m, g = a.series, a.metrics, a.geometry
    t = s["time"] - g.gate_time
    fig, ax = _figure(6.5, 4)
    colours = dict(zip(("small", "large"), class_colours(g.classes[[0, -1]]), strict=True))
    for group in ("small", "large"):
        r = s[f"dzdx_{group}"]
        ax.plot(t, r, color=colours[group], lw=1.5, label=_group_label(m, group))
        se = s.get(f"dzdx_{group}_se")
        if se is not None:
            ax.fill_between(t, r - se, r + se, color=colours[group], alpha=0.25, lw=0)
    ax.axhline(0.0, color="0.7", lw=0.6)
    ax.set_xlabel("t - t_gate (s)")
    ax.set_ylabel("dz / dx (-)")
    win = m.get("tracking_window") or {}
    if win.get("x") and win.get("z"):
        ax.set_title(
            f"grains from x = {win['x'][0]:.2f}-{win['x'][1]:.2f} m, z > {win['z'][0]:.2f} m, "
            "whole width; band: +- 1 standard error",
            fontsize=8,
        )
    ax.legend(fontsize=8)
    return fig


def draw_sections(a):
    """Figure 9: the final deposit with the measuring sections marked."""
    fig, ax = _figure(8, _side_view_height(a.geometry) + 0.6)
    _side_view(ax, a, a.run.n_frames - 1)
    for name, p in a.profiles["sections"].items():
        ax.axvspan(*p.x_range, color="k", alpha=0.12)
        ax.text(
            np.mean(p.x_range),
            a.geometry.base_z + 1.05 * a.geometry.block_height,
            name,
            ha="center",
            fontsize=7,
        )
    ax.set_title("final deposit, centre strip, and the measuring sections", fontsize=9)
    _class_legend(fig, a)
    return fig


def draw_section_concentration(a):
    """Figure 10: vertical concentration profiles at the sections after failure."""
    fig, ax = _figure(4.8, 5)
    p0 = a.profiles["initial_column"]
    ax.plot(p0.concentration, p0.z - a.geometry.floor_z, color="0.6", ls="--", label="initial")
    for name, p in a.profiles["sections"].items():
        ax.plot(
            p.concentration,
            p.z - a.geometry.floor_z,
            lw=1,
            label=f"{name}: x = {np.mean(p.x_range):.2f} m",
        )
    ax.set_xlim(0, 1)
    ax.set_xlabel("volume concentration (-)")
    ax.set_ylabel("z above floor (m)")
    ax.legend(fontsize=7)
    return fig


def draw_tip(a):
    """Tip of the largest cluster and the cluster's kinetic energy over time."""
    s, m, g = a.series, a.metrics, a.geometry
    fig, (ax1, ax2) = _figure(6, 5.5, 2, 1)
    ax1.plot(s["tip_time"] - g.gate_time, s["tip_x"] - g.block_x0, marker=".", color="k")
    ax1.set_xlabel("t - t_gate (s)")
    ax1.set_ylabel("tip x - x_back (m)")
    floor = 1e-3 * m["rest_kinetic_energy"]
    ax2.semilogy(
        s["ke_time"] - g.gate_time, np.maximum(s["cluster_kinetic_energy"], floor), color="k"
    )
    ax2.axhline(m["rest_kinetic_energy"], color="0.5", ls=":", label="rest threshold")
    ax2.set_ylim(bottom=0.5 * floor)
    if np.isfinite(m["time_to_rest"]):
        ax2.axvline(
            m["time_to_rest"], color="tab:red", ls="--", label=f"at rest: {m['time_to_rest']:.2f} s"
        )
    ax2.set_xlabel("t - t_gate (s)")
    ax2.set_ylabel("cluster kinetic energy (J)")
    ax2.legend(fontsize=7)
    return fig


def figure_drawers(paper_tan=None):
    """(file name, draw function of a RunAnalysis) of every figure of one run.

    Parameters
    ----------
    paper_tan : float, optional
        The paper's tan(phi) for this kind of run, drawn beside the fit.

    Returns
    -------
    list of (str, callable)
    """
    drawers = (
        draw_initial_concentration,
        lambda a: draw_repose(a, paper_tan),
        draw_snapshots,
        draw_surface_top,
        draw_size_distribution,
        draw_dzdx,
        draw_sections,
        draw_section_concentration,
        draw_tip,
    )
    return list(zip(FIGURE_NAMES, drawers, strict=True))


def write_all_figures(a, folder, paper_tan=None):
    """Write every figure of one run into ``folder``.

    Parameters
    ----------
    a : RunAnalysis
    folder : Path
    paper_tan : float, optional
        The paper's tan(phi) for this kind of run, drawn beside the fit.

    Returns
    -------
    list of str
        File names written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [_save(draw(a), folder / name) for name, draw in figure_drawers(paper_tan)]


def draw_comparison(a, b):
    """Two runs (e.g. spheres and gravel) side by side, one colour per run (:func:`run_colours`).

    Panels: final surface profiles with their fitted slopes; dz/dx of the small (dashed) and
    the large (solid) groups; the tip of the largest cluster over time.
    """
    colours = run_colours([_run_key(a), _run_key(b)])
    fig, (ax1, ax2, ax3) = _figure(8, 9.5, 3, 1)
    for run, colour in zip((a, b), colours, strict=True):
        s, fit, g, m = (
            run.profiles["surface_final"],
            run.profiles["repose"],
            run.geometry,
            run.metrics,
        )
        name = _label(run)
        ax1.plot(s.x - g.block_x0, s.z - g.floor_z, color=colour, lw=0.8, label=name)
        if np.isfinite(fit.tan_phi):
            xs = np.array(fit.x_range)
            ax1.plot(
                xs - g.block_x0,
                fit.intercept - fit.tan_phi * xs - g.floor_z,
                color=colour,
                lw=2,
                ls="--",
                label=f"{name}: tan(phi) = {fit.tan_phi:.3f}",
            )
        t = run.series["time"] - g.gate_time
        for group, style in (("small", "--"), ("large", "-")):
            ax2.plot(
                t,
                run.series[f"dzdx_{group}"],
                color=colour,
                ls=style,
                lw=1.3,
                label=f"{name}: {_group_label(m, group)}",
            )
        ax3.plot(
            run.series["tip_time"] - g.gate_time,
            run.series["tip_x"] - g.block_x0,
            color=colour,
            marker=".",
            label=name,
        )
    ax1.set_xlabel("x - x_back (m)")
    ax1.set_ylabel("z_s above floor (m)")
    ax1.set_title("final surface, channel centre", fontsize=9)
    ax2.axhline(0.0, color="0.7", lw=0.6)
    ax2.set_xlabel("t - t_gate (s)")
    ax2.set_ylabel("dz / dx (-)")
    ax2.set_title("tracked groups: small dashed, large solid", fontsize=9)
    ax3.set_xlabel("t - t_gate (s)")
    ax3.set_ylabel("tip x - x_back (m)")
    ax3.set_title("tip of the largest cluster", fontsize=9)
    for ax in (ax1, ax2, ax3):
        ax.legend(fontsize=7)
    return fig


def comparison_figure(a, b, path):
    """Write :func:`draw_comparison` of two runs to ``path``; returns the file name."""
    return _save(draw_comparison(a, b), path)

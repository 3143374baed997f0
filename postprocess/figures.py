"""PNG figures of one run, after the paper's Figures 3-10 (matplotlib, Agg backend).

Each function draws one figure from a :class:`~postprocess.metrics.RunAnalysis` and writes it
atomically (temporary file, then rename). Size classes use the paper's colours (40 mm blue,
50 mm red, 70 mm light blue, 90 mm green, 120 mm yellow; further classes take the next colours
of the default cycle). :func:`write_all_figures` writes them all and returns their names.

Files: ``fig03_initial_concentration.png``, ``fig04_repose.png``, ``fig05_snapshots.png``,
``fig06_surface_top.png``, ``fig07_size_distribution.png``, ``fig08_dzdx.png``,
``fig09_sections.png``, ``fig10_section_concentration.png``, ``tip_position.png`` and, for a
pair of runs, ``compare_surface.png``.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402

from dem.atomic_write import replace_atomically
from postprocess.sorting import exposed_bodies, sorting_window  # noqa: E402
from postprocess.surface import centre_strip  # noqa: E402

__all__ = ["write_all_figures", "comparison_figure", "class_colours", "FIGURE_NAMES"]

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
_DPI = 90


def class_colours(classes):
    """One colour per size class (the paper's for 40, 50, 70, 90, 120 mm)."""
    spare = iter(["tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan"])
    out = []
    for d in classes:
        key = int(round(d * 1000))
        out.append(_PAPER_COLOURS.get(key) or next(spare, "black"))
    return out


def _save(fig, path):
    path = Path(path)
    try:
        replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=_DPI), ".png")
    finally:
        plt.close(fig)
    return path.name


def _tidy(fig):
    """Fixed margins (tight_layout costs seconds per figure on a busy machine)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=0.7 / w, right=1 - 0.2 / w, bottom=0.5 / h, top=1 - 0.45 / h, hspace=0.6
    )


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
    ax.add_collection(coll)
    ax.set_xlim(g.domain_lower[0], g.domain_upper[0])
    ax.set_ylim(g.floor_z, g.base_z + 1.15 * g.block_height)
    ax.set_aspect("equal")


def fig_initial_concentration(a, path):
    """Figure 3: vertical concentration profile of the packed block."""
    p = a.profiles["initial_column"]
    fig, ax = plt.subplots(figsize=(4, 5))
    ax.plot(p.concentration, p.z - a.geometry.floor_z, lw=1)
    ax.axvline(0.7, color="k", ls=":", label="paper: 0.7")
    c0 = a.metrics["initial_concentration"]
    ax.axvline(c0, color="tab:red", ls="--", label=f"this run: {c0:.3f}")
    ax.set_xlim(0, 1)
    ax.set_xlabel("volume concentration")
    ax.set_ylabel("z above floor (m)")
    ax.set_title("initial, 0.6 m x 0.6 m column (scaled)", fontsize=9)
    ax.legend(fontsize=8)
    _tidy(fig)
    return _save(fig, path)


def fig_repose(a, path, paper_tan=None):
    """Figure 4: surface profile at the centre, fitted slope and its range."""
    s0, s1, fit = a.profiles["surface_initial"], a.profiles["surface_final"], a.profiles["repose"]
    g = a.geometry
    fig, ax = plt.subplots(figsize=(8, 3.2))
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
    _tidy(fig)
    return _save(fig, path)


def _snapshot_frames(a, n=4):
    run = a.run
    i0 = a.profiles["initial_frame"]
    return np.unique(np.linspace(i0, run.n_frames - 1, n).round().astype(int))


def fig_snapshots(a, path):
    """Figure 5: side views of the centre strip over time, coloured by size class."""
    frames = _snapshot_frames(a)
    fig, axes = plt.subplots(len(frames), 1, figsize=(8, 1.6 * len(frames) + 0.6), squeeze=False)
    for ax, i in zip(axes[:, 0], frames, strict=True):
        _side_view(ax, a, int(i))
        ax.set_title(f"t - t_gate = {a.run.time[i] - a.geometry.gate_time:.2f} s", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("x (m)")
    _class_legend(fig, a)
    _tidy(fig)
    return _save(fig, path)


def _class_legend(fig, a):
    colours = class_colours(a.geometry.classes)
    handles = [
        plt.Line2D([], [], marker="o", ls="", color=c, label=f"{d * 1000:.0f} mm")
        for d, c in zip(a.geometry.classes, colours, strict=True)
    ]
    fig.legend(handles=handles, loc="upper right", fontsize=7, ncol=len(handles))


def fig_surface_top(a, path):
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
    fig, ax = plt.subplots(figsize=(8, 3))
    if nx and ny:
        from matplotlib.colors import ListedColormap

        cmap = ListedColormap(class_colours(g.classes))
        ax.imshow(
            img.reshape(nx, ny).T,
            origin="lower",
            extent=(*wx, *wy),
            cmap=cmap,
            vmin=-0.5,
            vmax=g.classes.size - 0.5,
            interpolation="nearest",
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("final surface from above (sorting window)", fontsize=9)
    _class_legend(fig, a)
    _tidy(fig)
    return _save(fig, path)


def fig_size_distribution(a, path):
    """Figure 7: volume fractions per class: packed, initial surface, final surface."""
    m = a.metrics
    cls = np.array(m["classes_mm"])
    pos = np.arange(cls.size)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    rows = [
        ("packed", m["packed_fractions"], m["packed_dm_mm"]),
        ("surface before", m["surface_fractions_initial"], m["surface_dm_initial_mm"]),
        ("surface after", m["surface_fractions"], m["surface_dm_mm"]),
    ]
    for k, (name, frac, dm) in enumerate(rows):
        ax.bar(
            pos + (k - 1) * 0.27,
            np.nan_to_num(frac),
            width=0.27,
            label=f"{name}: d_m = {dm:.1f} mm",
        )
    ax.set_xticks(pos, [f"{c:.0f}" for c in cls])
    ax.set_xlabel("class diameter (mm)")
    ax.set_ylabel("volume fraction")
    ax.legend(fontsize=7)
    _tidy(fig)
    return _save(fig, path)


def fig_dzdx(a, path):
    """Figure 8: mean(dz) / mean(dx) of the small and the large tracked groups."""
    s, m = a.series, a.metrics
    t = s["time"] - a.geometry.gate_time
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(
        t,
        s["dzdx_small"],
        color="tab:blue",
        label=f"D = {m['dzdx_small_d_mm']:.0f} mm (n = {m['dzdx_small_count']})",
    )
    ax.plot(
        t,
        s["dzdx_large"],
        color="gold",
        label=f"D = {m['dzdx_large_d_mm']:.0f} mm (n = {m['dzdx_large_count']})",
    )
    ax.set_xlabel("t - t_gate (s)")
    ax.set_ylabel("dz / dx")
    ax.legend(fontsize=8)
    _tidy(fig)
    return _save(fig, path)


def fig_sections(a, path):
    """Figure 9: the final deposit with the measuring sections marked."""
    fig, ax = plt.subplots(figsize=(8, 2.6))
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
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    _tidy(fig)
    return _save(fig, path)


def fig_section_concentration(a, path):
    """Figure 10: vertical concentration profiles at the sections after failure."""
    fig, ax = plt.subplots(figsize=(4.5, 5))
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
    ax.set_xlabel("volume concentration")
    ax.set_ylabel("z above floor (m)")
    ax.legend(fontsize=7)
    _tidy(fig)
    return _save(fig, path)


def fig_tip(a, path):
    """Tip of the largest cluster and the cluster's kinetic energy over time."""
    s, m, g = a.series, a.metrics, a.geometry
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    ax1.plot(s["tip_time"] - g.gate_time, s["tip_x"] - g.block_x0, marker=".")
    ax1.set_ylabel("tip x - x_back (m)")
    floor = 1e-3 * m["rest_kinetic_energy"]
    ax2.semilogy(s["ke_time"] - g.gate_time, np.maximum(s["cluster_kinetic_energy"], floor))
    ax2.axhline(m["rest_kinetic_energy"], color="k", ls=":", label="rest threshold")
    ax2.set_ylim(bottom=0.5 * floor)
    if np.isfinite(m["time_to_rest"]):
        ax2.axvline(
            m["time_to_rest"], color="tab:red", ls="--", label=f"at rest: {m['time_to_rest']:.2f} s"
        )
    ax2.set_xlabel("t - t_gate (s)")
    ax2.set_ylabel("cluster kinetic energy (J)")
    ax2.legend(fontsize=7)
    _tidy(fig)
    return _save(fig, path)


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
    drawers = (
        fig_initial_concentration,
        lambda a_, p: fig_repose(a_, p, paper_tan),
        fig_snapshots,
        fig_surface_top,
        fig_size_distribution,
        fig_dzdx,
        fig_sections,
        fig_section_concentration,
        fig_tip,
    )
    return [draw(a, folder / name) for draw, name in zip(drawers, FIGURE_NAMES, strict=True)]


def comparison_figure(a, b, path):
    """Surface profiles and fitted slopes of two runs on one plot (e.g. spheres vs gravel)."""
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for run, colour in ((a, "tab:blue"), (b, "tab:orange")):
        s, fit, g = run.profiles["surface_final"], run.profiles["repose"], run.geometry
        ax.plot(s.x - g.block_x0, s.z - g.floor_z, color=colour, lw=0.8, label=_label(run))
        if np.isfinite(fit.tan_phi):
            xs = np.array(fit.x_range)
            ax.plot(
                xs - g.block_x0,
                fit.intercept - fit.tan_phi * xs - g.floor_z,
                color=colour,
                lw=2,
                ls="--",
                label=f"tan(phi) = {fit.tan_phi:.3f}",
            )
    ax.set_xlabel("x - x_back (m)")
    ax.set_ylabel("z_s above floor (m)")
    ax.legend(fontsize=7)
    _tidy(fig)
    return _save(fig, path)

"""All metrics of one slope-failure run, computed from its particle file.

:func:`analyse_run` opens ``DIR/particles.h5`` and returns a :class:`RunAnalysis`: a flat,
JSON-ready ``metrics`` dict (SI units unless a key ends in ``_mm`` or ``_deg``), the time
series (``series``) and the profiles the figures need. The initial state is the last frame at
or before the gate removal (``walls[].remove_at`` in the scene; frame 0 without a gate), the
final state the last frame; the scene is read through the scene schema
(:mod:`postprocess.geometry` says what happens to a file whose scene is missing or fails it).
Definitions are in :mod:`postprocess.concentration`, :mod:`postprocess.surface` and
:mod:`postprocess.sorting`.

The initial concentration is the mean of the column profile over the bins more than one
largest diameter away from the base and from the lower of the block's top and the column's free
surface (wall and surface layers left out). The time-mean dz/dx of each tracked group is taken
over the frames from the gate removal to the time to rest (to the end of the run when it does
not come to rest), with its standard error over the grains, and refused (NaN; kept as
``*_unchecked``) for a group of fewer than :data:`postprocess.sorting.MIN_GROUP` grains.

Calibrated estimators (issue 12; tests/postprocess/test_calibration.py): surface d_m from the
surface layer (``surface_dm_mm``; the grains seen from above are kept as ``surface_dm_seen_mm``,
biased), tan(phi) with the x-chosen window and its spread over ``FIT_WINDOWS``
(``tan_repose_windows``), the moving-layer porosity and the section means under the free
surface, the cluster across a periodic y boundary.
"""

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from postprocess.clusters import default_gap
from postprocess.concentration import SolidVolume, deposit_mean
from postprocess.geometry import ChannelGeometry
from postprocess.runfile import RunFile
from postprocess.sorting import (
    MIN_GROUP,
    class_volume_fractions,
    exposed_bodies,
    mean_diameters,
    sorting_window,
    surface_layer,
    tracking_groups,
    travel_ratio,
)
from postprocess.surface import (
    FIT_WINDOWS,
    cluster_front,
    fit_repose,
    repose_window_family,
    rest_threshold,
    surface_profile,
    time_to_rest,
)

__all__ = ["RunAnalysis", "analyse_run", "PARTICLE_FILE", "MAX_TIP_FRAMES"]

PARTICLE_FILE = "particles.h5"
MAX_TIP_FRAMES = (
    40  # the cluster front is evaluated on at most this many frames (~1 s each at 1e5 spheres)
)


@dataclass
class RunAnalysis:
    """Metrics, series and profiles of one run (see the module docstring).

    Attributes
    ----------
    folder : Path
    metrics : dict
    series : dict of str to ndarray
    profiles : dict
        ``initial_column``, ``sections`` (name to Profile), ``surface_initial``,
        ``surface_final`` (SurfaceProfile), ``repose`` (ReposeFit).
    geometry : ChannelGeometry
    run : RunFile
        Still open; :meth:`close` it when done.
    """

    folder: Path
    metrics: dict
    series: dict
    profiles: dict
    geometry: ChannelGeometry
    run: RunFile = field(repr=False)

    def close(self):
        """Close the particle file."""
        self.run.close()


def _nan_stat(fn, values):
    """``fn`` of the finite values (float), NaN when there is none."""
    v = np.asarray(values, dtype=np.float64)
    return float(fn(v)) if np.any(np.isfinite(v)) else float("nan")


def _kind(run):
    used = {run.shape_names[i] for i in np.unique(run.shape_index)}
    single = all(run.shapes[n][1].size == 1 for n in used)
    return "spheres" if single else "gravel", sorted(used)


def analyse_run(folder, gap=None):
    """Compute every metric of the run in ``folder``.

    Parameters
    ----------
    folder : str or Path
        Run folder holding ``particles.h5``.
    gap : float, optional
        Contact gap of the clusters, m (default: 0.1 x the smallest diameter).

    Returns
    -------
    RunAnalysis
    """
    folder = Path(folder)
    run = RunFile(folder / PARTICLE_FILE)
    try:
        return _analyse(folder, run, gap)
    except BaseException:
        run.close()
        raise


def _analyse(folder, run, gap):
    if run.n_frames == 0:
        raise ValueError(f"{run.path}: the run file holds no frames")
    geo = ChannelGeometry.from_run(run)
    g_abs = float(np.linalg.norm(geo.gravity)) or 9.81
    gap = default_gap(run.diameter) if gap is None else float(gap)
    vol = run.body_volume
    d_max = float(np.max(geo.classes))
    d_min = float(np.min(geo.classes))
    period_y = (float(geo.domain_lower[1]), geo.channel_width) if geo.periodic_y else None
    kind, used = _kind(run)

    i0, i1 = run.frame_at_time(geo.gate_time), run.n_frames - 1
    f0, f1 = run.frame(i0), run.frame(i1)
    s0, s1 = run.member_spheres(f0), run.member_spheres(f1)
    solid = SolidVolume(run, geo)

    # ---------------------------------------------------------------- concentration
    block_top = geo.block_top_z
    z_top = min(float(geo.domain_upper[2]), block_top + 0.25 * geo.block_height)
    col0 = solid.column_profile(f0, 0.5 * (geo.block_x0 + geo.block_x1), z_top)
    _, col0_surface = deposit_mean(col0, geo.base_z + d_max, d_min, d_max)
    c0_top = block_top if not np.isfinite(col0_surface) else min(block_top, col0_surface)
    c0 = col0.mean(geo.base_z + d_max, c0_top - d_max)

    # ---------------------------------------------------------------- surface, repose, tip
    surf0 = surface_profile(s0, geo)
    surf1 = surface_profile(s1, geo)
    fit = fit_repose(surf1, geo.base_z)
    tan_windows = repose_window_family(surf1, geo.base_z)
    # a movable bed's bodies are not the failed mass: the tip is the block's front
    block_bodies = np.arange(run.n_bodies) >= geo.n_bed_bodies
    front, members = cluster_front(s1, run.n_bodies, vol, gap, block_bodies, period_y)
    on_block = block_bodies[s1.body]
    farthest = float(np.max(s1.centres[on_block, 0] + s1.radii[on_block]))

    tip_frames = np.unique(np.linspace(i0, i1, min(MAX_TIP_FRAMES, i1 - i0 + 1)).astype(int))
    tip = np.array(
        [
            cluster_front(run.member_spheres(i), run.n_bodies, vol, gap, block_bodies, period_y)[0]
            for i in tip_frames
        ]
    )

    cl = np.flatnonzero(members)
    vel = run.series("velocity", cl)
    ke = 0.5 * np.einsum("i,tij,tij->t", run.mass[cl], vel, vel)
    classes_all = class_volume_fractions(run.diameter, geo.classes)
    d_m_packed, d_g_packed = mean_diameters(classes_all, geo.classes)
    v_rest, e_rest = rest_threshold(run.mass[cl], d_m_packed, g_abs)
    t_rest = time_to_rest(run.time, ke, e_rest, geo.gate_time)

    # ---------------------------------------------------------------- sections, moving layer
    sec_x = solid.section_positions(front)
    sections = {k: solid.column_profile(f1, x, z_top) for k, x in sec_x.items()}
    layer0, layer1 = solid.moving_layer(f0), solid.moving_layer(f1)
    section_mean = {
        k: deposit_mean(p, geo.base_z + d_max, d_min, d_max) for k, p in sections.items()
    }

    # ---------------------------------------------------------------- sorting
    wx, wy = sorting_window(geo)
    spacing = 0.25 * float(np.min(run.diameter))
    lay0 = surface_layer(f0.position, wx, wy, d_max, d_max, period_y)
    lay1 = surface_layer(f1.position, wx, wy, d_max, d_max, period_y)
    p0 = class_volume_fractions(run.diameter[lay0], geo.classes)
    p1 = class_volume_fractions(run.diameter[lay1], geo.classes)
    dm0, dg0 = mean_diameters(p0, geo.classes) if lay0.size else (np.nan, np.nan)
    dm1, dg1 = mean_diameters(p1, geo.classes) if lay1.size else (np.nan, np.nan)
    exp0, _ = exposed_bodies(s0, wx, wy, spacing)
    exp1, _ = exposed_bodies(s1, wx, wy, spacing)
    seen0 = class_volume_fractions(run.diameter[exp0], geo.classes)
    seen1 = class_volume_fractions(run.diameter[exp1], geo.classes)
    sdm0 = mean_diameters(seen0, geo.classes)[0] if exp0.size else np.nan
    sdm1 = mean_diameters(seen1, geo.classes)[0] if exp1.size else np.nan

    small, large, window = tracking_groups(geo, run.diameter, f0.position)
    frames = slice(i0, i1 + 1)
    t_series = run.time[frames]
    t_stop = geo.gate_time + (t_rest if np.isfinite(t_rest) else np.inf)
    during = (t_series > geo.gate_time) & (t_series <= t_stop)
    ratio, travel = {}, {}
    for name, grp in (("small", small), ("large", large)):
        pos = run.series("position", grp.bodies, frames)
        ratio[name] = travel_ratio(grp, f0.position, pos)
        travel[name] = grp.travel(f0.position, pos, during)

    def checked(value, group):
        return value if group.bodies.size >= MIN_GROUP else float("nan")

    conclusive = min(small.bodies.size, large.bodies.size) >= MIN_GROUP
    dzdx_diff = travel["large"].mean - travel["small"].mean
    dzdx_diff_se = float(np.hypot(travel["large"].mean_se, travel["small"].mean_se))

    mm = 1000.0
    metrics = {
        "run_dir": str(folder),
        "scene_name": geo.name,
        "kind": kind,
        "shapes": used,
        "n_bodies": int(run.n_bodies),
        "bed_height": geo.bed_height,
        "n_bed_bodies": int(geo.n_bed_bodies),
        "n_frames": int(run.n_frames),
        "t_end": float(run.time[-1]),
        "gate_time": float(geo.gate_time),
        "initial_frame_time": float(f0.time),
        "block": {
            "x0": geo.block_x0,
            "x1": geo.block_x1,
            "width": geo.block_width,
            "height": geo.block_height,
            "base_z": geo.base_z,
            "scale_xyz": [float(v) for v in geo.scale],
        },
        "classes_mm": [float(v * mm) for v in geo.classes],
        "initial_concentration": c0,
        "initial_porosity": 1.0 - c0,
        "initial_column_x": list(col0.x_range),
        "initial_column_y": list(col0.y_range),
        "tan_repose": fit.tan_phi,
        "tan_repose_se": fit.tan_phi_se,
        "tan_repose_windows": [float(v) for v in tan_windows],
        "tan_repose_window_fractions": [list(w) for w in FIT_WINDOWS],
        "tan_repose_window_min": _nan_stat(np.nanmin, tan_windows),
        "tan_repose_window_max": _nan_stat(np.nanmax, tan_windows),
        "repose_deg": fit.angle_deg,
        "repose_fit_x_range": list(fit.x_range),
        "repose_fit_z_range": list(fit.z_range),
        "repose_fit_points": fit.n_points,
        "runout_tip": front - geo.block_x0,
        "runout_tip_x": front,
        "runout_beyond_gate": front - geo.block_x1,
        "farthest_particle_x": farthest,
        "cluster_gap": gap,
        "cluster_periodic_y": bool(geo.periodic_y),
        "cluster_volume_fraction": float(vol[members].sum() / vol[block_bodies].sum()),
        "time_to_rest": t_rest,
        "rest_velocity": v_rest,
        "rest_kinetic_energy": e_rest,
        "final_cluster_kinetic_energy": float(ke[-1]),
        "packed_dm_mm": d_m_packed * mm,
        "packed_dg_mm": d_g_packed * mm,
        "packed_fractions": [float(v) for v in classes_all],
        "surface_window_x": list(wx),
        "surface_window_y": list(wy),
        "surface_dm_initial_mm": dm0 * mm,
        "surface_dm_mm": dm1 * mm,
        "surface_dg_initial_mm": dg0 * mm,
        "surface_dg_mm": dg1 * mm,
        "surface_fractions_initial": [float(v) for v in p0],
        "surface_fractions": [float(v) for v in p1],
        "surface_grains_initial": int(lay0.size),
        "surface_grains": int(lay1.size),
        "surface_layer_depth": d_max,
        "surface_dm_seen_initial_mm": sdm0 * mm,
        "surface_dm_seen_mm": sdm1 * mm,
        "surface_fractions_seen_initial": [float(v) for v in seen0],
        "surface_fractions_seen": [float(v) for v in seen1],
        "surface_grains_seen_initial": int(exp0.size),
        "surface_grains_seen": int(exp1.size),
        "moving_layer_porosity_before": layer0.porosity,
        "moving_layer_porosity_after": layer1.porosity,
        "moving_layer_bins_before": layer0.n_bins,
        "moving_layer_bins_after": layer1.n_bins,
        "moving_layer_depth": layer0.depth,
        "section_x": sec_x,
        "section_mean_concentration": {k: v[0] for k, v in section_mean.items()},
        "section_surface_z": {k: v[1] for k, v in section_mean.items()},
        "tracking_window": {k: list(window[k]) for k in "xyz"},
        "tracking_window_growth": window["growth"],
        "tracking_window_block_fraction": window["block_fraction"],
        "dzdx_small_d_mm": small.diameter * mm,
        "dzdx_large_d_mm": large.diameter * mm,
        "dzdx_small_count": int(small.bodies.size),
        "dzdx_large_count": int(large.bodies.size),
        "dzdx_min_group": MIN_GROUP,
        "dzdx_small_mean": checked(travel["small"].mean, small),
        "dzdx_large_mean": checked(travel["large"].mean, large),
        "dzdx_small_mean_se": checked(travel["small"].mean_se, small),
        "dzdx_large_mean_se": checked(travel["large"].mean_se, large),
        "dzdx_small_mean_unchecked": travel["small"].mean,
        "dzdx_large_mean_unchecked": travel["large"].mean,
        "dzdx_small_mean_se_unchecked": travel["small"].mean_se,
        "dzdx_large_mean_se_unchecked": travel["large"].mean_se,
        "dzdx_large_minus_small": dzdx_diff if conclusive else float("nan"),
        "dzdx_large_minus_small_se": dzdx_diff_se if conclusive else float("nan"),
        "dzdx_large_minus_small_unchecked": dzdx_diff,
        "dzdx_large_minus_small_se_unchecked": dzdx_diff_se,
    }
    series = {
        "time": t_series,
        "dzdx_small": ratio["small"],
        "dzdx_large": ratio["large"],
        "dzdx_small_se": travel["small"].se,
        "dzdx_large_se": travel["large"].se,
        "tip_time": run.time[tip_frames],
        "tip_x": tip,
        "ke_time": run.time,
        "cluster_kinetic_energy": ke,
    }
    profiles = {
        "initial_column": col0,
        "sections": sections,
        "surface_initial": surf0,
        "surface_final": surf1,
        "repose": fit,
        "moving_layer_initial": layer0,
        "moving_layer_final": layer1,
        "initial_frame": i0,
    }
    return RunAnalysis(folder, metrics, series, profiles, geo, run)

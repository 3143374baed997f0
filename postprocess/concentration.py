"""Solid volume concentration profiles: columns, sections along x, moving-layer porosity.

The solid volume in each bin is counted from the member spheres, not from body centres:

* every member sphere's volume inside a bin is computed exactly (sphere-slab formula) when its
  footprint lies inside the column, and with the exact circle-rectangle area integrated by
  8-node Gauss-Legendre when a column side cuts it (error below 1e-4 of that sphere's volume;
  :mod:`postprocess.sphere_volume`);
* the space that overlapping member spheres of one clump share is subtracted with weighted
  sample points whose weights sum to the exact excess (:mod:`postprocess.clump_overlap`), so
  each clump's total is its true volume ``pi d^3 / 6``; only the placement of the shared
  volume carries a lattice error of about ``d / 20``.

Concentration = solid volume / occupied bin volume; porosity = 1 - concentration. A bin's
occupied volume is the part of it that the material may fill: inside the domain (a column or
bin that reaches past an end wall or a side wall counts only its inside), and, in frames at or
before the gate removal, upstream of the gate (the bin that straddles the gate counts only its
part behind it). Bins are never counted at full width where part of them lies outside.

Free surface of a column (``free_surface``): where the column's concentration, averaged over
``d_min`` in z (a centred running mean), first falls below half of ``c_ref`` going up from its
densest level (so a loose grain above the deposit, with water between, is not taken for the
surface). For a bed that is homogeneous up to a level ``h`` (every grain whose centre lies
below ``h``) this is ``h`` itself: each grain is symmetric about its centre, so the profile is
antisymmetric about ``h`` and crosses ``c_b / 2`` there; and the solid above ``h - delta`` is
then exactly ``c_b delta`` per unit area (the grains sticking out above ``h`` fill the gaps
below it). So a layer measured down from this surface, counting the solid from its bottom up
to one ``d_max`` above the surface (the grains that stick out, not a loose grain higher up),
reads the bed's concentration — while a layer under the highest grain tops (the definition
before issue 12) is mostly the rough, open surface: 0.51-0.55 instead of 0.40 porosity for a
0.15 m layer on the calibration beds. ``c_ref`` is found self-consistently: the deposit's (or
the layer's) own mean concentration, iterated from its 90th percentile (the map contracts; a
few steps).

Windows (the paper's, scaled with the block; see :mod:`postprocess.geometry`):

* initial column (Figure 3): 0.6 m x 0.6 m in x-y, centred on the block's centre and the
  channel centre line, 0.01 m bins from the floor up; the initial concentration is its mean
  between one ``d_max`` above the base and one ``d_max`` below the lower of the block's top
  and the column's free surface;
* sections after failure (Figures 9-10): the same footprint centred at the paper's x = 1.0 m
  (inside the old block), at the old gate and at ``x_tip - 0.2 (x_tip - x_back)`` (the paper's
  x = 4.0 m for the spheres' 5.0 m tip and 3.5 m for the gravels' 4.3 m tip). A section's mean
  concentration (:func:`deposit_mean`) is the solid from one ``d_max`` over the base up to
  one ``d_max`` above its free surface, divided by the column's volume from there up to the
  free surface — not the mean of the profile up to a fixed height, which averaged in the water
  above the deposit (0.30-0.49 instead of 0.60 on the calibration beds);
* moving layer (the paper's "0.3 m from surface", scaled): in x-bins ``d_max`` wide within the
  0.6 m strip, the 0.3 m below each bin's free surface, in the bins whose surface lies at least
  0.3 m above the base; its porosity is one minus the solid from the layer's bottom up to one
  ``d_max`` above the surface over the layer's occupied volume, with one ``c_ref`` for all the
  bins (the layer's own mean).

Calibration (tests/postprocess/test_calibration.py): a bed of known porosity (a dense random
packing of the quick scenes' mix, porosity 0.400, cut by the end wall, the gate, the side walls
and a free surface) gives the moving-layer porosity as 0.402-0.403 and the column means as
0.600-0.603 (solid 0.600).
"""

from dataclasses import dataclass

import numpy as np

from postprocess.clump_overlap import overlap_template, world_overlap_points
from postprocess.sphere_volume import volume_in_box_bins

__all__ = [
    "Profile",
    "MovingLayer",
    "SolidVolume",
    "free_surface",
    "deposit_mean",
    "PAPER_COLUMN",
    "PAPER_BIN",
    "PAPER_MOVING_LAYER",
]

PAPER_COLUMN = (0.6, 0.6)  # m, x and y size of the paper's measuring column
PAPER_BIN = 0.01  # m, vertical bin of the paper's profiles
PAPER_MOVING_LAYER = 0.3  # m, depth of the moving layer below the surface


@dataclass(frozen=True)
class Profile:
    """A vertical concentration profile in one column.

    Attributes
    ----------
    z : ndarray, shape (NZ,)
        Bin centres, m.
    concentration : ndarray, shape (NZ,)
        Solid volume fraction.
    x_range, y_range : (float, float)
        Column footprint, m.
    time : float
        s.
    """

    z: np.ndarray
    concentration: np.ndarray
    x_range: tuple
    y_range: tuple
    time: float

    def mean(self, z_lo=-np.inf, z_hi=np.inf):
        """Mean concentration of the bins whose centres lie in [z_lo, z_hi]."""
        sel = (self.z >= z_lo) & (self.z <= z_hi)
        return float(np.mean(self.concentration[sel])) if np.any(sel) else float("nan")

    @property
    def z_edges(self):
        """Bin edges, m, shape (NZ + 1,) (the bins are uniform)."""
        dz = float(self.z[1] - self.z[0]) if self.z.size > 1 else 1.0
        return np.r_[self.z - 0.5 * dz, self.z[-1] + 0.5 * dz]


@dataclass(frozen=True)
class MovingLayer:
    """The moving layer of one frame (module docstring).

    Attributes
    ----------
    porosity : float
        NaN when no bin's surface lies a layer depth above the base.
    n_bins : int
        x-bins used.
    x_edges : ndarray, shape (NX + 1,)
        The bins' occupied x-extents, m (clipped to the domain and the gate).
    surface_z : ndarray, shape (NX,)
        Free surface of each bin, m (NaN: none).
    used : ndarray of bool, shape (NX,)
        The bins in the layer.
    c_ref : float
        The self-consistent reference concentration of the free surface.
    depth : float
        Layer depth, m.
    """

    porosity: float
    n_bins: int
    x_edges: np.ndarray
    surface_z: np.ndarray
    used: np.ndarray
    c_ref: float
    depth: float


def _running_mean(c, half):
    """Centred running mean over ``2 half + 1`` bins along the last axis (zeros outside)."""
    if half <= 0:
        return np.asarray(c, dtype=np.float64)
    k = np.ones(2 * half + 1) / (2 * half + 1)
    c = np.atleast_2d(c)
    return np.array([np.convolve(row, k, mode="same") for row in c])


def free_surface(z_edges, concentration, c_ref, smooth):
    """Height where each column's smoothed concentration falls below ``c_ref / 2``.

    Going up from the column's densest (smoothed) level, the first crossing.

    Parameters
    ----------
    z_edges : ndarray, shape (NZ + 1,)
        Uniform bin edges, m.
    concentration : ndarray, shape (NX, NZ) or (NZ,)
        Solid volume fractions of the columns.
    c_ref : float
        Reference (bulk) concentration.
    smooth : float
        Width of the running mean, m (``d_min``).

    Returns
    -------
    ndarray, shape (NX,)
        m, linearly interpolated between bin centres; NaN where a column never reaches the
        threshold or does not fall below it again under its top bin.
    """
    z_edges = np.asarray(z_edges, dtype=np.float64)
    dz = float(z_edges[1] - z_edges[0])
    zc = 0.5 * (z_edges[1:] + z_edges[:-1])
    cs = _running_mean(concentration, int(round(0.5 * smooth / dz)))
    thr = 0.5 * float(c_ref)
    out = np.full(cs.shape[0], np.nan)
    for i, row in enumerate(cs):
        j0 = int(np.argmax(row))
        if row[j0] < thr:
            continue
        below = np.flatnonzero(row[j0:] < thr)
        if below.size == 0:
            continue
        j = j0 + int(below[0]) - 1
        out[i] = zc[j] + (row[j] - thr) / (row[j] - row[j + 1]) * dz
    return out


def _solid_between(z_edges, solid, lo, hi):
    """Solid between ``lo`` and ``hi`` in each column (cut bins shared linearly).

    Parameters
    ----------
    z_edges : ndarray, shape (NZ + 1,)
        m.
    solid : ndarray, shape (NX, NZ)
        Solid per bin (m^3, or m per unit area).
    lo, hi : ndarray, shape (NX,)
        m.

    Returns
    -------
    ndarray, shape (NX,)
    """
    top = np.minimum(z_edges[None, 1:], np.asarray(hi, dtype=np.float64)[:, None])
    bottom = np.maximum(z_edges[None, :-1], np.asarray(lo, dtype=np.float64)[:, None])
    frac = np.clip((top - bottom) / np.diff(z_edges)[None, :], 0.0, 1.0)
    return np.sum(solid * frac, axis=1)


def deposit_mean(profile, z_lo, smooth, reach, max_iter=30):
    """Mean concentration of a column's deposit from ``z_lo`` up to its free surface.

    The solid between ``z_lo`` and ``reach`` above the free surface (the grains sticking out
    of it, not a loose grain further up) divided by the column's volume between ``z_lo`` and
    the free surface (:func:`free_surface`, with ``c_ref`` = this mean, iterated).

    Parameters
    ----------
    profile : Profile
    z_lo : float
        m (one ``d_max`` above the base keeps the floor layer out).
    smooth : float
        m (``d_min``).
    reach : float
        How far above the free surface solid still counts, m (``d_max``).
    max_iter : int, optional

    Returns
    -------
    mean : float
        NaN when the deposit does not reach ``z_lo + smooth``.
    surface : float
        The free surface, m (NaN: none).
    """
    ze = profile.z_edges
    dz = np.diff(ze)
    c = np.asarray(profile.concentration, dtype=np.float64)
    per_area = (c * dz)[None, :]  # solid per unit area of each bin, m
    above = c[profile.z >= z_lo]
    if above.size == 0 or not np.any(above > 0):
        return float("nan"), float("nan")
    smoothed = _running_mean(above, int(round(0.5 * smooth / dz[0])))[0]
    c_ref = float(np.percentile(smoothed[smoothed > 0], 90))
    surface = mean = float("nan")
    for _ in range(max_iter):
        surface = float(free_surface(ze, c, c_ref, smooth)[0])
        if not np.isfinite(surface) or surface < z_lo + smooth:
            return float("nan"), surface
        solid = _solid_between(ze, per_area, [z_lo], [surface + reach])[0]
        mean = solid / (surface - z_lo)
        if abs(mean - c_ref) < 1e-6:
            break
        c_ref = mean
    return float(mean), surface


class SolidVolume:
    """Solid volume in bins for the frames of one run.

    Parameters
    ----------
    run : RunFile
    geometry : ChannelGeometry
    overlap_resolution : int, optional
        Lattice cells per diameter for the clump-overlap points.
    """

    def __init__(self, run, geometry, overlap_resolution=20):
        self.run = run
        self.geometry = geometry
        self.templates = [
            overlap_template(o, r, overlap_resolution) for o, r in run.shapes.values()
        ]

    def box_volumes(self, frame, x_edges, y_range, z_edges):
        """Solid volume in a row of columns along x, binned in z.

        Parameters
        ----------
        frame : Frame
        x_edges : ndarray, shape (NX + 1,)
            m.
        y_range : (float, float)
            m.
        z_edges : ndarray, shape (NZ + 1,)
            m.

        Returns
        -------
        ndarray, shape (NX, NZ)
            m^3.
        """
        run = self.run
        x_edges = np.asarray(x_edges, dtype=np.float64)
        z_edges = np.asarray(z_edges, dtype=np.float64)
        sph = run.member_spheres(frame)
        vol = volume_in_box_bins(sph.centres, sph.radii, x_edges, y_range, z_edges)
        reach = run.diameter  # a clump's points lie within one diameter of its centre
        p = frame.position
        near = np.flatnonzero(
            (p[:, 0] + reach > x_edges[0])
            & (p[:, 0] - reach < x_edges[-1])
            & (p[:, 1] + reach > y_range[0])
            & (p[:, 1] - reach < y_range[1])
            & (p[:, 2] + reach > z_edges[0])
            & (p[:, 2] - reach < z_edges[-1])
        )
        pts, w = world_overlap_points(
            p, frame.quaternion, run.diameter, run.shape_index, self.templates, near
        )
        if w.size:
            iny = (pts[:, 1] >= y_range[0]) & (pts[:, 1] < y_range[1])
            excess, _, _ = np.histogram2d(
                pts[iny, 0], pts[iny, 2], bins=[x_edges, z_edges], weights=w[iny]
            )
            vol = vol - excess
        return vol

    def concentration(self, frame, x_edges, y_range, z_edges):
        """Solid volume fraction in the bins of :meth:`box_volumes`, shape (NX, NZ)."""
        vol = self.box_volumes(frame, x_edges, y_range, z_edges)
        cell = np.outer(np.diff(x_edges), np.diff(z_edges)) * (y_range[1] - y_range[0])
        return vol / cell

    # ------------------------------------------------------------------ paper windows
    def material_x_range(self, frame=None):
        """x-extent the material may occupy in ``frame``, m (module docstring).

        The domain's length; in a frame at or before the gate removal (and with ``frame``
        None: no time given, no gate applied), only up to the gate face ``block_x1``.
        """
        g = self.geometry
        x0, x1 = float(g.domain_lower[0]), float(g.domain_upper[0])
        if frame is not None and frame.time <= g.gate_time:
            x1 = min(x1, float(g.block_x1))
        return x0, x1

    def column_footprint(self, x_centre, frame=None):
        """x and y ranges of the paper's 0.6 m x 0.6 m column (scaled) centred at x_centre.

        Both are clipped to the space the material may occupy (:meth:`material_x_range` of
        ``frame``; the domain's width), so a column cut by a wall or the gate counts only its
        occupied part.
        """
        g = self.geometry
        hx = 0.5 * PAPER_COLUMN[0] * g.scale[0]
        hy = 0.5 * PAPER_COLUMN[1] * g.scale[1]
        y0 = max(g.centre_y - hy, float(g.domain_lower[1]))
        y1 = min(g.centre_y + hy, float(g.domain_upper[1]))
        m0, m1 = self.material_x_range(frame)
        return (max(x_centre - hx, m0), min(x_centre + hx, m1)), (y0, y1)

    def z_edges(self, z_top=None):
        """Bin edges from the floor to ``z_top`` (default: the domain top), 0.01 m scaled."""
        g = self.geometry
        dz = PAPER_BIN * g.scale[2]
        top = float(g.domain_upper[2]) if z_top is None else float(z_top)
        n = max(1, int(np.ceil((top - g.floor_z) / dz - 1e-9)))
        return g.floor_z + dz * np.arange(n + 1)

    def column_profile(self, frame, x_centre, z_top=None):
        """Vertical profile in the paper's column centred at ``x_centre``.

        Returns
        -------
        Profile
        """
        xr, yr = self.column_footprint(x_centre, frame)
        ze = self.z_edges(z_top)
        c = self.concentration(frame, np.array(xr), yr, ze)[0]
        return Profile(0.5 * (ze[1:] + ze[:-1]), c, xr, yr, frame.time)

    def section_positions(self, tip_x):
        """x of the sections after failure: the paper's x = 1 m, the gate, and near the tip.

        Parameters
        ----------
        tip_x : float
            Runout tip, m (NaN: the near-tip section is left out).

        Returns
        -------
        dict of str to float
        """
        g = self.geometry
        out = {"block": float(g.paper_x(1.0)), "gate": float(g.block_x1)}
        if np.isfinite(tip_x) and tip_x > g.block_x1:
            out["tip"] = float(tip_x - 0.2 * (tip_x - g.block_x0))
        return out

    def layer_x_edges(self, frame=None):
        """x-bins of the moving layer: ``d_max`` wide from the domain's start, each clipped to
        :meth:`material_x_range` (empty bins dropped), m, shape (NX + 1,)."""
        g = self.geometry
        w = float(np.max(g.classes))
        x0, x1 = float(g.domain_lower[0]), float(g.domain_upper[0])
        n = max(1, int(np.ceil((x1 - x0) / w - 1e-9)))
        edges = x0 + w * np.arange(n + 1)
        m0, m1 = self.material_x_range(frame)
        edges = np.unique(np.clip(edges, m0, m1))
        return edges

    def moving_layer(self, frame, x_edges=None, surface_z=None, max_iter=30):
        """The moving layer of ``frame`` (module docstring).

        Parameters
        ----------
        frame : Frame
        x_edges : ndarray, shape (NX + 1,), optional
            Column edges, m (default :meth:`layer_x_edges`); clipped to the occupied extent.
        surface_z : ndarray, shape (NX,), optional
            Given surface per column, m; default: each column's free surface with the
            self-consistent ``c_ref``.
        max_iter : int, optional

        Returns
        -------
        MovingLayer
        """
        g = self.geometry
        depth = PAPER_MOVING_LAYER * g.scale[2]
        smooth, reach = float(np.min(g.classes)), float(np.max(g.classes))
        if x_edges is None:
            x_edges = self.layer_x_edges(frame)
        x_edges = np.asarray(x_edges, dtype=np.float64)
        m0, m1 = self.material_x_range(frame)
        x_edges = np.clip(x_edges, m0, m1)
        width = np.diff(x_edges)
        _, yr = self.column_footprint(0.5 * (m0 + m1), frame)
        sph = self.run.member_spheres(frame)
        top = float(np.max(sph.centres[:, 2] + sph.radii)) if sph.radii.size else g.floor_z
        ze = self.z_edges(min(top, float(g.domain_upper[2])) + 2.0 * smooth)
        vol = self.box_volumes(frame, x_edges, yr, ze)
        area = width * (yr[1] - yr[0])
        with np.errstate(invalid="ignore", divide="ignore"):
            conc = np.where(area[:, None] > 0, vol / (area[:, None] * np.diff(ze)[None, :]), 0.0)
        empty = MovingLayer(
            float("nan"),
            0,
            x_edges,
            np.full(width.size, np.nan),
            np.zeros(width.size, bool),
            float("nan"),
            depth,
        )
        if surface_z is not None:
            zs = np.asarray(surface_z, dtype=np.float64)
            use = np.isfinite(zs) & (zs - g.base_z >= depth) & (width > 0)
            if not np.any(use):
                return empty
            solid = _solid_between(ze, vol[use], zs[use] - depth, zs[use] + reach)
            c = float(np.sum(solid) / np.sum(depth * area[use]))
            return MovingLayer(1.0 - c, int(use.sum()), x_edges, zs, use, float("nan"), depth)
        smoothed = _running_mean(conc[width > 0], int(round(0.5 * smooth / np.diff(ze)[0])))
        if not np.any(smoothed > 0):
            return empty
        c_ref = float(np.percentile(smoothed[smoothed > 0], 90))
        zs, use, c = np.full(width.size, np.nan), np.zeros(width.size, bool), float("nan")
        for _ in range(max_iter):
            zs = free_surface(ze, conc, c_ref, smooth)
            use = np.isfinite(zs) & (zs - g.base_z >= depth) & (width > 0)
            if not np.any(use):
                return empty
            solid = _solid_between(ze, vol[use], zs[use] - depth, zs[use] + reach)
            c = float(np.sum(solid) / np.sum(depth * area[use]))
            if abs(c - c_ref) < 1e-6:
                break
            c_ref = c
        return MovingLayer(1.0 - c, int(use.sum()), x_edges, zs, use, c_ref, depth)

    def moving_layer_porosity(self, frame, x_edges=None, surface_z=None):
        """Porosity of the layer 0.3 m (scaled) below the free surface (:meth:`moving_layer`).

        Returns
        -------
        porosity : float
            NaN when no bin's surface lies a layer depth above the base.
        n_bins : int
            Number of x-bins used.
        """
        layer = self.moving_layer(frame, x_edges, surface_z)
        return layer.porosity, layer.n_bins

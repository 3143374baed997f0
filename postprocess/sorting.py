"""Vertical sorting: surface size distribution, mean diameter d_m, and dz/dx of tracked groups.

Window. The paper measured the surface size distribution at 1 m < x < 3 m (Figure 7), which we
scale with the block length from its back face; across, the paper's 0.6 m centre strip
(scaled), which keeps the side walls out, or the whole width of a periodic slice (no walls).
The paper does not say how it chose the surface grains or weighted them.

Surface layer (the estimator of the reported surface d_m). The window is cut into square tiles
of side ``d_max`` (the largest class; the tile counts are rounded so the tiles fill the window
exactly). In each tile the reference height is the highest body centre, after removing the
window's mean slope (a straight line fitted along x to the tiles' highest centres, so a slope
does not make grains on a tile's downhill side look deeper). The surface layer is every body
whose centre lies within ``d_max`` below its tile's reference: a layer one largest grain
thick, selected by centre height, so that the selection does not depend on a grain's size.
Its volume fractions per class give d_m. Calibration (tests/postprocess/test_calibration.py):
on an unsorted surface (a dense random polydisperse packing of the quick scenes' mix, cut
horizontally at six heights and along planes of slope 0.4 and 0.6) it reads the packed
69.8 mm as 68.6-70.8 mm, within 1.2 mm.

Grains seen from above (kept as ``surface_dm_seen`` beside it, not the reported value):
vertical rays on a square grid of spacing ``d_min / 4`` over the window hit the member sphere
whose top ``z_c + sqrt(r^2 - rho^2)`` is highest there; every body hit by at least one ray is
a surface grain. This is what a photograph from above shows (the paper's Figure 6), but it is
biased towards large grains: a large grain sticks out further above its neighbours and is hit
more often, so on the same unsorted cuts this count reads 75.9-77.4 mm, 6-8 mm above the
packed 69.8 mm, and a fresh clone's quick spheres block cut before failure read 78.6-81 mm
against 70.5 mm (issue 12). "Coarser than packed" from this count is no evidence of sorting;
the paper's 81 mm (spheres) and 75 mm (gravel) may carry this bias if they were counted so.

Mean diameter. ``d_m = sum_i p_i D_i`` with ``p_i`` the *volume* (mass) fraction of class
``D_i`` — the usual river-engineering mean diameter. Check on the paper's five classes 40, 50,
70, 90, 120 mm in equal volumes: volume-weighted arithmetic mean 74.0 mm, volume-weighted
geometric mean 68.5 mm, number-weighted mean 49.9 mm, Sauter mean 63.5 mm; no mean gives
exactly 70 mm, only the class median D50 does (the class where the cumulative volume passes
50 %), which cannot produce the paper's 81 mm or 75 mm. So the paper's Figure 2 mix was not an
equal-volume one; we keep the volume-weighted arithmetic mean for d_m, report the geometric
mean ``d_g = exp(sum p_i ln D_i)`` beside it, and compare surface against initial values of
the same run (their ratio is what the paper's 81/70 and 75/70 express). Surface grains enter
with their volumes (a sieve analysis of the surface layer).

Tracked groups (Figure 8). The paper follows the grains of D = 40 mm and D = 120 mm (the
smallest and the largest class) that start, at the gate removal, in x = 0.8-1.2 m,
y = -0.3-0.3 m, z = 1.6-2.0 m: a window a fifth of the block long, hanging from its top at its
mid-length. Scaled to a smaller block it holds almost no large grain (a 1 m x 0.3 m x 1 m block
holds about 32 grains of 120 mm in all, the scaled window about one), so the window is widened
by one rule, the same for both groups and both runs of a pair:

* across: the whole width of the channel (a periodic slice has no side wall to keep out; in a
  walled channel the wall-side grains are tracked too);
* along x and down: grown by a factor ``s`` about the paper's window, which keeps its centre
  (x = 1.0 m) and its top (the block's top, left open above): x = 1.0 -+ 0.2 s m,
  z > 2.0 - 0.4 s m (paper metres, scaled with the block: x from the back face, z from the
  base), clipped to the block; ``s`` = 1, 1.25, ..., 5 (:data:`TRACK_GROWTH`), 5 being the
  whole block. The window is the first whose two groups both hold :data:`MIN_GROUP` = 20
  grains or more; it covers ``min(0.2 s, 1)^2`` of the block's length x height.

A run whose block holds fewer than 20 grains of a class ends with the whole block and that
class's every grain; the group is then too small to conclude from (the report says so and
flags any "large > small"). The bodies of a movable bed are never tracked. For each output time
the group's ratio of mean vertical to mean horizontal travel, ``mean(dz) / mean(dx)``, is
reported (negative while the grains go down; large grains moving "parallel to the bed" have the
larger, closer-to-zero value); it is NaN while the mean horizontal travel is below 1 % of the
class diameter. A ratio of means weights each grain by its travel: a grain that does not move
adds nothing to either mean, so widening the window into the block's still part does not bias
the ratio, it averages over more of the grains that move.

Spread. The standard error of the ratio at one frame is the ratio estimator's (delta method):
``SE^2 = n / (n - 1) sum_i psi_i^2`` with ``psi_i = (dz_i - R dx_i) / sum_j dx_j``, the
grains taken as the sample. The time mean over the frames from the gate removal to rest
averages each grain's ``psi_i`` over those frames before squaring: the frames follow the same
grains and are not independent samples, so the spread does not shrink with the frame count.
"""

from dataclasses import dataclass

import numpy as np

__all__ = [
    "MIN_GROUP",
    "mean_diameters",
    "class_volume_fractions",
    "exposed_bodies",
    "ray_tops",
    "surface_layer",
    "sorting_window",
    "TRACK_GROWTH",
    "TrackedGroup",
    "TravelStatistics",
    "tracking_window",
    "tracking_groups",
    "travel_ratio",
]

MIN_GROUP = 20  # fewest grains of a tracked group whose mean dz/dx is reported

TRACK_GROWTH = tuple(1.0 + 0.25 * k for k in range(17))
"""Growth factors ``s`` of the tracking window, tried in order (1: the paper's; 5: the block)."""


def class_volume_fractions(diameter, classes):
    """Volume fraction of each size class among the given bodies.

    Parameters
    ----------
    diameter : ndarray, shape (N,)
        Body diameters, m.
    classes : ndarray, shape (C,)
        Class diameters, m.

    Returns
    -------
    ndarray, shape (C,)
        Fractions summing to 1 (all NaN for no bodies).
    """
    d = np.asarray(diameter, dtype=np.float64)
    classes = np.asarray(classes, dtype=np.float64)
    if d.size == 0:
        return np.full(classes.size, np.nan)
    k = np.argmin(np.abs(d[:, None] - classes[None, :]), axis=1)
    v = np.bincount(k, weights=d**3, minlength=classes.size)
    return v / v.sum()


def mean_diameters(fractions, classes):
    """Volume-weighted arithmetic and geometric mean diameters.

    Parameters
    ----------
    fractions : ndarray, shape (C,)
        Volume fractions.
    classes : ndarray, shape (C,)
        Class diameters, m.

    Returns
    -------
    d_m, d_g : float
        m.
    """
    p = np.asarray(fractions, dtype=np.float64)
    c = np.asarray(classes, dtype=np.float64)
    return float(np.sum(p * c)), float(np.exp(np.sum(p * np.log(c))))


def sorting_window(geometry):
    """x and y ranges of the paper's 1 m < x < 3 m, |y| < 0.3 m window, scaled, m.

    In a periodic slice (``geometry.periodic_y``) there are no side walls to keep out and the
    window spans the whole width.
    """
    g = geometry
    x = tuple(float(v) for v in g.paper_x([1.0, 3.0]))
    if g.periodic_y:
        return x, (float(g.domain_lower[1]), float(g.domain_upper[1]))
    y = (
        max(float(g.paper_y(-0.3)), float(g.domain_lower[1])),
        min(float(g.paper_y(0.3)), float(g.domain_upper[1])),
    )
    return x, y


def surface_layer(position, x_range, y_range, tile, depth, period_y=None):
    """Bodies in the surface layer of a window (module docstring).

    Parameters
    ----------
    position : ndarray, shape (N, 3)
        Body centres, m (the selection is by centre height only, whatever a body's size).
    x_range, y_range : (float, float)
        Window, m.
    tile : float
        Nominal tile side, m (``d_max``); the counts are rounded to fill the window.
    depth : float
        Layer depth below each tile's highest (detrended) centre, m (``d_max``).
    period_y : (float, float), optional
        ``(y0, L)`` of a periodic y direction: centres are wrapped into it first.

    Returns
    -------
    ndarray of int
        Bodies in the layer, ascending.
    """
    p = np.asarray(position, dtype=np.float64).reshape(-1, 3)
    y = p[:, 1]
    if period_y is not None:
        y = period_y[0] + np.mod(y - period_y[0], period_y[1])
    (x0, x1), (y0, y1) = x_range, y_range
    inside = np.flatnonzero((p[:, 0] >= x0) & (p[:, 0] < x1) & (y >= y0) & (y < y1))
    if inside.size == 0:
        return inside
    nx = max(1, int(round((x1 - x0) / tile)))
    ny = max(1, int(round((y1 - y0) / tile)))
    ix = np.minimum(((p[inside, 0] - x0) / (x1 - x0) * nx).astype(np.int64), nx - 1)
    iy = np.minimum(((y[inside] - y0) / (y1 - y0) * ny).astype(np.int64), ny - 1)
    t = ix * ny + iy
    x, z = p[inside, 0], p[inside, 2]
    top = np.full(nx * ny, -np.inf)
    np.maximum.at(top, t, z)
    has = np.isfinite(top)
    tile_x = x0 + (np.arange(nx * ny) // ny + 0.5) * (x1 - x0) / nx
    slope = 0.0
    if np.unique(tile_x[has]).size >= 2:
        slope = float(np.polyfit(tile_x[has], top[has], 1)[0])
    zr = z - slope * x
    top = np.full(nx * ny, -np.inf)
    np.maximum.at(top, t, zr)
    return np.sort(inside[zr >= top[t] - depth])


def exposed_bodies(spheres, x_range, y_range, spacing):
    """Bodies seen from above on a ray grid over a window.

    Parameters
    ----------
    spheres : MemberSpheres
    x_range, y_range : (float, float)
        Window, m.
    spacing : float
        Ray spacing, m.

    Returns
    -------
    bodies : ndarray of int
        Distinct bodies hit by at least one ray, ascending.
    hits : ndarray of int, shape (n_rays,)
        Body hit by each ray (-1: none), rays in x-major order.
    """
    _, _, hits, _ = ray_tops(spheres, x_range, y_range, spacing)
    return np.unique(hits[hits >= 0]), hits


def ray_tops(spheres, x_range, y_range, spacing):
    """Vertical rays from above on a square grid: what each ray hits first, and how high.

    Parameters
    ----------
    spheres : MemberSpheres
    x_range, y_range : (float, float)
        Window, m; rays at ``x_range[0] + (i + 1/2) spacing`` (likewise in y) inside it.
    spacing : float
        Ray spacing, m.

    Returns
    -------
    xs : ndarray, shape (NX,)
        Ray x, m.
    ys : ndarray, shape (NY,)
        Ray y, m.
    hits : ndarray of int, shape (NX * NY,)
        Body hit by each ray (-1: none), rays in x-major order.
    tops : ndarray, shape (NX * NY,)
        Height of the hit, ``z_c + sqrt(r^2 - rho^2)`` of the highest member sphere on the
        ray, m (NaN: none).
    """
    xs = np.arange(x_range[0] + 0.5 * spacing, x_range[1], spacing)
    ys = np.arange(y_range[0] + 0.5 * spacing, y_range[1], spacing)
    nx, ny = xs.size, ys.size
    hits = np.full(nx * ny, -1, dtype=np.int64)
    tops = np.full(nx * ny, np.nan)
    if nx == 0 or ny == 0:
        return xs, ys, hits, tops
    c, r = spheres.centres, spheres.radii
    sel = np.flatnonzero(
        (c[:, 0] + r > x_range[0])
        & (c[:, 0] - r < x_range[1])
        & (c[:, 1] + r > y_range[0])
        & (c[:, 1] - r < y_range[1])
    )
    if not sel.size:
        return xs, ys, hits, tops
    c, r, body = c[sel], r[sel], spheres.body[sel]
    i0 = np.clip(np.ceil((c[:, 0] - r - xs[0]) / spacing).astype(np.int64), 0, nx)
    i1 = np.clip(np.floor((c[:, 0] + r - xs[0]) / spacing).astype(np.int64), -1, nx - 1)
    j0 = np.clip(np.ceil((c[:, 1] - r - ys[0]) / spacing).astype(np.int64), 0, ny)
    j1 = np.clip(np.floor((c[:, 1] + r - ys[0]) / spacing).astype(np.int64), -1, ny - 1)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    n = ni * nj
    s = np.repeat(np.arange(sel.size), n)
    k = np.arange(s.size) - (np.cumsum(n) - n)[s]
    ix = i0[s] + k // np.maximum(nj[s], 1)
    iy = j0[s] + k % np.maximum(nj[s], 1)
    rho2 = (xs[ix] - c[s, 0]) ** 2 + (ys[iy] - c[s, 1]) ** 2
    ok = rho2 <= r[s] ** 2
    s, ix, iy = s[ok], ix[ok], iy[ok]
    if s.size == 0:
        return xs, ys, hits, tops
    top = c[s, 2] + np.sqrt(r[s] ** 2 - rho2[ok])
    ray = ix * ny + iy
    order = np.lexsort((top, ray))
    ray_sorted = ray[order]
    last = np.flatnonzero(np.r_[ray_sorted[1:] != ray_sorted[:-1], True])
    hits[ray_sorted[last]] = body[s[order[last]]]
    tops[ray_sorted[last]] = top[order[last]]
    return xs, ys, hits, tops


@dataclass(frozen=True)
class TravelStatistics:
    """dz/dx of a tracked group at each frame and its time mean, with standard errors.

    Attributes
    ----------
    ratio : ndarray, shape (T,)
        ``mean(dz) / mean(dx)`` at each frame (NaN for an empty group or while
        ``|mean(dx)| < 0.01 D``).
    se : ndarray, shape (T,)
        Its standard error over the grains (module docstring; NaN below two grains).
    mean : float
        Mean of ``ratio`` over the frames selected for it that have one (NaN: none).
    mean_se : float
        Standard error of ``mean``, frames not taken as independent (module docstring).
    n : int
        Grains in the group.
    """

    ratio: np.ndarray
    se: np.ndarray
    mean: float
    mean_se: float
    n: int


@dataclass(frozen=True)
class TrackedGroup:
    """Bodies of one size class tracked from the gate removal.

    Attributes
    ----------
    diameter : float
        Class diameter, m.
    bodies : ndarray of int
        Tracked bodies.
    """

    diameter: float
    bodies: np.ndarray

    def travel(self, start_position, positions, during=None):
        """dz/dx of the group at each frame, its time mean and their standard errors.

        Parameters
        ----------
        start_position : ndarray, shape (N, 3)
            Positions of all bodies at the gate removal, m.
        positions : ndarray, shape (T, n, 3)
            Positions of the group's bodies (in ``bodies`` order), m.
        during : ndarray of bool, shape (T,), optional
            Frames of the time mean (default: all).

        Returns
        -------
        TravelStatistics
        """
        positions = np.asarray(positions, dtype=np.float64)
        t, n = positions.shape[0], self.bodies.size
        nan = np.full(t, np.nan)
        if n == 0:
            return TravelStatistics(nan, nan.copy(), float("nan"), float("nan"), 0)
        d = positions - np.asarray(start_position, dtype=np.float64)[None, self.bodies, :]
        dx, dz = d[..., 0], d[..., 2]  # (T, n), m
        sx, sz = dx.sum(axis=1), dz.sum(axis=1)
        ok = np.abs(sx) >= 0.01 * self.diameter * n
        den = np.where(ok, sx, 1.0)
        ratio = np.where(ok, sz / den, np.nan)
        # each grain's share of the ratio's deviation (they sum to zero at each frame)
        psi = (dz - np.where(ok, ratio, 0.0)[:, None] * dx) / den[:, None]
        c = n / (n - 1) if n > 1 else np.nan
        se = np.where(ok, np.sqrt(c * np.sum(psi**2, axis=1)), np.nan)
        use = ok if during is None else ok & np.asarray(during, dtype=bool)
        if not use.any():
            return TravelStatistics(ratio, se, float("nan"), float("nan"), n)
        mean = float(np.mean(ratio[use]))
        mean_se = float(np.sqrt(c * np.sum(psi[use].mean(axis=0) ** 2)))
        return TravelStatistics(ratio, se, mean, mean_se, n)


def tracking_window(geometry, growth=1.0):
    """The paper's tracking window grown by ``growth`` (module docstring), m.

    Parameters
    ----------
    geometry : ChannelGeometry
    growth : float
        ``s``: 1 gives the paper's x and z ranges, 5 the whole block.

    Returns
    -------
    dict
        ``x``, ``y``, ``z`` ranges (lo, hi), m; ``z`` is open above (hi = inf); ``y`` is the
        channel's whole width.
    """
    g = geometry
    half = min(0.2 * float(growth), 1.0)  # paper m
    depth = min(0.4 * float(growth), 2.0)  # paper m
    return {
        "x": (float(g.paper_x(1.0 - half)), float(g.paper_x(1.0 + half))),
        "y": (float(g.domain_lower[1]), float(g.domain_upper[1])),
        "z": (float(g.paper_z(2.0 - depth)), float("inf")),
    }


def tracking_groups(geometry, diameter, start_position, min_group=MIN_GROUP):
    """The smallest- and largest-class bodies starting in the tracking window.

    The window is the paper's, across the whole width, grown by the first factor of
    :data:`TRACK_GROWTH` whose two groups both hold ``min_group`` grains or more (the whole
    block when none does); module docstring.

    Parameters
    ----------
    geometry : ChannelGeometry
    diameter : ndarray, shape (N,)
        m.
    start_position : ndarray, shape (N, 3)
        Positions at the gate removal, m.
    min_group : int
        Fewest grains wanted in each group.

    Returns
    -------
    small, large : TrackedGroup
    window : dict
        The window's ``x``, ``y``, ``z`` ranges (m; z open above), its ``growth`` factor and
        the ``block_fraction`` of the block's length x height it covers.
    """
    g = geometry
    p = np.asarray(start_position, dtype=np.float64)
    k = g.class_of(diameter)
    block = np.arange(p.shape[0]) >= g.n_bed_bodies
    ends = (0, g.classes.size - 1)
    for s in TRACK_GROWTH:
        win = tracking_window(g, s)
        inside = block.copy()
        for axis, key in enumerate("xyz"):
            inside &= (p[:, axis] >= win[key][0]) & (p[:, axis] <= win[key][1])
        groups = [np.flatnonzero(inside & (k == ci)) for ci in ends]
        if min(b.size for b in groups) >= min_group:
            break
    win["growth"] = float(s)
    win["block_fraction"] = min(0.2 * s, 1.0) ** 2
    small = TrackedGroup(float(g.classes[ends[0]]), groups[0])
    large = TrackedGroup(float(g.classes[ends[1]]), groups[1])
    return small, large, win


def travel_ratio(group, start_position, positions):
    """mean(dz) / mean(dx) of a tracked group at each frame.

    Parameters
    ----------
    group : TrackedGroup
    start_position : ndarray, shape (N, 3)
        m.
    positions : ndarray, shape (T, n, 3)
        Positions of the group's bodies (in ``group.bodies`` order), m.

    Returns
    -------
    ndarray, shape (T,)
        NaN for an empty group or while mean(dx) < 0.01 D.
    """
    return group.travel(start_position, positions).ratio

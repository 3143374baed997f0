"""Free surface of the pile, angle of repose, runout tip and time to rest.

Definitions (chosen before looking at any result, the same for every run; the paper gives
none of them beyond "in the centre of the channel"):

* Surface profile ``z_s(x)``: vertical rays from above on a square grid of spacing
  ``d_min / 4`` over the centre strip ``|y - y_c| <= max(0.1 W, d_max)`` (W the channel width;
  the whole width in a periodic slice, which has no walls) stop at the first grain they meet
  (:func:`postprocess.sorting.ray_tops`); ``z_s`` is the mean height of the hits in x-bins
  ``d_max / 2`` wide, NaN where fewer than half of a bin's rays meet a grain (beyond the toe).
  The mean of the seen surface, rather than the highest grain top per bin (the definition
  before issue 12), because the maximum follows the largest grains' tops and is noisier; rays
  that meet no grain (the open channels of a lattice, the bare floor) do not pull it down.
* Angle of repose: ordinary least squares ``z_s = a + b x`` over the slope part, with
  ``tan(phi) = -b`` (the slope falls towards +x) and its standard error
  ``sqrt(SSR / (n - 2) / Sxx)`` (it treats the bins as independent, which they are not over
  a grain size, and it is not the run-to-run spread). Fitting range: with the pile height
  ``H = max z_s - base`` (base = the floor, or a movable bed's top), the part between 80 % and
  20 % of ``H``. It is first taken as the bins from the crest (the last bin with
  ``z_s >= base + 0.8 H``) downstream while ``z_s >= base + 0.2 H``; then, until it no longer
  changes, as every bin whose centre lies between the x where the fitted line crosses the 80 %
  and the 20 % heights. Choosing the bins by x rather than by their own heights removes the
  bias of selecting on the noisy variable (a bin that happens to lie high near the top, or low
  near the toe, was left out, which flattened the fit).
* Analysis-choice spread of tan(phi): the same fit over the family of windows
  ``FIT_WINDOWS`` = every (lower, upper) pair of {10, 20, 30} % x {70, 80, 90} % of ``H``;
  the report gives its range beside the 20-80 % value.
* Calibration (tests/postprocess/test_calibration.py): piles of polydisperse spheres of the
  quick scenes' mix placed under a plane of known slope (0.4 and 0.6), 6.5 and 7.7 d_max high,
  across a 1.2 m periodic width, give tan(phi) within 0.01. Over 8 placements of such a pile
  the realisation spread (standard deviation) is about 0.005 at 1.2 m width and 0.006-0.009 at
  the quick slice's 0.3 m; the previous estimator (highest top per d_max bin, 0.24 m strip,
  bins chosen by height) spread 0.007-0.015 with errors up to 0.03.
* Runout tip: the front ``max(x + r)`` of the largest contact-connected cluster
  (:mod:`postprocess.clusters`, sized by volume, across the periodic y boundary of a periodic
  slice) — not the farthest stray particle.
* Time to rest: the bodies of the largest cluster of the last frame are followed back in time;
  their translational kinetic energy ``E = sum m v^2 / 2`` is at rest when
  ``E < E_rest = M v_rest^2 / 2`` with ``v_rest = 0.01 sqrt(g d_m)`` (1 % of the
  grain-scale velocity; 8.3 mm/s for d_m = 70 mm), ``M`` the cluster mass. The time to rest
  is the first output time from which ``E`` stays below ``E_rest`` to the end, minus the gate
  removal time; NaN if the run ends before that (then the runout is a lower bound). (Rotational
  energy is left out: the file holds no inertia tensors.)
"""

from dataclasses import dataclass

import numpy as np

from dem.rest import rest_threshold as _rest_threshold
from postprocess.clusters import default_gap, largest_cluster, periodic_images
from postprocess.runfile import MemberSpheres
from postprocess.sorting import ray_tops

__all__ = [
    "FIT_WINDOWS",
    "SurfaceProfile",
    "ReposeFit",
    "surface_profile",
    "fit_repose",
    "repose_window_family",
    "cluster_front",
    "rest_threshold",
    "time_to_rest",
]

# (lower, upper) fractions of the pile height: the stated family of fit windows
FIT_WINDOWS = tuple((lo, hi) for lo in (0.1, 0.2, 0.3) for hi in (0.7, 0.8, 0.9))


@dataclass(frozen=True)
class SurfaceProfile:
    """Free surface of the pile along x.

    Attributes
    ----------
    x_edges : ndarray, shape (NX + 1,)
        m.
    z : ndarray, shape (NX,)
        Surface height per bin, m (NaN: no grain).
    y_range : (float, float)
        Centre strip, m.
    """

    x_edges: np.ndarray
    z: np.ndarray
    y_range: tuple

    @property
    def x(self):
        """Bin centres, m, shape (NX,)."""
        return 0.5 * (self.x_edges[1:] + self.x_edges[:-1])


@dataclass(frozen=True)
class ReposeFit:
    """Linear fit of the slope part of a surface profile.

    Attributes
    ----------
    tan_phi, tan_phi_se : float
        Slope magnitude and its standard error.
    intercept : float
        m (z at x = 0 of the fitted line).
    x_range, z_range : (float, float)
        Fitted bin centres and the 20 %/80 % heights, m.
    n_points : int
    """

    tan_phi: float
    tan_phi_se: float
    intercept: float
    x_range: tuple
    z_range: tuple
    n_points: int

    @property
    def angle_deg(self):
        """Angle of repose, degrees."""
        return float(np.degrees(np.arctan(self.tan_phi)))


def centre_strip(geometry):
    """The strip (y0, y1) of the surface profile, m: the centre strip, or a periodic width."""
    g = geometry
    if g.periodic_y:
        return float(g.domain_lower[1]), float(g.domain_upper[1])
    half = max(0.1 * g.channel_width, float(np.max(g.classes)))
    return (
        max(g.centre_y - half, float(g.domain_lower[1])),
        min(g.centre_y + half, float(g.domain_upper[1])),
    )


def surface_profile(spheres, geometry, x_edges=None, spacing=None):
    """Mean height of the surface seen from above, per x-bin, in the centre strip.

    Parameters
    ----------
    spheres : MemberSpheres
    geometry : ChannelGeometry
    x_edges : ndarray, shape (NX + 1,), optional
        Bin edges, m; default: ``d_max / 2`` wide over the domain length.
    spacing : float, optional
        Ray spacing, m (default ``d_min / 4``).

    Returns
    -------
    SurfaceProfile
        ``z`` per bin, m: the mean over the bin's rays that meet a grain of the first grain's
        top; NaN where fewer than half of the bin's rays meet one.
    """
    g = geometry
    if x_edges is None:
        w = 0.5 * float(np.max(g.classes))
        n = max(1, int(np.ceil((g.domain_upper[0] - g.domain_lower[0]) / w - 1e-9)))
        x_edges = g.domain_lower[0] + w * np.arange(n + 1)
    x_edges = np.asarray(x_edges, dtype=np.float64)
    spacing = 0.25 * float(np.min(g.classes)) if spacing is None else float(spacing)
    yr = centre_strip(g)
    if g.periodic_y and spheres.radii.size:
        reach = float(np.max(spheres.radii))
        c, src = periodic_images(spheres.centres, yr[0], yr[1] - yr[0], reach)
        spheres = MemberSpheres(c, spheres.radii[src], spheres.body[src])
    xs, ys, hits, tops = ray_tops(spheres, (x_edges[0], x_edges[-1]), yr, spacing)
    nb = x_edges.size - 1
    z = np.full(nb, np.nan)
    if xs.size and ys.size:
        ix = np.searchsorted(x_edges, xs, side="right") - 1
        ix = np.repeat(np.clip(ix, 0, nb - 1), ys.size)
        hit = hits >= 0
        n_rays = np.bincount(ix, minlength=nb)
        n_hit = np.bincount(ix[hit], minlength=nb)
        total = np.bincount(ix[hit], weights=tops[hit], minlength=nb)
        ok = (n_hit > 0) & (2 * n_hit >= n_rays)
        z[ok] = total[ok] / n_hit[ok]
    return SurfaceProfile(x_edges, z, yr)


def _ols(xs, zs):
    """Intercept, slope and the slope's standard error of z = a + b x."""
    xm = xs.mean()
    sxx = float(np.sum((xs - xm) ** 2))
    b = float(np.sum((xs - xm) * (zs - zs.mean())) / sxx)
    a = float(zs.mean() - b * xm)
    ssr = float(np.sum((zs - a - b * xs) ** 2))
    return a, b, float(np.sqrt(ssr / (xs.size - 2) / sxx))


def fit_repose(profile, floor_z, lo_frac=0.2, hi_frac=0.8, max_iter=10):
    """Fit the slope between ``hi_frac`` and ``lo_frac`` of the pile height (module rule).

    Parameters
    ----------
    profile : SurfaceProfile
    floor_z : float
        Base of the pile heights (the floor, or a movable bed's top), m.
    lo_frac, hi_frac : float, optional
    max_iter : int, optional
        Most refits of the x-window (it normally settles in two or three).

    Returns
    -------
    ReposeFit
        All-NaN values (n_points < 3) when there is no slope to fit.
    """
    x, z = profile.x, profile.z
    nan = ReposeFit(np.nan, np.nan, np.nan, (np.nan, np.nan), (np.nan, np.nan), 0)
    finite = np.isfinite(z)
    if not np.any(finite):
        return nan
    h = float(np.nanmax(z)) - floor_z
    z_hi, z_lo = floor_z + hi_frac * h, floor_z + lo_frac * h
    crest = np.flatnonzero(np.nan_to_num(z, nan=-np.inf) >= z_hi).max()
    take = []
    for i in range(crest + 1, z.size):
        if not finite[i]:
            continue
        if z[i] < z_lo:
            break
        if z[i] <= z_hi:
            take.append(i)
    take = np.asarray(take, dtype=np.int64)
    for _ in range(max_iter):
        if take.size < 3:
            return ReposeFit(np.nan, np.nan, np.nan, (np.nan, np.nan), (z_lo, z_hi), take.size)
        a, b, _ = _ols(x[take], z[take])
        if not b < 0.0:
            break
        x_top, x_toe = (z_hi - a) / b, (z_lo - a) / b
        new = np.flatnonzero(finite & (x >= x_top) & (x <= x_toe))
        if np.array_equal(new, take):
            break
        take = new
    if take.size < 3:
        return ReposeFit(np.nan, np.nan, np.nan, (np.nan, np.nan), (z_lo, z_hi), take.size)
    xs, zs = x[take], z[take]
    a, b, se = _ols(xs, zs)
    return ReposeFit(-b, se, a, (float(xs[0]), float(xs[-1])), (z_lo, z_hi), int(take.size))


def repose_window_family(profile, floor_z, windows=FIT_WINDOWS):
    """tan(phi) over a family of fit windows (the metric's analysis-choice spread).

    Parameters
    ----------
    profile : SurfaceProfile
    floor_z : float
        m.
    windows : sequence of (float, float), optional
        (lower, upper) fractions of the pile height (default :data:`FIT_WINDOWS`).

    Returns
    -------
    ndarray, shape (len(windows),)
        tan(phi) of each window (NaN where a window has fewer than 3 bins).
    """
    return np.array([fit_repose(profile, floor_z, lo, hi).tan_phi for lo, hi in windows])


def cluster_front(spheres, n_bodies, body_volume, gap=None, candidates=None, period_y=None):
    """Front of the largest contact-connected cluster.

    Parameters
    ----------
    spheres : MemberSpheres
    n_bodies : int
    body_volume : ndarray, shape (N,)
        m^3 (clusters are sized by volume).
    gap : float, optional
        Contact gap, m (default :func:`postprocess.clusters.default_gap` of the diameters).
    candidates : ndarray of bool, shape (N,), optional
        Bodies that may form the cluster (default: all); the others are left out of the
        contact graph (a movable bed's bodies, so the front is the failed block's).
    period_y : (float, float), optional
        ``(y0, L)`` of a periodic y direction: contacts across it count
        (:func:`postprocess.clusters.body_clusters`).

    Returns
    -------
    front : float
        ``max(x + r)`` over the cluster's spheres, m.
    members : ndarray of bool, shape (N,)
    """
    if gap is None:
        gap = default_gap(np.cbrt(6.0 * body_volume / np.pi))
    if candidates is not None:
        keep = np.asarray(candidates, dtype=bool)[spheres.body]
        spheres = MemberSpheres(spheres.centres[keep], spheres.radii[keep], spheres.body[keep])
        body_volume = np.where(candidates, body_volume, 0.0)
    members = largest_cluster(spheres, n_bodies, gap, body_volume, period_y)
    s = members[spheres.body]
    return float(np.max(spheres.centres[s, 0] + spheres.radii[s])), members


def rest_threshold(mass, d_m, g=9.81):
    """Rest velocity (m/s) and kinetic energy (J) for bodies of total mass ``sum(mass)``
    (:mod:`dem.rest`: the definition the run drivers use too)."""
    return _rest_threshold(mass, d_m, g)


def time_to_rest(times, kinetic_energy, threshold, t0=0.0):
    """First time from which the kinetic energy stays below ``threshold``, minus ``t0``.

    Parameters
    ----------
    times : ndarray, shape (T,)
        s.
    kinetic_energy : ndarray, shape (T,)
        J.
    threshold : float
        J.
    t0 : float, optional
        Start (gate removal), s.

    Returns
    -------
    float
        s; NaN when the energy is above the threshold at the last frame.
    """
    times = np.asarray(times, dtype=np.float64)
    e = np.asarray(kinetic_energy, dtype=np.float64)
    above = np.flatnonzero((e >= threshold) & (times >= t0))
    if e.size == 0 or e[-1] >= threshold:
        return float("nan")
    first = 0 if above.size == 0 else above[-1] + 1
    first = max(first, int(np.searchsorted(times, t0, side="left")))
    return float(times[first] - t0)

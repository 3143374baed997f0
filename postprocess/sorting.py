"""Vertical sorting: surface size distribution, mean diameter d_m, and dz/dx of tracked groups.

Surface grains. The slope surface is seen from above, as in the paper's photographs
(Figure 6): vertical rays on a square grid of spacing ``d_min / 4`` over the window hit the
member sphere whose top ``z_c + sqrt(r^2 - rho^2)`` is highest there; every body hit by at
least one ray is a surface grain. Window: the paper's 1 m < x < 3 m (scaled with the block
length, measured from its back face) and, across, the paper's 0.6 m centre strip (scaled),
which keeps the side walls out.

Mean diameter. ``d_m = sum_i p_i D_i`` with ``p_i`` the *volume* (mass) fraction of class
``D_i`` — the usual river-engineering mean diameter. Check on the paper's five classes 40, 50,
70, 90, 120 mm in equal volumes: volume-weighted arithmetic mean 74.0 mm, volume-weighted
geometric mean 68.5 mm, number-weighted mean 49.9 mm, Sauter mean 63.5 mm; no mean gives
exactly 70 mm, only the class median D50 does (the class where the cumulative volume passes
50 %), which cannot produce the paper's 81 mm or 75 mm. So the paper's Figure 2 mix was not an
equal-volume one; we keep the volume-weighted arithmetic mean for d_m, report the geometric
mean ``d_g = exp(sum p_i ln D_i)`` beside it, and compare surface against initial values of
the same run (their ratio is what the paper's 81/70 and 75/70 express). Surface grains enter
with their volumes (a sieve analysis of the surface grains).

Tracked groups (Figure 8). The bodies of the smallest and of the largest class (the paper's
D = 40 mm and D = 120 mm) whose centres lie, at the gate removal, in the paper's window
x = 0.8-1.2 m, y = -0.3-0.3 m, z = 1.6-2.0 m (scaled with the block: x from its back face,
y from the centre line, z from the floor). For each output time the ratio of the group's mean
vertical to mean horizontal travel, ``mean(dz) / mean(dx)``, is reported (negative while the
grains go down; large grains moving "parallel to the bed" have the larger, closer-to-zero
value). It is NaN while the mean horizontal travel is below 1 % of the class diameter.
"""

from dataclasses import dataclass

import numpy as np

__all__ = [
    "mean_diameters",
    "class_volume_fractions",
    "exposed_bodies",
    "sorting_window",
    "TrackedGroup",
    "tracking_groups",
    "travel_ratio",
]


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
    """x and y ranges of the paper's 1 m < x < 3 m, |y| < 0.3 m window, scaled, m."""
    g = geometry
    x = tuple(float(v) for v in g.paper_x([1.0, 3.0]))
    y = (
        max(float(g.paper_y(-0.3)), float(g.domain_lower[1])),
        min(float(g.paper_y(0.3)), float(g.domain_upper[1])),
    )
    return x, y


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
    xs = np.arange(x_range[0] + 0.5 * spacing, x_range[1], spacing)
    ys = np.arange(y_range[0] + 0.5 * spacing, y_range[1], spacing)
    nx, ny = xs.size, ys.size
    hits = np.full(nx * ny, -1, dtype=np.int64)
    if nx == 0 or ny == 0:
        return np.empty(0, dtype=np.int64), hits
    c, r = spheres.centres, spheres.radii
    sel = np.flatnonzero(
        (c[:, 0] + r > x_range[0])
        & (c[:, 0] - r < x_range[1])
        & (c[:, 1] + r > y_range[0])
        & (c[:, 1] - r < y_range[1])
    )
    if not sel.size:
        return np.empty(0, dtype=np.int64), hits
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
    top = c[s, 2] + np.sqrt(r[s] ** 2 - rho2[ok])
    ray = ix * ny + iy
    order = np.lexsort((top, ray))
    ray_sorted = ray[order]
    last = np.flatnonzero(np.r_[ray_sorted[1:] != ray_sorted[:-1], True])
    hits[ray_sorted[last]] = body[s[order[last]]]
    return np.unique(hits[hits >= 0]), hits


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


def tracking_groups(geometry, diameter, start_position):
    """The smallest- and largest-class bodies starting in the paper's tracking window.

    Parameters
    ----------
    geometry : ChannelGeometry
    diameter : ndarray, shape (N,)
        m.
    start_position : ndarray, shape (N, 3)
        Positions at the gate removal, m.

    Returns
    -------
    small, large : TrackedGroup
    window : dict
        The window's x, y, z ranges, m.
    """
    g = geometry
    win = {
        "x": tuple(float(v) for v in g.paper_x([0.8, 1.2])),
        "y": tuple(float(v) for v in g.paper_y([-0.3, 0.3])),
        "z": tuple(float(v) for v in g.paper_z([1.6, 2.0])),
    }
    p = start_position
    inside = np.ones(p.shape[0], dtype=bool)
    for axis, key in enumerate("xyz"):
        inside &= (p[:, axis] >= win[key][0]) & (p[:, axis] <= win[key][1])
    k = g.class_of(diameter)
    out = []
    for ci in (0, g.classes.size - 1):
        out.append(TrackedGroup(float(g.classes[ci]), np.flatnonzero(inside & (k == ci))))
    return out[0], out[1], win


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
    t = positions.shape[0]
    if group.bodies.size == 0:
        return np.full(t, np.nan)
    d = positions - start_position[None, group.bodies, :]
    dx, dz = d[..., 0].mean(axis=1), d[..., 2].mean(axis=1)
    ok = np.abs(dx) >= 0.01 * group.diameter
    return np.where(ok, dz / np.where(ok, dx, 1.0), np.nan)

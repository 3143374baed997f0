"""Closed-form pieces of sphere volume inside boxes: slabs, circle-rectangle areas, box bins.

The solid volume of a sphere (centre ``c``, radius ``r``) inside a box
``[x0, x1] x [y0, y1] x [z0, z1]`` is the integral over z of the area of its horizontal circle
(radius ``rho(z) = sqrt(r^2 - (z - c_z)^2)``) inside the rectangle. Two cases:

* the circle's footprint lies inside the rectangle (most spheres of a column): the slab
  volume ``pi [r^2 (b - a) - ((b - c_z)^3 - (a - c_z)^3) / 3]`` is exact;
* the sphere is cut by a side of the box: the circle-rectangle area is exact (closed form,
  :func:`circle_rectangle_area`) and is integrated over z with ``n`` Gauss-Legendre nodes on
  the part of the slab the sphere spans. The area is smooth in z except where the circle
  touches a side or a corner of the rectangle (a kink of type ``(rho^2 - s^2)^{3/2}``), so the
  rule is not exact there; the measured error with the default 8 nodes, against 400 nodes, is
  below 1e-4 of the cut sphere's volume, per bin and summed over the sphere's bins
  (tests/postprocess/test_sphere_volume.py).

All functions are vectorised numpy on flat arrays; lengths in m, areas m^2, volumes m^3.
"""

import numpy as np

__all__ = ["slab_volume", "circle_rectangle_area", "volume_in_box_bins"]


def slab_volume(zc, r, z0, z1):
    """Volume of spheres between two horizontal planes (exact).

    Parameters
    ----------
    zc, r : ndarray, shape (M,)
        Sphere centre heights and radii, m.
    z0, z1 : ndarray or float, broadcastable to (M,)
        Lower and upper planes, m.

    Returns
    -------
    ndarray, shape (M,)
        m^3; zero where the slab misses the sphere.
    """
    a = np.clip(np.asarray(z0, dtype=np.float64) - zc, -r, r)
    b = np.clip(np.asarray(z1, dtype=np.float64) - zc, -r, r)
    b = np.maximum(a, b)
    return np.pi * (r * r * (b - a) - (b**3 - a**3) / 3.0)


def _strip_integral(u, rho):
    """G(u) = integral_0^u sqrt(rho^2 - t^2) dt for u clipped to [-rho, rho]."""
    safe = np.where(rho > 0.0, rho, 1.0)
    u = np.clip(u, -rho, rho)
    s = np.sqrt(np.maximum(rho * rho - u * u, 0.0))
    return np.where(rho > 0.0, 0.5 * (u * s + rho * rho * np.arcsin(np.clip(u / safe, -1, 1))), 0.0)


def _quadrant_area(X, Y, rho):
    """Area of the disc of radius rho at the origin inside {x <= X, y <= Y}."""
    xc = np.clip(X, -rho, rho)
    ay = np.abs(Y)
    half = np.sqrt(np.maximum(rho * rho - ay * ay, 0.0))  # |x| where the chord y = +-|Y| ends
    lo = -half
    hi = np.maximum(lo, np.minimum(xc, half))
    # integral over [lo, hi] of (s(x) - |Y|), the part of the chord beyond the line |y| = |Y|
    cut = (_strip_integral(hi, rho) - ay * hi) - (_strip_integral(lo, rho) - ay * lo)
    strip = 2.0 * (_strip_integral(xc, rho) - _strip_integral(-rho, rho))  # area with x <= X
    return np.where(Y >= 0.0, strip - cut, cut)


def circle_rectangle_area(cx, cy, rho, x0, x1, y0, y1):
    """Exact area of discs inside an axis-aligned rectangle.

    Parameters
    ----------
    cx, cy, rho : ndarray, shape (M,)
        Disc centres and radii, m.
    x0, x1, y0, y1 : float or ndarray broadcastable to (M,)
        Rectangle bounds, m (x0 <= x1, y0 <= y1).

    Returns
    -------
    ndarray, shape (M,)
        m^2.
    """
    ax0, ax1 = x0 - cx, x1 - cx
    ay0, ay1 = y0 - cy, y1 - cy
    area = (
        _quadrant_area(ax1, ay1, rho)
        - _quadrant_area(ax0, ay1, rho)
        - _quadrant_area(ax1, ay0, rho)
        + _quadrant_area(ax0, ay0, rho)
    )
    return np.maximum(area, 0.0)


def volume_in_box_bins(centres, radii, x_edges, y_range, z_edges, n_gauss=8):
    """Volume of spheres in the bins of a row of boxes, counting each sphere fully.

    Parameters
    ----------
    centres : ndarray, shape (M, 3)
        Sphere centres, m.
    radii : ndarray, shape (M,)
        Sphere radii, m.
    x_edges : ndarray, shape (NX + 1,)
        Ascending column edges along x, m.
    y_range : (float, float)
        The columns' extent across the channel, m.
    z_edges : ndarray, shape (NZ + 1,)
        Ascending bin edges in z, m.
    n_gauss : int, optional
        Gauss-Legendre nodes per (sphere, bin) for spheres cut by a column side.

    Returns
    -------
    ndarray, shape (NX, NZ)
        Solid volume in each (column, bin), m^3 (overlaps between spheres are counted twice;
        correct clumps with :mod:`postprocess.clump_overlap`).
    """
    x_edges = np.asarray(x_edges, dtype=np.float64)
    z_edges = np.asarray(z_edges, dtype=np.float64)
    nx, nz = x_edges.size - 1, z_edges.size - 1
    out = np.zeros((nx, nz))
    y0, y1 = float(y_range[0]), float(y_range[1])
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    keep = (
        (c[:, 0] + r > x_edges[0])
        & (c[:, 0] - r < x_edges[-1])
        & (c[:, 1] + r > y0)
        & (c[:, 1] - r < y1)
        & (c[:, 2] + r > z_edges[0])
        & (c[:, 2] - r < z_edges[-1])
    )
    c, r = c[keep], r[keep]
    if not r.size:
        return out
    # (sphere, column) pairs
    ix0 = np.clip(np.searchsorted(x_edges, c[:, 0] - r, side="right") - 1, 0, nx - 1)
    ix1 = np.clip(np.searchsorted(x_edges, c[:, 0] + r, side="left") - 1, 0, nx - 1)
    s, ix = _expand(ix0, ix1)
    # (sphere, column, bin) triples
    iz0 = np.clip(np.searchsorted(z_edges, c[s, 2] - r[s], side="right") - 1, 0, nz - 1)
    iz1 = np.clip(np.searchsorted(z_edges, c[s, 2] + r[s], side="left") - 1, 0, nz - 1)
    p, iz = _expand(iz0, iz1)
    s, ix = s[p], ix[p]
    cx, cy, cz, rr = c[s, 0], c[s, 1], c[s, 2], r[s]
    bx0, bx1 = x_edges[ix], x_edges[ix + 1]
    inside = (cx - rr >= bx0) & (cx + rr <= bx1) & (cy - rr >= y0) & (cy + rr <= y1)
    vol = np.zeros(s.size)
    vol[inside] = slab_volume(cz[inside], rr[inside], z_edges[iz[inside]], z_edges[iz[inside] + 1])
    cut = ~inside
    if np.any(cut):
        a = np.maximum(z_edges[iz[cut]], cz[cut] - rr[cut])
        b = np.minimum(z_edges[iz[cut] + 1], cz[cut] + rr[cut])
        b = np.maximum(a, b)
        nodes, weights = np.polynomial.legendre.leggauss(int(n_gauss))
        acc = np.zeros(a.size)
        for t, w in zip(nodes, weights, strict=True):
            z = 0.5 * (a + b) + 0.5 * (b - a) * t
            rho = np.sqrt(np.maximum(rr[cut] ** 2 - (z - cz[cut]) ** 2, 0.0))
            acc += w * circle_rectangle_area(cx[cut], cy[cut], rho, bx0[cut], bx1[cut], y0, y1)
        vol[cut] = 0.5 * (b - a) * acc
    np.add.at(out, (ix, iz), vol)
    return out


def _expand(first, last):
    """Pairs (item, k) for every k in [first[item], last[item]] (inclusive ranges)."""
    count = np.maximum(last - first + 1, 0)
    item = np.repeat(np.arange(first.size), count)
    start = np.cumsum(count) - count
    k = first[item] + (np.arange(item.size) - start[item])
    return item, k

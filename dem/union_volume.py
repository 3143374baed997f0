"""Numba kernels for the volume and moments of a union of overlapping spheres.

The union is integrated slice by slice along x. Each slice ``x = const`` cuts the spheres in
discs; the area and the first and second area moments of the *union* of those discs are exact
(Green's theorem along the uncovered circular arcs, closed-form trigonometric antiderivatives).
Along x the slice moments are integrated with Gauss-Legendre rules on panels whose ends are
the x positions where the slice topology changes: the poles of the spheres, the x-extremes of
visible sphere-sphere intersection circles and the visible triple points. Inside a panel the
integrand is analytic; a quadratic map at the panel ends (``x - x0 ~ t^2``) removes the
square-root behaviour there, and adaptive bisection takes care of singular points lying just
outside a panel, so the result converges to round-off. Overlaps are counted once by
construction.

Also here: a column kernel for the volume shared by the union and an ellipsoid (exact along z,
midpoint rule in x-y; used for shape-quality reports) and the smoothed objective the template
optimiser of :mod:`dem.shapes` minimises.

All lengths are in the caller's unit (metres, or fractions of the particle diameter).
"""

import math

import numpy as np

from dem.jit import kernel

TWO_PI = 2.0 * math.pi

# Moment slots of the 10-vector returned by ``union_moments``.
M_V, M_X, M_Y, M_Z, M_XX, M_YY, M_ZZ, M_XY, M_XZ, M_YZ = range(10)


@kernel
def _arc_antiderivative(a, b, rho, th, out, sign):
    """Add ``sign`` times the Green-theorem antiderivatives at angle ``th`` to ``out``.

    The circle is ``u = a + rho cos th``, ``v = b + rho sin th``. Slots of ``out`` (6,):
    area, int u, int v, int u^2, int v^2, int u v over the region left of the arc.
    """
    c = math.cos(th)
    s = math.sin(th)
    s2 = math.sin(2.0 * th)
    s4 = math.sin(4.0 * th)
    i_c = s
    i_s = -c
    i_cc = 0.5 * th + 0.5 * s * c
    i_ss = 0.5 * th - 0.5 * s * c
    i_ccc = s - s * s * s / 3.0
    i_sss = -c + c * c * c / 3.0
    i_cccc = 0.375 * th + 0.25 * s2 + s4 / 32.0
    i_ssss = 0.375 * th - 0.25 * s2 + s4 / 32.0
    i_sc = 0.5 * s * s
    i_scc = -c * c * c / 3.0
    i_sccc = -0.25 * c * c * c * c
    r2 = rho * rho
    r3 = r2 * rho
    out[0] += sign * rho * (a * i_c + rho * i_cc)
    out[1] += sign * 0.5 * rho * (a * a * i_c + 2.0 * a * rho * i_cc + r2 * i_ccc)
    out[2] += sign * 0.5 * rho * (b * b * i_s + 2.0 * b * rho * i_ss + r2 * i_sss)
    out[3] += (
        sign * rho * (a**3 * i_c + 3.0 * a * a * rho * i_cc + 3.0 * a * r2 * i_ccc + r3 * i_cccc)
    ) / 3.0
    out[4] += (
        sign * rho * (b**3 * i_s + 3.0 * b * b * rho * i_ss + 3.0 * b * r2 * i_sss + r3 * i_ssss)
    ) / 3.0
    out[5] += (
        sign
        * 0.5
        * rho
        * (
            a * a * b * i_c
            + a * a * rho * i_sc
            + 2.0 * a * b * rho * i_cc
            + 2.0 * a * r2 * i_scc
            + b * r2 * i_ccc
            + r3 * i_sccc
        )
    )


@kernel
def arc_moments(a, b, rho, th1, th2, out):
    """Add the Green-theorem contributions of one counter-clockwise circular arc.

    Parameters
    ----------
    a, b : float
        Circle centre (u, v).
    rho : float
        Circle radius.
    th1, th2 : float
        Arc start and end angle, rad, ``th1 <= th2``.
    out : ndarray, shape (6,)
        Accumulator: area, int u dA, int v dA, int u^2 dA, int v^2 dA, int u v dA.
    """
    _arc_antiderivative(a, b, rho, th2, out, 1.0)
    _arc_antiderivative(a, b, rho, th1, out, -1.0)


@kernel
def _sort_intervals(starts, ends, n):
    """Insertion-sort the first ``n`` intervals by start (in place)."""
    for i in range(1, n):
        s = starts[i]
        e = ends[i]
        j = i - 1
        while j >= 0 and starts[j] > s:
            starts[j + 1] = starts[j]
            ends[j + 1] = ends[j]
            j -= 1
        starts[j + 1] = s
        ends[j + 1] = e


@kernel
def disc_union_moments(cu, cv, rho, n, out, starts, ends):
    """Area and area moments of the union of ``n`` discs (exact).

    Parameters
    ----------
    cu, cv : ndarray, shape (>= n,)
        Disc centres.
    rho : ndarray, shape (>= n,)
        Disc radii (> 0).
    n : int
        Number of discs used.
    out : ndarray, shape (6,)
        Overwritten with area, int u, int v, int u^2, int v^2, int u v over the union.
    starts, ends : ndarray, shape (>= 2 n,)
        Scratch space for the covered angular intervals.
    """
    for q in range(6):
        out[q] = 0.0
    for i in range(n):
        ri = rho[i]
        m = 0
        covered = False
        for j in range(n):
            if j == i:
                continue
            rj = rho[j]
            du = cu[j] - cu[i]
            dv = cv[j] - cv[i]
            dist = math.sqrt(du * du + dv * dv)
            if dist >= ri + rj:
                continue
            if dist <= rj - ri:
                if rj > ri or j < i:
                    covered = True
                    break
                continue
            if dist <= ri - rj:
                continue
            cos_half = (ri * ri + dist * dist - rj * rj) / (2.0 * ri * dist)
            cos_half = min(1.0, max(-1.0, cos_half))
            half = math.acos(cos_half)
            phi = math.atan2(dv, du)
            s = phi - half
            s = s - TWO_PI * math.floor(s / TWO_PI)
            e = s + 2.0 * half
            if e > TWO_PI:
                starts[m] = s
                ends[m] = TWO_PI
                m += 1
                starts[m] = 0.0
                ends[m] = e - TWO_PI
                m += 1
            else:
                starts[m] = s
                ends[m] = e
                m += 1
        if covered:
            continue
        if m == 0:
            arc_moments(cu[i], cv[i], ri, 0.0, TWO_PI, out)
            continue
        _sort_intervals(starts, ends, m)
        reach = 0.0
        for q in range(m):
            if starts[q] > reach:
                arc_moments(cu[i], cv[i], ri, reach, starts[q], out)
            if ends[q] > reach:
                reach = ends[q]
        if reach < TWO_PI:
            arc_moments(cu[i], cv[i], ri, reach, TWO_PI, out)


@kernel
def _hidden(px, py, pz, cx, cy, cz, r, skip0, skip1, skip2, tol):
    """True when the point lies strictly inside a sphere other than the skipped ones."""
    for m in range(cx.shape[0]):
        if m == skip0 or m == skip1 or m == skip2:
            continue
        dx = px - cx[m]
        dy = py - cy[m]
        dz = pz - cz[m]
        if dx * dx + dy * dy + dz * dz < (r[m] - tol) ** 2:
            return True
    return False


@kernel
def slice_events(cx, cy, cz, r):
    """x positions where the topology of the union's slices can change.

    Parameters
    ----------
    cx, cy, cz : ndarray, shape (k,)
        Sphere centres.
    r : ndarray, shape (k,)
        Sphere radii (> 0).

    Returns
    -------
    ndarray, shape (n_events,)
        Sorted x positions: sphere poles, the x-extremes of the visible pairwise
        intersection circles, and the visible triple points (all within the union's x-range).
    """
    k = cx.shape[0]
    cap = 2 * k + 2 * k * k + k * k * k + 2
    ev = np.empty(cap)
    n = 0
    scale = 0.0
    for i in range(k):
        scale = max(scale, r[i])
    tol = 1e-12 * scale
    for i in range(k):
        ev[n] = cx[i] - r[i]
        ev[n + 1] = cx[i] + r[i]
        n += 2
    for i in range(k):
        for j in range(i + 1, k):
            ex = cx[j] - cx[i]
            ey = cy[j] - cy[i]
            ez = cz[j] - cz[i]
            d = math.sqrt(ex * ex + ey * ey + ez * ez)
            if d >= r[i] + r[j] or d <= abs(r[i] - r[j]):
                continue
            ex /= d
            ey /= d
            ez /= d
            t = (d * d + r[i] * r[i] - r[j] * r[j]) / (2.0 * d)
            rad = math.sqrt(max(r[i] * r[i] - t * t, 0.0))
            qx = cx[i] + t * ex
            qy = cy[i] + t * ey
            qz = cz[i] + t * ez
            # direction of +x projected onto the circle's plane
            px_ = 1.0 - ex * ex
            py_ = -ex * ey
            pz_ = -ex * ez
            pl = math.sqrt(max(px_ * px_ + py_ * py_ + pz_ * pz_, 0.0))
            if pl < 1e-14:
                # the circle lies in a plane x = const: the kink is at that plane
                ev[n] = qx
                n += 1
                continue
            for sgn in (-1.0, 1.0):
                wx = qx + sgn * rad * px_ / pl
                wy = qy + sgn * rad * py_ / pl
                wz = qz + sgn * rad * pz_ / pl
                if not _hidden(wx, wy, wz, cx, cy, cz, r, i, j, -1, tol):
                    ev[n] = wx
                    n += 1
    for i in range(k):
        for j in range(i + 1, k):
            for m in range(j + 1, k):
                # trilateration in the frame of the three centres
                e1x = cx[j] - cx[i]
                e1y = cy[j] - cy[i]
                e1z = cz[j] - cz[i]
                d = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
                if d == 0.0:
                    continue
                e1x /= d
                e1y /= d
                e1z /= d
                gx = cx[m] - cx[i]
                gy = cy[m] - cy[i]
                gz = cz[m] - cz[i]
                ii = e1x * gx + e1y * gy + e1z * gz
                e2x = gx - ii * e1x
                e2y = gy - ii * e1y
                e2z = gz - ii * e1z
                jn = math.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
                if jn < 1e-12 * scale:
                    continue
                e2x /= jn
                e2y /= jn
                e2z /= jn
                e3x = e1y * e2z - e1z * e2y
                e3y = e1z * e2x - e1x * e2z
                e3z = e1x * e2y - e1y * e2x
                xl = (r[i] * r[i] - r[j] * r[j] + d * d) / (2.0 * d)
                yl = (r[i] * r[i] - r[m] * r[m] + ii * ii + jn * jn) / (2.0 * jn) - ii / jn * xl
                z2 = r[i] * r[i] - xl * xl - yl * yl
                if z2 < 0.0:
                    continue
                zl = math.sqrt(z2)
                for sgn in (-1.0, 1.0):
                    wx = cx[i] + xl * e1x + yl * e2x + sgn * zl * e3x
                    wy = cy[i] + xl * e1y + yl * e2y + sgn * zl * e3y
                    wz = cz[i] + xl * e1z + yl * e2z + sgn * zl * e3z
                    if not _hidden(wx, wy, wz, cx, cy, cz, r, i, j, m, tol):
                        ev[n] = wx
                        n += 1
    out = np.sort(ev[:n])
    lo = out[0]
    hi = out[0]
    for i in range(k):
        lo = min(lo, cx[i] - r[i])
        hi = max(hi, cx[i] + r[i])
    keep = np.empty(n)
    nk = 0
    for q in range(n):
        x = min(max(out[q], lo), hi)
        if nk == 0 or x - keep[nk - 1] > 1e-13 * scale:
            keep[nk] = x
            nk += 1
    return keep[:nk].copy()


@kernel
def _panel_moments(cx, cy, cz, r, x0, x1, left_end, right_end, nodes, weights, ws, out):
    """Gauss integral of the slice moments over one panel [x0, x1] into ``out`` (10,).

    An end flagged as a slice event gets a quadratic map (``x - x0 ~ t^2``) that turns the
    square-root behaviour of the slice moments there into an analytic one.
    ``ws`` is scratch: rows 0-2 disc data (k,), rows 3-4 interval scratch (2 k + 2,), row 5
    the slice moments (6,).
    """
    k = cx.shape[0]
    length = x1 - x0
    for q in range(10):
        out[q] = 0.0
    for q in range(nodes.shape[0]):
        t = nodes[q]
        if left_end and right_end:
            x = x0 + length * t * t * (3.0 - 2.0 * t)
            w = weights[q] * length * 6.0 * t * (1.0 - t)
        elif left_end:
            x = x0 + length * t * t
            w = weights[q] * length * 2.0 * t
        elif right_end:
            x = x1 - length * (1.0 - t) * (1.0 - t)
            w = weights[q] * length * 2.0 * (1.0 - t)
        else:
            x = x0 + length * t
            w = weights[q] * length
        n = 0
        for i in range(k):
            dx = x - cx[i]
            h2 = r[i] * r[i] - dx * dx
            if h2 > 0.0:
                ws[0, n] = cy[i]
                ws[1, n] = cz[i]
                ws[2, n] = math.sqrt(h2)
                n += 1
        if n == 0:
            continue
        sl = ws[5]
        disc_union_moments(ws[0], ws[1], ws[2], n, sl, ws[3], ws[4])
        out[M_V] += w * sl[0]
        out[M_X] += w * x * sl[0]
        out[M_Y] += w * sl[1]
        out[M_Z] += w * sl[2]
        out[M_XX] += w * x * x * sl[0]
        out[M_YY] += w * sl[3]
        out[M_ZZ] += w * sl[4]
        out[M_XY] += w * x * sl[1]
        out[M_XZ] += w * x * sl[2]
        out[M_YZ] += w * sl[5]


@kernel
def union_moments(cx, cy, cz, r, nodes, weights, rel_tol=1e-13, max_depth=30):
    """Volume, first and second moments of the union of spheres.

    Every panel between two slice events is bisected adaptively until its volume and the
    trace of its second moments agree between the whole and its two halves to ``rel_tol``
    times the largest sphere's volume (times its radius squared): singular points just
    outside a panel, such as a pole a hair beyond an event, slow the Gauss rule down
    otherwise.

    Parameters
    ----------
    cx, cy, cz : ndarray, shape (k,)
        Sphere centres.
    r : ndarray, shape (k,)
        Sphere radii (> 0).
    nodes, weights : ndarray, shape (n,)
        Gauss-Legendre rule on [0, 1], used on every (sub-)panel.
    rel_tol : float, optional
        Acceptance tolerance of a bisection step, relative to the largest sphere's volume.
    max_depth : int, optional
        Deepest bisection level.

    Returns
    -------
    ndarray, shape (10,)
        ``[V, int x, int y, int z, int x^2, int y^2, int z^2, int xy, int xz, int yz]`` over
        the union (slots ``M_V`` ... ``M_YZ``).
    """
    k = cx.shape[0]
    ev = slice_events(cx, cy, cz, r)
    rmax = 0.0
    for i in range(k):
        rmax = max(rmax, r[i])
    tol = rel_tol * 4.0 / 3.0 * math.pi * rmax**3
    r2max = rmax * rmax
    res = np.zeros(10)
    ws = np.zeros((6, 2 * k + 6))
    cap = 2 * max_depth + 4
    st_a = np.empty(cap)
    st_b = np.empty(cap)
    st_l = np.empty(cap, dtype=np.bool_)
    st_r = np.empty(cap, dtype=np.bool_)
    st_d = np.empty(cap, dtype=np.int64)
    st_w = np.empty((cap, 10))
    left = np.empty(10)
    right = np.empty(10)
    for p in range(ev.shape[0] - 1):
        if ev[p + 1] <= ev[p]:
            continue
        top = 0
        st_a[0] = ev[p]
        st_b[0] = ev[p + 1]
        st_l[0] = True
        st_r[0] = True
        st_d[0] = 0
        _panel_moments(cx, cy, cz, r, ev[p], ev[p + 1], True, True, nodes, weights, ws, st_w[0])
        top = 1
        while top > 0:
            top -= 1
            a = st_a[top]
            b = st_b[top]
            le = st_l[top]
            re = st_r[top]
            depth = st_d[top]
            whole = st_w[top].copy()
            m = 0.5 * (a + b)
            _panel_moments(cx, cy, cz, r, a, m, le, False, nodes, weights, ws, left)
            _panel_moments(cx, cy, cz, r, m, b, False, re, nodes, weights, ws, right)
            d_vol = abs(left[M_V] + right[M_V] - whole[M_V])
            d_sec = abs(
                left[M_XX]
                + left[M_YY]
                + left[M_ZZ]
                + right[M_XX]
                + right[M_YY]
                + right[M_ZZ]
                - whole[M_XX]
                - whole[M_YY]
                - whole[M_ZZ]
            )
            if (d_vol <= tol and d_sec <= tol * r2max) or depth >= max_depth:
                for q in range(10):
                    res[q] += left[q] + right[q]
                continue
            st_a[top] = a
            st_b[top] = m
            st_l[top] = le
            st_r[top] = False
            st_d[top] = depth + 1
            st_w[top, :] = left
            top += 1
            st_a[top] = m
            st_b[top] = b
            st_l[top] = False
            st_r[top] = re
            st_d[top] = depth + 1
            st_w[top, :] = right
            top += 1
    return res


@kernel
def _chord_union(zl, zh, n, lo, hi):
    """Length of (union of the ``n`` intervals [zl, zh]) and of its part inside [lo, hi].

    Sorts ``zl``/``zh`` in place. Returns ``(union_length, length_inside)``.
    """
    _sort_intervals(zl, zh, n)
    total = 0.0
    inside = 0.0
    a = zl[0]
    b = zh[0]
    for q in range(1, n + 1):
        if q < n and zl[q] <= b:
            b = max(b, zh[q])
            continue
        total += b - a
        inside += max(0.0, min(b, hi) - max(a, lo))
        if q < n:
            a = zl[q]
            b = zh[q]
    return total, inside


@kernel
def union_ellipsoid_overlap(cx, cy, cz, r, sa, sb, sc, n_cols):
    """Union volume and the volume it shares with an origin-centred, axis-aligned ellipsoid.

    Exact along z in every (x, y) column (interval arithmetic on the chords); midpoint rule
    on an ``n_cols`` x ``n_cols`` grid of columns over the common bounding box.

    Parameters
    ----------
    cx, cy, cz : ndarray, shape (k,)
        Sphere centres.
    r : ndarray, shape (k,)
        Sphere radii.
    sa, sb, sc : float
        Ellipsoid semi-axes along x, y, z.
    n_cols : int
        Columns per side of the grid.

    Returns
    -------
    tuple of float
        ``(union_volume, shared_volume)``.
    """
    k = cx.shape[0]
    x0 = -sa
    x1 = sa
    y0 = -sb
    y1 = sb
    for i in range(k):
        x0 = min(x0, cx[i] - r[i])
        x1 = max(x1, cx[i] + r[i])
        y0 = min(y0, cy[i] - r[i])
        y1 = max(y1, cy[i] + r[i])
    hx = (x1 - x0) / n_cols
    hy = (y1 - y0) / n_cols
    zl = np.empty(k)
    zh = np.empty(k)
    vol = 0.0
    shared = 0.0
    for ix in range(n_cols):
        x = x0 + (ix + 0.5) * hx
        for iy in range(n_cols):
            y = y0 + (iy + 0.5) * hy
            n = 0
            for i in range(k):
                h2 = r[i] * r[i] - (x - cx[i]) ** 2 - (y - cy[i]) ** 2
                if h2 > 0.0:
                    h = math.sqrt(h2)
                    zl[n] = cz[i] - h
                    zh[n] = cz[i] + h
                    n += 1
            if n == 0:
                continue
            e2 = 1.0 - (x / sa) ** 2 - (y / sb) ** 2
            he = sc * math.sqrt(e2) if e2 > 0.0 else -1.0
            total, inside = _chord_union(zl, zh, n, -he, he)
            vol += total
            if he > 0.0:
                shared += inside
    return vol * hx * hy, shared * hx * hy


@kernel
def soft_shape_objective(
    cx, cy, cz, r, px, py, pz, ell, cell_vol, tau, ell_vol, vol_target, mu_vol, mu_prod, prod_ref
):
    """Smoothed shape objective of a sphere set against an ellipsoid, and its gradient.

    The union's indicator at sample point m is ``s_m = sigmoid(u_m / tau)`` with
    ``u_m = max_i (r_i - |p_m - c_i|)``. With the smoothed ellipsoid indicator ``e_m`` the
    objective is::

        J = sum_m w s_m (1 - 2 e_m) / V_e                       (symmetric difference / V_e,
                                                                 up to a constant)
            + mu_vol (V_s / V_t - 1)^2                          (volume, V_s = sum_m w s_m)
            + mu_prod (P_xy^2 + P_xz^2 + P_yz^2) / prod_ref^2   (products of inertia
                                                                 about the soft centroid)

    Parameters
    ----------
    cx, cy, cz, r : ndarray, shape (k,)
        Sphere centres and radii.
    px, py, pz : ndarray, shape (N,)
        Sample points (a regular grid; each stands for ``cell_vol``).
    ell : ndarray, shape (N,)
        Smoothed ellipsoid indicator at the points, in [0, 1].
    cell_vol, tau, ell_vol, vol_target, mu_vol, mu_prod, prod_ref : float
        Cell volume, smoothing length, ellipsoid volume, target volume, penalty weights and
        the reference magnitude of the products of inertia.

    Returns
    -------
    tuple
        ``(J, grad (k, 4) over (cx, cy, cz, r), soft_volume, soft_symdiff_term)``.
    """
    k = cx.shape[0]
    npt = px.shape[0]
    s_val = np.empty(npt)
    ds = np.empty(npt)
    arg = np.empty(npt, dtype=np.int64)
    dirx = np.empty(npt)
    diry = np.empty(npt)
    dirz = np.empty(npt)
    sv = 0.0
    ssd = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    sxy = 0.0
    sxz = 0.0
    syz = 0.0
    for m in range(npt):
        best = -1e300
        bi = 0
        bd = 1.0
        for i in range(k):
            # r_i - d_i can beat ``best`` only if d_i < r_i - best: test squared first
            lim = r[i] - best
            dx = px[m] - cx[i]
            dy = py[m] - cy[i]
            dz = pz[m] - cz[i]
            d2 = dx * dx + dy * dy + dz * dz
            if i > 0 and (lim <= 0.0 or d2 >= lim * lim):
                continue
            d = math.sqrt(d2)
            best = r[i] - d
            bi = i
            bd = d
        z = best / tau
        if z > 40.0:
            s = 1.0
        elif z < -40.0:
            s = 0.0
        else:
            s = 1.0 / (1.0 + math.exp(-z))
        s_val[m] = s
        ds[m] = s * (1.0 - s) / tau
        arg[m] = bi
        inv = 1.0 / bd if bd > 1e-300 else 0.0
        dirx[m] = (px[m] - cx[bi]) * inv
        diry[m] = (py[m] - cy[bi]) * inv
        dirz[m] = (pz[m] - cz[bi]) * inv
        sv += s
        ssd += s * (1.0 - 2.0 * ell[m])
        sx += s * px[m]
        sy += s * py[m]
        sz += s * pz[m]
        sxy += s * px[m] * py[m]
        sxz += s * px[m] * pz[m]
        syz += s * py[m] * pz[m]
    w = cell_vol
    vol = w * sv
    vol_safe = max(vol, 1e-300)
    Sx = w * sx
    Sy = w * sy
    Sz = w * sz
    pxy = w * sxy - Sx * Sy / vol_safe
    pxz = w * sxz - Sx * Sz / vol_safe
    pyz = w * syz - Sy * Sz / vol_safe
    rel = vol / vol_target - 1.0
    pr2 = prod_ref * prod_ref
    J = w * ssd / ell_vol + mu_vol * rel * rel + mu_prod * (pxy * pxy + pxz * pxz + pyz * pyz) / pr2
    gx = Sx / vol_safe
    gy = Sy / vol_safe
    gz = Sz / vol_safe
    c_vol = 2.0 * mu_vol * rel / vol_target
    c_p = 2.0 * mu_prod / pr2
    grad = np.zeros((k, 4))
    for m in range(npt):
        x = px[m]
        y = py[m]
        zz = pz[m]
        dpxy = x * y - x * gy - y * gx + gx * gy
        dpxz = x * zz - x * gz - zz * gx + gx * gz
        dpyz = y * zz - y * gz - zz * gy + gy * gz
        coef = (1.0 - 2.0 * ell[m]) / ell_vol + c_vol + c_p * (pxy * dpxy + pxz * dpxz + pyz * dpyz)
        g = w * coef * ds[m]
        i = arg[m]
        grad[i, 0] += g * dirx[m]
        grad[i, 1] += g * diry[m]
        grad[i, 2] += g * dirz[m]
        grad[i, 3] += g
    return J, grad, vol, w * ssd

"""The contact law (paper eqs. 13-18) and the loop over the neighbour pairs.

The law parameters come as one float64 array ``law`` (see
:meth:`dem.material.ContactMaterial.law_parameters`)::

    law[0] E*   effective modulus, Pa        law[3] mu    friction between particles
    law[1] s0   k_t / k_n                   law[4] mu_w  friction with walls
    law[2] h    dashpot coefficient          law[5] mu_r  rolling resistance (0 = off)

History per contact (``hist[p, :]``): the tangential spring displacement (3 components, m,
world frame) and, when rolling resistance is on, the rolling spring torque (3, N m). It is
rotated onto the current tangent plane each step and carried across neighbour-list rebuilds
by :mod:`dem.neighbours`. In gross sliding the spring is reset to the Coulomb limit
(``xi = F_t / k_t``) and the dashpot is not added, so the tangential force is exactly
``mu F_n`` while sliding. Unlike LIGGGHTS' default (which lets the dashpot pull),
a contact never pulls: the normal force (spring plus dashpot) is clipped at zero near the end
of a damped impact, where the dashpot would otherwise be tensile.
"""

import math

import numpy as np
from numba import prange

from dem.jit import kernel, parallel_kernel


@kernel
def advance_spring(sx, sy, sz, nx, ny, nz, tvx, tvy, tvz, dt):
    """Tangential spring of one contact, one step on: rotated onto the current tangent plane
    (its length kept), then stretched by the tangential relative velocity times dt.

    Returns
    -------
    tuple of float
        The new spring displacement (m), world frame.
    """
    sn = sx * nx + sy * ny + sz * nz
    if sn != 0.0:
        s_old2 = sx * sx + sy * sy + sz * sz
        sx -= sn * nx
        sy -= sn * ny
        sz -= sn * nz
        s_new2 = s_old2 - sn * sn
        if s_new2 > 0.0:
            scale = math.sqrt(s_old2 / s_new2)
            sx *= scale
            sy *= scale
            sz *= scale
    return sx + tvx * dt, sy + tvy * dt, sz + tvz * dt


@kernel
def contact_force(
    delta, nx, ny, nz, vx, vy, vz, wx, wy, wz, r_eff, m_eff, i_roll, mu, law, dt, hist, p
):
    """Force on body i of one contact, and its rolling torque.

    Parameters
    ----------
    delta : float
        Overlap, m (> 0).
    nx, ny, nz : float
        Unit normal from i towards j.
    vx, vy, vz : float
        Velocity of j relative to i at the contact point, m/s.
    wx, wy, wz : float
        Angular velocity of i relative to j, rad/s (for rolling resistance).
    r_eff, m_eff : float
        Reduced radius (m) and reduced mass (kg).
    i_roll : float
        Reduced moment of inertia for relative rolling, kg m^2 (rolling dashpot only).
    mu : float
        Coulomb coefficient for this contact.
    law : ndarray, shape (6,)
        Law parameters (module docstring).
    dt : float
        Time step, s.
    hist : ndarray, shape (P, 3) or (P, 6)
        Contact history, updated in place at row ``p``.
    p : int
        History row.

    Returns
    -------
    tuple of float
        (fx, fy, fz, mx, my, mz): force on i (N) and rolling torque on i (N m).
    """
    e_star = law[0]
    s0 = law[1]
    h = law[2]
    mu_r = law[5]
    sqrt_rd = math.sqrt(r_eff * delta)
    s_n = 2.0 * e_star * sqrt_rd
    c_n = 2.0 * h * math.sqrt(m_eff * s_n)
    k_t = s0 * s_n
    c_t = c_n * math.sqrt(s0)

    vn = vx * nx + vy * ny + vz * nz
    fn = 4.0 / 3.0 * e_star * sqrt_rd * delta - c_n * vn
    if fn < 0.0:
        fn = 0.0  # no tensile force without cohesion
    fn_pos = fn

    # tangential relative velocity
    tvx = vx - vn * nx
    tvy = vy - vn * ny
    tvz = vz - vn * nz
    # spring: project the old displacement on the tangent plane, keep its length
    sx = hist[p, 0]
    sy = hist[p, 1]
    sz = hist[p, 2]
    sx, sy, sz = advance_spring(sx, sy, sz, nx, ny, nz, tvx, tvy, tvz, dt)
    ftx = k_t * sx + c_t * tvx
    fty = k_t * sy + c_t * tvy
    ftz = k_t * sz + c_t * tvz
    ft = math.sqrt(ftx * ftx + fty * fty + ftz * ftz)
    ft_max = mu * fn_pos
    if ft > ft_max:
        # gross sliding: force at the Coulomb limit along the spring direction
        sl = math.sqrt(sx * sx + sy * sy + sz * sz)
        if sl > 0.0:
            ftx = ft_max * sx / sl
            fty = ft_max * sy / sl
            ftz = ft_max * sz / sl
        else:
            ftx = ft_max * ftx / ft
            fty = ft_max * fty / ft
            ftz = ft_max * ftz / ft
        sx = ftx / k_t
        sy = fty / k_t
        sz = ftz / k_t
    hist[p, 0] = sx
    hist[p, 1] = sy
    hist[p, 2] = sz

    mx = 0.0
    my = 0.0
    mz = 0.0
    if mu_r > 0.0 and hist.shape[1] >= 6:
        # elastic-plastic spring-dashpot rolling resistance (EPSD, Ai et al. 2011):
        # k_r = 2.25 S_n mu_r^2 R*^2, dashpot 2 eta_r sqrt(I_r k_r) with eta_r = 0.3 while
        # the spring is below its limit mu_r R* F_n
        wn = wx * nx + wy * ny + wz * nz
        rwx = wx - wn * nx
        rwy = wy - wn * ny
        rwz = wz - wn * nz
        k_r = 2.25 * s_n * mu_r * mu_r * r_eff * r_eff
        kx = hist[p, 3] - k_r * rwx * dt
        ky = hist[p, 4] - k_r * rwy * dt
        kz = hist[p, 5] - k_r * rwz * dt
        kn = kx * nx + ky * ny + kz * nz
        kx -= kn * nx
        ky -= kn * ny
        kz -= kn * nz
        k_abs = math.sqrt(kx * kx + ky * ky + kz * kz)
        m_max = mu_r * r_eff * fn_pos
        if k_abs > m_max:
            f = m_max / k_abs
            kx *= f
            ky *= f
            kz *= f
            mx = kx
            my = ky
            mz = kz
        else:
            c_r = 0.6 * math.sqrt(i_roll * k_r)
            mx = kx - c_r * rwx
            my = ky - c_r * rwy
            mz = kz - c_r * rwz
        hist[p, 3] = kx
        hist[p, 4] = ky
        hist[p, 5] = kz

    return (
        -fn * nx + ftx,
        -fn * ny + fty,
        -fn * nz + ftz,
        mx,
        my,
        mz,
    )


@kernel
def sliding_contact(delta, nx, ny, nz, vx, vy, vz, r_eff, m_eff, mu, law, dt, sx, sy, sz):
    """Force on body i of one contact without rolling resistance (``law[5] = 0``).

    The same law as :func:`contact_force` with its rolling branch left out, for the hot
    loops of scenes without rolling resistance; arguments as there, except that the
    tangential spring comes in and goes out as scalars.

    Parameters
    ----------
    sx, sy, sz : float
        Tangential spring displacement before the step, m (world frame).

    Returns
    -------
    tuple of float
        (fx, fy, fz, sx, sy, sz): force on i (N) and the updated spring (m).
    """
    e_star = law[0]
    s0 = law[1]
    sqrt_rd = math.sqrt(r_eff * delta)
    s_n = 2.0 * e_star * sqrt_rd
    c_n = 2.0 * law[2] * math.sqrt(m_eff * s_n)
    k_t = s0 * s_n
    c_t = c_n * math.sqrt(s0)

    vn = vx * nx + vy * ny + vz * nz
    fn = 4.0 / 3.0 * e_star * sqrt_rd * delta - c_n * vn
    if fn < 0.0:
        fn = 0.0  # no tensile force without cohesion
    tvx = vx - vn * nx
    tvy = vy - vn * ny
    tvz = vz - vn * nz
    sx, sy, sz = advance_spring(sx, sy, sz, nx, ny, nz, tvx, tvy, tvz, dt)
    ftx = k_t * sx + c_t * tvx
    fty = k_t * sy + c_t * tvy
    ftz = k_t * sz + c_t * tvz
    ft2 = ftx * ftx + fty * fty + ftz * ftz
    ft_max = mu * fn
    if ft2 > ft_max * ft_max:
        # gross sliding (the square test saves a root while sticking)
        sl = math.sqrt(sx * sx + sy * sy + sz * sz)
        if sl > 0.0:
            f = ft_max / sl
            ftx = f * sx
            fty = f * sy
            ftz = f * sz
        else:
            f = ft_max / math.sqrt(ft2)
            ftx *= f
            fty *= f
            ftz *= f
        inv_k = 1.0 / k_t
        sx = ftx * inv_k
        sy = fty * inv_k
        sz = ftz * inv_k
    return -fn * nx + ftx, -fn * ny + fty, -fn * nz + ftz, sx, sy, sz


def pair_chunks(row_start, n_chunks):
    """Split the spheres into contiguous ranges of about equal work for :func:`pair_forces`.

    Parameters
    ----------
    row_start : ndarray, shape (S + 1,), int64
        CSR row offsets of the half list.
    n_chunks : int
        Number of ranges (one per thread).

    Returns
    -------
    ndarray, shape (n_chunks + 1,), int64
        Range boundaries: chunk c is spheres ``chunks[c]:chunks[c + 1]``. The work of a sphere
        is taken as its listed pairs plus one.
    """
    n = row_start.shape[0] - 1
    work = row_start + np.arange(n + 1)
    chunks = np.searchsorted(work, np.linspace(0.0, float(work[-1]), n_chunks + 1))
    chunks = chunks.astype(np.int64)
    chunks[0] = 0
    chunks[-1] = n
    return np.maximum.accumulate(chunks)


@parallel_kernel
def pair_forces(
    row_start,
    neighbours,
    hist,
    sph_state,
    law,
    dt,
    period_y,
    chunks,
    loads,
    spill_loads,
    spill_top,
):
    """Forces of all sphere-sphere contacts, one thread per contiguous range of spheres.

    Chunk c (spheres ``chunks[c]:chunks[c + 1]``) adds the loads of its spheres and of its
    partners j inside the range straight into ``loads``; a partner beyond the range (j > i
    always: half list) goes to the chunk's own ``spill_loads[c]`` slot instead, so no two
    chunks write the same memory and the sums do not depend on the thread schedule.

    Parameters
    ----------
    row_start : ndarray, shape (S + 1,), int64
        CSR row offsets of the half neighbour list (pairs i < j).
    neighbours : ndarray, shape (P,), int32
        Neighbour j of each pair, ascending within a row.
    hist : ndarray, shape (P, 3) or (P, 6)
        Contact history, updated in place (zeroed when a pair is apart).
    sph_state : ndarray, shape (S, 12)
        Packed sphere data, one row per sphere (one or two cache lines per partner):
        position (m), radius (m), velocity (m/s), body mass (kg), angular velocity (rad/s),
        padding; see :data:`dem.integrator.STATE_COLUMNS`.
    law : ndarray, shape (6,)
        Contact law parameters.
    dt : float
        Time step, s.
    period_y : float
        Period along y (m), or 0 when y is not periodic.
    chunks : ndarray, shape (C + 1,), int64
        Sphere ranges (:func:`pair_chunks`).
    loads : ndarray, shape (S, 6)
        Accumulators (added to): force (N) and torque about the sphere centre (N m).
    spill_loads : ndarray, shape (C, S, 6)
        Per-chunk accumulators for partners beyond the chunk (zero on entry where used).
    spill_top : ndarray, shape (C,), int64
        Output: the largest sphere index each chunk spilled to (-1 for none).
    """
    mu = law[3]
    rolling = law[5] > 0.0 and hist.shape[1] >= 6
    half_period = 0.5 * period_y
    n_chunks = chunks.shape[0] - 1
    for c in prange(n_chunks):
        hi = chunks[c + 1]
        top = -1
        for i in range(chunks[c], hi):
            xi = sph_state[i, 0]
            yi = sph_state[i, 1]
            zi = sph_state[i, 2]
            vxi = sph_state[i, 4]
            vyi = sph_state[i, 5]
            vzi = sph_state[i, 6]
            wix = sph_state[i, 8]
            wiy = sph_state[i, 9]
            wiz = sph_state[i, 10]
            ri = sph_state[i, 3]
            mi = sph_state[i, 7]
            fxi = 0.0
            fyi = 0.0
            fzi = 0.0
            txi = 0.0
            tyi = 0.0
            tzi = 0.0
            for p in range(row_start[i], row_start[i + 1]):
                j = neighbours[p]
                dx = sph_state[j, 0] - xi
                dy = sph_state[j, 1] - yi
                dz = sph_state[j, 2] - zi
                # minimum image, the division only where it changes dy (|dy| > period / 2)
                if period_y > 0.0 and abs(dy) > half_period:
                    dy -= period_y * np.rint(dy / period_y)
                rj = sph_state[j, 3]
                rsum = ri + rj
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= rsum * rsum:
                    for k in range(hist.shape[1]):
                        hist[p, k] = 0.0
                    continue
                dist = math.sqrt(d2)
                inv = 1.0 / dist
                nx = dx * inv
                ny = dy * inv
                nz = dz * inv
                delta = rsum - dist
                # lever arms: the undeformed radii (Cundall-Strack, as LIGGGHTS); velocity of
                # j relative to i at the contact point: v + w x r, r_i = ri n, r_j = -rj n
                wjx = sph_state[j, 8]
                wjy = sph_state[j, 9]
                wjz = sph_state[j, 10]
                rvx = (sph_state[j, 4] - rj * (wjy * nz - wjz * ny)) - (
                    vxi + ri * (wiy * nz - wiz * ny)
                )
                rvy = (sph_state[j, 5] - rj * (wjz * nx - wjx * nz)) - (
                    vyi + ri * (wiz * nx - wix * nz)
                )
                rvz = (sph_state[j, 6] - rj * (wjx * ny - wjy * nx)) - (
                    vzi + ri * (wix * ny - wiy * nx)
                )
                mj = sph_state[j, 7]
                r_eff = ri * rj / rsum
                m_eff = mi * mj / (mi + mj)
                mx = 0.0
                my = 0.0
                mz = 0.0
                if rolling:
                    # rolling inertia of two spheres about their contact points: 7/5 m r^2
                    i_roll = 1.0 / (1.0 / (1.4 * mi * ri * ri) + 1.0 / (1.4 * mj * rj * rj))
                    fx, fy, fz, mx, my, mz = contact_force(
                        delta,
                        nx,
                        ny,
                        nz,
                        rvx,
                        rvy,
                        rvz,
                        wix - wjx,
                        wiy - wjy,
                        wiz - wjz,
                        r_eff,
                        m_eff,
                        i_roll,
                        mu,
                        law,
                        dt,
                        hist,
                        p,
                    )
                else:
                    fx, fy, fz, sx, sy, sz = sliding_contact(
                        delta,
                        nx,
                        ny,
                        nz,
                        rvx,
                        rvy,
                        rvz,
                        r_eff,
                        m_eff,
                        mu,
                        law,
                        dt,
                        hist[p, 0],
                        hist[p, 1],
                        hist[p, 2],
                    )
                    hist[p, 0] = sx
                    hist[p, 1] = sy
                    hist[p, 2] = sz
                # torque about each centre: r x F with r_i = ri n, r_j = -rj n, F_j = -F_i
                cx = ny * fz - nz * fy
                cy = nz * fx - nx * fz
                cz = nx * fy - ny * fx
                fxi += fx
                fyi += fy
                fzi += fz
                txi += ri * cx + mx
                tyi += ri * cy + my
                tzi += ri * cz + mz
                if j < hi:
                    loads[j, 0] -= fx
                    loads[j, 1] -= fy
                    loads[j, 2] -= fz
                    loads[j, 3] += rj * cx - mx
                    loads[j, 4] += rj * cy - my
                    loads[j, 5] += rj * cz - mz
                else:
                    spill_loads[c, j, 0] -= fx
                    spill_loads[c, j, 1] -= fy
                    spill_loads[c, j, 2] -= fz
                    spill_loads[c, j, 3] += rj * cx - mx
                    spill_loads[c, j, 4] += rj * cy - my
                    spill_loads[c, j, 5] += rj * cz - mz
                    if j > top:
                        top = j
            loads[i, 0] += fxi
            loads[i, 1] += fyi
            loads[i, 2] += fzi
            loads[i, 3] += txi
            loads[i, 4] += tyi
            loads[i, 5] += tzi
        spill_top[c] = top


@kernel
def pair_elastic_energy(row_start, neighbours, sph_pos, sph_radius, e_star, period_y):
    """Hertz elastic energy stored in all sphere-sphere contacts, J.

    U = 8/15 E* sqrt(R*) delta^(5/2) per contact.
    """
    total = 0.0
    for i in range(sph_radius.shape[0]):
        for p in range(row_start[i], row_start[i + 1]):
            j = neighbours[p]
            dx = sph_pos[j, 0] - sph_pos[i, 0]
            dy = sph_pos[j, 1] - sph_pos[i, 1]
            dz = sph_pos[j, 2] - sph_pos[i, 2]
            if period_y > 0.0:
                dy -= period_y * np.rint(dy / period_y)
            rsum = sph_radius[i] + sph_radius[j]
            delta = rsum - math.sqrt(dx * dx + dy * dy + dz * dz)
            if delta > 0.0:
                r_eff = sph_radius[i] * sph_radius[j] / rsum
                total += 8.0 / 15.0 * e_star * math.sqrt(r_eff) * delta**2.5
    return total

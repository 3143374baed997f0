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
from numba import get_thread_id, prange

from dem.jit import kernel, parallel_kernel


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
    sx += tvx * dt
    sy += tvy * dt
    sz += tvz * dt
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


@parallel_kernel
def pair_forces(
    row_start,
    neighbours,
    hist,
    sph_pos,
    sph_vel,
    sph_omega,
    sph_radius,
    sph_body,
    body_mass,
    law,
    dt,
    period_y,
    force_buf,
    torque_buf,
):
    """Forces of all sphere-sphere contacts, accumulated per thread without races.

    Parameters
    ----------
    row_start : ndarray, shape (S + 1,), int64
        CSR row offsets of the half neighbour list (pairs i < j).
    neighbours : ndarray, shape (P,), int32
        Neighbour j of each pair, ascending within a row.
    hist : ndarray, shape (P, 3) or (P, 6)
        Contact history, updated in place (zeroed when a pair is apart).
    sph_pos, sph_vel, sph_omega : ndarray, shape (S, 3)
        Sphere centre position (m), velocity (m/s) and angular velocity (rad/s), world frame.
    sph_radius : ndarray, shape (S,)
        Radii, m.
    sph_body : ndarray, shape (S,), int32
        Body of each sphere.
    body_mass : ndarray, shape (B,)
        Body masses, kg.
    law : ndarray, shape (6,)
        Contact law parameters.
    dt : float
        Time step, s.
    period_y : float
        Period along y (m), or 0 when y is not periodic.
    force_buf, torque_buf : ndarray, shape (T, S, 3)
        Per-thread accumulators (zeroed by the caller): force (N) and torque about the
        sphere centre (N m).
    """
    n_spheres = sph_radius.shape[0]
    mu = law[3]
    rolling = law[5] > 0.0
    for i in prange(n_spheres):
        tid = get_thread_id()
        xi = sph_pos[i, 0]
        yi = sph_pos[i, 1]
        zi = sph_pos[i, 2]
        ri = sph_radius[i]
        mi = body_mass[sph_body[i]]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        txi = 0.0
        tyi = 0.0
        tzi = 0.0
        for p in range(row_start[i], row_start[i + 1]):
            j = neighbours[p]
            dx = sph_pos[j, 0] - xi
            dy = sph_pos[j, 1] - yi
            dz = sph_pos[j, 2] - zi
            if period_y > 0.0:
                dy -= period_y * np.rint(dy / period_y)
            rj = sph_radius[j]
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
            # lever arms: the undeformed radii (Cundall-Strack, as LIGGGHTS)
            ai = ri
            aj = rj
            # contact-point velocities: v + w x r, r_i = ai n, r_j = -aj n
            wix = sph_omega[i, 0]
            wiy = sph_omega[i, 1]
            wiz = sph_omega[i, 2]
            wjx = sph_omega[j, 0]
            wjy = sph_omega[j, 1]
            wjz = sph_omega[j, 2]
            vix = sph_vel[i, 0] + ai * (wiy * nz - wiz * ny)
            viy = sph_vel[i, 1] + ai * (wiz * nx - wix * nz)
            viz = sph_vel[i, 2] + ai * (wix * ny - wiy * nx)
            vjx = sph_vel[j, 0] - aj * (wjy * nz - wjz * ny)
            vjy = sph_vel[j, 1] - aj * (wjz * nx - wjx * nz)
            vjz = sph_vel[j, 2] - aj * (wjx * ny - wjy * nx)
            mj = body_mass[sph_body[j]]
            r_eff = ri * rj / rsum
            m_eff = mi * mj / (mi + mj)
            i_roll = 0.0
            if rolling:
                # rolling inertia of two spheres about their contact points: 7/5 m r^2 each
                i_roll = 1.0 / (1.0 / (1.4 * mi * ri * ri) + 1.0 / (1.4 * mj * rj * rj))
            fx, fy, fz, mx, my, mz = contact_force(
                delta,
                nx,
                ny,
                nz,
                vjx - vix,
                vjy - viy,
                vjz - viz,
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
            # torque about each centre: r x F with r_i = ai n, r_j = -aj n, F_j = -F_i
            cx = ny * fz - nz * fy
            cy = nz * fx - nx * fz
            cz = nx * fy - ny * fx
            fxi += fx
            fyi += fy
            fzi += fz
            txi += ai * cx + mx
            tyi += ai * cy + my
            tzi += ai * cz + mz
            force_buf[tid, j, 0] -= fx
            force_buf[tid, j, 1] -= fy
            force_buf[tid, j, 2] -= fz
            torque_buf[tid, j, 0] += aj * cx - mx
            torque_buf[tid, j, 1] += aj * cy - my
            torque_buf[tid, j, 2] += aj * cz - mz
        force_buf[tid, i, 0] += fxi
        force_buf[tid, i, 1] += fyi
        force_buf[tid, i, 2] += fzi
        torque_buf[tid, i, 0] += txi
        torque_buf[tid, i, 1] += tyi
        torque_buf[tid, i, 2] += tzi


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

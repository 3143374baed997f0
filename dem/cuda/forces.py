"""Contact loads of every sphere and the closing half kick, one thread per sphere.

Thread i walks its row of the full neighbour list (:mod:`dem.cuda.cells`) and sums the
force and torque that each partner exerts on i, then those of the plane walls, so every
thread writes only its own sphere's loads: no atomics and no dependence on the schedule.
Each contact is evaluated twice, once from each side, with its own copy of the history;
the law is odd under swapping the spheres (n -> -n, relative velocities -> their
negatives), so the two copies stay opposite and the two forces opposite.

The geometry (normal, overlap, velocity of the contact point, reduced radius and mass, the
rolling inertia) is that of :func:`dem.contact.pair_forces` and :func:`dem.walls.wall_forces`
line for line; the law itself is the CPU path's :func:`dem.contact.sliding_contact` and
:func:`dem.contact.contact_force` compiled for the device, and the half kick is
:func:`dem.integrator._kick_values` and :func:`dem.integrator._angular_kick`.
"""

import math

from numba import cuda

from dem.contact import contact_force, sliding_contact
from dem.cuda.cells import FLAG_FAULT, minimum_image
from dem.cuda.motion import kick_angular, kick_component
from dem.cuda.target import device_function

law_sliding = device_function(sliding_contact)
law_full = device_function(contact_force)


@cuda.jit
def contact_loads(
    state,
    nbr,
    n_nbr,
    hist,
    walls,
    wall_law,
    wall_hist,
    law,
    dt,
    period_y,
    half_dt,
    body,
    props,
    ext,
    gravity,
    loads,
    max_speed_sq,
    flags,
):
    """Loads on every sphere from its contacts, then the half kick of its velocity.

    Parameters
    ----------
    state : device array, shape (S, 12)
        Packed spheres (:data:`dem.integrator.STATE_COLUMNS`), read only.
    nbr, n_nbr : device arrays, shapes (K, S) int32 and (S,) int32
        Full neighbour list (:mod:`dem.cuda.cells`).
    hist : device array, shape (K, H, S)
        Contact history of each row slot (H = 3, or 6 with rolling resistance), updated.
    walls : device array, shape (W, 13)
        Wall table (:mod:`dem.walls`), planes only.
    wall_law : device array, shape (W, 6)
        Contact law of each wall (:func:`dem.walls.wall_laws`).
    wall_hist : device array, shape (W, H, S)
        Sphere-wall history, updated.
    law : device array, shape (6,)
        Contact law parameters (:meth:`dem.material.ContactMaterial.law_parameters`).
    dt : float
        Time step, s.
    period_y : float
        Period along y (m), 0 if none.
    half_dt : float
        dt / 2 (s) for the kick; 0 computes the loads only.
    body : device array, shape (S, 13)
        Position (m), velocity (m/s), quaternion, body-frame angular velocity (rad/s);
        velocity and angular velocity updated by the kick.
    props : device array, shape (S, 4)
        Mass (kg) and principal moments of inertia (kg m^2).
    ext : device array, shape (S, 10)
        Fluid force (N), torque (N m), implicit drag coefficient beta (kg/s), fluid
        velocity (m/s).
    gravity : device array, shape (3,)
        m/s^2.
    loads : device array, shape (S, 6)
        Output: total force (N) and torque (N m) on each sphere, fluid loads included.
    max_speed_sq : float
        Bound on the squared speed, m^2/s^2.
    flags : device array, shape (4,), int64
        ``flags[FLAG_FAULT]`` is set to 1 + i when sphere i breaks the speed bound.
    """
    i = cuda.grid(1)
    if i >= state.shape[0]:
        return
    mu = law[3]
    rolling = law[5] > 0.0 and hist.shape[1] >= 6
    xi = state[i, 0]
    yi = state[i, 1]
    zi = state[i, 2]
    ri = state[i, 3]
    vxi = state[i, 4]
    vyi = state[i, 5]
    vzi = state[i, 6]
    mi = state[i, 7]
    wix = state[i, 8]
    wiy = state[i, 9]
    wiz = state[i, 10]
    fxi = 0.0
    fyi = 0.0
    fzi = 0.0
    txi = 0.0
    tyi = 0.0
    tzi = 0.0
    row = hist[:, :, i]  # (K, H) view: the CPU law indexes it as hist[p, k]
    for p in range(n_nbr[i]):
        j = nbr[p, i]
        dx = state[j, 0] - xi
        dy = state[j, 1] - yi
        dz = state[j, 2] - zi
        if period_y > 0.0:
            dy = minimum_image(dy, period_y)
        rj = state[j, 3]
        rsum = ri + rj
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= rsum * rsum:
            for k in range(row.shape[1]):
                row[p, k] = 0.0
            continue
        dist = math.sqrt(d2)
        inv = 1.0 / dist
        nx = dx * inv
        ny = dy * inv
        nz = dz * inv
        delta = rsum - dist
        wjx = state[j, 8]
        wjy = state[j, 9]
        wjz = state[j, 10]
        rvx = (state[j, 4] - rj * (wjy * nz - wjz * ny)) - (vxi + ri * (wiy * nz - wiz * ny))
        rvy = (state[j, 5] - rj * (wjz * nx - wjx * nz)) - (vyi + ri * (wiz * nx - wix * nz))
        rvz = (state[j, 6] - rj * (wjx * ny - wjy * nx)) - (vzi + ri * (wix * ny - wiy * nx))
        mj = state[j, 7]
        r_eff = ri * rj / rsum
        m_eff = mi * mj / (mi + mj)
        mx = 0.0
        my = 0.0
        mz = 0.0
        if rolling:
            i_roll = 1.0 / (1.0 / (1.4 * mi * ri * ri) + 1.0 / (1.4 * mj * rj * rj))
            fx, fy, fz, mx, my, mz = law_full(
                delta, nx, ny, nz, rvx, rvy, rvz, wix - wjx, wiy - wjy, wiz - wjz,
                r_eff, m_eff, i_roll, mu, law, dt, row, p,
            )  # fmt: skip
        else:
            fx, fy, fz, sx, sy, sz = law_sliding(
                delta, nx, ny, nz, rvx, rvy, rvz, r_eff, m_eff, mu, law, dt,
                row[p, 0], row[p, 1], row[p, 2],
            )  # fmt: skip
            row[p, 0] = sx
            row[p, 1] = sy
            row[p, 2] = sz
        fxi += fx
        fyi += fy
        fzi += fz
        txi += ri * (ny * fz - nz * fy) + mx
        tyi += ri * (nz * fx - nx * fz) + my
        tzi += ri * (nx * fy - ny * fx) + mz

    # plane walls: the sphere is "i", the wall sits at -n from its centre
    whist = wall_hist[:, :, i]
    for w in range(walls.shape[0]):
        if walls[w, 12] == 0.0:
            continue
        nx = walls[w, 4]
        ny = walls[w, 5]
        nz = walls[w, 6]
        dist = (xi - walls[w, 1]) * nx + (yi - walls[w, 2]) * ny + (zi - walls[w, 3]) * nz
        if dist >= ri:
            for k in range(whist.shape[1]):
                whist[w, k] = 0.0
            continue
        delta = ri - dist
        a = ri
        cvx = vxi - a * (wiy * nz - wiz * ny)
        cvy = vyi - a * (wiz * nx - wix * nz)
        cvz = vzi - a * (wix * ny - wiy * nx)
        mx = 0.0
        my = 0.0
        mz = 0.0
        if rolling:
            fx, fy, fz, mx, my, mz = law_full(
                delta, -nx, -ny, -nz, -cvx, -cvy, -cvz, wix, wiy, wiz,
                ri, mi, 1.4 * mi * ri * ri, walls[w, 10], wall_law[w], dt, whist, w,
            )  # fmt: skip
        else:
            fx, fy, fz, sx, sy, sz = law_sliding(
                delta, -nx, -ny, -nz, -cvx, -cvy, -cvz, ri, mi, walls[w, 10], wall_law[w], dt,
                whist[w, 0], whist[w, 1], whist[w, 2],
            )  # fmt: skip
            whist[w, 0] = sx
            whist[w, 1] = sy
            whist[w, 2] = sz
        fxi += fx
        fyi += fy
        fzi += fz
        txi += -a * (ny * fz - nz * fy) + mx
        tyi += -a * (nz * fx - nx * fz) + my
        tzi += -a * (nx * fy - ny * fx) + mz

    # totals with the fluid loads, then the half kick (dem.integrator.gather_and_kick)
    fx = ext[i, 0] + fxi
    fy = ext[i, 1] + fyi
    fz = ext[i, 2] + fzi
    tx = ext[i, 3] + txi
    ty = ext[i, 4] + tyi
    tz = ext[i, 5] + tzi
    loads[i, 0] = fx
    loads[i, 1] = fy
    loads[i, 2] = fz
    loads[i, 3] = tx
    loads[i, 4] = ty
    loads[i, 5] = tz
    inv_m = 1.0 / props[i, 0]
    be = ext[i, 6]
    inv_d = 1.0 / (1.0 + half_dt * be * inv_m)
    vx = kick_component(half_dt, inv_m, be, inv_d, body[i, 3], fx, gravity[0], ext[i, 7])
    vy = kick_component(half_dt, inv_m, be, inv_d, body[i, 4], fy, gravity[1], ext[i, 8])
    vz = kick_component(half_dt, inv_m, be, inv_d, body[i, 5], fz, gravity[2], ext[i, 9])
    body[i, 3] = vx
    body[i, 4] = vy
    body[i, 5] = vz
    body[i, 10], body[i, 11], body[i, 12] = kick_angular(
        half_dt, body[i, 6], body[i, 7], body[i, 8], body[i, 9], tx, ty, tz,
        body[i, 10], body[i, 11], body[i, 12], props[i, 1], props[i, 2], props[i, 3],
    )  # fmt: skip
    v2 = vx * vx + vy * vy + vz * vz
    if not v2 <= max_speed_sq:
        flags[FLAG_FAULT] = i + 1

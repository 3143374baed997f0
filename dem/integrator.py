"""Time integration of rigid bodies: velocity Verlet for translation, a symplectic
splitting of Euler's equations for rotation.

Translation: ``v += dt/2 a; x += dt v; (forces); v += dt/2 a``. A linear drag
``beta (u - v)`` (the semi-implicit fluid coupling, beta in kg/s) is treated implicitly in
each half kick, so light particles with large beta stay stable.

Rotation (the paper's eq. 10 in the body frame): the torque kicks the body-frame angular
momentum ``L_b = I omega_b`` by ``dt/2 R^T N``; the torque-free motion in between is the
Dullweber-Leimkuhler-McLachlan splitting of the free rigid body into rotations about the
principal axes (x: dt/2, y: dt/2, z: dt, y: dt/2, x: dt/2). Each sub-rotation is exact: it
turns the quaternion by ``q <- q * (cos(th/2), sin(th/2) e_k)`` and L_b about e_k by ``-th``
with ``th = L_k / I_k * tau``. The scheme is second order, time reversible, keeps |L| exactly
and has no secular energy drift; the quaternion is re-normalised every step against
round-off.
"""

import math

import numpy as np
from numba import prange

from dem.jit import kernel, parallel_kernel
from dem.quaternion import multiply, rotate, rotate_inverse

#: Squared half-angle of one step's rotation below which an isotropic body's rotation uses
#: the series of cos and sin (x) / x (the first left-out term, x^6 / 5040, under 1e-17).
SMALL_HALF_ANGLE2 = 3.6e-5
#: Columns of the packed per-sphere array ``sph_state`` (S, 12) that the contact loops read:
#: the world-frame data of a sphere in one or two cache lines.
STATE_COLUMNS = ("x", "y", "z", "radius", "vx", "vy", "vz", "body_mass", "wx", "wy", "wz", "pad")


@kernel
def _kick_values(half_dt, inv_m, beta, inv_damp, v, f, g, u):
    """One component of a half kick with implicit drag: the new velocity, m/s.

    ``inv_m`` = 1/m (1/kg) and ``inv_damp`` = 1 / (1 + half_dt beta / m) are computed once per
    body (divisions are the slow part of the kick).
    """
    return (v + half_dt * (f * inv_m + g + beta * u * inv_m)) * inv_damp


@kernel
def _angular_kick(half_dt, q0, q1, q2, q3, tx, ty, tz, w0, w1, w2, i0, i1, i2):
    """Half kick of the body-frame angular velocity by a world-frame torque (N m)."""
    bx, by, bz = rotate_inverse(q0, q1, q2, q3, tx, ty, tz)
    return w0 + half_dt * bx / i0, w1 + half_dt * by / i1, w2 + half_dt * bz / i2


@kernel
def _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, axis, tau):
    """Exact torque-free rotation about one principal axis for time tau.

    Returns the new quaternion (4 floats) and body-frame angular momentum (3 floats).
    """
    if axis == 0:
        th = l0 / i0 * tau
    elif axis == 1:
        th = l1 / i1 * tau
    else:
        th = l2 / i2 * tau
    c = math.cos(0.5 * th)
    s = math.sin(0.5 * th)
    if axis == 0:
        q0, q1, q2, q3 = multiply(q0, q1, q2, q3, c, s, 0.0, 0.0)
    elif axis == 1:
        q0, q1, q2, q3 = multiply(q0, q1, q2, q3, c, 0.0, s, 0.0)
    else:
        q0, q1, q2, q3 = multiply(q0, q1, q2, q3, c, 0.0, 0.0, s)
    # L_b turns about e_axis by -th (cos th and sin th from the half angle)
    ct = 1.0 - 2.0 * s * s
    st = 2.0 * s * c
    if axis == 0:
        l1, l2 = ct * l1 + st * l2, -st * l1 + ct * l2
    elif axis == 1:
        l2, l0 = ct * l2 + st * l0, -st * l2 + ct * l0
    else:
        l0, l1 = ct * l0 + st * l1, -st * l0 + ct * l1
    return q0, q1, q2, q3, l0, l1, l2


@parallel_kernel
def kick(half_dt, vel, omega_b, quat, force, torque, mass, inertia, gravity, beta, fluid_vel):
    """Half kick of linear velocity and body-frame angular velocity.

    Parameters
    ----------
    half_dt : float
        dt / 2, s.
    vel : ndarray, shape (B, 3)
        Body velocity, m/s (updated).
    omega_b : ndarray, shape (B, 3)
        Body-frame angular velocity, rad/s (updated).
    quat : ndarray, shape (B, 4)
    force, torque : ndarray, shape (B, 3)
        Total force (N) and torque about the centre of mass (N m), world frame, without
        gravity and without the implicit drag.
    mass : ndarray, shape (B,)
    inertia : ndarray, shape (B, 3)
        Principal moments, kg m^2.
    gravity : ndarray, shape (3,)
        m/s^2.
    beta : ndarray, shape (B,)
        Implicit drag coefficient, kg/s (0 for none).
    fluid_vel : ndarray, shape (B, 3)
        Fluid velocity seen by each body, m/s.
    """
    for b in prange(vel.shape[0]):
        inv_m = 1.0 / mass[b]
        be = beta[b]
        inv_damp = 1.0 / (1.0 + half_dt * be * inv_m)
        for k in range(3):
            vel[b, k] = _kick_values(
                half_dt, inv_m, be, inv_damp, vel[b, k], force[b, k], gravity[k], fluid_vel[b, k]
            )
        omega_b[b, 0], omega_b[b, 1], omega_b[b, 2] = _angular_kick(
            half_dt,
            quat[b, 0],
            quat[b, 1],
            quat[b, 2],
            quat[b, 3],
            torque[b, 0],
            torque[b, 1],
            torque[b, 2],
            omega_b[b, 0],
            omega_b[b, 1],
            omega_b[b, 2],
            inertia[b, 0],
            inertia[b, 1],
            inertia[b, 2],
        )


@parallel_kernel
def drift(dt, pos, vel, quat, omega_b, inertia, period_y, y_lower):
    """Move positions by dt v and orientations by the free-rotor splitting.

    Parameters
    ----------
    dt : float
    pos, vel : ndarray, shape (B, 3)
    quat : ndarray, shape (B, 4)
        Updated and re-normalised.
    omega_b : ndarray, shape (B, 3)
        Body-frame angular velocity (updated: it turns with the body).
    inertia : ndarray, shape (B, 3)
    period_y, y_lower : float
        Period along y (0 if none) and the lower y bound; positions are wrapped into it.
    """
    h = 0.5 * dt
    for b in prange(pos.shape[0]):
        for k in range(3):
            pos[b, k] += dt * vel[b, k]
        if period_y > 0.0:
            pos[b, 1] -= period_y * math.floor((pos[b, 1] - y_lower) / period_y)
        i0 = inertia[b, 0]
        i1 = inertia[b, 1]
        i2 = inertia[b, 2]
        q0 = quat[b, 0]
        q1 = quat[b, 1]
        q2 = quat[b, 2]
        q3 = quat[b, 3]
        l0 = i0 * omega_b[b, 0]
        l1 = i1 * omega_b[b, 1]
        l2 = i2 * omega_b[b, 2]
        if l0 == 0.0 and l1 == 0.0 and l2 == 0.0:
            continue
        if i0 == i1 and i1 == i2:
            # isotropic body (a sphere): omega_b is constant, one exact rotation by the angle
            # 2 half about L; sin(half) / |L| = sinc(half) dt / (2 I)
            g = 0.5 * dt / i0
            half2 = g * g * (l0 * l0 + l1 * l1 + l2 * l2)
            if half2 < SMALL_HALF_ANGLE2:
                # the series of cos and sinc to half^6 and half^4: the first terms left out
                # are below 1e-17 relative here (no sqrt, sin or cos: 14 of a sphere's ~30 ns)
                cs = 1.0 - half2 * (0.5 - half2 * (1.0 / 24.0 - half2 * (1.0 / 720.0)))
                sh = g * (1.0 - half2 * (1.0 / 6.0 - half2 * (1.0 / 120.0)))
            else:
                half = math.sqrt(half2)
                cs = math.cos(half)
                sh = g * math.sin(half) / half
            q0, q1, q2, q3 = multiply(q0, q1, q2, q3, cs, l0 * sh, l1 * sh, l2 * sh)
            inv_norm = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            quat[b, 0] = q0 * inv_norm
            quat[b, 1] = q1 * inv_norm
            quat[b, 2] = q2 * inv_norm
            quat[b, 3] = q3 * inv_norm
            continue
        q0, q1, q2, q3, l0, l1, l2 = _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, 0, h)
        q0, q1, q2, q3, l0, l1, l2 = _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, 1, h)
        q0, q1, q2, q3, l0, l1, l2 = _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, 2, dt)
        q0, q1, q2, q3, l0, l1, l2 = _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, 1, h)
        q0, q1, q2, q3, l0, l1, l2 = _axis_rotation(q0, q1, q2, q3, l0, l1, l2, i0, i1, i2, 0, h)
        norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        quat[b, 0] = q0 / norm
        quat[b, 1] = q1 / norm
        quat[b, 2] = q2 / norm
        quat[b, 3] = q3 / norm
        omega_b[b, 0] = l0 / i0
        omega_b[b, 1] = l1 / i1
        omega_b[b, 2] = l2 / i2


@parallel_kernel
def place_spheres(
    body_pos,
    body_vel,
    quat,
    omega_b,
    sph_first,
    sph_offset,
    sph_pos,
    sph_state,
):
    """World position, velocity and angular velocity of every member sphere.

    Parameters
    ----------
    body_pos, body_vel : ndarray, shape (B, 3)
    quat : ndarray, shape (B, 4)
    omega_b : ndarray, shape (B, 3)
    sph_first : ndarray, shape (B + 1,), int64
        Spheres of body b are ``sph_first[b]:sph_first[b + 1]``.
    sph_offset : ndarray, shape (S, 3)
        Body-frame offsets from the centre of mass, m.
    sph_pos : ndarray, shape (S, 3)
        Output: sphere centres, m.
    sph_state : ndarray, shape (S, 12)
        Output: centre, velocity and angular velocity packed (:data:`STATE_COLUMNS`; the
        radius and mass columns are left as they are).
    """
    for b in prange(body_pos.shape[0]):
        q0 = quat[b, 0]
        q1 = quat[b, 1]
        q2 = quat[b, 2]
        q3 = quat[b, 3]
        wx, wy, wz = rotate(q0, q1, q2, q3, omega_b[b, 0], omega_b[b, 1], omega_b[b, 2])
        for s in range(sph_first[b], sph_first[b + 1]):
            rx, ry, rz = rotate(
                q0, q1, q2, q3, sph_offset[s, 0], sph_offset[s, 1], sph_offset[s, 2]
            )
            x = body_pos[b, 0] + rx
            y = body_pos[b, 1] + ry
            z = body_pos[b, 2] + rz
            vx = body_vel[b, 0] + wy * rz - wz * ry
            vy = body_vel[b, 1] + wz * rx - wx * rz
            vz = body_vel[b, 2] + wx * ry - wy * rx
            sph_pos[s, 0] = x
            sph_pos[s, 1] = y
            sph_pos[s, 2] = z
            sph_state[s, 0] = x
            sph_state[s, 1] = y
            sph_state[s, 2] = z
            sph_state[s, 4] = vx
            sph_state[s, 5] = vy
            sph_state[s, 6] = vz
            sph_state[s, 8] = wx
            sph_state[s, 9] = wy
            sph_state[s, 10] = wz


@parallel_kernel
def gather_and_kick(
    half_dt,
    sph_first,
    sph_pos,
    sph_loads,
    spill_loads,
    spill_lo,
    spill_hi,
    ext_force,
    ext_torque,
    force,
    torque,
    pos,
    vel,
    quat,
    omega_b,
    mass,
    inertia,
    gravity,
    beta,
    fluid_vel,
    speed_sq,
):
    """Sum the sphere loads into body loads about the centre of mass, then :func:`kick`.

    The sphere accumulators are zeroed as they are read, ready for the next step.

    Parameters
    ----------
    half_dt : float
        dt / 2 (s); 0 only gathers.
    sph_first : ndarray, shape (B + 1,)
    sph_pos : ndarray, shape (S, 3)
    sph_loads : ndarray, shape (S, 6)
        Sphere force (N) and torque about the sphere centre (N m); zeroed on return.
    spill_loads : ndarray, shape (C, S, 6)
        Per-chunk spill accumulators of :func:`dem.contact.pair_forces`; rows
        ``spill_lo[c]..spill_hi[c]`` (inclusive) of slot c are read and zeroed.
    spill_lo, spill_hi : ndarray, shape (C,), int64
    ext_force, ext_torque : ndarray, shape (B, 3)
        Extra loads (fluid forces), N and N m.
    force, torque : ndarray, shape (B, 3)
        Outputs: total body loads, world frame.
    pos, vel, quat, omega_b, mass, inertia, gravity, beta, fluid_vel
        As in :func:`kick` (``vel`` and ``omega_b`` updated).
    speed_sq : ndarray, shape (B,)
        Output: squared speed after the kick, m^2/s^2 (+inf where it is NaN).
    """
    n_chunks = spill_lo.shape[0]
    for b in prange(pos.shape[0]):
        fx = ext_force[b, 0]
        fy = ext_force[b, 1]
        fz = ext_force[b, 2]
        tx = ext_torque[b, 0]
        ty = ext_torque[b, 1]
        tz = ext_torque[b, 2]
        for s in range(sph_first[b], sph_first[b + 1]):
            sfx = sph_loads[s, 0]
            sfy = sph_loads[s, 1]
            sfz = sph_loads[s, 2]
            tx += sph_loads[s, 3]
            ty += sph_loads[s, 4]
            tz += sph_loads[s, 5]
            for k in range(6):
                sph_loads[s, k] = 0.0
            for c in range(n_chunks):
                if spill_lo[c] <= s and s <= spill_hi[c]:
                    sfx += spill_loads[c, s, 0]
                    sfy += spill_loads[c, s, 1]
                    sfz += spill_loads[c, s, 2]
                    tx += spill_loads[c, s, 3]
                    ty += spill_loads[c, s, 4]
                    tz += spill_loads[c, s, 5]
                    for k in range(6):
                        spill_loads[c, s, k] = 0.0
            rx = sph_pos[s, 0] - pos[b, 0]
            ry = sph_pos[s, 1] - pos[b, 1]
            rz = sph_pos[s, 2] - pos[b, 2]
            fx += sfx
            fy += sfy
            fz += sfz
            tx += ry * sfz - rz * sfy
            ty += rz * sfx - rx * sfz
            tz += rx * sfy - ry * sfx
        force[b, 0] = fx
        force[b, 1] = fy
        force[b, 2] = fz
        torque[b, 0] = tx
        torque[b, 1] = ty
        torque[b, 2] = tz
        inv_m = 1.0 / mass[b]
        be = beta[b]
        inv_d = 1.0 / (1.0 + half_dt * be * inv_m)
        vx = _kick_values(half_dt, inv_m, be, inv_d, vel[b, 0], fx, gravity[0], fluid_vel[b, 0])
        vy = _kick_values(half_dt, inv_m, be, inv_d, vel[b, 1], fy, gravity[1], fluid_vel[b, 1])
        vz = _kick_values(half_dt, inv_m, be, inv_d, vel[b, 2], fz, gravity[2], fluid_vel[b, 2])
        vel[b, 0] = vx
        vel[b, 1] = vy
        vel[b, 2] = vz
        omega_b[b, 0], omega_b[b, 1], omega_b[b, 2] = _angular_kick(
            half_dt,
            quat[b, 0],
            quat[b, 1],
            quat[b, 2],
            quat[b, 3],
            tx,
            ty,
            tz,
            omega_b[b, 0],
            omega_b[b, 1],
            omega_b[b, 2],
            inertia[b, 0],
            inertia[b, 1],
            inertia[b, 2],
        )
        v2 = vx**2 + vy**2 + vz**2
        speed_sq[b] = v2 if v2 == v2 else np.inf  # NaN -> inf

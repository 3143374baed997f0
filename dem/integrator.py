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

from numba import prange

from dem.jit import kernel, parallel_kernel
from dem.quaternion import multiply, rotate, rotate_inverse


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
        m = mass[b]
        damp = 1.0 + half_dt * beta[b] / m
        for k in range(3):
            vel[b, k] = (
                vel[b, k] + half_dt * (force[b, k] / m + gravity[k] + beta[b] * fluid_vel[b, k] / m)
            ) / damp
        tx, ty, tz = rotate_inverse(
            quat[b, 0],
            quat[b, 1],
            quat[b, 2],
            quat[b, 3],
            torque[b, 0],
            torque[b, 1],
            torque[b, 2],
        )
        omega_b[b, 0] += half_dt * tx / inertia[b, 0]
        omega_b[b, 1] += half_dt * ty / inertia[b, 1]
        omega_b[b, 2] += half_dt * tz / inertia[b, 2]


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
            # isotropic body (a sphere): omega_b is constant, one exact rotation
            w = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2) / i0
            half = 0.5 * w * dt
            sh = math.sin(half) / (w * i0)
            q0, q1, q2, q3 = multiply(q0, q1, q2, q3, math.cos(half), l0 * sh, l1 * sh, l2 * sh)
            norm = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            quat[b, 0] = q0 / norm
            quat[b, 1] = q1 / norm
            quat[b, 2] = q2 / norm
            quat[b, 3] = q3 / norm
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
    body_pos, body_vel, quat, omega_b, sph_first, sph_offset, sph_pos, sph_vel, sph_omega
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
    sph_pos, sph_vel, sph_omega : ndarray, shape (S, 3)
        Outputs, world frame.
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
            sph_pos[s, 0] = body_pos[b, 0] + rx
            sph_pos[s, 1] = body_pos[b, 1] + ry
            sph_pos[s, 2] = body_pos[b, 2] + rz
            sph_vel[s, 0] = body_vel[b, 0] + wy * rz - wz * ry
            sph_vel[s, 1] = body_vel[b, 1] + wz * rx - wx * rz
            sph_vel[s, 2] = body_vel[b, 2] + wx * ry - wy * rx
            sph_omega[s, 0] = wx
            sph_omega[s, 1] = wy
            sph_omega[s, 2] = wz


@parallel_kernel
def gather_body_loads(
    sph_first, sph_pos, body_pos, force_buf, torque_buf, ext_force, ext_torque, force, torque
):
    """Sum sphere forces and torques (all threads) into body force and torque about the COM.

    Parameters
    ----------
    sph_first : ndarray, shape (B + 1,)
    sph_pos : ndarray, shape (S, 3)
    body_pos : ndarray, shape (B, 3)
    force_buf, torque_buf : ndarray, shape (T, S, 3)
    ext_force, ext_torque : ndarray, shape (B, 3)
        Extra loads (fluid forces), N and N m.
    force, torque : ndarray, shape (B, 3)
        Outputs.
    """
    n_threads = force_buf.shape[0]
    for b in prange(body_pos.shape[0]):
        fx = ext_force[b, 0]
        fy = ext_force[b, 1]
        fz = ext_force[b, 2]
        tx = ext_torque[b, 0]
        ty = ext_torque[b, 1]
        tz = ext_torque[b, 2]
        for s in range(sph_first[b], sph_first[b + 1]):
            sfx = 0.0
            sfy = 0.0
            sfz = 0.0
            for t in range(n_threads):
                sfx += force_buf[t, s, 0]
                sfy += force_buf[t, s, 1]
                sfz += force_buf[t, s, 2]
                tx += torque_buf[t, s, 0]
                ty += torque_buf[t, s, 1]
                tz += torque_buf[t, s, 2]
            rx = sph_pos[s, 0] - body_pos[b, 0]
            ry = sph_pos[s, 1] - body_pos[b, 1]
            rz = sph_pos[s, 2] - body_pos[b, 2]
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


@parallel_kernel
def zero_buffers(force_buf, torque_buf):
    """Zero the per-thread accumulators (T, S, 3)."""
    n_t = force_buf.shape[0]
    n_s = force_buf.shape[1]
    for s in prange(n_s):
        for t in range(n_t):
            for k in range(3):
                force_buf[t, s, k] = 0.0
                torque_buf[t, s, k] = 0.0

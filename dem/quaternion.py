"""Unit quaternions (w, x, y, z) for body orientation.

Convention: ``q`` maps body-frame vectors to the world frame, ``v_world = R(q) v_body``.
A rotation applied in the body frame multiplies on the right: ``q_new = q * dq``.
"""

import math

import numpy as np

from dem.jit import kernel


@kernel
def rotate(q0, q1, q2, q3, vx, vy, vz):
    """Rotate one vector from the body frame to the world frame.

    Parameters
    ----------
    q0, q1, q2, q3 : float
        Unit quaternion (w, x, y, z).
    vx, vy, vz : float
        Body-frame vector.

    Returns
    -------
    tuple of float
        World-frame vector (x, y, z).
    """
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (q2 * vz - q3 * vy)
    ty = 2.0 * (q3 * vx - q1 * vz)
    tz = 2.0 * (q1 * vy - q2 * vx)
    return (
        vx + q0 * tx + (q2 * tz - q3 * ty),
        vy + q0 * ty + (q3 * tx - q1 * tz),
        vz + q0 * tz + (q1 * ty - q2 * tx),
    )


@kernel
def rotate_inverse(q0, q1, q2, q3, vx, vy, vz):
    """Rotate one vector from the world frame to the body frame (by the conjugate of q)."""
    return rotate(q0, -q1, -q2, -q3, vx, vy, vz)


@kernel
def multiply(a0, a1, a2, a3, b0, b1, b2, b3):
    """Hamilton product ``a * b`` of two quaternions, returned as a 4-tuple."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@kernel
def _rotate_vectors_kernel(q, v, out):
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = rotate(
            q[i, 0], q[i, 1], q[i, 2], q[i, 3], v[i, 0], v[i, 1], v[i, 2]
        )


def rotate_vectors(q, v):
    """Rotate many body-frame vectors to the world frame.

    Parameters
    ----------
    q : ndarray, shape (N, 4)
        Unit quaternions (w, x, y, z).
    v : ndarray, shape (N, 3)
        Body-frame vectors.

    Returns
    -------
    ndarray, shape (N, 3)
        World-frame vectors.
    """
    q = np.ascontiguousarray(q, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    out = np.empty_like(v)
    _rotate_vectors_kernel(q, v, out)
    return out


def rotation_matrix(q):
    """Rotation matrix (3, 3) of one unit quaternion ``q`` (w, x, y, z), body to world."""
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternions_from_matrices(rot):
    """Unit quaternions (w, x, y, z), shape (n, 4), ``w >= 0``, of rotations (n, 3, 3).

    Shepperd's method: the largest of ``|w|, |x|, |y|, |z|`` comes from a square root of
    the trace form, the other three from sums and differences of off-diagonal entries
    divided by it. Taking every component from its own square root would lose half the
    digits of a component near 0 (``sqrt(1e-16) = 1e-8``); this way each is good to a few
    ulps of the matrix.

    Parameters
    ----------
    rot : array_like, shape (n, 3, 3) or (3, 3)
        Proper rotation matrices, body to world.
    """
    r = np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)
    r00, r11, r22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    tr = r00 + r11 + r22
    pick = np.argmax(np.stack([tr, r00, r11, r22], axis=1), axis=1)
    d21 = r[:, 2, 1] - r[:, 1, 2]
    d02 = r[:, 0, 2] - r[:, 2, 0]
    d10 = r[:, 1, 0] - r[:, 0, 1]
    s01 = r[:, 0, 1] + r[:, 1, 0]
    s02 = r[:, 0, 2] + r[:, 2, 0]
    s12 = r[:, 1, 2] + r[:, 2, 1]
    q = np.empty((r.shape[0], 4))
    big = 0.5 * np.sqrt(
        np.maximum(1.0 + np.stack([tr, 2 * r00 - tr, 2 * r11 - tr, 2 * r22 - tr], axis=1), 0.0)
    )
    b = big[np.arange(r.shape[0]), pick]
    f = 0.25 / b
    rows = [
        (d21, d02, d10),  # w largest: x, y, z
        (d21, s01, s02),  # x largest: w, y, z
        (d02, s01, s12),  # y largest: w, x, z
        (d10, s02, s12),  # z largest: w, x, y
    ]
    slots = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]
    for case in range(4):
        m = pick == case
        q[m, case] = b[m]
        for slot, vals in zip(slots[case], rows[case], strict=True):
            q[m, slot] = vals[m] * f[m]
    q[q[:, 0] < 0.0] *= -1.0
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_unit_quaternions(n, rng):
    """Uniformly distributed random orientations, shape (n, 4), from a numpy Generator."""
    u1, u2, u3 = rng.random((3, n))
    a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
    q = np.stack(
        [
            a * np.sin(2 * math.pi * u2),
            a * np.cos(2 * math.pi * u2),
            b * np.sin(2 * math.pi * u3),
            b * np.cos(2 * math.pi * u3),
        ],
        axis=1,
    )
    q[q[:, 0] < 0] *= -1.0
    return q

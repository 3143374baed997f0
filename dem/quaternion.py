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

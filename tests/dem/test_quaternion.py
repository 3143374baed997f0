"""Quaternion from rotation matrix (Shepperd) against the matrix of a known quaternion."""

import math

import numpy as np

from dem.quaternion import quaternions_from_matrices, random_unit_quaternions, rotation_matrix


def _round_trip_error(quats):
    rots = np.stack([rotation_matrix(q) for q in quats])
    back = quaternions_from_matrices(rots)
    ref = quats * np.where(quats[:, :1] < 0.0, -1.0, 1.0)
    return np.abs(back - ref).max()


def test_random_rotations_round_trip_to_round_off():
    quats = random_unit_quaternions(2000, np.random.default_rng(3))
    assert _round_trip_error(quats) < 1e-14


def test_zero_components_stay_zero_to_round_off():
    """Each component zero in turn, and each of the four largest in turn: the old
    one-square-root-per-component conversion gave 1e-8 for a zero component."""
    h = 0.5 * 1.1
    cases = [
        [math.cos(h), math.sin(h) * 0.6, 0.0, math.sin(h) * 0.8],
        [0.0, 0.6, 0.0, 0.8],
        [0.0, 0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.2, 0.0, 0.0, -math.sqrt(0.96)],
        [math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0],
    ]
    quats = np.array(cases) / np.linalg.norm(cases, axis=1, keepdims=True)
    assert _round_trip_error(quats) < 1e-15 * 4
    assert quaternions_from_matrices(np.eye(3)).tolist() == [[1.0, 0.0, 0.0, 0.0]]

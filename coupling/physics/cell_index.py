"""Index helpers shared by the body-to-cell maps: axis folding, member shares, padding.

Numba kernels on plain arrays (:func:`fold`, :func:`member_fraction`) and one NumPy helper
(:func:`padded_columns`) used by :mod:`coupling.physics.void_fraction` and
:mod:`coupling.physics.kernel_map`.
"""

from __future__ import annotations

import math

import numpy as np

from dem.jit import kernel


@kernel
def fold(i, n, periodic):
    """Index i of an axis of n cells folded into [0, n): wrapped or mirrored at walls."""
    if 0 <= i < n:
        return i
    if periodic:
        return i % n
    m = i % (2 * n)
    if m < n:
        return m
    return 2 * n - 1 - m


@kernel
def member_fraction(sph_first, radius, s, b):
    """Share of body b's volume carried by its member sphere s (radius^3 weighted)."""
    total = 0.0
    for t in range(sph_first[b], sph_first[b + 1]):
        total += radius[t] ** 3
    return radius[s] ** 3 / total


def padded_columns(flat):
    """``flat`` (n, k) with zero columns appended up to k = 1 or a multiple of 4.

    The map loops ran 2.5 times slower on 3, 5 or 6 columns than on 4 or 8 (69k entries,
    one thread: 0.26 against 0.10 ms for a gather), so vectors travel as 4 columns, and the
    kernel map's loops keep 4 columns in registers.

    Parameters
    ----------
    flat : ndarray, shape (n, k)

    Returns
    -------
    ndarray, shape (n, k') with k' >= k (``flat`` itself when no padding is needed)
    """
    k = flat.shape[1]
    width = k if k == 1 else 4 * math.ceil(k / 4)
    if width == k:
        return flat
    out = np.zeros((flat.shape[0], width))
    out[:, :k] = flat
    return out

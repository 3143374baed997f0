"""The ``"kernel"`` void-fraction map in tensor-product form (no per-cell entry list).

The biweight kernel of :mod:`coupling.physics.void_fraction` is a product of three 1-D weights, so a
member sphere's map is three short axis lists (at most ``ceil(kernel_width / h) + 1`` cells
each) instead of their product: 15 numbers instead of 125 (cell, weight) pairs at a kernel
width of 4 cells. :class:`KernelCellMap` forms the products on the fly in the same order and
with the same arithmetic as the explicit list, so scatter and gather give the same bits as a
:class:`coupling.physics.void_fraction.CellMap` of the same entries. Measured on the coupled mini
slope's 552 spheres and 4,800 cells (kernel 4 cells wide, one thread): the build 0.38 ->
0.08 ms, a gather of the velocity 0.27 -> 0.12 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from coupling.physics.cell_index import fold, member_fraction, padded_columns
from dem.jit import kernel, parallel_kernel


@kernel
def _biweight_cdf(u):
    """Primitive of the unit biweight 15/16 (1 - u^2)^2 from -1, for u clipped to [-1, 1]."""
    if u <= -1.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    u2 = u * u
    return 0.5 + 0.9375 * u * (1.0 - u2 * (2.0 / 3.0) + u2 * u2 * 0.2)


@kernel
def _kernel_range(x, a, origin, h, ax):
    lo = int(math.floor((x - a - origin[ax]) / h[ax]))
    hi = int(math.floor((x + a - origin[ax]) / h[ax]))
    return lo, hi


@kernel
def _axis_weight(x, a, origin, h, ax, i):
    """Kernel mass (1-D) in cell i along axis ax for a particle at x."""
    lo = origin[ax] + i * h[ax]
    return _biweight_cdf((lo + h[ax] - x) / a) - _biweight_cdf((lo - x) / a)


@kernel
def _max_span(sph_pos, a, origin, h):
    width = 1
    for s in range(sph_pos.shape[0]):
        for ax in range(3):
            lo, hi = _kernel_range(sph_pos[s, ax], a, origin, h, ax)
            width = max(width, hi - lo + 1)
    return width


@parallel_kernel
def _axis_lists(sph_pos, radius, sph_first, sph_body, a, origin, h, shape, periodic, span, idx, w):
    """Per sphere and axis: span, folded cell indices and weights (z weights x its share)."""
    for s in prange(sph_pos.shape[0]):
        share = member_fraction(sph_first, radius, s, sph_body[s])
        for ax in range(3):
            x = sph_pos[s, ax]
            lo, hi = _kernel_range(x, a, origin, h, ax)
            span[s, ax] = hi - lo + 1
            for i in range(lo, hi + 1):
                idx[s, ax, i - lo] = fold(i, shape[ax], periodic[ax])
                wi = _axis_weight(x, a, origin, h, ax, i)
                w[s, ax, i - lo] = wi * share if ax == 2 else wi


@kernel
def _scatter(sph_first, span, idx, w, nx, ny, values, out):
    """out[c, q] += w_bc values[b, q]; q in chunks of 4 held in registers (k = 1 or 4 m)."""
    k = values.shape[1]
    for q0 in range(0, k, 4):
        four = q0 + 4 <= k
        for b in range(sph_first.shape[0] - 1):
            v0 = values[b, q0]
            v1 = values[b, q0 + 1] if four else 0.0
            v2 = values[b, q0 + 2] if four else 0.0
            v3 = values[b, q0 + 3] if four else 0.0
            for s in range(sph_first[b], sph_first[b + 1]):
                for kk in range(span[s, 2]):
                    wz = w[s, 2, kk]
                    gk = idx[s, 2, kk]
                    for jj in range(span[s, 1]):
                        wyz = w[s, 1, jj] * wz
                        row = (gk * ny + idx[s, 1, jj]) * nx
                        for ii in range(span[s, 0]):
                            c = row + idx[s, 0, ii]
                            wt = w[s, 0, ii] * wyz
                            out[c, q0] += wt * v0
                            if four:
                                out[c, q0 + 1] += wt * v1
                                out[c, q0 + 2] += wt * v2
                                out[c, q0 + 3] += wt * v3


@parallel_kernel
def _gather(sph_first, span, idx, w, nx, ny, field, out):
    """out[b, q] = sum_c w_bc field[c, q]."""
    k = field.shape[1]
    for b in prange(sph_first.shape[0] - 1):
        for q in range(k):
            out[b, q] = 0.0
        for s in range(sph_first[b], sph_first[b + 1]):
            for kk in range(span[s, 2]):
                wz = w[s, 2, kk]
                gk = idx[s, 2, kk]
                for jj in range(span[s, 1]):
                    wyz = w[s, 1, jj] * wz
                    row = (gk * ny + idx[s, 1, jj]) * nx
                    for ii in range(span[s, 0]):
                        c = row + idx[s, 0, ii]
                        wt = w[s, 0, ii] * wyz
                        for q in range(k):
                            out[b, q] += wt * field[c, q]


@dataclass
class KernelCellMap:
    """Body-to-cell weights of the tensor-product kernel (bodies in the DEM's internal order).

    Attributes
    ----------
    sph_first : ndarray of int64, shape (B + 1,)
        Member spheres of body b are ``sph_first[b]:sph_first[b + 1]``.
    span : ndarray of int64, shape (S, 3)
        Cells the kernel of sphere s touches along each axis.
    index : ndarray of int64, shape (S, 3, W)
        Their indices along the axis, folded into the grid (periodic wrap, wall mirror).
    weight : ndarray, shape (S, 3, W)
        Their 1-D kernel masses; the z weights carry the sphere's share of its body.
    shape : tuple of int
        Cells of the grid along x, y, z.
    """

    sph_first: np.ndarray
    span: np.ndarray
    index: np.ndarray
    weight: np.ndarray
    shape: tuple

    @property
    def n_bodies(self):
        """Number of bodies."""
        return self.sph_first.shape[0] - 1

    @property
    def n_cells(self):
        """Cells of the grid."""
        return int(self.shape[0] * self.shape[1] * self.shape[2])

    def scatter(self, values):
        """Per-cell sums ``sum_b values_b w_bc``: (B,) or (B, k) -> (n_cells,) or (n_cells, k)."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        flat = padded_columns(v.reshape(v.shape[0], -1))
        out = np.zeros((self.n_cells, flat.shape[1]))
        nx, ny = int(self.shape[0]), int(self.shape[1])
        _scatter(self.sph_first, self.span, self.index, self.weight, nx, ny, flat, out)
        k = math.prod(v.shape[1:])
        return np.ascontiguousarray(out[:, :k]).reshape((self.n_cells,) + v.shape[1:])

    def gather(self, field):
        """Body averages ``sum_c w_bc field_c``: (n_cells,) or (n_cells, k) -> (B,) or (B, k)."""
        f = np.ascontiguousarray(field, dtype=np.float64)
        if f.shape[0] != self.n_cells:
            raise ValueError(f"field has {f.shape[0]} cells, the map {self.n_cells}")
        flat = padded_columns(f.reshape(f.shape[0], -1))
        out = np.empty((self.n_bodies, flat.shape[1]))
        nx, ny = int(self.shape[0]), int(self.shape[1])
        _gather(self.sph_first, self.span, self.index, self.weight, nx, ny, flat, out)
        k = math.prod(f.shape[1:])
        return np.ascontiguousarray(out[:, :k]).reshape((self.n_bodies,) + f.shape[1:])

    def row_sums(self):
        """Sum of each body's weights, shape (B,) (1 up to round-off)."""
        return self.gather(np.ones(self.n_cells))


def build_kernel_map(sph_pos, radius, sph_first, a, grid):
    """The :class:`KernelCellMap` of member spheres for a kernel of half-width ``a``.

    Parameters
    ----------
    sph_pos : ndarray, shape (S, 3)
        World centres of the member spheres, m.
    radius : ndarray, shape (S,)
        m (sets each member's share of its body's volume).
    sph_first : ndarray of int64, shape (B + 1,)
        Spheres of body b are ``sph_first[b]:sph_first[b + 1]``.
    a : float
        Half the kernel's support width, m.
    grid : coupling.physics.void_fraction.UniformGrid
    """
    pos = np.ascontiguousarray(sph_pos, dtype=np.float64)
    rad = np.ascontiguousarray(radius, dtype=np.float64)
    first = np.ascontiguousarray(sph_first, dtype=np.int64)
    body = np.repeat(np.arange(first.shape[0] - 1, dtype=np.int64), np.diff(first))
    n = pos.shape[0]
    width = _max_span(pos, a, grid.origin, grid.spacing) if n else 1
    span = np.zeros((n, 3), dtype=np.int64)
    index = np.zeros((n, 3, width), dtype=np.int64)
    weight = np.zeros((n, 3, width))
    if n:
        _axis_lists(
            pos,
            rad,
            first,
            body,
            a,
            grid.origin,
            grid.spacing,
            grid.shape,
            grid.periodic_flags,
            span,
            index,
            weight,
        )
    return KernelCellMap(first, span, index, weight, tuple(int(s) for s in grid.shape))

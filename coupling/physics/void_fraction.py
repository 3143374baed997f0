"""Particle-to-cell mapping on a uniform Cartesian fluid mesh: solid fraction, interpolation.

The coupled meshes are single-block ``blockMesh`` boxes, so a cell is found by arithmetic:
:class:`UniformGrid` holds the origin, cell size and cell counts, cell ``(i, j, k)`` has the
flat index ``(k * ny + j) * nx + i`` (x fastest, then y, then z: the order ``blockMesh``
writes one hex block in; :meth:`UniformGrid.from_poly_mesh` checks a real mesh against it
and raises :class:`NonUniformMeshError` when the mesh is not such a grid).

Every method builds one :class:`CellMap`: for each body a list of ``(cell, weight)`` pairs
whose weights are the fractions of the body's volume in each cell and sum to 1 for every
body (up to round-off). The body volume is ``pi / 6 d^3`` (``d`` the volume-equivalent
diameter), so the solid volume is conserved exactly (to round-off) in every mode, at walls
and across periodic boundaries. The same map then carries

* the solid fraction ``alphaSolid = sum_b V_b w_bc / V_cell`` (:meth:`CellMap.scatter`),
* the momentum exchange ``Ksl``/``Us`` of :mod:`coupling.physics.drag` (same weights), and
* the interpolation of cell fields to bodies ``u_b = sum_c w_bc u_c``
  (:meth:`CellMap.gather`: the transpose of the scatter, which is what makes the fluid's
  reaction force equal minus the sum of the particle drag forces to round-off).

Clumps: every member sphere is mapped; its share of the body volume is
``r_s^3 / sum_members r^3`` (overlaps inside one clump counted once by scaling each member by
clump volume / sum of member volumes). The total is exact; the overlap volume is moved from
the lens regions to the whole of each member, a displacement of at most one member radius.
``"exact"`` instead samples the union of the members directly.

Methods
-------
``"divided"`` (particles smaller than cells)
    Each sphere is represented by :data:`DIVIDED_POINTS` (29 equal-volume points, centre plus
    14 antipodal pairs, placed so that along each axis their coordinates are the 29 quantiles
    ``(k + 1/2) / 29`` of the ball's marginal volume distribution). For a cell face cutting a
    sphere the volume fraction on either side is therefore within ``1 / 58 = 1.7 %`` of the
    exact spherical cap (a bound by construction); measured for a sphere cut by a cell edge
    (two planes) the error is at most 6.0 % and by a corner (three planes) at most 8 % (rms
    2 %) of the sphere volume. Spheres wholly in one cell cost one entry. Points outside
    a wall are mirrored back in; periodic axes wrap.
``"kernel"`` (particles about a cell)
    The volume is spread with a tensor-product biweight kernel
    ``K(x) = k(x) k(y) k(z)``, ``k(s) = 15 / (16 a) (1 - s^2 / a^2)^2`` for ``|s| < a``,
    ``a = kernel_width / 2`` (so ``kernel_width`` is the diameter of the kernel's support).
    Each cell receives the exact integral of the kernel over the cell (from the kernel's
    closed-form primitive), so the weights are continuous in the particle position and sum
    to 1 for any width, even narrower than a cell. The part of the kernel beyond a wall is
    mirrored back into the domain (the image cell gets it); periodic axes wrap.
``"exact"`` (resolved particles spanning many cells)
    The union of a body's member spheres is sampled on ``n_sub^3`` points per cell (cells
    wholly inside one member or wholly outside all are classified without sampling; cells
    outside a wall are dropped). Given the body volumes, cells found full stay exactly full
    and the cut cells are scaled so that the body's weights sum to its volume: the sampling
    error changes where, not how much, volume is placed (sphere of radius 5.2 cells against
    30^3-point reference fractions: worst cell 7.4 % of a cell, sum of |errors| 0.9 % of the
    sphere at ``n_sub = 4``; 1.3 % and 0.2 % at ``n_sub = 8``), and the
    part of a body beyond a wall is put into its in-domain cut cells (renormalisation).
    :func:`sampled_volume_error` reports the raw sampled volume against ``V_b``.

The floor ``eps >= eps_min`` (:func:`apply_eps_floor`): cells whose solid fraction exceeds
``1 - eps_min`` are clipped and the excess is moved to their face neighbours in proportion
to their room, over a few sweeps; what cannot be placed is reported, never dropped silently.

Also :func:`trilinear` (cell-centre trilinear interpolation), offered for comparison with
the consistent :meth:`CellMap.gather`.

All kernels work on bodies in the DEM's internal order (``sim.bodies``, ``sim.sph_pos``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import prange

from coupling.physics.cell_index import fold, member_fraction, padded_columns
from coupling.physics.kernel_map import build_kernel_map
from dem.jit import kernel, parallel_kernel

#: Mapping methods.
METHODS = ("divided", "kernel", "exact")

# Quantile permutations of the 29-point set: point p has coordinate q[_DIVIDED_PERM[a, p]]
# along axis a, q the 29 marginal quantiles of the unit ball. Antipodal: perm[28 - p] =
# 28 - perm[p]; point 14 is the centre. Found by a seeded annealing search that minimises
# the worst error of the octant-type volume fractions {x_a > s, x_b > t} (4.2 %); all
# points lie within 0.958 of the centre.
_DIVIDED_PERM = np.array(
    [
        list(range(29)),
        [
            16,
            9,
            25,
            1,
            22,
            20,
            18,
            11,
            7,
            24,
            0,
            26,
            5,
            15,
            14,
            13,
            23,
            2,
            28,
            4,
            21,
            17,
            10,
            8,
            6,
            27,
            3,
            19,
            12,
        ],
        [
            6,
            19,
            13,
            16,
            17,
            21,
            26,
            1,
            23,
            3,
            10,
            24,
            28,
            8,
            14,
            20,
            0,
            4,
            18,
            25,
            5,
            27,
            2,
            7,
            11,
            12,
            15,
            9,
            22,
        ],
    ],
    dtype=np.int64,
)


def _ball_marginal_quantiles(n):
    """Return the ``n`` quantiles ``(k + 1/2) / n`` of the unit ball's marginal, shape (n,).

    The marginal CDF along an axis is ``F(x) = 1/2 + 3 x / 4 - x^3 / 4`` on [-1, 1]; it is
    inverted by Newton's method from ``x = 2 F - 1``.
    """
    target = (np.arange(n) + 0.5) / n
    x = 2.0 * target - 1.0
    for _ in range(50):
        f = 0.5 + 0.75 * x - 0.25 * x**3 - target
        x = np.clip(x - f / (0.75 * (1.0 - x**2) + 1e-300), -1.0, 1.0)
    return x


def divided_points(perm=None):
    """Return the unit-ball point set of the ``"divided"`` method, shape (N, 3).

    Parameters
    ----------
    perm : ndarray of int, shape (3, N), optional
        Quantile index of each point along each axis; default the built-in 29-point set.

    Returns
    -------
    ndarray, shape (N, 3)
        Offsets in units of the sphere radius; each point carries volume fraction ``1 / N``.
    """
    perm = _DIVIDED_PERM if perm is None else np.asarray(perm, dtype=np.int64)
    q = _ball_marginal_quantiles(perm.shape[1])
    return np.ascontiguousarray(q[perm].T)


#: The 29 equal-volume points of the ``"divided"`` method (unit ball), shape (29, 3).
DIVIDED_POINTS = divided_points()


class NonUniformMeshError(ValueError):
    """The OpenFOAM mesh is not a uniform Cartesian grid in blockMesh cell order."""


# --------------------------------------------------------------------------- grid


@dataclass(frozen=True)
class UniformGrid:
    """A uniform Cartesian cell grid, cells ordered x fastest, then y, then z.

    Attributes
    ----------
    origin : ndarray, shape (3,)
        Lower corner of the mesh, m.
    spacing : ndarray, shape (3,)
        Cell edge lengths, m.
    shape : ndarray of int64, shape (3,)
        Cells along x, y, z.
    periodic : ndarray of bool, shape (3,)
        Periodic axes (the others are walls: mapped volume is mirrored or renormalised).
    """

    origin: np.ndarray
    spacing: np.ndarray
    shape: np.ndarray
    periodic: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "origin", np.asarray(self.origin, dtype=np.float64).reshape(3))
        object.__setattr__(self, "spacing", np.asarray(self.spacing, dtype=np.float64).reshape(3))
        object.__setattr__(self, "shape", np.asarray(self.shape, dtype=np.int64).reshape(3))
        object.__setattr__(self, "periodic", np.asarray(self.periodic, dtype=bool).reshape(3))
        if np.any(self.spacing <= 0.0) or np.any(self.shape < 1):
            raise ValueError(f"bad grid: spacing {self.spacing}, shape {self.shape}")

    @classmethod
    def box(cls, lower, upper, shape, periodic=(False, False, False)):
        """Grid of ``shape`` cells filling the box ``[lower, upper]`` (m)."""
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        shape = np.asarray(shape, dtype=np.int64)
        return cls(lower, (upper - lower) / shape, shape, periodic)

    @property
    def n_cells(self):
        """Number of cells."""
        return int(np.prod(self.shape))

    @property
    def cell_volume(self):
        """Volume of one cell, m^3."""
        return float(np.prod(self.spacing))

    @property
    def upper(self):
        """Upper corner, m, shape (3,)."""
        return self.origin + self.spacing * self.shape

    @property
    def periodic_flags(self):
        """Periodic axes as int64 (3,) for the kernels."""
        return self.periodic.astype(np.int64)

    def cell_centres(self):
        """Cell centres in cell order, shape (n_cells, 3), m."""
        axes = [
            self.origin[a] + (np.arange(self.shape[a]) + 0.5) * self.spacing[a] for a in range(3)
        ]
        z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)

    @classmethod
    def from_poly_mesh(cls, mesh, periodic=None, rtol=1e-6):
        """The grid of a :class:`coupling.foam.fields.PolyMesh`, checked cell by cell.

        Parameters
        ----------
        mesh : coupling.foam.fields.PolyMesh
        periodic : sequence of 3 bool, optional
            Periodic axes; default: the axes normal to the mesh's ``cyclic`` patches.
        rtol : float
            Tolerance on centres and volumes, relative to the cell size.

        Raises
        ------
        NonUniformMeshError
            If the cells are not a uniform grid in x-fastest order.
        """
        centres, volumes = mesh.cell_centres_and_volumes()
        lo = mesh.points.min(axis=0)
        hi = mesh.points.max(axis=0)
        shape = []
        for a in range(3):
            c = np.sort(centres[:, a])
            gaps = np.diff(c)
            distinct = 1 + int(np.count_nonzero(gaps > rtol * max(hi[a] - lo[a], 1e-300)))
            shape.append(distinct)
        shape = np.array(shape, dtype=np.int64)
        if int(np.prod(shape)) != mesh.n_cells:
            raise NonUniformMeshError(
                f"mesh of {mesh.n_cells} cells is not a Cartesian grid "
                f"({shape[0]} x {shape[1]} x {shape[2]} distinct centre coordinates)"
            )
        if periodic is None:
            periodic = _cyclic_axes(mesh)
        grid = cls.box(lo, hi, shape, periodic)
        expect = grid.cell_centres()
        err = np.abs(centres - expect) / grid.spacing
        if err.max() > 1e-3:
            bad = int(np.argmax(err.max(axis=1)))
            raise NonUniformMeshError(
                f"cell {bad} centre {centres[bad]} is not at {expect[bad]} of a uniform "
                f"{shape[0]} x {shape[1]} x {shape[2]} grid in x-fastest (blockMesh) order"
            )
        vol_err = np.abs(volumes / grid.cell_volume - 1.0).max()
        if vol_err > max(rtol, 1e-9) * 1e3:
            raise NonUniformMeshError(f"cell volumes differ from a uniform grid by {vol_err:.3g}")
        return grid

    @classmethod
    def from_case(cls, case_dir, periodic=None):
        """The grid of an OpenFOAM case folder (``constant/polyMesh``); see from_poly_mesh."""
        from coupling.foam.fields import read_poly_mesh

        return cls.from_poly_mesh(read_poly_mesh(Path(case_dir)), periodic)


def _cyclic_axes(mesh):
    """Axes normal to the faces of the mesh's ``cyclic`` patches, bool (3,)."""
    out = np.zeros(3, dtype=bool)
    cyclic = [p for p in mesh.patches.values() if p.get("type") == "cyclic"]
    if not cyclic:
        return out
    _, areas = mesh.face_centres_and_areas()
    for patch in cyclic:
        start, n = int(patch["startFace"]), int(patch["nFaces"])
        if n == 0:
            continue
        s = np.abs(areas[start : start + n]).sum(axis=0)
        out[int(np.argmax(s))] = True
    return out


# --------------------------------------------------------------------------- cell map


@dataclass
class CellMap:
    """Body-to-cell weights in CSR form (bodies in the DEM's internal order).

    Attributes
    ----------
    body_start : ndarray of int64, shape (B + 1,)
        Entries of body b are ``body_start[b]:body_start[b + 1]``.
    cell : ndarray of int64, shape (nnz,)
        Flat cell index of each entry (a cell may appear more than once in one row).
    weight : ndarray, shape (nnz,)
        Fraction of the body's volume in that cell; each row sums to 1.
    n_cells : int
        Cells of the grid.
    """

    body_start: np.ndarray
    cell: np.ndarray
    weight: np.ndarray
    n_cells: int

    @property
    def n_bodies(self):
        """Number of bodies."""
        return self.body_start.shape[0] - 1

    def scatter(self, values):
        """Per-cell sums ``sum_b values_b w_bc``.

        Parameters
        ----------
        values : ndarray, shape (B,) or (B, k)

        Returns
        -------
        ndarray, shape (n_cells,) or (n_cells, k)
        """
        v = np.ascontiguousarray(values, dtype=np.float64)
        flat = padded_columns(v.reshape(v.shape[0], -1))
        out = np.zeros((self.n_cells, flat.shape[1]))
        _scatter(self.body_start, self.cell, self.weight, flat, out)
        k = math.prod(v.shape[1:])
        return np.ascontiguousarray(out[:, :k]).reshape((self.n_cells,) + v.shape[1:])

    def gather(self, field):
        """Body averages ``sum_c w_bc field_c`` (the transpose of :meth:`scatter`).

        Parameters
        ----------
        field : ndarray, shape (n_cells,) or (n_cells, k)

        Returns
        -------
        ndarray, shape (B,) or (B, k)
        """
        f = np.ascontiguousarray(field, dtype=np.float64)
        if f.shape[0] != self.n_cells:
            raise ValueError(f"field has {f.shape[0]} cells, the map {self.n_cells}")
        flat = padded_columns(f.reshape(f.shape[0], -1))
        out = np.empty((self.n_bodies, flat.shape[1]))
        _gather(self.body_start, self.cell, self.weight, flat, out)
        k = math.prod(f.shape[1:])
        return np.ascontiguousarray(out[:, :k]).reshape((self.n_bodies,) + f.shape[1:])

    def row_sums(self):
        """Sum of each body's weights, shape (B,) (1 up to round-off)."""
        return (
            np.add.reduceat(self.weight, self.body_start[:-1])
            if self.weight.size
            else (np.zeros(self.n_bodies))
        )


@kernel
def _scatter(body_start, cell, weight, values, out):
    for b in range(body_start.shape[0] - 1):
        for e in range(body_start[b], body_start[b + 1]):
            c = cell[e]
            w = weight[e]
            for k in range(values.shape[1]):
                out[c, k] += w * values[b, k]


@parallel_kernel
def _gather(body_start, cell, weight, field, out):
    for b in prange(body_start.shape[0] - 1):
        for k in range(field.shape[1]):
            out[b, k] = 0.0
        for e in range(body_start[b], body_start[b + 1]):
            c = cell[e]
            w = weight[e]
            for k in range(field.shape[1]):
                out[b, k] += w * field[c, k]


# --------------------------------------------------------------------------- helpers


# --------------------------------------------------------------------------- divided
#
# The points' coordinates along each axis are the sorted quantiles q (times r), so the local
# cell of every quantile along an axis follows from one merge of q with the cell boundaries;
# a point's local cell is then three table look-ups (no floating-point work per point).
# Spheres are processed in chunks so that each chunk owns its scratch tables.

_CHUNK = 256


@kernel
def _local_cells(x, r, q, origin, h, inv_h, ax, loc):
    """Cell range [lo, lo + span) of a sphere along ax; loc[k] = local cell of quantile k."""
    lo = int(math.floor((x - r - origin[ax]) * inv_h[ax]))
    hi = int(math.floor((x + r - origin[ax]) * inv_h[ax]))
    span = hi - lo + 1
    if span == 1:
        for k in range(q.shape[0]):
            loc[k] = 0
        return lo, 1
    m = 1
    bound = origin[ax] + (lo + 1) * h[ax]
    for k in range(q.shape[0]):
        xk = x + r * q[k]
        while m < span and xk >= bound:
            m += 1
            bound = origin[ax] + (lo + m) * h[ax]
        loc[k] = m - 1
    return lo, span


@parallel_kernel
def _divided_count(sph_pos, radius, origin, inv_h, n_p, counts):
    for s in prange(sph_pos.shape[0]):
        n = 1
        for ax in range(3):
            x = sph_pos[s, ax]
            r = radius[s]
            lo = int(math.floor((x - r - origin[ax]) * inv_h[ax]))
            hi = int(math.floor((x + r - origin[ax]) * inv_h[ax]))
            n *= hi - lo + 1
        counts[s] = n if n <= n_p else n_p


@parallel_kernel
def _divided_fill(
    sph_pos,
    radius,
    sph_first,
    sph_body,
    q,
    perm,
    origin,
    h,
    inv_h,
    shape,
    periodic,
    start,
    cell,
    weight,
):
    n_s = sph_pos.shape[0]
    n_p = perm.shape[1]
    n_chunks = (n_s + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        loc = np.empty((3, q.shape[0]), dtype=np.int64)
        for s in range(c * _CHUNK, min(n_s, (c + 1) * _CHUNK)):
            r = radius[s]
            share = member_fraction(sph_first, radius, s, sph_body[s])
            ix0, nx = _local_cells(sph_pos[s, 0], r, q, origin, h, inv_h, 0, loc[0])
            iy0, ny = _local_cells(sph_pos[s, 1], r, q, origin, h, inv_h, 1, loc[1])
            iz0, nz = _local_cells(sph_pos[s, 2], r, q, origin, h, inv_h, 2, loc[2])
            row = start[s]
            nbox = nx * ny * nz
            if nbox <= n_p:  # one entry per cell of the sphere's box (some may get 0)
                for e in range(nbox):
                    i = e % nx
                    j = (e // nx) % ny
                    k = e // (nx * ny)
                    gi = fold(i + ix0, shape[0], periodic[0])
                    gj = fold(j + iy0, shape[1], periodic[1])
                    gk = fold(k + iz0, shape[2], periodic[2])
                    cell[row + e] = (gk * shape[1] + gj) * shape[0] + gi
                    weight[row + e] = 0.0
                if nbox == 1:
                    weight[row] = share
                    continue
                for p in range(n_p):
                    i = loc[0, perm[0, p]]
                    j = loc[1, perm[1, p]]
                    k = loc[2, perm[2, p]]
                    weight[row + (k * ny + j) * nx + i] += share / n_p
            else:  # sphere larger than the cells: one entry per point
                for p in range(n_p):
                    i = loc[0, perm[0, p]]
                    j = loc[1, perm[1, p]]
                    k = loc[2, perm[2, p]]
                    gi = fold(i + ix0, shape[0], periodic[0])
                    gj = fold(j + iy0, shape[1], periodic[1])
                    gk = fold(k + iz0, shape[2], periodic[2])
                    cell[row + p] = (gk * shape[1] + gj) * shape[0] + gi
                    weight[row + p] = share / n_p


# --------------------------------------------------------------------------- kernel


# --------------------------------------------------------------------------- exact


@kernel
def _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, ax):
    lo = 1 << 60
    hi = -(1 << 60)
    for s in range(s0, s1):
        a = int(math.floor((sph_pos[s, ax] - radius[s] - origin[ax]) / h[ax]))
        b = int(math.floor((sph_pos[s, ax] + radius[s] - origin[ax]) / h[ax]))
        lo = min(lo, a)
        hi = max(hi, b)
    if not periodic[ax]:
        lo = max(lo, 0)
        hi = min(hi, shape[ax] - 1)
    return lo, hi


@kernel
def _cell_state(sph_pos, radius, s0, s1, xlo, ylo, zlo, h):
    """0: the cell box misses all members; 2: wholly inside one member; 1: partly."""
    touched = False
    for s in range(s0, s1):
        r = radius[s]
        cx = sph_pos[s, 0]
        cy = sph_pos[s, 1]
        cz = sph_pos[s, 2]
        dx = max(xlo - cx, 0.0, cx - xlo - h[0])
        dy = max(ylo - cy, 0.0, cy - ylo - h[1])
        dz = max(zlo - cz, 0.0, cz - zlo - h[2])
        if dx * dx + dy * dy + dz * dz >= r * r:
            continue
        touched = True
        fx = max(abs(xlo - cx), abs(xlo + h[0] - cx))
        fy = max(abs(ylo - cy), abs(ylo + h[1] - cy))
        fz = max(abs(zlo - cz), abs(zlo + h[2] - cz))
        if fx * fx + fy * fy + fz * fz <= r * r:
            return 2
    return 1 if touched else 0


@parallel_kernel
def _exact_count(sph_pos, radius, sph_first, origin, h, shape, periodic, counts):
    for b in prange(sph_first.shape[0] - 1):
        s0 = sph_first[b]
        s1 = sph_first[b + 1]
        ix0, ix1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 0)
        iy0, iy1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 1)
        iz0, iz1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 2)
        n = 0
        for k in range(iz0, iz1 + 1):
            for j in range(iy0, iy1 + 1):
                for i in range(ix0, ix1 + 1):
                    xlo = origin[0] + i * h[0]
                    ylo = origin[1] + j * h[1]
                    zlo = origin[2] + k * h[2]
                    if _cell_state(sph_pos, radius, s0, s1, xlo, ylo, zlo, h) > 0:
                        n += 1
        counts[b] = n


@parallel_kernel
def _exact_fill(
    sph_pos,
    radius,
    sph_first,
    target,
    n_sub,
    origin,
    h,
    shape,
    periodic,
    start,
    cell,
    weight,
    sampled,
):
    inv_n3 = 1.0 / (n_sub * n_sub * n_sub)
    for b in prange(sph_first.shape[0] - 1):
        s0 = sph_first[b]
        s1 = sph_first[b + 1]
        ix0, ix1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 0)
        iy0, iy1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 1)
        iz0, iz1 = _body_cell_range(sph_pos, radius, s0, s1, origin, h, shape, periodic, 2)
        e = start[b]
        full = 0.0
        part = 0.0
        for k in range(iz0, iz1 + 1):
            for j in range(iy0, iy1 + 1):
                for i in range(ix0, ix1 + 1):
                    xlo = origin[0] + i * h[0]
                    ylo = origin[1] + j * h[1]
                    zlo = origin[2] + k * h[2]
                    state = _cell_state(sph_pos, radius, s0, s1, xlo, ylo, zlo, h)
                    if state == 0:
                        continue
                    if state == 2:
                        frac = 1.0
                    else:
                        hits = 0
                        for a in range(n_sub):
                            z = zlo + (a + 0.5) * h[2] / n_sub
                            for bb in range(n_sub):
                                y = ylo + (bb + 0.5) * h[1] / n_sub
                                for c in range(n_sub):
                                    x = xlo + (c + 0.5) * h[0] / n_sub
                                    for s in range(s0, s1):
                                        dx = x - sph_pos[s, 0]
                                        dy = y - sph_pos[s, 1]
                                        dz = z - sph_pos[s, 2]
                                        if dx * dx + dy * dy + dz * dz < radius[s] ** 2:
                                            hits += 1
                                            break
                        frac = hits * inv_n3
                    gi = fold(i, shape[0], periodic[0])
                    gj = fold(j, shape[1], periodic[1])
                    gk = fold(k, shape[2], periodic[2])
                    cell[e] = (gk * shape[1] + gj) * shape[0] + gi
                    weight[e] = frac
                    if frac == 1.0:
                        full += frac
                    else:
                        part += frac
                    e += 1
        total = full + part
        sampled[b] = total
        if total > 0.0:
            # full cells stay full; the cut cells absorb the sampling and wall deficit
            t = target[b] if target[b] > 0.0 else total
            f_part = (t - full) / part if (part > 0.0 and t > full) else t / total
            f_full = 1.0 if (part > 0.0 and t > full) else t / total
            for q in range(start[b], e):
                scale = f_full if weight[q] == 1.0 else f_part
                weight[q] *= scale / t
        elif e > start[b]:
            # body smaller than the sub-samples: all of it to the cell of its first centre
            home = -1
            for ax in range(3):
                i = int(math.floor((sph_pos[s0, ax] - origin[ax]) / h[ax]))
                i = fold(i, shape[ax], periodic[ax])
                home = i if ax == 0 else home + i * (shape[0] if ax == 1 else shape[0] * shape[1])
            found = False
            for q in range(start[b], e):
                weight[q] = 1.0 if (cell[q] == home and not found) else 0.0
                found = found or cell[q] == home
            if not found:
                for q in range(start[b], e):
                    weight[q] = 1.0 / (e - start[b])


# --------------------------------------------------------------------------- builder


class VoidFraction:
    """Builds the body-to-cell map of one method and the fields that follow from it.

    Parameters
    ----------
    grid : UniformGrid
    method : str
        ``"divided"``, ``"kernel"`` or ``"exact"`` (see the module docstring).
    eps_min : float
        Floor on the fluid fraction, in (0, 1).
    kernel_width : float, optional
        Support diameter of the ``"kernel"`` method, m (required for it).
    n_sub : int
        Sub-samples per cell edge for ``"exact"`` (n_sub^3 per cut cell).
    perm : ndarray of int, shape (3, N), optional
        Point set of ``"divided"`` as quantile indices (see :func:`divided_points`);
        default the built-in 29-point set :data:`DIVIDED_POINTS`.
    """

    def __init__(self, grid, method="divided", eps_min=0.3, kernel_width=None, n_sub=4, perm=None):
        if method not in METHODS:
            raise ValueError(f"void fraction method {method!r} not in {METHODS}")
        if not 0.0 < eps_min < 1.0:
            raise ValueError(f"eps_min must be in (0, 1), got {eps_min}")
        if method == "kernel" and (kernel_width is None or not kernel_width > 0.0):
            raise ValueError("the 'kernel' method needs kernel_width > 0 (m)")
        self.grid = grid
        self.method = method
        self.eps_min = float(eps_min)
        self.kernel_width = None if kernel_width is None else float(kernel_width)
        self.n_sub = int(n_sub)
        if self.n_sub < 1:
            raise ValueError("n_sub must be >= 1")
        self.perm = np.ascontiguousarray(_DIVIDED_PERM if perm is None else perm, dtype=np.int64)
        if self.perm.ndim != 2 or self.perm.shape[0] != 3:
            raise ValueError("perm must have shape (3, N)")
        self.quantiles = _ball_marginal_quantiles(self.perm.shape[1])
        self.last_sampled = None

    def build(self, sph_pos, radius, sph_first, body_volume=None):
        """The map of bodies made of member spheres (a :class:`CellMap`; for ``"kernel"`` a
        :class:`coupling.physics.kernel_map.KernelCellMap`, the same weights in product form).

        Parameters
        ----------
        sph_pos : ndarray, shape (S, 3)
            World centres of the member spheres, m.
        radius : ndarray, shape (S,)
            m.
        sph_first : ndarray of int64, shape (B + 1,)
            Spheres of body b are ``sph_first[b]:sph_first[b + 1]``.
        body_volume : ndarray, shape (B,), optional
            m^3; used by ``"exact"`` only: full cells stay full and the cut cells absorb the
            difference between the sampled and the true volume (default: the sampled volume).
        """
        g = self.grid
        pos = np.ascontiguousarray(sph_pos, dtype=np.float64)
        rad = np.ascontiguousarray(radius, dtype=np.float64)
        first = np.ascontiguousarray(sph_first, dtype=np.int64)
        if self.method == "kernel":  # product form: it needs none of the tables below
            return build_kernel_map(pos, rad, first, 0.5 * self.kernel_width, g)
        counts_sph = np.diff(first)
        body = np.repeat(np.arange(first.shape[0] - 1, dtype=np.int64), counts_sph)
        per = g.periodic_flags
        if self.method == "exact":
            counts = np.empty(first.shape[0] - 1, dtype=np.int64)
            _exact_count(pos, rad, first, g.origin, g.spacing, g.shape, per, counts)
            start = np.zeros(counts.shape[0] + 1, dtype=np.int64)
            np.cumsum(counts, out=start[1:])
            cell = np.empty(start[-1], dtype=np.int64)
            weight = np.empty(start[-1])
            sampled = np.empty(counts.shape[0])
            if body_volume is None:
                target = np.full(counts.shape[0], -1.0)
            else:
                target = np.asarray(body_volume, dtype=np.float64) / g.cell_volume
            _exact_fill(
                pos,
                rad,
                first,
                target,
                self.n_sub,
                g.origin,
                g.spacing,
                g.shape,
                per,
                start,
                cell,
                weight,
                sampled,
            )
            self.last_sampled = sampled * g.cell_volume
            empty = np.flatnonzero(np.diff(start) == 0)
            if empty.size:
                raise ValueError(f"body {int(empty[0])} touches no cell (outside the mesh?)")
            return CellMap(start, cell, weight, g.n_cells)
        counts = np.empty(pos.shape[0], dtype=np.int64)
        _divided_count(pos, rad, g.origin, 1.0 / g.spacing, self.perm.shape[1], counts)
        start = np.zeros(pos.shape[0] + 1, dtype=np.int64)
        np.cumsum(counts, out=start[1:])
        cell = np.empty(start[-1], dtype=np.int64)
        weight = np.empty(start[-1])
        _divided_fill(
            pos,
            rad,
            first,
            body,
            self.quantiles,
            self.perm,
            g.origin,
            g.spacing,
            1.0 / g.spacing,
            g.shape,
            per,
            start,
            cell,
            weight,
        )
        return CellMap(np.ascontiguousarray(start[first]), cell, weight, g.n_cells)

    def build_for(self, sim):
        """The :class:`CellMap` of a :class:`dem.simulation.Simulation` (internal order)."""
        return self.build(
            sim.sph_pos, sim.spheres.radius, sim.spheres.first, body_volumes(sim.bodies.diameter)
        )

    def alpha_solid(self, cell_map, body_volume):
        """Solid volume fraction per cell (before the floor), shape (n_cells,).

        Parameters
        ----------
        cell_map : CellMap
        body_volume : ndarray, shape (B,)
            Body volumes, m^3 (``pi / 6 d^3``).
        """
        return cell_map.scatter(np.asarray(body_volume, dtype=np.float64)) / self.grid.cell_volume

    def fluid_fraction(self, cell_map, body_volume):
        """eps per cell with the floor applied; returns an :class:`EpsFloorResult`."""
        return apply_eps_floor(self.alpha_solid(cell_map, body_volume), self.grid, self.eps_min)


def body_volumes(diameter):
    """Volumes ``pi / 6 d^3`` of bodies of volume-equivalent diameter d (m), m^3."""
    d = np.asarray(diameter, dtype=np.float64)
    return np.pi / 6.0 * d**3


def sampled_volume_error(vf, body_volume):
    """Relative error of the last ``"exact"`` sampled volumes against the true ones, (B,)."""
    if vf.last_sampled is None:
        raise ValueError("no 'exact' map built yet")
    return vf.last_sampled / np.asarray(body_volume) - 1.0


# --------------------------------------------------------------------------- eps floor


@dataclass
class EpsFloorResult:
    """The fluid fraction after the floor, and what the floor did.

    Attributes
    ----------
    eps : ndarray, shape (n_cells,)
        ``1 - alpha_solid``, at least ``eps_min``.
    alpha_solid : ndarray, shape (n_cells,)
        Solid fraction after clipping and redistribution.
    clipped_volume : float
        Solid volume above ``1 - eps_min`` before redistribution, m^3.
    unplaced_volume : float
        Part of it that found no room within the sweeps (lost from alpha_solid), m^3.
    n_clipped_cells : int
        Cells that were over the limit.
    """

    eps: np.ndarray
    alpha_solid: np.ndarray
    clipped_volume: float
    unplaced_volume: float
    n_clipped_cells: int


@kernel
def _neighbours(c, shape, periodic, out):
    """Face neighbours of cell c (walls skipped, periodic axes wrapped) into out; count."""
    nx = shape[0]
    ny = shape[1]
    ijk = np.empty(3, dtype=np.int64)
    ijk[0] = c % nx
    ijk[1] = (c // nx) % ny
    ijk[2] = c // (nx * ny)
    n = 0
    for d in range(6):
        ax = d // 2
        idx = ijk[ax] + (1 if d % 2 == 0 else -1)
        if idx < 0 or idx >= shape[ax]:
            if not periodic[ax] or shape[ax] < 3:
                continue
            idx = idx % shape[ax]
        old = ijk[ax]
        ijk[ax] = idx
        out[n] = (ijk[2] * ny + ijk[1]) * nx + ijk[0]
        ijk[ax] = old
        n += 1
    return n


@kernel
def _redistribute(alpha, shape, periodic, alpha_max, max_sweeps):
    """Move solid above alpha_max to face neighbours in proportion to their room.

    Returns the excess (in cell volumes) left after max_sweeps sweeps (then clipped).
    """
    nb = np.empty(6, dtype=np.int64)
    room = np.empty(6)
    for _ in range(max_sweeps):
        moved = False
        for c in range(alpha.shape[0]):
            excess = alpha[c] - alpha_max
            if excess <= 0.0:
                continue
            n = _neighbours(c, shape, periodic, nb)
            total = 0.0
            for q in range(n):
                room[q] = max(alpha_max - alpha[nb[q]], 0.0)
                total += room[q]
            if total <= 0.0:
                continue
            give = min(excess, total)
            f = give / total
            for q in range(n):
                alpha[nb[q]] += f * room[q]
            alpha[c] -= give
            moved = True
        if not moved:
            break
    left = 0.0
    for c in range(alpha.shape[0]):
        if alpha[c] > alpha_max:
            left += alpha[c] - alpha_max
            alpha[c] = alpha_max
    return left


def apply_eps_floor(alpha_solid, grid, eps_min, max_sweeps=20):
    """Clip the solid fraction at ``1 - eps_min`` and move the excess to neighbours.

    Parameters
    ----------
    alpha_solid : ndarray, shape (n_cells,)
    grid : UniformGrid
    eps_min : float
    max_sweeps : int
        Sweeps of the neighbour redistribution; what is still over the limit after them is
        clipped and reported as ``unplaced_volume``.

    Returns
    -------
    EpsFloorResult
    """
    alpha = np.array(alpha_solid, dtype=np.float64)
    alpha_max = 1.0 - float(eps_min)
    over = alpha > alpha_max
    clipped = float(np.sum(alpha[over] - alpha_max)) * grid.cell_volume
    left = 0.0
    if over.any():
        left = _redistribute(alpha, grid.shape, grid.periodic_flags, alpha_max, int(max_sweeps))
    return EpsFloorResult(
        eps=1.0 - alpha,
        alpha_solid=alpha,
        clipped_volume=clipped,
        unplaced_volume=float(left) * grid.cell_volume,
        n_clipped_cells=int(np.count_nonzero(over)),
    )


# --------------------------------------------------------------------------- trilinear


@parallel_kernel
def _trilinear(field, points, origin, h, shape, periodic, out):
    for p in prange(points.shape[0]):
        idx = np.empty((3, 2), dtype=np.int64)
        t = np.empty(3)
        for ax in range(3):
            s = (points[p, ax] - origin[ax]) / h[ax] - 0.5
            i0 = int(math.floor(s))
            frac = s - i0
            n = shape[ax]
            if periodic[ax]:
                idx[ax, 0] = i0 % n
                idx[ax, 1] = (i0 + 1) % n
            else:
                if i0 < 0:
                    i0 = 0
                    frac = 0.0
                elif i0 >= n - 1:
                    i0 = n - 1
                    frac = 0.0
                idx[ax, 0] = i0
                idx[ax, 1] = min(i0 + 1, n - 1)
            t[ax] = frac
        for k in range(field.shape[1]):
            out[p, k] = 0.0
        for c in range(8):
            a = c & 1
            b = (c >> 1) & 1
            d = (c >> 2) & 1
            w = (
                (t[0] if a else 1.0 - t[0])
                * (t[1] if b else 1.0 - t[1])
                * (t[2] if d else 1.0 - t[2])
            )
            cell = (idx[2, d] * shape[1] + idx[1, b]) * shape[0] + idx[0, a]
            for k in range(field.shape[1]):
                out[p, k] += w * field[cell, k]


def trilinear(grid, field, points):
    """Trilinear interpolation of a cell field on the cell-centre grid.

    Periodic axes wrap; near a wall (within half a cell) the value is held constant.

    Parameters
    ----------
    grid : UniformGrid
    field : ndarray, shape (n_cells,) or (n_cells, k)
    points : ndarray, shape (P, 3)
        m.

    Returns
    -------
    ndarray, shape (P,) or (P, k)
    """
    f = np.ascontiguousarray(field, dtype=np.float64)
    flat = f.reshape(f.shape[0], -1)
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty((pts.shape[0], flat.shape[1]))
    _trilinear(flat, pts, grid.origin, grid.spacing, grid.shape, grid.periodic_flags, out)
    return out.reshape((pts.shape[0],) + f.shape[1:])

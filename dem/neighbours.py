"""Linked cells and a Verlet half list with a skin, and contact history across rebuilds.

The list holds every sphere pair (i < j, different bodies) whose gap is below the skin,
in CSR form: ``row_start`` (S + 1,) and ``neighbours`` (P,), j ascending within each row.
It is rebuilt when some sphere has moved more than half the skin since the last build, so
no contact can be missed in between. Periodicity along y uses the minimum image.

Cells and reach: the cells are 1, 2 or 3 times finer than the largest cut-off (largest
diameter + skin), and sphere i scans, along each axis, the cells within
``ceil((r_i + r_max + skin) / h)`` of its own (``h`` that axis's cell size): the farthest a
partner's cell can be. Finer cells let a small sphere of a wide mixture look at fewer
candidates, coarser ones cost fewer cell rows per sphere; which wins depends on the bed
(pair search per sphere, one thread, 2026-12-25, cells 1 / 2 / 3 times finer: the quick
gravel's packed clumps, members 23-106 mm, 4590 / 3960 / 3400 ns; the paper slice's
collapsing spheres, 40-120 mm, 1640 / 1800 / 1970 ns; a settled bed of equal spheres 510 /
760 / 1040 ns). So the list times each division on its builds 2 to 4 and keeps the fastest,
and tries again every :data:`RETUNE_EVERY` builds (a packing turns into a flow). The list is
the same set of pairs, rows sorted, whatever the cells (the memory order of the bodies keeps
to cells of the cut-off: ``cutoff_n_cells``), so the choice, which follows the machine's
timing, never changes a result: a run is the same bit for bit. The rows are filled in one
pass into the room the last build needed, plus a quarter, and compacted; only a build where
some row outgrows it scans a second time.

Which cells a sphere scans on cells of the cut-off (the device path, :mod:`dem.cuda`, with
:func:`cell_offsets`; the list here does the same with its reach, :func:`reach_offsets`):
along a non-periodic axis the cells -1, 0 and +1 from its own that exist, whatever the
number of cells (with 2 cells a half-list pair whose lower-index sphere sits in the upper
cell needs the offset -1); along the periodic axis -1, 0, +1 modulo the count when there are
3 cells or more, else each of the 1 or 2 cells exactly once (offsets -1 and +1 name the same
cell there).

The contact history of the old list is carried to the new one by a merge of the two sorted
rows (history of pairs that are no longer listed is dropped: they are apart by more than
the skin, so their springs were already zero).
"""

import math
import time

import numpy as np
from numba import prange

from dem.jit import kernel, parallel_kernel

#: Cells per largest cut-off (largest diameter + skin) along each axis that the list tries,
#: one per build, and the one it starts with (the last).
CELL_DIVISIONS = (1, 2, 3)
#: Builds between two rounds of trials of :data:`CELL_DIVISIONS` (the first round: builds
#: 2 to 4).
RETUNE_EVERY = 400
#: Smallest room per row of the one-pass build (partners j > i of one sphere).
ROW_CAPACITY_MIN = 16


@kernel
def _cell_of(x, y, z, lower, inv_cell, n_cells, period_y):
    cx = int(math.floor((x - lower[0]) * inv_cell[0]))
    yy = y - lower[1]
    if period_y > 0.0:
        yy -= period_y * math.floor(yy / period_y)
    cy = int(math.floor(yy * inv_cell[1]))
    cz = int(math.floor((z - lower[2]) * inv_cell[2]))
    cx = min(max(cx, 0), n_cells[0] - 1)
    cy = min(max(cy, 0), n_cells[1] - 1)
    cz = min(max(cz, 0), n_cells[2] - 1)
    return cx, cy, cz


@kernel
def cell_offsets(n, periodic):
    """Range of cell offsets to scan along one axis (see the module docstring).

    Parameters
    ----------
    n : int
        Number of cells along the axis (>= 1).
    periodic : bool
        Whether the axis is periodic.

    Returns
    -------
    tuple of int
        (first, last) offsets, inclusive: (-1, 1), or (0, n - 1) along a periodic axis of
        fewer than 3 cells. Along a non-periodic axis the caller skips the cells that do not
        exist.
    """
    if periodic and n < 3:
        return 0, n - 1
    return -1, 1


@kernel
def reach_offsets(n, periodic, reach):
    """Range of cell offsets to scan along one axis for a reach of ``reach`` cells.

    Parameters
    ----------
    n : int
        Number of cells along the axis (>= 1).
    periodic : bool
        Whether the axis is periodic.
    reach : int
        Cells each way (>= 1).

    Returns
    -------
    tuple of int
        (first, last) offsets, inclusive: (-reach, reach), or (0, n - 1) along a periodic
        axis of fewer than ``2 reach + 1`` cells (each cell once, modulo n). Along a
        non-periodic axis the caller skips the cells that do not exist.
    """
    if periodic and n < 2 * reach + 1:
        return 0, n - 1
    return -reach, reach


@kernel
def bin_spheres(sph_pos, lower, inv_cell, n_cells, period_y, cell_start, cell_items):
    """Counting sort of spheres into cells (cell index = (cz * ny + cy) * nx + cx).

    Parameters
    ----------
    sph_pos : ndarray, shape (S, 3)
    lower : ndarray, shape (3,)
        Lower corner of the grid, m.
    inv_cell : ndarray, shape (3,)
        Inverse cell sizes, 1/m.
    n_cells : ndarray, shape (3,), int64
    period_y : float
    cell_start : ndarray, shape (C + 1,), int64
        Output: offsets into ``cell_items``.
    cell_items : ndarray, shape (S,), int64
        Output: sphere indices grouped by cell.
    """
    n = sph_pos.shape[0]
    n_total = n_cells[0] * n_cells[1] * n_cells[2]
    cell_of = np.empty(n, dtype=np.int64)
    counts = np.zeros(n_total + 1, dtype=np.int64)
    for s in range(n):
        cx, cy, cz = _cell_of(
            sph_pos[s, 0], sph_pos[s, 1], sph_pos[s, 2], lower, inv_cell, n_cells, period_y
        )
        c = (cz * n_cells[1] + cy) * n_cells[0] + cx
        cell_of[s] = c
        counts[c + 1] += 1
    for c in range(n_total):
        counts[c + 1] += counts[c]
    for c in range(n_total + 1):
        cell_start[c] = counts[c]
    for s in range(n):
        c = cell_of[s]
        cell_items[counts[c]] = s
        counts[c] += 1


@parallel_kernel
def _scan_pairs(
    sph_xyzr,
    sph_body,
    lower,
    inv_cell,
    n_cells,
    period_y,
    skin,
    cell_start,
    cell_items,
    row_start,
    neighbours,
    capacity,
    counts,
):
    """One pass over the cells around every sphere: count its row and fill it (sorted).

    Parameters
    ----------
    sph_xyzr : ndarray, shape (S, 4)
        Sphere centres (m) and radii (m) side by side: one cache line per candidate.
    sph_body : ndarray, shape (S,)
        Body of each sphere (pairs of one body are not listed).
    lower, inv_cell, n_cells, period_y
        The cell grid (:func:`bin_spheres`).
    skin : float
        Verlet skin, m.
    cell_start, cell_items : ndarray
        The cell list of the same positions (:func:`bin_spheres`).
    row_start : ndarray, shape (S + 1,), int64
        Where each row starts in ``neighbours``.
    neighbours : ndarray, shape (P,), int32
        Output: the partners j > i of each row, ascending, where the row has at most
        ``capacity`` of them (a longer row is counted, not written).
    capacity : int
        Room of each row in ``neighbours`` (0: count only).
    counts : ndarray, shape (S,), int64
        Output: the row lengths.
    """
    n = sph_xyzr.shape[0]
    half_period = 0.5 * period_y
    r_max = 0.0
    for i in range(n):
        r_max = max(r_max, sph_xyzr[i, 3])
    for i in prange(n):
        xi = sph_xyzr[i, 0]
        yi = sph_xyzr[i, 1]
        zi = sph_xyzr[i, 2]
        ri = sph_xyzr[i, 3]
        bi = sph_body[i]
        cx, cy, cz = _cell_of(xi, yi, zi, lower, inv_cell, n_cells, period_y)
        # the farthest cell a partner within ri + r_max + skin can sit in, per axis
        reach = ri + r_max + skin
        kx = max(1, int(math.ceil(reach * inv_cell[0])))
        ky = max(1, int(math.ceil(reach * inv_cell[1])))
        kz = max(1, int(math.ceil(reach * inv_cell[2])))
        oy_lo, oy_hi = reach_offsets(n_cells[1], period_y > 0.0, ky)
        k = 0
        base = row_start[i]
        for oz in range(-kz, kz + 1):
            z_c = cz + oz
            if z_c < 0 or z_c >= n_cells[2]:
                continue
            for oy in range(oy_lo, oy_hi + 1):
                y_c = cy + oy
                if period_y > 0.0:
                    y_c = y_c % n_cells[1]
                elif y_c < 0 or y_c >= n_cells[1]:
                    continue
                # the cells cx - kx ... cx + kx of this row are consecutive in cell_items
                row = (z_c * n_cells[1] + y_c) * n_cells[0]
                x_lo = max(cx - kx, 0)
                x_hi = min(cx + kx, n_cells[0] - 1)
                for q in range(cell_start[row + x_lo], cell_start[row + x_hi + 1]):
                    j = cell_items[q]
                    if j <= i:
                        continue
                    dx = sph_xyzr[j, 0] - xi
                    dy = sph_xyzr[j, 1] - yi
                    dz = sph_xyzr[j, 2] - zi
                    # minimum image: the same as dy -= period_y * rint(dy / period_y), whose
                    # result differs from dy only where |dy| > period_y / 2
                    if period_y > 0.0 and abs(dy) > half_period:
                        dy -= period_y * np.rint(dy / period_y)
                    cut = ri + sph_xyzr[j, 3] + skin
                    if dx * dx + dy * dy + dz * dz < cut * cut and sph_body[j] != bi:
                        if k < capacity:
                            neighbours[base + k] = j
                        k += 1
        counts[i] = k
        if k <= capacity:
            # insertion sort of the row (rows are short)
            for a in range(base + 1, base + k):
                v = neighbours[a]
                b = a - 1
                while b >= base and neighbours[b] > v:
                    neighbours[b + 1] = neighbours[b]
                    b -= 1
                neighbours[b + 1] = v


@parallel_kernel
def compact_rows(buffer, rows, start, out):
    """Copy each row ``buffer[rows[i]:rows[i] + n_i]`` to ``out[start[i]:start[i + 1]]``
    (``n_i = start[i + 1] - start[i]``)."""
    n = start.shape[0] - 1
    for i in prange(n):
        src = rows[i]
        for p in range(start[i], start[i + 1]):
            out[p] = buffer[src + p - start[i]]


@parallel_kernel
def carry_history(old_start, old_nbr, old_hist, new_start, new_nbr, new_hist):
    """Copy the history of pairs present in both lists (rows sorted, same sphere indexing).

    Parameters
    ----------
    old_start, old_nbr, old_hist : ndarray
        Old CSR list and its history (P_old, H).
    new_start, new_nbr : ndarray
        New CSR list.
    new_hist : ndarray, shape (P_new, H)
        Output, zero where the pair is new.
    """
    n = new_start.shape[0] - 1
    h = new_hist.shape[1]
    for i in prange(n):
        a = old_start[i]
        a_end = old_start[i + 1]
        for p in range(new_start[i], new_start[i + 1]):
            j = new_nbr[p]
            while a < a_end and old_nbr[a] < j:
                a += 1
            if a < a_end and old_nbr[a] == j:
                for k in range(h):
                    new_hist[p, k] = old_hist[a, k]
            else:
                for k in range(h):
                    new_hist[p, k] = 0.0


@kernel
def remap_history(old_start, old_nbr, old_hist, new_index, n_new):
    """Re-index the active contacts of an old list after spheres were renumbered.

    Parameters
    ----------
    old_start, old_nbr, old_hist : ndarray
        Old CSR list in the old numbering and its history (P, H).
    new_index : ndarray, shape (S,), int64
        New number of each old sphere.
    n_new : int
        Number of spheres.

    Returns
    -------
    tuple of ndarray
        (row_start (S + 1,), neighbours (Q,), hist (Q, H)) of the active contacts (non-zero
        history) in the new numbering, rows sorted, ready for :func:`carry_history`.
    """
    h = old_hist.shape[1]
    n_old = old_start.shape[0] - 1
    active = 0
    for p in range(old_nbr.shape[0]):
        for k in range(h):
            if old_hist[p, k] != 0.0:
                active += 1
                break
    a_arr = np.empty(active, dtype=np.int64)
    b_arr = np.empty(active, dtype=np.int64)
    src = np.empty(active, dtype=np.int64)
    sign = np.empty(active, dtype=np.float64)
    q = 0
    for i in range(n_old):
        for p in range(old_start[i], old_start[i + 1]):
            nz = False
            for k in range(h):
                if old_hist[p, k] != 0.0:
                    nz = True
                    break
            if not nz:
                continue
            a = new_index[i]
            b = new_index[old_nbr[p]]
            if a < b:
                a_arr[q] = a
                b_arr[q] = b
                sign[q] = 1.0
            else:
                a_arr[q] = b
                b_arr[q] = a
                sign[q] = -1.0  # i and j swap roles: the history vectors flip
            src[q] = p
            q += 1
    order = np.argsort(a_arr * n_new + b_arr)
    row_start = np.zeros(n_new + 1, dtype=np.int64)
    for q in range(active):
        row_start[a_arr[q] + 1] += 1
    for i in range(n_new):
        row_start[i + 1] += row_start[i]
    nbr = np.empty(active, dtype=np.int32)
    hist = np.empty((active, h), dtype=np.float64)
    for r in range(active):
        q = order[r]
        nbr[r] = b_arr[q]
        for k in range(h):
            hist[r, k] = sign[q] * old_hist[src[q], k]
    return row_start, nbr, hist


@parallel_kernel
def max_displacement_sq(sph_pos, ref_pos, period_y):
    """Largest squared displacement of any sphere since the reference positions, m^2."""
    n = sph_pos.shape[0]
    out = np.zeros(n)
    for s in prange(n):
        dx = sph_pos[s, 0] - ref_pos[s, 0]
        dy = sph_pos[s, 1] - ref_pos[s, 1]
        dz = sph_pos[s, 2] - ref_pos[s, 2]
        if period_y > 0.0:
            dy -= period_y * np.rint(dy / period_y)
        out[s] = dx * dx + dy * dy + dz * dz
    return out.max() if n > 0 else 0.0


class VerletList:
    """Owns the cell grid, the half list, its history and the rebuild trigger.

    Parameters
    ----------
    lower, upper : array_like, shape (3,)
        Grid box, m (spheres outside it are binned into the boundary cells: correct, only
        slower).
    max_diameter : float
        Largest sphere diameter, m.
    skin : float
        Verlet skin, m.
    period_y : float
        Period along y (m), 0 if not periodic.
    history_width : int
        3 (tangential spring) or 6 (with rolling spring).
    """

    def __init__(self, lower, upper, max_diameter, skin, period_y, history_width):
        self.lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        self.skin = float(skin)
        self.period_y = float(period_y)
        cut = max_diameter + skin
        extent = upper - self.lower
        if self.period_y > 0.0:
            if self.period_y < 2.0 * cut:
                raise ValueError(
                    f"periodic width {self.period_y:.4g} m is below twice the neighbour "
                    f"cut-off {cut:.4g} m (largest diameter + skin): widen the slice"
                )
        self._cut = cut
        self._extent = extent
        #: cells per cut-off of the list's grid now, and the last search time of each (s)
        self.division = CELL_DIVISIONS[-1]
        self.search_time = {}
        self.use_division(self.division)
        #: the grid of cells of the cut-off (at least one per axis, at most ~8 M): it orders
        #: the bodies in memory (:meth:`dem.simulation.Simulation._spatial_sort`), independent
        #: of the list's finer cells, so the memory order and every sum stay the same, and the
        #: device path (:mod:`dem.cuda`) scans it one cell each way
        n_cut = np.maximum(np.floor(extent / cut).astype(np.int64), 1)
        while np.prod(n_cut) > 8_000_000:
            n_cut = np.maximum(n_cut // 2, 1)
        self.cutoff_n_cells = n_cut
        self.cutoff_inv_cell = n_cut / extent
        self.history_width = history_width
        self.row_start = None
        self.neighbours = np.zeros(0, dtype=np.int32)
        self.hist = np.zeros((0, history_width))
        self.ref_pos = None
        self.n_builds = 0
        self._row_capacity = ROW_CAPACITY_MIN

    def use_division(self, division):
        """Set the list's grid to ``division`` cells per cut-off along each axis (capped at
        ~8 M cells; coarser cells stay correct)."""
        n = np.maximum(np.floor(self._extent * division / self._cut).astype(np.int64), 1)
        while np.prod(n) > 8_000_000:
            n = np.maximum(n // 2, 1)
        self.division = division
        self.n_cells = n
        self.inv_cell = n / self._extent
        self.cell_start = np.zeros(int(np.prod(n)) + 1, dtype=np.int64)

    def _pick_division(self):
        """Before a build: the next division on trial, or, after a round, the fastest."""
        k = (self.n_builds - 1) % RETUNE_EVERY
        if self.n_builds >= 1 and k < len(CELL_DIVISIONS):
            self.use_division(CELL_DIVISIONS[k])
        elif self.n_builds >= 1 and k == len(CELL_DIVISIONS):
            self.use_division(min(self.search_time, key=self.search_time.get))

    def needs_rebuild(self, sph_pos):
        """True when some sphere moved more than half the skin since the last build."""
        if self.ref_pos is None or self.ref_pos.shape != sph_pos.shape:
            return True
        d2 = max_displacement_sq(sph_pos, self.ref_pos, self.period_y)
        return d2 > (0.5 * self.skin) ** 2

    def build(self, sph_pos, sph_radius, sph_body, new_index=None):
        """Rebuild the list; ``new_index`` renumbers the old history after a spatial sort."""
        self._pick_division()
        t_search = time.perf_counter()
        n = sph_pos.shape[0]
        items = np.empty(n, dtype=np.int64)
        bin_spheres(
            sph_pos,
            self.lower,
            self.inv_cell,
            self.n_cells,
            self.period_y,
            self.cell_start,
            items,
        )
        counts = np.zeros(n, dtype=np.int64)
        start = np.zeros(n + 1, dtype=np.int64)
        xyzr = np.empty((n, 4))
        xyzr[:, :3] = sph_pos
        xyzr[:, 3] = sph_radius
        args = (
            xyzr,
            sph_body,
            self.lower,
            self.inv_cell,
            self.n_cells,
            self.period_y,
            self.skin,
            self.cell_start,
            items,
        )
        # one pass into rows of the room the last build needed (plus a margin), compacted;
        # a second, exact pass only if some row overflowed
        cap = self._row_capacity
        rows = np.arange(0, (n + 1) * cap, cap, dtype=np.int64)
        buffer = np.empty(n * cap, dtype=np.int32)
        _scan_pairs(*args, rows, buffer, cap, counts)
        np.cumsum(counts, out=start[1:])
        longest = int(counts.max()) if n else 0
        if longest <= cap:
            nbr = np.empty(int(start[-1]), dtype=np.int32)
            compact_rows(buffer, rows, start, nbr)
        else:
            nbr = np.empty(int(start[-1]), dtype=np.int32)
            _scan_pairs(*args, start, nbr, longest, counts)
        self._row_capacity = max(ROW_CAPACITY_MIN, longest + longest // 4 + 1)
        self.search_time[self.division] = time.perf_counter() - t_search
        hist = np.empty((nbr.shape[0], self.history_width))
        if self.row_start is None or self.row_start.shape[0] != n + 1 and new_index is None:
            hist[:] = 0.0
        else:
            old = (self.row_start, self.neighbours, self.hist)
            if new_index is not None:
                old = remap_history(*old, np.asarray(new_index, dtype=np.int64), n)
            carry_history(*old, start, nbr, hist)
        self.row_start, self.neighbours, self.hist = start, nbr, hist
        self.ref_pos = sph_pos.copy()
        self.n_builds += 1

    @property
    def n_pairs(self):
        """Number of listed pairs."""
        return int(self.neighbours.shape[0])

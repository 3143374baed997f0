"""Cell list and full Verlet list on the device, with contact history carried by partner id.

Cell list (a counting sort by cell): one thread per sphere finds its cell (the CPU path's
:func:`dem.neighbours._cell_of`) and counts it with an atomic add; an inclusive scan of the
counts gives the cell offsets; a second pass scatters the sphere indices into their cells;
one thread per cell then sorts its (short) range, so the order is the same on every run.

Neighbour list: a full list (pair i-j in the rows of both i and j) of fixed width K, stored
sphere-last so that the threads of a warp read neighbouring addresses: the row of sphere i
is ``nbr[:n_nbr[i], i]``, ascending, and holds every sphere within the skin of sphere i (the
same criterion as :func:`dem.neighbours._scan_pairs` with cells of the cut-off, see
:func:`dem.neighbours.cell_offsets`). A row longer than K is counted, not
written, and reported through ``flags[FLAG_OVERFLOW]`` (the longest row), so the caller can
widen the list and build again. The history of contact i-j lives at ``hist[p, :, i]`` for
the slot p of j, together with j's id (``key[p, i]``, the body id, which a spatial sort does
not change): a build copies it from the old row's slot with the same key, else zeroes it.
"""

import math

from numba import cuda

from dem.cuda.scan import inclusive_scan
from dem.cuda.target import DEFAULT_BLOCK, blocks, device_function, fill
from dem.neighbours import _cell_of, cell_offsets

#: ``flags`` entries (int64 device array of length 4).
FLAG_REBUILD = 0  # 1 when some sphere moved more than half the skin
FLAG_OVERFLOW = 1  # longest neighbour row of the last build when it exceeded the width
FLAG_FAULT = 2  # 1 + index of a sphere whose speed broke the bound (0: none)

cell_of_point = device_function(_cell_of)
scan_offsets = device_function(cell_offsets)


@cuda.jit(device=True)
def minimum_image(d, period):
    """Periodic minimum image of a separation ``d`` (m) for a period > 0 (m).

    The CPU path subtracts ``period * rint(d / period)``; this rounds halves up instead,
    which differs only for separations of exactly half a period (never a contact).
    """
    return d - period * math.floor(d / period + 0.5)


@cuda.jit
def _count_cells(state, lower, inv_cell, n_cells, period_y, cell_of, counts):
    i = cuda.grid(1)
    if i < cell_of.shape[0]:
        cx, cy, cz = cell_of_point(
            state[i, 0], state[i, 1], state[i, 2], lower, inv_cell, n_cells, period_y
        )
        c = (cz * n_cells[1] + cy) * n_cells[0] + cx
        cell_of[i] = c
        cuda.atomic.add(counts, c + 1, 1)


@cuda.jit
def _scatter(cell_of, cell_start, fill_count, items):
    i = cuda.grid(1)
    if i < cell_of.shape[0]:
        c = cell_of[i]
        items[cell_start[c] + cuda.atomic.add(fill_count, c, 1)] = i


@cuda.jit
def _sort_cells(cell_start, items):
    c = cuda.grid(1)
    if c < cell_start.shape[0] - 1:
        lo = cell_start[c]
        for a in range(lo + 1, cell_start[c + 1]):
            v = items[a]
            b = a - 1
            while b >= lo and items[b] > v:
                items[b + 1] = items[b]
                b -= 1
            items[b + 1] = v


class CellGrid:
    """Device arrays of the cell list over a fixed grid.

    Parameters
    ----------
    lower : ndarray, shape (3,)
        Lower corner of the grid, m.
    inv_cell : ndarray, shape (3,)
        Inverse cell sizes, 1/m.
    n_cells : ndarray, shape (3,), int64
        Cells per axis.
    period_y : float
        Period along y (m), 0 if not periodic.
    n_spheres : int
    block : int
        Threads per block.
    """

    def __init__(self, lower, inv_cell, n_cells, period_y, n_spheres, block=DEFAULT_BLOCK):
        self.lower = cuda.to_device(lower)
        self.inv_cell = cuda.to_device(inv_cell)
        self.n_cells = cuda.to_device(n_cells)
        self.period_y = float(period_y)
        self.block = block
        n_total = int(n_cells[0] * n_cells[1] * n_cells[2])
        self.n_total = n_total
        #: offsets of each cell's spheres in ``items``, shape (C + 1,), int64
        self.cell_start = cuda.device_array(n_total + 1, dtype="int64")
        self.fill_count = cuda.device_array(n_total, dtype="int64")
        #: sphere indices grouped by cell, ascending within a cell, shape (S,), int64
        self.items = cuda.device_array(n_spheres, dtype="int64")
        self.cell_of = cuda.device_array(n_spheres, dtype="int64")

    def bin(self, state):
        """Sort the spheres of ``state`` (S, 12) into cells (fills ``cell_start``, ``items``)."""
        n = self.items.shape[0]
        cfg = blocks(self.n_total + 1, self.block)
        fill[cfg](self.cell_start, 0)
        fill[cfg](self.fill_count, 0)
        _count_cells[blocks(n, self.block)](
            state, self.lower, self.inv_cell, self.n_cells, self.period_y, self.cell_of,
            self.cell_start,
        )  # fmt: skip
        inclusive_scan(self.cell_start)
        _scatter[blocks(n, self.block)](self.cell_of, self.cell_start, self.fill_count, self.items)
        _sort_cells[blocks(self.n_total, self.block)](self.cell_start, self.items)


@cuda.jit
def find_neighbours(
    state,
    lower,
    inv_cell,
    n_cells,
    period_y,
    skin,
    cell_start,
    items,
    key_of,
    old_n,
    old_key,
    old_hist,
    nbr,
    key,
    n_nbr,
    hist,
    flags,
):
    """Full neighbour list, one thread per sphere, with the history carried from the old list.

    Parameters
    ----------
    state : device array, shape (S, 12)
        Packed spheres (:data:`dem.integrator.STATE_COLUMNS`).
    lower, inv_cell, n_cells, period_y
        The cell grid (:class:`CellGrid`).
    skin : float
        Verlet skin, m.
    cell_start, items : device arrays
        The cell list (:meth:`CellGrid.bin`) of the same ``state``.
    key_of : device array, shape (S,), int64
        Id of each sphere (its body id).
    old_n, old_key, old_hist : device arrays, shapes (S,), (K_old, S), (K_old, H, S)
        The previous list: row lengths, partner ids and history.
    nbr, key, hist : device arrays, shapes (K, S) int32, (K, S) int64, (K, H, S)
        Output: partner indices (ascending in each row), their ids and the carried history.
    n_nbr : device array, shape (S,), int32
        Output: row lengths (at most K).
    flags : device array, shape (4,), int64
        ``flags[FLAG_OVERFLOW]`` is raised to the longest row when some row exceeds K.
    """
    i = cuda.grid(1)
    if i >= state.shape[0]:
        return
    xi = state[i, 0]
    yi = state[i, 1]
    zi = state[i, 2]
    ri = state[i, 3]
    cx, cy, cz = cell_of_point(xi, yi, zi, lower, inv_cell, n_cells, period_y)
    width = nbr.shape[0]
    k = 0
    oy_lo, oy_hi = scan_offsets(n_cells[1], period_y > 0.0)
    for oz in range(-1, 2):
        z_c = cz + oz
        if z_c < 0 or z_c >= n_cells[2]:
            continue
        for oy in range(oy_lo, oy_hi + 1):
            y_c = cy + oy
            if period_y > 0.0:
                y_c = y_c % n_cells[1]
            elif y_c < 0 or y_c >= n_cells[1]:
                continue
            for ox in range(-1, 2):
                x_c = cx + ox
                if x_c < 0 or x_c >= n_cells[0]:
                    continue
                c = (z_c * n_cells[1] + y_c) * n_cells[0] + x_c
                for q in range(cell_start[c], cell_start[c + 1]):
                    j = items[q]
                    if j == i:
                        continue
                    dx = state[j, 0] - xi
                    dy = state[j, 1] - yi
                    dz = state[j, 2] - zi
                    if period_y > 0.0:
                        dy = minimum_image(dy, period_y)
                    cut = ri + state[j, 3] + skin
                    if dx * dx + dy * dy + dz * dz < cut * cut:
                        if k < width:
                            nbr[k, i] = j
                        k += 1
    if k > width:
        cuda.atomic.max(flags, FLAG_OVERFLOW, k)
        k = width
    # insertion sort of the row (rows are short)
    for a in range(1, k):
        v = nbr[a, i]
        b = a - 1
        while b >= 0 and nbr[b, i] > v:
            nbr[b + 1, i] = nbr[b, i]
            b -= 1
        nbr[b + 1, i] = v
    h = hist.shape[1]
    n_old = old_n[i]
    for p in range(k):
        kj = key_of[nbr[p, i]]
        key[p, i] = kj
        found = -1
        for a in range(n_old):
            if old_key[a, i] == kj:
                found = a
                break
        for t in range(h):
            hist[p, t, i] = old_hist[found, t, i] if found >= 0 else 0.0
    n_nbr[i] = k

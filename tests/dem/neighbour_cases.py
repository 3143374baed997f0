"""Seeded dense sphere clouds on cell grids of a chosen size, and the brute-force pair set.

Shared by the CPU neighbour-list tests (``test_neighbours.py``) and the CUDA-simulator script
(``test_cuda_simulator.py``), so both paths are checked against the same clouds.

A case asks for a number of cells along each axis (1 to 4 in the tests) and whether y is
periodic (the only axis that can be). The box is sized so that
:class:`dem.neighbours.VerletList` picks that count of cut-off cells itself (its
``cutoff_n_cells``; the list's own cells are finer): an extent of (n + 1/2) cut-offs
along each axis (the cut-off being the largest diameter plus the skin). One count cannot be
reached that way: a periodic y with 1 cell, because the list refuses a period below two
cut-offs; it does arise when the cap on the number of cells halves a 2-cell periodic axis,
so :func:`grid_for` forces it on a period of 2.5 cut-offs. The bodies spill a quarter of a
cut-off beyond the box along x and z (the list puts them in the boundary cells) and lie
anywhere in three periods along a periodic y (any image).
"""

import numpy as np

#: Largest sphere radius of every cloud, m.
R_MAX = 1.0e-3
#: Verlet skin of every cloud, m.
SKIN = 0.4e-3
#: Neighbour cut-off: largest diameter plus skin, m.
CUT = 2.0 * R_MAX + SKIN


def box_for(n_cells, periodic):
    """Box whose natural grid has ``n_cells`` (a periodic 1-cell y gets 2.5 cut-offs).

    Parameters
    ----------
    n_cells : sequence of 3 int
        Cells wanted along x, y, z.
    periodic : bool
        Periodic y.

    Returns
    -------
    tuple of ndarray
        ``lower`` and ``upper`` corners, shape (3,), m.
    """
    extent = (np.asarray(n_cells, dtype=float) + 0.5) * CUT
    if periodic and n_cells[1] == 1:
        extent[1] = 2.5 * CUT
    lower = np.array([-0.01, -0.02, 0.005])
    return lower, lower + extent


def dense_cloud(seed, n_cells, periodic, n_bodies, max_members):
    """A random dense cloud of polydisperse spheres, some of them members of one body.

    Parameters
    ----------
    seed : int
        Seed of the generator.
    n_cells : sequence of 3 int
        Cells along x, y, z (see :func:`box_for`).
    periodic : bool
        Periodic y.
    n_bodies : int
        Number of bodies.
    max_members : int
        Spheres per body drawn in 1..max_members (1: plain spheres only).

    Returns
    -------
    dict
        ``lower``, ``upper`` (3,), m; ``period`` (m, 0 if not periodic); ``pos`` (S, 3), m;
        ``radius`` (S,), m, radii in [0.3, 1] R_MAX with R_MAX reached; ``body`` (S,), int32,
        ascending.
    """
    rng = np.random.default_rng(seed)
    lower, upper = box_for(n_cells, periodic)
    extent = upper - lower
    period = extent[1] if periodic else 0.0
    lo = lower - 0.25 * CUT
    hi = upper + 0.25 * CUT
    if periodic:
        lo[1] = lower[1] - extent[1]
        hi[1] = upper[1] + extent[1]
    members = rng.integers(1, max_members + 1, n_bodies)
    centre = lo + rng.random((n_bodies, 3)) * (hi - lo)
    body = np.repeat(np.arange(n_bodies, dtype=np.int32), members)
    offset = rng.uniform(-0.6 * R_MAX, 0.6 * R_MAX, (body.shape[0], 3))
    offset[np.r_[0, np.cumsum(members)[:-1]]] = 0.0  # the first member at the centre
    pos = centre[body] + offset
    if not periodic:  # members stay within the spill-over band around the box
        pos = np.clip(pos, lo, hi)
    radius = rng.uniform(0.3 * R_MAX, R_MAX, body.shape[0])
    radius[rng.integers(body.shape[0])] = R_MAX
    return {"lower": lower, "upper": upper, "period": period, "pos": pos, "radius": radius,
            "body": body}  # fmt: skip


def grid_for(nl, n_cells, lower, upper, divisions=1):
    """Give a :class:`dem.neighbours.VerletList` a grid of ``n_cells`` cut-off cells.

    The cut-off grid (``cutoff_n_cells``: the spatial sort's and the device path's) must be
    ``n_cells`` already, except the periodic 1-cell y (see the module docstring), which is
    forced; any other difference raises, so a change of the box rule shows up. The list's own
    grid is set to ``divisions`` times finer along each axis (1: the cut-off cells, where
    every sphere scans one cell each way; more: several).

    Returns
    -------
    bool
        True when the cut-off grid was forced.
    """
    want = np.asarray(n_cells, dtype=np.int64)
    extent = np.asarray(upper) - np.asarray(lower)
    forced = not np.array_equal(nl.cutoff_n_cells, want)
    if forced and not (nl.period_y > 0.0 and want[1] == 1 and nl.cutoff_n_cells[1] == 2):
        raise AssertionError(f"grid {nl.cutoff_n_cells.tolist()} instead of {want.tolist()}")
    nl.cutoff_n_cells = want
    nl.cutoff_inv_cell = want / extent
    fine = want * int(divisions)
    nl.n_cells = fine
    nl.inv_cell = fine / extent
    nl.cell_start = np.zeros(int(np.prod(fine)) + 1, dtype=np.int64)
    return forced


def brute_pairs(pos, radius, body, skin, period_y):
    """Every pair i < j of different bodies with a gap below ``skin``, minimum image in y.

    Parameters
    ----------
    pos : ndarray, shape (S, 3)
        Centres, m.
    radius : ndarray, shape (S,)
        Radii, m.
    body : ndarray, shape (S,)
        Body of each sphere.
    skin : float
        m.
    period_y : float
        m, 0 if not periodic.

    Returns
    -------
    set of tuple
        (i, j) pairs.
    """
    d = pos[None, :, :] - pos[:, None, :]
    if period_y > 0:
        d[..., 1] -= period_y * np.rint(d[..., 1] / period_y)
    dist = np.linalg.norm(d, axis=2)
    cut = radius[:, None] + radius[None, :] + skin
    i, j = np.nonzero((dist < cut) & (body[:, None] != body[None, :]))
    keep = i < j
    return set(zip(i[keep].tolist(), j[keep].tolist(), strict=True))


def every_count():
    """All (nx, ny, nz) with 1 to 4 cells per axis, as tuples (64 of them)."""
    return [(a, b, c) for a in range(1, 5) for b in range(1, 5) for c in range(1, 5)]


def each_axis_count():
    """1 to 4 cells along each axis in turn (the other two at 2), and n cells on all three:
    13 distinct grids that still give every count on every axis (for the slow simulator)."""
    out = []
    for axis in range(3):
        for n in range(1, 5):
            c = [2, 2, 2]
            c[axis] = n
            out.append(tuple(c))
    out += [(n, n, n) for n in range(1, 5)]
    return sorted(set(out))

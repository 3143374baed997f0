"""The volume that overlapping member spheres of a clump share, as weighted sample points.

Summing the exact volumes of a clump's member spheres counts the space where ``m`` of them
overlap ``m`` times. This module samples that excess so it can be subtracted bin by bin:

* per shape template (lengths relative to the body diameter ``d``), the cell centres of a
  regular lattice of spacing ``1 / resolution`` over the template's bounding box are tested
  against every member sphere; a point inside ``m >= 2`` spheres gets the weight
  ``(m - 1) h^3``;
* the weights are rescaled so that their sum equals exactly ``sum_j (4/3) pi r_j^3 - pi / 6``
  (the template's union volume is ``pi / 6``, the volume-equivalent diameter being ``d``), so
  after the subtraction every body's total volume is exact; only the vertical/horizontal
  placement of the shared volume carries the lattice error (about ``h = d / resolution``, a
  fraction of the shared volume, which is itself a fraction of the body).

Single-sphere shapes have no points. Points are rotated with the body quaternions and scaled
by the diameters each frame (:func:`world_overlap_points`).
"""

import numpy as np

from postprocess.runfile import rotate_vectors

__all__ = ["overlap_template", "world_overlap_points"]


def overlap_template(offsets, radii, resolution=20):
    """Sample points and weights of the excess (multiply counted) volume of one template.

    Parameters
    ----------
    offsets : ndarray, shape (k, 3)
        Member sphere centres in the body frame, relative to the diameter.
    radii : ndarray, shape (k,)
        Member sphere radii, relative to the diameter.
    resolution : int, optional
        Lattice cells per diameter.

    Returns
    -------
    points : ndarray, shape (P, 3)
        Body-frame sample points, relative to the diameter (P = 0 for k = 1).
    weights : ndarray, shape (P,)
        Excess volume carried by each point, relative to ``d^3``; they sum to
        ``sum (4/3) pi r^3 - pi / 6`` (clipped at 0).
    """
    offsets = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    if radii.size <= 1:
        return np.empty((0, 3)), np.empty(0)
    excess = float(np.sum(4.0 / 3.0 * np.pi * radii**3) - np.pi / 6.0)
    if excess <= 0.0:
        return np.empty((0, 3)), np.empty(0)
    h = 1.0 / int(resolution)
    lo = np.min(offsets - radii[:, None], axis=0)
    hi = np.max(offsets + radii[:, None], axis=0)
    axes = [np.arange(lo[i] + 0.5 * h, hi[i], h) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    count = np.zeros(grid.shape[0], dtype=np.int64)
    for c, r in zip(offsets, radii, strict=True):
        count += np.sum((grid - c) ** 2, axis=1) <= r * r
    keep = count >= 2
    points = grid[keep]
    weights = (count[keep] - 1).astype(np.float64)
    if weights.sum() <= 0.0:
        return np.empty((0, 3)), np.empty(0)
    return points, weights * (excess / weights.sum())


def world_overlap_points(position, quaternion, diameter, shape_index, templates, bodies=None):
    """World positions and volumes of the excess-volume points of the chosen bodies.

    Parameters
    ----------
    position : ndarray, shape (N, 3)
        Body centres, m.
    quaternion : ndarray, shape (N, 4)
        Orientations (w, x, y, z).
    diameter : ndarray, shape (N,)
        Diameters, m.
    shape_index : ndarray of int, shape (N,)
    templates : list of (ndarray (P_s, 3), ndarray (P_s,))
        :func:`overlap_template` of each shape, in shape-index order.
    bodies : ndarray of int, optional
        Bodies to expand (all by default).

    Returns
    -------
    points : ndarray, shape (Q, 3)
        m.
    volumes : ndarray, shape (Q,)
        m^3, to be subtracted from the member-sphere sums.
    """
    bodies = np.arange(position.shape[0]) if bodies is None else np.asarray(bodies)
    pts, vols = [np.empty((0, 3))], [np.empty(0)]
    for s, (tp, tw) in enumerate(templates):
        if tw.size == 0:
            continue
        sel = bodies[shape_index[bodies] == s]
        for chunk in np.array_split(sel, max(1, sel.size * tw.size // 2_000_000 + 1)):
            if not chunk.size:
                continue
            b = np.repeat(chunk, tw.size)
            local = np.tile(tp, (chunk.size, 1)) * diameter[b, None]
            pts.append(position[b] + rotate_vectors(quaternion[b], local))
            vols.append(np.tile(tw, chunk.size) * diameter[b] ** 3)
    return np.concatenate(pts), np.concatenate(vols)

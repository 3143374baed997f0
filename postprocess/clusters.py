"""Contact-connected clusters of bodies: which bodies touch, through any of their member spheres.

Two bodies are connected when a member sphere of one and a member sphere of the other are
closer than ``gap`` surface to surface (``|c_i - c_j| - r_i - r_j < gap``; resting DEM contacts
overlap slightly, so the distance is usually negative). Member spheres of one body are always
connected. Candidate pairs come from k-d trees (``scipy.spatial.cKDTree``) per radius bin
(radii within a factor 1.5), searched within the bins' largest radii plus ``gap``, and are
filtered by the exact surface distance; clusters are the connected components of the
body graph (``scipy.sparse.csgraph.connected_components``).

Default gap: 10 % of the smallest body diameter, large enough for bodies resting on each other
(overlaps and numerical noise of a few per mille of d) and small enough that a particle that
rolled away along the floor is not part of the pile.

Periodic y (a periodic slice of a wide channel): with ``period_y = (y0, L)`` the spheres are
wrapped into ``[y0, y0 + L)`` and those within the search reach of either side get an image
shifted by ``-+L`` (:func:`periodic_images`), so two bodies that touch only across the periodic
boundary are connected as they are in the DEM. Without it, a toe grain joined to the pile only
through the boundary would be dropped from the cluster.
"""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["body_clusters", "largest_cluster", "default_gap", "periodic_images"]


def default_gap(diameter):
    """The default contact gap: 0.1 x the smallest diameter, m."""
    return 0.1 * float(np.min(diameter))


def periodic_images(centres, y0, period, reach):
    """Wrap spheres into one periodic y-period and add images of those near its sides.

    Parameters
    ----------
    centres : ndarray, shape (M, 3)
        m.
    y0, period : float
        The period is ``[y0, y0 + period)``, m.
    reach : float
        Spheres whose centres lie within ``reach`` of a side get an image beyond the other
        side, m (capped at ``period``).

    Returns
    -------
    centres : ndarray, shape (M + K, 3)
        The M wrapped spheres first, then the K images, m.
    source : ndarray of int, shape (M + K,)
        Index of the original sphere of each row.
    """
    c = np.array(centres, dtype=np.float64, copy=True).reshape(-1, 3)
    period = float(period)
    c[:, 1] = y0 + np.mod(c[:, 1] - y0, period)
    reach = min(float(reach), period)
    lo = np.flatnonzero(c[:, 1] < y0 + reach)
    hi = np.flatnonzero(c[:, 1] >= y0 + period - reach)
    img_lo, img_hi = c[lo].copy(), c[hi].copy()
    img_lo[:, 1] += period
    img_hi[:, 1] -= period
    source = np.concatenate([np.arange(c.shape[0]), lo, hi])
    return np.vstack([c, img_lo, img_hi]), source


def body_clusters(spheres, n_bodies, gap, weights=None, period_y=None):
    """Label the contact-connected clusters of bodies.

    Parameters
    ----------
    spheres : MemberSpheres
        Member spheres of one frame.
    n_bodies : int
    gap : float
        Largest surface-to-surface distance of a contact, m.
    weights : ndarray, shape (N,), optional
        Body weights to size the clusters by (e.g. volume); counts by default.
    period_y : (float, float), optional
        ``(y0, L)`` of a periodic y direction (module docstring); None: not periodic.

    Returns
    -------
    labels : ndarray of int, shape (N,)
        Cluster label of each body, 0 = the largest cluster, then descending size.
    sizes : ndarray, shape (C,)
        Summed weights of each cluster, descending.
    """
    c, r, body = spheres.centres, spheres.radii, spheres.body
    if period_y is not None and c.shape[0]:
        c, src = periodic_images(c, period_y[0], period_y[1], 2.0 * float(r.max()) + gap)
        r, body = r[src], body[src]
    i, j = _candidate_pairs(c, r, gap)
    if i.size:
        dist = np.sqrt(np.sum((c[i] - c[j]) ** 2, axis=1)) - r[i] - r[j]
        touch = (dist < gap) & (body[i] != body[j])
        bi, bj = body[i[touch]], body[j[touch]]
    else:
        bi = bj = np.empty(0, dtype=np.int64)
    graph = coo_matrix((np.ones(bi.size), (bi, bj)), shape=(n_bodies, n_bodies))
    _, raw = connected_components(graph, directed=False)
    w = np.ones(n_bodies) if weights is None else np.asarray(weights, dtype=np.float64)
    size = np.bincount(raw, weights=w)
    order = np.argsort(-size, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[raw], size[order]


def _candidate_pairs(c, r, gap, ratio=1.5):
    """Sphere pairs closer than the sum of their radius-bin maxima plus ``gap``.

    Spheres are grouped in radius bins (largest / smallest radius <= ``ratio`` per bin) with
    one k-d tree each, so small spheres are not searched with the largest spheres' radius.

    Returns
    -------
    i, j : ndarray of int
        Candidate pairs (each once), sphere indices.
    """
    r_lo = float(r.min())
    k = np.floor(np.log(r / r_lo) / np.log(ratio) + 1e-12).astype(np.int64)
    groups = [np.flatnonzero(k == b) for b in np.unique(k)]
    trees = [cKDTree(c[g]) for g in groups]
    r_max = [float(r[g].max()) for g in groups]
    out_i, out_j = [np.empty(0, dtype=np.int64)], [np.empty(0, dtype=np.int64)]
    for a, (ga, ta) in enumerate(zip(groups, trees, strict=True)):
        p = ta.query_pairs(2.0 * r_max[a] + gap, output_type="ndarray")
        if p.size:
            out_i.append(ga[p[:, 0]])
            out_j.append(ga[p[:, 1]])
        for b in range(a + 1, len(groups)):
            m = ta.sparse_distance_matrix(
                trees[b], r_max[a] + r_max[b] + gap, output_type="ndarray"
            )
            if m.size:
                out_i.append(ga[m["i"]])
                out_j.append(groups[b][m["j"]])
    return np.concatenate(out_i), np.concatenate(out_j)


def largest_cluster(spheres, n_bodies, gap, weights=None, period_y=None):
    """Boolean mask (N,) of the bodies in the largest contact-connected cluster.

    ``period_y``: as in :func:`body_clusters`.
    """
    labels, _ = body_clusters(spheres, n_bodies, gap, weights, period_y)
    return labels == 0

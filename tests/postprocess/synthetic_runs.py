"""Seeded synthetic particle run files for the post-processing tests (dem.particle_file), with
resolved scenes built and checked through the scene schema (coupling.scene.schema).
"""

import numpy as np

from coupling.scene.schema import scene_from_dict, scene_text
from dem.particle_file import ParticleFileWriter

SPHERE = {"sphere": (np.zeros((1, 3)), np.array([0.5]))}


def two_sphere_template(half_sep=0.2):
    """A clump of two equal spheres at +-half_sep (x) whose union volume is pi/6 (d units).

    Union of two spheres of radius r at distance 2s: 2 (4/3 pi r^3) - lens, lens volume
    pi (4 r + 2 s)(2 r - 2 s)^2 / 12 (two equal caps of height r - s).
    """
    from scipy.optimize import brentq

    s = half_sep

    def union(r):
        h = r - s
        cap = np.pi * h * h * (3 * r - h) / 3.0
        return 2 * (4.0 / 3.0 * np.pi * r**3) - 2 * cap - np.pi / 6

    r = brentq(union, s + 1e-9, 1.0)
    return np.array([[s, 0, 0], [-s, 0, 0]]), np.array([r, r])


def random_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def scene_toml(
    domain_lower,
    domain_upper,
    region_lower,
    region_upper,
    fill_height,
    diameters,
    gate_time=0.0,
    name="synthetic",
    bed_height=0.0,
    fractions=None,
):
    """The resolved scene text of a synthetic run, built and checked through the scene schema.

    A generated block in the packing region (classes ``diameters``, volume fractions
    ``fractions``, equal shares by default), a floor, an upstream end wall and a gate
    (a rectangle on the region's front face) removed at ``gate_time``; ``time.end`` 1 s with an
    output every 0.1 s (the collapse runs' frames). Returns
    :func:`coupling.scene.schema.scene_text` of the checked Scene: what a driver writes into
    the run file's ``scene`` attribute.
    """
    lo, hi = [float(x) for x in domain_lower], [float(x) for x in domain_upper]
    r_lo, r_hi = [float(x) for x in region_lower], [float(x) for x in region_upper]
    d = [float(x) for x in diameters]
    f = [1.0 / len(d)] * len(d) if fractions is None else [float(x) for x in fractions]
    walls = [
        {"name": "floor", "kind": "plane", "point": lo, "normal": [0.0, 0.0, 1.0]},
        {"name": "upstream_end", "kind": "plane", "point": lo, "normal": [1.0, 0.0, 0.0]},
        {
            "name": "gate",
            "kind": "rectangle",
            "origin": [r_hi[0], r_lo[1], r_lo[2]],
            "edge_u": [0.0, r_hi[1] - r_lo[1], 0.0],
            "edge_v": [0.0, 0.0, r_hi[2] - r_lo[2]],
            "remove_at": float(gate_time),
        },
    ]
    data = {
        "name": name,
        "gravity": [0.0, 0.0, -9.81],
        "domain": {"lower": lo, "upper": hi, "periodic_y": False},
        "walls": walls,
        "particles": {
            "source": "generated",
            "diameters": d,
            "volume_fractions": f,
            "packing": {
                "region_lower": r_lo,
                "region_upper": r_hi,
                "fill_height": float(fill_height),
                "bed_height": float(bed_height),
            },
        },
        "time": {"end": 1.0, "output_interval": 0.1},
    }
    return scene_text(scene_from_dict(data, f"<synthetic scene {name}>"))


def write_run(
    path, diameter, frames, shapes=None, shape_index=None, scene="", density=2650.0, attrs=None
):
    """Write a run file; frames = list of (time, position (N,3), velocity (N,3), quat (N,4))."""
    diameter = np.asarray(diameter, dtype=float)
    n = diameter.size
    shapes = SPHERE if shapes is None else shapes
    shape_index = np.zeros(n, dtype=int) if shape_index is None else shape_index
    mass = density * np.pi / 6 * diameter**3
    with ParticleFileWriter(
        path,
        diameter=diameter,
        mass=mass,
        shape_index=shape_index,
        shapes=shapes,
        attrs={"scene": scene, **(attrs or {})},
    ) as w:
        for t, pos, vel, q in frames:
            w.append(t, pos, vel, q, np.zeros((n, 3)))
    return path


def identity(n):
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    return q


def simple_cubic(d, nx, ny, nz, origin=(0.0, 0.0, 0.0)):
    """Centres of a simple cubic packing of touching spheres (solid fraction pi/6)."""
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    c = (np.stack([i, j, k], axis=-1).reshape(-1, 3) + 0.5) * d
    return c + np.asarray(origin)


def sloped_pile(rng, d, x0, length, height, tan_phi, width, jitter=0.0, lattice=False):
    """Columns of spheres of diameter d whose tops follow a flat crest then a slope tan_phi.

    The crest (z = height) runs from x0 to x0 + length; then the surface falls with tan_phi
    to the floor. Returns centres (M, 3); each column on a (d x d) grid in x-y. With
    ``lattice`` the centres sit on the simple cubic lattice (z = d/2 + k d, touching
    neighbours; the surface is a staircase), else each column's top touches the surface.
    """
    xs = np.arange(x0 + d / 2, x0 + length + height / tan_phi, d)
    ys = np.arange(d / 2, width, d)
    out = []
    for x in xs:
        top = min(height, height - tan_phi * (x - x0 - length))
        if top < d:
            continue
        for y in ys:
            ztop = top + rng.uniform(-jitter, jitter)
            if lattice:
                zc = d / 2 + d * np.arange(int(np.floor(ztop / d + 1e-9)))
            else:
                zc = np.arange(ztop - d / 2, 0.0, -d)
                zc = zc[zc >= d / 2 - 1e-12]
            out.extend([(x, y, z) for z in zc])
    return np.array(out)


def collapse_run(path, seed=0, shapes=None, shape_index_fn=None, tan_phi=0.5):
    """A small 'collapse': a block of 50 mm lattice sites moves linearly into a sloped pile.

    Block: x 0-0.6 m, y 0-0.3 m, fill height 0.5 m (scale 0.3, 0.3, 0.25 of the paper's).
    Final pile: crest 0.5 m high from x = 0 to 0.2 m, then the slope ``tan_phi`` to the floor;
    the large class (50 mm) sits on the top site of each column, 46 mm grains elsewhere; one
    46 mm stray rests alone on the floor at x = 2.0 m. Frames every 0.1 s to 1.0 s; the grains
    move at constant speed for 0 < t <= 0.6 s and rest afterwards (gate removed at t = 0).

    Returns
    -------
    dict
        ``n``, ``front`` (pile front, m), ``rest_time`` (s), ``tan_phi``.
    """
    rng = np.random.default_rng(seed)
    d = 0.05
    pile = sloped_pile(rng, d, 0.0, 0.2, 0.5, tan_phi, 0.3, lattice=True)
    top_of_column = np.zeros(len(pile), dtype=bool)
    keys = np.round(pile[:, :2] / d).astype(int)
    for key in np.unique(keys, axis=0):
        idx = np.flatnonzero((keys == key).all(axis=1))
        top_of_column[idx[np.argmax(pile[idx, 2])]] = True
    stray = np.array([[2.0, 0.15, 0.023]])
    final = np.vstack([pile, stray])
    n = len(final)
    diameter = np.where(np.r_[top_of_column, False], 0.05, 0.046)
    # initial: block lattice (12 x 6 columns of 50 mm sites), filled bottom-up
    sites = simple_cubic(d, 12, 6, int(np.ceil(n / 72)) + 1)
    sites = sites[np.lexsort((rng.random(len(sites)), sites[:, 2]))][:n]
    perm = rng.permutation(n)
    initial = sites[perm]
    shape_index = np.zeros(n, dtype=int) if shape_index_fn is None else shape_index_fn(n)
    q0 = identity(n) if shapes is None else random_quaternions(rng, n)
    frames = []
    for k in range(11):
        t = 0.1 * k
        f = min(t / 0.6, 1.0)
        vel = (final - initial) / 0.6 if 0.0 < t < 0.6 - 1e-9 else np.zeros((n, 3))
        frames.append((t, initial + f * (final - initial), vel, q0))
    scene = scene_toml(
        [0, 0, 0],
        [3.0, 0.3, 0.8],
        [0, 0, 0],
        [0.6, 0.3, 0.8],
        0.5,
        [0.046, 0.05],
        gate_time=0.0,
        name=f"collapse{seed}",
    )
    write_run(path, diameter, frames, shapes=shapes, shape_index=shape_index, scene=scene)
    front = float(np.max(pile[:, 0] + diameter[:-1] / 2))
    return {"n": n, "front": front, "rest_time": 0.6, "tan_phi": tan_phi}


def collapse_on_bed_run(path, seed=0, tan_phi=0.5):
    """:func:`collapse_run` standing on a movable bed: one touching layer of 50 mm grains
    over the whole 3 m floor (bed height 0.05 m, the run file's first bodies), the block and
    the pile lifted by 0.05 m. The bed does not move.

    Returns
    -------
    dict
        ``n``, ``n_bed``, ``front`` (the pile's front, m), ``tan_phi``.
    """
    rng = np.random.default_rng(seed)
    d = 0.05
    bed = simple_cubic(d, 60, 6, 1)
    pile = sloped_pile(rng, d, 0.0, 0.2, 0.5, tan_phi, 0.3, lattice=True) + [0.0, 0.0, d]
    n_bed, n = len(bed), len(bed) + len(pile)
    sites = simple_cubic(d, 12, 6, int(np.ceil(len(pile) / 72)) + 1, origin=(0.0, 0.0, d))
    sites = sites[np.lexsort((rng.random(len(sites)), sites[:, 2]))][: len(pile)]
    initial = np.vstack([bed, sites[rng.permutation(len(pile))]])
    final = np.vstack([bed, pile])
    diameter = np.full(n, d)
    frames = []
    for k in range(11):
        t = 0.1 * k
        f = min(t / 0.6, 1.0)
        vel = (final - initial) / 0.6 if 0.0 < t < 0.6 - 1e-9 else np.zeros((n, 3))
        frames.append((t, initial + f * (final - initial), vel, identity(n)))
    scene = scene_toml(
        [0, 0, 0],
        [3.0, 0.3, 0.8],
        [0, 0, d],
        [0.6, 0.3, 0.8],
        0.5,
        [0.046, 0.05],
        gate_time=0.0,
        name=f"collapse_on_bed{seed}",
        bed_height=d,
    )
    write_run(path, diameter, frames, scene=scene, attrs={"n_bed_bodies": n_bed})
    front = float(np.max(pile[:, 0] + d / 2))
    return {"n": n, "n_bed": n_bed, "front": front, "tan_phi": tan_phi}


# ---------------------------------------------------------------------- known-answer packings
QUICK_CLASSES = np.array([0.04, 0.05, 0.07, 0.09, 0.12])  # m, scenes/quick_spheres.toml
QUICK_FRACTIONS = np.array([0.24, 0.22, 0.21, 0.17, 0.16])  # volume fractions, same file


def _size_binned_pairs(x, r, box, skin, ratio=1.5):
    """Sphere pairs of a periodic box closer than their radius bins' maxima plus ``skin``.

    Returns
    -------
    i, j : ndarray of int
        Each pair once.
    """
    from scipy.spatial import cKDTree

    k = np.floor(np.log(r / r.min()) / np.log(ratio) + 1e-12).astype(np.int64)
    groups = [np.flatnonzero(k == b) for b in np.unique(k)]
    xs = np.mod(x, box)
    trees = [cKDTree(xs[g], boxsize=box) for g in groups]
    rmax = [float(r[g].max()) for g in groups]
    out_i, out_j = [], []
    for a, (ga, ta) in enumerate(zip(groups, trees, strict=True)):
        p = ta.query_pairs(2.0 * rmax[a] + skin, output_type="ndarray")
        out_i.append(ga[p[:, 0]])
        out_j.append(ga[p[:, 1]])
        for b in range(a + 1, len(groups)):
            m = ta.sparse_distance_matrix(trees[b], rmax[a] + rmax[b] + skin, output_type="ndarray")
            out_i.append(ga[m["i"]])
            out_j.append(groups[b][m["j"]])
    return np.concatenate(out_i), np.concatenate(out_j)


def periodic_packing(
    seed,
    box=(1.2, 1.2, 0.6),
    classes=QUICK_CLASSES,
    fractions=QUICK_FRACTIONS,
    solid_fraction=0.6,
    tol=0.02,
    max_iter=3000,
):
    """A dense, unsorted packing of polydisperse spheres in a fully periodic box.

    Each class gets ``round(p_k phi V / v_k)`` spheres (so the box holds the volume fractions
    ``fractions`` to within one grain per class) at scrambled-Halton positions (seeded), one
    sequence per class: every part of the box then starts with the class mix to within a few
    grains, so a known-answer test measures an estimator's bias rather than the sampling noise
    of which grains a thin layer happens to hold. Overlaps are then removed by repeated
    pairwise pushes (each overlapping pair moves apart by 0.8 x its overlap, shared in inverse
    proportion to the spheres' volumes) until no overlap exceeds ``tol`` of the smaller radius.
    No gravity: the classes are not sorted in any direction.

    Parameters
    ----------
    seed : int
    box : (float, float, float)
        Periodic box, m.
    classes, fractions : ndarray, shape (C,)
        Class diameters (m) and their volume fractions.
    solid_fraction : float
        Target solid volume fraction (0.6: the DEM-packed blocks hold about 0.6).
    tol : float
        Largest overlap left, in units of the smaller radius.
    max_iter : int

    Returns
    -------
    centres : ndarray, shape (N, 3)
        Wrapped into the box, m.
    diameter : ndarray, shape (N,)
        m.
    solid : float
        Exact solid volume fraction of the box: the spheres' volume less their pairwise lens
        overlaps (all below ``tol``), over the box volume.
    """
    from scipy.stats import qmc

    rng = np.random.default_rng(seed)
    box = np.asarray(box, dtype=np.float64)
    classes = np.asarray(classes, dtype=np.float64)
    p = np.asarray(fractions, dtype=np.float64) / np.sum(fractions)
    counts = np.round(p * solid_fraction * box.prod() / (np.pi / 6 * classes**3)).astype(int)
    x = np.vstack([qmc.Halton(d=3, scramble=True, seed=rng).random(k) * box for k in counts])
    d = np.repeat(classes, counts)
    r = 0.5 * d
    n = d.size
    w = 1.0 / r**3
    skin = 0.2 * float(r.min())
    ref, i = x.copy(), None
    for _ in range(max_iter):
        if i is None or np.max(np.abs(x - ref)) > 0.5 * skin:
            i, j = _size_binned_pairs(x, r, box, skin)
            ref = x.copy()
        dx = x[j] - x[i]
        dx -= box * np.round(dx / box)
        dist = np.sqrt(np.einsum("ij,ij->i", dx, dx))
        ov = r[i] + r[j] - dist
        m = ov > 0
        if not m.any() or np.max(ov[m] / np.minimum(r[i[m]], r[j[m]])) < tol:
            break
        ii, jj, u = i[m], j[m], dx[m] / dist[m, None]
        share_i = w[ii] / (w[ii] + w[jj])
        s = 0.8 * ov[m]
        for k in range(3):
            x[:, k] += np.bincount(jj, weights=s * (1 - share_i) * u[:, k], minlength=n)
            x[:, k] -= np.bincount(ii, weights=s * share_i * u[:, k], minlength=n)
    else:
        raise RuntimeError("periodic_packing did not converge")
    x = np.mod(x, box)
    dx = x[j] - x[i]
    dx -= box * np.round(dx / box)
    L = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    a, b = r[i], r[j]
    m = L < a + b
    L, a, b = L[m], a[m], b[m]
    lens = np.pi * (a + b - L) ** 2 * (L**2 + 2 * L * (a + b) - 3 * (a - b) ** 2) / (12 * L)
    solid = (np.sum(np.pi / 6 * d**3) - np.sum(lens)) / box.prod()
    return x, d, float(solid)


def tiled(centres, diameter, box, reps):
    """Periodic images of a packing: ``reps`` = ((i0, i1), (j0, j1), (k0, k1)) box shifts.

    Returns
    -------
    centres : ndarray, shape (N * n_images, 3)
        m.
    diameter : ndarray, shape (N * n_images,)
        m.
    """
    box = np.asarray(box, dtype=np.float64)
    shifts = np.array(
        [
            (a, b, c)
            for a in range(reps[0][0], reps[0][1] + 1)
            for b in range(reps[1][0], reps[1][1] + 1)
            for c in range(reps[2][0], reps[2][1] + 1)
        ],
        dtype=np.float64,
    )
    out = (centres[None, :, :] + (shifts * box)[:, None, :]).reshape(-1, 3)
    return out, np.tile(diameter, len(shifts))


def packing_slab(centres, diameter, box, lower, upper, top=None):
    """The spheres of a periodic packing that reach into a box, with a free surface by centre.

    Every periodic image whose sphere intersects ``[lower, upper]`` is kept (a wall, the gate
    or the floor slices the packing: the material inside the box is the packing's, with its
    known solid fraction), except those whose centres lie above ``top`` (a free surface: the
    bed is the packing up to the level ``top``, grains sticking out above it as they do).

    Parameters
    ----------
    centres : ndarray, shape (N, 3)
        m.
    diameter : ndarray, shape (N,)
        m.
    box : (float, float, float)
        The packing's periodic box, m.
    lower, upper : (float, float, float)
        m.
    top : float or callable, optional
        Free-surface height, m, or ``top(x)`` (an inclined plane); None: no free surface.

    Returns
    -------
    centres : ndarray, shape (M, 3)
        m.
    diameter : ndarray, shape (M,)
        m.
    """
    box = np.asarray(box, dtype=np.float64)
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    reach = 0.5 * float(np.max(diameter))
    reps = [
        (int(np.floor((lower[a] - reach) / box[a])) - 1, int(np.ceil((upper[a] + reach) / box[a])))
        for a in range(3)
    ]
    c, d = tiled(centres, diameter, box, reps)
    r = 0.5 * d
    keep = np.all((c + r[:, None] > lower) & (c - r[:, None] < upper), axis=1)
    if top is not None:
        level = top(c[:, 0]) if callable(top) else float(top)
        keep &= c[:, 2] <= level
    return c[keep], d[keep]


def bed_run(path, centres, diameter, domain_upper, block_upper, fill_height, frame_times):
    """A run file of a static bed of spheres (the same positions in every frame).

    Scene: domain ``[0, domain_upper]``, not periodic; packing region ``[0, block_upper]``
    (the block, whose front face ``block_upper[0]`` is the gate), gate removed at t = 0;
    classes :data:`QUICK_CLASSES`.
    """
    n = len(diameter)
    scene = scene_toml(
        [0, 0, 0],
        domain_upper,
        [0, 0, 0],
        block_upper,
        fill_height,
        QUICK_CLASSES,
        gate_time=0.0,
        fractions=QUICK_FRACTIONS,
    )
    frames = [(t, centres, np.zeros((n, 3)), identity(n)) for t in frame_times]
    return write_run(path, diameter, frames, scene=scene)


def displaced_block_run(
    path, centres, diameter, displacement, domain_upper, block_upper, move_time=0.6
):
    """A run file of a block whose grains move linearly by known displacements, then rest.

    Frames every 0.1 s from 0 to 1.0 s; the gate is removed at t = 0; each grain moves at
    constant velocity ``displacement / move_time`` for 0 < t < ``move_time`` and rests
    afterwards. Scene: domain ``[0, domain_upper]``, not periodic; packing region
    ``[0, block_upper]`` filled to ``block_upper[2]``; classes :data:`QUICK_CLASSES`.

    Parameters
    ----------
    centres : ndarray, shape (N, 3)
        Positions at the gate removal, m.
    diameter : ndarray, shape (N,)
        m.
    displacement : ndarray, shape (N, 3)
        Total travel of each grain, m.
    """
    n = len(diameter)
    scene = scene_toml(
        [0, 0, 0],
        domain_upper,
        [0, 0, 0],
        block_upper,
        block_upper[2],
        QUICK_CLASSES,
        gate_time=0.0,
        name="displaced_block",
        fractions=QUICK_FRACTIONS,
    )
    frames = []
    for k in range(11):
        t = 0.1 * k
        f = min(t / move_time, 1.0)
        vel = displacement / move_time if 0.0 < t < move_time - 1e-9 else np.zeros((n, 3))
        frames.append((t, centres + f * displacement, vel, identity(n)))
    return write_run(path, diameter, frames, scene=scene)


def metrics_runs(root, name, rows):
    """Run folders ``root/<name>_seed<k>`` holding only ``results/metrics.json`` (one per row).

    Parameters
    ----------
    root : pathlib.Path
    name : str
    rows : list of dict
        The metrics of each folder.

    Returns
    -------
    list of pathlib.Path
    """
    import json

    folders = []
    for k, m in enumerate(rows):
        d = root / f"{name}_seed{k}" / "results"
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps(m))
        folders.append(d.parent)
    return folders

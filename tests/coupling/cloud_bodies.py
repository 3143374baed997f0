"""Seeded, non-overlapping clouds of 5 mm spheres for the coupled slice scene
(``scenes/examples/coupled_cloud_slice.toml``), shared by the coupled tests.

Loaded by path (the suite imports in importlib mode: test folders are not on sys.path).
"""

import numpy as np


def cloud_bodies(n, seed, lower=(0.03, 0.01, 0.06), upper=(0.17, 0.09, 0.18), gap=0.012):
    """``n`` sphere entries for a scene's ``particles.bodies``: centres drawn uniformly in the
    box ``lower``-``upper`` (m) with seed ``seed``, each kept when it is more than ``gap`` (m)
    from every centre kept before; diameter 0.005 m.

    Returns
    -------
    list of dict
        ``{"position": [x, y, z], "diameter": 0.005}``.
    """
    rng = np.random.default_rng(seed)
    pos = []
    while len(pos) < n:
        p = rng.uniform(lower, upper)
        if all(np.linalg.norm(p - q) > gap for q in pos):
            pos.append(p)
    return [{"position": [float(x) for x in p], "diameter": 0.005} for p in pos]

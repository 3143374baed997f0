"""Surface grains seen from above, d_m weighting, and dz/dx of tracked groups."""

import numpy as np
import pytest

from postprocess.geometry import ChannelGeometry
from postprocess.runfile import MemberSpheres
from postprocess.sorting import (
    class_volume_fractions,
    exposed_bodies,
    mean_diameters,
    sorting_window,
    tracking_groups,
    travel_ratio,
)

PAPER_CLASSES = np.array([0.04, 0.05, 0.07, 0.09, 0.12])


def _paper_geometry():
    return ChannelGeometry(
        domain_lower=np.zeros(3),
        domain_upper=np.array([8.0, 1.0, 3.0]),
        periodic_y=False,
        block_x0=0.0,
        block_x1=2.0,
        block_width=1.0,
        block_height=2.0,
        classes=PAPER_CLASSES,
        gate_time=0.0,
    )


def test_weightings_of_an_equal_volume_mix():
    p = np.full(5, 0.2)
    d_m, d_g = mean_diameters(p, PAPER_CLASSES)
    assert d_m * 1000 == pytest.approx(74.0, abs=1e-9)  # volume-weighted arithmetic
    assert d_g * 1000 == pytest.approx(68.535, abs=1e-3)  # volume-weighted geometric
    n = p / PAPER_CLASSES**3  # number-weighted
    assert np.sum(n * PAPER_CLASSES) / n.sum() * 1000 == pytest.approx(49.91, abs=0.01)


def test_class_volume_fractions_from_counts():
    d = np.r_[np.full(27, 0.04), np.full(1, 0.12)]  # equal volumes (27 x 40^3 = 120^3)
    frac = class_volume_fractions(d, PAPER_CLASSES)
    assert frac == pytest.approx([0.5, 0, 0, 0, 0.5])


def test_known_sorted_surface_gives_d_m():
    g = _paper_geometry()
    wx, wy = sorting_window(g)
    assert wx == pytest.approx((1.0, 3.0)) and wy == pytest.approx((0.2, 0.8))
    z = 0.5
    # 120 mm grains on a 75 mm square lattice over x 1.0-1.9 (they overlap: no ray gets past)
    gx, gy = np.meshgrid(1.0375 + 0.075 * np.arange(12), 0.2375 + 0.075 * np.arange(8))
    big = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
    # 40 mm grains on a 25 mm lattice over x 1.95-3.0
    gx, gy = np.meshgrid(1.9625 + 0.025 * np.arange(42), 0.2125 + 0.025 * np.arange(24))
    small = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
    # 40 mm grains hidden under the big ones
    hx, hy = np.meshgrid(np.linspace(1.1, 1.8, 8), np.linspace(0.3, 0.7, 5))
    hidden = np.column_stack([hx.ravel(), hy.ravel(), np.full(hx.size, z - 0.1)])
    c = np.vstack([big, small, hidden])
    d = np.r_[np.full(len(big), 0.12), np.full(len(small), 0.04), np.full(len(hidden), 0.04)]
    sph = MemberSpheres(c, d / 2, np.arange(len(d)))
    bodies, hits = exposed_bodies(sph, wx, wy, 0.01)
    assert len(big) == 96 and len(small) == 1008
    assert np.array_equal(bodies, np.arange(len(big) + len(small)))  # hidden ones not seen
    d_m, _ = mean_diameters(class_volume_fractions(d[bodies], PAPER_CLASSES), PAPER_CLASSES)
    v_big, v_small = 96 * 0.12**3, 1008 * 0.04**3
    expect = (v_big * 0.12 + v_small * 0.04) / (v_big + v_small)
    assert d_m == pytest.approx(expect, rel=1e-12) and d_m * 1000 == pytest.approx(97.6, abs=0.1)
    assert np.all(hits[:100] >= 0)


def test_tracking_groups_and_travel_ratio():
    g = _paper_geometry()
    start = np.array(
        [
            [1.0, 0.5, 1.8],  # small, in the paper's window
            [0.9, 0.3, 1.7],  # small, in
            [1.1, 0.6, 1.9],  # large, in
            [1.5, 0.5, 1.8],  # small, outside (x)
            [1.0, 0.5, 1.0],  # large, outside (z)
            [1.0, 0.5, 1.8],  # 70 mm, not tracked
            [1.0, 0.05, 1.8],  # small, outside the paper's |y| < 0.3 m, inside the width
        ]
    )
    diam = np.array([0.04, 0.04, 0.12, 0.04, 0.12, 0.07, 0.04])
    # groups of one grain are enough: the paper's window, across the whole width
    small, large, win = tracking_groups(g, diam, start, min_group=1)
    assert win["growth"] == 1.0 and win["block_fraction"] == pytest.approx(0.04)
    assert win["x"] == pytest.approx((0.8, 1.2)) and win["y"] == pytest.approx((0.0, 1.0))
    assert win["z"][0] == pytest.approx(1.6) and win["z"][1] == np.inf
    assert list(small.bodies) == [0, 1, 6] and list(large.bodies) == [2]
    # two large grains wanted: the window grows until it reaches the one at z = 1.0 m
    # (z above 2.0 - 0.4 s <= 1.0: s = 2.5, x = 0.5-1.5 m, which also takes the one at x = 1.5)
    small, large, win = tracking_groups(g, diam, start, min_group=2)
    assert win["growth"] == 2.5 and win["x"] == pytest.approx((0.5, 1.5))
    assert list(small.bodies) == [0, 1, 3, 6] and list(large.bodies) == [2, 4]
    # MIN_GROUP = 20 is out of reach: the whole block, every grain of the two classes
    small, large, win = tracking_groups(g, diam, start)
    assert win["growth"] == 5.0 and win["block_fraction"] == 1.0
    assert win["x"] == pytest.approx((0.0, 2.0)) and win["z"][0] == pytest.approx(0.0)
    assert list(small.bodies) == [0, 1, 3, 6] and list(large.bodies) == [2, 4]
    small, large, _ = tracking_groups(g, diam, start, min_group=1)
    t = np.linspace(0, 4, 9)
    move = np.zeros((9, 7, 3))
    move[..., 0] = t[:, None]  # dx = t for everyone
    move[:, [0, 1, 6], 2] = -0.5 * t[:, None]  # small grains drop 0.5 per unit dx
    move[:, 2, 2] = -0.1 * t  # large grain moves almost parallel to the bed
    pos = start[None] + move
    r_small = travel_ratio(small, start, pos[:, small.bodies])
    r_large = travel_ratio(large, start, pos[:, large.bodies])
    assert np.isnan(r_small[0]) and np.isnan(r_large[0])
    assert r_small[1:] == pytest.approx(-0.5) and r_large[1:] == pytest.approx(-0.1)
    st = large.travel(start, pos[:, large.bodies])
    assert st.n == 1 and np.all(np.isnan(st.se))  # no spread from one grain
    assert st.mean == pytest.approx(-0.1)

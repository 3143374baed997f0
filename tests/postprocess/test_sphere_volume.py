"""Closed-form sphere-slab volumes, exact circle-rectangle areas and the box-bin integration."""

import numpy as np
from scipy.integrate import quad

from postprocess.sphere_volume import circle_rectangle_area, slab_volume, volume_in_box_bins

ONE = np.array([1.0])
ZERO = np.array([0.0])


def test_slab_volume_whole_sphere_and_cap():
    r = np.array([0.03])
    z = np.array([0.1])
    assert np.isclose(slab_volume(z, r, -1, 1)[0], 4 / 3 * np.pi * 0.03**3, rtol=1e-14)
    assert np.isclose(slab_volume(z, r, 0.1, 1)[0], 2 / 3 * np.pi * 0.03**3, rtol=1e-14)
    h = 0.01  # cap of height h: pi h^2 (3 r - h) / 3
    cap = np.pi * h * h * (3 * 0.03 - h) / 3
    assert np.isclose(slab_volume(z, r, 0.13 - h, 0.5)[0], cap, rtol=1e-12)
    assert slab_volume(z, r, 0.2, 0.3)[0] == 0.0


def test_circle_rectangle_area_closed_form_cases():
    seg = np.arccos(0.5) - 0.5 * np.sqrt(0.75)  # unit-circle segment beyond the chord at 0.5
    assert np.isclose(circle_rectangle_area(ZERO, ZERO, ONE, 0, 5, 0, 5)[0], np.pi / 4)
    assert np.isclose(circle_rectangle_area(ZERO, ZERO, ONE, -5, 5, 0.5, 5)[0], seg)
    assert np.isclose(circle_rectangle_area(ZERO, ZERO, ONE, -5, 0.5, -5, 5)[0], np.pi - seg)
    assert np.isclose(circle_rectangle_area(ZERO, ZERO, ONE, -0.5, 0.5, -0.5, 0.5)[0], 1.0)
    # the corner piece x > 0.3, y > 0.4 against numerical quadrature
    ref = quad(lambda x: max(np.sqrt(1 - x * x) - 0.4, 0.0), 0.3, 1, points=[np.sqrt(0.84)])[0]
    assert np.isclose(circle_rectangle_area(ZERO, ZERO, ONE, 0.3, 5, 0.4, 5)[0], ref, rtol=1e-10)
    assert circle_rectangle_area(ZERO, ZERO, ONE, 2, 3, 2, 3)[0] == 0.0


def test_circle_rectangle_area_against_fine_grid():
    rng = np.random.default_rng(11)
    for _ in range(20):
        cx, cy = rng.uniform(-0.5, 0.5, 2)
        rho = rng.uniform(0.2, 1.0)
        x0, x1 = np.sort(rng.uniform(-1, 1, 2))
        y0, y1 = np.sort(rng.uniform(-1, 1, 2))
        n = 2000
        xs = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
        ys = y0 + (np.arange(n) + 0.5) * (y1 - y0) / n
        gx, gy = np.meshgrid(xs, ys)
        ref = np.mean((gx - cx) ** 2 + (gy - cy) ** 2 <= rho**2) * (x1 - x0) * (y1 - y0)
        got = circle_rectangle_area(
            np.array([cx]), np.array([cy]), np.array([rho]), x0, x1, y0, y1
        )[0]
        assert abs(got - ref) < 2e-3 * rho * rho


def test_cut_sphere_gauss_error_below_1e4_of_its_volume():
    rng = np.random.default_rng(5)
    ze = np.arange(-0.07, 0.0701, 0.01)
    m = 100  # sphere k sits near x = k in the column [k - 0.03, k + 0.02] (odd columns: filler)
    c = rng.uniform(-0.05, 0.05, (m, 3))
    c[:, 0] += np.arange(m)
    r = rng.uniform(0.01, 0.06, m)
    edges = np.ravel(np.column_stack([np.arange(m) - 0.03, np.arange(m) + 0.02]))
    v8 = volume_in_box_bins(c, r, edges, (-0.01, 0.04), ze)[::2]
    ref = volume_in_box_bins(c, r, edges, (-0.01, 0.04), ze, n_gauss=400)[::2]
    vol = 4 / 3 * np.pi * r**3
    assert np.max(np.abs(v8 - ref).max(axis=1) / vol) < 1e-4
    assert np.max(np.abs(v8.sum(axis=1) - ref.sum(axis=1)) / vol) < 1e-4
    cut = (ref.sum(axis=1) > 0) & (ref.sum(axis=1) < 0.999 * vol)
    assert cut.sum() >= 50  # most spheres are cut by the column sides


def test_sphere_inside_box_is_counted_exactly_and_once():
    c = np.array([[0.0, 0.0, 0.003]])
    r = np.array([0.02])
    v = volume_in_box_bins(c, r, [-1, 0, 1], (-1, 1), np.arange(-0.05, 0.0501, 0.01))
    assert np.isclose(v.sum(), 4 / 3 * np.pi * 0.02**3, rtol=1e-12)
    assert np.allclose(v[0].sum(), v[1].sum(), rtol=1e-12)  # cut in half by the column edge

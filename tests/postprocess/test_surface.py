"""Surface profile, repose fit, runout of the largest cluster and time to rest."""

import numpy as np
import pytest

from postprocess.clusters import body_clusters
from postprocess.geometry import ChannelGeometry
from postprocess.runfile import MemberSpheres
from postprocess.surface import (
    cluster_front,
    fit_repose,
    rest_threshold,
    surface_profile,
    time_to_rest,
)


def _geometry(length=4.0, width=0.5, classes=(0.04,)):
    return ChannelGeometry(
        domain_lower=np.zeros(3),
        domain_upper=np.array([length, width, 1.5]),
        periodic_y=False,
        block_x0=0.0,
        block_x1=1.0,
        block_width=width,
        block_height=1.0,
        classes=np.array(classes),
        gate_time=0.0,
    )


def _spheres(centres, d):
    n = len(centres)
    return MemberSpheres(np.asarray(centres, float), np.full(n, d / 2), np.arange(n))


@pytest.mark.parametrize("tan_phi", [0.4, 0.6])
def test_known_slope_gives_tan_phi_within_001(tan_phi, syn):
    rng = np.random.default_rng(7)
    d = 0.04
    c = syn.sloped_pile(rng, d, 0.0, 0.3, 1.0, tan_phi, 0.5, jitter=0.004)
    g = _geometry(length=0.3 + 1.0 / tan_phi + 0.5)
    prof = surface_profile(_spheres(c, d), g)
    fit = fit_repose(prof, 0.0)
    assert fit.tan_phi == pytest.approx(tan_phi, abs=0.01)
    assert 0 < fit.tan_phi_se < 0.01
    assert fit.z_range == pytest.approx((0.2, 0.8), abs=0.005)
    zs_fit = prof.z[(prof.x >= fit.x_range[0]) & (prof.x <= fit.x_range[1])]
    assert zs_fit.min() >= 0.2 and zs_fit.max() <= 0.8
    assert np.isnan(prof.z[-1])  # bins beyond the toe are empty


def test_fit_is_nan_without_slope():
    g = _geometry()
    prof = surface_profile(_spheres([[0.5, 0.25, 0.02]], 0.04), g)
    fit = fit_repose(prof, 0.0)
    assert np.isnan(fit.tan_phi) and fit.n_points == 0


def test_runout_is_front_of_largest_cluster_not_stray():
    d = 0.04
    # a touching row of 30 spheres from x = 0.02 to 1.18 (slight overlap), plus a pair of
    # touching strays far away and one stray 5 mm beyond the row's front
    row = [[0.02 + 0.0399 * i, 0.25, 0.02] for i in range(30)]
    front = row[-1][0] + d / 2
    strays = [[3.0, 0.25, 0.02], [3.04, 0.25, 0.02], [front + 0.005 + d / 2, 0.25, 0.02]]
    sph = _spheres(row + strays, d)
    vol = np.full(33, np.pi / 6 * d**3)
    got, members = cluster_front(sph, 33, vol)  # default gap 4 mm < 5 mm
    assert got == pytest.approx(front, abs=1e-12)
    assert members[:30].all() and not members[30:].any()
    labels, sizes = body_clusters(sph, 33, 0.004, vol)
    assert len(sizes) == 3 and labels[30] == labels[31] == 1  # the pair is the second cluster


def test_clump_members_connect_their_body():
    # body 0 has two spheres far apart; body 1 touches only its second sphere
    sph = MemberSpheres(
        np.array([[0.0, 0, 0], [0.5, 0, 0], [0.54, 0, 0]]), np.full(3, 0.02), np.array([0, 0, 1])
    )
    labels, _ = body_clusters(sph, 2, 0.001)
    assert labels[0] == labels[1]


def test_time_to_rest_and_threshold():
    v, e = rest_threshold(np.array([2.0, 3.0]), 0.07, 9.81)
    assert v == pytest.approx(0.01 * np.sqrt(9.81 * 0.07)) and v == pytest.approx(0.0083, abs=1e-4)
    assert e == pytest.approx(0.5 * 5.0 * v * v)
    t = np.arange(0.0, 10.0, 0.5)
    ke = np.where(t < 6.0, 1.0, 1e-9)
    ke[3] = 1e-9  # a momentary dip before the end of the motion does not count
    assert time_to_rest(t, ke, 1e-6, t0=0.5) == pytest.approx(5.5)
    ke[-1] = 1.0
    assert np.isnan(time_to_rest(t, ke, 1e-6))


def test_periodic_profile_is_the_same_wherever_the_slice_boundary_cuts():
    # a monolayer of 40 mm spheres, 7 across a 0.28 m periodic width; shifting it by one ray
    # spacing (10 mm) across must not change the profile: grains cut by the periodic boundary
    # are seen on both sides of it
    g = ChannelGeometry(
        domain_lower=np.zeros(3),
        domain_upper=np.array([1.0, 0.28, 1.0]),
        periodic_y=True,
        block_x0=0.0,
        block_x1=0.5,
        block_width=0.28,
        block_height=0.5,
        classes=np.array([0.04]),
        gate_time=0.0,
    )
    gx, gy = np.meshgrid(0.02 + 0.04 * np.arange(12), 0.02 + 0.04 * np.arange(7), indexing="ij")
    base = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.02)])
    profiles = []
    for shift in (0.0, 0.01, 0.27):  # the last wraps most spheres past the boundary
        c = base + [0.0, shift, 0.0]
        profiles.append(surface_profile(_spheres(c, 0.04), g).z)
    assert np.isfinite(profiles[0][:8]).all()
    assert np.allclose(profiles[1], profiles[0], equal_nan=True, atol=1e-12)
    assert np.allclose(profiles[2], profiles[0], equal_nan=True, atol=1e-12)

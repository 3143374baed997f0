"""Calibration of the metrics on cases whose answer is known (issue 12, point 1).

All cases are cut from one dense, unsorted packing of the quick scenes' size mix
(:func:`synthetic_runs.periodic_packing`: 40-120 mm spheres, volume fractions of
scenes/quick_spheres.toml, solid fraction 0.600, periodic 1.2 m x 1.2 m x 0.6 m box):

* unsorted surfaces: the packing cut horizontally (every grain whose centre lies below the cut)
  at six heights, and along an inclined plane: the surface d_m must be the packed d_m within
  2 mm;
* piles of known slope: the packing under a plane of slope 0.4 or 0.6, 6.5 or 7.7 d_max high
  (the quick piles' height), across a 1.2 m periodic width: tan(phi) within 0.01 on average
  over four placements, and within 0.02 on every single pile (the realisation spread of one
  pile of this size is about 0.005);
* a bed of known porosity (0.400) cut by the end walls, the gate and a free surface: the
  moving-layer porosity and the column means within 0.01;
* a cluster joined to the pile only across the periodic y boundary is part of it.

The estimators these cases replaced fail them (checked against the previous code): the grains
seen from above read 76-77.5 mm on the 69.8 mm cuts, the highest-top surface with bins chosen
by height misses the slopes by up to 0.03, the layer under the highest grain tops reads a
porosity of 0.53 for 0.40, and the cluster search without the periodic boundary stops short
of the toe.
"""

import numpy as np
import pytest

from postprocess.clusters import body_clusters
from postprocess.concentration import SolidVolume, deposit_mean
from postprocess.geometry import ChannelGeometry
from postprocess.runfile import MemberSpheres, RunFile
from postprocess.sorting import (
    class_volume_fractions,
    exposed_bodies,
    mean_diameters,
    surface_layer,
)
from postprocess.surface import (
    FIT_WINDOWS,
    cluster_front,
    fit_repose,
    repose_window_family,
    surface_profile,
)

BOX = (1.2, 1.2, 0.6)
D_MAX = 0.12


@pytest.fixture(scope="module")
def packing(syn):
    """(centres, diameters, solid fraction) of the calibration packing (seed 1)."""
    return syn.periodic_packing(1, box=BOX)


def _d_m(diameter, classes):
    return mean_diameters(class_volume_fractions(diameter, classes), classes)[0]


def test_packing_is_dense_unsorted_and_of_the_quick_mix(packing, syn):
    c, d, solid = packing
    assert solid == pytest.approx(0.600, abs=0.002)
    frac = class_volume_fractions(d, syn.QUICK_CLASSES)
    assert frac == pytest.approx(syn.QUICK_FRACTIONS, abs=0.003)
    # unsorted: every horizontal fifth of the box (one d_max thick) holds the packed d_m
    # within 2 mm
    d_m = _d_m(d, syn.QUICK_CLASSES)
    k = np.floor(c[:, 2] / (BOX[2] / 5)).astype(int)
    for i in range(5):
        assert _d_m(d[k == i], syn.QUICK_CLASSES) == pytest.approx(d_m, abs=0.002)


@pytest.mark.parametrize("h", [0.05, 0.15, 0.25, 0.35, 0.45, 0.55])
def test_unsorted_horizontal_cut_reads_the_packed_dm(packing, syn, h):
    c, d, _ = packing
    classes = syn.QUICK_CLASSES
    d_m = _d_m(d, classes)
    cc, dd = syn.packing_slab(c, d, BOX, (-0.1, -0.1, h - 0.6), (1.3, 1.3, h + 0.1), top=h)
    window = (0.0, 1.2)
    one = (cc[:, 1] >= 0.0) & (cc[:, 1] < 1.2)  # one period across: no grain twice
    layer = surface_layer(cc[one], window, window, D_MAX, D_MAX, period_y=(0.0, 1.2))
    assert layer.size > 400
    assert _d_m(dd[one][layer], classes) == pytest.approx(d_m, abs=0.002)
    # the grains seen from above (the reported estimator before issue 12) are size-biased
    seen, _ = exposed_bodies(MemberSpheres(cc, dd / 2, np.arange(dd.size)), window, window, 0.01)
    assert _d_m(dd[seen], classes) - d_m > 0.005


@pytest.mark.parametrize("tan_phi", [0.4, 0.6])
def test_unsorted_sloping_cut_reads_the_packed_dm(packing, syn, tan_phi):
    c, d, _ = packing
    classes = syn.QUICK_CLASSES

    def plane(x):
        return 1.0 - tan_phi * x

    cc, dd = syn.packing_slab(c, d, BOX, (-0.1, 0.0, -0.1), (1.4, 1.2, 1.2), top=plane)
    one = (cc[:, 1] >= 0.0) & (cc[:, 1] < 1.2)
    cc, dd = cc[one], dd[one]
    layer = surface_layer(cc, (0.1, 1.2), (0.0, 1.2), D_MAX, D_MAX, period_y=(0.0, 1.2))
    assert _d_m(dd[layer], classes) == pytest.approx(_d_m(d, classes), abs=0.002)
    depth_below_plane = plane(cc[layer, 0]) - cc[layer, 2]
    assert np.all(depth_below_plane < D_MAX + 0.05)  # a layer along the slope, not a slab


def test_armoured_surface_reads_the_armour(syn):
    # 40 mm grains on a touching lattice, under two touching layers of 120 mm grains
    small = syn.simple_cubic(0.04, 30, 30, 10)
    big = syn.simple_cubic(0.12, 10, 10, 2, origin=(0.0, 0.0, 0.4))
    c = np.vstack([small, big])
    d = np.r_[np.full(len(small), 0.04), np.full(len(big), 0.12)]
    layer = surface_layer(c, (0.0, 1.2), (0.0, 1.2), D_MAX, D_MAX)
    assert set(np.unique(d[layer])) == {0.12} and layer.size >= 100
    assert _d_m(d[layer], syn.QUICK_CLASSES) == pytest.approx(0.12)
    # one armour layer only: the layer also takes the fine grains' top rows under it
    one = np.flatnonzero(c[:, 2] < 0.5)
    layer = one[surface_layer(c[one], (0.0, 1.2), (0.0, 1.2), D_MAX, D_MAX)]
    assert 0.04 in d[layer] and 0.12 in d[layer]
    assert 0.08 < _d_m(d[layer], syn.QUICK_CLASSES) < 0.12


def _pile_geometry(length):
    return ChannelGeometry(
        domain_lower=np.zeros(3),
        domain_upper=np.array([length, 1.2, 1.5]),
        periodic_y=True,
        block_x0=0.0,
        block_x1=1.0,
        block_width=1.2,
        block_height=1.0,
        classes=np.array([0.04, 0.05, 0.07, 0.09, 0.12]),
        gate_time=0.0,
    )


PLACEMENTS = [(0.0, 0.0), (0.4, 0.2), (0.8, 0.4), (0.25, 0.5)]  # shifts of the packing, m


@pytest.mark.parametrize("height", [6.5 * D_MAX, 7.7 * D_MAX])
@pytest.mark.parametrize("tan_phi", [0.4, 0.6])
def test_pile_of_known_slope_gives_tan_phi(packing, syn, height, tan_phi):
    c, d, _ = packing
    length = height / tan_phi + 0.6
    g = _pile_geometry(length)
    got, spreads = [], []
    for sx, sz in PLACEMENTS:
        shifted = np.mod(c + [sx, 0.0, sz], BOX)

        def plane(x, h=height, t=tan_phi):
            return h - t * x

        cc, dd = syn.packing_slab(
            shifted, d, BOX, (0.0, 0.0, 0.0), (length, 1.2, height + 0.1), top=plane
        )
        # back wall: centres in front of it; across, one period (no grain twice)
        one = (cc[:, 0] >= 0.0) & (cc[:, 1] >= 0.0) & (cc[:, 1] < 1.2)
        cc, dd = cc[one], dd[one]
        prof = surface_profile(MemberSpheres(cc, dd / 2, np.arange(dd.size)), g)
        fit = fit_repose(prof, 0.0)
        assert fit.n_points >= 10
        # the fitted bins are the part of the profile between 20 % and 80 % of its height
        assert fit.z_range == pytest.approx((0.2 * height, 0.8 * height), abs=0.05)
        got.append(fit.tan_phi)
        family = repose_window_family(prof, 0.0)
        assert family.shape == (len(FIT_WINDOWS),) and np.all(np.isfinite(family))
        spreads.append(np.ptp(family))
    got = np.array(got)
    assert np.mean(got) == pytest.approx(tan_phi, abs=0.01)
    assert np.all(np.abs(got - tan_phi) < 0.02)
    assert np.all(np.array(spreads) < 0.04)  # a plane: the windows agree to a few hundredths


def test_cluster_joined_only_across_the_periodic_boundary(syn):
    d, width = 0.04, 0.3
    # the pile: a touching row along x at y = 0.02; the toe: a touching row at y = 0.285 that
    # reaches the pile only through the periodic boundary (centres 0.035 m apart across it,
    # 0.265 m apart inside the period)
    pile = [[0.02 + 0.0399 * i, 0.02, 0.02] for i in range(30)]
    toe = [[pile[-1][0] + 0.0399 * (i + 1), 0.285, 0.02] for i in range(-2, 10)]
    far = [[3.0, 0.15, 0.02]]
    c = np.array(pile + toe + far)
    n = len(c)
    sph = MemberSpheres(c, np.full(n, d / 2), np.arange(n))
    vol = np.full(n, np.pi / 6 * d**3)
    front, members = cluster_front(sph, n, vol, period_y=(0.0, width))
    assert front == pytest.approx(toe[-1][0] + d / 2)
    assert members[: len(pile) + len(toe)].all() and not members[-1]
    # without the periodic boundary the toe is a separate cluster and the front falls short
    short, _ = cluster_front(sph, n, vol)
    assert short == pytest.approx(pile[-1][0] + d / 2)
    labels, _ = body_clusters(sph, n, 0.004, vol, period_y=(0.0, width))
    assert len(set(labels[: len(pile) + len(toe)])) == 1
    # centres outside the period (a body that left it) are wrapped first
    moved = c.copy()
    moved[len(pile) :, 1] -= width
    sph2 = MemberSpheres(moved, np.full(n, d / 2), np.arange(n))
    assert cluster_front(sph2, n, vol, period_y=(0.0, width))[0] == pytest.approx(front)


@pytest.fixture(scope="module")
def known_beds(packing, syn, tmp_path_factory):
    """Two beds of the packing (porosity known) as run files.

    * ``before``: the block behind its gate: x 0-1.0 m (end wall, gate), y 0-0.6 m (side
      walls), from the floor to a free surface at 1.0 m, in a 3 m channel; one frame at the
      gate removal, so the moving layer's bin across the gate (0.96-1.08 m) is cut by it.
    * ``after``: a flat deposit that fills a 1.9 m channel (end walls at 0 and 1.9 m, so its
      last 0.12 m bin is cut by the wall) to 0.8 m, framed after the gate removal, with one
      loose 120 mm grain 0.3 m above it (not part of the deposit).
    """
    c, d, solid = packing
    folder = tmp_path_factory.mktemp("beds")
    cb, db = syn.packing_slab(c, d, BOX, (0.0, 0.0, 0.0), (1.0, 0.6, 1.2), top=1.0)
    before = syn.bed_run(folder / "before.h5", cb, db, [3.0, 0.6, 2.0], [1.0, 0.6, 1.0], 1.0, [0.0])
    ca, da = syn.packing_slab(c, d, BOX, (0.0, 0.0, 0.0), (1.9, 0.6, 1.0), top=0.8)
    # a loose grain in the water above the deposit, over the column at x = 0.5 m
    ca, da = np.vstack([ca, [[0.5, 0.3, 1.1]]]), np.r_[da, 0.12]
    after = syn.bed_run(folder / "after.h5", ca, da, [1.9, 0.6, 2.0], [1.0, 0.6, 1.0], 1.0, [0, 1])
    return {"before": before, "after": after, "porosity": 1.0 - solid}


@pytest.mark.parametrize("name", ["before", "after"])
def test_bed_of_known_porosity_gives_its_moving_layer_porosity(known_beds, name):
    with RunFile(known_beds[name]) as run:
        g = ChannelGeometry.from_run(run)
        sv = SolidVolume(run, g)
        frame = run.frame(run.n_frames - 1)
        layer = sv.moving_layer(frame)
        assert layer.depth == pytest.approx(0.15)  # the paper's 0.3 m, scaled by 1.0 / 2.0
        assert layer.porosity == pytest.approx(known_beds["porosity"], abs=0.01)
        edges = layer.x_edges
        if name == "before":
            assert edges[-1] == pytest.approx(1.0) and edges[-2] == pytest.approx(0.96)
            assert layer.n_bins == 9  # the last bin is the 4 cm behind the gate
        else:
            assert edges[-1] == pytest.approx(1.9) and layer.n_bins == 16
        top = 1.0 if name == "before" else 0.8
        assert np.nanmean(layer.surface_z[layer.used]) == pytest.approx(top, abs=0.01)


@pytest.mark.parametrize("name", ["before", "after"])
def test_bed_of_known_porosity_gives_its_column_means(known_beds, name):
    with RunFile(known_beds[name]) as run:
        g = ChannelGeometry.from_run(run)
        sv = SolidVolume(run, g)
        frame = run.frame(run.n_frames - 1)
        d_max, d_min = float(np.max(g.classes)), float(np.min(g.classes))
        solid = 1.0 - known_beds["porosity"]
        for x in (0.5, 0.95) if name == "before" else (0.5, 1.85):
            prof = sv.column_profile(frame, x, z_top=1.2)
            # the column reaching past the gate / the end wall counts only its inside
            assert prof.x_range[1] <= (1.0 if name == "before" else 1.9) + 1e-12
            mean, surface = deposit_mean(prof, g.base_z + d_max, d_min, d_max)
            assert mean == pytest.approx(solid, abs=0.01)
            assert surface == pytest.approx(1.0 if name == "before" else 0.8, abs=0.01)
            # the mean of the profile up to a fixed height averages in the water above
            assert prof.mean(g.base_z + d_max, np.inf) < solid - 0.05

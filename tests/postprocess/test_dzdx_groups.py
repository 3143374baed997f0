"""dz/dx of the tracked groups: group sizes, known travel ratios and their standard errors.

Issue 12, item 4: the paper's tracking window scaled to the quick scenes' 1 m block held one
120 mm grain, so "large > small" rested on n = 1. The cases here:

* a block of the quick scenes' size and mix (1 m x 0.3 m x 1 m, cut from the dense unsorted
  packing of :func:`synthetic_runs.periodic_packing`, 40-120 mm at the volume fractions of
  scenes/quick_spheres.toml): both groups hold 20 grains or more, in the smallest window of the
  growth rule that gives them, while the paper's window, scaled, holds a few large grains;
* a block of the paper's size (2 m x 1 m x 2 m, same packing): the rule stays close to the
  paper's window;
* grains moved by known displacements, each class with its own ratio dz/dx: the time mean
  gives the ratio back (exactly without scatter, within three standard errors with it), and
  through :func:`postprocess.metrics.analyse_run` and the report;
* the standard error against the spread over 2000 seeded realisations of a group of 25.
"""

import copy
from types import SimpleNamespace

import numpy as np
import pytest

from postprocess.geometry import ChannelGeometry
from postprocess.metrics import analyse_run
from postprocess.report import write_report
from postprocess.sorting import (
    MIN_GROUP,
    TRACK_GROWTH,
    TrackedGroup,
    tracking_groups,
    tracking_window,
)

BOX = (1.2, 1.2, 0.6)
QUICK_BLOCK = (1.0, 0.3, 1.0)  # scenes/quick_spheres.toml: region_upper, fill height 1.0 m
RATIO = {0: -0.5, 4: -0.1}  # dz/dx of the 40 mm and the 120 mm class; the others: OTHER
OTHER = -0.8


def _geometry(block, domain, periodic=True):
    return ChannelGeometry(
        domain_lower=np.zeros(3),
        domain_upper=np.asarray(domain, dtype=float),
        periodic_y=periodic,
        block_x0=0.0,
        block_x1=block[0],
        block_width=block[1],
        block_height=block[2],
        classes=np.array([0.04, 0.05, 0.07, 0.09, 0.12]),
        gate_time=0.0,
    )


def _block(syn, packing, size):
    """The packing's grains whose centres lie in the box [0, size], m."""
    c, d, _ = packing
    cc, dd = syn.packing_slab(c, d, BOX, (0.0, 0.0, 0.0), size)
    inside = np.all((cc >= 0.0) & (cc <= np.asarray(size)), axis=1)
    return cc[inside], dd[inside]


@pytest.fixture(scope="module")
def packing(syn):
    """(centres, diameters, solid fraction) of the calibration packing (seed 1)."""
    return syn.periodic_packing(1, box=BOX)


@pytest.fixture(scope="module")
def quick_block(syn, packing):
    return _block(syn, packing, QUICK_BLOCK)


def _inside(window, c):
    ok = np.ones(len(c), dtype=bool)
    for axis, key in enumerate("xyz"):
        ok &= (c[:, axis] >= window[key][0]) & (c[:, axis] <= window[key][1])
    return ok


def test_quick_block_groups_hold_twenty_grains(quick_block, syn):
    c, d = quick_block
    g = _geometry(QUICK_BLOCK, (4.0, 0.3, 2.2))
    k = g.class_of(d)
    assert 25 <= np.sum(k == 4) <= 40  # the quick block holds about 32 grains of 120 mm
    # the paper's window scaled (x 0.4-0.6 m, |y - 0.15| < 0.09 m, z 0.8-1.0 m): a few large
    x, y, z = g.paper_x([0.8, 1.2]), g.paper_y([-0.3, 0.3]), g.paper_z([1.6, 2.0])
    paper = {"x": x, "y": y, "z": z}
    assert np.sum(_inside(paper, c) & (k == 4)) <= 3
    small, large, win = tracking_groups(g, d, c)
    assert small.bodies.size >= MIN_GROUP and large.bodies.size >= MIN_GROUP
    assert np.all(k[small.bodies] == 0) and np.all(k[large.bodies] == 4)
    assert win["y"] == pytest.approx((0.0, 0.3))  # the whole width
    # the smallest window of the rule that gives both groups 20 grains
    step = TRACK_GROWTH.index(win["growth"])
    assert step > 0
    before = _inside(tracking_window(g, TRACK_GROWTH[step - 1]), c)
    assert min(np.sum(before & (k == 0)), np.sum(before & (k == 4))) < MIN_GROUP
    now = _inside(tracking_window(g, win["growth"]), c)
    assert np.array_equal(np.flatnonzero(now & (k == 4)), large.bodies)
    assert win["block_fraction"] == pytest.approx(min(0.2 * win["growth"], 1.0) ** 2)


def test_paper_block_stays_near_the_paper_window(syn, packing):
    c, d = _block(syn, packing, (2.0, 1.0, 2.0))
    g = _geometry((2.0, 1.0, 2.0), (8.0, 1.0, 3.0), periodic=False)
    small, large, win = tracking_groups(g, d, c)
    assert min(small.bodies.size, large.bodies.size) >= MIN_GROUP
    assert win["growth"] <= 1.5 and win["block_fraction"] <= 0.09
    assert win["x"][0] >= 0.7 and win["x"][1] <= 1.3 and win["z"][0] >= 1.4


def _known_displacement(rng, c, d, classes, sigma):
    """Travel of each grain: dx up to half its height above its resting height, dz = r dx.

    ``r`` is the class's ratio (:data:`RATIO`, :data:`OTHER`) plus ``sigma`` x a standard
    normal scatter, independent of dx.
    """
    k = np.argmin(np.abs(d[:, None] - classes[None, :]), axis=1)
    dx = 0.5 * rng.uniform(0.5, 1.0, len(d)) * (c[:, 2] - 0.5 * d)
    r = np.array([RATIO.get(int(i), OTHER) for i in k]) + sigma * rng.standard_normal(len(d))
    disp = np.zeros_like(c)
    disp[:, 0], disp[:, 2] = dx, r * dx
    return disp


@pytest.mark.parametrize("sigma", [0.0, 0.05])
def test_known_travel_ratio_per_group(quick_block, syn, sigma):
    c, d = quick_block
    g = _geometry(QUICK_BLOCK, (4.0, 0.3, 2.2))
    rng = np.random.default_rng(11)
    disp = _known_displacement(rng, c, d, g.classes, sigma)
    small, large, _ = tracking_groups(g, d, c)
    f = np.linspace(0.0, 1.0, 8)
    for grp, ratio in ((small, RATIO[0]), (large, RATIO[4])):
        pos = c[None, grp.bodies] + f[:, None, None] * disp[None, grp.bodies]
        st = grp.travel(c, pos, during=f > 0)
        assert st.n == grp.bodies.size >= MIN_GROUP
        assert np.isnan(st.ratio[0]) and np.all(np.isfinite(st.ratio[1:]))
        if sigma == 0.0:
            assert st.mean == pytest.approx(ratio, abs=1e-12)
            assert st.mean_se == pytest.approx(0.0, abs=1e-12)
            continue
        dx = disp[grp.bodies, 0]
        exact_se = sigma * np.sqrt(np.sum(dx**2)) / np.sum(dx)  # given the dx drawn
        assert abs(st.mean - ratio) < 3.0 * exact_se
        assert st.mean_se == pytest.approx(exact_se, rel=0.4)
        assert st.se[-1] == pytest.approx(st.mean_se, rel=1e-9)  # all frames alike


def test_standard_error_matches_the_spread_over_realisations():
    rng = np.random.default_rng(5)
    n, reps = 25, 2000
    t = np.linspace(0.0, 1.0, 6)
    grp = TrackedGroup(0.04, np.arange(n))
    start = np.zeros((n, 3))
    means, mean_se2, last, last_se2 = [], [], [], []
    for _ in range(reps):
        v = rng.uniform(0.2, 1.0, n)  # horizontal speed, m/s
        r = -0.4 + 0.1 * rng.standard_normal(n)  # each grain's own dz/dx
        pos = np.zeros((t.size, n, 3))
        pos[..., 0] = t[:, None] * v
        # frame-to-frame jitter: the frames of one realisation are correlated, not identical
        pos[..., 2] = t[:, None] * v * r + 0.01 * rng.standard_normal((t.size, n))
        st = grp.travel(start, pos, during=t > 0)
        means.append(st.mean)
        mean_se2.append(st.mean_se**2)
        last.append(st.ratio[-1])
        last_se2.append(st.se[-1] ** 2)
    means, last = np.array(means), np.array(last)
    assert np.mean(means) == pytest.approx(-0.4, abs=3 * np.std(means) / np.sqrt(reps))
    assert np.mean(mean_se2) / np.var(means, ddof=1) == pytest.approx(1.0, abs=0.1)
    assert np.mean(last_se2) / np.var(last, ddof=1) == pytest.approx(1.0, abs=0.1)
    # frames taken as independent samples would understate the spread of the time mean
    naive = np.var(means, ddof=1) / (t.size - 1)
    assert np.mean(mean_se2) > 2.0 * naive


@pytest.fixture(scope="module")
def displaced_analysis(quick_block, syn, tmp_path_factory):
    """Metrics of a run file of the quick block moved by known displacements (sigma 0.05)."""
    c, d = quick_block
    rng = np.random.default_rng(3)
    disp = _known_displacement(rng, c, d, syn.QUICK_CLASSES, 0.05)
    folder = tmp_path_factory.mktemp("displaced")
    syn.displaced_block_run(folder / "particles.h5", c, d, disp, (4.0, 0.3, 2.2), QUICK_BLOCK)
    a = analyse_run(folder)
    try:
        return copy.deepcopy(a.metrics), copy.deepcopy(a.series), folder
    finally:
        a.close()


def _rows(m, folder, reference):
    text = write_report(SimpleNamespace(metrics=m, folder=folder), folder, reference).read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and len(cells) >= 3:
            rows[cells[0]] = cells
    return rows, text


REFERENCE = {"results": {"spheres": {"tan_repose": 0.4}}}


def test_analysis_gives_the_known_ratios_and_the_report_states_them(displaced_analysis):
    m, series, folder = displaced_analysis
    assert m["dzdx_small_count"] >= MIN_GROUP and m["dzdx_large_count"] >= MIN_GROUP
    assert m["tracking_window_growth"] > 1.0
    for group, ratio in (("small", RATIO[0]), ("large", RATIO[4])):
        se = m[f"dzdx_{group}_mean_se"]
        assert 0.0 < se < 0.05
        assert abs(m[f"dzdx_{group}_mean"] - ratio) < 3.0 * se
        assert series[f"dzdx_{group}_se"].shape == series[f"dzdx_{group}"].shape
    diff = m["dzdx_large_minus_small"]
    assert diff == pytest.approx(m["dzdx_large_mean"] - m["dzdx_small_mean"])
    assert m["dzdx_large_minus_small_se"] == pytest.approx(
        np.hypot(m["dzdx_large_mean_se"], m["dzdx_small_mean_se"])
    )
    rows, text = _rows(copy.deepcopy(m), folder, REFERENCE)
    large = rows["dz/dx large group (120 mm), time mean"][1]
    assert f"(n = {m['dzdx_large_count']})" in large and "+-" in large
    assert "not conclusive" not in large
    diff_row = rows["dz/dx large - small"]
    assert diff_row[1].endswith("large > small (more than 2 SE)")
    assert "paper's 2 m block" in diff_row[2]  # a 1 m block set beside the paper's Figure 8
    assert f"s = {m['tracking_window_growth']:.3g}" in text and "whole channel width" in text


@pytest.fixture(scope="module")
def few_large_analysis(quick_block, syn, tmp_path_factory):
    """As :func:`displaced_analysis`, but all 120 mm grains except 7 made 90 mm ones."""
    c, d = quick_block
    d = d.copy()
    large = np.flatnonzero(d == 0.12)
    d[large[7:]] = 0.09
    rng = np.random.default_rng(3)
    disp = _known_displacement(rng, c, d, syn.QUICK_CLASSES, 0.05)
    folder = tmp_path_factory.mktemp("few_large")
    syn.displaced_block_run(folder / "particles.h5", c, d, disp, (4.0, 0.3, 2.2), QUICK_BLOCK)
    a = analyse_run(folder)
    try:
        return copy.deepcopy(a.metrics), folder
    finally:
        a.close()


def test_small_group_is_not_conclusive(few_large_analysis, displaced_analysis):
    m, folder = few_large_analysis
    # seven 120 mm grains in the block: the window grows to the whole block and takes them all
    assert m["dzdx_large_count"] == 7 and m["tracking_window_growth"] == TRACK_GROWTH[-1]
    assert np.isnan(m["dzdx_large_mean"]) and np.isnan(m["dzdx_large_minus_small"])
    # the value is kept beside the refusal: the large class's ratio (3 x its SE given the dx of
    # these seven grains is 0.063; the sample SE of seven grains is itself too uncertain to use)
    assert abs(m["dzdx_large_mean_unchecked"] - RATIO[4]) < 0.07
    assert m["dzdx_large_mean_se_unchecked"] > 0.0
    assert np.isfinite(m["dzdx_small_mean"])  # the small group is large enough
    rows, _ = _rows(copy.deepcopy(m), folder, REFERENCE)
    large = rows["dz/dx large group (120 mm), time mean"][1]
    assert large.endswith("(n = 7, fewer than 20: not conclusive)") and "+-" in large
    diff = rows["dz/dx large - small"][1]
    assert "not conclusive" in diff and "large > small (more" not in diff
    # a difference inside two standard errors is not a finding either
    m = copy.deepcopy(displaced_analysis[0])
    m["dzdx_large_minus_small_unchecked"] = 0.01
    m["dzdx_large_minus_small_se_unchecked"] = 0.02
    rows, _ = _rows(m, folder, REFERENCE)
    assert rows["dz/dx large - small"][1].endswith("within 2 SE, not resolved")

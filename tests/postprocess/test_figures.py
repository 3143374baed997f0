"""Figures a paper could show (issue 12, item 5), checked on a synthetic pair of runs.

Every figure of a run and the comparison of a pair: nothing (label, title, legend, tick label)
reaches past the canvas; every axis of every panel has a label with its unit (colour bars and
3-D z axes included when a figure has them); the snapshots are the frames nearest to 0, 0.5,
1, 2 s after the gate and the last, titled with their own times; a run keeps one colour, not a
size class's, in every comparison figure whichever run's folder it is drawn for.
"""

import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import same_color

from postprocess.figures import (
    FIGURE_NAMES,
    RUN_COLOURS,
    class_colours,
    comparison_figure,
    draw_comparison,
    figure_drawers,
    run_colours,
    snapshot_frames,
    write_all_figures,
)
from postprocess.metrics import analyse_run

UNIT = re.compile(r"\([^()]+\)\s*$")  # a label ends with its unit in brackets


@pytest.fixture(scope="module")
def pair(syn, tmp_path_factory):
    """Analyses of the synthetic collapse as spheres and as two-sphere clumps ('gravel')."""
    a, b = tmp_path_factory.mktemp("spheres"), tmp_path_factory.mktemp("gravel")
    syn.collapse_run(a / "particles.h5", seed=0)
    off, rad = syn.two_sphere_template(0.2)
    shapes = {"sphere": (np.zeros((1, 3)), np.array([0.5])), "duo": (off, rad)}
    syn.collapse_run(
        b / "particles.h5", seed=1, shapes=shapes, shape_index_fn=lambda n: np.ones(n, dtype=int)
    )
    runs = [analyse_run(a), analyse_run(b)]
    yield runs
    for r in runs:
        r.close()


def _outside_canvas(fig):
    """Descriptions of the text and legends of ``fig`` that reach past its canvas."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    w, h = fig.bbox.width, fig.bbox.height
    out = []

    def check(artist, what):
        if artist is None or not artist.get_visible():
            return
        if hasattr(artist, "get_text") and not artist.get_text():
            return
        bb = artist.get_window_extent(renderer)
        if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > w + 1 or bb.y1 > h + 1:
            out.append(f"{what}: {bb.bounds} outside (0, 0, {w}, {h})")

    for k, ax in enumerate(fig.axes):
        check(ax.xaxis.label, f"axes {k} x label")
        check(ax.yaxis.label, f"axes {k} y label")
        check(ax.title, f"axes {k} title")
        check(ax.get_legend(), f"axes {k} legend")
        for ticks, labels, lim in (
            (ax.get_xticks(), ax.get_xticklabels(), ax.get_xlim()),
            (ax.get_yticks(), ax.get_yticklabels(), ax.get_ylim()),
        ):
            lo, hi = sorted(lim)
            span = 1e-9 * (hi - lo)
            for loc, t in zip(ticks, labels, strict=True):
                if lo - span <= loc <= hi + span:  # ticks outside the view are not drawn
                    check(t, f"axes {k} tick label {t.get_text()!r}")
    for leg in fig.legends:
        check(leg, "figure legend")
    for t in fig.texts:
        check(t, f"figure text {t.get_text()!r}")
    # and everything the layout measures, together (in inches)
    tight = fig.get_tightbbox(renderer)
    wi, hi = fig.get_size_inches()
    tol = 1.0 / fig.dpi
    if tight.x0 < -tol or tight.y0 < -tol or tight.x1 > wi + tol or tight.y1 > hi + tol:
        out.append(f"tight bbox {tight.bounds} outside (0, 0, {wi}, {hi}) in")
    return out


def _unlabelled_axes(fig):
    """Axes of ``fig`` whose labels are missing or carry no unit."""
    out = []
    for k, ax in enumerate(fig.axes):
        cbar = getattr(ax, "_colorbar", None)
        if cbar is not None:  # a colour bar: the label along its long axis
            long = ax.yaxis if cbar.orientation == "vertical" else ax.xaxis
            labels = {"colour bar": long.get_label_text()}
        else:
            labels = {"x": ax.get_xlabel(), "y": ax.get_ylabel()}
            if hasattr(ax, "get_zlabel"):  # 3-D axes
                labels["z"] = ax.get_zlabel()
        for axis, text in labels.items():
            if not text.strip() or not UNIT.search(text):
                out.append(f"axes {k} ({ax.get_title()!r}) {axis} label {text!r}")
    return out


def test_every_figure_fits_its_canvas_and_labels_every_axis_with_units(pair):
    a, b = pair
    drawers = figure_drawers(paper_tan=0.4) + [("comparison", lambda r: draw_comparison(r, b))]
    problems = []
    for name, draw in drawers:
        fig = draw(a)
        try:
            assert fig.axes, name
            problems += [f"{name}: {p}" for p in _outside_canvas(fig)]
            problems += [f"{name}: {p}" for p in _unlabelled_axes(fig)]
        finally:
            plt.close(fig)
    assert not problems, "\n".join(problems)


def test_the_checks_catch_a_clipped_label_and_a_missing_unit():
    fig, ax = plt.subplots(figsize=(3, 2))  # no layout engine: the y label is drawn off the left
    ax.plot([0, 1], [0, 1e6])
    ax.set_ylabel("a long label that leaves the canvas (m)", fontsize=14)
    ax.set_xlabel("time")
    fig.subplots_adjust(left=0.0)
    try:
        assert any("y label" in p for p in _outside_canvas(fig))
        assert any("x label 'time'" in p for p in _unlabelled_axes(fig))
        cb = fig.colorbar(ax.scatter([0], [0], c=[1.0]))
        assert any("colour bar" in p for p in _unlabelled_axes(fig))
        cb.set_label("speed (m/s)")
        assert not any("colour bar" in p for p in _unlabelled_axes(fig))
        ax3 = fig.add_subplot(2, 2, 4, projection="3d")
        ax3.set_xlabel("x (m)")
        ax3.set_ylabel("y (m)")
        assert any("z label" in p for p in _unlabelled_axes(fig))
    finally:
        plt.close(fig)


def test_figures_are_written(pair, tmp_path):
    a, b = pair
    names = write_all_figures(a, tmp_path, paper_tan=0.4)
    names.append(comparison_figure(a, b, tmp_path / "compare_surface.png"))
    assert names == [*FIGURE_NAMES, "compare_surface.png"]
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_snapshot_frames_are_the_nearest_to_the_times_that_exist():
    t = np.round(np.arange(0.0, 5.01, 0.1), 10)
    assert list(t[snapshot_frames(t, 0, 0.0)]) == pytest.approx([0.0, 0.5, 1.0, 2.0, 5.0])
    # gate at 0.23 s, irregular frames, the run ends at 1.9 s: 2 s after the gate is past the end
    t = np.array([0.0, 0.2, 0.31, 0.7, 0.74, 1.2, 1.25, 1.9])
    frames = snapshot_frames(t, 1, 0.23)
    assert list(frames) == [1, 4, 6, 7]  # 0.2 (nearest 0.23), 0.74 (0.73), 1.25 (1.23), last
    # the last frame close to a wanted time is not drawn twice
    t = np.linspace(0.0, 1.0, 11)
    assert list(snapshot_frames(t, 0, 0.0)) == [0, 5, 10]


def test_snapshots_show_the_collapse_with_their_times(pair):
    a, _ = pair
    fig = dict(figure_drawers())["fig05_snapshots.png"](a)
    try:
        titles = [ax.get_title() for ax in fig.axes]
    finally:
        plt.close(fig)
    # the synthetic run has frames every 0.1 s to 1.0 s and comes to rest at 0.6 s
    assert titles[:2] == ["t - t_gate = 0.00 s", "t - t_gate = 0.50 s"]
    assert titles[2] == "t - t_gate = 1.00 s (last frame; at rest from 0.60 s)"
    assert len(titles) == 3


def test_one_colour_per_run_whatever_the_order():
    spheres, gravel = ("spheres", "quick_spheres"), ("gravel", "quick_gravel")
    assert run_colours([spheres, gravel]) == [RUN_COLOURS["spheres"], RUN_COLOURS["gravel"]]
    assert run_colours([gravel, spheres]) == [RUN_COLOURS["gravel"], RUN_COLOURS["spheres"]]
    # two runs of one kind: distinct colours, each run keeping its own in either order
    one, two = ("spheres", "seed1"), ("spheres", "seed2")
    c12, c21 = run_colours([one, two]), run_colours([two, one])
    assert c12[0] != c12[1] and c12 == c21[::-1]
    # no run colour is a size class's (the paper's five and spare ones)
    classes = class_colours(np.array([0.04, 0.05, 0.07, 0.09, 0.12, 0.15, 0.2, 0.3]))
    runs = run_colours([("spheres", "a"), ("gravel", "b"), ("spheres", "c"), ("gravel", "d")])
    assert len(set(runs)) == 4
    assert not any(same_color(r, c) for r in runs for c in classes)


def test_comparison_figures_draw_each_run_in_its_colour(pair):
    a, b = pair
    expect = {
        "collapse0 (spheres)": RUN_COLOURS["spheres"],
        "collapse1 (gravel)": RUN_COLOURS["gravel"],
    }
    for first, second in ((a, b), (b, a)):  # as drawn in either run's results folder
        fig = draw_comparison(first, second)
        try:
            lines = [
                ln for ax in fig.axes for ln in ax.get_lines() if not ln.get_label().startswith("_")
            ]
            assert len(lines) >= 10
            for ln in lines:
                run = next(k for k in expect if ln.get_label().startswith(k))
                assert same_color(ln.get_color(), expect[run]), ln.get_label()
        finally:
            plt.close(fig)

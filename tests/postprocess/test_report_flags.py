"""Report lines that set a number beside the paper's say when the comparison is not like for like.

Issue 12: no report line compares a biased or scale-mismatched number with the paper without
saying so. The cases: the paper's time to rest and surface d_m exist only for its 2 m block; a
deposit that is not at rest gives a lower bound of the runout; the grains seen from above are
size-biased; a dz/dx group of fewer than 20 grains is not compared (the quick scenes' large
group holds about one grain).
"""

import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest

from postprocess.metrics import analyse_run
from postprocess.report import write_report
from postprocess.sorting import MIN_GROUP

REFERENCE = {
    "setup": {"initial_volume_concentration": 0.7, "mean_diameter_mm": 70.0},
    "results": {
        "spheres": {
            "tan_repose": 0.4,
            "runout_tip": 5.0,
            "time_to_rest": 7.0,
            "surface_dm_mm": 81.0,
            "runout_tip_1m_block": 2.5,
        }
    },
}


@pytest.fixture(scope="module")
def collapse_metrics(syn, tmp_path_factory):
    """The metrics of the synthetic collapse (0.6 m block at rest at 0.6 s)."""
    folder = tmp_path_factory.mktemp("collapse")
    syn.collapse_run(folder / "particles.h5")
    a = analyse_run(folder)
    try:
        return copy.deepcopy(a.metrics)
    finally:
        a.close()


def _table(m, tmp_path):
    analysis = SimpleNamespace(metrics=m, folder=tmp_path)
    text = write_report(analysis, tmp_path, reference=REFERENCE).read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and len(cells) >= 3:
            rows[cells[0]] = cells
    return rows, text


def _as_block(m, length, height):
    m["block"] = dict(m["block"], x1=m["block"]["x0"] + length, height=height)
    m["block"]["scale_xyz"] = [length / 2.0, m["block"]["scale_xyz"][1], height / 2.0]
    return m


def test_small_dzdx_groups_are_refused(collapse_metrics, tmp_path):
    m = collapse_metrics
    assert m["dzdx_min_group"] == MIN_GROUP == 20
    assert m["dzdx_small_count"] < MIN_GROUP and m["dzdx_large_count"] < MIN_GROUP
    assert m["dzdx_small_mean"] is None or math.isnan(m["dzdx_small_mean"])
    assert np.isfinite(m["dzdx_small_mean_unchecked"])  # the value is kept, not reported
    rows, _ = _table(copy.deepcopy(m), tmp_path)
    large = rows["dz/dx large group, mean"]
    assert "not compared" in large[1] and "not testable" in large[2]
    # with groups of 20 grains or more the values are compared
    big = copy.deepcopy(m)
    big.update(dzdx_small_count=25, dzdx_large_count=30, dzdx_small_mean=-0.5)
    big["dzdx_large_mean"] = -0.1
    rows, _ = _table(big, tmp_path)
    assert rows["dz/dx large group, mean"][1:] == ["-0.1 (n = 30)", "> small"]


def test_scale_mismatched_paper_values_are_flagged(collapse_metrics, tmp_path):
    m = _as_block(copy.deepcopy(collapse_metrics), 1.0, 1.0)
    rows, _ = _table(m, tmp_path)
    assert "not comparable" in rows["time to rest after the gate (s)"][2]
    assert "not comparable" in rows["d_m surface layer after (mm)"][2]
    assert rows["runout tip from the back face (m)"][2] == "2.5 (paper's 1 m block)"
    # the paper's own 2 m x 2 m block: plain comparisons
    m = _as_block(copy.deepcopy(collapse_metrics), 2.0, 2.0)
    rows, _ = _table(m, tmp_path)
    assert rows["time to rest after the gate (s)"][2] == "7"
    assert "not comparable" not in rows["d_m surface layer after (mm)"][2]
    assert "not stated" in rows["d_m surface layer after (mm)"][2]


def test_deposit_not_at_rest_gives_a_lower_bound(collapse_metrics, tmp_path):
    m = copy.deepcopy(collapse_metrics)
    m["time_to_rest"] = float("nan")
    m["final_cluster_kinetic_energy"] = 7.0 * m["rest_kinetic_energy"]
    rows, _ = _table(m, tmp_path)
    assert "not at rest" in rows["time to rest after the gate (s)"][1]
    assert "7 x the rest threshold" in rows["time to rest after the gate (s)"][1]
    assert "lower bound" in rows["runout tip from the back face (m)"][1]


def test_biased_surface_count_is_flagged(collapse_metrics, tmp_path):
    rows, text = _table(copy.deepcopy(collapse_metrics), tmp_path)
    seen = rows["d_m seen from above, before / after (mm)"]
    assert "coarse" in seen[2]
    assert "surface layer" in text and "test_calibration" in text

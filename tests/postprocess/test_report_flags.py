"""Report lines that set a number beside the paper's say when the comparison is not like for like.

Issue 12: no report line compares a biased or scale-mismatched number with the paper without
saying so. The cases: the paper's time to rest and surface d_m exist only for its 2 m block; a
deposit that is not at rest gives a lower bound of the runout; the grains seen from above are
size-biased; a dz/dx group of fewer than 20 grains is not conclusive and "large > small" is
then flagged (tests/postprocess/test_dzdx_groups.py has the cases run through the analysis).
"""

import copy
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


def _table(m, tmp_path, reference=REFERENCE):
    analysis = SimpleNamespace(metrics=m, folder=tmp_path)
    text = write_report(analysis, tmp_path, reference=reference).read_text()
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


def test_dzdx_groups_of_fewer_than_twenty_are_not_conclusive(collapse_metrics, tmp_path):
    m = copy.deepcopy(collapse_metrics)
    assert m["dzdx_min_group"] == MIN_GROUP == 20
    # the widened window gives the synthetic collapse's groups 20 grains or more
    assert m["dzdx_small_count"] >= MIN_GROUP and m["dzdx_large_count"] >= MIN_GROUP
    assert np.isfinite(m["dzdx_small_mean"]) and np.isfinite(m["dzdx_small_mean_se"])
    rows, _ = _table(copy.deepcopy(m), tmp_path)
    assert "not conclusive" not in rows["dz/dx small group (46 mm), time mean"][1]
    m["dzdx_small_count"] = 3
    rows, _ = _table(m, tmp_path)
    assert rows["dz/dx small group (46 mm), time mean"][1].endswith(
        "(n = 3, fewer than 20: not conclusive)"
    )
    assert "'large > small' not conclusive" in rows["dz/dx large - small"][1]
    assert "paper's 2 m block" in rows["dz/dx large - small"][2]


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


def test_paper_values_are_matched_to_the_block(collapse_metrics, tmp_path):
    ref = copy.deepcopy(REFERENCE)
    ref["results"]["spheres"].update(
        time_to_rest_1m_block=3.5, surface_dm_mm_1m_block=78.0, runout_tip_movable_bed=4.8
    )
    rest, dm = "time to rest after the gate (s)", "d_m surface layer after (mm)"
    # a 1 m block beside the paper's 1 m values, where it has them
    rows, _ = _table(_as_block(copy.deepcopy(collapse_metrics), 1.0, 1.0), tmp_path, ref)
    assert rows[rest][2] == "3.5 (paper's 1 m block)"
    assert rows[dm][2] == "78 (paper's 1 m block; the paper's estimator is not stated)"
    # a block the paper did not run: its 2 m values, flagged with the block's length
    rows, _ = _table(_as_block(copy.deepcopy(collapse_metrics), 1.5, 1.5), tmp_path, ref)
    assert rows[rest][2] == "7 (paper's 2 m block, no value for a 1.5 m block: not comparable)"
    assert rows["runout tip from the back face (m)"][2] == "5 (x 0.75 = 3.75)"
    # a movable bed under a 2 m block: the movable-bed runout; fixed-bed values flagged
    m = _as_block(copy.deepcopy(collapse_metrics), 2.0, 2.0)
    m["bed_height"] = 0.2
    rows, _ = _table(m, tmp_path, ref)
    assert rows["runout tip from the back face (m)"][2] == "4.8 (paper's movable bed)"
    assert rows[rest][2] == "7 (paper's fixed bed: not comparable)"
    assert "paper's fixed bed: not comparable" in rows[dm][2]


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

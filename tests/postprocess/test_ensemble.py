"""The ensemble summary over packing seeds (:mod:`postprocess.ensemble`): mean, standard error and
t intervals against hand-computed values, like-for-like paper comparisons, and the report."""

from __future__ import annotations

import json
import math

import pytest

from postprocess.ensemble import METRICS, ensemble, summarise, write_ensemble
from postprocess.report import load_reference


def test_summary_of_three_values_by_hand():
    s = summarise([1.0, 2.0, 3.0, None, float("nan")])
    assert s["n"] == 3 and s["mean"] == pytest.approx(2.0)
    assert s["sd"] == pytest.approx(1.0)
    assert s["se"] == pytest.approx(1.0 / math.sqrt(3.0))
    # t(0.975, 2) = 4.302653
    assert s["ci95"] == pytest.approx(4.302653 / math.sqrt(3.0), rel=1e-6)
    one = summarise([0.4])
    assert one["n"] == 1 and one["mean"] == 0.4 and math.isnan(one["ci95"])


def _metrics(kind, tan, runout, block=1.0, bed=0.0, rest=5.0):
    m = {key: 1.0 for key, _, _ in METRICS}
    m.update(
        kind=kind,
        tan_repose=tan,
        runout_tip=runout,
        time_to_rest=rest,
        bed_height=bed,
        block={"x0": 0.0, "x1": block, "height": block, "width": 0.3, "base_z": 0.0},
        tan_repose_window_min=tan - 0.02,
        tan_repose_window_max=tan + 0.04,
    )
    return m


def test_paper_comparisons_are_like_for_like_and_tested_against_the_interval(tmp_path, syn):
    ref = load_reference()
    spheres = syn.metrics_runs(
        tmp_path,
        "s",
        [_metrics("spheres", t, r) for t, r in ((0.30, 2.4), (0.32, 2.5), (0.31, 2.6))],
    )
    gravel = syn.metrics_runs(
        tmp_path,
        "g",
        [_metrics("gravel", t, r) for t, r in ((0.45, 2.0), (0.47, 2.2), (0.46, 2.1))],
    )
    out = ensemble({"s": spheres, "g": gravel}, ref)
    tan = out["scenes"]["s"]["metrics"]["tan_repose"]
    assert tan["mean"] == pytest.approx(0.31) and tan["paper"] == 0.4
    assert tan["beyond_uncertainty"] is True  # 0.09 off, interval 0.025
    run = out["scenes"]["s"]["metrics"]["runout_tip"]
    assert run["paper"] == 2.5 and "1 m block" in run["paper_note"]
    assert run["beyond_uncertainty"] is False  # 2.5 +- 0.25 holds the paper's 2.5
    rest = out["scenes"]["s"]["metrics"]["time_to_rest"]
    assert rest["paper"] is None and "not comparable" in rest["paper_note"]
    assert out["scenes"]["s"]["tan_window_half_range"]["mean"] == pytest.approx(0.03)
    d = out["difference"]["tan_repose"]
    assert d["diff"] == pytest.approx(0.15)
    assert d["se"] == pytest.approx(math.sqrt(2 * (0.01 / math.sqrt(3)) ** 2))
    assert d["beyond_uncertainty"] is True
    assert out["difference"]["runout_tip"]["beyond_uncertainty"] is True
    r = out["tan_ratio"]
    assert r["ratio"] == pytest.approx(0.46 / 0.31)
    rel = math.hypot(0.01 / math.sqrt(3) / 0.31, 0.01 / math.sqrt(3) / 0.46)
    assert r["se"] == pytest.approx(0.46 / 0.31 * rel)
    assert r["ci95"] == pytest.approx(4.302653 * r["se"], rel=1e-6)  # t(0.975, 2)
    assert r["beyond_uncertainty"] is False  # 1.484 +- 0.08 holds 1.5


def test_a_two_metre_block_on_a_movable_bed_uses_the_papers_movable_bed(tmp_path, syn):
    ref = load_reference()
    rows = [_metrics("gravel", 0.5, 4.0 + 0.1 * k, block=2.0, bed=0.2) for k in range(3)]
    out = ensemble({"g": syn.metrics_runs(tmp_path, "g", rows)}, ref)
    m = out["scenes"]["g"]["metrics"]
    assert m["runout_tip"]["paper"] == 4.0 and "movable" in m["runout_tip"]["paper_note"]
    assert m["time_to_rest"]["paper"] is None
    assert out["difference"] is None


def test_the_ensemble_report_is_written_with_every_seed(tmp_path, syn):
    rows = [
        _metrics("spheres", 0.30 + 0.01 * k, 2.5, rest=None if k == 2 else 6.0) for k in range(3)
    ]
    folders = syn.metrics_runs(tmp_path, "s", rows)
    path = write_ensemble(tmp_path, {"quick_spheres": folders})
    text = path.read_text()
    assert "## quick_spheres (spheres, 3 seeds, 2 at rest)" in text
    assert "0.3, 0.31, 0.32" in text and "within uncertainty" in text
    data = json.loads((tmp_path / "ensemble.json").read_text())
    assert data["scenes"]["quick_spheres"]["metrics"]["time_to_rest"]["n"] == 2

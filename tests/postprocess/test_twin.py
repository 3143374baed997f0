"""A coupled run beside its quiescent twin (:mod:`postprocess.twin`): verdicts of one pair against
the analysis spread, paired differences over seeds against hand-computed t intervals, the
packing check, and the ensemble's paired section."""

from __future__ import annotations

import math

import pytest

from postprocess.ensemble import ensemble, write_ensemble
from postprocess.twin import TWIN_METRICS, pair_rows, pair_section, paired_differences


def _metrics(kind="spheres", tan=0.3, runout=2.5, rest=4.0, porosity=0.35, windows=None):
    m = {key: 1.0 for key, _, _ in TWIN_METRICS}
    for key in ("dzdx_small_mean", "dzdx_large_mean", "dzdx_large_minus_small"):
        m[key + "_se"] = 0.01
    m.update(
        kind=kind,
        tan_repose=tan,
        tan_repose_windows=windows if windows is not None else [tan - 0.01, tan, tan + 0.02],
        tan_repose_window_min=tan - 0.01,
        tan_repose_window_max=tan + 0.02,
        runout_tip=runout,
        time_to_rest=rest,
        initial_porosity=porosity,
        packed_dm_mm=70.0,
        n_bodies=1000,
        bed_height=0.0,
        block={"x0": 0.0, "x1": 1.0, "height": 1.0, "width": 0.3, "base_z": 0.0},
    )
    return m


def _row(rows, key):
    return next(r for r in rows if r["key"] == key)


def test_one_pair_is_judged_against_the_analysis_spread_only():
    coupled = _metrics(tan=0.20, windows=[0.19, 0.20, 0.22], rest=None)
    twin = _metrics(tan=0.30, windows=[0.29, 0.30, 0.31])
    rows = pair_rows(coupled, twin)
    tan = _row(rows, "tan_repose")
    assert tan["diff"] == pytest.approx(-0.10)
    assert tan["spread"] == pytest.approx((-0.10, -0.09))  # window by window
    assert tan["verdict"].startswith("larger than the analysis spread")
    assert "realisation spread not measured" in tan["verdict"]
    # the same difference with windows that straddle zero is not resolved
    twin_wide = _metrics(tan=0.30, windows=[0.18, 0.30, 0.31])
    assert _row(pair_rows(coupled, twin_wide), "tan_repose")["verdict"] == (
        "within the analysis spread"
    )
    run = _row(rows, "runout_tip")
    assert run["flags"] == ["coupled run not at rest: lower bound"]
    assert run["spread"] is None and "not measured" in run["verdict"]
    dz = _row(rows, "dzdx_small_mean")  # equal means, SE 0.01 each: +- 2 sqrt(2) 0.01
    assert dz["spread"] == pytest.approx((-0.02 * math.sqrt(2), 0.02 * math.sqrt(2)))
    text = "\n".join(pair_section(coupled, twin))
    assert "| tan(phi) | 0.2 | 0.3 | -0.1 | -0.1 to -0.09 |" in text
    assert "do not start from the same packing" not in text


def test_runs_from_different_packings_are_said_not_to_be_twins():
    text = "\n".join(pair_section(_metrics(porosity=0.35), _metrics(porosity=0.36)))
    assert "do not start from the same packing" in text


def test_paired_differences_by_hand():
    coupled = [_metrics(tan=t) for t in (0.20, 0.25, 0.21)]
    twins = [_metrics(tan=t) for t in (0.30, 0.33, 0.32)]
    p = paired_differences(coupled, twins)
    d = [-0.10, -0.08, -0.11]
    mean = sum(d) / 3
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / 2)
    tan = p["tan_repose"]
    assert tan["values"] == pytest.approx(d)
    assert tan["mean"] == pytest.approx(mean) and tan["sd"] == pytest.approx(sd)
    assert tan["ci95"] == pytest.approx(4.302653 * sd / math.sqrt(3), rel=1e-6)  # t(0.975, 2)
    assert tan["beyond"] is True and tan["lower_bound"] is False
    same = p["runout_tip"]  # equal runouts: zero difference, zero spread
    assert same["mean"] == 0.0 and same["beyond"] is False
    assert p["same_packing"] == [True, True, True]
    one = paired_differences(coupled[:1], twins[:1])["tan_repose"]
    assert one["n"] == 1 and one["beyond"] is None and math.isnan(one["ci95"])
    with pytest.raises(ValueError, match="2 coupled runs against 3 twins"):
        paired_differences(coupled[:2], twins)


def test_the_ensemble_pairs_each_coupled_scene_with_its_twin(tmp_path, syn):
    def runs(name, rows):
        return syn.metrics_runs(tmp_path, name, rows)

    members = {
        "s": runs("s", [_metrics(tan=t) for t in (0.20, 0.25, 0.21)]),
        "g": runs("g", [_metrics("gravel", tan=t) for t in (0.40, 0.45, 0.42)]),
        "s_quiescent_twin": runs("sq", [_metrics(tan=t) for t in (0.30, 0.33, 0.32)]),
        "g_quiescent_twin": runs("gq", [_metrics("gravel", tan=t) for t in (0.5, 0.5, 0.5)]),
    }
    twins = {"s": "s_quiescent_twin", "g": "g_quiescent_twin"}
    summary = ensemble(members, {}, twins)
    assert summary["paired"]["s"]["differences"]["tan_repose"]["mean"] == pytest.approx(-0.29 / 3)
    # the spheres-gravel difference is taken between the coupled scenes, not the twins
    assert summary["difference"]["tan_repose"]["diff"] == pytest.approx(
        (0.40 + 0.45 + 0.42 - 0.20 - 0.25 - 0.21) / 3
    )
    text = write_ensemble(tmp_path, members, None, twins).read_text()
    assert "### s against its quiescent twin s_quiescent_twin (paired by seed, 3 pairs)" in text
    assert "## g - s" in text


def test_post_gives_the_twin_section_only_to_the_folder_that_has_a_twin(tmp_path, syn):
    """``gravelfoam post A B --twin TA -``: a pair of one coupled and one uncoupled scene (the
    twin of A is a run of the same synthetic collapse; B has none)."""
    from postprocess.cli import main

    a, b, ta = (tmp_path / n for n in ("a", "b", "a_twin"))
    for folder, seed in ((a, 0), (b, 1), (ta, 0)):
        folder.mkdir()
        syn.collapse_run(folder / "particles.h5", seed=seed)
    assert main([str(a), str(b), "--twin", str(ta), "-", "--no-figures"]) == 0
    heading = "## Does this scene need the CFD? The quiescent-water twin"
    report_a = (a / "results" / "report.md").read_text()
    assert heading in report_a and str(ta) in report_a
    assert "do not start from the same packing" not in report_a
    assert heading not in (b / "results" / "report.md").read_text()
    # one entry per run folder, "-" included
    assert main([str(a), str(b), "--twin", str(ta), "--no-figures"]) == 2

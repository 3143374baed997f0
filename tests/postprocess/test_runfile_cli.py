"""Reading run files (member spheres, partial frames) and the whole chain ``main([...])``."""

import json

import h5py
import numpy as np
import pytest

from postprocess.cli import main
from postprocess.figures import FIGURE_NAMES
from postprocess.geometry import ChannelGeometry
from postprocess.runfile import RunFile


def test_member_spheres_rotate_offsets(tmp_path, syn):
    off, rad = syn.two_sphere_template(0.2)
    q = np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]])  # 90 deg about z
    pos = np.array([[1.0, 2.0, 3.0]])
    path = syn.write_run(
        tmp_path / "p.h5", [0.1], [(0.0, pos, np.zeros((1, 3)), q)], shapes={"duo": (off, rad)}
    )
    with RunFile(path) as run:
        sph = run.member_spheres(0)
        assert np.allclose(sph.centres, [[1.0, 2.02, 3.0], [1.0, 1.98, 3.0]], atol=1e-14)
        assert np.allclose(sph.radii, rad * 0.1) and list(sph.body) == [0, 0]


def test_partial_frame_is_ignored_and_series_keep_order(tmp_path, syn):
    n = 4
    frames = [
        (
            0.1 * k,
            np.full((n, 3), float(k)) + np.arange(n)[:, None],
            np.zeros((n, 3)),
            syn.identity(n),
        )
        for k in range(3)
    ]
    path = syn.write_run(tmp_path / "p.h5", np.full(n, 0.05), frames)
    with h5py.File(path, "r+") as f:  # a writer killed after the body data of frame 3
        f["bodies/position"].resize(4, axis=0)
    with RunFile(path) as run:
        assert run.n_frames == 3
        x = run.series("position", [3, 0], slice(0, 3))[..., 0]
        assert np.array_equal(x, [[3, 0], [4, 1], [5, 2]])


def test_geometry_from_scene_scales_the_windows(tmp_path, syn):
    info = syn.collapse_run(tmp_path / "particles.h5")
    with RunFile(tmp_path / "particles.h5") as run:
        g = ChannelGeometry.from_run(run)
        assert g.scale == pytest.approx([0.3, 0.3, 0.25])
        assert float(g.paper_x(3.0)) == pytest.approx(0.9)
        assert g.centre_y == pytest.approx(0.15) and g.floor_z == 0.0
        assert list(g.classes) == [0.046, 0.05] and info["n"] == run.n_bodies


def test_main_on_a_pair_of_runs_writes_metrics_report_and_figures(tmp_path, syn):
    a, b = tmp_path / "spheres", tmp_path / "gravel"
    a.mkdir()
    b.mkdir()
    info = syn.collapse_run(a / "particles.h5", seed=0)
    off, rad = syn.two_sphere_template(0.2)
    shapes = {"sphere": (np.zeros((1, 3)), np.array([0.5])), "duo": (off, rad)}
    syn.collapse_run(
        b / "particles.h5", seed=1, shapes=shapes, shape_index_fn=lambda n: np.ones(n, dtype=int)
    )
    ref = tmp_path / "ref.toml"  # the test does not rely on the shared reference file
    ref.write_text(
        "[setup]\ninitial_volume_concentration = 0.7\nmean_diameter_mm = 70.0\n"
        "[results.spheres]\ntan_repose = 0.4\nrunout_tip = 5.0\n"
        "[results.gravel]\ntan_repose = 0.6\n"
    )
    assert main([str(a), str(b), "--reference", str(ref)]) == 0
    m = json.loads((a / "results" / "metrics.json").read_text())
    keys = {
        "initial_concentration",
        "tan_repose",
        "tan_repose_se",
        "repose_deg",
        "runout_tip",
        "time_to_rest",
        "surface_dm_mm",
        "surface_dm_initial_mm",
        "packed_dm_mm",
        "moving_layer_porosity_before",
        "moving_layer_porosity_after",
        "dzdx_small_mean",
        "dzdx_large_mean",
        "section_mean_concentration",
        "series",
        "figures",
    }
    assert keys <= set(m)
    assert m["kind"] == "spheres"
    assert m["runout_tip"] == pytest.approx(info["front"], abs=1e-9)  # not the stray at 2.02
    assert m["farthest_particle_x"] > 2.0
    assert m["time_to_rest"] == pytest.approx(info["rest_time"], abs=1e-9)
    assert m["tan_repose"] == pytest.approx(info["tan_phi"], abs=0.03)  # lattice staircase
    for folder in (a, b):
        for name in FIGURE_NAMES + ("compare_surface.png",):
            png = folder / "results" / name
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mb = json.loads((b / "results" / "metrics.json").read_text())
    assert mb["kind"] == "gravel"
    report = (a / "results" / "report.md").read_text()
    assert "other run (gravel)" in report and "| 0.4 |" in report  # the paper's tan(phi)
    assert "5 (x 0.3 = 1.5)" in report  # the paper's runout, scaled with the block length


def test_main_without_reference_and_bad_input(tmp_path, syn, capsys):
    syn.collapse_run(tmp_path / "particles.h5")
    assert main([str(tmp_path), "--no-figures", "--reference", str(tmp_path / "none.toml")]) == 0
    m = json.loads((tmp_path / "results" / "metrics.json").read_text())
    assert (
        m["figures"] == []
        and "paper (no reference file)" in (tmp_path / "results" / "report.md").read_text()
    )
    assert main([str(tmp_path / "missing")]) == 2
    assert "not a folder" in capsys.readouterr().err

"""A coupled run's fluid case and particles open together in VTK's readers, in one frame.

* a tiny coupled run (six 5 mm spheres dropped into a periodic slice, 0.05 s, the scene of
  ``tests/coupling/test_coupled_driver.py``) in a domain whose lower corner is not the
  origin: pyvista's OpenFOAM reader (ParaView's) reads ``fluid/case.foam`` at every time,
  patches included, without an error or a warning; the fields are there; the mesh's bounds
  are the DEM domain; every particle centre of ``vtk/particles.pvd`` lies in the mesh, in
  the very cell the coupling maps it to; :mod:`postprocess.fluid` draws its figure with no
  label outside the canvas, and ``gravelfoam post`` adds it to the report;
* the snapshot times are the written times nearest the paper's and the last one.
"""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import numpy as np
import pytest

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parents[1] / "coupling" / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)
#: Lower corner of the test's domain, m: off the origin along every axis.
LOWER = np.array([0.3, 0.2, 0.1])


def _moved_cloud_scene(n=6, seed=7):
    """The slice scene with a seeded cloud of 5 mm spheres, moved to ``LOWER``."""
    from coupling.scene.schema import scene_from_dict

    data = tomllib.loads((SCENES / "coupled_cloud_slice.toml").read_text())
    data["domain"]["lower"] = LOWER.tolist()
    data["domain"]["upper"] = (np.array(data["domain"]["upper"]) + LOWER).tolist()
    data["walls"][0]["point"] = LOWER.tolist()
    data["fluid_properties"]["water_level"] += float(LOWER[2])
    data["particles"]["bodies"] = [
        {**b, "position": (np.asarray(b["position"]) + LOWER).tolist()}
        for b in clouds.cloud_bodies(n, seed)
    ]
    return scene_from_dict(data, SCENES / "coupled_cloud_slice.toml")


@pytest.fixture(scope="module")
def coupled_run(tmp_path_factory, solver_built):
    """The finished run: (CoupledRun, run folder)."""
    from coupling.runs.coupled_driver import CoupledRun

    out = tmp_path_factory.mktemp("fluid_case") / "run"
    run = CoupledRun(_moved_cloud_scene(), out, vtk=True)
    run.run()
    return run, out


def _read_all(reader, times):
    """Every time of an OpenFOAM reader, all patches and fields: {time: MultiBlock}."""
    out = {}
    for t in times:
        reader.set_active_time_value(t)
        out[t] = reader.read()
    return out


@pytest.mark.openfoam
def test_case_foam_and_pvd_open_cleanly_in_one_frame(coupled_run):
    import pyvista as pv

    run, out = coupled_run
    case_foam = out / "fluid" / "case.foam"
    pvd = out / "vtk" / "particles.pvd"
    assert case_foam.is_file() and case_foam.stat().st_size == 0
    with pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False) as caught:
        reader = pv.OpenFOAMReader(str(case_foam))
        reader.skip_zero_time = False
        reader.enable_all_patch_arrays()
        reader.enable_all_cell_arrays()
        times = list(reader.time_values)
        fluid = _read_all(reader, times)
        particles = pv.get_reader(str(pvd))
        p_times = list(particles.time_values)
        frames = {}
        for t in p_times:
            particles.set_active_time_value(t)
            frames[t] = particles.read()
    assert [f"{e.kind}: {e.alert}" for e in caught.events] == []

    np.testing.assert_allclose(times, np.arange(6) * 0.01, atol=1e-9)
    np.testing.assert_allclose(p_times, times, atol=1e-9)
    for t, blocks in fluid.items():
        mesh = blocks["internalMesh"]
        want = {"U", "p_rgh", "alpha.water", "alphaSolid", "Us", "Ksl"}
        if t > 0:
            want |= {"alphac", "p"}  # written by the solver, not in the start folder
        assert want <= set(mesh.cell_data.keys()), (t, sorted(mesh.cell_data.keys()))
        assert mesh.n_cells == 10 * 5 * 10
        assert len(blocks["boundary"].keys()) == 5  # floor, ends, front, back, atmosphere

    # the mesh is the DEM domain (VTK holds points in float32)
    mesh = fluid[times[-1]]["internalMesh"]
    lo, hi = np.array(mesh.bounds[::2]), np.array(mesh.bounds[1::2])
    np.testing.assert_allclose(lo, run.scene.domain.lower, atol=1e-6)
    np.testing.assert_allclose(hi, run.scene.domain.upper, atol=1e-6)

    # every particle centre is in the mesh, in the cell the coupling maps it to
    grid = run._grid(out / "fluid")
    for t, blocks in frames.items():
        centres = np.concatenate([np.asarray(b.points) for b in blocks if b is not None])
        assert centres.shape == (6, 3)
        assert ((centres >= lo) & (centres <= hi)).all(), (t, centres)
        ijk = np.floor((centres - grid.origin) / grid.spacing).astype(np.int64)
        nx, ny, _ = grid.shape
        mapped = ijk[:, 0] + nx * (ijk[:, 1] + ny * ijk[:, 2])
        containing = np.asarray(mesh.find_containing_cell(centres))
        np.testing.assert_array_equal(containing, mapped)


@pytest.mark.openfoam
def test_fluid_figure_is_drawn_and_post_adds_it(coupled_run):
    import matplotlib.pyplot as plt

    from postprocess import cli
    from postprocess.fluid import (
        FIGURE_NAME,
        PvdParticles,
        ReaderLog,
        draw_fluid_figure,
        find_fluid_case,
        open_case,
        read_plane,
        write_fluid_figure,
    )

    run, out = coupled_run
    case_foam = find_fluid_case(out)
    assert case_foam == out / "fluid" / "case.foam"
    log = ReaderLog()
    plane = read_plane(open_case(case_foam, log), 0.05, log)
    assert log.messages == []
    # the centre plane y = 0.25 m is the middle cell layer of 5
    assert plane.y == pytest.approx(LOWER[1] + 0.05, abs=1e-6)
    assert plane.eps_name == "alphac"
    assert 0.3 - 1e-6 <= plane.eps.min() < 1.0  # the spheres displace fluid; eps >= eps_min
    assert plane.alpha_points.min() < 0.5 < plane.alpha_points.max()  # a free surface
    assert plane.speed.max() > 0.0 and np.isfinite(plane.speed).all()
    assert plane.triangulation.triangles.shape[0] == 2 * 10 * 10  # a layer of 10 x 10 cells
    assert plane.arrow_xz.shape == (100, 2)  # one arrow per cell: 10 <= MAX_ARROWS along x

    particles = PvdParticles(out / "vtk" / "particles.pvd", log)
    fig = draw_fluid_figure(case_foam, particles, log=log)
    try:
        assert log.messages == []
        panels = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
        assert len(panels) == 2 * 3  # the nearest written times of 0, 0.5, 1, 2 s: 0, 0.05
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        box = fig.bbox
        texts = [t for t in fig.findobj(plt.Text) if t.get_visible() and t.get_text().strip()]
        assert any(t.get_text() == "x (m)" for t in texts)
        assert any(t.get_text() == "z (m)" for t in texts)
        for text in texts:
            e = text.get_window_extent(renderer)
            inside = (
                e.x0 >= box.x0 - 1 and e.x1 <= box.x1 + 1 and e.y0 >= box.y0 - 1
            ) and e.y1 <= box.y1 + 1
            assert inside, f"label {text.get_text()!r} clipped: {e} outside {box}"
    finally:
        plt.close(fig)

    results = out / "fluid_figure"
    results.mkdir()
    name, messages = write_fluid_figure(case_foam, results, particles)
    assert (name, messages) == (FIGURE_NAME, [])
    assert (results / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    assert cli.main([str(out)]) == 0
    assert (out / cli.RESULTS_DIR / FIGURE_NAME).is_file()
    report = (out / cli.RESULTS_DIR / "report.md").read_text()
    assert f"]({FIGURE_NAME})" in report


def test_snapshot_times_nearest_the_paper_and_the_last():
    from postprocess.fluid import snapshot_times

    written = np.round(np.arange(0.0, 3.05, 0.1), 10)
    assert snapshot_times(written) == pytest.approx([0.0, 0.5, 1.0, 2.0, 3.0])
    assert snapshot_times([0.04, 0.0, 0.01]) == pytest.approx([0.0, 0.04])
    assert snapshot_times([0.7, 1.6]) == pytest.approx([0.7, 1.6])
    assert snapshot_times([]) == []


def test_run_without_fluid_has_no_fluid_case(tmp_path):
    from postprocess.fluid import find_fluid_case

    assert find_fluid_case(tmp_path) is None
    (tmp_path / "fluid").mkdir()
    (tmp_path / "fluid" / "case.foam").write_text("")
    assert find_fluid_case(tmp_path) is None  # no mesh: not a case

"""The coupled fluid on several MPI ranks (``coupled.n_procs``), against the real demInterFoam.

Scene: ``scenes/examples/coupled_cloud_slice.toml`` (a periodic 0.2 x 0.1 x 0.2 m slice, 10 x
5 x 10 cells of 2 cm, free surface at 0.14 m, cyclic sides) with 24 seeded 5 mm spheres
falling through the surface, 50 macro steps of 1 ms, a checkpoint every 10 ms; on 2 ranks the
mesh is split 2 x 1 x 1 (250 cells each).

* 2 ranks against 1: the same trajectories to within what the linear solvers' tolerances
  allow. Measured (2026-12-18): positions differ by at most 4.4e-11 m after 50 macro steps
  (the spheres moved 12 mm: 3.6e-9 of it), velocities by 1e-8 of their size, the fluid
  fields by 3.6e-5 of max |U| (the pressure solver's tolerance; a wrong cell order or a lost
  message gives differences of order one). Bound: 1e-6 of the displacement.
* 2 ranks stopped by SIGINT and resumed: the same run as the uninterrupted 2-rank run, bit
  for bit (every processor folder's time folders after the checkpoint removed).
* one rank killed: reported as the fluid solver's fault naming demInterFoam; no rank left.
* the DEM killed: the ranks (whose parent is mpirun, not the DEM) notice and exit within
  seconds, not after the exchange timeout.
* ``coupled.n_procs`` that cannot split the mesh: exit 2 before anything is written.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import load_scene
from coupling.scene.toml_write import dumps_toml
from dem.output import read_particle_file

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "scenes" / "examples" / "coupled_cloud_slice.toml"
MARKER = "gravelfoam-run.json"
#: Largest position difference between 1 and 2 ranks, as a fraction of the displacement.
RANKS_POSITION_RTOL = 1e-6

_spec = importlib.util.spec_from_file_location(
    "coupled_cloud_bodies", Path(__file__).resolve().parents[1] / "coupling" / "cloud_bodies.py"
)
clouds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(clouds)


def write_scene(folder: Path, n_procs: int, n=24, seed=7, end=0.05) -> Path:
    """The cloud slice with ``n`` seeded 5 mm spheres on ``n_procs`` fluid ranks."""
    data = tomllib.loads(SCENE.read_text())
    data["particles"]["bodies"] = clouds.cloud_bodies(n, seed)
    data["time"].update(end=end)
    data["run"] = {"checkpoint_interval": 0.01}
    data["coupled"]["n_procs"] = n_procs
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"scene_np{n_procs}.toml"
    path.write_text(dumps_toml(data))
    return path


def _coupled(scene_path, out, **kwargs):
    from coupling.runs.coupled_driver import CoupledRun

    kwargs.setdefault("vtk", False)
    return CoupledRun(load_scene(scene_path), out, **kwargs)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, solver_built):
    """The uninterrupted runs on 1 and 2 ranks: {n_procs: run folder}."""
    root = tmp_path_factory.mktemp("coupled_mpi")
    out = {}
    for n in (1, 2):
        out[n] = root / f"np{n}"
        _coupled(write_scene(root, n), out[n]).run()
    return out


def _ranks(case_dir: Path) -> dict[int, int]:
    """Live demInterFoam ranks working on ``case_dir``: {MPI rank: pid} (from /proc)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split(")")[-1].split()[0]
            env = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if state == "Z" or not argv[0].endswith(b"demInterFoam"):
            continue
        if str(case_dir.resolve()).encode() not in argv:
            continue
        rank = next(
            (int(e.split(b"=")[1]) for e in env if e.startswith(b"OMPI_COMM_WORLD_RANK=")), 0
        )
        found[rank] = int(entry.name)
    return found


pytestmark = pytest.mark.openfoam


def test_two_ranks_follow_the_one_rank_trajectories(runs):
    from coupling.foam.fields import read_internal_field

    one = read_particle_file(runs[1] / "particles.h5")
    two = read_particle_file(runs[2] / "particles.h5")
    assert np.array_equal(one.time, two.time) and one.time[-1] == pytest.approx(0.05)
    moved = np.abs(one.position - one.position[0]).max()
    assert moved > 5e-3  # the spheres fell through the surface
    assert np.abs(two.position - one.position).max() <= RANKS_POSITION_RTOL * moved
    speed = np.abs(one.velocity).max()
    assert np.abs(two.velocity - one.velocity).max() <= RANKS_POSITION_RTOL * 10 * speed
    # the fluid was split and put together again: the reconstructed fields agree to the
    # linear solvers' tolerance (measured 3.6e-5 of max |U|)
    u1 = read_internal_field(runs[1] / "fluid" / "0.05" / "U")
    u2 = read_internal_field(runs[2] / "fluid" / "0.05" / "U")
    assert np.abs(u2 - u1).max() <= 1e-3 * np.abs(u1).max()
    case = runs[2] / "fluid"
    assert [p.name for p in sorted(case.glob("processor*"))] == ["processor0", "processor1"]
    assert "2 x 1 x 1" in (runs[2] / "run.log").read_text()
    log = (case / "log.demInterFoam").read_text()
    assert "Exchange: stop received at step 50" in log and "nProcs : 2" in log
    summary = json.loads((runs[2] / "timings.json").read_text())
    assert summary["n_procs"] == 2 and summary["newton3_max_rel_error"] < 1e-9
    assert summary["totals"]["reconstruct_s"] > 0
    assert not _ranks(case)


def test_two_ranks_sigint_then_resume_is_the_same_run(tmp_path, runs, monkeypatch):
    import coupling.runs.coupled_driver as drv
    from coupling.foam.fields import read_internal_field
    from coupling.runs.checkpoint import CHECKPOINT, load_checkpoint
    from coupling.runs.dem_driver import RunInterrupted

    scene = write_scene(tmp_path, 2)
    out = tmp_path / "out"
    real = drv.CoupledRun._macro_step

    def ctrl_c(self, n, *args):
        if n == 23:  # arrives while the DEM works on step 23: the run stops before step 24
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, n, *args)

    run = _coupled(scene, out)
    monkeypatch.setattr(drv.CoupledRun, "_macro_step", ctrl_c)
    with pytest.raises(RunInterrupted):
        run.run()
    monkeypatch.undo()
    assert run.solver.returncode == 0 and not _ranks(out / "fluid")
    meta = load_checkpoint(out / CHECKPOINT)["meta"]
    assert meta["macro_step"] == 24 and meta["fluid_time"] == "0.024"
    for proc in ("processor0", "processor1"):
        state = (out / "fluid" / proc / "0.024" / "uniform" / "demExchange").read_text()
        assert "step            24;" in state
    # a stray later time folder in one processor folder is removed by the resume
    stray = out / "fluid" / "processor1" / "0.03"
    (stray / "uniform").mkdir(parents=True)

    resumed = _coupled(scene, out, resume=True)
    resumed.run()
    assert resumed.first_step == 24 and len(resumed.history) == 26
    assert json.loads((out / MARKER).read_text())["status"] == "finished"
    ref = read_particle_file(runs[2] / "particles.h5")
    got = read_particle_file(out / "particles.h5")
    assert np.array_equal(got.time, ref.time)
    assert np.array_equal(got.position, ref.position)
    assert np.array_equal(got.velocity, ref.velocity)
    for name in ("U", "p_rgh", "alpha.water", "alphaSolid"):
        for where in ("0.05", "processor1/0.05"):
            a = read_internal_field(out / "fluid" / where / name)
            b = read_internal_field(runs[2] / "fluid" / where / name)
            assert np.array_equal(a, b), (where, name)


def test_a_killed_rank_is_reported_and_no_rank_is_left(tmp_path, solver_built, cli, wait_for_file):
    from coupling.runs.checkpoint import CHECKPOINT

    scene = write_scene(tmp_path, 2, end=0.3)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    wait_for_file(out / CHECKPOINT, proc)
    ranks = _ranks(out / "fluid")
    assert sorted(ranks) == [0, 1]
    os.kill(ranks[1], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 5, err
    assert "fluid solver fault: demInterFoam:" in err and "Traceback" not in err
    assert "last checkpoint (macro step" in err and "--resume" in err
    assert json.loads((out / MARKER).read_text())["status"] == "failed"
    assert not _ranks(out / "fluid")


def test_the_ranks_exit_when_the_dem_is_killed(tmp_path, solver_built, cli, wait_for_file):
    from coupling.runs.checkpoint import CHECKPOINT

    scene = write_scene(tmp_path, 2, end=0.3)
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    try:
        wait_for_file(out / CHECKPOINT, proc)
        assert sorted(_ranks(out / "fluid")) == [0, 1]
        os.kill(proc.pid, signal.SIGKILL)  # the DEM only: the solver has its own session
        proc.wait(timeout=30)
        t0 = time.monotonic()
        while _ranks(out / "fluid") and time.monotonic() - t0 < 30:
            time.sleep(0.1)
        # the exchange timeout is 600 s: without the DEM's pid the ranks would wait for it
        assert not _ranks(out / "fluid")
        log = (out / "fluid" / "log.demInterFoam").read_text()
        assert "died while waiting for step" in log
    finally:
        for pid in _ranks(out / "fluid").values():
            os.kill(pid, signal.SIGKILL)


def test_n_procs_that_cannot_split_the_mesh_is_refused_before_anything_is_written(tmp_path, cli):
    scene = write_scene(tmp_path, 11)  # 11 > the 10, 5 and 10 cells per direction
    out = tmp_path / "out"
    proc = cli("run", scene, "--out", out)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert "coupled.n_procs = 11" in err and "10 x 5 x 10" in err and "Traceback" not in err
    assert not out.exists()

"""Every shipped particle scene passes the checks made before any computing, and a coupled
run packs its particles with the scene's own DEM step.

A coupled run shortens the DEM step so that a whole number of them fills the macro step
(``CoupledRun.dt``). The packing used to run with that shortened step too, so a coupled scene
packed differently from the same scene with quiescent water; it now runs with the scene's
step (``DemRun.pack_dt``).
"""

from pathlib import Path

import pytest

from coupling.runs.coupled_driver import CoupledRun
from coupling.runs.dem_driver import DemRun
from coupling.scene.schema import load_scene

SHIPPED_MARGIN = 0.95
"""A limit that a shipped scene's explicit value may reach at most this fraction of."""

SCENES = Path(__file__).resolve().parents[2] / "scenes"
PARTICLE_SCENES = sorted(
    p
    for p in SCENES.rglob("*.toml")
    if "particles" in p.read_text() and not p.name.startswith("foam_")
)


def test_there_are_particle_scenes():
    assert len(PARTICLE_SCENES) >= 10


@pytest.mark.parametrize("path", PARTICLE_SCENES, ids=lambda p: str(p.relative_to(SCENES)))
def test_scene_passes_the_checks_before_computing(path, tmp_path):
    scene = load_scene(path)
    run = CoupledRun(scene, tmp_path / "run") if scene.fluid == "coupled" else None
    dem = DemRun(scene, tmp_path / "dem")
    assert 0.0 < dem.dt <= dem.dt_limit.dt_safe * (1.0 + 1e-12) or scene.time.allow_unsafe_dt
    if scene.time.dt is not None:
        # a step written in a shipped scene keeps a margin from its limit ("auto" is the
        # limit itself, recomputed on each machine from the shipped templates)
        assert dem.dt <= SHIPPED_MARGIN * dem.dt_limit.dt_safe, dem.dt_limit.describe()
    assert not (tmp_path / "run").exists() and not (tmp_path / "dem").exists()
    if run is not None:
        # the macro step holds a whole number of DEM steps, no longer than the scene's
        assert run.n_sub * run.dt == pytest.approx(run.dt_macro, rel=1e-12)
        assert run.dt <= dem.dt * (1.0 + 1e-12)
        # the packing keeps the scene's own step
        assert run.dem.pack_dt == dem.dt == dem.pack_dt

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


@pytest.mark.parametrize("name", ["quick_spheres", "quick_gravel"])
def test_the_default_pair_is_coupled_inside_the_validated_regime(name, tmp_path):
    """``make case``'s scenes run the coupled fluid, and every coupling check of theirs is
    "ok" (no warning): in particular the grain-sized cells with the kernel void fraction
    (coupling.physics.checks, "Grain-sized cells"), at the packing's densest bed."""
    import numpy as np

    scene = load_scene(SCENES / f"{name}.toml")
    assert scene.fluid == "coupled" and scene.coupled.free_surface
    assert scene.coupled.void_fraction == "kernel" and scene.coupled.concurrent
    run = CoupledRun(scene, tmp_path / "run")
    d = np.array(scene.particles.diameters)
    eps = 1.0 - scene.particles.packing.solid_fraction_guess
    findings = run._findings(d, np.zeros((d.size, 3)), max(eps, scene.coupled.eps_min))
    assert {f.name for f in findings} >= {"dense_bed", "courant", "size_ratio"}
    assert [f.level for f in findings] == ["ok"] * len(findings), [f.message for f in findings]
    quiescent = load_scene(SCENES / f"{name}_quiescent.toml")
    assert quiescent.fluid == "quiescent" and quiescent.time.until_rest
    assert quiescent.particles == scene.particles  # the same packings, seed for seed

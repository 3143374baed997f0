"""The particles.h5 layout lives in dem.particle_file alone, and both sides read it through it.

Post-processing imports the run file module without the DEM engine (no Numba), and of coupling
only the scene schema it reads the run's scene with; no other module spells the layout's
dataset paths, and a file written by the writer reads back identically through the DEM side's
entry point (:func:`read_particle_file`) and post-processing's
(:class:`postprocess.runfile.RunFile`).
"""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dem.particle_file import (
    FRAME_DATASETS,
    SERIES,
    ParticleFileError,
    ParticleFileWriter,
    ParticleRun,
    read_particle_file,
)
from dem.quaternion import rotate_vectors as rotate_numba
from dem.vtk_export import member_spheres
from postprocess.runfile import RunFile
from postprocess.runfile import rotate_vectors as rotate_numpy

ROOT = Path(__file__).resolve().parents[2]
#: What the run file module loads of dem: itself and its two helpers (NumPy, h5py, stdlib).
RUN_FILE_MODULES = {"dem", "dem.particle_file", "dem.h5check", "dem.atomic_write"}
SHAPES = {
    "sphere": (np.zeros((1, 3)), np.array([0.5])),
    "tri": (
        np.array([[0.2, 0.1, 0.0], [-0.1, 0.2, 0.05], [0.0, -0.2, -0.1]]),
        np.array([0.3, 0.32, 0.28]),
    ),
}


def _imported_by(statement, package="dem"):
    """The modules of ``package`` and whether Numba are loaded after ``statement``, in a fresh
    process."""
    code = (
        f"import sys; {statement}; import json; print(json.dumps("
        f"[sorted(m for m in sys.modules if m == {package!r} or m.startswith('{package}.')), "
        "'numba' in sys.modules]))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    modules, numba = json.loads(proc.stdout.splitlines()[-1])
    return set(modules), numba


def test_the_run_file_module_is_a_leaf():
    dem_modules, numba = _imported_by("import dem.particle_file")
    assert dem_modules == RUN_FILE_MODULES and not numba


@pytest.mark.parametrize("statement", ["import postprocess.metrics", "import postprocess.cli"])
def test_post_processing_imports_no_dem_engine(statement):
    """Post-processing reads run files through dem.particle_file and never loads Numba."""
    dem_modules, numba = _imported_by(statement)
    assert not numba, sorted(dem_modules)
    assert RUN_FILE_MODULES <= dem_modules
    assert not dem_modules & {"dem.output", "dem.jit", "dem.quaternion", "dem.vtk_export"}


#: What post-processing may load of coupling: the scene schema it reads the run's scene with
#: (and the NumPy-only drag module whose law names the schema checks against).
POST_COUPLING_MODULES = {
    "coupling",
    "coupling.scene",
    "coupling.scene.schema",
    "coupling.scene.toml_write",
    "coupling.physics",
    "coupling.physics.drag",
}


@pytest.mark.parametrize(
    "statement",
    [
        "import postprocess.metrics",
        "import postprocess.cli",
        # reading a scene through the schema (as the geometry does) loads no more
        "import postprocess.geometry; from coupling.scene.schema import load_scene; "
        "load_scene('scenes/quick_gravel.toml')",
    ],
)
def test_post_processing_reads_the_scene_without_the_engines(statement):
    """Of coupling, post-processing loads the scene schema only: no OpenFOAM side, no Numba."""
    coupling_modules, numba = _imported_by(statement, "coupling")
    assert not numba
    assert coupling_modules <= POST_COUPLING_MODULES, sorted(coupling_modules)
    assert "coupling.scene.schema" in coupling_modules


def _layout_paths_in(path):
    """String literals of ``path`` that spell a dataset path of the run file layout."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value.lstrip("/").startswith(("bodies/", "shapes/")):
                found.append((node.lineno, node.value))
    return found


def test_no_other_module_spells_the_layout():
    files = [p for p in sorted((ROOT / "dem").rglob("*.py")) if p.name != "particle_file.py"]
    for package in ("postprocess", "coupling", "bench"):
        files += sorted((ROOT / package).rglob("*.py"))
    spelled = {str(p.relative_to(ROOT)): _layout_paths_in(p) for p in files}
    assert not {k: v for k, v in spelled.items() if v}
    assert _layout_paths_in(ROOT / "dem" / "particle_file.py")  # the check can see them


def _write_seeded(path, seed=3, n_bodies=9, n_frames=5):
    """A seeded run with two shapes and one body removed after frame 2; returns what it wrote."""
    rng = np.random.default_rng(seed)
    static = dict(
        diameter=rng.uniform(0.01, 0.04, n_bodies),
        mass=rng.uniform(0.001, 0.1, n_bodies),
        shape_index=rng.integers(0, len(SHAPES), n_bodies),
        shapes=SHAPES,
    )
    attrs = {"scene": "name = 'layout'", "dt": 2.5e-4, "n_bed_bodies": 2}
    frames, removed = [], np.full(n_bodies, np.nan)
    with ParticleFileWriter(path, **static, attrs=attrs) as w:
        for i in range(n_frames):
            q = rng.normal(size=(n_bodies, 4))
            fr = dict(
                time=0.01 * (i + 1),
                position=rng.normal(size=(n_bodies, 3)),
                velocity=rng.normal(size=(n_bodies, 3)),
                quaternion=q / np.linalg.norm(q, axis=1, keepdims=True),
                angular_velocity=rng.normal(size=(n_bodies, 3)),
            )
            if i == 3:
                removed[4] = fr["time"]
            for name in SERIES:
                fr[name][removed <= fr["time"]] = np.nan  # rows of removed bodies
            w.append(**fr, removed_at=removed)
            frames.append(fr)
    return static, attrs, frames, removed


def test_both_entry_points_read_a_written_file_identically(tmp_path):
    path = tmp_path / "particles.h5"
    static, attrs, frames, removed = _write_seeded(path)
    dem_side = read_particle_file(path)
    with RunFile(path) as post:
        assert isinstance(post, ParticleRun) and type(dem_side) is ParticleRun
        for run in (dem_side, post):
            assert run.n_frames == len(frames) and run.n_bodies == static["diameter"].size
            np.testing.assert_array_equal(run.time, [fr["time"] for fr in frames])
            for name in ("diameter", "mass", "shape_index"):
                np.testing.assert_array_equal(getattr(run, name), static[name])
            np.testing.assert_array_equal(run.removed_at, removed)
            assert run.shape_names == list(SHAPES)
            for name, (off, rad) in SHAPES.items():
                np.testing.assert_array_equal(run.shapes[name][0], off)
                np.testing.assert_array_equal(run.shapes[name][1], rad)
            assert {k: run.attrs[k] for k in attrs} == attrs
        assert post.scene_text == attrs["scene"] and post.n_bed_bodies == 2
        for name in ("time", "diameter", "mass", "shape_index", "removed_at"):
            a, b = getattr(dem_side, name), getattr(post, name)
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
        assert dem_side.attrs == post.attrs
        for i, written in enumerate(frames):
            a, b = dem_side.frame(i), post.frame(i)
            assert a.index == b.index == i and a.time == b.time == written["time"]
            np.testing.assert_array_equal(a.present, b.present)
            assert a.present.sum() == (8 if i >= 3 else 9)
            for name in SERIES:
                np.testing.assert_array_equal(getattr(a, name), written[name])  # NaN == NaN
                np.testing.assert_array_equal(getattr(b, name), written[name])
        bodies = np.array([5, 0, 5, 8])
        for name in SERIES:
            whole = np.stack([fr[name] for fr in frames])
            np.testing.assert_array_equal(getattr(dem_side, name), whole)
            np.testing.assert_array_equal(post.series(name), whole)
            np.testing.assert_array_equal(
                dem_side.series(name, bodies, slice(1, 4)), post.series(name, bodies, slice(1, 4))
            )
            np.testing.assert_array_equal(
                post.series(name, bodies, slice(1, 4)), whole[1:4, bodies]
            )
    with pytest.raises(ValueError, match="closed"):
        post.frame(0)  # held open until the end of the with block
    assert dem_side.frame(-1).index == len(frames) - 1  # no file held: opens it again
    assert len(FRAME_DATASETS) == 1 + len(SERIES)


def test_a_missing_file_is_refused_by_both(tmp_path):
    with pytest.raises(ParticleFileError, match="not found"):
        read_particle_file(tmp_path / "none.h5")
    with pytest.raises(FileNotFoundError):
        RunFile(tmp_path / "none.h5")


def test_post_member_spheres_agree_with_the_dem_export(tmp_path):
    """RunFile's NumPy expansion equals dem.vtk_export's (Numba rotation) to round-off."""
    path = tmp_path / "particles.h5"
    _write_seeded(path, seed=8)
    with RunFile(path) as run:
        for i in (0, run.n_frames - 1):
            fr = run.frame(i)
            got = run.member_spheres(fr)
            centres, radii, body = member_spheres(
                fr.position, fr.quaternion, run.diameter, run.shape_index, run.shapes
            )
            keep = fr.present[body]
            assert (not keep.all()) == (i == run.n_frames - 1)
            np.testing.assert_array_equal(got.body, body[keep])
            np.testing.assert_array_equal(got.radii, radii[keep])
            # the two differ only in fused multiply-adds: an ulp or two of the centre
            ulp = np.finfo(float).eps * np.abs(centres[keep]).max()
            np.testing.assert_allclose(got.centres, centres[keep], rtol=0, atol=4 * ulp)


def test_numpy_rotation_matches_the_dem_kernel():
    rng = np.random.default_rng(11)
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(2000, 3))
    got, want = rotate_numpy(q, v), rotate_numba(q, v)
    assert np.all(np.abs(got - want) <= 8 * np.finfo(float).eps * np.abs(v).max())
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), np.linalg.norm(v, axis=1), rtol=1e-14)
    assert rotate_numpy(np.zeros((0, 4)), np.zeros((0, 3))).shape == (0, 3)

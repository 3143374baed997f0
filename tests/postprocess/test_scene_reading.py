"""Post-processing reads the run's scene through the scene schema (postprocess.geometry's rule).

A schema scene gives the geometry (gravity included); a file without a scene falls back to the
particles; a scene that fails the schema is a ParticleFileError naming the file and the key,
from the geometry, from :func:`analyse_run` and from ``gravelfoam post`` (exit status 2).
"""

import tomllib

import h5py
import numpy as np
import pytest

from coupling.scene.schema import scene_from_dict, scene_from_text, scene_text
from postprocess.cli import main
from postprocess.geometry import ChannelGeometry, read_scene
from postprocess.metrics import analyse_run
from postprocess.runfile import ParticleFileError, RunFile

#: The partial scene the synthetic runs wrote before they went through the schema: keys the
#: geometry needs, no ``particles.source``, a gate without its rectangle.
OLD_PARTIAL_SCENE = (
    'name = "old"\n[domain]\nlower = [0.0, 0.0, 0.0]\nupper = [3.0, 0.3, 0.8]\n'
    '[[walls]]\nname = "gate"\nkind = "rectangle"\nremove_at = 0.0\n'
    "[particles]\ndiameters = [0.046, 0.05]\n[particles.packing]\n"
    "region_lower = [0.0, 0.0, 0.0]\nregion_upper = [0.6, 0.3, 0.8]\nfill_height = 0.5\n"
)


def _lattice(n_side, d, origin):
    i = np.arange(n_side)
    grid = np.stack(np.meshgrid(i, i, i, indexing="ij"), axis=-1).reshape(-1, 3)
    return (grid + 0.5) * d + np.asarray(origin, dtype=float)


def _replace_scene(path, text):
    with h5py.File(path, "r+") as f:
        f.attrs["scene"] = text


def test_geometry_is_the_schema_scene(tmp_path, syn):
    syn.collapse_run(tmp_path / "particles.h5")
    with RunFile(tmp_path / "particles.h5") as run:
        scene = read_scene(run)
        assert scene == scene_from_text(run.scene_text) and scene.name == "collapse0"
        g = ChannelGeometry.from_run(run)
    packing = scene.particles.packing
    assert (g.block_x0, g.block_x1) == (packing.region_lower[0], packing.region_upper[0])
    assert g.block_height == packing.fill_height == 0.5
    assert tuple(g.classes) == scene.particles.diameters
    assert tuple(g.domain_upper) == scene.domain.upper and g.periodic_y is False
    assert tuple(g.gravity) == scene.gravity == (0.0, 0.0, -9.81)
    assert g.gate_time == 0.0 and g.bed_height == 0.0


def test_gravity_and_gate_come_from_the_scene(tmp_path, syn):
    """A scene with its own gravity and a later gate: the geometry and the metrics use them
    (the rest threshold 1/2 M (0.01 sqrt(g d_m))^2 scales with |g|)."""
    standard, own = tmp_path / "standard", tmp_path / "own"
    for folder in (standard, own):
        folder.mkdir()
        syn.collapse_run(folder / "particles.h5")
    with RunFile(own / "particles.h5") as run:
        data = tomllib.loads(run.scene_text)
    data["gravity"] = [0.0, 0.0, -3.0]
    data["walls"][2]["remove_at"] = 0.25
    _replace_scene(own / "particles.h5", scene_text(scene_from_dict(data)))
    with RunFile(own / "particles.h5") as run:
        g = ChannelGeometry.from_run(run)
    assert tuple(g.gravity) == (0.0, 0.0, -3.0) and g.gate_time == 0.25
    a, b = analyse_run(standard), analyse_run(own)
    try:
        assert a.metrics["gate_time"] == 0.0 and b.metrics["gate_time"] == 0.25
        ratio = b.metrics["rest_kinetic_energy"] / a.metrics["rest_kinetic_energy"]
        assert ratio == pytest.approx(3.0 / 9.81, rel=1e-12)
    finally:
        a.close()
        b.close()


def test_a_run_without_scene_takes_the_particles(tmp_path, syn):
    d = 0.05
    centres = _lattice(3, d, (0.1, 0.2, 0.0))
    frames = [(0.0, centres, np.zeros_like(centres), syn.identity(len(centres)))]
    path = syn.write_run(tmp_path / "particles.h5", np.full(len(centres), d), frames)
    with RunFile(path) as run:
        assert read_scene(run) is None
        g = ChannelGeometry.from_run(run)
    assert g.domain_lower == pytest.approx([0.1, 0.2, 0.0], abs=1e-12)
    assert g.domain_upper == pytest.approx([0.25, 0.35, 0.15], abs=1e-12)
    assert (g.block_x0, g.block_x1) == pytest.approx((0.1, 0.25), abs=1e-12)
    assert g.block_height == pytest.approx(0.15, abs=1e-12) and list(g.classes) == [d]
    assert g.gate_time == 0.0 and tuple(g.gravity) == (0.0, 0.0, -9.81) and g.name == ""


def test_explicit_bodies_give_the_block_at_the_gate(tmp_path, syn):
    """An explicit-bodies scene has no packing region: the block is the bodies' box at the
    gate removal (not at t = 0), the classes the scene's diameters."""
    d = 0.05
    centres = _lattice(2, d, (0.0, 0.0, 0.0))
    diameter = np.array([0.04, 0.05] * 4)
    bodies = [
        {"position": list(map(float, c)), "diameter": float(di), "shape": "sphere"}
        for c, di in zip(centres, diameter, strict=True)
    ]
    data = {
        "name": "explicit",
        "domain": {"lower": [0.0, 0.0, 0.0], "upper": [1.0, 0.1, 0.5]},
        "walls": [
            {
                "name": "gate",
                "kind": "rectangle",
                "origin": [0.2, 0.0, 0.0],
                "edge_u": [0.0, 0.1, 0.0],
                "edge_v": [0.0, 0.0, 0.3],
                "remove_at": 0.2,
            }
        ],
        "particles": {"source": "explicit", "bodies": bodies},
        "time": {"end": 1.0, "output_interval": 0.1},
    }
    text = scene_text(scene_from_dict(data))
    shift = np.array([0.1, 0.0, 0.0])
    q = syn.identity(len(centres))
    zero = np.zeros_like(centres)
    frames = [(0.1 * k, centres + (shift if k >= 2 else 0.0), zero, q) for k in range(4)]
    path = syn.write_run(tmp_path / "particles.h5", diameter, frames, scene=text)
    with RunFile(path) as run:
        g = ChannelGeometry.from_run(run)
    lo = np.min(centres - 0.5 * diameter[:, None], axis=0) + shift
    hi = np.max(centres + 0.5 * diameter[:, None], axis=0) + shift
    assert g.gate_time == 0.2 and (g.block_x0, g.block_x1) == pytest.approx((lo[0], hi[0]))
    assert g.block_height == pytest.approx(hi[2]) and list(g.classes) == [0.04, 0.05]
    assert tuple(g.domain_upper) == (1.0, 0.1, 0.5) and g.name == "explicit"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (OLD_PARTIAL_SCENE, "walls[0].origin"),
        ('{"name": "json"}', "TOML syntax error"),
    ],
)
def test_a_scene_that_fails_the_schema_is_refused_with_the_file_and_key(
    tmp_path, syn, capsys, text, key
):
    path = tmp_path / "particles.h5"
    syn.collapse_run(path)
    _replace_scene(path, text)
    with RunFile(path) as run, pytest.raises(ParticleFileError) as err:
        ChannelGeometry.from_run(run)
    message = str(err.value)
    assert str(path) in message and key in message and "scene schema" in message
    with pytest.raises(ParticleFileError, match="scene schema"):
        analyse_run(tmp_path)
    assert main([str(tmp_path), "--no-figures"]) == 2
    stderr = capsys.readouterr().err
    assert str(path) in stderr and key in stderr

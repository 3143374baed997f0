"""The packing cache (:mod:`dem.packing_cache`): the key changes with every packing input and
the code, a broken file is ignored, and a run that reuses a stored packing is the run that
packed it, bit for bit."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from coupling.runs.cli import main
from coupling.scene.toml_write import dumps_toml
from dem.material import ContactMaterial
from dem.output import read_particle_file
from dem.packing import RainPacking
from dem.packing_cache import PackingCache, packing_key
from dem.state import sphere_template
from dem.walls import Wall

PACKING = RainPacking(
    region_lower=(0.0, 0.0, 0.0),
    region_upper=(0.1, 0.06, 0.1),
    fill_height=0.08,
    diameters=(0.012, 0.018),
    volume_fractions=(0.5, 0.5),
    seed=3,
)
MAT = ContactMaterial(density=2650.0, youngs_modulus=5e6, poisson_ratio=0.3, restitution=0.5)
WALLS = [Wall("floor", "plane", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))]


def _key(**changes):
    args = {
        "packing": PACKING,
        "templates": [sphere_template()],
        "material": MAT,
        "dt": 1e-4,
        "lower": (0.0, 0.0, 0.0),
        "upper": (0.4, 0.06, 0.4),
        "walls": WALLS,
        "gravity": (0.0, 0.0, -9.81),
        "periodic_y": True,
        "skin": 0.005,
    }
    args.update(changes)
    return packing_key(**args)


def test_the_key_follows_every_input_exactly():
    base = _key()
    assert _key() == base
    changed = [
        _key(packing=dataclasses.replace(PACKING, seed=4)),
        _key(packing=dataclasses.replace(PACKING, fill_height=np.nextafter(0.08, 1.0))),
        _key(material=dataclasses.replace(MAT, friction=0.6)),
        _key(dt=1e-4 * (1 + 1e-15)),
        _key(walls=[*WALLS, Wall("gate", "plane", (0.1, 0, 0), (-1.0, 0, 0), remove_at=0.0)]),
        _key(periodic_y=False),
        _key(skin=None),
        _key(gravity=(0.0, 0.0, -9.8)),
    ]
    assert len(set(changed) | {base}) == len(changed) + 1


def test_a_broken_or_foreign_file_is_ignored(tmp_path):
    cache = PackingCache(tmp_path / "c")
    assert cache.load("k") is None
    packed = {
        "position": np.zeros((2, 3)),
        "quaternion": np.tile([1.0, 0, 0, 0], (2, 1)),
        "diameter": np.array([0.01, 0.02]),
        "shape": np.zeros(2, np.int64),
        "n_bed": 0,
        "report": {"n_sets": 1, "ke": float("nan")},
    }
    path = cache.store("k", packed)
    back = cache.load("k")
    assert back["report"] == {"n_sets": 1, "ke": None}
    np.testing.assert_array_equal(back["diameter"], packed["diameter"])
    path.write_bytes(path.read_bytes()[:100])
    assert cache.load("k") is None


SCENE = {
    "name": "cached",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.4, 0.06, 0.4], "periodic_y": True},
    "material": {"youngs_modulus": 5e6, "restitution": 0.5},
    "walls": [
        {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]},
        {"name": "back", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
        {"name": "end", "kind": "plane", "point": [0.4, 0, 0], "normal": [-1, 0, 0]},
        {"name": "gate", "kind": "rectangle", "origin": [0.12, 0, 0], "edge_u": [0, 0.06, 0],
         "edge_v": [0, 0, 0.4], "remove_at": 0.0},
    ],
    "particles": {
        "source": "generated",
        "diameters": [0.012, 0.015, 0.018],
        "volume_fractions": [0.3, 0.4, 0.3],
        "seed": 3,
        "packing": {"region_lower": [0.0, 0.0, 0.0], "region_upper": [0.12, 0.06, 0.1],
                    "fill_height": 0.08, "max_settle_time": 1.0},
    },
    "time": {"end": 0.1, "output_interval": 0.05},
}  # fmt: skip


def test_a_run_that_reuses_a_packing_is_the_run_that_packed_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GRAVELFOAM_PACKING_CACHE", str(tmp_path / "cache"))
    scene = tmp_path / "s.toml"
    scene.write_text(dumps_toml(SCENE))
    runs = []
    for name in ("first", "second"):
        assert main(["run", str(scene), "--out", str(tmp_path / name)]) == 0
        runs.append(tmp_path / name)
    err = capsys.readouterr().err
    assert "packing: reused" in err
    reports = [json.loads((r / "packing.json").read_text()) for r in runs]
    assert reports[0]["cache"] == "stored" and reports[1]["cache"] == "reused"
    assert reports[1]["n_bodies"] == reports[0]["n_bodies"] > 20
    a, b = (read_particle_file(r / "particles.h5") for r in runs)
    for field in ("time", "position", "velocity", "quaternion", "angular_velocity"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)

    # another time span keeps the packing (another seed changes the key: the test above)
    shorter = json.loads(json.dumps(SCENE))
    shorter["time"]["end"] = 0.05
    scene.write_text(dumps_toml(shorter))
    assert main(["run", str(scene), "--out", str(tmp_path / "shorter")]) == 0
    assert json.loads((tmp_path / "shorter" / "packing.json").read_text())["cache"] == "reused"


@pytest.mark.parametrize("value", ["off", "OFF"])
def test_the_cache_can_be_switched_off(value, monkeypatch):
    from coupling.runs.dem_driver import packing_cache

    monkeypatch.setenv("GRAVELFOAM_PACKING_CACHE", value)
    assert packing_cache() is None


def test_the_key_of_a_gravel_scene_is_the_same_in_another_process():
    """Clump templates carry fit diagnostics with wall times: the key must not see them (it
    did, and no gravel packing was ever reused)."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "from coupling.scene.schema import load_scene\n"
        "from coupling.runs.dem_driver import DemRun\n"
        "from coupling.scene.build import packing_of\n"
        "from dem.packing_cache import packing_key\n"
        "s = load_scene('scenes/quick_gravel.toml')\n"
        "r = DemRun(s, '/nonexistent/never-written')\n"
        "print(packing_key(packing_of(s, r.shapes), r.shapes.templates, r.material, r.pack_dt,"
        " s.domain.lower, s.domain.upper, r.walls, s.gravity, s.domain.periodic_y, r._skin()))\n"
    )
    root = Path(__file__).resolve().parents[2]
    keys = {
        subprocess.run(
            [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    }
    assert len(keys) == 1 and len(next(iter(keys))) == 64

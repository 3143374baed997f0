"""A wall's own material in the scene file: checked keys, the resolved-scene round trip, the
DEM walls built from it and the time-step limit it changes; bad values exit 2 from the CLI.

Keys of a ``[[walls]]`` table (each optional): ``youngs_modulus`` (Pa, [1e4, 1e12]),
``poisson_ratio`` ((0, 0.5)), ``restitution`` ((0, 1]), ``rigid`` (true excludes the two
elastic constants); ``friction`` was already there. Without them a scene resolves to the
same text as before they existed (checkpoints compare that text).
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from coupling.runs.cli import main
from coupling.scene.build import contact_material, shape_set, time_step, walls_of
from coupling.scene.schema import SceneError, load_scene, scene_to_dict, write_resolved_scene
from coupling.scene.toml_write import dumps_toml

FILE = "wall_material.toml"
FLOOR = {"name": "floor", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}
BASE = {
    "name": "walls",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "walls": [FLOOR],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 0.04}],
    },
    "time": {"end": 0.01, "output_interval": 0.01},
}


def _scene_file(tmp_path: Path, **floor) -> Path:
    data = copy.deepcopy(BASE)
    data["walls"][0].update(floor)
    path = tmp_path / FILE
    path.write_text(dumps_toml(data))
    return path


def _error(tmp_path: Path, **floor) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(_scene_file(tmp_path, **floor))
    return str(info.value)


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        ("youngs_modulus", 1e3, "in [10000, 1e+12]"),
        ("youngs_modulus", 2e12, "in [10000, 1e+12]"),
        ("poisson_ratio", 0.5, "in (0, 0.5)"),
        ("poisson_ratio", 0.0, "in (0, 0.5)"),
        ("restitution", 0.0, "in (0, 1]"),
        ("restitution", 1.2, "in (0, 1]"),
    ],
)
def test_out_of_range_wall_material(tmp_path, key, value, allowed):
    msg = _error(tmp_path, **{key: value})
    for part in (FILE, f"walls[0].{key} = {value!r}", "out of range", allowed):
        assert part in msg, msg


@pytest.mark.parametrize(
    ("floor", "parts"),
    [
        ({"rigid": 1}, ["walls[0].rigid = 1", "true or false"]),
        ({"youngs_modulus": "steel"}, ["walls[0].youngs_modulus = 'steel'", "must be a number"]),
        ({"rigid": True, "youngs_modulus": 2e11},
         ["walls[0].youngs_modulus = 2", "must not be given with rigid = true"]),
        ({"rigid": True, "poisson_ratio": 0.3},
         ["walls[0].poisson_ratio = 0.3", "must not be given with rigid = true"]),
        ({"young_modulus": 2e11}, ["unknown key walls[0].young_modulus",
                                   "did you mean 'youngs_modulus'"]),
    ],
)  # fmt: skip
def test_bad_wall_material(tmp_path, floor, parts):
    msg = _error(tmp_path, **floor)
    for part in (FILE, *parts):
        assert part in msg, msg


def test_bad_wall_material_exits_2_before_the_output_folder(tmp_path, capsys):
    scene = _scene_file(tmp_path, rigid=True, poisson_ratio=0.3)
    code = main(["run", str(scene), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "walls[0].poisson_ratio = 0.3" in err and "rigid = true" in err
    assert not (tmp_path / "o").exists()


def test_without_wall_material_the_resolved_text_is_unchanged(tmp_path):
    scene = load_scene(_scene_file(tmp_path))
    floor = scene.walls[0]
    assert (floor.youngs_modulus, floor.poisson_ratio, floor.restitution) == (None,) * 3
    assert floor.rigid is False
    wall = scene_to_dict(scene)["walls"][0]
    written = {k: v for k, v in wall.items() if v is not None}
    assert sorted(written) == ["friction", "kind", "name", "normal", "point"]
    assert not walls_of(scene)[0].has_own_material


@pytest.mark.parametrize(
    "floor",
    [{"rigid": True, "restitution": 0.4},
     {"youngs_modulus": 2e11, "poisson_ratio": 0.29, "friction": 0.3},
     {"poisson_ratio": 0.2}],
)  # fmt: skip
def test_wall_material_round_trip_and_dem_walls(tmp_path, floor):
    scene = load_scene(_scene_file(tmp_path, **floor))
    again = load_scene(write_resolved_scene(scene, tmp_path / "out"))
    assert again.walls == scene.walls
    assert scene_to_dict(again) == scene_to_dict(scene)
    dem_floor = walls_of(scene)[0]
    for key, value in floor.items():
        assert getattr(dem_floor, key) == value
    assert dem_floor.has_own_material


def test_a_rigid_wall_sets_the_hertz_time_step(tmp_path):
    """Against a rigid floor the contact is 2^(-1/5) of the sphere-sphere one: the auto step
    shrinks by that factor when the Hertz criterion is the binding one."""
    plain = load_scene(_scene_file(tmp_path))
    shapes = shape_set(plain)
    dt_plain, lim_plain = time_step(plain, shapes, 0.04)
    rigid = load_scene(_scene_file(tmp_path, rigid=True))
    dt_rigid, lim_rigid = time_step(rigid, shapes, 0.04)
    assert lim_plain.hertz_wall == "" and lim_rigid.hertz_wall == "floor"
    assert lim_rigid.hertz_duration == pytest.approx(lim_plain.hertz_duration * 2**-0.2, rel=1e-9)
    assert lim_rigid.rayleigh_limit == lim_plain.rayleigh_limit
    assert dt_rigid == pytest.approx(min(lim_rigid.rayleigh_limit, lim_rigid.hertz_limit))
    assert dt_rigid < dt_plain  # E = 5 MPa: the Hertz criterion binds
    # a wall of the particles' own material leaves the step exactly as without walls
    mat = contact_material(plain)
    assert walls_of(plain)[0].effective_modulus(mat) == mat.effective_modulus

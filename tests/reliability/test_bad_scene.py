"""Bad scene files: every kind of mistake raises SceneError naming file, key, value and range."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import pytest

from coupling.scene.schema import SceneError, load_scene
from coupling.scene.toml_write import dumps_toml

FILE = "bad_scene.toml"
DELETE = object()

BASE = {
    "name": "bad",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [1.0, 0.5, 1.0]},
    "particles": {
        "source": "generated",
        "diameters": [0.04, 0.05],
        "volume_fractions": [0.5, 0.5],
        "packing": {"region_lower": [0.0, 0.0, 0.0], "region_upper": [0.3, 0.5, 0.3]},
    },
    "time": {"end": 1.0, "output_interval": 0.1},
}

EXPLICIT = {
    "source": "explicit",
    "bodies": [
        {"position": [0.2, 0.25, 0.2], "diameter": 0.1},
        {"position": [0.4, 0.25, 0.2], "diameter": 0.1},
    ],
}


def _edit(data: dict, path: str, value: object) -> None:
    """Set (or delete, with DELETE) the dotted key ``path``; list items as ``key[i]``."""
    *parents, last = path.split(".")
    node = data
    for part in parents:
        if part.endswith("]"):
            name, index = part[:-1].split("[")
            node = node[name][int(index)]
        else:
            node = node.setdefault(part, {})
    if value is DELETE:
        del node[last]
    else:
        node[last] = value


def _scene(tmp_path: Path, edits: dict | None = None, base: dict | None = None) -> Path:
    data = copy.deepcopy(BASE if base is None else base)
    for path, value in (edits or {}).items():
        _edit(data, path, value)
    path = tmp_path / FILE
    path.write_text(dumps_toml(data))
    return path


def _error(tmp_path: Path, edits: dict | None = None, base: dict | None = None) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(_scene(tmp_path, edits, base))
    message = str(info.value)
    assert FILE in message, message
    return message


def _assert_parts(message: str, *parts: str) -> None:
    for part in parts:
        assert part in message, f"{part!r} not in: {message}"


def test_the_base_scene_is_valid(tmp_path):
    assert load_scene(_scene(tmp_path)).name == "bad"


# ------------------------------------------------------------------ syntax, files, unknown keys


def test_toml_syntax_error_reports_line_and_column(tmp_path):
    path = tmp_path / FILE
    path.write_text('name = "x"\n\n[domain]\nlower = [0, 0, 0\nupper = [1, 1, 1]\n')
    with pytest.raises(SceneError) as info:
        load_scene(path)
    _assert_parts(str(info.value), FILE, "TOML syntax error", "line 5", "column")


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="cannot read the scene file"):
        load_scene(tmp_path / "nowhere.toml")


def test_unknown_key_suggests_the_right_one(tmp_path):
    msg = _error(tmp_path, {"material.poison_ratio": 0.3})
    _assert_parts(msg, "material.poison_ratio", "0.3", "did you mean 'poisson_ratio'")


def test_unknown_top_level_key(tmp_path):
    msg = _error(tmp_path, {"gravitty": [0, 0, -9.81]})
    _assert_parts(msg, "unknown key gravitty", "did you mean 'gravity'", "allowed keys")


def test_key_of_the_other_wall_kind_is_unknown(tmp_path):
    wall = {"name": "g", "kind": "rectangle", "origin": [0, 0, 0], "normal": [0, 0, 1],
            "edge_u": [1, 0, 0], "edge_v": [0, 0.5, 0]}  # fmt: skip
    msg = _error(tmp_path, {"walls": [wall]})
    _assert_parts(msg, "walls[0].normal", "rectangle wall", "origin, edge_u, edge_v")


def test_generated_only_key_in_explicit_particles(tmp_path):
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, seed=3)})
    _assert_parts(msg, "particles.seed", "3", 'source = "explicit"')


# ------------------------------------------------------------------ types


@pytest.mark.parametrize(
    ("path", "value", "parts"),
    [
        ("material.density", "heavy", ["material.density", "'heavy'", "must be a number"]),
        ("material.friction", True, ["material.friction", "True", "must be a number", "[0, 2]"]),
        ("particles.seed", 1.5, ["particles.seed", "1.5", "must be an integer", ">= 0"]),
        ("particles.seed", False, ["particles.seed", "False", "must be an integer"]),
        ("domain.periodic_y", 1, ["domain.periodic_y", "1", "true or false"]),
        ("gravity", [0, -9.81], ["gravity", "[0, -9.81]", "list of 3 finite numbers"]),
        ("domain.lower", [0, 0, True], ["domain.lower", "True", "list of 3"]),
        ("time.end", float("inf"), ["time.end", "inf", "finite number", "in (0, 1e+06]"]),
        ("time.dt", "fast", ["time.dt", "'fast'", '"auto" or a number > 0']),
        ("description", 5, ["description", "5", "must be a string"]),
        ("material", 3, ["material", "3", "must be a table"]),
        ("particles.diameters", 0.04, ["particles.diameters", "0.04", "must be a list"]),
    ],
)
def test_wrong_type(tmp_path, path, value, parts):
    _assert_parts(_error(tmp_path, {path: value}), *parts)


def test_bad_scene_name(tmp_path):
    msg = _error(tmp_path, {"name": "my scene!"})
    _assert_parts(msg, "name", "'my scene!'", "[A-Za-z0-9_-]{1,64}")
    _assert_parts(_error(tmp_path, {"name": "x" * 65}), "name", "{1,64}")


# ------------------------------------------------------------------ ranges


@pytest.mark.parametrize(
    ("path", "value", "allowed"),
    [
        ("material.density", 0, "in [10, 20000]"),
        ("material.density", 25000.0, "in [10, 20000]"),
        ("material.youngs_modulus", 1e3, "in [10000, 1e+12]"),
        ("material.poisson_ratio", 0.5, "in (0, 0.5)"),
        ("material.poisson_ratio", 0.0, "in (0, 0.5)"),
        ("material.restitution", 0.0, "in (0, 1]"),
        ("material.friction", 2.5, "in [0, 2]"),
        ("material.wall_friction", -0.1, "in [0, 2]"),
        ("material.rolling_friction", 1.5, "in [0, 1]"),
        ("particles.spheres_per_clump", 65, "in [1, 64]"),
        ("particles.packing.solid_fraction_guess", 0.8, "in [0.3, 0.74]"),
        ("particles.packing.settle_kinetic_energy", 0.0, "in [1e-12, 1000]"),
        ("particles.packing.n_sets", -1, "in [0, 1e+06]"),
        ("time.end", -1.0, "in (0, 1e+06]"),
        ("time.output_interval", 2.0, "in (0, 1]"),
        ("time.rayleigh_fraction", 0.6, "in [0.01, 0.5]"),
        ("time.steps_per_contact", 4, "in [5, 10000]"),
        ("time.impact_velocity", -1.0, "in [0, 1000]"),
        ("time.dt", 0.0, "in [1e-12, 1]"),
        ("neighbours.skin", 0.001, "in [0.01, 1]"),
        ("neighbours.sort_every", 0, ">= 1"),
        ("fluid_properties.viscosity", 0.0, "in [1e-06, 1000]"),
        ("fluid_properties.added_mass", 1.5, "in [0, 1]"),
        ("run.max_speed", 0.0, "in [0.001, 10000]"),
        ("run.checkpoint_interval", -1.0, "in [0, 1e+06]"),
    ],
)
def test_out_of_range(tmp_path, path, value, allowed):
    msg = _error(tmp_path, {path: value})
    _assert_parts(msg, f"{path} = {value!r}", "out of range", allowed)


@pytest.mark.parametrize(
    ("path", "value", "allowed"),
    [
        ("coupled.eps_min", 0.95, "in [0.05, 0.9]"),
        ("coupled.fluid_steps_per_macro", 0, "in [1, 10000]"),
        ("coupled.n_procs", 0, "in [1, 4096]"),
        ("coupled.cell_size", 0.6, "in (0, 0.5]"),  # above the smallest domain extent
    ],
)
def test_out_of_range_coupled(tmp_path, path, value, allowed):
    edits = {"fluid": "coupled", "coupled.cell_size": 0.05, path: value}
    _assert_parts(_error(tmp_path, edits), f"{path} = {value!r}", "out of range", allowed)


def test_overlap_tolerance_range(tmp_path):
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, overlap_tolerance=0.6)})
    _assert_parts(msg, "particles.overlap_tolerance = 0.6", "in [0, 0.5]")


# ------------------------------------------------------------------ choices


@pytest.mark.parametrize(
    ("path", "value", "parts"),
    [
        ("fluid", "coupld", ["fluid = 'coupld'", "'none', 'quiescent', 'coupled'",
                             "did you mean 'coupled'"]),
        ("fluid_properties.drag_law", "difelice", ["fluid_properties.drag_law = 'difelice'",
                                                   "'schiller_naumann'", "'di_felice'"]),
        ("particles.shapes", ["sphere", "gravel5"], ["particles.shapes[1] = 'gravel5'",
                                                    "'gravel4'"]),
        ("material.damping_mapping", "linear", ["material.damping_mapping", "'paper', 'hertz'"]),
        ("run.stop_on_leave", "halt", ["run.stop_on_leave", "'stop', 'remove', 'ignore'"]),
        ("particles.source", "random", ["particles.source", "'generated', 'explicit'"]),
        ("particles.packing.method", "pour", ["particles.packing.method", "'rain'"]),
    ],
)  # fmt: skip
def test_unknown_choice(tmp_path, path, value, parts):
    _assert_parts(_error(tmp_path, {path: value}), *parts)


def test_unknown_shape_of_an_explicit_body(tmp_path):
    bodies = copy.deepcopy(EXPLICIT["bodies"])
    bodies[1]["shape"] = "pebble"
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, bodies=bodies)})
    _assert_parts(msg, "particles.bodies[1].shape = 'pebble'", "'sphere'", "'gravel1'")


def test_void_fraction_and_mode_choices(tmp_path):
    edits = {"fluid": "coupled", "coupled.cell_size": 0.05, "coupled.void_fraction": "smooth"}
    _assert_parts(_error(tmp_path, edits), "coupled.void_fraction", "'divided', 'kernel'")


# ------------------------------------------------------------------ missing keys


@pytest.mark.parametrize(
    "path",
    ["name", "domain", "domain.upper", "particles.source", "particles.diameters",
     "particles.packing", "particles.packing.region_lower", "time.end", "time.output_interval"],
)  # fmt: skip
def test_missing_required_key(tmp_path, path):
    msg = _error(tmp_path, {path: DELETE})
    _assert_parts(msg, f"required key {path} is missing", "expected")


def test_missing_cell_size_when_coupled(tmp_path):
    msg = _error(tmp_path, {"fluid": "coupled", "coupled.mode": "resolved"})
    _assert_parts(msg, "required key coupled.cell_size is missing", "a number > 0")


def test_missing_wall_name(tmp_path):
    msg = _error(tmp_path, {"walls": [{"kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}]})
    _assert_parts(msg, "required key walls[0].name is missing")


def test_coupled_section_without_coupling(tmp_path):
    msg = _error(tmp_path, {"fluid": "quiescent", "coupled.cell_size": 0.05})
    _assert_parts(msg, "coupled = {'cell_size': 0.05}", "fluid = 'quiescent'")


# ------------------------------------------------------------------ cross-checks


def test_domain_upper_not_above_lower(tmp_path):
    msg = _error(tmp_path, {"domain.upper": [1.0, 0.0, 1.0]})
    _assert_parts(msg, "domain.upper = [1.0, 0.0, 1.0]", "> domain.lower", "y: 0 <= 0")


def test_plane_wall_outside_domain(tmp_path):
    wall = {"name": "floor", "kind": "plane", "point": [0.5, 0.2, -0.1], "normal": [0, 0, 1]}
    msg = _error(tmp_path, {"walls": [wall]})
    _assert_parts(msg, "walls[0].point = [0.5, 0.2, -0.1]", "outside the domain", "along z")


def test_gate_rectangle_outside_domain(tmp_path):
    gate = {"name": "gate", "kind": "rectangle", "origin": [0.3, 0, 0], "edge_u": [0, 0.5, 0],
            "edge_v": [0, 0, 1.2], "remove_at": 0.1}  # fmt: skip
    msg = _error(tmp_path, {"walls": [gate]})
    _assert_parts(msg, "walls[0].origin", "corner [0.3, 0.5, 1.2]", "outside the domain")


def test_rectangle_with_parallel_edges(tmp_path):
    gate = {"name": "gate", "kind": "rectangle", "origin": [0.3, 0, 0], "edge_u": [0, 0.5, 0],
            "edge_v": [0, 0.25, 0]}  # fmt: skip
    _assert_parts(_error(tmp_path, {"walls": [gate]}), "walls[0].edge_v", "parallel to edge_u")


def test_zero_normal(tmp_path):
    wall = {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 0]}
    _assert_parts(_error(tmp_path, {"walls": [wall]}), "walls[0].normal", "nonzero")


def test_negative_gate_time(tmp_path):
    wall = {"name": "g", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0], "remove_at": -1}
    _assert_parts(_error(tmp_path, {"walls": [wall]}), "walls[0].remove_at = -1", ">= 0")


def test_duplicate_wall_names(tmp_path):
    wall = {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}
    msg = _error(tmp_path, {"walls": [wall, dict(wall)]})
    _assert_parts(msg, "walls[1].name = 'floor'", "duplicate", "walls[0]")


def test_packing_region_outside_domain(tmp_path):
    msg = _error(tmp_path, {"particles.packing.region_upper": [0.3, 0.6, 0.3]})
    _assert_parts(msg, "particles.packing.region_upper = [0.3, 0.6, 0.3]", "inside the domain",
                  "along y")  # fmt: skip


def test_packing_region_upside_down(tmp_path):
    msg = _error(tmp_path, {"particles.packing.region_upper": [0.3, 0.5, 0.0]})
    _assert_parts(msg, "particles.packing.region_upper", "> region_lower", "z: 0 <= 0")


def test_fill_height_above_the_region(tmp_path):
    msg = _error(tmp_path, {"particles.packing.fill_height": 0.5})
    _assert_parts(msg, "particles.packing.fill_height = 0.5", "(0, 0.3]")


def test_movable_bed_height_range(tmp_path):
    msg = _error(tmp_path, {"particles.packing.bed_height": -0.1})
    _assert_parts(msg, "particles.packing.bed_height = -0.1", "[0,")


def test_block_must_stand_on_the_movable_bed(tmp_path):
    msg = _error(tmp_path, {"particles.packing.bed_height": 0.1})
    _assert_parts(msg, "particles.packing.region_lower = [0.0, 0.0, 0.0]", "bed_height = 0.1",
                  ">= 0.1")  # fmt: skip


def test_block_on_a_movable_bed_is_accepted(tmp_path):
    edits = {
        "particles.packing.bed_height": 0.1,
        "particles.packing.region_lower": [0.0, 0.0, 0.1],
        "particles.packing.region_upper": [0.3, 0.5, 0.4],
    }
    scene = load_scene(_scene(tmp_path, edits))
    assert scene.particles.packing.bed_height == 0.1


def test_volume_fractions_must_sum_to_one(tmp_path):
    msg = _error(tmp_path, {"particles.volume_fractions": [0.5, 0.49]})
    _assert_parts(msg, "particles.volume_fractions = [0.5, 0.49]", "sum to 1", "sum = 0.99")


def test_volume_fractions_within_tolerance_are_accepted(tmp_path):
    scene = load_scene(_scene(tmp_path, {"particles.volume_fractions": [0.5, 0.5000005]}))
    assert scene.particles.volume_fractions[1] == 0.5000005


def test_volume_fractions_length(tmp_path):
    msg = _error(tmp_path, {"particles.volume_fractions": [1.0]})
    _assert_parts(msg, "particles.volume_fractions = [1.0]", "one entry per diameter (2)")


def test_diameters_strictly_increasing(tmp_path):
    msg = _error(tmp_path, {"particles.diameters": [0.05, 0.05]})
    _assert_parts(msg, "particles.diameters = [0.05, 0.05]", "strictly increasing")
    msg = _error(tmp_path, {"particles.diameters": [0.0, 0.05]})
    _assert_parts(msg, "particles.diameters[0] = 0.0", "in [1e-06, 10]")


def test_water_level_above_domain_top(tmp_path):
    msg = _error(tmp_path, {"fluid": "quiescent", "fluid_properties.water_level": 1.5})
    _assert_parts(msg, "fluid_properties.water_level = 1.5", "<= the domain top", "= 1")


def test_explicit_body_outside_domain(tmp_path):
    bodies = copy.deepcopy(EXPLICIT["bodies"])
    bodies[1]["position"] = [0.96, 0.25, 0.2]  # x + d/2 = 1.01 > 1
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, bodies=bodies)})
    _assert_parts(msg, "particles.bodies[1].position = [0.96, 0.25, 0.2]", "centre +- d/2",
                  "along x")  # fmt: skip


def test_explicit_body_may_cross_a_periodic_side(tmp_path):
    bodies = copy.deepcopy(EXPLICIT["bodies"])
    bodies[1]["position"] = [0.4, 0.01, 0.2]
    edits = {"particles": dict(EXPLICIT, bodies=bodies)}
    _assert_parts(_error(tmp_path, edits), "body 1", "along y")
    edits["domain.periodic_y"] = True
    assert load_scene(_scene(tmp_path, edits)).particles.n_bodies == 2


def test_overlapping_bodies_name_both_indices_and_the_overlap(tmp_path):
    bodies = copy.deepcopy(EXPLICIT["bodies"]) + [{"position": [0.7, 0.25, 0.2], "diameter": 0.1}]
    bodies[2]["position"] = [0.49, 0.25, 0.2]  # 0.09 from body 1, d = 0.1: overlap 0.01 m
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, bodies=bodies)})
    _assert_parts(msg, "body 1 and body 2 overlap by 0.01 m", "0.1 of the smaller diameter",
                  "overlap_tolerance = 0.01")  # fmt: skip


def test_overlap_within_tolerance_is_accepted(tmp_path):
    bodies = copy.deepcopy(EXPLICIT["bodies"])
    bodies[1]["position"] = [0.2995, 0.25, 0.2]  # overlap 0.0005 m = 0.005 d < 0.01 d
    scene = load_scene(_scene(tmp_path, {"particles": dict(EXPLICIT, bodies=bodies)}))
    assert scene.particles.n_bodies == 2


def test_overlap_across_the_periodic_boundary(tmp_path):
    bodies = [{"position": [0.5, 0.02, 0.5], "diameter": 0.1},
              {"position": [0.5, 0.46, 0.5], "diameter": 0.1}]  # fmt: skip
    edits = {"domain.periodic_y": True, "particles": dict(EXPLICIT, bodies=bodies)}
    msg = _error(tmp_path, edits)
    _assert_parts(msg, "body 0 and body 1 overlap by 0.04 m", "0.4 of the smaller diameter")


def test_explicit_needs_exactly_one_of_csv_and_bodies(tmp_path):
    msg = _error(tmp_path, {"particles": dict(EXPLICIT, csv="b.csv")})
    _assert_parts(msg, "exactly one of particles.csv or particles.bodies", "both")
    msg = _error(tmp_path, {"particles": {"source": "explicit"}})
    _assert_parts(msg, "exactly one of", "neither")


# ------------------------------------------------------------------ CSV files and paths


CSV_HEADER = "x,y,z,vx,vy,vz,wx,wy,wz,diameter,shape\n"


def _csv_scene(tmp_path: Path, csv_value: str) -> Path:
    return _scene(tmp_path, {"particles": {"source": "explicit", "csv": csv_value}})


def _csv_error(tmp_path: Path, csv_value: str) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(_csv_scene(tmp_path, csv_value))
    message = str(info.value)
    assert FILE in message and "particles.csv" in message, message
    return message


def test_csv_missing_file(tmp_path):
    _assert_parts(_csv_error(tmp_path, "absent.csv"), "'absent.csv'", "no such file")


def test_csv_absolute_path(tmp_path):
    target = tmp_path / "b.csv"
    target.write_text(CSV_HEADER + "0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n")
    _assert_parts(_csv_error(tmp_path, str(target)), str(target), "not absolute")


def test_csv_path_escaping_with_dotdot(tmp_path):
    scene_dir = tmp_path / "scene"
    scene_dir.mkdir()
    (tmp_path / "b.csv").write_text(CSV_HEADER + "0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n")
    _assert_parts(_csv_error(scene_dir, "../b.csv"), "'../b.csv'", "outside the scene's folder")


def test_csv_dotdot_that_stays_inside_is_fine(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "b.csv").write_text(CSV_HEADER + "0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n")
    assert load_scene(_csv_scene(tmp_path, "sub/../b.csv")).particles.n_bodies == 1


def test_csv_symlink_escaping_the_folder(tmp_path):
    scene_dir = tmp_path / "scene"
    scene_dir.mkdir()
    outside = tmp_path / "outside.csv"
    outside.write_text(CSV_HEADER + "0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n")
    os.symlink(outside, scene_dir / "link.csv")
    msg = _csv_error(scene_dir, "link.csv")
    _assert_parts(msg, "'link.csv'", str(outside), "outside the scene's folder", "symlink")


@pytest.mark.parametrize(
    ("rows", "parts"),
    [
        ("0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n0.7,0.25,0.5,0,0,0,0,0,0.1,sphere\n",
         ["line 3", "10 fields", "header has 11"]),
        ("0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n\n0.7,abc,0.5,0,0,0,0,0,0,0.1,sphere\n",
         ["line 4", "column y = 'abc'", "is not a number"]),
        ("0.5,0.25,0.5,0,0,0,0,0,0,nan,sphere\n", ["line 2", "column diameter = 'nan'"]),
        ("0.5,0.25,0.5,0,0,0,0,0,0,-0.1,sphere\n", ["line 2", "diameter = -0.1",
                                                    "in [1e-06, 10] m"]),
        ("0.5,0.25,0.5,0,0,0,0,0,0,0.1,cube\n", ["line 2", "shape = 'cube'", "'gravel1'"]),
        ("", ["contains no bodies"]),
    ],
)  # fmt: skip
def test_csv_malformed_rows_name_the_line(tmp_path, rows, parts):
    (tmp_path / "b.csv").write_text(CSV_HEADER + rows)
    _assert_parts(_csv_error(tmp_path, "b.csv"), "'b.csv'", *parts)


def test_csv_header_problems(tmp_path):
    (tmp_path / "b.csv").write_text("x,y,z,diametr\n0.5,0.25,0.5,0.1\n")
    _assert_parts(_csv_error(tmp_path, "b.csv"), "line 1", "unknown column 'diametr'",
                  "did you mean 'diameter'")  # fmt: skip
    (tmp_path / "b.csv").write_text("x,y,diameter\n0.5,0.25,0.1\n")
    _assert_parts(_csv_error(tmp_path, "b.csv"), "line 1", "missing: z")


def test_csv_overlap_names_bodies_and_lines(tmp_path):
    rows = "0.5,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n0.55,0.25,0.5,0,0,0,0,0,0,0.1,sphere\n"
    (tmp_path / "b.csv").write_text(CSV_HEADER + rows)
    msg = _csv_error(tmp_path, "b.csv")
    _assert_parts(msg, "body 0 (line 2) and body 1 (line 3) overlap by 0.05 m")


# ------------------------------------------------------------------ edge cases


def test_name_with_a_trailing_newline(tmp_path):
    _assert_parts(_error(tmp_path, {"name": "abc\n"}), "name = 'abc\\n'", "must be a string")


def test_integer_beyond_the_double_range(tmp_path):
    msg = _error(tmp_path, {"time.end": 10**400})
    _assert_parts(msg, "time.end = 1000", "finite number in (0, 1e+06]")


def test_empty_body_list(tmp_path):
    msg = _error(tmp_path, {"particles": {"source": "explicit", "bodies": []}})
    _assert_parts(msg, "particles.bodies = []", "non-empty")


def test_scene_path_is_a_folder(tmp_path):
    with pytest.raises(SceneError, match="cannot read the scene file"):
        load_scene(tmp_path)


def test_not_utf8(tmp_path):
    path = tmp_path / FILE
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(SceneError, match="not UTF-8"):
        load_scene(path)

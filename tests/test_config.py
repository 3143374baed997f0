"""Scene loading: valid example scenes, defaults, the resolved-scene round trip, the TOML writer."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling.scene.schema import (
    RESOLVED_BODIES_NAME,
    RESOLVED_SCENE_NAME,
    ExplicitParticles,
    GeneratedParticles,
    SceneError,
    load_scene,
    scene_from_text,
    scene_text,
    scene_to_dict,
    shape_names,
    write_resolved_scene,
)
from coupling.scene.toml_write import dumps_toml
from dem.material import ContactMaterial

EXAMPLES = Path(__file__).resolve().parents[1] / "scenes" / "examples"
EXAMPLE_NAMES = ["minimal_generated", "dam_break_coupled", "explicit_inline", "explicit_csv"]


def _example(name: str) -> Path:
    return EXAMPLES / f"{name}.toml"


def test_minimal_scene_fills_every_default():
    scene = load_scene(_example("minimal_generated"))
    assert scene.name == "minimal_generated"
    assert scene.fluid == "none"
    assert scene.gravity == (0.0, 0.0, -9.81)
    assert scene.domain.periodic_y is False
    m = scene.material
    assert (m.density, m.youngs_modulus, m.poisson_ratio) == (2650.0, 5e10, 0.33)
    assert (m.restitution, m.friction, m.rolling_friction) == (0.7, 0.5, 0.0)
    assert m.wall_friction == m.friction  # default follows friction
    assert m.damping_mapping == "paper"
    assert scene.walls == ()
    p = scene.particles
    assert isinstance(p, GeneratedParticles) and p.source == "generated"
    assert p.shapes == ("sphere",) and p.spheres_per_clump == 8 and p.seed == 0
    assert p.packing.fill_height == pytest.approx(0.3, abs=1e-15)  # region height
    assert p.packing.n_sets == 0 and p.packing.solid_fraction_guess == 0.6
    assert (p.packing.settle_kinetic_energy, p.packing.max_settle_time) == (1e-6, 5.0)
    t = scene.time
    assert t.dt is None and t.rayleigh_fraction == 0.2 and t.steps_per_contact == 20
    assert t.impact_velocity == 0.0 and t.allow_unsafe_dt is False
    assert (scene.neighbours.skin, scene.neighbours.sort_every) == (0.1, 20)
    f = scene.fluid_properties
    assert f.water_level == 1.0  # domain top
    assert (f.density, f.viscosity, f.air_density, f.air_viscosity) == (1000.0, 8.9e-4, 1.2, 1.8e-5)
    assert f.drag_law == "di_felice" and f.added_mass == 0.5
    assert scene.coupled is None
    assert (scene.run.checkpoint_interval, scene.run.stop_on_leave) == (0.0, "stop")
    assert scene.run.max_speed == 50.0
    assert scene.source_path == _example("minimal_generated")


def test_full_scene_values_and_derived_defaults():
    scene = load_scene(_example("dam_break_coupled"))
    floor, back, gate = scene.walls
    assert floor.normal == (0.0, 0.0, 1.0)  # [0, 0, 2] normalised
    assert floor.friction == 0.4  # material.wall_friction
    assert back.friction == 0.3 and back.remove_at is None
    assert gate.kind == "rectangle" and gate.remove_at == 0.5
    assert gate.unit_normal == pytest.approx((1.0, 0.0, 0.0))
    assert gate.corners[2] == pytest.approx((0.5, 0.25, 0.6))
    assert scene.material.youngs_modulus == 5e7 and isinstance(scene.material.density, float)
    assert scene.particles.shapes == ("gravel1", "gravel2", "gravel3", "gravel4")
    assert math.fsum(scene.particles.volume_fractions) == pytest.approx(1.0, abs=1e-12)
    c = scene.coupled
    assert c is not None and c.cell_size == 0.05 and c.n_procs == 2
    assert c.kernel_width == pytest.approx(3 * 0.12, rel=1e-15)  # explicitly defaulted 3 d_max
    assert scene.time.dt == 6.5e-5 and scene.run.max_speed == 20.0


def test_explicit_inline_bodies():
    p = load_scene(_example("explicit_inline")).particles
    assert isinstance(p, ExplicitParticles) and p.source == "explicit" and p.n_bodies == 3
    np.testing.assert_array_equal(p.position[2], [-0.2, 0.1, 0.3])
    np.testing.assert_array_equal(p.velocity, [[0, 0, 0], [0, 0, -1], [0, 0, 0]])
    np.testing.assert_array_equal(p.angular_velocity[2], [0, 3, 0])
    np.testing.assert_array_equal(p.diameter, [0.1, 0.1, 0.08])
    assert p.shape == ("sphere", "sphere", "gravel2")
    assert p.position.shape == (3, 3) and p.diameter.shape == (3,)
    assert p.position.dtype == np.float64
    with pytest.raises(ValueError, match="read-only"):
        p.position[0, 0] = 1.0


def test_explicit_csv_bodies_and_optional_columns():
    p = load_scene(_example("explicit_csv")).particles
    assert p.n_bodies == 4  # the blank line is skipped
    np.testing.assert_array_equal(p.velocity[1], [0.5, 0.0, 0.0])
    np.testing.assert_array_equal(p.angular_velocity, np.zeros((4, 3)))  # columns absent
    assert p.shape == ("sphere", "gravel1", "sphere", "gravel4")  # empty cell -> sphere
    assert p.overlap_tolerance == 0.02
    assert p.source_csv == EXAMPLES / "explicit_bodies.csv"


def test_bodies_touching_across_the_periodic_boundary_are_accepted(tmp_path):
    # y = 0.02 and 0.18 in a 0.2 m periodic width: 0.04 m apart through the boundary, d = 0.04.
    p = load_scene(_example("explicit_csv")).particles
    gap = (p.position[2, 1] - 0.0) + (0.2 - p.position[3, 1])
    assert gap == pytest.approx(p.diameter[2], abs=1e-15)


def test_scene_is_frozen():
    scene = load_scene(_example("minimal_generated"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.name = "other"
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.material.density = 1.0


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_resolved_scene_round_trip(name, tmp_path):
    scene = load_scene(_example(name))
    written = write_resolved_scene(scene, tmp_path / "case")
    assert written == tmp_path / "case" / RESOLVED_SCENE_NAME
    again = load_scene(written)
    assert again == scene
    assert scene_to_dict(again) == scene_to_dict(scene)
    # writing the reloaded scene gives the same text apart from the source line
    text1 = written.read_text().splitlines()[2:]
    text2 = write_resolved_scene(again, tmp_path / "second").read_text().splitlines()[2:]
    assert text1 == text2
    assert not list((tmp_path / "case").glob("*.tmp"))


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_scene_text_reads_back_through_scene_from_text(name):
    """The text a run file records (scene_text) is a scene: it reads back to an equal Scene."""
    scene = load_scene(_example(name))
    text = scene_text(scene)
    again = scene_from_text(text, "run.h5 (attribute 'scene')")
    assert again == scene and scene_text(again) == text
    with pytest.raises(SceneError, match=r"^run\.h5 \(attribute 'scene'\): TOML syntax error"):
        scene_from_text(text + "\n[domain\n", "run.h5 (attribute 'scene')")


def test_the_material_section_is_the_dem_contact_material():
    """One definition: [material] reads into dem.material.ContactMaterial, with its defaults."""
    scene = load_scene(_example("minimal_generated"))
    assert type(scene.material) is ContactMaterial
    assert scene.material == ContactMaterial()  # the example sets no material key
    keys = [f.name for f in dataclasses.fields(ContactMaterial)]
    assert list(scene_to_dict(scene)["material"]) == keys


def test_round_trip_keeps_awkward_floats_exact(tmp_path):
    src = tmp_path / "s.toml"
    src.write_text(
        'name = "awk"\ndescription = "quote \\" backslash \\\\ tab \\t"\n'
        "[domain]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\n"
        '[[walls]]\nname = "tilted"\nkind = "plane"\npoint = [0.5, 0.5, 0.5]\nnormal = [1, 1, 1]\n'
        '[particles]\nsource = "explicit"\n'
        "bodies = [{position = [0.30000000000000004, 0.5, 0.5], diameter = 0.1}]\n"
        "[time]\nend = 0.3\noutput_interval = 0.1\n"
    )
    scene = load_scene(src)
    n = scene.walls[0].normal
    assert n == pytest.approx((1 / math.sqrt(3),) * 3, rel=1e-15)
    assert abs(math.hypot(*n) - 1.0) < 1e-15
    again = load_scene(write_resolved_scene(scene, tmp_path / "out"))
    assert again == scene
    assert again.walls[0].normal == n  # normalising is idempotent bit for bit
    assert again.description == 'quote " backslash \\ tab \t'
    assert again.particles.position[0, 0] == 0.30000000000000004


def test_scene_to_dict_is_plain_data():
    data = scene_to_dict(load_scene(_example("explicit_inline")))

    def check(value):
        if isinstance(value, dict):
            for k, v in value.items():
                assert isinstance(k, str)
                check(v)
        elif isinstance(value, list):
            for v in value:
                check(v)
        else:
            assert value is None or type(value) in (str, int, float, bool), repr(value)

    check(data)
    assert data["time"]["dt"] == "auto"
    assert data["particles"]["bodies"][1]["velocity"] == [0.0, 0.0, -1.0]
    assert data["coupled"] is None


def test_ints_are_accepted_where_floats_are_expected(tmp_path):
    src = tmp_path / "ints.toml"
    src.write_text(
        'name = "ints"\n[domain]\nlower = [0, 0, 0]\nupper = [1, 1, 1]\n'
        "[material]\ndensity = 2000\nfriction = 1\n"
        '[particles]\nsource = "generated"\ndiameters = [1]\nvolume_fractions = [1]\n'
        "[particles.packing]\nregion_lower = [0, 0, 0]\nregion_upper = [1, 1, 1]\n"
        "[time]\nend = 2\noutput_interval = 1\ndt = 1\n"
    )
    scene = load_scene(src)
    assert scene.material.density == 2000.0 and type(scene.material.density) is float
    assert scene.material.wall_friction == 1.0
    assert scene.particles.diameters == (1.0,) and type(scene.time.dt) is float


def test_loading_does_not_import_numba():
    code = (
        "import sys; from coupling.scene.schema import load_scene; "
        f"load_scene({str(_example('dam_break_coupled'))!r}); "
        "print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_scene_error_is_a_value_error():
    assert issubclass(SceneError, ValueError)


def test_toml_writer_round_trips_through_tomllib():
    data = {
        "a": 1,
        "b": -0.0,
        "c": [1e-300, 1.7976931348623157e308, 0.1 + 0.2, 5.0],
        "d": "line\nbreak \u00e9 \x01",
        "e": True,
        "skip": None,
        "odd key": [[1.0, 2.0], [3.0, 4.0]],
        "t": {"x": [{"p": 1}, {"p": 2, "q": "z"}], "inner": {"y": 2}},
    }
    back = tomllib.loads(dumps_toml(data, header="two\nlines"))
    expected = {k: v for k, v in data.items() if v is not None}
    assert back == expected
    assert math.copysign(1.0, back["b"]) == -1.0
    assert back["c"][2] == 0.30000000000000004


@pytest.mark.parametrize("bad", [np.int64(3), {1: 2}, (1, 2), {1.5}])
def test_toml_writer_rejects_ambiguous_types(bad):
    with pytest.raises(TypeError):
        dumps_toml({"k": bad})


def test_toml_writer_writes_numpy_float_as_a_plain_float():
    assert tomllib.loads(dumps_toml({"k": np.float64(1.5)})) == {"k": 1.5}


@pytest.mark.parametrize("name", ["explicit_inline", "explicit_csv"])
def test_resolved_scene_with_bodies_in_a_csv_file(name, tmp_path):
    scene = load_scene(_example(name))
    written = write_resolved_scene(scene, tmp_path, inline_bodies_max=1)
    data = tomllib.loads(written.read_text())
    assert data["particles"]["csv"] == RESOLVED_BODIES_NAME and "bodies" not in data["particles"]
    again = load_scene(written)
    assert again == scene
    assert again.particles.source_csv == tmp_path / RESOLVED_BODIES_NAME
    # the default keeps a handful of bodies inline
    inline = tomllib.loads(write_resolved_scene(scene, tmp_path / "inline").read_text())
    assert len(inline["particles"]["bodies"]) == scene.particles.n_bodies


def test_shape_names_match_the_dem_without_importing_it():
    shapes = pytest.importorskip("dem.shapes")
    assert shape_names() == tuple(shapes.SHAPE_NAMES)

"""Bad input that used to fail late (after the output folder was made), hang or end in a
traceback is refused up front: exit 2, one ``gravelfoam: error:`` line naming the key, its
value and the limit, and no output folder (issue 15, cases 1, 3, 4 and 6).

Every probe runs the command line in-process (:func:`coupling.runs.cli.main`), so a traceback would
be an exception here; the refusals happen in the drivers' constructors, before any computing,
so none needs OpenFOAM. Memory limits are probed on a stand-in machine of 64 GB (the real
one's memory is read with ``os.sysconf``: :func:`test_the_memory_limit_is_this_machines`), so
that every probe refuses on any machine.
"""

from __future__ import annotations

import copy
import math
import os
import time
import tomllib
from pathlib import Path

import pytest

import coupling.scene.budget as run_budget
from coupling.runs.cli import main
from coupling.scene.schema import load_scene, scene_to_dict
from coupling.scene.toml_write import dumps_toml

DEM = {
    "name": "late",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 0.04}],
    },
    "time": {"end": 0.01, "output_interval": 0.01},
}

#: One 1 mm sphere in a closed 0.1 x 0.1 x 0.12 m box of 2 cm cells
#: (scenes/examples/coupled_settling_sphere.toml).
COUPLED = {
    "name": "late_coupled",
    "fluid": "coupled",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.1, 0.1, 0.12]},
    "material": {"density": 2500.0, "youngs_modulus": 1e6, "poisson_ratio": 0.3},
    "walls": [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.05, 0.05, 0.09], "diameter": 0.001}],
    },
    "time": {"end": 0.12, "output_interval": 0.02, "impact_velocity": 0.1},
    "fluid_properties": {"water_level": 0.12, "viscosity": 0.0267, "drag_law": "schiller_naumann"},
    "coupled": {"cell_size": 0.02, "fluid_dt": 1e-3, "fluid_steps_per_macro": 2,
                "free_surface": False},
}  # fmt: skip

GENERATED = {
    "source": "generated",
    "diameters": [0.001],
    "volume_fractions": [1.0],
    "packing": {"region_lower": [0.0, 0.0, 0.0], "region_upper": [1.0, 1.0, 1.0]},
}


def _scene(folder: Path, data: dict, edits=None, name: str = "scene.toml") -> Path:
    """Write ``data`` with ``edits`` ({dotted key: value}) applied as a scene file."""
    data = copy.deepcopy(data)
    for key, value in (edits or {}).items():
        *parents, last = key.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    path = folder / name
    path.write_text(dumps_toml(data))
    return path


def _refused(capsys, folder: Path, scene: Path, *parts: str) -> str:
    """Run the scene; assert exit 2, one error line with ``parts``, and no output folder."""
    out = folder / "out"
    code = main(["run", str(scene), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("gravelfoam: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for part in parts:
        assert part in err, f"{part!r} not in: {err}"
    assert not out.exists(), "the refused run made its output folder"
    return err


@pytest.fixture
def machine_64gb(monkeypatch):
    """A stand-in machine of 64 GB (the limit is then 51.2 GB), whatever this one has."""
    fake = run_budget.MachineMemory(total=64e9, available=60e9, source="physical memory")
    monkeypatch.setattr(run_budget, "machine_memory", lambda: fake)
    return fake


# ------------------------------------------------------------------ 1. coupled scenes, early


def test_courant_5_is_refused_before_the_folder_is_made(tmp_path, capsys):
    # 1 m/s across 2 cm cells with a 0.1 s macro step: Courant 5 (was a CouplingStabilityError
    # traceback, exit 1, after scene.resolved.toml, the bodies and the case were made)
    bodies = [{"position": [0.05, 0.05, 0.09], "diameter": 0.001, "velocity": [1.0, 0, 0]}]
    edits = {"coupled.fluid_dt": 0.05, "particles.bodies": bodies}
    _refused(capsys, tmp_path, _scene(tmp_path, COUPLED, edits),
             "coupled.fluid_dt = 0.05 s", "macro step 0.1 s", "fluid_steps_per_macro = 2",
             "Courant number", "= 5 ", "error > 1", "macro step <= 0.02 s",
             "coupled.cell_size >= 0.1 m")  # fmt: skip


def test_dense_bed_of_explicit_bodies_is_refused_with_their_own_fluid_fraction(tmp_path, capsys):
    # a bcc bed of 4 mm spheres (fluid fraction 0.36 in its cells): the lagged feedback is
    # stable up to ~9 ms; a 20 ms macro step is refused from the map of the bodies as given
    d = 0.004
    a = 2.0 * d / math.sqrt(3.0) * 1.02
    bodies = []
    for k in range(4):
        for j in range(8):
            for i in range(8):
                x, y, z = 0.5 * d + i * a, 0.5 * d + j * a, 0.5 * d + k * a
                bodies.append({"position": [x, y, z], "diameter": d})
                bodies.append({"position": [x + a / 2, y + a / 2, z + a / 2], "diameter": d})
    data = dict(COUPLED, domain={"lower": [0.0, 0.0, 0.0], "upper": [0.04, 0.04, 0.04]})
    edits = {
        "particles.bodies": bodies,
        "material.density": 2650.0,
        "fluid_properties": {"water_level": 0.04, "viscosity": 1e-3, "drag_law": "gidaspow"},
        "coupled": {"cell_size": 0.01, "fluid_dt": 0.02, "free_surface": False},
        "time": {"end": 0.04, "output_interval": 0.02, "impact_velocity": 0.1},
    }
    err = _refused(capsys, tmp_path, _scene(tmp_path, data, edits),
                   "coupled.fluid_dt = 0.02 s", "coupling check dense_bed", "stable coupling "
                   "interval <=", "given 0.02 s", "needs a macro step <=")  # fmt: skip
    assert "coupling check courant" not in err  # Courant 0.9: only a warning


def test_domain_too_long_for_the_fluid_case_is_refused(tmp_path, capsys):
    # 150 m (was a CaseParameterError traceback after the folder was written)
    edits = {"domain.upper": [150.0, 0.1, 0.12]}
    _refused(capsys, tmp_path, _scene(tmp_path, COUPLED, edits),
             "domain.upper[0] - domain.lower[0]", "SlopeCase.length = 150.0",
             "(0, 100]")  # fmt: skip


@pytest.mark.parametrize(
    ("upper", "cell", "parts"),
    [
        ([0.1, 0.1, 0.12], 0.03, ["x 0.1 m / 0.03 = 3.33333", "z 0.12 m / 0.03 = 4",
                                  "the nearest size that does is 0.02 m (no larger one does)"]),
        ([0.3, 0.2, 0.3], 0.04, ["y 0.2 m / 0.04 = 5", "x 0.3 m / 0.04 = 7.5",
                                 "the nearest sizes that do are 0.0333333333333 and 0.05 m"]),
    ],
)  # fmt: skip
def test_cell_size_that_does_not_divide_the_domain_names_the_nearest_that_do(
    tmp_path, capsys, upper, cell, parts
):
    # was silently rounded per axis (the checks and run.log kept the requested size)
    edits = {"domain.upper": upper, "coupled.cell_size": cell, "fluid_properties.water_level": 0.1}
    _refused(capsys, tmp_path, _scene(tmp_path, COUPLED, edits),
             f"coupled.cell_size = {cell}", "must divide every domain extent", *parts)  # fmt: skip


def test_a_dividing_cell_size_is_accepted_and_the_mesh_is_exact(tmp_path):
    from coupling.runs.coupled_driver import CoupledRun

    edits = {"domain.upper": [0.3, 0.2, 0.3], "coupled.cell_size": 0.05,
             "fluid_properties.water_level": 0.1}  # fmt: skip
    run = CoupledRun(load_scene(_scene(tmp_path, COUPLED, edits)), tmp_path / "out")
    assert run.fluid_case().cell_counts() == (6, 4, 6)
    assert run.estimate.n_cells == 144 and "144 fluid cells" in run.estimate.describe()
    assert not (tmp_path / "out").exists()


def test_a_mesh_beyond_this_machines_memory_is_refused(tmp_path, capsys, machine_64gb):
    # 1000 x 1000 x 150 = 1.5e8 cells (blockMesh died with exit 5)
    edits = {"domain.upper": [10.0, 10.0, 1.5], "coupled.cell_size": 0.01,
             "fluid_properties.water_level": 1.5}  # fmt: skip
    _refused(capsys, tmp_path, _scene(tmp_path, COUPLED, edits),
             "coupled.cell_size = 0.01", "1.5e+08 fluid cells", "at 2.6 kB each",
             "about 391 GB", "51.2 GB (80 % of this machine's 64 GB physical memory)",
             "at most 1.95e+07 cells fit: coupled.cell_size >= 0.02 m, the smallest that "
             "divides the domain")  # fmt: skip


def test_the_memory_limit_is_this_machines(tmp_path, monkeypatch):
    from coupling.runs.coupled_driver import CoupledRun

    real = run_budget.machine_memory()
    page = os.sysconf("SC_PAGE_SIZE")
    assert 0 < real.total <= os.sysconf("SC_PHYS_PAGES") * page
    assert real.limit == pytest.approx(run_budget.MEMORY_SHARE * real.total)
    # the same mesh (1.2e6 cells, about 3.5 GB) fits a 64 GB machine and not a 2 GB one
    edits = {"domain.upper": [1.0, 1.2, 1.0], "coupled.cell_size": 0.01,
             "fluid_properties.water_level": 1.0}  # fmt: skip
    scene = load_scene(_scene(tmp_path, COUPLED, edits))
    for total, fits in ((64e9, True), (2e9, False)):
        fake = run_budget.MachineMemory(total=total, available=total, source="physical memory")
        monkeypatch.setattr(run_budget, "machine_memory", lambda fake=fake: fake)
        if fits:
            assert CoupledRun(scene, tmp_path / "out").estimate.n_cells == 1_200_000
        else:
            with pytest.raises(run_budget.SceneError, match="1.2e\\+06 fluid cells"):
                CoupledRun(scene, tmp_path / "out")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ 3. values that break steps


@pytest.mark.parametrize(
    ("edits", "parts"),
    [
        ({"gravity": [0.0, 0.0, -1e308]},  # the norm overflowed: DEM step 0
         ["gravity = [0.0, 0.0, -1e+308]", "each component must be in [-100, 100]", "z: -1e+308"]),
        ({"particles.bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 1e-300}]},  # mass 0
         ["particles.bodies[0].diameter = 1e-300", "in [1e-06, 10]"]),
        ({"domain.lower": [-1e308] * 3, "domain.upper": [1e308] * 3},  # ZeroDivisionError
         ["domain.lower = [-1e+308, -1e+308, -1e+308]", "in [-10000, 10000]"]),
        ({"time.dt": 1e-300}, ["time.dt = 1e-300", "in [1e-12, 1]"]),  # ran on for ever
        ({"time.output_interval": 1e-9}, ["time.output_interval = 1e-09", "1e+07 frames",
                                           "more than 1000000", ">= 1e-08 s"]),
        ({"run.max_speed": 1e-300}, ["run.max_speed = 1e-300", "in [0.001, 10000]"]),
        ({"material.density": 1e-300}, ["material.density = 1e-300", "in [10, 20000]"]),
    ],
)  # fmt: skip
def test_values_that_make_the_step_zero_or_the_run_endless_are_refused(
    tmp_path, capsys, edits, parts
):
    _refused(capsys, tmp_path, _scene(tmp_path, DEM, edits), *parts)


def test_a_huge_domain_with_27_bodies_is_refused_for_its_size_not_an_overlap(tmp_path, capsys):
    bodies = [{"position": [0.1 * i, 0.1 * j, 0.1 * k], "diameter": 0.04}
              for i in range(1, 4) for j in range(1, 4) for k in range(1, 4)]  # fmt: skip
    edits = {"domain.lower": [-1e308] * 3, "domain.upper": [1e308] * 3, "particles.bodies": bodies}
    scene = _scene(tmp_path, DEM, edits)
    err = _refused(capsys, tmp_path, scene, "domain.lower", "[-10000, 10000]")
    assert "overlap" not in err


@pytest.mark.parametrize(
    ("edits", "parts"),
    [
        ({"time.end": 1e6, "time.output_interval": 1.0, "time.dt": 1e-6},
         ["time.dt = 1e-06 s with time.end = 1000000.0 s", "1e+12 DEM steps",
          "more than the 1e+09 one run may take"]),
        ({"time.end": 1e6, "time.output_interval": 1.0},  # the automatic step, 2.29e-4 s
         ["time.end = 1000000.0 s with the automatic DEM step 0.0002289 s", "4.37e+09 DEM steps",
          "1e+09"]),
    ],
)  # fmt: skip
def test_the_number_of_steps_is_bounded(tmp_path, capsys, edits, parts):
    _refused(capsys, tmp_path, _scene(tmp_path, DEM, edits), *parts)


def test_a_body_starting_faster_than_max_speed_is_refused(tmp_path, capsys):
    bodies = [{"position": [0.1, 0.1, 0.05], "diameter": 0.04, "velocity": [1e308, 1e308, 0]}]
    _refused(capsys, tmp_path, _scene(tmp_path, DEM, {"particles.bodies": bodies}),
             "particles.bodies[0].velocity", "body 0 moves at", "faster than run.max_speed = 50",
             "fault at the first step")  # fmt: skip


def test_a_wall_normal_of_1e308_is_normalised_not_zeroed(tmp_path):
    walls = [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1e308]}]
    scene = load_scene(_scene(tmp_path, DEM, {"walls": walls}))
    assert scene.walls[0].normal == (0.0, 0.0, 1.0)


# ------------------------------------------------------------------ 4. request size


def test_a_billion_generated_bodies_is_refused_at_once_with_the_estimate(
    tmp_path, capsys, machine_64gb
):
    # 1 mm spheres filling a 1 m cube: 1.15e9 bodies (was 40 s and more building sets)
    edits = {"domain.upper": [1.0, 1.0, 1.0], "particles": GENERATED}
    t0 = time.monotonic()
    _refused(capsys, tmp_path, _scene(tmp_path, DEM, edits),
             "particles.diameters = [0.001]", "about 1.15e+09 bodies", "1.15e+09 spheres",
             "the run needs about 2.06 TB of memory",
             "more than the 51.2 GB (80 % of this machine's 64 GB physical memory)")  # fmt: skip
    assert time.monotonic() - t0 < 30.0


def test_one_rain_set_of_a_trillion_bodies_is_refused_on_this_machine(tmp_path, capsys):
    # 1 mm and 0.1 m classes at 1e-6 of the volume for the large one: one set holds 1e12
    # bodies (was a MemoryError); no machine has the 1.8 PB it needs
    generated = dict(GENERATED, diameters=[0.001, 0.1], volume_fractions=[0.999999, 1e-6])
    edits = {"domain.upper": [1.0, 1.0, 1.0], "particles": generated}
    _refused(capsys, tmp_path, _scene(tmp_path, DEM, edits),
             "particles.diameters = [0.001, 0.1]", "about 1e+12 bodies", "of this machine's",
             "a run may use")  # fmt: skip


def test_the_estimate_is_the_first_progress_line_of_an_accepted_run(tmp_path, capsys):
    code = main(["run", str(_scene(tmp_path, DEM)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 0, err
    first = err.splitlines()[0]
    assert first.startswith("[late] estimate: 1 bodies, 1 spheres, 44 DEM steps = 44 body-steps")
    assert "memory about 400 MB of the " in first and "of this machine's" in first


def test_the_body_count_estimate_is_the_packers(tmp_path):
    from coupling.runs.dem_driver import DemRun
    from coupling.scene.build import packing_of
    from dem.packing import RainPacker

    generated = dict(GENERATED, diameters=[0.02, 0.04], volume_fractions=[0.3, 0.7],
                     shapes=["sphere", "gravel1"],
                     packing=dict(GENERATED["packing"], region_upper=[0.3, 0.2, 0.2],
                                  bed_height=0.05))  # fmt: skip
    generated["packing"]["region_lower"] = [0.0, 0.0, 0.05]
    scene = load_scene(_scene(tmp_path, DEM, {"particles": generated}))
    run = DemRun(scene, tmp_path / "out")
    s = scene
    packer = RainPacker(packing_of(s, run.shapes), run.shapes.templates, run.material, run.dt,
                        s.domain.lower, s.domain.upper, run.walls)  # fmt: skip
    n = sum(packer.n_sets(stage) * len(packer.set_bodies()[0]) for stage in packer.stages())
    assert run.estimate.n_bodies == n and n > 100
    per_body = (1 + len(run.shapes.templates[1].sphere_radii)) / 2
    assert run.estimate.n_spheres == pytest.approx(n * per_body)


# ------------------------------------------------------------------ 6. smaller ones


@pytest.mark.parametrize(
    ("text", "parts"),
    [
        ("x = " + "[" * 5000 + "]" * 5000 + "\n", ["nested too deeply to read"]),
        ("x = " + "[" * 20 + "]" * 20 + "\n", ["x[0][0]", "more than 16 levels deep"]),
        ("[" + ".".join(["a"] * 5000) + "]\n", ["a.a.a", "more than 16 levels deep"]),
    ],
)
def test_a_deeply_nested_file_is_refused(tmp_path, capsys, text, parts):
    scene = tmp_path / "deep.toml"
    scene.write_text(text)
    _refused(capsys, tmp_path, scene, "deep.toml", *parts)


def test_case_with_two_scenes_of_one_name_runs_neither(tmp_path, capsys):
    first = _scene(tmp_path, DEM, name="a.toml")
    second = _scene(tmp_path, DEM, {"time.end": 0.02}, name="b.toml")
    root = tmp_path / "root"
    code = main(["case", str(first), str(second), "--out", str(root)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert f"{second}: name = 'late': the same as in {first}" in err
    assert not root.exists()


def test_case_checks_every_run_before_running_any(tmp_path, capsys):
    # the second scene loads but its run cannot be set up (Courant 5)
    first = _scene(tmp_path, DEM, name="a.toml")
    bodies = [{"position": [0.05, 0.05, 0.09], "diameter": 0.001, "velocity": [1.0, 0, 0]}]
    edits = {"coupled.fluid_dt": 0.05, "particles.bodies": bodies}
    second = _scene(tmp_path, COUPLED, edits, name="b.toml")
    root = tmp_path / "root"
    code = main(["case", str(first), str(second), "--out", str(root)])
    err = capsys.readouterr().err
    assert code == 2 and "Courant number" in err and "Traceback" not in err
    assert not root.exists(), "the first scene ran before the second was refused"


def test_control_characters_in_the_scene_path_survive_resume(tmp_path, capsys):
    folder = tmp_path / "sc\x01e\x7fne\nx"
    folder.mkdir()
    scene = _scene(folder, DEM, {"run.checkpoint_interval": 0.005}, name="s\x02.toml")
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out)]) == 0
    resolved = out / "scene.resolved.toml"
    text = resolved.read_text()
    assert "s\\x02.toml" in text and "\x02" not in text and "\x01" not in text
    assert scene_to_dict(load_scene(resolved)) == scene_to_dict(load_scene(scene))
    capsys.readouterr()
    code = main(["run", str(out), "--resume"])
    err = capsys.readouterr().err
    assert code == 0, err


def test_a_header_with_any_characters_is_valid_toml():
    data = {"name": "x\x01y", "v": [1.0, -0.0], "t": {"s": "a\nb\x7f"}}
    header = "path /a\x01b\x1f\x7f\r/c\udcff.toml\nsecond line\twith a tab"
    text = dumps_toml(data, header=header)
    assert tomllib.loads(text) == data
    assert "# second line\twith a tab" in text and "\\udcff" in text
    text.encode("utf-8")  # a lone surrogate from a non-UTF-8 file name is escaped

"""Fluid-only scenes: parsing and every validation error, and the three examples run end to end.

The first part needs no OpenFOAM: the example scenes load, defaults come from the case
dataclasses, the resolved scene reads back equal, each rule of :mod:`coupling.foam.scene`
raises a :class:`SceneError` naming the key, the value and what is allowed, the decomposition
split is valid, and the CLI reports bad input and a missing OpenFOAM with exit status 2 before
anything is written.

The part marked ``openfoam`` runs ``scenes/examples/foam_{dambreak,column,slope}.toml``
through :func:`coupling.runs.cli.main` (about 1 s of solver time each on 2 cores) and checks a
physical number of each: the dam-break front moves downstream while the water volume is
conserved to 1e-6 (measured 2.6e-7), the pressure drop across the porous block of the column
is Ksl U_s L / eps^2 within 3 % (measured -2.0 %, the first-order block-edge deficit of
test_validation_ergun.py at 0.005 m cells), and the still water of the slope stays at rest
(max |U| below 1e-6 m/s after 1 s; measured 2.5e-12) with a hydrostatic pressure. It also
runs the dam break on 2 MPI ranks against the serial run, stops a run with SIGTERM and
resumes it, and makes a solver fail to check its exit status and message.
"""

from __future__ import annotations

import copy
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coupling.foam.case import (
    CaseFluid,
    ColumnCase,
    CouplingSettings,
    DamBreakCase,
    Numerics,
    RunControl,
    SlopeCase,
    SolidBlock,
    incomplete_times,
    time_directories,
)
from coupling.foam.env import foam_environment
from coupling.foam.errors import FoamNotInstalledError
from coupling.foam.scene import (
    CELL_TOLERANCE,
    FoamScene,
    decomposition_split,
    foam_scene_from_dict,
    foam_scene_to_dict,
    is_foam_scene,
    load_foam_scene,
    write_resolved_foam_scene,
)
from coupling.runs import fluid_only as foam_run
from coupling.runs.cli import main
from coupling.scene.schema import RESOLVED_SCENE_NAME, SceneError
from coupling.scene.toml_write import dumps_toml

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "scenes" / "examples"
KINDS = ("dambreak", "column", "slope")

try:
    foam_environment()
    HAVE_FOAM = True
except FoamNotInstalledError:
    HAVE_FOAM = False


def needs_foam(test):
    """Mark ``test`` as an OpenFOAM test (skipped when OpenFOAM is not installed)."""
    test = pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")(test)
    return pytest.mark.openfoam(test)


def example(kind: str) -> Path:
    """Path of ``scenes/examples/foam_<kind>.toml``."""
    return EXAMPLES / f"foam_{kind}.toml"


def example_data(kind: str) -> dict:
    """The parsed TOML of an example scene (a fresh copy)."""
    import tomllib

    return tomllib.loads(example(kind).read_text())


# ------------------------------------------------------------------------ parsing (no OpenFOAM)


def test_examples_load_with_their_values():
    dam = load_foam_scene(example("dambreak"))
    assert isinstance(dam.case, DamBreakCase) and dam.kind == "dambreak"
    assert dam.solver == "interFoam" and dam.n_procs == 1
    assert dam.cell_counts == (40, 1, 25) and dam.n_cells == 1000
    assert dam.case.tank_length == pytest.approx(4 * 0.05715)
    assert dam.case.coupling.mode == "none"

    col = load_foam_scene(example("column"))
    assert isinstance(col.case, ColumnCase) and col.cell_counts == (1, 1, 100)
    assert col.case.block == SolidBlock(z_min=0.15, z_max=0.35, alpha_solid=0.4, ksl=4.0e4)
    assert col.case.coupling.mode == "static" and col.solver == "demInterFoam"
    assert col.case.inlet_velocity == 1e-3 and col.case.numerics.momentum_predictor is True

    slope = load_foam_scene(example("slope"))
    assert isinstance(slope.case, SlopeCase) and slope.cell_counts == (20, 2, 10)
    assert slope.case.sides == "cyclic" and slope.case.water_depth == 0.3
    assert slope.source_path == example("slope").absolute()


def test_missing_keys_take_the_dataclass_defaults():
    scene = foam_scene_from_dict({"name": "d", "foam_case": {"case": "slope", "cell_size": 0.5}})
    assert scene == FoamScene(name="d", description="", case=SlopeCase(cell_size=0.5))
    assert scene.cell_counts == (16, 2, 6)
    col = foam_scene_from_dict({"name": "c", "foam_case": {"case": "column", "cell_size": 0.05}})
    assert col.case == ColumnCase(cell_size=0.05)
    dam = foam_scene_from_dict(
        {"name": "b", "foam_case": {"case": "dambreak", "cell_size": 0.05715 / 20}}
    )
    assert dam.case == DamBreakCase(cell_size=0.05715 / 20)


def test_settings_tables_reach_the_dataclasses():
    data = {
        "name": "s",
        "foam_case": {
            "case": "slope",
            "cell_size": 0.5,
            "fluid": {"rho_water": 1025.0, "mu_water": 1e-3, "gravity": [0.5, 0, -9.8]},
            "run": {"solver": "interFoam", "end_time": 2, "write_interval": 0.5, "n_procs": 3},
            "numerics": {"n_correctors": 4, "c_alpha": 0.5},
            "coupling": {"mode": "none", "eps_min": 0.4},
        },
    }
    case = foam_scene_from_dict(data).case
    assert case.fluid == CaseFluid(rho_water=1025.0, mu_water=1e-3, gravity=(0.5, 0, -9.8))
    assert case.run == RunControl(solver="interFoam", end_time=2.0, write_interval=0.5, n_procs=3)
    assert case.numerics == Numerics(n_correctors=4, c_alpha=0.5)
    assert case.coupling == CouplingSettings(mode="none", eps_min=0.4)


@pytest.mark.parametrize("kind", KINDS)
def test_resolved_scene_reads_back_equal(tmp_path, kind):
    scene = load_foam_scene(example(kind))
    path = write_resolved_foam_scene(scene, tmp_path)
    assert path == tmp_path / RESOLVED_SCENE_NAME
    again = load_foam_scene(path)
    assert again == scene
    data = foam_scene_to_dict(scene)
    assert data["kind"] == "fluid" and data["foam_case"]["case"] == kind
    assert len(data["foam_case"]["run"]) == 12  # every RunControl field, defaults included


def test_resolved_scene_leaves_out_keys_that_do_not_apply(tmp_path):
    free = foam_scene_to_dict(load_foam_scene(example("slope")))["foam_case"]
    assert "top" not in free and free["water_depth"] == 0.3
    lid = foam_scene_from_dict(
        {"name": "x", "foam_case": {"case": "slope", "cell_size": 0.5, "free_surface": False}}
    )
    table = foam_scene_to_dict(lid)["foam_case"]
    assert "water_depth" not in table and table["top"] == "slip"
    assert foam_scene_from_dict(foam_scene_to_dict(lid)) == lid
    col = foam_scene_to_dict(load_foam_scene(example("column")))["foam_case"]
    assert col["inlet_velocity"] == 1e-3 and "water_depth" not in col
    assert col["block"] == {"z_min": 0.15, "z_max": 0.35, "alpha_solid": 0.4, "ksl": 4.0e4}


def _with(kind: str, path: str, value) -> dict:
    """The example ``kind`` with ``path`` (dotted; value None deletes it) changed."""
    data = copy.deepcopy(example_data(kind))
    *parents, key = path.split(".")
    table = data
    for p in parents:
        table = table.setdefault(p, {})
    if value is None:
        table.pop(key, None)
    else:
        table[key] = value
    return data


ERRORS = [
    # (kind, key path, value, substrings of the message)
    ("slope", "foam_cse", {}, ["unknown key foam_cse", "did you mean 'foam_case'"]),
    ("slope", "kind", "dem", ["kind = 'dem'", "must be one of 'fluid'"]),
    ("slope", "name", "a b", ["name = 'a b'", "[A-Za-z0-9_-]{1,64}"]),
    ("slope", "foam_case.case", "slop", ["foam_case.case", "did you mean 'slope'"]),
    ("slope", "foam_case.height", 1.0, ["unknown key foam_case.height", "for case = 'slope'"]),
    ("slope", "foam_case.cell_size", None, ["required key foam_case.cell_size is missing"]),
    ("slope", "foam_case.cell_size", 0.0, ["foam_case.cell_size = 0.0", "out of range"]),
    ("slope", "foam_case.length", -1.0, ["foam_case.length = -1.0", "in (0, 100]"]),
    ("slope", "foam_case.length", "1 m", ["foam_case.length = '1 m'", "must be a number"]),
    ("slope", "foam_case.water_depth", 0.6, ["foam_case.water_depth = 0.6", "in [0, 0.5]"]),
    ("slope", "foam_case.cell_size", 0.03, ["foam_case.length", "33.3333 cells", "0.030303 (33"]),
    ("slope", "foam_case.water_depth", 0.32, ["foam_case.water_depth = 0.32", "6.4 cells"]),
    ("slope", "foam_case.top", "wall", ["foam_case.top", "does not apply", "atmosphere"]),
    ("slope", "foam_case.sides", "periodic", ["foam_case.sides", "'cyclic'"]),
    ("slope", "foam_case.free_surface", "yes", ["free_surface = 'yes'", "true or false"]),
    ("slope", "foam_case.run.max_co", 0, ["foam_case.run.max_co = 0", "in (0, 10]"]),
    ("slope", "foam_case.run.end_tme", 1.0, ["foam_case.run.end_tme", "'end_time'"]),
    ("slope", "foam_case.run.end_time", 1.25, ["run.end_time = 1.25", "write_interval = 0.5"]),
    ("slope", "foam_case.run.delta_t", 2.0, ["run.delta_t = 2.0", "must be <= run.end_time"]),
    ("slope", "foam_case.run.write_interval", 2.0, ["write_interval = 2.0", "<= run.end_time"]),
    ("slope", "foam_case.run.solver", "simpleFoam", ["run.solver", "'interFoam'"]),
    ("slope", "foam_case.run.n_procs", 0, ["run.n_procs = 0", "in [1, 4096]"]),
    ("slope", "foam_case.run.n_procs", 401, ["run.n_procs = 401", "20 x 2 x 10"]),
    ("slope", "foam_case.fluid.gravity", [0, 0, -200], ["fluid.gravity", "[-100, 100]"]),
    ("slope", "foam_case.fluid.rho_water", 0, ["fluid.rho_water = 0", "in (0, 100000]"]),
    ("slope", "foam_case.coupling.mode", "exchange", ["coupling.mode = 'exchange'", "'static'"]),
    ("slope", "foam_case.coupling.resolved", True, ["coupling.resolved", 'mode = "static"']),
    ("slope", "foam_case.coupling.exchange_dir", "x", ["coupling.exchange_dir", "coupled DEM"]),
    ("slope", "foam_case.numerics.n_correctors", 0, ["numerics.n_correctors = 0", "[1, 100]"]),
    ("dambreak", "foam_case.coupling.mode", "static", ["coupling.mode", "demInterFoam"]),
    ("dambreak", "foam_case.height_ratio", 2.05, ["height_ratio = 2.05", "column height"]),
    ("dambreak", "foam_case.tank_height_ratio", 1.5, ["tank_height_ratio = 1.5", "in [2, 100]"]),
    ("dambreak", "foam_case.tank_length_ratio", 1.0, ["tank_length_ratio = 1.0", "(1, 100]"]),
    ("dambreak", "foam_case.cell_size", 0.06, ["foam_case.cell_size = 0.06", "(0, 0.05715]"]),
    ("dambreak", "foam_case.block", {}, ["unknown key foam_case.block", "'dambreak'"]),
    ("column", "foam_case.top", "wall", ["foam_case.bottom = 'inlet'", "needs top"]),
    ("column", "foam_case.top", "atmosphere", ["foam_case.top", "needs free_surface = true"]),
    ("column", "foam_case.water_depth", 0.3, ["foam_case.water_depth", "needs free_surface"]),
    ("column", "foam_case.bottom", "wall", ["foam_case.inlet_velocity", "needs bottom"]),
    ("column", "foam_case.coupling.mode", "none", ["foam_case.block", 'mode = "static"']),
    ("column", "foam_case.block.z_max", 0.15, ["block.z_max = 0.15", "> block.z_min"]),
    ("column", "foam_case.block.z_min", 0.152, ["block.z_min = 0.152", "30.4 cells"]),
    ("column", "foam_case.block.alpha_solid", 0.75, ["block.alpha_solid = 0.75", "[0, 0.7]"]),
    ("column", "foam_case.block.ksl", None, ["required key foam_case.block.ksl"]),
    ("column", "foam_case.run.write_interval", 0.125, ["run.write_interval = 0.125", "12.5"]),
]


@pytest.mark.parametrize(("kind", "path", "value", "parts"), ERRORS, ids=lambda v: str(v)[:30])
def test_each_rule_names_key_value_and_range(tmp_path, kind, path, value, parts):
    scene = tmp_path / "bad.toml"
    scene.write_text(dumps_toml(_with(kind, path, value)))
    with pytest.raises(SceneError) as info:
        load_foam_scene(scene)
    message = str(info.value)
    assert message.startswith(f"{scene}: "), message
    for part in parts:
        assert part in message, f"{part!r} not in: {message}"


def test_too_many_cells_is_reported_from_the_dataclass():
    data = {
        "name": "x",
        "foam_case": {"case": "slope", "cell_size": 0.01, "length": 100.0, "width": 2.0},
    }
    with pytest.raises(SceneError, match=r"foam_case: SlopeCase: 10000 x 200 x 300 = 6"):
        foam_scene_from_dict(data, "big.toml")


def test_whole_cells_tolerance_is_relative():
    base = {"name": "x", "foam_case": {"case": "slope", "length": 1.0, "cell_size": 0.1}}
    ok = copy.deepcopy(base)
    ok["foam_case"]["length"] = 1.0 * (1 + 0.5 * CELL_TOLERANCE)
    assert foam_scene_from_dict(ok).cell_counts[0] == 10
    bad = copy.deepcopy(base)
    bad["foam_case"]["length"] = 1.0 * (1 + 3 * CELL_TOLERANCE)
    with pytest.raises(SceneError, match="whole number of cells"):
        foam_scene_from_dict(bad)


def test_syntax_error_keeps_line_and_column(tmp_path):
    scene = tmp_path / "broken.toml"
    scene.write_text('name = "x"\n[foam_case]\ncase = "slope\n')
    with pytest.raises(SceneError, match=r"TOML syntax error: .*line 3"):
        load_foam_scene(scene)


def test_dem_scene_gets_pointed_at_gravelfoam_run():
    with pytest.raises(SceneError) as info:
        load_foam_scene(EXAMPLES / "minimal_generated.toml")
    message = str(info.value)
    assert "required table [foam_case] is missing" in message and "gravelfoam run" in message


def test_is_foam_scene(tmp_path):
    assert all(is_foam_scene(example(k)) for k in KINDS)
    assert not is_foam_scene(EXAMPLES / "minimal_generated.toml")
    assert not is_foam_scene(tmp_path / "missing.toml")
    garbage = tmp_path / "garbage.toml"
    garbage.write_text("= nonsense [")
    assert not is_foam_scene(garbage)
    marker_only = tmp_path / "marker.toml"
    marker_only.write_text('kind = "fluid"\nname = "m"\n')
    assert is_foam_scene(marker_only)


@pytest.mark.parametrize(
    ("n", "cells", "split"),
    [
        (1, (40, 1, 25), (1, 1, 1)),
        (2, (40, 1, 25), (2, 1, 1)),
        (4, (40, 1, 25), (2, 1, 2)),
        (6, (100, 1, 1), (6, 1, 1)),
        (8, (16, 16, 16), (2, 2, 2)),
        (3, (1, 1, 2), None),
        (7, (6, 6, 6), None),
    ],
)
def test_decomposition_split_examples(n, cells, split):
    assert decomposition_split(n, cells) == split


def test_decomposition_split_is_valid_and_never_splits_one_cell():
    rng = random.Random(1912)
    for _ in range(500):
        cells = tuple(rng.choice([1, 1, 2, 3, 5, 8, 13, 40, 100]) for _ in range(3))
        n = rng.randint(1, 64)
        split = decomposition_split(n, cells)
        if split is None:
            continue
        assert split[0] * split[1] * split[2] == n
        assert all(1 <= s <= c for s, c in zip(split, cells, strict=True)), (n, cells, split)
    assert decomposition_split(2 * 3 * 5, (2, 3, 5)) == (2, 3, 5)


# ---------------------------------------------------------------------- CLI (no OpenFOAM)


def test_cli_bad_fluid_scene_exits_2_and_writes_nothing(tmp_path, capsys):
    scene = tmp_path / "bad.toml"
    scene.write_text(dumps_toml(_with("slope", "foam_case.run.max_co", -1)))
    out = tmp_path / "out"
    for command in ("foam", "run"):  # `run` hands a fluid-only scene to the same code
        assert main([command, str(scene), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "gravelfoam: error:" in err and "foam_case.run.max_co = -1" in err
    assert not out.exists()


def test_cli_foam_with_a_dem_scene_exits_2(tmp_path, capsys):
    code = main(["foam", str(EXAMPLES / "minimal_generated.toml"), "--out", str(tmp_path / "o")])
    assert code == 2
    assert "gravelfoam run" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_missing_solver_says_what_installs_it(tmp_path, capsys, monkeypatch):
    """With an OpenFOAM environment whose PATH holds nothing, no application is found."""
    empty = tmp_path / "empty_bin"
    empty.mkdir()
    monkeypatch.setattr(foam_run, "foam_environment", lambda: {"PATH": str(empty)})
    out = tmp_path / "out"
    assert main(["foam", str(example("slope")), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "'blockMesh' not found" in err and "make openfoam" in err
    assert not out.exists()


# ------------------------------------------------------------------- end to end (OpenFOAM)


def _needs_dem_solver(request) -> None:
    """Build (or find) demInterFoam through the session fixture; skips when it cannot."""
    request.getfixturevalue("dem_solver")


def _fields(case_dir: Path, name: str, n_cells: int) -> list[tuple[float, np.ndarray]]:
    """(time, internal field) of every written time after 0."""
    from coupling.foam.fields import read_internal_field

    return [
        (t, read_internal_field(folder / name, n_cells))
        for t, folder in time_directories(case_dir)
        if t > 0
    ]


def _marker(out: Path) -> dict:
    return json.loads((out / "gravelfoam-run.json").read_text())


def _dambreak_front_and_volume(case_dir: Path, a: float):
    """(times, front Z = x / a on the floor, water volume m^3) at every written time."""
    from coupling.foam.fields import read_internal_field, read_poly_mesh

    mesh = read_poly_mesh(case_dir)
    centres, volumes = mesh.cell_centres(), mesh.cell_volumes()
    floor = np.flatnonzero(np.isclose(centres[:, 2], centres[:, 2].min()))
    dx = np.diff(np.sort(centres[floor, 0]))[0]
    times, fronts, water = [], [], []
    for t, folder in time_directories(case_dir):
        alpha = read_internal_field(folder / "alpha.water", mesh.n_cells)
        wet = floor[alpha[floor] > 0.5]
        times.append(t)
        fronts.append((centres[wet, 0].max() + 0.5 * dx) / a)
        water.append(float((alpha * volumes).sum()))
    return np.array(times), np.array(fronts), np.array(water)


@needs_foam
def test_dambreak_example_front_moves_and_volume_is_conserved(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["foam", str(example("dambreak")), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    case_dir = out / "fluid"
    assert f"fluid case: {case_dir}" in captured.out
    assert "[foam_dambreak] interFoam done: t = 0.1 s" in captured.err
    marker = _marker(out)
    assert marker["status"] == "finished" and marker["solver"] == "interFoam"
    assert marker["n_cells"] == 1000 and marker["n_time_steps"] > 50
    assert load_foam_scene(out / RESOLVED_SCENE_NAME) == load_foam_scene(example("dambreak"))
    for log in ("log.blockMesh", "log.setFields", "log.interFoam"):
        assert (case_dir / log).is_file()

    times, front, water = _dambreak_front_and_volume(case_dir, 0.05715)
    assert times.tolist() == pytest.approx([0.0, 0.02, 0.04, 0.06, 0.08, 0.1])
    assert front[0] == pytest.approx(1.0)  # the column's right face, x = a
    assert np.all(np.diff(front) >= 0.0) and front[-1] >= 2.0  # measured 2.4 at T = 1.85
    assert np.abs(water / water[0] - 1.0).max() < 1e-6  # measured 2.6e-7
    # The water column a x 2a (one cell thick) is what setFields filled.
    assert water[0] == pytest.approx(0.05715 * 2 * 0.05715 * 0.005715, rel=1e-9)


@needs_foam
def test_dambreak_on_two_ranks_matches_serial(tmp_path, capsys):
    serial_scene = tmp_path / "serial.toml"
    parallel_scene = tmp_path / "parallel.toml"
    serial_scene.write_text(dumps_toml(_with("dambreak", "foam_case.run.end_time", 0.04)))
    data = _with("dambreak", "foam_case.run.end_time", 0.04)
    data["foam_case"]["run"]["n_procs"] = 2
    parallel_scene.write_text(dumps_toml(data))
    assert main(["foam", str(serial_scene), "--out", str(tmp_path / "s")]) == 0
    assert main(["foam", str(parallel_scene), "--out", str(tmp_path / "p")]) == 0
    capsys.readouterr()
    par = tmp_path / "p" / "fluid"
    assert (par / "processor1").is_dir() and (par / "log.reconstructPar").is_file()
    assert "numberOfSubdomains 2;" in (par / "system" / "decomposeParDict").read_text()
    ts, fs, ws = _dambreak_front_and_volume(tmp_path / "s" / "fluid", 0.05715)
    tp, fp, wp = _dambreak_front_and_volume(par, 0.05715)
    assert tp.tolist() == pytest.approx(ts.tolist())
    np.testing.assert_allclose(fp, fs, atol=0.1 + 1e-9)  # within one cell (a/10)
    np.testing.assert_allclose(wp, ws, rtol=1e-6)


@needs_foam
def test_column_example_pressure_drop_is_darcy(tmp_path, capsys, request):
    from coupling.foam.fields import read_internal_field, read_poly_mesh

    _needs_dem_solver(request)
    out = tmp_path / "run"
    assert main(["foam", str(example("column")), "--out", str(out)]) == 0
    capsys.readouterr()
    case_dir = out / "fluid"
    assert "Coupling: mode static," in (case_dir / "log.demInterFoam").read_text()
    mesh = read_poly_mesh(case_dir)
    z = mesh.cell_centres()[:, 2]
    (t_half, p_half), (t_end, p_end) = _fields(case_dir, "p_rgh", mesh.n_cells)
    assert (t_half, t_end) == (0.5, 1.0)

    def drop(p):
        return float(p[z < 0.15].mean() - p[z > 0.35].mean())

    eps, u_s, ksl, length = 0.6, 1e-3, 4.0e4, 0.2
    expected = ksl * u_s * length / eps**2  # 22.2 Pa
    assert drop(p_end) == pytest.approx(expected, rel=0.03)  # measured -2.0 %
    assert drop(p_half) == pytest.approx(drop(p_end), rel=1e-3)  # steady
    alpha_solid = read_internal_field(case_dir / "0" / "alphaSolid", mesh.n_cells)
    inside = (z > 0.15) & (z < 0.35)
    assert np.all(alpha_solid[inside] == 0.4) and np.all(alpha_solid[~inside] == 0.0)


@needs_foam
def test_slope_example_still_water_stays_at_rest(tmp_path, capsys, request):
    """Run through ``gravelfoam run``, which hands the fluid-only scene to the same code."""
    from coupling.foam.fields import read_poly_mesh

    _needs_dem_solver(request)
    out = tmp_path / "run"
    assert main(["run", str(example("slope")), "--out", str(out)]) == 0
    capsys.readouterr()
    case_dir = out / "fluid"
    mesh = read_poly_mesh(case_dir)
    z = mesh.cell_centres()[:, 2]
    assert mesh.n_cells == 400
    speeds = _fields(case_dir, "U", mesh.n_cells)
    alphas = _fields(case_dir, "alpha.water", mesh.n_cells)
    pressures = _fields(case_dir, "p", mesh.n_cells)
    assert [t for t, _ in speeds] == [0.5, 1.0]
    u_max = max(float(np.linalg.norm(u, axis=1).max()) for _, u in speeds)
    assert u_max < 1e-6  # m/s; measured 2.5e-12
    for (_, alpha), (_, p) in zip(alphas, pressures, strict=True):
        water = alpha > 0.5
        assert water.sum() == 20 * 2 * 6  # 0.3 m of water on 0.05 m cells
        hydro = 1000.0 * 9.81 * (0.3 - z[water])
        assert np.abs(p[water] - hydro).max() < 1e-6  # Pa; measured 9e-13


def _processes_with(text: str) -> list[int]:
    """Pids of live processes whose command line contains ``text``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            pids.append(int(entry.name))
    return pids


@needs_foam
def test_sigterm_stops_the_solver_and_resume_finishes(tmp_path, capsys, request):
    _needs_dem_solver(request)
    scene = tmp_path / "long_slope.toml"
    scene.write_text(dumps_toml(_with("slope", "foam_case.run.end_time", 6.0)))
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "coupling.runs.cli", "foam", str(scene), "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    deadline = time.monotonic() + 120
    while not (out / "fluid" / "0.5").is_dir() and proc.poll() is None:
        assert time.monotonic() < deadline, "the solver wrote nothing within 120 s"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    err = err.decode()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted" in err and "--resume" in err
    assert _marker(out)["status"] == "interrupted"
    assert _processes_with(str(out)) == [], "the solver outlived the command"
    assert incomplete_times(out / "fluid") == []  # a folder cut short by the stop is set aside
    newest = time_directories(out / "fluid")[-1]
    assert 0.5 <= newest[0] < 6.0
    # the solver killed while it wrote its newest folder (as a SIGKILL could leave it): a
    # field cut short, another missing; resume continues from the folder before
    (newest[1] / "p_rgh").write_bytes((newest[1] / "p_rgh").read_bytes()[:100])
    (newest[1] / "U").unlink()
    last = time_directories(out / "fluid")[-2][0]
    written = len(time_directories(out / "fluid")) - 1  # after the initial folder

    assert main(["foam", str(scene), "--out", str(out)]) == 2  # neither --resume nor overwrite
    assert "--resume" in capsys.readouterr().err
    assert main(["foam", str(scene), "--out", str(out), "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"time folder {newest[1].name} was not completely written" in err
    assert "p_rgh (cut short)" in err
    if written > 1:  # a missing file is seen against the folder before it (the first
        assert "U (missing)" in err  # written one has none to compare with)
    assert (out / "fluid" / f"{newest[1].name}.incomplete").is_dir()
    assert time_directories(out / "fluid")[-1][0] == pytest.approx(6.0)
    assert _marker(out)["status"] == "finished"
    log = (out / "fluid" / "log.demInterFoam").read_text()
    first_time = float(log.split("\nTime = ", 1)[1].split()[0])
    assert first_time > last  # the resumed solver started from the latest written time


@needs_foam
def test_resume_refuses_another_scene_and_a_failing_solver_exits_1(tmp_path, capsys, request):
    _needs_dem_solver(request)
    out = tmp_path / "run"
    assert main(["foam", str(example("slope")), "--out", str(out)]) == 0
    other = tmp_path / "other.toml"
    other.write_text(dumps_toml(_with("slope", "foam_case.fluid.rho_water", 1025.0)))
    assert main(["foam", str(other), "--out", str(out), "--resume"]) == 2
    assert "made from another scene" in capsys.readouterr().err
    # Break the case (an unclosed dictionary in fvSolution), then continue it.
    fv = out / "fluid" / "system" / "fvSolution"
    fv.write_text(fv.read_text() + "\nbroken\n{\n")
    assert main(["foam", str(example("slope")), "--out", str(out), "--resume"]) == 1
    err = capsys.readouterr().err
    assert "gravelfoam: error: demInterFoam: exited with status 1" in err
    assert "--- last lines of log.demInterFoam ---" in err and "fvSolution" in err
    assert _marker(out)["status"] == "failed"


def test_incomplete_time_folders_are_found_and_set_aside(tmp_path):
    """A written time folder is complete when every file ends with OpenFOAM's end divider and
    it holds the files of the previous complete one; the initial folder is not judged."""
    from coupling.foam.case import END_DIVIDER, set_aside_incomplete_times

    def folder(name, files):
        d = tmp_path / name
        for rel, ok in files.items():
            (d / rel).parent.mkdir(parents=True, exist_ok=True)
            (d / rel).write_bytes(b"FoamFile {}\n(1 2 3)\n" + (END_DIVIDER + b"\n" if ok else b""))

    folder("0", {"U": False, "Ksl": False})  # the initial fields: not judged
    folder("0.5", {"U": True, "p": True, "uniform/time": True})
    folder("1", {"U": True, "p": False})  # p cut short, uniform/time missing
    folder("1.5", {"U": True, "p": True, "uniform/time": True})
    assert [(f.name, why) for f, why in incomplete_times(tmp_path)] == [
        ("1", ["p (cut short)", "uniform/time (missing)"])
    ]
    lines = set_aside_incomplete_times(tmp_path)
    assert lines == [
        "time folder 1 was not completely written (p (cut short), uniform/time (missing))"
    ]
    assert [t for t, _ in time_directories(tmp_path)] == [0.0, 0.5, 1.5]
    assert (tmp_path / "1.incomplete" / "p").is_file()
    assert incomplete_times(tmp_path) == []

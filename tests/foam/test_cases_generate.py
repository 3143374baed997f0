"""Case generation: the caseParameters writer, parameter range checks, template consistency,
generated meshes and fields (blockMesh + setFields), and the solver cost on the slope case.

The tests without OpenFOAM check the writer and the dataclasses against exact expected text
and values; those marked ``openfoam`` generate real cases and check patch types, cell counts
and the set volumes against closed-form values.

``python tests/foam/test_cases_generate.py`` prints the solver cost per cell and time step on
the slope case at two grid sizes (see :func:`coupling.foam.solver_cost.measure_solver_cost`).
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coupling.foam import case as foam_case
from coupling.foam.case import (
    CASE_KINDS,
    CASE_PARAMETERS,
    TEMPLATE_ROOT,
    CaseParameterError,
    ColumnCase,
    CouplingSettings,
    DamBreakCase,
    FoamString,
    RunControl,
    SlopeCase,
    SolidBlock,
    case_parameters_text,
    case_path,
    format_value,
    generate_case,
    time_directories,
)
from coupling.foam.env import foam_environment
from coupling.foam.errors import FoamNotInstalledError
from coupling.foam.solver_cost import measure_solver_cost

try:
    foam_environment()
    HAVE_FOAM = True
except FoamNotInstalledError:
    HAVE_FOAM = False


# ------------------------------------------------------------------------------------ writer


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, "true"),
        (False, "false"),
        (3, "3"),
        (np.int64(7), "7"),
        (0.01, "0.01"),
        (1e-06, "1e-06"),
        (np.float64(2.5), "2.5"),
        ("interFoam", "interFoam"),
        ((0, 0, -9.81), "(0 0 -9.81)"),
        ([1.5, 2, 3e-3], "(1.5 2 0.003)"),
        (FoamString("exchange/run_1"), '"exchange/run_1"'),
        (FoamString("/dev/shm/gf"), '"/dev/shm/gf"'),
    ],
)
def test_format_value(value, text):
    """Each supported type is written as the exact OpenFOAM token."""
    assert format_value("x", value) == text


@pytest.mark.parametrize(
    "value",
    [
        float("nan"),
        float("inf"),
        "two words",
        "a;b",
        "$var",
        "x}",
        (1, 2),
        (1, 2, "3"),
        (1, 2, True),
    ],
)
def test_format_value_rejects_malformed(value):
    """Non-finite numbers, words that would break the syntax and bad vectors are refused."""
    with pytest.raises(ValueError):
        format_value("x", value)


@pytest.mark.parametrize("text", ["../up", "a/../../b", 'quo"te', "sp ace", "semi;colon"])
def test_foam_string_rejects_escapes(text):
    """Quoted strings allow no '..' component and no syntax characters."""
    with pytest.raises(ValueError):
        format_value("exchangeDir", FoamString(text))


def test_format_value_rejects_other_types():
    """Dictionaries and None have no caseParameters form."""
    for value in ({"a": 1}, None):
        with pytest.raises(TypeError):
            format_value("x", value)


def test_case_parameters_text_is_sorted_flat_dictionary():
    """The file is a FoamFile header plus one sorted 'name value;' line per entry."""
    text = case_parameters_text({"zeta": 1, "alpha": (1, 2, 3), "mid": "word"})
    body = [ln for ln in text.splitlines() if ln.endswith(";") and not ln.startswith(" ")]
    assert body == [
        "alpha                   (1 2 3);",
        "mid                     word;",
        "zeta                    1;",
    ]
    assert "object      caseParameters;" in text


@pytest.mark.parametrize("name", ["value", "type", "dimensions", "referenceLevel", "1abc", "a-b"])
def test_case_parameters_text_rejects_reserved_and_invalid_names(name):
    """Names that are OpenFOAM keywords of the templates, or not identifiers, are refused."""
    with pytest.raises(ValueError):
        case_parameters_text({name: 1})


# ------------------------------------------------------------------------------ range checks


@pytest.mark.parametrize(
    ("factory", "pattern"),
    [
        (lambda: SlopeCase(water_depth=3.5), r"SlopeCase\.water_depth = 3\.5 .*\[0, 3\]"),
        (lambda: SlopeCase(cell_size=0.0), r"SlopeCase\.cell_size = 0\.0 .*\(0, 3\]"),
        (lambda: SlopeCase(length=-1.0), r"SlopeCase\.length"),
        (lambda: SlopeCase(sides="periodic"), r"SlopeCase\.sides = 'periodic' must be one of"),
        (lambda: SlopeCase(width=True), r"SlopeCase\.width must be a number"),
        (lambda: SlopeCase(cell_size=1e-4), r"cells exceeds"),
        (lambda: ColumnCase(bottom="inlet", top="wall"), r"ColumnCase\.bottom = 'inlet' needs"),
        (lambda: ColumnCase(top="atmosphere"), r"needs free_surface = True"),
        (
            lambda: ColumnCase(block=SolidBlock(0.1, 0.2, 0.8, 0.0)),
            r"ColumnCase\.block\.alpha_solid = 0\.8 .*\[0, 0\.7\]",
        ),
        (lambda: ColumnCase(block=SolidBlock(0.1, 0.9, 0.4, 0.0)), r"block\.z_max = 0\.9"),
        (lambda: SolidBlock(0.2, 0.1, 0.4, 0.0), r"SolidBlock\.z_max = 0\.1"),
        (lambda: DamBreakCase(tank_height_ratio=1.5), r"tank_height_ratio = 1\.5 .*\[2, 100\]"),
        (lambda: RunControl(solver="icoFoam"), r"RunControl\.solver = 'icoFoam'"),
        (lambda: RunControl(n_procs=0), r"RunControl\.n_procs = 0 must be an integer in"),
        (lambda: CouplingSettings(mode="coupled"), r"CouplingSettings\.mode = 'coupled'"),
        (lambda: CouplingSettings(resolved=True), r"resolved = True needs mode"),
        (lambda: CouplingSettings(exchange_dir="../x"), r"exchange_dir"),
    ],
)
def test_parameters_out_of_range_name_parameter_and_range(factory, pattern):
    """Every violation raises CaseParameterError naming the parameter and its allowed range."""
    with pytest.raises(CaseParameterError, match=pattern):
        factory()


def test_paper_channel_cell_counts():
    """The paper's channel (8 m x 1 m x 3 m at 0.01 m) has 800 x 100 x 300 = 2.4e7 cells."""
    case = SlopeCase()
    assert case.cell_counts() == (800, 100, 300)
    assert SlopeCase(sides="empty").cell_counts() == (800, 1, 300)
    params = case.case_parameters()
    assert (params["xMax"], params["yMin"], params["yMax"], params["zMax"]) == (8.0, -0.5, 0.5, 3.0)
    assert params["topName"] == "atmosphere" and params["topType"] == "patch"
    assert params["nuWater"] == pytest.approx(8.9e-7)


def test_lid_and_side_words():
    """Without a free surface the top is a wall or a symmetryPlane; slip sides likewise."""
    wall = SlopeCase(free_surface=False, top="wall").case_parameters()
    slip = SlopeCase(free_surface=False, top="slip", sides="slip").case_parameters()
    assert (wall["topName"], wall["topType"]) == ("top", "wall")
    assert (slip["topName"], slip["topType"], slip["sideType"]) == ("top", "symmetryPlane",
                                                                    "symmetryPlane")  # fmt: skip
    column = ColumnCase(bottom="inlet", top="outlet", inlet_velocity=0.2).case_parameters()
    assert (column["bottomName"], column["topName"]) == ("inlet", "outlet")
    assert column["inletVelocity"] == column["initialVelocity"] == (0.0, 0.0, 0.2)


# -------------------------------------------------------------------- template consistency

_VARIABLE = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
_KEYWORD = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s", re.MULTILINE)
_SELF_ASSIGNMENT = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s+\$\1\s*;", re.MULTILINE)
#: $references to entries defined inside the template files themselves.
_SELF_REFERENCES = {"FOAM_CASE", "internalField", "p_rgh"}


def _template_files(kind: str) -> list[Path]:
    """Return the files of the common and the kind's template folders."""
    return [
        path
        for folder in (TEMPLATE_ROOT / "common", TEMPLATE_ROOT / kind)
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    ]


def _strip_comments(text: str) -> str:
    """Remove // line and /* block */ comments."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.DOTALL)
    return re.sub(r"//[^\n]*", "", text)


@pytest.mark.parametrize(
    "case",
    [
        SlopeCase(),
        SlopeCase(free_surface=False, sides="cyclic"),
        ColumnCase(),
        ColumnCase(bottom="inlet", top="outlet", block=SolidBlock(0.1, 0.2, 0.5, 1e4)),
        DamBreakCase(),
    ],
    ids=lambda c: type(c).__name__,
)
def test_templates_use_only_defined_parameters(case):
    """Every $name in the templates is a caseParameters entry, and no entry is a keyword."""
    params = case.case_parameters()
    used, keywords = set(), set()
    for path in _template_files(case.kind):
        text = _strip_comments(path.read_text())
        assert '#include "$FOAM_CASE/system/caseParameters"' in text, path
        used |= set(_VARIABLE.findall(text))
        # 'name $name;' re-states a parameter under its own name (couplingProperties): fine
        keywords |= set(_KEYWORD.findall(_SELF_ASSIGNMENT.sub("", text)))
    missing = used - set(params) - _SELF_REFERENCES
    assert not missing, f"{case.kind}: templates use undefined parameters {sorted(missing)}"
    assert not (set(params) & keywords), sorted(set(params) & keywords)
    assert not (set(params) & foam_case.RESERVED_NAMES)


def test_templates_contain_no_literal_numbers_outside_structure():
    """Physics, geometry and numerics numbers live in caseParameters.

    Templates hold only structural tokens: FoamFile version 2.0, dimension exponents, zero
    initial values, unit grading and relaxation, and the block's vertex labels.
    """
    allowed = {"0", "1", "2.0", "-1", "-2", "-3", "2"}
    for kind in CASE_KINDS:
        for path in _template_files(kind):
            text = _strip_comments(path.read_text())
            # vertex labels of the block and its faces are topology, not numbers
            text = re.sub(r"hex\s*\([^)]*\)", "", text)
            text = re.sub(r"faces\s*\(.*?\);", "", text, flags=re.DOTALL)
            numbers = set(re.findall(r"(?<![\w$.])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w.])", text))
            assert numbers <= allowed, f"{path}: literal numbers {sorted(numbers - allowed)}"


# ------------------------------------------------------------------------------ case paths


@pytest.mark.parametrize("name", ["../escape", "a/b", ".hidden", "", "-x", "/abs", "a b"])
def test_case_path_refuses_names_that_escape(tmp_path, name):
    """Only one plain path component is accepted as a case name."""
    with pytest.raises(ValueError):
        case_path(tmp_path, name)


def test_case_path_refuses_symlink_out_of_parent(tmp_path):
    """A name that is a symbolic link to a folder elsewhere is refused."""
    outside = tmp_path / "outside"
    outside.mkdir()
    parent = tmp_path / "parent"
    parent.mkdir()
    (parent / "link").symlink_to(outside)
    with pytest.raises(ValueError, match="escapes"):
        case_path(parent, "link")


def test_generate_without_mesh_writes_parameters_and_copies_verbatim(tmp_path):
    """mesh=False: templates copied byte for byte, caseParameters written, 0.orig kept."""
    case = ColumnCase(block=SolidBlock(0.1, 0.2, 0.4, 123.0))
    path = generate_case(case, tmp_path, "col", mesh=False)
    for kind_dir in (TEMPLATE_ROOT / "common", TEMPLATE_ROOT / "column"):
        for src in kind_dir.rglob("*"):
            if src.is_file():
                assert (path / src.relative_to(kind_dir)).read_bytes() == src.read_bytes()
    text = (path / CASE_PARAMETERS).read_text()
    assert "solidKsl                123.0;" in text
    assert (path / "0.orig" / "U").read_bytes() == (path / "0" / "U").read_bytes()
    assert (path / "case.foam").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["col"]


def test_generate_refuses_existing_and_foreign_folders(tmp_path):
    """An existing case needs overwrite=True; a folder that is not a generated case is kept."""
    generate_case(DamBreakCase(), tmp_path, "dam", mesh=False)
    with pytest.raises(FileExistsError):
        generate_case(DamBreakCase(), tmp_path, "dam", mesh=False)
    new = DamBreakCase(column_width=0.1, cell_size=0.01)
    generate_case(new, tmp_path, "dam", mesh=False, overwrite=True)
    assert "xMax                    0.5;" in (tmp_path / "dam" / CASE_PARAMETERS).read_text()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    with pytest.raises(FileExistsError, match="not a generated case"):
        generate_case(new, tmp_path, "mine", mesh=False, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "keep"


def test_failed_generation_leaves_nothing(tmp_path, monkeypatch):
    """If blockMesh fails, neither the case nor its temporary folder remains."""
    import coupling.foam.runner

    def failing_run_app(app, case_dir, args=(), **kwargs):
        raise RuntimeError(f"{app} failed")

    monkeypatch.setattr(coupling.foam.runner, "run_app", failing_run_app)
    with pytest.raises(RuntimeError, match="blockMesh failed"):
        generate_case(SlopeCase(cell_size=0.5), tmp_path, "slope")
    assert list(tmp_path.iterdir()) == []


def test_time_directories_sorted_numeric(tmp_path):
    """Time folders are found and sorted by value; other folders are ignored."""
    for name in ("0", "0.5", "10", "2", "0.orig", "constant"):
        (tmp_path / name).mkdir()
    assert [t for t, _ in time_directories(tmp_path)] == [0.0, 0.5, 2.0, 10.0]


# ----------------------------------------------------------------- generated OpenFOAM cases


def _boundary(path: Path) -> dict[str, dict[str, str]]:
    from coupling.foam.fields import read_boundary

    return read_boundary(path / "constant" / "polyMesh" / "boundary")


@pytest.mark.openfoam
@pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")
@pytest.mark.parametrize("sides", ["wall", "cyclic", "empty", "slip"])
def test_slope_mesh_patches_and_water_volume(tmp_path, sides):
    """Slope channel 0.8 x 0.2 x 0.3 m at 0.05 m: patches by option, water = L W h."""
    from coupling.foam.fields import read_internal_field, read_poly_mesh

    case = SlopeCase(length=0.8, width=0.2, depth=0.3, water_depth=0.2, cell_size=0.05,
                     sides=sides)  # fmt: skip
    path = generate_case(case, tmp_path, "slope")
    patches = _boundary(path)
    expected_side = {"slip": "symmetryPlane"}.get(sides, sides)
    assert {name: p["type"] for name, p in patches.items()} == {
        "floor": "wall",
        "ends": "wall",
        "front": expected_side,
        "back": expected_side,
        "atmosphere": "patch",
    }
    mesh = read_poly_mesh(path)
    nx, ny, nz = case.cell_counts()
    assert mesh.n_cells == nx * ny * nz == 16 * (1 if sides == "empty" else 4) * 6
    alpha = read_internal_field(path / "0" / "alpha.water", mesh.n_cells)
    volumes = mesh.cell_volumes()
    assert np.sum(alpha * volumes) == pytest.approx(0.8 * 0.2 * 0.2, rel=1e-12)
    assert np.sum(volumes) == pytest.approx(0.8 * 0.2 * 0.3, rel=1e-12)


@pytest.mark.openfoam
@pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")
def test_column_block_fields_and_patches(tmp_path):
    """Column with inlet/outlet and a porous block: alphaSolid, Ksl set only in the block."""
    from coupling.foam.fields import read_internal_field, read_poly_mesh

    block = SolidBlock(z_min=0.1, z_max=0.3, alpha_solid=0.4, ksl=2.5e4)
    case = ColumnCase(width_x=0.1, width_y=0.05, height=0.5, cell_size=0.025, bottom="inlet",
                      top="outlet", inlet_velocity=0.01, block=block)  # fmt: skip
    path = generate_case(case, tmp_path, "column")
    types = {name: p["type"] for name, p in _boundary(path).items()}
    assert types == {"inlet": "patch", "outlet": "patch", "left": "wall", "right": "wall",
                     "front": "wall", "back": "wall"}  # fmt: skip
    mesh = read_poly_mesh(path)
    volumes = mesh.cell_volumes()
    alpha_solid = read_internal_field(path / "0" / "alphaSolid", mesh.n_cells)
    ksl = read_internal_field(path / "0" / "Ksl", mesh.n_cells)
    assert np.sum(alpha_solid * volumes) == pytest.approx(0.4 * 0.1 * 0.05 * 0.2, rel=1e-12)
    assert set(np.unique(ksl)) == {0.0, 2.5e4}
    assert np.array_equal(ksl > 0, alpha_solid > 0)
    alpha = read_internal_field(path / "0" / "alpha.water", mesh.n_cells)
    assert np.all(alpha == 1.0)  # no free surface: water everywhere


@pytest.mark.openfoam
@pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")
def test_dambreak_column_area(tmp_path):
    """2-D dam break: the water column covers a x 2a of the tank (one cell thick)."""
    from coupling.foam.fields import read_internal_field, read_poly_mesh

    a = 0.05715
    case = DamBreakCase(column_width=a, cell_size=a / 10)
    path = generate_case(case, tmp_path, "dam")
    types = {name: p["type"] for name, p in _boundary(path).items()}
    assert types["front"] == types["back"] == "empty" and types["atmosphere"] == "patch"
    mesh = read_poly_mesh(path)
    assert mesh.n_cells == 50 * 1 * 30
    alpha = read_internal_field(path / "0" / "alpha.water", mesh.n_cells)
    volumes = mesh.cell_volumes()
    thickness = a / 10
    assert np.sum(alpha * volumes) / thickness == pytest.approx(2 * a * a, rel=1e-9)


# ------------------------------------------------------------------------ solver cost


@pytest.mark.openfoam
@pytest.mark.slow
@pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")
def test_solver_cost_per_cell_is_grid_independent(tmp_path):
    """The cost per cell-step at 0.1 m and 0.05 m cells (24k and 192k cells) is 0.3-50 us and
    differs by less than a factor 3 between the grids (the solvers scale about linearly)."""
    from coupling.foam.install import solver_path

    solver = "demInterFoam" if solver_path().is_file() else "interFoam"
    coarse = measure_solver_cost(tmp_path, 0.1, solver=solver)
    fine = measure_solver_cost(tmp_path, 0.05, solver=solver)
    for cost in (coarse, fine):
        assert 0.3 < cost["us_per_cell_step"] < 50.0, cost
    ratio = fine["us_per_cell_step"] / coarse["us_per_cell_step"]
    assert 1 / 3 < ratio < 3, (coarse, fine)


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        for size in (0.1, 0.05):
            t0 = time.perf_counter()
            cost = measure_solver_cost(Path(tmp), size)
            print(f"cell {size} m: {cost} (wall {time.perf_counter() - t0:.1f} s)", flush=True)
    sys.exit(0)

"""Tests of coupling.foam.fields against files OpenFOAM v1912 wrote (tests/data/foam).

The fixtures come from ``tests/data/foam/make_fixtures.py``: a 4 x 3 x 2 graded block
(0.4 m x 0.3 m x 0.2 m, simpleGrading (2 1 0.5)), setFields, writeCellCentres,
writeCellVolumes, one icoFoam step, in ASCII and in binary. Round trips write with Python and
read back with OpenFOAM's foamFormatConvert (skipped without OpenFOAM).
"""

from __future__ import annotations

import gzip
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from coupling.foam.env import foam_environment
from coupling.foam.errors import FoamFormatError, FoamNotInstalledError
from coupling.foam.fields import (
    gather_decomposed,
    processor_dirs,
    read_boundary,
    read_cell_proc_addressing,
    read_faces,
    read_field,
    read_header,
    read_internal_field,
    read_n_cells,
    read_poly_mesh,
    scatter_decomposed,
    write_field,
    write_internal_field,
)
from coupling.foam.runner import run_app

DATA = Path(__file__).resolve().parents[1] / "data" / "foam"
FORMATS = ["ascii", "binary"]
N_CELLS = 24

try:
    foam_environment()
    HAVE_FOAM = True
except FoamNotInstalledError:
    HAVE_FOAM = False
needs_foam = pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")


def _graded_widths(length: float, n: int, ratio: float) -> np.ndarray:
    """Cell widths of a blockMesh edge: geometric, last/first = ratio (closed form)."""
    r = ratio ** (1.0 / (n - 1))
    first = length * (r - 1.0) / (r**n - 1.0) if r != 1.0 else length / n
    return first * r ** np.arange(n)


def _expected_volumes() -> np.ndarray:
    """Closed-form cell volumes of the fixture block in OpenFOAM cell order (x fastest)."""
    wx = _graded_widths(0.4, 4, 2.0)
    wy = np.full(3, 0.1)
    wz = _graded_widths(0.2, 2, 0.5)
    return (wz[:, None, None] * wy[None, :, None] * wx[None, None, :]).ravel()


def _expected_centres() -> np.ndarray:
    """Closed-form cell centres of the fixture block, shape (24, 3), m."""
    axes = []
    for length, n, ratio in ((0.4, 4, 2.0), (0.3, 3, 1.0), (0.2, 2, 0.5)):
        w = _graded_widths(length, n, ratio)
        axes.append(np.cumsum(w) - 0.5 * w)
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


@pytest.mark.parametrize("fmt", FORMATS)
def test_header_and_cell_count(fmt):
    header = read_header(DATA / fmt / "0" / "alpha.water")
    assert header["format"] == fmt
    assert header["class"] == "volScalarField"
    assert header["object"] == "alpha.water"
    assert read_n_cells(DATA / fmt) == N_CELLS


@pytest.mark.parametrize("fmt", FORMATS)
def test_mesh_geometry_matches_openfoam_and_closed_form(fmt):
    mesh = read_poly_mesh(DATA / fmt)
    assert mesh.n_cells == N_CELLS
    assert mesh.n_faces == 98 and mesh.neighbour.size == 46
    centres, volumes = mesh.cell_centres_and_volumes()
    foam_c = read_internal_field(DATA / fmt / "0" / "C")
    foam_v = read_internal_field(DATA / fmt / "0" / "V")
    # binary: written at full precision from the same mesh; ascii: 10 significant digits.
    tol = 1e-15 if fmt == "binary" else 1e-9
    np.testing.assert_allclose(centres, foam_c, rtol=0, atol=tol * 0.5)
    np.testing.assert_allclose(volumes, foam_v, rtol=tol * 10, atol=0)
    np.testing.assert_allclose(volumes, _expected_volumes(), rtol=5e-9)  # 10-digit points
    np.testing.assert_allclose(centres, _expected_centres(), rtol=0, atol=1e-9)
    assert volumes.sum() == pytest.approx(0.4 * 0.3 * 0.2, rel=1e-12)


@pytest.mark.parametrize("fmt", FORMATS)
def test_face_areas_close_every_cell(fmt):
    mesh = read_poly_mesh(DATA / fmt)
    _, area = mesh.face_centres_and_areas()
    net = np.zeros((mesh.n_cells, 3))
    np.add.at(net, mesh.owner, area)
    np.add.at(net, mesh.neighbour, -area[: mesh.neighbour.size])
    np.testing.assert_allclose(net, 0.0, atol=1e-15)
    offsets, labels = read_faces(DATA / fmt / "constant" / "polyMesh" / "faces")
    assert np.all(np.diff(offsets) == 4) and labels.max() == 59


@pytest.mark.parametrize("fmt", FORMATS)
def test_boundary_patches(fmt):
    patches = read_boundary(DATA / fmt / "constant" / "polyMesh" / "boundary")
    assert list(patches) == ["bottom", "top", "sides"]
    assert [int(p["nFaces"]) for p in patches.values()] == [12, 12, 28]
    assert patches["bottom"]["type"] == "wall" and int(patches["bottom"]["startFace"]) == 46


@pytest.mark.parametrize("fmt", FORMATS)
def test_set_fields_values(fmt):
    centres = read_internal_field(DATA / fmt / "0" / "C")
    inside = (centres[:, 0] < 0.25) & (centres[:, 2] < 0.12)
    alpha = read_internal_field(DATA / fmt / "0" / "alpha.water")
    np.testing.assert_array_equal(alpha, inside.astype(float))
    u = read_internal_field(DATA / fmt / "0" / "U")
    assert u.shape == (N_CELLS, 3)
    np.testing.assert_array_equal(u[inside], np.tile([0.5, -0.25, 1e-3], (inside.sum(), 1)))
    np.testing.assert_array_equal(u[~inside], 0.0)


@pytest.mark.parametrize("fmt", FORMATS)
def test_uniform_field(fmt):
    fld = read_field(DATA / fmt / "0" / "p")
    assert fld.uniform and fld.value_type == "scalar" and float(fld.values) == 0.0
    assert fld.dimensions == "[0 2 -2 0 0 0 0]"
    np.testing.assert_array_equal(fld.internal_values(5), np.zeros(5))
    with pytest.raises(ValueError):
        fld.internal_values()


def test_ascii_and_binary_solver_output_agree():
    for name in ("p", "U"):
        a = read_internal_field(DATA / "ascii" / "0.1" / name)
        b = read_internal_field(DATA / "binary" / "0.1" / name)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    assert read_internal_field(DATA / "binary" / "0.1" / "p")[0] == pytest.approx(-0.3974444984)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("name", ["p", "U"])
def test_rewrite_internal_field_keeps_boundary(tmp_path, fmt, name):
    src = DATA / fmt / "0.1" / name
    rng = np.random.default_rng(7)
    shape = (N_CELLS,) if name == "p" else (N_CELLS, 3)
    values = rng.normal(size=shape)
    out = write_internal_field(src, values, out_path=tmp_path / name)
    np.testing.assert_array_equal(read_internal_field(out), values)
    old, new = src.read_bytes(), out.read_bytes()
    tail = old[old.index(b"boundaryField") :]
    assert new.endswith(tail)
    assert read_header(out) == read_header(src)


def test_format_switch_and_refusal(tmp_path):
    target = tmp_path / "alpha.water"
    shutil.copy(DATA / "ascii" / "0" / "alpha.water", target)
    values = np.linspace(0.0, 1.0, N_CELLS)
    write_internal_field(target, values, binary=True)
    assert read_header(target)["format"] == "binary"
    np.testing.assert_array_equal(read_internal_field(target), values)
    # writeCellCentres' C has nonuniform boundary lists: switching its format would corrupt them.
    c_file = tmp_path / "C"
    shutil.copy(DATA / "ascii" / "0" / "C", c_file)
    with pytest.raises(FoamFormatError, match="cannot change format"):
        write_internal_field(c_file, np.zeros((N_CELLS, 3)), binary=True)
    write_internal_field(c_file, np.ones((N_CELLS, 3)))  # same format: fine
    np.testing.assert_array_equal(read_internal_field(c_file), 1.0)


def test_wrong_sizes_are_reported(tmp_path):
    with pytest.raises(FoamFormatError, match="internalField has 24 cells"):
        read_internal_field(DATA / "ascii" / "0" / "alpha.water", n_cells=25)
    bad = tmp_path / "alpha.water"
    text = (DATA / "ascii" / "0" / "alpha.water").read_text().replace("\n24\n(", "\n25\n(")
    bad.write_text(text)
    with pytest.raises(FoamFormatError, match="declares 25 items"):
        read_internal_field(bad)
    with pytest.raises(ValueError):
        write_internal_field(DATA / "ascii" / "0" / "U", np.zeros(N_CELLS), out_path=bad)


@pytest.mark.parametrize("binary", [False, True])
def test_write_field_from_scratch_reads_back(tmp_path, binary):
    rng = np.random.default_rng(3)
    scal = rng.random(N_CELLS)
    vec = rng.normal(size=(N_CELLS, 3))
    bf = {
        "bottom": "type zeroGradient;",
        "top": "type zeroGradient;",
        "sides": "type zeroGradient;",
    }
    write_field(
        tmp_path / "Ksl", scal, dimensions="[1 -3 -1 0 0 0 0]", boundary_field=bf, binary=binary
    )
    write_field(
        tmp_path / "Us", vec, dimensions="[0 1 -1 0 0 0 0]", boundary_field=bf, binary=binary
    )
    write_field(tmp_path / "Uu", np.array([1.0, 2.0, 3.0]), vector=True, boundary_field=bf)
    np.testing.assert_array_equal(read_internal_field(tmp_path / "Ksl"), scal)
    np.testing.assert_array_equal(read_internal_field(tmp_path / "Us"), vec)
    fld = read_field(tmp_path / "Uu")
    assert fld.uniform and fld.value_type == "vector"
    np.testing.assert_array_equal(fld.internal_values(2), [[1, 2, 3], [1, 2, 3]])
    assert read_header(tmp_path / "Us")["class"] == "volVectorField"
    assert not list(tmp_path.glob("*.tmp"))


def test_decomposed_addressing_gathers_the_field():
    addressing = read_cell_proc_addressing(DATA / "decomposed")
    assert [a.size for a in addressing] == [12, 12]
    parts = [
        read_internal_field(p / "0" / "alpha.water") for p in processor_dirs(DATA / "decomposed")
    ]
    whole = read_internal_field(DATA / "ascii" / "0" / "alpha.water")
    np.testing.assert_array_equal(gather_decomposed(parts, addressing), whole)
    for part, back in zip(parts, scatter_decomposed(whole, addressing), strict=True):
        np.testing.assert_array_equal(part, back)
    with pytest.raises(ValueError):
        gather_decomposed(parts[:1], addressing)


def _set_control(case: Path, write_format: str) -> None:
    """Set writeFormat and a full writePrecision in the case's controlDict."""
    cd = case / "system" / "controlDict"
    lines = []
    for line in cd.read_text().splitlines():
        if line.startswith("writeFormat"):
            line = f"writeFormat     {write_format};"
        elif line.startswith("writePrecision"):
            line = "writePrecision  17;"
        lines.append(line)
    cd.write_text("\n".join(lines) + "\n")


@needs_foam
@pytest.mark.parametrize(("write_binary", "convert_to"), [(False, "binary"), (True, "ascii")])
def test_round_trip_through_openfoam(tmp_path, write_binary, convert_to):
    case = tmp_path / "tiny"
    shutil.copytree(DATA / "tiny_case_src", case)
    shutil.copytree(case / "0.orig", case / "0")
    (case / "constant" / "polyMesh").mkdir()
    for name in ("points", "faces", "owner", "neighbour", "boundary"):
        shutil.copy(DATA / "ascii" / "constant" / "polyMesh" / name, case / "constant" / "polyMesh")
    rng = np.random.default_rng(11)
    alpha = rng.random(N_CELLS)
    u = rng.normal(size=(N_CELLS, 3)) * 1e3
    if write_binary:
        write_internal_field(case / "0" / "alpha.water", alpha, binary=True)
        write_internal_field(case / "0" / "U", u, binary=True)
    else:
        write_internal_field(case / "0" / "alpha.water", alpha)
        write_internal_field(case / "0" / "U", u)
    _set_control(case, convert_to)
    run_app("foamFormatConvert", case)
    assert read_header(case / "0" / "U")["format"] == convert_to
    np.testing.assert_array_equal(read_internal_field(case / "0" / "alpha.water"), alpha)
    np.testing.assert_array_equal(read_internal_field(case / "0" / "U"), u)
    # and OpenFOAM's own reduction agrees with numpy
    log = run_app("postProcess", case, ["-func", "fieldMinMax(alpha.water)", "-time", "0"])
    found = re.search(r"max\(alpha\.water\) = (\S+) in cell (\d+)", log.read_text())
    assert found is not None
    assert float(found.group(1)) == pytest.approx(alpha.max(), rel=1e-9)
    assert int(found.group(2)) == int(np.argmax(alpha))


def test_compressed_mesh_and_field_are_read(tmp_path):
    mesh = tmp_path / "constant" / "polyMesh"
    mesh.mkdir(parents=True)
    for name in ("points", "faces", "owner", "neighbour", "boundary"):
        data = (DATA / "binary" / "constant" / "polyMesh" / name).read_bytes()
        (mesh / f"{name}.gz").write_bytes(gzip.compress(data))
    (tmp_path / "0").mkdir()
    alpha = (DATA / "binary" / "0" / "alpha.water").read_bytes()
    (tmp_path / "0" / "alpha.water.gz").write_bytes(gzip.compress(alpha))
    assert read_n_cells(tmp_path) == N_CELLS
    np.testing.assert_allclose(read_poly_mesh(tmp_path).cell_volumes(), _expected_volumes(),
                               rtol=5e-9)  # fmt: skip
    assert read_internal_field(tmp_path / "0" / "alpha.water").sum() == 9.0

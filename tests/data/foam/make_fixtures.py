"""Regenerate the OpenFOAM-written test fixtures in ``tests/data/foam`` (run by hand).

Runs real OpenFOAM v1912 applications on the tiny case in ``tiny_case_src`` (4 x 3 x 2 graded
hex cells) and copies what they wrote into:

* ``ascii/``   - ``constant/polyMesh`` and times ``0`` (setFields, writeCellCentres,
  writeCellVolumes) and ``0.1`` (one icoFoam step: nonuniform ``p``/``U``), ``format ascii``;
* ``binary/``  - the same after ``foamFormatConvert`` with ``writeFormat binary``; the cell
  centres and volumes are then rewritten by postProcess in binary (full precision);
* ``decomposed/`` - ``processor*/constant/polyMesh/cellProcAddressing`` and
  ``processor*/0/alpha.water`` after ``decomposePar`` (simple, 2 subdomains).

Usage: ``.venv/bin/python tests/data/foam/make_fixtures.py``
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from coupling.foam.runner import decompose, run_app

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "tiny_case_src"
MESH_FILES = ("points", "faces", "owner", "neighbour", "boundary")
TIME0_FILES = ("alpha.water", "U", "p", "C", "Cx", "Cy", "Cz", "V")
TIME1_FILES = ("U", "p")


def _copy_outputs(case: Path, dest: Path) -> None:
    """Copy the mesh and the selected time-folder files of ``case`` into ``dest``."""
    if dest.exists():
        shutil.rmtree(dest)
    (dest / "constant" / "polyMesh").mkdir(parents=True)
    for name in MESH_FILES:
        shutil.copy2(case / "constant" / "polyMesh" / name, dest / "constant" / "polyMesh")
    for time_name, names in (("0", TIME0_FILES), ("0.1", TIME1_FILES)):
        (dest / time_name).mkdir()
        for name in names:
            shutil.copy2(case / time_name / name, dest / time_name)


def _set_write_format(case: Path, fmt: str) -> None:
    """Set ``writeFormat`` in the case's ``system/controlDict``."""
    path = case / "system" / "controlDict"
    lines = [
        f"writeFormat     {fmt};" if line.startswith("writeFormat") else line
        for line in path.read_text().splitlines()
    ]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    """Build the case, run the OpenFOAM applications and refresh the fixture folders."""
    with tempfile.TemporaryDirectory() as tmp:
        case = Path(tmp) / "tiny"
        shutil.copytree(SOURCE, case)
        shutil.copytree(case / "0.orig", case / "0")
        run_app("blockMesh", case)
        run_app("setFields", case)
        run_app("postProcess", case, ["-func", "writeCellCentres", "-time", "0"])
        run_app("postProcess", case, ["-func", "writeCellVolumes", "-time", "0"])
        run_app("icoFoam", case)
        _copy_outputs(case, HERE / "ascii")

        decompose(case, 2, "simple", n=(2, 1, 1))
        dec = HERE / "decomposed"
        if dec.exists():
            shutil.rmtree(dec)
        for proc in sorted(case.glob("processor*")):
            (dec / proc.name / "constant" / "polyMesh").mkdir(parents=True)
            (dec / proc.name / "0").mkdir()
            shutil.copy2(
                proc / "constant" / "polyMesh" / "cellProcAddressing",
                dec / proc.name / "constant" / "polyMesh",
            )
            shutil.copy2(proc / "0" / "alpha.water", dec / proc.name / "0")

        _set_write_format(case, "binary")
        run_app("foamFormatConvert", case)
        # Recompute the geometry from the converted mesh, written at full binary precision.
        run_app("postProcess", case, ["-func", "writeCellCentres", "-time", "0"])
        run_app("postProcess", case, ["-func", "writeCellVolumes", "-time", "0"])
        _copy_outputs(case, HERE / "binary")


if __name__ == "__main__":
    main()

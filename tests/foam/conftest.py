"""Shared fixtures for the OpenFOAM tests: environment, compiled solver, a coarse damBreak case.

The coarse damBreak is OpenFOAM's ``multiphase/interFoam/laminar/damBreak`` tutorial (shipped
by the Debian package ``openfoam-examples``) with every block's cell count halved (592
cells instead of 2 268), a short end time and full write precision, so that two solvers can
be compared at round-off.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

DAMBREAK_TUTORIAL_CANDIDATES = (
    Path(
        "/usr/share/doc/openfoam-examples/examples/multiphase/interFoam/laminar/damBreak/damBreak"
    ),
    Path("/usr/share/openfoam/tutorials/multiphase/interFoam/laminar/damBreak/damBreak"),
)
#: Cell counts of the tutorial's five blocks and their halved versions.
_BLOCK_CELLS = {
    "(23 8 1)": "(12 4 1)",
    "(19 8 1)": "(10 4 1)",
    "(23 42 1)": "(12 21 1)",
    "(4 42 1)": "(2 21 1)",
    "(19 42 1)": "(10 21 1)",
}
#: Cells of the coarse mesh: 12*4 + 10*4 + (12 + 2 + 10)*21.
DAMBREAK_COARSE_CELLS = 12 * 4 + 10 * 4 + (12 + 2 + 10) * 21


@pytest.fixture(scope="session")
def foam_env() -> dict[str, str]:
    """Environment for OpenFOAM subprocesses; skips when OpenFOAM is not installed."""
    from coupling.foam.env import foam_environment
    from coupling.foam.errors import FoamNotInstalledError

    try:
        return foam_environment()
    except FoamNotInstalledError as exc:
        pytest.skip(f"OpenFOAM not installed: {exc}")


@pytest.fixture(scope="session")
def dem_solver(foam_env) -> Path:
    """Path of an up-to-date demInterFoam (recompiled if its sources changed)."""
    from coupling.foam.install import FoamSetupError, ensure_solver

    try:
        return ensure_solver(quiet=True)
    except FoamSetupError as exc:
        pytest.skip(f"demInterFoam not built: {exc}")


def dambreak_tutorial() -> Path:
    """Folder of the damBreak tutorial (skips the test when it is not installed)."""
    for path in DAMBREAK_TUTORIAL_CANDIDATES:
        if (path / "system" / "blockMeshDict").is_file():
            return path
    pytest.skip("damBreak tutorial not found (Debian package openfoam-examples)")


def _set_entry(text: str, key: str, value: str) -> str:
    pattern = re.compile(rf"^(\s*{key}\s+)[^;]*;", re.M)
    if not pattern.search(text):
        raise KeyError(f"{key} not in controlDict")
    return pattern.sub(rf"\g<1>{value};", text, count=1)


def make_dambreak_case(
    dest: Path,
    env: dict[str, str],
    end_time: float = 0.05,
    write_interval: float | None = None,
    coupling: str | None = None,
) -> Path:
    """Copy the damBreak tutorial to ``dest``, coarsen it, mesh it and set the water column.

    Parameters
    ----------
    dest : Path
        New case folder (must not exist).
    env : dict
        OpenFOAM environment (from :func:`foam_env`).
    end_time : float
        End time, s.
    write_interval : float or None
        Output interval, s (default: ``end_time``).
    coupling : str or None
        Text of ``constant/couplingProperties`` (dictionary body), or None for no file.

    Returns
    -------
    Path
        The case folder, with ``constant/polyMesh`` and ``0/alpha.water`` set.
    """
    from coupling.foam.runner import run_app

    src = dambreak_tutorial()
    shutil.copytree(src, dest)
    for extra in ("Allrun", "Allclean"):
        (dest / extra).unlink(missing_ok=True)
    shutil.copyfile(dest / "0" / "alpha.water.orig", dest / "0" / "alpha.water")

    block = (dest / "system" / "blockMeshDict").read_text()
    for old, new in _BLOCK_CELLS.items():
        if old not in block:
            raise AssertionError(f"tutorial blockMeshDict changed: {old} missing")
        block = block.replace(old, new)
    (dest / "system" / "blockMeshDict").write_text(block)

    control = (dest / "system" / "controlDict").read_text()
    control = control.replace('#sinclude   "sampling"', "")
    for key, value in (
        ("endTime", repr(end_time)),
        ("writeInterval", repr(write_interval or end_time)),
        ("writePrecision", "17"),
        ("timePrecision", "10"),
        ("runTimeModifiable", "false"),
    ):
        control = _set_entry(control, key, value)
    (dest / "system" / "controlDict").write_text(control)

    if coupling is not None:
        (dest / "constant" / "couplingProperties").write_text(
            foam_header("couplingProperties") + coupling
        )
    run_app("blockMesh", dest)
    run_app("setFields", dest)
    return dest


def foam_header(object_name: str, cls: str = "dictionary", location: str = "constant") -> str:
    """FoamFile header for a dictionary or field file."""
    return (
        "FoamFile\n{\n    version 2.0;\n    format ascii;\n"
        f'    class {cls};\n    location "{location}";\n    object {object_name};\n}}\n'
    )


def run_solver(solver: Path, case: Path, env: dict[str, str], timeout: float = 120) -> str:
    """Run a solver executable (full path) on a case; return its log text.

    Raises AssertionError with the log tail when it fails.
    """
    log = case / f"log.{solver.name}"
    with open(log, "w") as out:
        proc = subprocess.run(
            [str(solver), "-case", str(case.resolve())],
            cwd=case.resolve(),
            env={**env, "PWD": str(case.resolve())},
            stdout=out,
            stderr=subprocess.STDOUT,
            timeout=timeout,
            check=False,
        )
    text = log.read_text()
    assert proc.returncode == 0, f"{solver.name} failed ({proc.returncode}):\n{text[-3000:]}"
    return text


@pytest.fixture
def dambreak_factory(foam_env):
    """Factory ``(dest, **kwargs) -> case`` for coarse damBreak cases (see make_dambreak_case)."""

    def factory(dest: Path, **kwargs) -> Path:
        return make_dambreak_case(dest, foam_env, **kwargs)

    factory.n_cells = DAMBREAK_COARSE_CELLS
    return factory


@pytest.fixture
def solver_runner(foam_env):
    """Function ``(solver_path, case, timeout=120) -> log text`` (see run_solver)."""

    def runner(solver: Path, case: Path, timeout: float = 120) -> str:
        return run_solver(solver, case, foam_env, timeout)

    return runner

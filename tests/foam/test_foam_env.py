"""Tests of the OpenFOAM environment (coupling.foam.env) and runner (coupling.foam.runner).

The runner tests run real OpenFOAM v1912 applications (blockMesh, decomposePar, icoFoam,
reconstructPar, checkMesh under mpirun) on a 24-cell case; they are skipped when OpenFOAM is
not installed.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from coupling.foam.env import (
    OPENFOAM_PROJECT_DIR,
    build_foam_environment,
    foam_environment,
    user_appbin,
    user_libbin,
)
from coupling.foam.errors import FoamAppError, FoamNotInstalledError
from coupling.foam.fields import (
    gather_decomposed,
    processor_dirs,
    read_cell_proc_addressing,
    read_internal_field,
    read_n_cells,
)
from coupling.foam.runner import (
    LongRunningSolver,
    build_command,
    decompose,
    decompose_par_dict_text,
    reconstruct,
    run_app,
    validate_app_name,
)

TINY_CASE = Path(__file__).resolve().parents[1] / "data" / "foam" / "tiny_case_src"

try:
    foam_environment()
    HAVE_FOAM = True
except FoamNotInstalledError:
    HAVE_FOAM = False

needs_foam = pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed")


def _make_case(tmp_path: Path, end_time: float | None = None) -> Path:
    """Copy the tiny case into tmp_path, with 0/ from 0.orig and optionally a new endTime."""
    case = tmp_path / "tiny"
    shutil.copytree(TINY_CASE, case)
    shutil.copytree(case / "0.orig", case / "0")
    if end_time is not None:
        cd = case / "system" / "controlDict"
        lines = []
        for line in cd.read_text().splitlines():
            if line.startswith("endTime"):
                line = f"endTime         {end_time};"
            elif line.startswith("writeInterval"):
                line = "writeInterval   100000000;"
            lines.append(line)
        cd.write_text("\n".join(lines) + "\n")
    return case


def _processes_mentioning(text: str) -> list[int]:
    """Return the pids of live processes whose command line contains ``text``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            pids.append(int(entry.name))
    return pids


def _processes_left(text: str, timeout: float = 30.0) -> list[int]:
    """The pids of :func:`_processes_mentioning` once none is left or after ``timeout`` s.

    A killed group's members (MPI ranks) leave the process table a moment after the leader
    was reaped; how long that moment is depends on the machine's load, so the check waits
    for it instead of sleeping a fixed time.
    """
    deadline = time.monotonic() + timeout
    while (left := _processes_mentioning(text)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


# ----------------------------------------------------------------------------- environment


@needs_foam
def test_environment_has_project_dir_and_build_paths_first():
    env = foam_environment()
    assert env["WM_PROJECT_DIR"] == str(OPENFOAM_PROJECT_DIR)
    assert env["WM_PROJECT_VERSION"] == "v1912"
    assert env["FOAM_API"] == "1912"
    assert env["PATH"].split(":")[0] == str(user_appbin())
    assert env["LD_LIBRARY_PATH"].split(":")[0] == str(user_libbin())
    assert env["FOAM_USER_APPBIN"] == str(user_appbin())
    assert env["FOAM_USER_LIBBIN"] == str(user_libbin())
    assert "/-v" not in env["WM_PROJECT_USER_DIR"]


@needs_foam
def test_environment_is_cached_but_returned_as_copy():
    first = foam_environment()
    first["WM_PROJECT_DIR"] = "/tampered"
    second = foam_environment()
    assert second["WM_PROJECT_DIR"] == str(OPENFOAM_PROJECT_DIR)
    assert second is not first


@needs_foam
def test_inherited_openfoam_variables_are_dropped():
    base = {"PATH": "/usr/bin:/bin", "HOME": "/root", "WM_PROJECT_DIR": "/bogus", "FOAM_X": "1"}
    env = build_foam_environment(base=base, build_dir=Path("/nonexistent/build"))
    assert env["WM_PROJECT_DIR"] == str(OPENFOAM_PROJECT_DIR)
    assert "FOAM_X" not in env
    assert env["PATH"].split(":")[:2] == ["/nonexistent/build/bin", "/usr/bin"]


def test_missing_installation_raises_with_make_hint(tmp_path):
    with pytest.raises(FoamNotInstalledError, match="make openfoam"):
        build_foam_environment(project_dir=tmp_path / "no_openfoam")


def test_missing_probe_application_raises(tmp_path):
    etc = tmp_path / "of" / "etc"
    etc.mkdir(parents=True)
    (etc / "bashrc").write_text("export WM_PROJECT_VERSION=v1912\n")
    (etc / "controlDict").write_text("")
    base = {"PATH": str(tmp_path / "empty"), "HOME": str(tmp_path)}
    with pytest.raises(FoamNotInstalledError, match="blockMesh"):
        build_foam_environment(project_dir=tmp_path / "of", base=base, appbin=tmp_path / "nobin")


@needs_foam
def test_bashrc_that_fails_is_parsed_instead(tmp_path):
    etc = tmp_path / "of" / "etc"
    etc.mkdir(parents=True)
    (etc / "bashrc").write_text("export WM_COMPILER=Clang\nexport WM_LABEL_SIZE=64\nexit 3\n")
    (etc / "controlDict").write_text("")
    env = build_foam_environment(project_dir=tmp_path / "of", base={"PATH": "/usr/bin:/bin"})
    assert env["WM_COMPILER"] == "Clang"
    assert env["WM_LABEL_SIZE"] == "64"
    assert env["WM_PROJECT_DIR"] == str(tmp_path / "of")


# ----------------------------------------------------------------------------- runner


@pytest.mark.parametrize(
    "name", ["", "../blockMesh", "/usr/bin/blockMesh", "block Mesh", "x;rm", "a-b", "ä"]
)
def test_invalid_app_names_are_rejected(name):
    with pytest.raises(ValueError, match="invalid OpenFOAM application name"):
        validate_app_name(name)


@needs_foam
def test_non_string_args_and_missing_case_are_rejected(tmp_path):
    with pytest.raises(TypeError):
        build_command("blockMesh", tmp_path, [1])
    with pytest.raises(TypeError):
        build_command("blockMesh", tmp_path, "-help")
    with pytest.raises(FileNotFoundError):
        build_command("blockMesh", tmp_path / "missing")
    with pytest.raises(ValueError):
        build_command("blockMesh", tmp_path, n_procs=0)


@needs_foam
def test_parallel_command_uses_mpirun(tmp_path):
    cmd = build_command("icoFoam", tmp_path, ["-noFunctionObjects"], n_procs=2)
    assert Path(cmd[0]).name == "mpirun"
    assert cmd[1:3] == ["-np", "2"]
    assert cmd[-1] == "-parallel"
    assert cmd[cmd.index("-case") + 1] == str(tmp_path.resolve())
    if os.geteuid() == 0:
        assert "--allow-run-as-root" in cmd


@needs_foam
def test_block_mesh_runs_and_logs(tmp_path):
    case = _make_case(tmp_path)
    log = run_app("blockMesh", case)
    assert log == case / "log.blockMesh"
    assert "End" in log.read_text()
    assert read_n_cells(case) == 4 * 3 * 2


@needs_foam
def test_failing_app_raises_with_log_tail(tmp_path):
    case = _make_case(tmp_path)
    (case / "system" / "blockMeshDict").write_text("FoamFile { format ascii; }\nbroken (")
    with pytest.raises(FoamAppError) as info:
        run_app("blockMesh", case)
    err = info.value
    assert err.app == "blockMesh"
    assert err.returncode not in (0, None)
    assert "FOAM FATAL" in err.log_tail
    assert "blockMesh" in str(err) and "log.blockMesh" in str(err)
    assert len(err.log_tail.splitlines()) <= 30


@needs_foam
def test_timeout_kills_the_app(tmp_path):
    case = _make_case(tmp_path, end_time=1e6)
    run_app("blockMesh", case)
    t0 = time.monotonic()
    with pytest.raises(FoamAppError, match="timed out"):
        run_app("icoFoam", case, timeout=1.0)
    # stopped by the timeout (the case runs for ever): 1 s, 2 s of SIGTERM grace, and room
    # for a loaded machine's start-up and kill
    assert time.monotonic() - t0 < 30.0
    assert _processes_left(str(case)) == []


@needs_foam
def test_decompose_parallel_run_and_reconstruct(tmp_path):
    case = _make_case(tmp_path)
    run_app("blockMesh", case)
    run_app("setFields", case)
    decompose(case, 2, "simple", n=(2, 1, 1))
    assert [p.name for p in processor_dirs(case)] == ["processor0", "processor1"]
    addressing = read_cell_proc_addressing(case)
    assert sorted(np.concatenate(addressing).tolist()) == list(range(24))
    run_app("icoFoam", case, n_procs=2, timeout=120)
    parts = [read_internal_field(p / "0.1" / "p") for p in processor_dirs(case)]
    reconstruct(case, ["-latestTime"])
    whole = read_internal_field(case / "0.1" / "p")
    np.testing.assert_array_equal(gather_decomposed(parts, addressing), whole)
    assert np.ptp(whole) > 0.1  # the lid-driven flow built a real pressure field


def test_simple_decomposition_dict_splits_near_cubic():
    text = decompose_par_dict_text(8, "simple")
    assert "numberOfSubdomains 8;" in text
    assert "n           (2 2 2);" in text
    assert "n           (3 2 1);" in decompose_par_dict_text(6, "hierarchical")
    with pytest.raises(ValueError):
        decompose_par_dict_text(4, "simple", n=(3, 1, 1))
    with pytest.raises(ValueError):
        decompose_par_dict_text(4, "metis")


@needs_foam
@pytest.mark.parametrize("n_procs", [None, 2])
def test_long_running_solver_start_poll_stop(tmp_path, n_procs):
    case = _make_case(tmp_path, end_time=1e6)
    run_app("blockMesh", case)
    if n_procs:
        decompose(case, n_procs)
    solver = LongRunningSolver("icoFoam", case, n_procs=n_procs)
    assert solver.poll() is None and not solver.is_alive
    solver.start()
    deadline = time.monotonic() + 30
    while "Time = " not in solver.log_tail() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert solver.is_alive
    assert solver.poll() is None
    assert "Courant Number" in solver.log_tail(50)
    t0 = time.monotonic()
    code = solver.stop(timeout=5)
    assert time.monotonic() - t0 < 5 + 25  # SIGKILL after the 5 s; room for a loaded machine
    assert code is not None and code != 0
    assert not solver.is_alive
    assert _processes_left(str(case)) == []


@needs_foam
def test_long_running_solver_context_manager_and_failure(tmp_path):
    case = _make_case(tmp_path, end_time=1e6)
    run_app("blockMesh", case)
    with LongRunningSolver("icoFoam", case) as solver:
        pid = solver.pid
        assert solver.is_alive
    assert not solver.is_alive
    assert _processes_left(str(case)) == []
    assert pid is not None

    (case / "0" / "U").unlink()
    failing = LongRunningSolver("icoFoam", case).start()
    assert failing.wait(timeout=60) != 0
    with pytest.raises(FoamAppError, match="icoFoam: exited with status"):
        failing.check_success()
    assert "FOAM FATAL" in failing.log_tail()

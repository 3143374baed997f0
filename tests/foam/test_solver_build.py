"""The set-up script and the compiled solver: stamps, hashes, apt parsing, ``-help``."""

from __future__ import annotations

import subprocess
import time

import pytest

from coupling.foam import install as foam_setup

POLICY = """openfoam:
  Installed: 1912.200626-1+b1
  Candidate: 1912.200626-1+b1
  Version table:
 *** 1912.200626-1+b1 500
        500 http://deb.example.invalid/debian bookworm/main amd64 Packages
        100 /var/lib/dpkg/status
     1906.191111-1 100
        100 http://old.example.invalid/debian bullseye/contrib amd64 Packages
"""


def test_policy_origin_of_installed_version():
    assert foam_setup.parse_policy_origin(POLICY, "1912.200626-1+b1") == (
        "http://deb.example.invalid/debian",
        "bookworm",
        "main",
    )
    assert foam_setup.parse_policy_origin(POLICY, "1906.191111-1") == (
        "http://old.example.invalid/debian",
        "bullseye",
        "contrib",
    )
    assert foam_setup.parse_policy_origin(POLICY, "2.0-1") is None


def test_upstream_version_strips_revision_and_epoch():
    pkg = foam_setup.InstalledPackage("1:1912.200626-1+b1", "openfoam", "1:1912.200626-1")
    assert pkg.upstream_version == "1912.200626"


def test_sources_hash_changes_with_content(tmp_path):
    (tmp_path / "Make").mkdir()
    (tmp_path / "Make" / "files").write_text("a.C\n")
    (tmp_path / "a.C").write_text("int main() {}\n")
    first = foam_setup.solver_sources_hash(tmp_path)
    assert len(first) == 64
    assert foam_setup.solver_sources_hash(tmp_path) == first
    (tmp_path / "a.C").write_text("int main() { return 0; }\n")
    assert foam_setup.solver_sources_hash(tmp_path) != first
    # wmake object folders below Make/ do not count
    (tmp_path / "Make" / "linux64GccDPInt32Opt").mkdir()
    second = foam_setup.solver_sources_hash(tmp_path)
    (tmp_path / "Make" / "linux64GccDPInt32Opt" / "a.o").write_bytes(b"\0")
    assert foam_setup.solver_sources_hash(tmp_path) == second


def test_setup_error_names_make_target():
    err = foam_setup.FoamSetupError("step 'wmake': failed")
    assert "make openfoam" in str(err) and "wmake" in str(err)


@pytest.mark.openfoam
def test_solver_built_and_current(dem_solver):
    assert dem_solver == foam_setup.solver_path()
    assert dem_solver.is_file()
    assert foam_setup.solver_is_current()


@pytest.mark.openfoam
def test_second_setup_run_is_fast(dem_solver):
    """A second set-up redoes no step: every stamp and the solver binary stay untouched (a
    redone step rewrites its stamp). That is what makes it fast; its wall time is printed,
    not asserted, as it depends on the machine and its load."""
    watched = sorted(foam_setup.FOAM_BUILD_DIR.glob("stamp.*")) + [dem_solver]
    assert len(watched) >= 5  # source, wmakeTools, lnInclude, solver stamps and the binary
    before = {f: f.stat().st_mtime_ns for f in watched}
    start = time.perf_counter()
    path = foam_setup.setup(quiet=True)
    elapsed = time.perf_counter() - start
    print(f"\nidempotent set-up: {elapsed:.2f} s")
    assert path == dem_solver
    assert {f: f.stat().st_mtime_ns for f in watched} == before


@pytest.mark.openfoam
def test_solver_help(dem_solver, foam_env):
    proc = subprocess.run(
        [str(dem_solver), "-help"],
        env=foam_env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "couplingProperties" in proc.stdout
    assert "Usage: demInterFoam" in proc.stdout

"""Fixtures shared by the test folders: the compiled coupled solver, the command line in a
subprocess and a wait for a file it writes; no packing cache.

Every test packs afresh (``GRAVELFOAM_PACKING_CACHE=off``) unless it sets its own cache folder,
so no test reads a packing that another test or an earlier run stored.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

os.environ["GRAVELFOAM_PACKING_CACHE"] = "off"


@pytest.fixture(scope="module")
def solver_built():
    """Skip unless OpenFOAM and the compiled demInterFoam are there; returns its path.

    ``ensure_solver`` rebuilds the solver when its sources changed since the last build.
    """
    from coupling.foam.env import foam_environment
    from coupling.foam.errors import FoamNotInstalledError
    from coupling.foam.install import FoamSetupError, ensure_solver

    try:
        foam_environment()
        return ensure_solver(quiet=True)
    except (FoamNotInstalledError, FoamSetupError) as exc:
        pytest.skip(f"demInterFoam not built: {exc}")


@pytest.fixture
def cli():
    """Start ``python -m coupling.runs.cli ARGS...`` in the checkout, in its own session, with
    text pipes for stdout and stderr; returns a function ``(*args, **popen_kwargs) -> Popen``."""

    def start(*args, **kwargs):
        return subprocess.Popen(
            [sys.executable, "-m", "coupling.runs.cli", *map(str, args)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            **kwargs,
        )

    return start


@pytest.fixture
def wait_for_file():
    """A function ``(path, proc, timeout=120.0)`` that waits until ``path`` exists; the test
    fails (quoting the run's stderr) if ``proc`` ends first, and kills the process group of
    ``proc`` if the file has not appeared within ``timeout`` s."""

    def wait(path: Path, proc, timeout=120.0):
        t0 = time.monotonic()
        while not path.exists():
            if proc.poll() is not None:
                _, err = proc.communicate()
                pytest.fail(f"run ended (rc {proc.returncode}) before {path.name} appeared:\n{err}")
            if time.monotonic() - t0 > timeout:
                os.killpg(proc.pid, signal.SIGKILL)
                pytest.fail(f"{path} did not appear within {timeout} s")
            time.sleep(0.005)

    return wait

"""Fixtures shared by the test folders: the compiled coupled solver; no packing cache.

Every test packs afresh (``GRAVELFOAM_PACKING_CACHE=off``) unless it sets its own cache folder,
so no test reads a packing that another test or an earlier run stored.
"""

import os

import pytest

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

"""demInterFoam with coupling off reproduces stock interFoam on the damBreak tutorial.

Both solvers run the same coarse damBreak (592 cells) to t = 0.05 s; with ``mode none`` the
coupled solver must solve interFoam's equations with the same operations, so alpha.water and U
agree to round-off (the fields are written with 17 significant digits).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from coupling.foam.install import INSTALLED_BINARY

END_TIME = 0.05


def _final_fields(case, n_cells):
    from coupling.foam.fields import read_internal_field

    folder = case / repr(END_TIME)
    alpha = read_internal_field(folder / "alpha.water", n_cells)
    u = read_internal_field(folder / "U", n_cells)
    return alpha, u


@pytest.mark.openfoam
def test_mode_none_equals_interfoam(
    tmp_path, foam_env, dem_solver, dambreak_factory, solver_runner
):
    n_cells = dambreak_factory.n_cells
    ref = dambreak_factory(tmp_path / "interFoam", end_time=END_TIME)
    dem = tmp_path / "demInterFoam"
    shutil.copytree(ref, dem)
    (dem / "constant" / "couplingProperties").write_text(
        "FoamFile { version 2.0; format ascii; class dictionary; object couplingProperties; }\n"
        "mode none;\n"
    )
    interfoam = INSTALLED_BINARY  # Debian's stock /usr/bin/interFoam
    assert interfoam.is_file()
    log_ref = solver_runner(interfoam, ref)
    log_dem = solver_runner(dem_solver, dem)
    assert "Coupling: mode none" in log_dem

    alpha_ref, u_ref = _final_fields(ref, n_cells)
    alpha_dem, u_dem = _final_fields(dem, n_cells)
    assert alpha_ref.shape == (n_cells,)
    assert u_ref.shape == (n_cells, 3)
    # the flow has started: the column collapses at a fraction of sqrt(g H) ~ 1.3 m/s
    assert 0.1 < np.abs(u_ref).max() < 3.0
    assert np.abs(alpha_dem - alpha_ref).max() < 1e-12
    assert np.abs(u_dem - u_ref).max() < 1e-12
    # same number of time steps
    assert log_ref.count("\nTime = ") == log_dem.count("\nTime = ")

"""Hydrostatics: a closed tank of water under air stays at rest and p = p_s + rho g (h - z).

Closed 3-D tank (walls all round, air above the water), run for 1 s of simulated time:
the largest velocity must stay below 1e-6 m/s and the pressure must follow the hydrostatic
law in both phases. The same test is repeated with a fixed porous block (alphaSolid = 0.6,
``couplingProperties`` mode ``static``) in the water, which needs ``demInterFoam``: the
eps-weighted momentum equation must keep the fluid at rest and the pressure hydrostatic
through the block.
"""

from __future__ import annotations

import numpy as np
import pytest

from coupling.foam.case import (
    CaseFluid,
    ColumnCase,
    CouplingSettings,
    RunControl,
    SolidBlock,
    generate_case,
    time_directories,
)
from coupling.foam.env import foam_environment
from coupling.foam.errors import FoamNotInstalledError
from coupling.foam.fields import read_internal_field, read_poly_mesh
from coupling.foam.runner import run_app

try:
    foam_environment()
    HAVE_FOAM = True
except FoamNotInstalledError:
    HAVE_FOAM = False

pytestmark = [
    pytest.mark.openfoam,
    pytest.mark.skipif(not HAVE_FOAM, reason="OpenFOAM v1912 is not installed"),
]

G = 9.81
RHO_WATER = 1000.0
RHO_AIR = 1.0
HEIGHT = 0.4
WATER_DEPTH = 0.3
CELL = 0.02
#: Largest velocity allowed after 1 s, m/s.
MAX_SPEED = 1e-6


def dem_solver_built() -> bool:
    """True when demInterFoam is built (``make openfoam`` rebuilds it when its sources change)."""
    try:
        from coupling.foam.install import solver_path

        return solver_path().is_file()
    except Exception:  # no setup module or a half-made build tree
        return False


def run_tank(tmp_path, solver: str, block: SolidBlock | None, mode: str):
    """Generate and run the tank for 1 s; return (cell centres (N, 3), U (N, 3), p (N,), alpha)."""
    case = ColumnCase(
        width_x=0.2,
        width_y=0.1,
        height=HEIGHT,
        cell_size=CELL,
        bottom="wall",
        top="wall",
        sides="wall",
        free_surface=True,
        water_depth=WATER_DEPTH,
        block=block,
        fluid=CaseFluid(rho_water=RHO_WATER, rho_air=RHO_AIR, gravity=(0.0, 0.0, -G)),
        run=RunControl(
            solver=solver, end_time=1.0, delta_t=1e-3, write_interval=1.0, max_delta_t=0.01
        ),
        coupling=CouplingSettings(mode=mode, eps_min=0.3),
    )
    path = generate_case(case, tmp_path, "tank")
    log = run_app(solver, path, timeout=120)
    if solver == "demInterFoam":
        assert f"Coupling: mode {mode}," in log.read_text(), "solver ignored couplingProperties"
    t, last = time_directories(path)[-1]
    assert t == pytest.approx(1.0)
    mesh = read_poly_mesh(path)
    n = mesh.n_cells
    return (
        mesh.cell_centres(),
        read_internal_field(last / "U", n),
        read_internal_field(last / "p", n),
        read_internal_field(last / "alpha.water", n),
    )


def hydrostatic_error(centres: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Return (surface pressure p_s fitted by least squares, max |p - p_hydrostatic|) in Pa.

    p_hydrostatic(z) = p_s + rho_water g (h - z) below the surface h, p_s - rho_air g (z - h)
    above it.
    """
    z = centres[:, 2]
    shape = np.where(
        z < WATER_DEPTH, RHO_WATER * G * (WATER_DEPTH - z), -RHO_AIR * G * (z - WATER_DEPTH)
    )
    p_s = float(np.mean(p - shape))
    return p_s, float(np.max(np.abs(p - shape - p_s)))


def check_at_rest_and_hydrostatic(centres, U, p, alpha) -> None:
    """Assert the tank is at rest, the interface unmoved and p hydrostatic."""
    speed = np.linalg.norm(U, axis=1).max()
    assert speed < MAX_SPEED, f"max |U| = {speed:.3e} m/s after 1 s"
    water = centres[:, 2] < WATER_DEPTH
    assert np.all(alpha[water] > 1 - 1e-6) and np.all(alpha[~water] < 1e-6)
    _, err = hydrostatic_error(centres, p)
    # rho g h at the floor is about 2.9 kPa; allow 1e-4 of it.
    assert err < 1e-4 * RHO_WATER * G * WATER_DEPTH, f"max hydrostatic error {err:.3e} Pa"
    bottom = centres[:, 2] == centres[:, 2].min()
    top_water = np.isclose(centres[:, 2], WATER_DEPTH - 0.5 * CELL)
    dp = p[bottom].mean() - p[top_water].mean()
    assert dp == pytest.approx(RHO_WATER * G * (WATER_DEPTH - CELL), rel=1e-6)


def test_tank_at_rest_and_hydrostatic(tmp_path):
    """Plain VOF (interFoam, or demInterFoam mode none when built): rest and rho g h."""
    solver = "demInterFoam" if dem_solver_built() else "interFoam"
    check_at_rest_and_hydrostatic(*run_tank(tmp_path, solver, None, "none"))


def test_tank_with_porous_block_at_rest_and_hydrostatic(tmp_path):
    """A fixed block of alphaSolid = 0.6 (and a drag coefficient) in the water: still at rest."""
    if not dem_solver_built():
        pytest.skip("demInterFoam is not built (run `make openfoam`); mode static needs it")
    block = SolidBlock(z_min=0.1, z_max=0.2, alpha_solid=0.6, ksl=1e5)
    centres, U, p, alpha = run_tank(tmp_path, "demInterFoam", block, "static")
    check_at_rest_and_hydrostatic(centres, U, p, alpha)
    last = time_directories(tmp_path / "tank")[-1][1]
    alpha_solid = read_internal_field(last / "alphaSolid", len(centres))
    inside = (centres[:, 2] > block.z_min) & (centres[:, 2] < block.z_max)
    assert np.all(alpha_solid[inside] == 0.6) and np.all(alpha_solid[~inside] == 0.0)

"""Darcy/Ergun: steady flow through a fixed porous block in a 1-D column (demInterFoam static).

Single phase (``freeSurface`` off). Water enters at the bottom with the superficial velocity
U_s, crosses a block of solid fraction alphaSolid = 0.4 (eps = 0.6) between z = 0.15 m and
0.35 m, and leaves at the top (fixed p_rgh). The pressure drop across the block must match
Ergun's equation

    dp / L = 150 mu (1 - eps)^2 / (eps^3 d^2) U_s + 1.75 rho (1 - eps) / (eps^3 d) U_s^2

within 3 % for particle Reynolds numbers Re = rho U_s d / mu from 0.1 (viscous) to 100
(inertial), on a 0.0025 m grid (80 cells across the block). The block faces cost nothing:
demInterFoam treats the drag on a face as the series resistance of its two half cells
(measured error 0.003-0.03 %, the same on a grid twice as coarse; it was a first-order
block-edge effect of about 0.2 cell per face before, 1 % here).

Ksl per unit volume, derived from the solver source (foamcase_templates/solver/demInterFoam,
UEqn.H and pEqn.H, model A): demInterFoam solves, per unit cell volume,

    ddt(eps rho U) + div(eps rho phi U) - eps div(tau) + Ksl U
        = eps (-grad p_rgh - g.h grad rho) + Ksl Us

with U the interstitial velocity, eps U = U_s. In the steady, uniform bed
-eps dp/dz = Ksl U = Ksl U_s / eps, so the coefficient that reproduces Ergun is

    Ksl = eps^2 (dp / L) / U_s = 150 mu (1 - eps)^2 / (eps d^2) + 1.75 rho (1 - eps) U_s / (eps d)

(kg m^-3 s^-1). A solver that did not weight the pressure gradient by eps (MPPICInterFoam's
form) would give dp larger by 1/eps = 1.67 with this Ksl; this test then fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from coupling.foam.case import (
    CaseFluid,
    ColumnCase,
    CouplingSettings,
    Numerics,
    RunControl,
    SolidBlock,
    generate_case,
    time_directories,
)
from coupling.foam.env import foam_environment
from coupling.foam.errors import FoamNotInstalledError
from coupling.foam.fields import read_field, read_internal_field, read_poly_mesh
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

RHO = 1000.0
MU = 1.0e-3
D = 1.0e-3
ALPHA_SOLID = 0.4
EPS = 1.0 - ALPHA_SOLID
Z_MIN, Z_MAX = 0.15, 0.35
HEIGHT = 0.5
CELL = 0.0025
REYNOLDS = (0.1, 1.0, 10.0, 100.0)


def ergun_gradient(u_s: float) -> float:
    """Return Ergun's pressure gradient dp/L, Pa m^-1, for superficial velocity u_s, m s^-1."""
    viscous = 150.0 * MU * (1.0 - EPS) ** 2 / (EPS**3 * D**2) * u_s
    inertial = 1.75 * RHO * (1.0 - EPS) / (EPS**3 * D) * u_s * abs(u_s)
    return viscous + inertial


def ergun_ksl(u_s: float) -> float:
    """Return Ksl, kg m^-3 s^-1, for demInterFoam's momentum equation (see module docstring)."""
    return EPS**2 * ergun_gradient(u_s) / u_s


def dem_solver_built() -> bool:
    """True when demInterFoam is built (``make openfoam`` rebuilds it when its sources change)."""
    try:
        from coupling.foam.install import solver_path

        return solver_path().is_file()
    except Exception:  # no setup module or a half-made build tree
        return False


@dataclass(frozen=True)
class ColumnResult:
    """Fields of a finished column run.

    Attributes
    ----------
    centres : ndarray, shape (N, 3)
        Cell centres, m.
    U : ndarray, shape (N, 3)
        Cell velocity (interstitial), m s^-1.
    p_rgh, p_rgh_before : ndarray, shape (N,)
        p_rgh at the end and 0.5 s earlier, Pa.
    face_z : ndarray, shape (F,)
        Heights of the internal faces, m.
    phi : ndarray, shape (F,)
        Interstitial volume flux through them, m^3 s^-1.
    face_area : float
        Face area, m^2.
    """

    centres: np.ndarray
    U: np.ndarray
    p_rgh: np.ndarray
    p_rgh_before: np.ndarray
    face_z: np.ndarray
    phi: np.ndarray
    face_area: float


def run_column(tmp_path, reynolds: float, cell: float = CELL) -> ColumnResult:
    """Generate and run the column with cells of ``cell`` m at particle Reynolds ``reynolds``."""
    u_s = reynolds * MU / (RHO * D)
    case = ColumnCase(
        width_x=cell,
        width_y=cell,
        height=HEIGHT,
        cell_size=cell,
        bottom="inlet",
        top="outlet",
        sides="empty",
        inlet_velocity=u_s,
        outlet_pressure=0.0,
        free_surface=False,
        block=SolidBlock(z_min=Z_MIN, z_max=Z_MAX, alpha_solid=ALPHA_SOLID, ksl=ergun_ksl(u_s)),
        fluid=CaseFluid(rho_water=RHO, mu_water=MU),
        run=RunControl(
            solver="demInterFoam",
            end_time=1.0,
            delta_t=0.01,
            write_interval=0.5,
            adjust_time_step=False,
        ),
        numerics=Numerics(p_tolerance=1e-10, u_tolerance=1e-10, momentum_predictor=True),
        coupling=CouplingSettings(mode="static", eps_min=0.3),
    )
    path = generate_case(case, tmp_path, f"re{reynolds:g}_dz{cell:g}")
    log = run_app("demInterFoam", path, timeout=120)
    assert "Coupling: mode static," in log.read_text()
    mesh = read_poly_mesh(path)
    (_, prev), (_, last) = time_directories(path)[-2:]
    n = mesh.n_cells
    n_internal = len(mesh.neighbour)
    face_z = mesh.face_centres_and_areas()[0][:n_internal, 2]
    phi = read_field(last / "phi").internal_values(None)[:n_internal]
    return ColumnResult(
        centres=mesh.cell_centres(),
        U=read_internal_field(last / "U", n),
        p_rgh=read_internal_field(last / "p_rgh", n),
        p_rgh_before=read_internal_field(prev / "p_rgh", n),
        face_z=face_z,
        phi=phi,
        face_area=cell**2,
    )


def block_pressure_drop(centres: np.ndarray, p_rgh: np.ndarray) -> float:
    """Return the mean p_rgh below the block minus the mean above it, Pa."""
    z = centres[:, 2]
    return float(p_rgh[z < Z_MIN].mean() - p_rgh[z > Z_MAX].mean())


@pytest.fixture(scope="module")
def columns(tmp_path_factory):
    """Run the four Reynolds numbers once; return {Re: ColumnResult}."""
    if not dem_solver_built():
        pytest.skip("demInterFoam is not built (run `make openfoam`); mode static needs it")
    root = tmp_path_factory.mktemp("ergun")
    return {re_p: run_column(root, re_p) for re_p in REYNOLDS}


@pytest.mark.parametrize("reynolds", REYNOLDS)
def test_pressure_drop_matches_ergun(columns, reynolds):
    """dp across the block is Ergun's within 3 % (and steady: changed < 1e-3 over 0.5 s)."""
    res = columns[reynolds]
    u_s = reynolds * MU / (RHO * D)
    expected = ergun_gradient(u_s) * (Z_MAX - Z_MIN)
    dp = block_pressure_drop(res.centres, res.p_rgh)
    assert dp == pytest.approx(expected, rel=0.03), f"Re={reynolds}: {dp:.6g} vs {expected:.6g} Pa"
    assert block_pressure_drop(res.centres, res.p_rgh_before) == pytest.approx(dp, rel=1e-3)


def test_regimes_are_viscous_and_inertial():
    """The Re range spans both regimes: inertial share < 2 % at Re 0.1 and > 50 % at Re 100."""
    share = []
    for re_p in (REYNOLDS[0], REYNOLDS[-1]):
        u_s = re_p * MU / (RHO * D)
        inertial = 1.75 * RHO * (1.0 - EPS) / (EPS**3 * D) * u_s**2
        share.append(inertial / ergun_gradient(u_s))
    assert share[0] < 0.02 and share[1] > 0.5


def test_continuity_with_eps(columns):
    """eps phi = U_s A on every face: phi = U_s A in clear fluid and U_s A / eps in the block."""
    for reynolds, res in columns.items():
        u_s = reynolds * MU / (RHO * D)
        z = res.face_z
        half = 0.5 * CELL
        clear = (z < Z_MIN - half) | (z > Z_MAX + half)
        block = (z > Z_MIN + half) & (z < Z_MAX - half)
        np.testing.assert_allclose(res.phi[clear], u_s * res.face_area, rtol=1e-6)
        np.testing.assert_allclose(res.phi[block], u_s * res.face_area / EPS, rtol=1e-6)


def test_interstitial_velocity_in_block_core(columns):
    """The cell velocity is U_s / eps (1e-3 relative) more than 6 cells inside the block.

    Nearer the block faces, and in the clear fluid, demInterFoam's cell-centred velocity
    oscillates around the flux value (measured at Re 100, 0.0025 m cells: -0.35 U_s and
    2.35 U_s in the cells next to the faces, still > 1e-3 off 0.12 m away after 1 s), while
    the face fluxes (test_continuity_with_eps) and the pressure are right.
    """
    margin = 6 * CELL
    for reynolds, res in columns.items():
        u_s = reynolds * MU / (RHO * D)
        z = res.centres[:, 2]
        core = (z > Z_MIN + margin) & (z < Z_MAX - margin)
        np.testing.assert_allclose(res.U[core, 2], u_s / EPS, rtol=1e-3)


def test_block_faces_cost_no_pressure_drop(tmp_path, columns):
    """On a grid twice as coarse the drop is as exact: no block-face error is left.

    Measured at Re 100: -0.024 % (dz = 0.0025 m) and -0.029 % (0.005 m); with the face 1/A
    interpolated linearly across the jump in Ksl it was -1.1 % and -2.2 % (first order).
    """
    reynolds = REYNOLDS[-1]
    u_s = reynolds * MU / (RHO * D)
    expected = ergun_gradient(u_s) * (Z_MAX - Z_MIN)
    fine_res = columns[reynolds]
    coarse_res = run_column(tmp_path, reynolds, cell=2 * CELL)
    fine = block_pressure_drop(fine_res.centres, fine_res.p_rgh) / expected - 1.0
    coarse = block_pressure_drop(coarse_res.centres, coarse_res.p_rgh) / expected - 1.0
    assert abs(fine) < 0.003
    assert abs(coarse) < 0.003

"""Dam break against the experiment of Martin & Moyce (1952), on a small 2-D grid.

A water column a wide and n^2 a = 2a high collapses in a tank 5a long. The surge front x on
the floor is compared, as Z = x / a against T = t sqrt(2 g / a) (T = n t sqrt(g / a) for
n^2 = 2), with the published front positions until the front reaches the far wall.

Measured (interFoam, a/20 and a/40 grids, which agree within 0.01 in Z): the computation
leads the experiment by 0.2-0.3 in T during the first phase (max error 18 % at T = 1.19 when
compared without a time shift), a well-known lag of the experiment's release. The tests
therefore check (1) the late phase T >= 2.3 without a shift, within 10 %; (2) the whole curve
from T = 0.84 with one fitted release delay dT <= 0.35, within 5 %; (3) the front speed
dZ/dT of the late phase, within 10 %.

The solver is ``demInterFoam`` with ``couplingProperties`` mode ``none`` when it is built,
else the stock ``interFoam`` of OpenFOAM v1912 (same VOF algorithm).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coupling.foam.case import (
    CouplingSettings,
    DamBreakCase,
    RunControl,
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

#: Martin, J. C. & Moyce, W. J. (1952), "An experimental study of the collapse of liquid
#: columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244, 312-324,
#: Table 2: surge front of the column with n^2 = 2, a = 2.25 in. The positions are the
#: quarter-inch marks Z = 1 + k/9; T = n t sqrt(g / a).
MARTIN_MOYCE_T = np.array(
    [0.41, 0.84, 1.19, 1.43, 1.63, 1.83, 1.98, 2.20, 2.32, 2.51, 2.65, 2.83, 2.98, 3.11, 3.33]
)
MARTIN_MOYCE_Z = np.array(
    [1.11, 1.22, 1.44, 1.67, 1.89, 2.11, 2.33, 2.56, 2.78, 3.00, 3.22, 3.44, 3.67, 3.89, 4.11]
)
#: The column of the experiment: a = 2.25 in (m).
COLUMN_WIDTH = 2.25 * 0.0254
TANK_LENGTH_RATIO = 5.0
CELLS_PER_A = 20
#: Largest relative error of Z allowed at each experimental point.
TOLERANCE = 0.10
#: Start of the late phase, compared without any time shift.
LATE_PHASE_T = 2.3
#: Largest release delay (in T) accepted by the shifted comparison.
MAX_RELEASE_DELAY_T = 0.35


def solver_choice() -> str:
    """Return ``"demInterFoam"`` when the project's solver is built, else ``"interFoam"``."""
    try:
        from coupling.foam.install import solver_path
    except ImportError:
        return "interFoam"
    try:
        return "demInterFoam" if solver_path().is_file() else "interFoam"
    except Exception:  # a broken or half-made build tree: use the stock solver
        return "interFoam"


def front_positions(case_dir, column_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Return (T, Z): the surge front on the floor at every written time.

    The front is the right face of the last bottom-row cell with alpha.water > 0.5 plus the
    water fraction of the next cell times its width.
    """
    mesh = read_poly_mesh(case_dir)
    centres = mesh.cell_centres()
    z_bottom = centres[:, 2].min()
    row = np.flatnonzero(np.isclose(centres[:, 2], z_bottom))
    row = row[np.argsort(centres[row, 0])]
    x = centres[row, 0]
    dx = x[1] - x[0]
    g = 9.81
    times, fronts = [], []
    for t, folder in time_directories(case_dir):
        alpha = read_internal_field(folder / "alpha.water", mesh.n_cells)[row]
        wet = np.flatnonzero(alpha > 0.5)
        i = wet.max()
        partial = alpha[i + 1] if i + 1 < len(row) else 0.0
        fronts.append(x[i] + 0.5 * dx + partial * dx)
        times.append(t * math.sqrt(2.0 * g / column_width))
    return np.array(times), np.array(fronts) / column_width


@pytest.fixture(scope="module")
def dambreak_run(tmp_path_factory):
    """Run the 2-D dam break to T = 3.4 and return (solver, T, Z)."""
    solver = solver_choice()
    a = COLUMN_WIDTH
    t_end = 3.4 / math.sqrt(2.0 * 9.81 / a)
    case = DamBreakCase(
        column_width=a,
        height_ratio=2.0,
        tank_length_ratio=TANK_LENGTH_RATIO,
        tank_height_ratio=2.5,
        cell_size=a / CELLS_PER_A,
        run=RunControl(
            solver=solver,
            end_time=t_end,
            delta_t=1e-4,
            write_interval=0.05 / math.sqrt(2.0 * 9.81 / a),
            max_co=0.5,
            max_alpha_co=0.5,
            max_delta_t=1e-3,
        ),
        coupling=CouplingSettings(mode="none"),
    )
    path = generate_case(case, tmp_path_factory.mktemp("dambreak"), "dambreak")
    run_app(solver, path, timeout=300)
    T, Z = front_positions(path, a)
    return solver, T, Z


def test_front_late_phase_within_10_percent(dambreak_run):
    """From T = 2.3 (Z > 2.7) to the last point before the wall, Z is within 10 %."""
    solver, T, Z = dambreak_run
    assert T[-1] >= MARTIN_MOYCE_T[-1]
    sim = np.interp(MARTIN_MOYCE_T, T, Z)
    assert sim.max() < TANK_LENGTH_RATIO - 1.0 / CELLS_PER_A, "front reached the far wall"
    late = MARTIN_MOYCE_T >= LATE_PHASE_T
    rel = np.abs(sim - MARTIN_MOYCE_Z) / MARTIN_MOYCE_Z
    assert rel[late].max() < TOLERANCE, f"{solver}: {_report(sim)}"


def test_front_with_release_delay_within_5_percent(dambreak_run):
    """With one fitted release delay dT <= 0.35 (19 ms), every point from T = 0.84 is within 5 %.

    The experiment lags any instantaneous-release computation in its first phase (here by
    0.2-0.3 in T, grid-independent: a/20 and a/40 agree within 0.01 in Z); this test fixes
    the time origin by the best single shift and checks the whole curve against it.
    """
    solver, T, Z = dambreak_run
    use = MARTIN_MOYCE_T >= 0.8
    shifts = np.arange(0.0, 0.5001, 0.01)
    errors = [
        np.max(
            np.abs(np.interp(MARTIN_MOYCE_T[use] - s, T, Z) - MARTIN_MOYCE_Z[use])
            / MARTIN_MOYCE_Z[use]
        )
        for s in shifts
    ]
    best = int(np.argmin(errors))
    assert shifts[best] <= MAX_RELEASE_DELAY_T, f"{solver}: delay {shifts[best]:.2f}"
    assert errors[best] < 0.05, f"{solver}: dT={shifts[best]:.2f} error {errors[best]:.3f}"


def test_front_speed_within_10_percent(dambreak_run):
    """The front speed dZ/dT over T = 2.2 ... 3.33 (least squares) is within 10 %."""
    solver, T, Z = dambreak_run
    use = MARTIN_MOYCE_T >= 2.2
    sim = np.interp(MARTIN_MOYCE_T[use], T, Z)
    k_sim = np.polyfit(MARTIN_MOYCE_T[use], sim, 1)[0]
    k_exp = np.polyfit(MARTIN_MOYCE_T[use], MARTIN_MOYCE_Z[use], 1)[0]
    assert k_sim == pytest.approx(k_exp, rel=TOLERANCE), f"{solver}: {k_sim:.3f} vs {k_exp:.3f}"


def _report(sim: np.ndarray) -> str:
    """Return 'T: simulated/experimental Z' pairs for an assertion message."""
    return ", ".join(
        f"T={t:.2f}: {s:.3f}/{e:.2f}"
        for t, s, e in zip(MARTIN_MOYCE_T, sim, MARTIN_MOYCE_Z, strict=True)
    )


def test_front_starts_at_column_and_advances(dambreak_run):
    """At T = 0 the front is at x = a; it then moves monotonically downstream."""
    _, T, Z = dambreak_run
    assert T[0] == 0.0
    assert Z[0] == pytest.approx(1.0, abs=1.0 / CELLS_PER_A)
    assert np.all(np.diff(Z) >= -1.0 / CELLS_PER_A)

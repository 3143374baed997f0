"""Hindered settling of a suspension: the coupled CFD-DEM run against Richardson-Zaki.

Model exercised: the *coupled* one (:class:`coupling.runs.coupled_driver.CoupledRun`, demInterFoam
in exchange mode), not the quiescent model. A closed 1-D column of viscous liquid (one fluid
cell across, slip sides, walls at top and bottom; the ``column`` case kind through
:class:`ClosedColumnRun`) holds a uniform suspension of 960 glass spheres (d = 1 mm) at solid
fractions phi = 0.1, 0.2, 0.3: a seeded, jittered simple-cubic lattice, 4 x 4 per layer, 4
layers per cell, mapped by the ``kernel`` void fraction (width 2 cells). The ``divided``
map gives 45 % too fast a settling at phi = 0.3: the spheres move less than a gap in 40 ms,
so no sphere crosses a cell face, d(eps)/dt is zero and the fluid's continuity (model A:
``d(eps)/dt + div(eps u) = 0``) makes no return flow; the kernel's continuous weights do.
It is not a periodic box: the solver has no periodic column with a mean-pressure-gradient
correction, so the closed column's middle (more than 3 cells from either end) is the uniform
suspension, where the return flow through the cells keeps the volume flux zero, as in a
batch-settling experiment.

Reference (Richardson & Zaki 1954): the suspension settles at ``U = w_t eps^n`` with
``eps = 1 - phi`` and the isolated terminal velocity ``w_t``; ``n`` from Rowe (1987),
``n = (4.7 + 0.41 Re^0.75) / (1 + 0.175 Re^0.75)``, Re = rho w_t d / mu. Here Re = 0.08, so
n = 4.64 (Garside & Al-Dibouni 1977 give 5.08 there: their fit of the same data is 17 % lower
at phi = 0.3; the drag law of the scene, Di Felice (1994), implies n = 4.67 and a creeping
drag of 0.96 Stokes, so the model sits 4-6 % above Rowe). Asserted: the mean vertical
velocity of the spheres in the middle of the column, averaged over 20-40 ms (tau_p = 1.4 ms),
within 10 % of Rowe's Richardson-Zaki value at each phi (measured: +0.4 %, +1.1 %, +1.4 %
at phi = 0.1, 0.2, 0.3; wall 4.0, 5.4, 8.8 s).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from coupling.foam.case import ColumnCase
from coupling.runs.coupled_driver import CoupledRun
from coupling.scene.schema import scene_from_dict

RHO, MU, RHO_S, G_ACC = 1000.0, 0.1, 2500.0, 9.81
D = 1.0e-3
N_SIDE, N_LAYERS = 4, 60
LAYERS_PER_CELL = 4
PHIS = (0.1, 0.2, 0.3)
SEED = 20240514


class ClosedColumnRun(CoupledRun):
    """:class:`CoupledRun` on the ``column`` case kind: walls top and bottom, slip sides."""

    def fluid_case(self):
        """The closed column with the slope case's fluid, run and coupling settings."""
        base = super().fluid_case()
        ext = self.scene.domain.extent
        return ColumnCase(
            width_x=float(ext[0]),
            width_y=float(ext[1]),
            height=float(ext[2]),
            cell_size=self.cfg.cell_size,
            bottom="wall",
            top="wall",
            sides="slip",
            free_surface=False,
            fluid=base.fluid,
            run=base.run,
            coupling=base.coupling,
        )


def stokes_terminal_velocity():
    """Isolated terminal velocity, m s^-1 (Schiller-Naumann; Re = 0.08 here)."""
    from coupling.physics.checks import terminal_velocity

    return terminal_velocity(D, RHO_S, RHO, MU, G_ACC)


def rowe_exponent(re):
    """Richardson-Zaki exponent of Rowe (1987)."""
    return (4.7 + 0.41 * re**0.75) / (1.0 + 0.175 * re**0.75)


def garside_exponent(re):
    """Richardson-Zaki exponent of Garside & Al-Dibouni (1977)."""
    return (5.1 + 0.27 * re**0.9) / (1.0 + 0.1 * re**0.9)


def richardson_zaki(phi, exponent=rowe_exponent):
    """Hindered settling velocity w_t (1 - phi)^n, m s^-1."""
    w = stokes_terminal_velocity()
    re = RHO * w * D / MU
    return w * (1.0 - phi) ** exponent(re)


def suspension_scene(phi, end=0.04, seed=SEED, cells_per_block=1, kernel_blocks=2.0):
    """The column holding a jittered lattice suspension of solid fraction ``phi``.

    The column is ``N_SIDE`` lattice spacings ``a`` wide; a block of ``LAYERS_PER_CELL`` a is
    cut into ``cells_per_block`` cells per axis, and the kernel is ``kernel_blocks`` blocks
    wide (default: one cell across, a kernel of two cells). Returns the scene, the block edge
    (m) and the column height (m).
    """
    a = D * (math.pi / (6.0 * phi)) ** (1.0 / 3.0)  # lattice spacing
    width = N_SIDE * a
    block = LAYERS_PER_CELL * a
    height = (N_LAYERS // LAYERS_PER_CELL + 2) * block  # two clear blocks on top
    rng = np.random.default_rng(seed)
    jitter = 0.2 * (a - D)
    bodies = []
    for k in range(N_LAYERS):
        for j in range(N_SIDE):
            for i in range(N_SIDE):
                p = (np.array([i, j, k]) + 0.5) * a + rng.uniform(-jitter, jitter, 3)
                bodies.append({"position": [float(x) for x in p], "diameter": D})
    walls = [
        {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]},
        {"name": "x0", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
        {"name": "x1", "kind": "plane", "point": [width, 0, 0], "normal": [-1, 0, 0]},
        {"name": "y0", "kind": "plane", "point": [0, 0, 0], "normal": [0, 1, 0]},
        {"name": "y1", "kind": "plane", "point": [0, width, 0], "normal": [0, -1, 0]},
    ]
    data = {
        "name": f"hindered_settling_phi{round(100 * phi)}",
        "fluid": "coupled",
        "gravity": [0, 0, -G_ACC],
        "domain": {"lower": [0, 0, 0], "upper": [width, width, height]},
        "material": {
            "density": RHO_S,
            "youngs_modulus": 1e7,
            "poisson_ratio": 0.3,
            "restitution": 0.1,
        },
        "walls": walls,
        "particles": {"source": "explicit", "bodies": bodies},
        "time": {"end": end, "output_interval": 0.0025, "impact_velocity": 0.05},
        "fluid_properties": {
            "water_level": height,
            "density": RHO,
            "viscosity": MU,
            "drag_law": "di_felice",
            "added_mass": 0.5,
        },
        "coupled": {
            "mode": "unresolved",
            "cell_size": block / cells_per_block,
            "fluid_dt": 2.5e-4,
            "fluid_steps_per_macro": 1,
            "free_surface": False,
            "void_fraction": "kernel",
            "kernel_width": kernel_blocks * block,
            "eps_min": 0.3,
        },
    }
    return scene_from_dict(data, Path(__file__)), block, height


def settling_velocity(root, phi, cells_per_block=1, kernel_blocks=2.0):
    """Mean vz (m/s) of the spheres in the column's middle, 20-40 ms; and the wall time."""
    from dem.output import read_particle_file

    scene, cell, height = suspension_scene(
        phi, cells_per_block=cells_per_block, kernel_blocks=kernel_blocks
    )
    t0 = time.monotonic()
    name = f"phi{phi:g}_n{cells_per_block}_k{kernel_blocks:g}"
    h5 = ClosedColumnRun(scene, root / name, vtk=False).run()
    wall = time.monotonic() - t0
    part = read_particle_file(h5)
    late = part.time >= 0.02 - 1e-12
    z = part.position[late, :, 2]
    vz = part.velocity[late, :, 2]
    top = (N_LAYERS // LAYERS_PER_CELL) * cell
    middle = (z > 3 * cell) & (z < top - 3 * cell)
    return float(vz[middle].mean()), wall


@pytest.fixture(scope="module")
def velocities(solver_built, tmp_path_factory):
    """{phi: (mean settling velocity, wall time)} for the three suspensions."""
    root = tmp_path_factory.mktemp("hindered")
    return {phi: settling_velocity(root, phi) for phi in PHIS}


def test_reference_values():
    """w_t = 7.96 mm/s (Stokes 8.18, less 2.6 %) at Re = 0.08; Rowe's n = 4.64, G&A-D's 5.08."""
    w = stokes_terminal_velocity()
    re = RHO * w * D / MU
    assert w == pytest.approx((RHO_S - RHO) * G_ACC * D**2 / (18 * MU) / 1.0264, rel=1e-3)
    assert re == pytest.approx(0.0796, rel=1e-3)
    assert rowe_exponent(re) == pytest.approx(4.64, abs=0.01)
    assert garside_exponent(re) == pytest.approx(5.08, abs=0.01)
    assert rowe_exponent(0.0) == 4.7 and garside_exponent(0.0) == 5.1


@pytest.mark.openfoam
@pytest.mark.parametrize("phi", PHIS)
def test_settling_velocity_matches_richardson_zaki(velocities, phi):
    """The suspension's mean settling velocity is Rowe's w_t eps^n within 10 %."""
    v, _ = velocities[phi]
    assert -v == pytest.approx(richardson_zaki(phi), rel=0.10)


@pytest.mark.openfoam
def test_hindrance_grows_with_concentration(velocities):
    """Denser suspensions settle slower: about 2x from phi = 0.1 to 0.3 (eps^4.64 ratio)."""
    v = [-velocities[phi][0] for phi in PHIS]
    assert v[0] > v[1] > v[2] > 0.0
    assert v[0] / v[2] == pytest.approx((0.9 / 0.7) ** 4.64, rel=0.10)


# ------------------------------------------------------------------ grain-sized cells (issue 17)
#: (phi, cells per block, kernel in blocks) of the grain-sized cells: cell / d = 0.92 and
#: 0.46 (phi 0.2), 0.80 (phi 0.3), kernel 2.76 d and 2.41 d.
GRAIN_SIZED = ((0.2, 6, 0.5), (0.2, 12, 0.5), (0.3, 6, 0.5))


@pytest.mark.openfoam
@pytest.mark.parametrize(("phi", "cells", "kernel"), GRAIN_SIZED)
def test_grain_sized_cells_settle_as_the_coarse_cells(
    velocities, solver_built, tmp_path, phi, cells, kernel
):
    """Cells of 0.46-0.92 d with a kernel of 2.4-2.8 d (the slope's regime): the suspension
    settles at the coarse-cell speed within 2 % and at Richardson-Zaki's within 3 % (measured:
    +1.0 / +0.8 % at phi = 0.2 and +1.3 % at phi = 0.3, the 5.5 d / 4.8 d cells: +1.1 / +1.4 %)."""
    v, _ = settling_velocity(tmp_path, phi, cells, kernel)
    assert v == pytest.approx(velocities[phi][0], rel=0.02)
    assert -v == pytest.approx(richardson_zaki(phi), rel=0.03)


@pytest.mark.openfoam
def test_a_kernel_of_under_two_diameters_is_outside_the_regime(solver_built, tmp_path):
    """A kernel of 1.38 d on cells of 0.92 d settles measurably fast (+6.8 %): the filtered
    solid fraction still sees single grains, which is why the coupling checks ask for a kernel
    of at least 2 d_max (coupling.physics.checks.KERNEL_MIN_D)."""
    v, _ = settling_velocity(tmp_path, 0.2, 6, 0.25)
    assert -v / richardson_zaki(0.2) - 1.0 > 0.04

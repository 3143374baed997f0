"""Packed and fluidised bed: the coupled CFD-DEM run against Ergun (1952) and the bed weight.

A 1-D column (one 4 mm fluid cell across, slip sides, 14 cells high) of water with a fixed
inlet velocity U_s at the bottom and a fixed-pressure outlet at the top, run by
:class:`coupling.runs.coupled_driver.CoupledRun` with demInterFoam in exchange mode. The slope
case kind has no inlet, so the test uses :class:`ColumnRun`, a subclass whose
``fluid_case`` returns the ``column`` kind of :mod:`coupling.foam.case` with the same fluid,
run and coupling settings. The bed is a simple-cubic lattice of 512 glass spheres
(d = 1 mm, 4 x 4 per layer, 32 layers, eps = 1 - pi/6 = 0.476) resting on a DEM-only floor
8 mm above the inlet; the drag law is ``gidaspow`` (Ergun below eps = 0.8), the void
fraction ``divided`` with cell faces between lattice layers, so the bed cells hold exactly
eps = 1 - pi/6.

Closed forms (Ergun; U_s superficial, eps bed fluid fraction):

    G(U_s) = 150 mu (1 - eps)^2 U_s / (eps^3 d^2) + 1.75 rho (1 - eps) U_s^2 / (eps^3 d)
    G(U_mf) = (1 - eps) (rho_s - rho) g           (bed weight per bed volume, buoyant)

giving U_mf = 15.1 mm/s (Re_mf = 15). Checks:

* fixed bed (U_s = 0.3, 0.6, 0.9 U_mf): the p_rgh gradient in the bed core (cells more
  than 2 cells from either bed face) is Ergun's within 5 % (measured: 0.1 %), and so is the
  drop across the whole bed, from the clear cell below it to the clear cell above it (both
  faces included);
* faces (issue 17): a bed of 16 layers (4 cells) has the same whole-bed drop within 5 % at
  the three velocities, and at 0.6 U_mf within 1 % whatever the fluid time step
  (1e-3 / 1e-4 / 1e-5 s, one 1 ms coupling interval). demInterFoam lost about one bed
  cell's drop at the two faces before it treated the drag as the series resistance of the
  half cells (foamcase_templates/solver/demInterFoam/faceDrag.H): -8.3 / -8.9 / -9.8 %
  at the three velocities, -12.4 / -7.0 / -3.4 % at the three time steps;
* minimum fluidisation: the quadratic ``a U + b U^2`` fitted to the three measured core
  gradients reaches the buoyant bed weight per volume at U_mf within 10 % of Ergun's;
* fluidised (U_s = 1.4 and 1.8 U_mf): the bed lifts off its floor, and the p_rgh drop across
  the whole column, averaged over 30-80 ms, is the buoyant bed weight per area,
  N (rho_s - rho) V_p g / A = 246.6 Pa, within 10 % (it plateaus: the fixed bed's Ergun drop
  would be 1.5-2.2 times that).

Measured (2 shared cores): core gradient / Ergun 1.014, 1.012, 0.993 at 0.3, 0.6, 0.9 U_mf
(whole-bed drop 1.012, 1.010, 0.992, before the face fix 0.973, 0.966, 0.945; 16 layers:
0.997, 0.998, 0.997, and 0.997, 0.999, 1.000 at dt 1e-3, 1e-4, 1e-5 s);
fitted U_mf 15.28 mm/s against Ergun's 15.15 (+0.9 %; Wen-Yu's correlation: 7.97 mm/s, for
its implied eps_mf ~ 0.42); fluidised drop / weight 1.015 and 0.986. Wall 2-3 s per fixed
run, 8 s per fluidised run (plus the first run's JIT compile).

Numerics that matter (measured; see docs/coupling_validation.md): a coupling interval of
0.25 ms. At 1 ms the fixed bed is right but the lifted bed blows up within 20 ms (bed speed
1 m/s) although :func:`coupling.physics.checks.check_coupling` reports it stable
(|G| = 0.57, limit 5.9 ms). Contacts E = 1e7 Pa, restitution 0.1 (E = 1e6 makes the bed's
own settling oscillate into the same instability).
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

RHO, MU, RHO_S, G_ACC = 1000.0, 1.0e-3, 2500.0, 9.81
LATTICE = 1.0e-3  # sphere spacing, m
D = LATTICE * (1.0 - 1e-6)  # diameter: a hair under the spacing (no initial overlap)
CELL = 4.0 * LATTICE
N_SIDE, N_LAYERS = 4, 32
FLOOR = 2 * CELL  # DEM floor height, m (the fluid has no floor there)
HEIGHT = 14 * CELL
EPS = 1.0 - math.pi / 6.0 * (D / LATTICE) ** 3
BED_TOP = FLOOR + N_LAYERS * LATTICE


class ColumnRun(CoupledRun):
    """:class:`CoupledRun` on the ``column`` case kind: inlet at the bottom, outlet on top.

    Parameters
    ----------
    scene, out_dir, **kwargs
        As :class:`CoupledRun`.
    inlet_velocity : float
        Superficial upward velocity at the inlet, m s^-1.
    """

    def __init__(self, scene, out_dir, *, inlet_velocity, **kwargs):
        self.inlet_velocity = float(inlet_velocity)
        super().__init__(scene, out_dir, **kwargs)

    def fluid_case(self):
        """The column case with the slope case's fluid, run and coupling settings."""
        base = super().fluid_case()
        ext = self.scene.domain.extent
        return ColumnCase(
            width_x=float(ext[0]),
            width_y=float(ext[1]),
            height=float(ext[2]),
            cell_size=self.cfg.cell_size,
            bottom="inlet",
            top="outlet",
            sides="slip",
            inlet_velocity=self.inlet_velocity,
            free_surface=False,
            fluid=base.fluid,
            run=base.run,
            coupling=base.coupling,
        )


def ergun_gradient(u_s, eps=EPS):
    """Ergun's frictional pressure gradient, Pa m^-1, at superficial velocity u_s (m s^-1)."""
    a = 150.0 * MU * (1.0 - eps) ** 2 / (eps**3 * D**2)
    b = 1.75 * RHO * (1.0 - eps) / (eps**3 * D)
    return a * u_s + b * u_s * abs(u_s)


def bed_weight_gradient(eps=EPS):
    """Buoyant bed weight per bed volume, (1 - eps)(rho_s - rho) g, Pa m^-1."""
    return (1.0 - eps) * (RHO_S - RHO) * G_ACC


def ergun_minimum_fluidisation(eps=EPS):
    """U_mf, m s^-1, where Ergun's gradient equals the buoyant bed weight per volume."""
    a = 150.0 * MU * (1.0 - eps) ** 2 / (eps**3 * D**2)
    b = 1.75 * RHO * (1.0 - eps) / (eps**3 * D)
    c = bed_weight_gradient(eps)
    return (-a + math.sqrt(a * a + 4.0 * b * c)) / (2.0 * b)


def wen_yu_minimum_fluidisation():
    """U_mf of the Wen & Yu (1966) correlation Re_mf = sqrt(33.7^2 + 0.0408 Ar) - 33.7."""
    ar = RHO * (RHO_S - RHO) * G_ACC * D**3 / MU**2
    return (math.sqrt(33.7**2 + 0.0408 * ar) - 33.7) * MU / (RHO * D)


def bed_scene(
    end,
    n_layers=N_LAYERS,
    fluid_dt=2.5e-4,
    steps_per_macro=1,
    cell=CELL,
    void_fraction="divided",
    kernel_width=None,
    shift=0.0,
):
    """The lattice bed scene, ``end`` s long, ``n_layers`` layers high, fluid step ``fluid_dt``.

    ``cell`` (m) is the fluid cell (the column stays ``CELL`` wide), ``void_fraction`` and
    ``kernel_width`` (m) the map, ``shift`` (m) raises the floor and the bed off the cell faces.
    """
    floor = FLOOR + shift
    bodies = [
        {
            "position": [(i + 0.5) * LATTICE, (j + 0.5) * LATTICE, floor + (k + 0.5) * LATTICE],
            "diameter": D,
        }
        for k in range(n_layers)
        for j in range(N_SIDE)
        for i in range(N_SIDE)
    ]
    walls = [
        {"name": "floor", "kind": "plane", "point": [0, 0, floor], "normal": [0, 0, 1]},
        {"name": "x0", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
        {"name": "x1", "kind": "plane", "point": [CELL, 0, 0], "normal": [-1, 0, 0]},
        {"name": "y0", "kind": "plane", "point": [0, 0, 0], "normal": [0, 1, 0]},
        {"name": "y1", "kind": "plane", "point": [0, CELL, 0], "normal": [0, -1, 0]},
    ]
    data = {
        "name": "packed_bed",
        "description": "simple-cubic bed of 1 mm glass spheres in a 1-D water column",
        "fluid": "coupled",
        "gravity": [0, 0, -G_ACC],
        "domain": {"lower": [0, 0, 0], "upper": [CELL, CELL, HEIGHT]},
        "material": {
            "density": RHO_S,
            "youngs_modulus": 1e7,
            "poisson_ratio": 0.3,
            "restitution": 0.1,
        },
        "walls": walls,
        "particles": {"source": "explicit", "bodies": bodies},
        "time": {"end": end, "output_interval": 0.01, "impact_velocity": 0.1},
        "fluid_properties": {
            "water_level": HEIGHT,
            "density": RHO,
            "viscosity": MU,
            "drag_law": "gidaspow",
            "added_mass": 0.0,
        },
        "coupled": {
            "mode": "unresolved",
            "cell_size": cell,
            "fluid_dt": fluid_dt,
            "fluid_steps_per_macro": steps_per_macro,
            "free_surface": False,
            "void_fraction": void_fraction,
            "eps_min": 0.3,
        },
    }
    if kernel_width is not None:
        data["coupled"]["kernel_width"] = kernel_width
    return scene_from_dict(data, Path(__file__))


#: Fixed-bed and fluidised superficial velocities, as fractions of Ergun's U_mf.
FIXED_FRACTIONS = (0.3, 0.6, 0.9)
FLUIDISED_FRACTIONS = (1.4, 1.8)
CORE_CELLS = slice(4, 8)  # bed cells k = 2..9; the core is 2 cells from either face
SHORT_LAYERS = 16  # the face test's bed: 16 d high, 4 cells
#: Fluid time steps of the face test and fluid steps per macro step (1 ms each).
DT_SERIES = ((1e-3, 1), (1e-4, 10), (1e-5, 100))
DT_FRACTION = 0.6


def run_bed(
    root,
    u_s,
    end,
    average_from,
    n_layers=N_LAYERS,
    fluid_dt=2.5e-4,
    steps_per_macro=1,
    **grid,
):
    """Run the bed at ``u_s`` (m/s) and return its time-averaged pressures.

    Parameters
    ----------
    root : pathlib.Path
        Folder for the run.
    u_s : float
        Superficial inlet velocity, m s^-1.
    end, average_from : float
        Run length and start of the averaging, s.
    n_layers : int
        Lattice layers of the bed (``N_LAYERS``: the core is ``CORE_CELLS``; otherwise the
        bed cells more than one cell from either face).
    fluid_dt : float
        Fluid time step, s.
    steps_per_macro : int
        Fluid steps per coupling interval.
    **grid
        ``cell``, ``void_fraction``, ``kernel_width``, ``shift`` of :func:`bed_scene`.

    Returns
    -------
    dict
        ``core_gradient`` (Pa/m, the slope of p_rgh over the core cells), ``drop`` (Pa,
        p_rgh of the bottom cell minus the top cell), ``bed_drop`` (Pa, p_rgh of the clear
        cell below the bed minus the clear cell above it: the whole bed with both faces),
        all averaged over the macro steps from ``average_from`` s on; ``lift`` (m, the
        bed's mean rise), ``wall_s``; ``profile`` ((nz,) the averaged p_rgh of each layer of
        cells, Pa) and ``z`` ((nz,) their heights, m).
    """
    from coupling.foam.exchange import ExchangeChannel
    from dem.output import read_particle_file

    cell = grid.get("cell", CELL)
    nz = round(HEIGHT / cell)
    z = (np.arange(nz) + 0.5) * cell
    p_rgh = []
    real = ExchangeChannel.read_step

    def read_step(self, step, timeout, peer=None):
        header, fields = real(self, step, timeout, peer)
        if self.folder.name == "to_dem" and header.time >= average_from - 1e-12:
            layers = fields["p"].reshape(nz, -1).mean(axis=1)  # x fastest, then y, then z
            p_rgh.append(layers - RHO * G_ACC * (HEIGHT - z))
        return header, fields

    t0 = time.monotonic()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ExchangeChannel, "read_step", read_step)
        scene = bed_scene(end, n_layers, fluid_dt, steps_per_macro, **grid)
        tag = "".join(f"_{k}{v}" for k, v in sorted(grid.items()))
        out = root / f"u{u_s:.5f}_n{n_layers}_dt{fluid_dt:g}{tag}"
        run = ColumnRun(scene, out, inlet_velocity=u_s, vtk=False)
        h5 = run.run()
    wall = time.monotonic() - t0
    mean = np.mean(p_rgh, axis=0)
    if grid:
        return {"profile": mean, "z": z, "wall_s": wall, "n_samples": len(p_rgh)}
    below = round(FLOOR / CELL) - 1  # the clear cells next to the bed faces
    above = below + 1 + math.ceil(n_layers * LATTICE / CELL - 1e-9)
    core = CORE_CELLS if n_layers == N_LAYERS else slice(below + 2, above - 1)
    slope = np.polyfit(z[core], mean[core], 1)[0]
    zb = read_particle_file(h5).position[:, :, 2].mean(axis=1)
    return {
        "core_gradient": -float(slope),
        "drop": float(mean[0] - mean[-1]),
        "bed_drop": float(mean[below] - mean[above]),
        "lift": float(zb[-1] - zb[0]),
        "wall_s": wall,
        "n_samples": len(p_rgh),
    }


@pytest.fixture(scope="module")
def bed_runs(solver_built, tmp_path_factory):
    """The three fixed-bed runs and the fluidised one: {fraction of U_mf: result}."""
    root = tmp_path_factory.mktemp("packed_bed")
    u_mf = ergun_minimum_fluidisation()
    out = {f: run_bed(root, f * u_mf, end=0.03, average_from=0.015) for f in FIXED_FRACTIONS}
    for f in FLUIDISED_FRACTIONS:
        out[f] = run_bed(root, f * u_mf, end=0.08, average_from=0.03)
    return out


def test_closed_forms():
    """Ergun's U_mf for the lattice bed, and the regime: Re_mf = 15 (both terms matter)."""
    u_mf = ergun_minimum_fluidisation()
    assert ergun_gradient(u_mf) == pytest.approx(bed_weight_gradient(), rel=1e-12)
    assert u_mf == pytest.approx(0.015146, rel=1e-4)
    inertial = 1.75 * RHO * (1 - EPS) / (EPS**3 * D) * u_mf**2
    assert 0.1 < inertial / ergun_gradient(u_mf) < 0.5
    # Wen & Yu's correlation implies a denser bed (eps_mf ~ 0.42): half the lattice's U_mf
    assert wen_yu_minimum_fluidisation() == pytest.approx(0.00797, rel=1e-3)


@pytest.fixture(scope="module")
def short_bed_runs(solver_built, tmp_path_factory):
    """The 16-layer bed: {("u", fraction of U_mf): result} and {("dt", fluid dt): result}."""
    root = tmp_path_factory.mktemp("packed_bed_faces")
    u_mf = ergun_minimum_fluidisation()
    out = {}
    for f in FIXED_FRACTIONS:
        out["u", f] = run_bed(root, f * u_mf, end=0.03, average_from=0.015, n_layers=SHORT_LAYERS)
    for dt, steps in DT_SERIES:
        out["dt", dt] = run_bed(
            root,
            DT_FRACTION * u_mf,
            end=0.03,
            average_from=0.015,
            n_layers=SHORT_LAYERS,
            fluid_dt=dt,
            steps_per_macro=steps,
        )
    return out


@pytest.mark.openfoam
@pytest.mark.parametrize("fraction", FIXED_FRACTIONS)
def test_fixed_bed_gradient_matches_ergun(bed_runs, fraction):
    """Below U_mf the bed stays put; its core gradient and whole-bed drop are Ergun's (5 %)."""
    res = bed_runs[fraction]
    u_s = fraction * ergun_minimum_fluidisation()
    assert abs(res["lift"]) < 0.05 * LATTICE
    assert res["core_gradient"] == pytest.approx(ergun_gradient(u_s), rel=0.05)
    expected = ergun_gradient(u_s) * N_LAYERS * LATTICE
    assert res["bed_drop"] == pytest.approx(expected, rel=0.05)


@pytest.mark.openfoam
@pytest.mark.parametrize("fraction", FIXED_FRACTIONS)
def test_short_bed_drop_includes_its_faces(short_bed_runs, fraction):
    """A bed only 4 cells high: the drop across it, both faces included, is Ergun's (5 %).

    Its two faces are half the bed: losing the drop of a half cell at each face (the old
    interpolated face 1/A) would show here as -25 %.
    """
    res = short_bed_runs["u", fraction]
    u_s = fraction * ergun_minimum_fluidisation()
    assert abs(res["lift"]) < 0.05 * LATTICE
    expected = ergun_gradient(u_s) * SHORT_LAYERS * LATTICE
    assert res["bed_drop"] == pytest.approx(expected, rel=0.05)


@pytest.mark.openfoam
def test_short_bed_drop_is_independent_of_the_fluid_time_step(short_bed_runs):
    """dt = 1e-3, 1e-4, 1e-5 s: the steady whole-bed drop agrees within 1 % (and is Ergun's)."""
    drops = np.array([short_bed_runs["dt", dt]["bed_drop"] for dt, _ in DT_SERIES])
    expected = ergun_gradient(DT_FRACTION * ergun_minimum_fluidisation()) * SHORT_LAYERS * LATTICE
    assert drops.max() / drops.min() - 1.0 < 0.01, drops
    np.testing.assert_allclose(drops, expected, rtol=0.05)


@pytest.mark.openfoam
def test_minimum_fluidisation_velocity(bed_runs):
    """The fitted fixed-bed curve reaches the bed weight within 10 % of Ergun's U_mf."""
    u = np.array([f * ergun_minimum_fluidisation() for f in FIXED_FRACTIONS])
    grad = np.array([bed_runs[f]["core_gradient"] for f in FIXED_FRACTIONS])
    a, b = np.linalg.lstsq(np.stack([u, u * u], axis=1), grad, rcond=None)[0]
    c = bed_weight_gradient()
    u_mf = (-a + math.sqrt(a * a + 4.0 * b * c)) / (2.0 * b)
    assert u_mf == pytest.approx(ergun_minimum_fluidisation(), rel=0.10)


@pytest.mark.openfoam
@pytest.mark.parametrize("fraction", FLUIDISED_FRACTIONS)
def test_fluidised_bed_carries_its_weight(bed_runs, fraction):
    """Above U_mf the bed lifts and the column's p_rgh drop is the buoyant bed weight."""
    res = bed_runs[fraction]
    n = N_SIDE * N_SIDE * N_LAYERS
    weight = n * (RHO_S - RHO) * math.pi / 6.0 * D**3 * G_ACC / CELL**2
    assert res["lift"] > 0.2 * LATTICE
    assert res["drop"] == pytest.approx(weight, rel=0.10)
    # a plateau: the fixed bed would need 1.5 (U = 1.4 U_mf) to 2.2 (1.8 U_mf) times as much
    fixed = ergun_gradient(fraction * ergun_minimum_fluidisation()) * (BED_TOP - FLOOR)
    assert fixed > 1.5 * weight


# ------------------------------------------------------------------ grain-sized cells (issue 17)
#: (cell / d, kernel width / d) of the grain-sized cells validated against the coarse cells.
GRAIN_SIZED = ((1.0, 2.0), (1.0, 3.0), (0.5, 3.0))
#: The bed raised by this fraction of d so that its faces and layers sit off the cell faces.
GRAIN_SHIFT = 0.37 * LATTICE


def grain_sized_bed(root, cell_d, kernel_d=None, void_fraction="kernel"):
    """The fixed bed at 0.6 U_mf on cells of ``cell_d`` d (kernel ``kernel_d`` d): the drop
    across the whole bed (clear water 2.4 mm below it to clear water 6 mm above it, p_rgh
    interpolated) and the core gradient (cells more than 8 d inside either face), each over
    Ergun's."""
    u_s = 0.6 * ergun_minimum_fluidisation()
    kernel = None if kernel_d is None else kernel_d * D
    r = run_bed(
        root,
        u_s,
        end=0.03,
        average_from=0.015,
        cell=cell_d * LATTICE,
        void_fraction=void_fraction,
        kernel_width=kernel,
        shift=GRAIN_SHIFT,
    )
    z, p = r["z"], r["profile"]
    bottom = FLOOR + GRAIN_SHIFT
    top = bottom + N_LAYERS * LATTICE
    drop = np.interp(FLOOR - 2e-3, z, p) - np.interp(top + 6e-3, z, p)
    core = (z > bottom + 8 * LATTICE) & (z < top - 8 * LATTICE)
    slope = -np.polyfit(z[core], p[core], 1)[0]
    return drop / (ergun_gradient(u_s) * N_LAYERS * LATTICE), slope / ergun_gradient(u_s)


@pytest.mark.openfoam
@pytest.mark.parametrize(("cell_d", "kernel_d"), GRAIN_SIZED)
def test_grain_sized_cells_with_a_kernel_keep_ergun(solver_built, tmp_path, cell_d, kernel_d):
    """Cells of 0.5-1 d with a kernel of 2-3 d (the slope's regime: 0.1 m cells for 40-120 mm
    grains): the whole-bed drop within 5 % of Ergun and the core gradient within 3 %, as on
    the 4 d cells above (measured: drop -2.1 / -3.2 / -2.9 %, core +1.4 / +1.5 / +1.5 %;
    the kernel smears the two faces over its width, and Ergun's (1 - eps)^2 / eps^3 is convex,
    so the error grows with kernel width over bed height: here 2-3 d over 32 d)."""
    drop, core = grain_sized_bed(tmp_path, cell_d, kernel_d)
    assert drop == pytest.approx(1.0, abs=0.05)
    assert core == pytest.approx(1.0, abs=0.03)


@pytest.mark.openfoam
def test_grain_sized_cells_without_a_wide_kernel_are_wrong(solver_built, tmp_path):
    """Outside the regime the coupling checks accept: the per-sphere ``divided`` map on cells
    of one d (cells alternate between nearly full and nearly empty of solid: the core drag
    was +125 % in one run, which lifts the bed at 0.6 U_mf, so the drop then reads -55 % or
    +48 % by when it lifts), and a kernel of 1.5 d on cells of 0.5 d (drop +11 %, core +13 %)."""
    drop, core = grain_sized_bed(tmp_path, 1.0, void_fraction="divided")
    assert max(abs(drop - 1.0), abs(core - 1.0)) > 0.2, (drop, core)
    drop, core = grain_sized_bed(tmp_path, 0.5, 1.5)
    assert drop > 1.05 and core > 1.05, (drop, core)

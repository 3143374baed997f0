"""Resolved mode: a single sphere settling in a closed box of viscous liquid, 8 cells per d.

Case (:mod:`coupling.physics.settling_validation`,
``scenes/examples/resolved_settling_sphere.toml``):
d = 10 mm, rho_s = 2000 kg/m^3 in a liquid of 1000 kg/m^3 and 0.25 Pa s, closed box
6 d x 6 d x 9 d, released from rest 2 d below the lid. Reference: the Schiller-Naumann
terminal velocity (w_inf = 0.1451 m/s, Re = 5.8) times Di Felice's (1996) wall factor for a
tube of 1.106 times the box side (the creeping-flow equivalence of a square duct, Happel &
Brenner): 0.7637, so w_ref = 0.1108 m/s (:mod:`coupling.physics.wall_factor`). Asserted: the mean
speed over t = 0.3-0.4 s (fallen 3-4 d, over 10 relaxation times) within 10 % of w_ref, on
a plateau (speed changing by less than 2 % across the window: the viscous approach still
adds about 1 %), and the fluid force then carrying the weight within 2 %. Measured numbers:
``docs/bench/resolved_settling.md`` (bench/resolved_settling.py) and
``docs/coupling_validation.md``.

The fast tests check the pieces: the wall factors against each other and their limits, the
1-D model behind the forcing map's growth (:data:`coupling.physics.resolved_forces.SURFACE_SHIFT`),
the forcing map (no eps floor, exact grown volume) and the force at rest (buoyancy only) and
under acceleration (the inside fluid's momentum).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from coupling.physics.resolved_forces import SURFACE_SHIFT, ResolvedForces
from coupling.physics.void_fraction import UniformGrid, VoidFraction
from coupling.physics.wall_factor import (
    di_felice_exponent,
    di_felice_factor,
    haberman_sayre_factor,
    settling_reference,
    square_duct_equivalent_diameter,
)


# ----------------------------------------------------------------------------- wall factors
def test_di_felice_meets_haberman_sayre_in_creeping_flow():
    for lam, tol in ((0.05, 0.004), (0.1, 0.004), (1 / 6, 0.003), (0.2, 0.008), (0.3, 0.031)):
        ratio = di_felice_factor(lam, 0.0) / haberman_sayre_factor(lam)
        assert abs(ratio - 1.0) < tol, (lam, ratio)
    assert haberman_sayre_factor(0.0) == 1.0 and di_felice_factor(0.0, 50.0) == 1.0
    # Di Felice's exponent runs from 3.3 (viscous) to 0.85 (inertial)
    assert di_felice_exponent(0.0) == pytest.approx(3.3)
    assert di_felice_exponent(10.0) == pytest.approx(2.075)
    assert di_felice_exponent(1e9) == pytest.approx(0.85, abs=1e-6)
    assert di_felice_factor(0.2, 100.0) > di_felice_factor(0.2, 1.0)  # walls matter less
    assert square_duct_equivalent_diameter(1.0) == pytest.approx(1.105854, rel=1e-6)


def test_reference_of_the_case():
    ref = settling_reference(0.01, 2000.0, 1000.0, 0.25, 0.06)
    assert ref.re_unbounded == pytest.approx(5.805, abs=0.002)
    assert ref.w_unbounded == pytest.approx(0.14513, rel=1e-4)
    assert ref.d_over_D == pytest.approx(0.01 / 0.06 / 1.105854, rel=1e-6)
    assert ref.wall_factor == pytest.approx(0.7637, abs=2e-4)
    assert ref.w == pytest.approx(0.11083, rel=1e-4)
    # the square box is less confining than a tube of its side
    assert ref.w_side_as_diameter < ref.w
    re = 1000.0 * 0.01 * ref.w_unbounded / 0.25
    weight = 1000.0 * 9.81 * math.pi / 6 * 0.01**3
    drag = 3 * math.pi * 0.25 * 0.01 * ref.w_unbounded * (1 + 0.15 * re**0.687)
    assert drag == pytest.approx(weight, rel=1e-9)


# --------------------------------------------------------------- the forcing map's growth
def _couette_wall_offset(s, grow=0.0, n=40):
    """Effective wall of volume-fraction forcing in a steady 1-D shear flow, in cells.

    Cells of unit width, the true wall at x = 0 cutting cell 0 (solid fraction ``s``:
    cell 0 spans [-s, 1 - s]); solid cells below it held at 0, a lid at u = 1 at the top.
    The solid fractions are those of the wall moved out by ``grow``. Each cell satisfies
    ``u_i = (1 - a_i) (u_{i-1} + u_{i+1}) / 2`` (the steady viscous balance with the
    forcing ``K = A0 a / (1 - a)``); the linear profile of the fluid cells is extrapolated
    to zero. Returns that wall position.
    """
    lo = np.arange(-3, n) - s  # left faces, cells -3 .. n-1
    alpha = np.clip(grow - lo, 0.0, 1.0)  # solid below x = grow
    m = lo.size
    a = np.zeros((m, m))
    b = np.zeros(m)
    for i in range(m):
        a[i, i] = 1.0
        if alpha[i] >= 1.0:
            continue  # held at 0
        w = 0.5 * (1.0 - alpha[i])
        if i > 0:
            a[i, i - 1] = -w
        if i + 1 < m:
            a[i, i + 1] = -w
        else:
            b[i] = w * 1.0  # the lid
    u = np.linalg.solve(a, b)
    centre = lo + 0.5
    i1, i2 = m - 10, m - 5  # two fluid cells far from the wall
    slope = (u[i2] - u[i1]) / (centre[i2] - centre[i1])
    return centre[i1] - u[i1] / slope


def test_volume_fraction_forcing_moves_the_wall_in_by_the_surface_shift():
    s = (np.arange(200) + 0.5) / 200
    offsets = np.array([_couette_wall_offset(x) for x in s])
    model = -(0.5 - 0.5 * s + s**2) / (1 + s)
    np.testing.assert_allclose(offsets, model, atol=1e-9)
    # between -1/2 (s = 0 and 1) and -(2 sqrt(2) - 5/2) = -0.328 (s = sqrt(2) - 1)
    assert offsets.min() > -0.5 - 1e-9
    assert offsets.max() == pytest.approx(-(2 * math.sqrt(2) - 2.5), abs=1e-4)
    assert offsets.mean() == pytest.approx(-SURFACE_SHIFT, abs=1e-4)
    assert SURFACE_SHIFT == pytest.approx(0.386294, abs=1e-6)
    # the grown map puts the effective wall at the true one within 0.12 cells
    grown = np.array([_couette_wall_offset(x, grow=SURFACE_SHIFT) for x in s])
    assert grown.min() > -0.115 and grown.max() < 0.06
    assert abs(grown.mean()) < 1e-4


# ---------------------------------------------------------------- forcing map and forces
def _one_sphere(centre, d):
    return SimpleNamespace(
        n_steps=0,
        sph_pos=np.array([centre], dtype=np.float64),
        spheres=SimpleNamespace(radius=np.array([0.5 * d]), first=np.array([0, 1])),
    )


def _grid(n=16, size=0.04):
    return UniformGrid.box((0, 0, 0), (size, size, size), (n, n, n))


def test_forcing_map_is_the_grown_sphere_without_eps_floor():
    grid = _grid()
    h = 0.04 / 16
    vf = VoidFraction(grid, method="exact", eps_min=0.3)
    sim = _one_sphere((0.0201, 0.0197, 0.0203), 0.01)
    rf = ResolvedForces(1000.0, 1.2, (0, 0, -9.81), 1e-3)
    cmap, vol = rf.forcing_map(vf, sim)
    expect = math.pi / 6 * (0.01 + 2 * SURFACE_SHIFT * h) ** 3
    assert vol[0] == pytest.approx(expect, rel=1e-12)
    alpha, us = rf.solid_fields(cmap, vol, np.array([[0.0, 0.0, -0.1]]), grid.cell_volume)
    assert alpha.sum() * grid.cell_volume == pytest.approx(expect, rel=1e-9)
    assert alpha.max() == 1.0 and (alpha == 1.0).sum() >= 20  # full cells, no floor at 0.7
    assert np.all(us[alpha > 0, 2] == pytest.approx(-0.1)) and np.all(us[alpha == 0] == 0)
    # no growth: the body itself
    cmap0, vol0 = ResolvedForces(1000.0, 1.2, (0, 0, -9.81), 1e-3, shift=0.0).forcing_map(vf, sim)
    assert vol0[0] == pytest.approx(math.pi / 6 * 0.01**3, rel=1e-12)


def test_force_at_rest_is_buoyancy_and_acceleration_adds_the_inside_fluid():
    grid = _grid()
    vf = VoidFraction(grid, method="exact", eps_min=0.3)
    sim = _one_sphere((0.02, 0.02, 0.02), 0.01)
    dt = 2e-3
    rf = ResolvedForces(1000.0, 1.2, (0, 0, -9.81), dt)
    cmap, vol_f = rf.forcing_map(vf, sim)
    v_b = np.array([math.pi / 6 * 0.01**3])
    ids = np.array([0])
    n = grid.n_cells
    fields = {"solidForcing": np.zeros((n, 3)), "alpha.water": np.ones(n), "U": np.zeros((n, 3))}
    f = rf.force(cmap, vol_f, v_b, ids, fields)
    np.testing.assert_allclose(f[0], [0.0, 0.0, 1000.0 * 9.81 * v_b[0]], rtol=1e-12, atol=0)
    rf.sent(np.array([[0.0, 0.0, -0.05]]), ids)
    rf.sent(np.array([[0.0, 0.0, -0.06]]), ids)
    fields["solidForcing"][:, 2] = 7.0  # uniform: gathers to 7 N/m^3
    f = rf.force(cmap, vol_f, v_b, ids, fields)
    expect = 7.0 * vol_f[0] + 1000.0 * vol_f[0] * (-0.01) / dt + 1000.0 * 9.81 * v_b[0]
    assert f[0, 2] == pytest.approx(expect, rel=1e-12)
    # half air: the gathered density is the mixture's
    fields["alpha.water"][:] = 0.5
    fields["solidForcing"][:] = 0.0
    rf.sent(np.array([[0.0, 0.0, -0.06]]), ids)
    f = rf.force(cmap, vol_f, v_b, ids, fields)
    assert f[0, 2] == pytest.approx(0.5 * (1000.0 + 1.2) * 9.81 * v_b[0], rel=1e-12)


# ------------------------------------------------------------------------- the coupled run
@pytest.mark.slow
@pytest.mark.openfoam
def test_resolved_sphere_reaches_the_wall_corrected_terminal_velocity(tmp_path, solver_built):
    import json

    from coupling.physics.settling_validation import WINDOW, plateau, reference, settling_scene
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    scene = settling_scene(8)
    assert scene.coupled.cell_size == pytest.approx(0.00125)
    ref = reference(scene)
    run = CoupledRun(scene, tmp_path / "run", vtk=False)
    h5 = run.run()
    p = read_particle_file(h5)
    pl = plateau(p.time, p.position[:, 0, 2], WINDOW)
    assert abs(pl.w / ref.w - 1.0) < 0.10, (pl, ref)
    assert 0.0 <= pl.drift < 0.02  # a plateau still creeping up, not a peak
    assert p.position[-1, 0, 2] > 0.025  # 2 d of liquid still below the sphere
    # it fell straight: the box is symmetric about the sphere
    assert np.abs(p.position[:, 0, :2] - 0.03).max() < 1e-5
    # on the plateau the fluid force (buoyancy + drag) carries the weight m g
    steps = json.loads((tmp_path / "run" / "timings.json").read_text())["steps"]
    late = [s["resolved_force"][2] for s in steps if WINDOW[0] <= s["time"] <= WINDOW[1]]
    mass = 2000.0 * math.pi / 6 * 0.01**3
    assert np.mean(late) == pytest.approx(mass * 9.81, rel=0.02)

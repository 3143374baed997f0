"""Resolved mode: the torque on a body (the paper's eq. 12) and the spin it gives the fluid.

Fast checks of the pieces against closed forms: the lever arms of a map (their weighted mean
is the body's centre, periodic sides wrap), the rigid velocity of a spinning body
(``omega x r`` in its cells), the torque of a rotational forcing field (``a V_f <r_x^2 +
r_y^2>``, the ball's ``2/5 R_f^2``) and the inside fluid's angular momentum change.

Against the real solver: a 10 mm sphere held spinning at 1 rad/s about z at the centre of a
closed 4 d cube of liquid (mu = 0.25 Pa s, Re_rot = rho omega R^2 / mu = 1e-4), the rest of
the DEM frozen, run to a steady state: the torque is compared with Stokes' ``-8 pi mu R^3
omega``; the cube's walls add 0.3-1.6 % (a concentric sphere of the inscribed and the
circumscribed radius, factor 1 / (1 - (R / b)^3)). Measured: +32.3 % / +23.4 % / +16.8 % at
4 / 6 / 8 cells per d, first-order convergence (the effective surface of volume-fraction
forcing with the growth of coupling.physics.resolved_forces lies about 0.2 h outside the sphere in
rotation); the extrapolation of 4 and 6 gives +5.6 %, of 6 and 8 -3.0 %.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from coupling.physics.resolved_forces import ResolvedForces, lever_arms, rigid_velocity
from coupling.physics.void_fraction import UniformGrid, VoidFraction

SCENES = Path(__file__).resolve().parents[2] / "scenes" / "examples"


def _sphere(centre, d):
    return SimpleNamespace(
        n_steps=0,
        sph_pos=np.array([centre], dtype=np.float64),
        spheres=SimpleNamespace(radius=np.array([0.5 * d]), first=np.array([0, 1])),
    )


def _setup(centre=(0.0201, 0.0197, 0.0203), periodic=(False, False, False), n=20):
    grid = UniformGrid.box((0, 0, 0), (0.04, 0.04, 0.04), (n, n, n), periodic)
    vf = VoidFraction(grid, method="exact", eps_min=0.3)
    rf = ResolvedForces(1000.0, 1.2, (0, 0, -9.81), 1e-3)
    cmap, vol = rf.forcing_map(vf, _sphere(centre, 0.012))
    return grid, rf, cmap, vol, np.array([centre])


def test_lever_arms_average_to_the_centre_and_wrap():
    grid, _, cmap, _, centre = _setup()
    r = lever_arms(cmap, grid, centre)
    # arms run to cell centres, not to the centroids of the cut cells: 2.5e-3 h measured
    assert np.abs(cmap.weight @ r).max() < 5e-3 * grid.spacing[0]
    assert np.linalg.norm(r, axis=1).max() < 0.006 + 0.5 * np.sqrt(3) * grid.spacing[0] + 0.002
    # a body across the periodic x side: the arms are the minimum image
    grid, _, cmap, _, centre = _setup(centre=(0.0005, 0.02, 0.02), periodic=(True, False, False))
    r = lever_arms(cmap, grid, centre)
    assert np.abs(r[:, 0]).max() < 0.01 and np.abs(cmap.weight @ r).max() < 5e-3 * 0.002


def test_rigid_velocity_of_a_spinning_body_is_omega_cross_r():
    grid, _, cmap, vol, centre = _setup()
    r = lever_arms(cmap, grid, centre)
    omega = np.array([[0.0, 0.0, 3.0]])
    us = rigid_velocity(cmap, vol, np.array([[0.1, 0.0, 0.0]]), omega, r)
    x = grid.cell_centres() - centre[0]
    inside = np.flatnonzero(cmap.scatter(np.ones(1)) > 0)
    expect = np.array([0.1, 0.0, 0.0]) + np.cross(omega[0], x[inside])
    np.testing.assert_allclose(us[inside], expect, rtol=0, atol=1e-12)
    # without the spin: the translation alone, as before
    plain = rigid_velocity(cmap, vol, np.array([[0.1, 0.0, 0.0]]))
    np.testing.assert_allclose(plain[inside], [[0.1, 0.0, 0.0]] * inside.size, atol=1e-15)


def test_torque_of_a_rotational_forcing_and_of_the_inside_fluid():
    grid, rf, cmap, vol, centre = _setup()
    r = lever_arms(cmap, grid, centre)
    n = grid.n_cells
    x = grid.cell_centres() - centre[0]
    a = 5.0  # solidForcing = a z x (x - X), N/m^3
    fields = {
        "solidForcing": a * np.cross([0.0, 0.0, 1.0], x),
        "alpha.water": np.ones(n),
        "U": np.zeros((n, 3)),
    }
    t = rf.torque(cmap, vol, r, np.array([0]), fields)
    r_f = 0.5 * np.cbrt(6.0 * vol[0] / math.pi)  # radius of the forced ball
    # cell-centre arms on a ball 3.4 cells in radius: +3.1 % measured
    assert t[0, 2] == pytest.approx(a * vol[0] * 0.4 * r_f**2, rel=0.05)
    assert np.abs(t[0, :2]).max() < 1e-3 * abs(t[0, 2])
    # a uniform forcing has no torque about the centre
    fields["solidForcing"] = np.tile([0.0, 0.0, 7.0], (n, 1))
    t = rf.torque(cmap, vol, r, np.array([0]), fields)
    assert np.abs(t).max() < 1e-3 * 7.0 * vol[0] * r_f
    # spin-up of the inside fluid: I_f (omega_1 - omega_0) / dt, I_f = 2/5 rho V_f R_f^2
    fields["solidForcing"][:] = 0.0
    rf.sent(np.zeros((1, 3)), np.array([0]), np.array([[0.0, 0.0, 2.0]]))
    t = rf.torque(cmap, vol, r, np.array([0]), fields)
    i_f = 0.4 * 1000.0 * vol[0] * r_f**2
    assert t[0, 2] == pytest.approx(i_f * 2.0 / 1e-3, rel=0.05)


def test_first_torque_starts_from_the_inside_fluids_spin():
    """At the first exchange the spins "sent before" are the inside fluid's own: fluid
    already turning rigidly with the body gives no inertia torque."""
    grid, rf, cmap, vol, centre = _setup()
    r = lever_arms(cmap, grid, centre)
    n = grid.n_cells
    x = grid.cell_centres() - centre[0]
    fields = {
        "solidForcing": np.zeros((n, 3)),
        "alpha.water": np.ones(n),
        "U": np.cross([0.0, 0.0, 4.0], x),
    }
    rf.torque(cmap, vol, r, np.array([0]), fields)
    np.testing.assert_allclose(rf._spins[0][0], [0.0, 0.0, 4.0], rtol=1e-9, atol=1e-9)
    rf.sent(np.zeros((1, 3)), np.array([0]), np.array([[0.0, 0.0, 4.0]]))
    t = rf.torque(cmap, vol, r, np.array([0]), fields)
    assert np.abs(t).max() < 1e-9


def _held_spin_torque(n, tmp_path, monkeypatch):
    """Steady torque on the sphere held spinning at 1 rad/s, over Stokes' value."""
    from coupling.runs.coupled_driver import CoupledRun
    from coupling.scene.schema import scene_from_dict
    from dem.simulation import Simulation

    path = SCENES / "resolved_settling_sphere.toml"
    data = tomllib.loads(path.read_text())
    d, mu, omega = 0.01, 0.25, 1.0
    side = 4 * d
    t_visc = (side / 2) ** 2 * 1000.0 / mu  # the cube's viscous time, 1.6 ms
    data.update(name=f"held_spin_{n}", gravity=[0.0, 0.0, 0.0], walls=[])
    data["domain"]["upper"] = [side] * 3
    data["particles"]["bodies"] = [
        {"position": [side / 2] * 3, "diameter": d, "angular_velocity": [0.0, 0.0, omega]}
    ]
    data["time"].update(end=3 * t_visc, output_interval=t_visc)
    data["fluid_properties"].update(water_level=side, viscosity=mu)
    data["coupled"].update(cell_size=d / n, fluid_dt=t_visc / 40)
    scene = scene_from_dict(data, path)
    real = Simulation.step

    def held(self, k=1):
        out = real(self, k)
        self.bodies.omega_body[:] = [0.0, 0.0, omega]  # a sphere: same in every frame
        self.bodies.velocity[:] = 0.0
        return out

    monkeypatch.setattr(Simulation, "step", held)
    # a held body has no velocity feedback (its velocity is set after every step), so the
    # check of the free body's forcing feedback does not apply to it
    import coupling.physics.checks as checks

    monkeypatch.setattr(checks, "resolved_feedback_amplification", lambda *a, **k: 0.0)
    out = tmp_path / f"spin{n}"
    CoupledRun(scene, out, vtk=False).run()
    steps = json.loads((out / "timings.json").read_text())["steps"]
    torque = np.array([s["resolved_torque"] for s in steps])
    stokes = -8.0 * math.pi * mu * (d / 2) ** 3 * omega
    # steady: the last steps agree to 1e-6, and no torque about x or y
    assert np.ptp(torque[-5:, 2]) < 1e-6 * abs(stokes)
    assert np.abs(torque[1:, :2]).max() < 1e-6 * abs(stokes)
    return torque[-1, 2] / stokes


@pytest.mark.openfoam
def test_held_spinning_sphere_torque_converges_to_stokes(tmp_path, monkeypatch, solver_built):
    r4 = _held_spin_torque(4, tmp_path, monkeypatch)
    r6 = _held_spin_torque(6, tmp_path, monkeypatch)
    # the fluid brakes the spin, too strongly on coarse grids, less with every refinement
    assert 1.0 < r6 < r4 < 1.4
    # first order: the error falls about as 1 / n (measured 0.72 of the coarse one)
    assert 0.6 < (r6 - 1.0) / (r4 - 1.0) < 0.8
    # extrapolated to zero cell size: Stokes times the cube's wall factor (1.003-1.016)
    extrapolated = r6 + (r6 - r4) * 4.0 / (6.0 - 4.0)
    assert extrapolated == pytest.approx(1.01, abs=0.08)

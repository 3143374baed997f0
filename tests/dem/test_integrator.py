"""Integrator checks: energy of an elastic gas, free rotation of an asymmetric clump."""

import math

import numpy as np
import pytest

from dem.material import ContactMaterial
from dem.quaternion import rotation_matrix
from dem.shapes import make_template
from dem.simulation import Simulation
from dem.state import build_bodies, sphere_template
from dem.walls import Wall

RHO = 2500.0


def _box_walls(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    walls = []
    for k in range(3):
        n = np.zeros(3)
        n[k] = 1.0
        walls.append(Wall(f"lo{k}", "plane", tuple(lo), tuple(n), friction=0.0))
        walls.append(Wall(f"hi{k}", "plane", tuple(hi), tuple(-n), friction=0.0))
    return walls


def test_elastic_frictionless_gas_conserves_energy():
    rng = np.random.default_rng(7)
    d = 0.002
    n_side = 6
    lo, hi = np.zeros(3), np.full(3, 0.02)
    grid = (np.arange(n_side) + 0.5) * (0.02 / n_side)
    pos = np.array(np.meshgrid(grid, grid, grid, indexing="ij")).reshape(3, -1).T
    vel = rng.normal(0.0, 0.3, pos.shape)
    mat = ContactMaterial(RHO, 5e6, 0.3, restitution=1.0, friction=0.0, wall_friction=0.0)
    b, s = build_bodies(
        pos, np.full(len(pos), d), np.zeros(len(pos)), [sphere_template()], RHO, velocity=vel
    )
    sim = Simulation(b, s, mat, 2e-6, lo, hi, walls=_box_walls(lo, hi), gravity=(0, 0, 0))
    e0 = sim.kinetic_energy() + sim.elastic_energy()
    energies = []
    kinetic = []
    for _ in range(100):
        sim.step(100)
        kinetic.append(sim.kinetic_energy())
        energies.append(kinetic[-1] + sim.elastic_energy())
    energies = np.array(energies)
    # the gas does collide: kinetic energy alone swings by more than a percent
    assert np.ptp(kinetic) / e0 > 0.01
    assert sim.n_steps == 10_000
    assert sim.neighbours.n_builds > 10  # the list was rebuilt while the gas moved
    assert np.max(np.abs(energies - e0)) / e0 < 1e-3


def _free_clump(axis, spin=20.0, perturb=1e-3):
    tpl = make_template("gravel3", 8)
    d = 0.05
    w_body = np.full(3, perturb * spin)
    w_body[axis] = spin
    b, s = build_bodies([[0, 0, 0]], [d], [0], [tpl], RHO, angular_velocity=[w_body])
    mat = ContactMaterial(RHO, 5e7, 0.3)
    return Simulation(b, s, mat, 2e-4, [-1, -1, -1], [1, 1, 1], gravity=(0, 0, 0))


def _angular_momentum(sim):
    b = sim.bodies
    r = rotation_matrix(b.quaternion[0])
    return r @ (b.inertia[0] * b.omega_body[0])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_free_clump_rotation_tennis_racket(axis):
    sim = _free_clump(axis)
    moments = sim.bodies.inertia[0]
    assert moments[0] < moments[1] < moments[2]  # the template is in its principal frame
    l0 = _angular_momentum(sim)
    e0 = sim.kinetic_energy()
    max_off_axis = 0.0
    for _ in range(200):
        sim.step(50)
        w = sim.bodies.omega_body[0]
        max_off_axis = max(max_off_axis, abs(w[axis]) / np.linalg.norm(w))
        max_off_axis = min(max_off_axis, 1.0)
        if axis == 1 and w[axis] < 0:
            break
    l1 = _angular_momentum(sim)
    # angular momentum (world frame) and energy are conserved
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-9
    assert sim.kinetic_energy() == pytest.approx(e0, rel=1e-6)
    w = sim.bodies.omega_body[0]
    if axis == 1:
        # rotation about the intermediate axis flips over (Dzhanibekov effect)
        assert w[1] < 0
    else:
        # about the smallest and largest axis the spin stays aligned
        assert abs(w[axis]) / np.linalg.norm(w) > 0.999


@pytest.mark.parametrize("omega", [3.0, 250.0, 4.0e3, 9.0e4])
def test_isotropic_rotation_is_the_exact_one_in_both_branches(omega):
    """A free sphere's quaternion after one drift: the rotation by |omega| dt about omega
    (body frame), whether the step's half-angle takes the series (small) or sin/cos."""
    from dem.integrator import SMALL_HALF_ANGLE2, drift
    from dem.quaternion import multiply

    dt = 1e-5
    axis = np.array([0.36, -0.48, 0.8])  # unit
    inertia = np.full((1, 3), 2.0e-7)
    q = np.array([[0.9, 0.1, -0.3, 0.3]])
    q /= np.linalg.norm(q)
    w = (omega * axis)[None, :]
    half = 0.5 * omega * dt
    q_new = q.copy()
    drift(dt, np.zeros((1, 3)), np.zeros((1, 3)), q_new, w.copy(), inertia, 0.0, 0.0)
    rot = (math.cos(half), *(math.sin(half) * axis))
    expected = np.array(multiply(*q[0], *rot))
    assert (half * half < SMALL_HALF_ANGLE2) == (omega < 1.2e3)
    # round-off of two different operation orders, not of an approximation: the kernel's
    # rotation vector (L = I w, dt / 2I, sinc: ~5 roundings), the product (4 terms) and the
    # normalisation (~3), the test's sin/cos and product (~6): |error| <= ~18 u = 2e-15 for
    # unit quaternions (u = 2^-53). Measured 0 to 2.2e-16, the latter without FMA
    # (NUMBA_CPU_NAME=generic): the old 4e-16 was 2 ulps from failing on another CPU.
    np.testing.assert_allclose(q_new[0], expected, rtol=0, atol=2e-15)

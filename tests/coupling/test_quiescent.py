"""Quiescent water: settling spheres through the DEM reach the closed-form terminal velocity."""

import math
import time

import numpy as np
import pytest
from scipy.optimize import brentq

from coupling.physics.drag import drag_beta
from coupling.physics.quiescent import QuiescentFluid, submerged_cap_volume
from dem.material import ContactMaterial
from dem.simulation import Simulation
from dem.state import build_bodies, sphere_template

RHO_S, RHO, MU, G = 2500.0, 1000.0, 1.0e-3, 9.81


class _TwoSphereClump:
    """A clump template of two unit-d-scaled spheres along x (volume, inertia approximate)."""

    name = "pair"
    n_spheres = 2
    sphere_offsets = np.array([[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0]])
    sphere_radii = np.array([0.35, 0.35])
    volume = math.pi / 6.0
    inertia = np.array([0.04, 0.06, 0.06]) * math.pi / 6.0


def _settling_sim(d, n=1, spacing=None, dt_fraction=0.2):
    spacing = spacing or 40 * d
    pos = np.zeros((n, 3))
    pos[:, 0] = np.arange(n) * spacing
    bodies, spheres = build_bodies(pos, np.full(n, d), np.zeros(n), [sphere_template()], RHO_S)
    tau = bodies.mass[0] / (3 * math.pi * MU * d)
    lo = [-20 * d, -20 * d, -20 * d]
    hi = [n * spacing + 20 * d, 20 * d, 20 * d]
    sim = Simulation(bodies, spheres, ContactMaterial(density=RHO_S), dt_fraction * tau, lo, hi)
    return sim, tau


def _terminal(law, d):
    net = (RHO_S - RHO) * math.pi / 6.0 * d**3 * G
    return brentq(lambda v: drag_beta(law, d, v, 1.0, RHO, MU) * v - net, 1e-12, 10.0, xtol=1e-16)


@pytest.mark.parametrize(
    "d, law, re_target",
    [
        (5e-6, "stokes", 1e-4),  # Re << 1: Stokes' law itself
        (1.1e-4, "schiller_naumann", 1.0),
        (5e-4, "schiller_naumann", 30.0),
    ],
)
def test_single_sphere_reaches_terminal_velocity(d, law, re_target):
    sim, tau = _settling_sim(d)
    fluid = QuiescentFluid(1.0, RHO, MU, drag_law="schiller_naumann", added_mass=0.5)
    if law == "stokes":
        vt = (RHO_S - RHO) * G * d**2 / (18.0 * MU)
    else:
        vt = _terminal(law, d)
    re = RHO * vt * d / MU
    assert re == pytest.approx(re_target, rel=0.3)
    # Re and the added mass lengthen the relaxation time; 25 tau at Re = 30 is plenty
    fluid.run(sim, int(25 / 0.2))
    v = -sim.bodies.velocity[0, 2]
    assert v == pytest.approx(vt, rel=0.01)
    assert np.abs(sim.bodies.velocity[0, :2]).max() < 1e-12 * vt


def test_added_mass_slows_the_start_only():
    d = 1.1e-4
    vt = _terminal("schiller_naumann", d)
    for ca in (0.0, 0.5):
        sim, tau = _settling_sim(d, dt_fraction=0.005)
        fluid = QuiescentFluid(1.0, RHO, MU, drag_law="schiller_naumann", added_mass=ca)
        # the first half kick still has the loads of the constructor (no buoyancy): skip it
        fluid.run(sim, 1)
        t1, v1 = sim.time, -sim.bodies.velocity[0, 2]
        fluid.run(sim, 4)
        t2, v2 = sim.time, -sim.bodies.velocity[0, 2]
        m = sim.bodies.mass[0]
        m_a = ca * RHO * math.pi / 6 * d**3
        tau_a = (m + m_a) / (3 * math.pi * MU * d)  # early: Re ~ 0, Stokes drag
        a0 = (RHO_S - RHO) * G / (RHO_S + ca * RHO)
        # linear-drag solution v = a0 tau_a (1 - exp(-t / tau_a)), shifted to start at v1
        expect = (a0 * tau_a - v1) * (1 - math.exp(-(t2 - t1) / tau_a))
        assert v2 - v1 == pytest.approx(expect, rel=0.02)
        fluid.run(sim, 6000)
        assert -sim.bodies.velocity[0, 2] == pytest.approx(vt, rel=1e-3)


def test_buoyancy_of_partly_submerged_sphere():
    d = 0.01
    sim, _ = _settling_sim(d)
    r = d / 2
    for depth in (-0.6 * r, 0.0, 0.3 * r, 1.2 * r):  # level relative to the centre
        fluid = QuiescentFluid(depth, RHO, MU, air_density=1.2, added_mass=0.0)
        loads = fluid.body_loads(sim)
        s = np.clip(depth + r, 0, d)
        v_sub = math.pi * s * s * (3 * r - s) / 3
        v = math.pi / 6 * d**3
        assert loads["force"][0, 2] == pytest.approx((RHO * v_sub + 1.2 * (v - v_sub)) * G)
        assert loads["submerged"][0] == pytest.approx(v_sub / v)
    assert submerged_cap_volume(0.0, 1.0, 0.0) == pytest.approx(2 * math.pi / 3)


def test_clump_buoyancy_torque_and_air_drag():
    bodies, spheres = build_bodies([[0.0, 0.0, 0.0]], [0.02], [0], [_TwoSphereClump()], RHO_S)
    q = np.array([math.cos(0.3), 0.0, math.sin(0.3), 0.0])  # tilt about y: one end lower
    bodies.quaternion[0] = q
    sim = Simulation(bodies, spheres, ContactMaterial(density=RHO_S), 1e-5, [-1] * 3, [1] * 3)
    fluid = QuiescentFluid(sim.sph_pos[:, 2].mean(), RHO, MU, added_mass=0.0)
    loads = fluid.body_loads(sim)
    low = int(np.argmin(sim.sph_pos[:, 2]))
    arm = sim.sph_pos[low] - sim.bodies.position[0]
    # the lower member is more submerged: net torque turns it up, about y, sign of -arm_x
    assert loads["torque"][0, 1] * arm[0] < 0
    vol = math.pi / 6 * 0.02**3
    assert 0.0 < loads["submerged"][0] < 1.0
    assert loads["force"][0, 2] < RHO * vol * G
    # a body above the water feels air only
    sim.bodies.velocity[0] = [0.0, 0.0, -1e-7]
    high = QuiescentFluid(-1.0, RHO, MU, drag_law="schiller_naumann", added_mass=0.0)
    hl = high.body_loads(sim)
    assert hl["force"][0, 2] == pytest.approx(1.2 * vol * G)
    assert hl["beta"][0] == pytest.approx(3 * math.pi * 1.8e-5 * 0.02, rel=2e-3)


def test_local_eps_estimate_and_cost_per_step():
    rng = np.random.default_rng(2)
    n, d = 10_000, 0.01
    pos = rng.random((n, 3)) * [1.0, 0.5, 0.2]
    bodies, spheres = build_bodies(pos, np.full(n, d), np.zeros(n), [sphere_template()], RHO_S)
    bodies.velocity[:] = rng.normal(scale=0.01, size=(n, 3))
    sim = Simulation(
        bodies,
        spheres,
        ContactMaterial(density=RHO_S),
        1e-5,
        [0, 0, 0],
        [1.0, 0.5, 0.2],
        n_threads=1,
    )
    for mode in ("one", "local"):
        fluid = QuiescentFluid(0.1, RHO, MU, eps=mode)
        loads = fluid.apply(sim)
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            fluid.apply(sim)
            best = min(best, time.perf_counter() - t0)
        # a benchmark figure, printed, not asserted (it depends on the machine and its load)
        print(f"quiescent apply, eps={mode}, 10000 bodies: {best * 1e3:.2f} ms")
        if mode == "local":
            solid = n * math.pi / 6 * d**3 / 0.1  # solid fraction of the box
            assert np.mean(1 - loads["eps"]) == pytest.approx(solid, rel=0.25)

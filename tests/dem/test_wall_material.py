"""Walls with a material of their own: a rigid plane, a plane of another material and the
default same-material half-space, against Hertz theory (Johnson, Contact Mechanics, 11.4).

Elastic normal impact of a sphere (mass m, radius R) on a fixed plane at speed v, with
E* = 1 / ((1 - nu^2)/E + (1 - nu_w^2)/E_w) (rigid: E / (1 - nu^2); same material:
E / (2 (1 - nu^2))):

    delta_max = (15 m v^2 / (16 E* sqrt(R)))^(2/5),    F_max = 4/3 E* sqrt(R) delta_max^(3/2),
    t_contact = 2.87 (m^2 / (R E*^2 v))^(1/5)

(m* = m and R* = R against an infinitely massive plane). With damping the rebound speed over
the impact speed is the pair's restitution: the wall's when it has one, else the particles'.
"""

import math

import numpy as np
import pytest

from dem.material import ContactMaterial, hertz_contact_duration, hertz_modulus, safe_time_step
from dem.simulation import Simulation
from dem.state import build_bodies, sphere_template
from dem.walls import Wall, wall_laws

D = 0.002  # m
RHO = 2500.0  # kg/m^3
E = 5e6  # Pa
NU = 0.3
MASS = RHO * math.pi / 6.0 * D**3  # kg

#: walls of the impact tests, by id: keyword arguments of the floor
FLOORS = {
    "default": {},
    "rigid": {"rigid": True},
    "steel_like": {"youngs_modulus": 4.0 * E, "poisson_ratio": 0.2},
}


def _material(restitution=1.0, mapping="paper"):
    return ContactMaterial(
        density=RHO,
        youngs_modulus=E,
        poisson_ratio=NU,
        restitution=restitution,
        friction=0.0,
        wall_friction=0.0,
        damping_mapping=mapping,
    )


def _theory(e_star, v):
    """Peak overlap (m), peak force (N) and duration (s) of an elastic sphere-plane impact."""
    r = 0.5 * D
    delta = (15.0 * MASS * v**2 / (16.0 * e_star * math.sqrt(r))) ** 0.4
    force = 4.0 / 3.0 * e_star * math.sqrt(r) * delta**1.5
    duration = 2.87 * (MASS**2 / (r * e_star**2 * v)) ** 0.2
    return delta, force, duration


def _drop(mat, floor, v, dt):
    """A sphere just above ``floor`` (z = 0) moving down at ``v`` (m/s), no gravity."""
    b, s = build_bodies(
        [[0.0, 0.0, 0.5 * D * 1.001]], [D], [0], [sphere_template()], RHO,
        velocity=[[0.0, 0.0, -v]],
    )  # fmt: skip
    box = ([-0.02, -0.02, -0.001], [0.02, 0.02, 0.02])
    return Simulation(b, s, mat, dt, *box, walls=[floor], gravity=(0.0, 0.0, 0.0))


def _impact(sim, n_max=200000):
    """Step through one impact: (peak overlap m, peak force N, duration s, rebound m/s)."""
    peak_d = peak_f = 0.0
    t_in = t_out = None
    for _ in range(n_max):
        sim.step()
        d = 0.5 * D - sim.bodies.position[0, 2]
        if d > 0.0:
            if t_in is None:
                t_in = sim.time
            peak_d = max(peak_d, d)
            peak_f = max(peak_f, float(np.linalg.norm(sim.force[0])))
        elif t_in is not None:
            t_out = sim.time
            break
    return peak_d, peak_f, t_out - t_in, float(sim.bodies.velocity[0, 2])


def test_default_wall_law_is_the_particle_law_bit_for_bit():
    mat = _material(restitution=0.6, mapping="hertz")
    plain = Wall("floor", "plane", (0, 0, 0), (0, 0, 1))
    assert not plain.has_own_material
    assert np.array_equal(plain.contact_law(mat), mat.law_parameters())
    assert np.array_equal(wall_laws([plain, plain], mat), np.tile(mat.law_parameters(), (2, 1)))
    assert wall_laws([], mat).shape == (0, 6)


def test_effective_modulus_of_each_kind_of_wall():
    mat = _material()
    same = E / (2.0 * (1.0 - NU**2))
    cases = {
        "default": same,
        "rigid": E / (1.0 - NU**2),  # twice the same-material value
        "steel_like": 1.0 / ((1.0 - NU**2) / E + (1.0 - 0.2**2) / (4.0 * E)),
    }
    for name, kw in FLOORS.items():
        wall = Wall("w", "plane", (0, 0, 0), (0, 0, 1), **kw)
        assert wall.effective_modulus(mat) == pytest.approx(cases[name], rel=1e-14), name
    # one constant given: the other is the particles' (the same E and nu: the default E*)
    only_nu = Wall("w", "plane", (0, 0, 0), (0, 0, 1), poisson_ratio=NU)
    assert only_nu.effective_modulus(mat) == pytest.approx(same, rel=1e-14)
    assert hertz_modulus(E, NU) == pytest.approx(2.0 * same, rel=1e-14)


@pytest.mark.parametrize(
    "kw",
    [
        {"rigid": True, "youngs_modulus": 1e9},
        {"rigid": True, "poisson_ratio": 0.2},
        {"youngs_modulus": 0.0},
        {"poisson_ratio": 0.5},
        {"restitution": 0.0},
        {"restitution": 1.5},
    ],
)
def test_contradictory_or_out_of_range_wall_material_is_refused(kw):
    with pytest.raises(ValueError, match="wall 'w'"):
        Wall("w", "plane", (0, 0, 0), (0, 0, 1), **kw)


@pytest.mark.parametrize("v", [0.1, 1.0])
@pytest.mark.parametrize("kind", list(FLOORS))
def test_elastic_impact_on_a_wall_follows_hertz(kind, v):
    """Peak overlap and force within 1e-5 of Hertz theory with the wall's E* (measured: 2e-7),
    the duration within 0.2 % (one step is 0.05 %, and 2.87 rounds 2.868); a rigid wall
    gives 2^(2/5) = 1.32 times the default wall's peak force, so using the particle law
    instead fails by 32 %."""
    mat = _material(restitution=1.0)
    floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1), friction=0.0, **FLOORS[kind])
    e_star = floor.effective_modulus(mat)
    delta, force, duration = _theory(e_star, v)
    sim = _drop(mat, floor, v, dt=duration / 2000)
    peak_d, peak_f, dur, rebound = _impact(sim)
    assert peak_d == pytest.approx(delta, rel=1e-5)
    assert peak_f == pytest.approx(force, rel=1e-5)
    assert dur == pytest.approx(duration, rel=2e-3)
    assert rebound / v == pytest.approx(1.0, abs=1e-3)  # elastic: no energy lost or made
    # the elastic energy the simulation reports uses the wall's E*: at the peak it is the
    # impact energy; here checked on the state of a fresh overlap
    sim.bodies.position[0, 2] = 0.5 * D - delta
    sim.bodies.velocity[0] = 0.0
    sim._place()
    u = sim.elastic_energy()
    assert u == pytest.approx(8.0 / 15.0 * e_star * math.sqrt(0.5 * D) * delta**2.5, rel=1e-12)
    assert u == pytest.approx(0.5 * MASS * v**2, rel=1e-12)


def test_elastic_impact_on_a_rigid_rectangle_follows_hertz():
    """The plate branch of the wall kernel takes the wall's law too (the gate is a plate)."""
    mat = _material(restitution=1.0)
    v = 1.0
    plate = Wall(
        "plate", "rectangle", (-0.01, -0.01, 0.0), edge_u=(0.02, 0.0, 0.0),
        edge_v=(0.0, 0.02, 0.0), friction=0.0, rigid=True,
    )  # fmt: skip
    e_star = plate.effective_modulus(mat)
    delta, force, duration = _theory(e_star, v)
    peak_d, peak_f, dur, rebound = _impact(_drop(mat, plate, v, dt=duration / 2000))
    assert peak_d == pytest.approx(delta, rel=1e-5)
    assert peak_f == pytest.approx(force, rel=1e-5)
    assert dur == pytest.approx(duration, rel=2e-3)
    assert rebound / v == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("kind", ["default", "rigid"])
def test_damped_impact_rebounds_with_the_walls_restitution(kind):
    """Particles of restitution 0.9 (Hertz-exact mapping) on a wall of restitution 0.5:
    the rebound is 0.5 of the impact speed; without a wall restitution it is 0.9."""
    mat = _material(restitution=0.9, mapping="hertz")
    v = 0.5
    for e_wall, expected in ((0.5, 0.5), (None, 0.9)):
        kw = dict(FLOORS[kind], restitution=e_wall)
        floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1), friction=0.0, **kw)
        duration = _theory(floor.effective_modulus(mat), v)[2]
        sim = _drop(mat, floor, v, dt=duration / 2000)
        rebound = _impact(sim)[3]
        assert rebound / v == pytest.approx(expected, abs=5e-4), (kind, e_wall)  # 1e-4 seen


def test_time_step_limit_accounts_for_a_rigid_wall():
    """The sphere-rigid-wall contact (m* = m, R* = r, E* doubled) is 2^(-1/5) = 0.87 of the
    sphere-sphere one: it sets the Hertz limit; a same-material wall changes nothing."""
    mat = _material()
    r = 0.5 * D
    floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1))
    rigid = Wall("rigid", "plane", (0, 0, 0), (0, 0, 1), rigid=True)
    alone = safe_time_step(mat, r, MASS, 1.0)
    same = safe_time_step(mat, r, MASS, 1.0, wall_moduli={"floor": floor.effective_modulus(mat)})
    assert same == alone and same.hertz_wall == ""
    moduli = {w.name: w.effective_modulus(mat) for w in (floor, rigid)}
    stiff = safe_time_step(mat, r, MASS, 1.0, wall_moduli=moduli)
    assert stiff.hertz_wall == "rigid" and "sphere-wall 'rigid'" in stiff.describe()
    assert stiff.hertz_duration == pytest.approx(alone.hertz_duration * 2.0**-0.2, rel=1e-12)
    t_rigid = hertz_contact_duration(MASS, r, 2 * mat.effective_modulus, 1.0)
    assert stiff.hertz_duration == pytest.approx(t_rigid, rel=1e-14)
    assert stiff.hertz_limit < alone.hertz_limit

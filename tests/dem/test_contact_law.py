"""Contact law against Hertz theory and the rigid-body impact laws (closed forms)."""

import math

import numpy as np
import pytest

from dem.material import (
    ContactMaterial,
    damping_ratio_hertz,
    damping_ratio_linear,
    restitution_from_damping,
)
from dem.simulation import Simulation
from dem.state import build_bodies, sphere_template
from dem.walls import Wall

D = 0.002  # m
RHO = 2500.0
BOX = ([-0.02, -0.02, -0.02], [0.02, 0.02, 0.02])


def _material(restitution=0.5, friction=0.5, mapping="paper", rolling=0.0):
    return ContactMaterial(
        density=RHO,
        youngs_modulus=5e6,
        poisson_ratio=0.3,
        restitution=restitution,
        friction=friction,
        wall_friction=friction,
        rolling_friction=rolling,
        damping_mapping=mapping,
    )


def _hertz_theory(mat, m_eff, r_eff, v):
    """Peak overlap (m), peak force (N) and duration (s) of an undamped Hertz impact."""
    e_star = mat.effective_modulus
    delta = (15.0 * m_eff * v**2 / (16.0 * e_star * math.sqrt(r_eff))) ** 0.4
    force = 4.0 / 3.0 * e_star * math.sqrt(r_eff) * delta**1.5
    duration = 2.9432 * delta / v
    return delta, force, duration


def _record_impact(sim, overlap_of, n_max=200000):
    """Step until the contact ends; return (peak overlap, peak |force|, duration)."""
    peak_d = peak_f = 0.0
    t_in = t_out = None
    for _ in range(n_max):
        sim.step()
        d = overlap_of(sim)
        if d > 0:
            if t_in is None:
                t_in = sim.time
            peak_d = max(peak_d, d)
            peak_f = max(peak_f, float(np.linalg.norm(sim.force[0])))
        elif t_in is not None:
            t_out = sim.time
            break
    return peak_d, peak_f, t_out - t_in


def _two_spheres(mat, v, dt):
    b, s = build_bodies(
        [[0, 0, 0], [D * 1.02, 0, 0]],
        [D, D],
        [0, 0],
        [sphere_template()],
        RHO,
        velocity=[[v / 2, 0, 0], [-v / 2, 0, 0]],
    )
    return Simulation(b, s, mat, dt, *BOX, gravity=(0, 0, 0))


def _sphere_on_floor(mat, v_normal, v_tangential=0.0, dt=2e-7, omega=(0.0, 0.0, 0.0)):
    b, s = build_bodies(
        [[0, 0, 0.5 * D * 1.001]],
        [D],
        [0],
        [sphere_template()],
        RHO,
        velocity=[[v_tangential, 0, -v_normal]],
        angular_velocity=[omega],
    )
    floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1), friction=mat.wall_friction)
    return Simulation(
        b, s, mat, dt, [-0.02, -0.02, -0.001], [0.02, 0.02, 0.02], walls=[floor], gravity=(0, 0, 0)
    )


@pytest.mark.parametrize("v", [0.1, 1.0])
def test_hertz_sphere_sphere_impact(v):
    mat = _material(restitution=1.0, friction=0.0)
    m = RHO * math.pi / 6 * D**3
    delta, force, duration = _hertz_theory(mat, m / 2, D / 4, v)
    sim = _two_spheres(mat, v, dt=duration / 2000)
    sim.step(int(0.02 * D / v / sim.dt) - 2)  # close the 2 % gap quickly

    def overlap(s):
        p = s.snapshot()["position"]
        return D - (p[1, 0] - p[0, 0])

    peak_d, peak_f, dur = _record_impact(sim, overlap)
    assert peak_d == pytest.approx(delta, rel=0.02)
    assert peak_f == pytest.approx(force, rel=0.02)
    assert dur == pytest.approx(duration, rel=0.02)
    vel = sim.snapshot()["velocity"]
    assert (vel[1, 0] - vel[0, 0]) / v == pytest.approx(1.0, abs=1e-3)


def test_hertz_sphere_wall_impact():
    mat = _material(restitution=1.0, friction=0.0)
    v = 0.5
    m = RHO * math.pi / 6 * D**3
    delta, force, duration = _hertz_theory(mat, m, D / 2, v)
    sim = _sphere_on_floor(mat, v, dt=duration / 2000)

    def overlap(s):
        return 0.5 * D - s.snapshot()["position"][0, 2]

    peak_d, peak_f, dur = _record_impact(sim, overlap)
    assert peak_d == pytest.approx(delta, rel=0.02)
    assert peak_f == pytest.approx(force, rel=0.02)
    assert dur == pytest.approx(duration, rel=0.02)
    assert sim.snapshot()["velocity"][0, 2] / v == pytest.approx(1.0, abs=1e-3)


def test_paper_damping_ratio_and_its_actual_restitution():
    # eq. 18 with b = 0.7 gives the paper's h = 0.11
    assert damping_ratio_linear(0.7) == pytest.approx(0.11, abs=0.005)
    # with Hertz springs eq. 18 is not exact: e = 0.7 -> 0.697, e = 0.3 -> 0.370 (README)
    assert restitution_from_damping(damping_ratio_linear(0.7)) == pytest.approx(0.697, abs=0.002)
    assert restitution_from_damping(damping_ratio_linear(0.3)) == pytest.approx(0.370, abs=0.002)
    # the Hertz-consistent mapping inverts it exactly
    for e in (0.3, 0.5, 0.7, 0.9):
        assert restitution_from_damping(damping_ratio_hertz(e)) == pytest.approx(e, abs=1e-4)


@pytest.mark.parametrize("mapping", ["paper", "hertz"])
@pytest.mark.parametrize("v", [0.05, 0.5])
def test_measured_restitution_matches_mapping(mapping, v):
    e = 0.5
    mat = _material(restitution=e, friction=0.0, mapping=mapping)
    expected = restitution_from_damping(mat.damping_ratio)
    if mapping == "hertz":
        assert expected == pytest.approx(e, abs=1e-4)
    m = RHO * math.pi / 6 * D**3
    _, _, duration = _hertz_theory(mat, m / 2, D / 4, v)
    sim = _two_spheres(mat, v, dt=duration / 2000)
    sim.run_until(0.02 * D / v + 3 * duration)
    vel = sim.snapshot()["velocity"]
    measured = (vel[1, 0] - vel[0, 0]) / v
    # independent of the impact speed, as the Hertz + Tsuji-type dashpot should be
    assert measured == pytest.approx(expected, abs=3e-3)


@pytest.mark.parametrize("angle_deg", [60.0, 75.0])
def test_oblique_impact_gross_sliding(angle_deg):
    mu, e = 0.1, 0.5
    mat = _material(restitution=e, friction=mu, mapping="hertz")
    speed = 0.5
    vn = speed * math.cos(math.radians(angle_deg))
    vt = speed * math.sin(math.radians(angle_deg))
    # gross sliding throughout needs vt / vn > 7/2 mu (1 + e)
    assert vt / vn > 3.5 * mu * (1 + e)
    sim = _sphere_on_floor(mat, vn, vt, dt=1e-7)
    sim.run_until(2e-3)
    out = sim.snapshot()
    e_measured = out["velocity"][0, 2] / vn
    r = D / 2
    assert out["velocity"][0, 0] == pytest.approx(vt - mu * (1 + e_measured) * vn, rel=2e-3)
    # friction at the bottom spins it up about +y
    assert out["angular_velocity"][0, 1] == pytest.approx(
        2.5 * mu * (1 + e_measured) * vn / r, rel=2e-3
    )


def test_sliding_sphere_ends_rolling_at_five_sevenths():
    mat = _material(restitution=0.5, friction=0.3, mapping="hertz")
    b, s = build_bodies(
        [[0, 0, 0.5 * D - 1e-7]], [D], [0], [sphere_template()], RHO, velocity=[[0.2, 0, 0]]
    )
    floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1), friction=0.3)
    sim = Simulation(b, s, mat, 2e-6, [-0.1, -0.02, -0.001], [0.3, 0.02, 0.02], walls=[floor])
    # sliding phase lasts 2 v0 / (7 mu g) ~ 0.019 s
    sim.run_until(0.06)
    out = sim.snapshot()
    assert out["velocity"][0, 0] == pytest.approx(5.0 / 7.0 * 0.2, rel=5e-3)
    # rolling without slip on a floor below: v = omega_y r
    assert out["angular_velocity"][0, 1] * D / 2 == pytest.approx(out["velocity"][0, 0], rel=5e-3)


def test_rolling_resistance_stops_a_rolling_sphere():
    mat = _material(restitution=0.5, friction=0.5, mapping="hertz", rolling=0.05)
    b, s = build_bodies(
        [[0, 0, 0.5 * D - 2e-7]],
        [D],
        [0],
        [sphere_template()],
        RHO,
        velocity=[[0.05, 0, 0]],
        angular_velocity=[[0, 0.05 / (D / 2), 0]],
    )
    floor = Wall("floor", "plane", (0, 0, 0), (0, 0, 1), friction=0.5)
    sim = Simulation(b, s, mat, 2e-6, [-0.1, -0.02, -0.001], [0.3, 0.02, 0.02], walls=[floor])
    # constant rolling torque mu_r R F_n decelerates at 5/7 mu_r g: stop after v0 / that
    t_stop = 0.05 / (5.0 / 7.0 * 0.05 * 9.81)
    sim.run_until(0.8 * t_stop)
    v_mid = sim.snapshot()["velocity"][0, 0]
    assert v_mid == pytest.approx(0.05 * 0.2, abs=0.003)
    sim.run_until(1.3 * t_stop)
    assert abs(sim.snapshot()["velocity"][0, 0]) < 2e-4

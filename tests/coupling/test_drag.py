"""Drag laws against closed forms and published values; Newton's third law of the exchange."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from coupling.physics import drag
from coupling.physics.void_fraction import UniformGrid, VoidFraction

RHO, MU, G = 1000.0, 1.0e-3, 9.81


@pytest.mark.parametrize("law", sorted(drag.DRAG_LAWS))
def test_creeping_flow_limit_is_stokes(law):
    d, w = 1e-4, 1e-7  # Re = 1e-5
    beta = drag.drag_beta(law, d, w, 1.0 if law != "gidaspow" else 0.999999, RHO, MU)
    stokes = 3.0 * math.pi * MU * d
    if law == "di_felice":  # Dallavalle: Cd Re -> 4.8^2 = 23.04, not 24
        assert beta / stokes == pytest.approx(23.04 / 24.0, rel=1e-3)
    else:
        assert beta / stokes == pytest.approx(1.0, rel=2e-3)


def test_schiller_naumann_cd_table():
    # 24/Re (1 + 0.15 Re^0.687) evaluated by hand (Schiller & Naumann 1933; Clift et al. 1978)
    assert drag.schiller_naumann_cd(1.0) == pytest.approx(27.6, rel=1e-6)
    assert drag.schiller_naumann_cd(30.0) == pytest.approx(2.0415, rel=2e-4)
    assert drag.schiller_naumann_cd(500.0) == pytest.approx(0.5627, rel=2e-4)
    assert drag.schiller_naumann_cd(2000.0) == pytest.approx(0.44)


def test_schiller_naumann_beta_matches_cd_definition():
    d, w = 2e-3, 0.3
    re = RHO * d * w / MU
    cd = drag.schiller_naumann_cd(re)
    force = 0.5 * RHO * cd * math.pi * d**2 / 4.0 * w**2
    assert drag.schiller_naumann(d, w, 0.6, RHO, MU) * w == pytest.approx(force, rel=1e-12)
    # with a voidage exponent: F = pi/8 d^2 rho Cd(Re_eps) (eps w)^2 eps^-chi
    eps, chi = 0.6, 2.0
    cd_e = drag.schiller_naumann_cd(eps * re)
    f_e = math.pi / 8.0 * d**2 * RHO * cd_e * (eps * w) ** 2 * eps**-chi
    assert drag.schiller_naumann(d, w, eps, RHO, MU, chi=chi) * w == pytest.approx(f_e, rel=1e-12)


def test_di_felice_chi_limits():
    assert drag.di_felice_chi(1e-8) == pytest.approx(3.7, abs=1e-9)
    assert drag.di_felice_chi(1e12) == pytest.approx(3.7, abs=1e-9)
    assert drag.di_felice_chi(10**1.5) == pytest.approx(3.05, abs=1e-12)
    re = np.logspace(-3, 5, 200)
    assert np.all(drag.di_felice_chi(re) >= 3.05 - 1e-12)


def test_di_felice_voidage_scaling():
    d, w, eps = 1e-3, 0.05, 0.5
    re = eps * RHO * d * w / MU
    chi = drag.di_felice_chi(re)
    ratio = drag.di_felice(d, w, eps, RHO, MU) / drag.di_felice(d, eps * w, 1.0, RHO, MU)
    # same Re: beta(eps) / beta(eps=1 at the superficial speed) = eps^(1 - chi)
    assert ratio == pytest.approx(eps ** (1.0 - chi), rel=1e-12)


@pytest.mark.parametrize("re_sup", [0.01, 10.0, 500.0])
def test_ergun_pressure_drop_dense_limit(re_sup):
    """Fixed bed at eps = 0.4: the fluid balance -eps dp/dx = n beta w gives Ergun's law."""
    d, eps = 1e-3, 0.4
    u_sup = re_sup * MU / (RHO * d)
    w = u_sup / eps
    n = (1.0 - eps) / (math.pi / 6.0 * d**3)
    dpdx = n * drag.ergun(d, w, eps, RHO, MU) * w / eps
    ergun = 150.0 * (1 - eps) ** 2 * MU * u_sup / (eps**3 * d**2) + 1.75 * (
        1 - eps
    ) * RHO * u_sup**2 / (eps**3 * d)
    assert dpdx == pytest.approx(ergun, rel=1e-12)
    assert drag.gidaspow(d, w, eps, RHO, MU) == drag.ergun(d, w, eps, RHO, MU)


def test_gidaspow_jump_at_switch():
    d = 1e-3
    # creeping flow: Ergun / Wen-Yu = 6.25 / (3 * 0.8^-2.65) at eps = 0.8
    expect = 6.25 / (3.0 * 0.8**-2.65) - 1.0
    assert drag.gidaspow_jump(d, 1e-14, RHO, MU) == pytest.approx(expect, rel=1e-6)
    assert expect == pytest.approx(0.1533, abs=1e-4)
    lo = drag.gidaspow(d, 1e-14, 0.8 - 1e-12, RHO, MU)
    hi = drag.gidaspow(d, 1e-14, 0.8, RHO, MU)
    assert lo / hi - 1.0 == pytest.approx(expect, rel=1e-6)
    # the jump stated in the module docstring at Re = 1, 10, 100 (Re = eps rho d w / mu)
    for re, jump in ((1.0, 0.0614), (10.0, 0.0558), (100.0, 0.7325)):
        w = re * MU / (0.8 * RHO * d)
        assert drag.gidaspow_jump(d, w, RHO, MU) == pytest.approx(jump, abs=5e-4)
    # the smooth blend is continuous: a tiny eps step gives a tiny change
    a = drag.gidaspow(d, 0.01, 0.8 - 1e-9, RHO, MU, blend="smooth")
    b = drag.gidaspow(d, 0.01, 0.8 + 1e-9, RHO, MU, blend="smooth")
    assert abs(a / b - 1.0) < 1e-6


def test_wen_yu_is_schiller_naumann_with_chi():
    d, w, eps = 5e-4, 0.02, 0.9
    re = eps * RHO * d * w / MU
    vp = math.pi / 6.0 * d**3
    # two-fluid Wen-Yu 3/4 Cd eps (1-eps) rho w / d eps^-2.65, per particle / n
    k_wy = 0.75 * drag.schiller_naumann_cd(re) * eps * (1 - eps) * RHO * w / d * eps**-2.65
    assert drag.wen_yu(d, w, eps, RHO, MU) == pytest.approx(k_wy * vp / (1 - eps), rel=1e-12)


def test_beetstra_and_tang_values():
    # F(phi, 0) = 10 phi / (1-phi)^2 + (1-phi)^2 (1 + 1.5 sqrt(phi)), both papers
    phi = 0.4
    f0 = 10 * phi / 0.36 + 0.36 * (1 + 1.5 * math.sqrt(phi))
    assert drag.beetstra_f(phi, 1e-14) == pytest.approx(f0, rel=1e-6)
    assert drag.tang_f(phi, 1e-14) == pytest.approx(f0, rel=1e-4)
    # Beetstra at phi = 0.2, Re = 100 by hand
    p, re = 0.2, 100.0
    num = 1 / 0.8 + 3 * p * 0.8 + 8.4 * re**-0.343
    den = 1 + 10 ** (3 * p) * re ** (-(1 + 4 * p) / 2)
    f = 10 * p / 0.64 + 0.64 * (1 + 1.5 * math.sqrt(p)) + 0.413 * re / (24 * 0.64) * num / den
    assert drag.beetstra_f(p, re) == pytest.approx(f, rel=1e-12)
    d = 1e-3
    w = re * MU / (0.8 * RHO * d)
    assert drag.beetstra(d, w, 0.8, RHO, MU) == pytest.approx(3 * math.pi * MU * d * 0.8 * f)


def _archimedes_re(ar):
    """Terminal Re from Cd Re^2 = 4/3 Ar with Schiller-Naumann, by fixed point."""
    re = ar / 18.0
    for _ in range(200):
        re = (4.0 / 3.0 * ar) / (24.0 * (1.0 + 0.15 * re**0.687))
    return re


@pytest.mark.parametrize("d", [5e-6, 1.1e-4, 5e-4, 1e-3])
def test_terminal_velocity_force_balance(d):
    rho_s = 2500.0
    vp = math.pi / 6.0 * d**3
    net = (rho_s - RHO) * vp * G
    vt = brentq(
        lambda v: drag.schiller_naumann(d, v, 1.0, RHO, MU) * v - net,
        1e-12,
        10.0,
        xtol=1e-15,
        rtol=1e-14,
    )
    ar = RHO * (rho_s - RHO) * G * d**3 / MU**2
    re = _archimedes_re(ar)
    assert vt == pytest.approx(re * MU / (RHO * d), rel=1e-3)
    stokes = (rho_s - RHO) * G * d**2 / (18.0 * MU)
    if RHO * stokes * d / MU < 2e-4:
        assert vt == pytest.approx(stokes, rel=1e-3)


def test_mixture_properties_air_above_water():
    rho, mu = drag.mixture_properties(np.array([0.0, 1.0, 0.25]), 1000.0, 1e-3, 1.2, 1.8e-5)
    np.testing.assert_allclose(rho, [1.2, 1000.0, 250.9])
    np.testing.assert_allclose(mu, [1.8e-5, 1e-3, 0.25e-3 + 0.75 * 1.8e-5])
    beta_air = drag.schiller_naumann(1e-3, 1e-6, 1.0, rho[0], mu[0])
    assert beta_air == pytest.approx(3 * math.pi * 1.8e-5 * 1e-3, rel=1e-3)


def test_pressure_gradient_force_is_buoyancy():
    vp = np.array([1e-6, 2e-6])
    gradp = np.tile([0.0, 0.0, -RHO * G], (2, 1))  # hydrostatic: grad p = rho g
    f = drag.pressure_gradient_force(vp, gradp)
    np.testing.assert_allclose(f[:, 2], RHO * G * vp)


def test_added_mass_folding_reproduces_augmented_equation():
    m, ma, beta = np.array([2.0]), np.array([3.0]), np.array([5.0])  # ma > m
    g = np.array([0.0, 0.0, -9.81])
    ff, v, u, dudt = np.array([[1.0, 0.0, 4.0]]), np.array([0.3, 0.0, -0.2]), 0.1, 0.7
    f, b = drag.added_mass_loads(ff, beta, m, ma, g, np.array([[dudt, 0.0, 0.0]]))
    acc_dem = f[0] / m[0] + g + b[0] * (u - v) / m[0]
    acc_true = (ff[0] + m[0] * g + beta[0] * (u - v) + ma[0] * np.array([dudt, 0, 0])) / (
        m[0] + ma[0]
    )
    np.testing.assert_allclose(acc_dem, acc_true, rtol=1e-12)


@pytest.mark.parametrize("method", ["divided", "kernel", "exact"])
def test_momentum_exchange_newtons_third_law(method):
    rng = np.random.default_rng(7)
    grid = UniformGrid.box([0, 0, 0], [0.1, 0.08, 0.12], (10, 8, 12), (False, True, False))
    n = 300 if method != "exact" else 20
    d = 0.006 if method != "exact" else 0.03
    pos = rng.random((n, 3)) * grid.upper
    first = np.arange(n + 1)
    vf = VoidFraction(grid, method, kernel_width=0.025)
    cmap = vf.build(pos, np.full(n, d / 2), first)
    u_cell = rng.normal(size=(grid.n_cells, 3))
    v = rng.normal(size=(n, 3))
    u_b = cmap.gather(u_cell)
    w = np.linalg.norm(u_b - v, axis=1)
    beta = drag.di_felice(np.full(n, d), w, 0.7, RHO, MU)
    ksl, us = drag.momentum_exchange(cmap, beta, v, grid.cell_volume)
    fluid = np.sum(ksl[:, None] * grid.cell_volume * (u_cell - us), axis=0)
    particles = np.sum(beta[:, None] * (u_b - v), axis=0)
    np.testing.assert_allclose(fluid, particles, rtol=1e-9, atol=1e-12 * np.abs(particles).max())
    assert np.max(np.abs(fluid - particles)) / np.max(np.abs(particles)) < 1e-6


def test_coupled_forces_through_a_simulation():
    from dem.material import ContactMaterial
    from dem.simulation import Simulation
    from dem.state import build_bodies, sphere_template

    rng = np.random.default_rng(4)
    grid = UniformGrid.box([0, 0, 0], [0.1, 0.1, 0.1], (10, 10, 10))
    n, d = 50, 0.004
    bodies, spheres = build_bodies(
        rng.random((n, 3)) * 0.1, np.full(n, d), np.zeros(n), [sphere_template()], 2650.0
    )
    bodies.velocity[:] = rng.normal(scale=0.01, size=(n, 3))
    sim = Simulation(bodies, spheres, ContactMaterial(), 1e-5, [0, 0, 0], [0.1, 0.1, 0.1])
    vf = VoidFraction(grid, "divided")
    cmap = vf.build_for(sim)
    u = np.tile([0.02, 0.0, 0.0], (grid.n_cells, 1))
    grad_p = np.tile([0.0, 0.0, -RHO * G], (grid.n_cells, 1))  # hydrostatic
    eps = vf.fluid_fraction(cmap, np.pi / 6 * sim.bodies.diameter**3).eps
    forces = drag.CoupledFluidForces("di_felice", RHO, MU, added_mass=0.0)
    loads = forces.apply(sim, cmap, u, grad_p, np.ones(grid.n_cells), eps)
    vp = np.pi / 6 * d**3
    np.testing.assert_allclose(sim.ext_force[:, 2], RHO * G * vp)  # buoyancy
    np.testing.assert_allclose(sim.fluid_vel, u[:n])
    ksl, us = drag.momentum_exchange(cmap, loads["beta_drag"], sim.bodies.velocity, 1e-6)
    fluid = np.sum(ksl[:, None] * 1e-6 * (u - us), axis=0)
    np.testing.assert_allclose(fluid, loads["drag"].sum(axis=0), rtol=1e-9)

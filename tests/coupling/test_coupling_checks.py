"""Coupling stability checks: closed forms, the lagged dense-bed recurrence, and the verdicts."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from coupling.physics.checks import (
    CouplingStabilityError,
    CouplingWarning,
    check_coupling,
    dense_bed_interval_limit,
    lagged_bed_amplification,
    report_findings,
    response_time,
    terminal_velocity,
)

G = 9.81


def test_terminal_velocity_stokes_limit_and_balance():
    # 10 um glass bead in water: Re = 8e-4, Stokes within 0.15 * Re^0.687 = 0.11 %
    d, rho_s, rho_f, mu = 10e-6, 2500.0, 1000.0, 1e-3
    stokes = (rho_s - rho_f) * G * d * d / (18 * mu)
    w = terminal_velocity(d, rho_s, rho_f, mu)
    assert w == pytest.approx(stokes, rel=2e-3) and w < stokes
    # 5 mm gravel: Re ~ 2000, Newton regime (Cd = 0.44): 0.5 rho w^2 Cd pi d^2 / 4 = weight
    d, rho_s = 5e-3, 2650.0
    w = terminal_velocity(d, rho_s, rho_f, mu)
    assert rho_f * d * w / mu > 1000.0
    weight = (rho_s - rho_f) * G * math.pi / 6 * d**3
    drag = 0.5 * rho_f * w * w * 0.44 * math.pi * d * d / 4
    assert drag == pytest.approx(weight, rel=1e-9)
    # and below Re = 1000 the Schiller-Naumann balance (1 mm glass in a viscous liquid, Re ~ 1)
    d, rho_s, mu = 1e-3, 2500.0, 0.0267
    w = terminal_velocity(d, rho_s, rho_f, mu)
    re = rho_f * d * w / mu
    weight = (rho_s - rho_f) * G * math.pi / 6 * d**3
    assert 3 * math.pi * mu * d * w * (1 + 0.15 * re**0.687) == pytest.approx(weight, rel=1e-9)


def test_response_time_closed_form():
    d, rho_s, mu = 1e-3, 2500.0, 0.0267
    assert response_time(d, rho_s, 1000.0, mu, slip=0.0) == pytest.approx(
        rho_s * d * d / (18 * mu), rel=1e-12
    )
    # Re = 1: correction 1.15
    assert response_time(d, rho_s, 1000.0, mu, slip=mu / (1000.0 * d)) == pytest.approx(
        rho_s * d * d / (18 * mu * 1.15), rel=1e-12
    )


def _iterate_bed(dt_macro, tau_b, eps, n_sub, n_macro=40):
    """The closed-column bed of the module docstring, stepped as the driver does it.

    Per macro step: u_n = -r v_n (no net volume flux), the explicit pressure-gradient force
    per unit mass -r (v_n - u_n) / tau_b, then n_sub DEM steps of two implicit half kicks
    towards u_n. Returns v after each macro step.
    """
    r = (1.0 - eps) / eps
    h = dt_macro / n_sub
    v = 1.0
    out = []
    for _ in range(n_macro):
        u = -r * v
        f = -r * (v - u) / tau_b
        for _ in range(2 * n_sub):
            v = (v + 0.5 * h * (f + u / tau_b)) / (1.0 + 0.5 * h / tau_b)
        out.append(v)
    return np.array(out)


@pytest.mark.parametrize("eps", [0.4, 0.5, 0.65])
def test_lagged_bed_growth_factor_matches_the_recurrence(eps):
    tau_b = 0.01
    for dt_macro, n_sub in ((0.001, 5), (0.004, 20), (0.02, 7)):
        v = _iterate_bed(dt_macro, tau_b, eps, n_sub)
        g = lagged_bed_amplification(dt_macro, tau_b, eps, n_sub)
        np.testing.assert_allclose(v[1:] / v[:-1], g, rtol=1e-9)


def test_dense_bed_limit_separates_decay_from_growth():
    tau_b, eps = 0.01, 0.4
    limit = dense_bed_interval_limit(tau_b, eps)
    assert limit == pytest.approx(tau_b * math.log(1 / (1 - 2 * eps**2)), rel=1e-12)
    assert abs(lagged_bed_amplification(0.99 * limit, tau_b, eps)) < 1.0
    assert abs(lagged_bed_amplification(1.01 * limit, tau_b, eps)) > 1.0
    assert abs(lagged_bed_amplification(limit, tau_b, eps)) == pytest.approx(1.0, rel=1e-12)
    # iterate well past the limit: the bed velocity blows up (oscillating)
    v = _iterate_bed(3 * limit, tau_b, eps, n_sub=200)
    assert abs(v[-1]) > 1e3 and v[-1] * v[-2] < 0
    # dilute suspension: stable for any interval (G -> -(1/eps^2 - 1) > -1)
    assert dense_bed_interval_limit(tau_b, 0.75) == math.inf
    assert abs(lagged_bed_amplification(100.0, tau_b, 0.75)) < 1.0


_GRAVEL = dict(
    d_min=0.04,
    d_max=0.12,
    rho_s=2650.0,
    rho_f=1000.0,
    mu=1e-3,
    dt_macro=5e-4,
    n_sub=4,
    cell_size=0.05,
    mode="unresolved",
    v_max=4.4,
    eps_bed=0.38,
    drag_law="beetstra",
)


def test_paper_gravel_scene_passes_but_warns_about_coarse_cells():
    """dam_break_coupled: 0.05 m cells for 0.04-0.12 m gravel are too small for unresolved
    coupling (warning), but nothing diverges: the bed limit is ten times the 0.5 ms interval."""
    found = {f.name: f for f in check_coupling(**_GRAVEL)}
    assert found["dense_bed"].level == "ok" and found["dense_bed"].limit > 10 * 5e-4
    assert found["courant"].level == "ok"
    assert found["courant"].value == pytest.approx(4.4 * 5e-4 / 0.05)
    assert found["size_ratio"].level == "warning"
    lines = []
    with pytest.warns(CouplingWarning, match="cell / largest diameter = 0.417"):
        report_findings(list(found.values()), log=lines.append)
    assert len(lines) == 1


def test_long_interval_with_implicit_drag_is_only_a_warning():
    # 0.2 mm sand in a dilute cloud, interval 5 tau_p: stable (implicit drag), warned
    args = dict(
        _GRAVEL,
        d_min=2e-4,
        d_max=2e-4,
        cell_size=2e-3,
        v_max=0.02,
        eps_bed=0.95,
        dt_macro=0.02,
        drag_law="di_felice",
    )
    found = {f.name: f for f in check_coupling(**args)}
    assert found["response_time"].level == "warning"
    assert found["response_time"].value / found["response_time"].limit > 4
    assert found["dense_bed"].level == "ok"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)
        report_findings(list(found.values()))


def test_dense_bed_of_fine_particles_with_long_interval_is_an_error():
    args = dict(
        _GRAVEL,
        d_min=2e-4,
        d_max=2e-4,
        cell_size=2e-3,
        v_max=0.02,
        eps_bed=0.4,
        dt_macro=0.02,
        drag_law="di_felice",
    )
    found = {f.name: f for f in check_coupling(**args)}
    assert found["dense_bed"].level == "error"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)
        with pytest.raises(CouplingStabilityError, match="dense bed"):
            report_findings(list(found.values()))
    # the same bed with an interval below the limit passes
    ok = dict(args, dt_macro=0.5 * found["dense_bed"].limit)
    assert {f.name: f for f in check_coupling(**ok)}["dense_bed"].level == "ok"


def test_courant_above_one_is_an_error_and_resolved_size_rule():
    found = {f.name: f for f in check_coupling(**dict(_GRAVEL, v_max=120.0))}
    assert found["courant"].level == "error" and found["courant"].value == pytest.approx(1.2)
    res = dict(_GRAVEL, mode="resolved", cell_size=0.004)
    f = {f.name: f for f in check_coupling(**res)}["size_ratio"]
    assert f.level == "ok" and f.value == pytest.approx(10.0)
    f = {f.name: f for f in check_coupling(**dict(res, cell_size=0.01))}["size_ratio"]
    assert f.level == "warning" and f.value == pytest.approx(4.0)


def test_grain_sized_cells_pass_only_with_a_validated_kernel():
    """Cells below 3 d_max: accepted with a kernel of >= 2 d_max on cells of <= half of it (the
    measured regime, test_validation_grain_sized_cells.py); otherwise a warning naming the
    measured error and the kernel width that would pass."""

    def size(**kw):
        return {f.name: f for f in check_coupling(**dict(_GRAVEL, **kw))}["size_ratio"]

    default = size(cell_size=0.1, void_fraction="kernel", kernel_width=0.24)  # make case's
    assert default.level == "ok" and "validated grain-sized-cell regime" in default.message
    assert default.value == pytest.approx(2.0)
    narrow = size(cell_size=0.1, void_fraction="kernel", kernel_width=0.2)
    assert narrow.level == "warning" and "below the validated 2 d_max = 0.24 m" in narrow.message
    coarse = size(cell_size=0.15, void_fraction="kernel", kernel_width=0.24)
    assert coarse.level == "warning" and "not resolved by the mesh" in coarse.message
    divided = size(cell_size=0.1, void_fraction="divided")
    assert divided.level == "warning" and "48 % above Ergun" in divided.message
    assert "kernel_width >= 2 d_max = 0.24 m" in divided.message
    big = size(cell_size=0.36, void_fraction="divided")
    assert big.level == "ok" and big.value == pytest.approx(3.0)

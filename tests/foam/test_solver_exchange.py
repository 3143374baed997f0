"""demInterFoam's coupled modes: static porous fields and the file exchange with the DEM.

* static, uniform alphaSolid = 0.5 and Ksl = 0: in model A a uniform fluid fraction cancels
  from every term, so the flow equals the eps = 1 flow to round-off;
* exchange: Python plays the DEM side with :mod:`coupling.foam.exchange` for 3 macro steps and a
  stop; a strong uniform drag (Ksl = 1e6 kg m^-3 s^-1, Us = 0) holds the collapsing column
  back below the Darcy bound |U| <= rho_w g / Ksl;
* resolved (direct forcing): Archimedes on a submerged fixed block, fluid held in a block;
* faults: exchange timeout and an out-of-order message stop the solver with a message.
"""

from __future__ import annotations

import os
import select
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from coupling.foam.install import INSTALLED_BINARY

RHO_WATER = 1000.0  # kg/m^3, damBreak's constant/transportProperties
G = 9.81  # m/s^2

_PATCHES = '    ".*" { type zeroGradient; }\n    defaultFaces { type empty; }\n'


def _uniform_field(case: Path, name: str, cls: str, dims: str, value: str) -> None:
    text = (
        "FoamFile\n{\n    version 2.0;\n    format ascii;\n"
        f"    class {cls};\n    object {name};\n}}\n"
        f"dimensions {dims};\ninternalField uniform {value};\n"
        f"boundaryField\n{{\n{_PATCHES}}}\n"
    )
    (case / "0" / name).write_text(text)


def _coupling(mode: str, extra: str = "") -> str:
    return f"mode {mode};\nepsMin 0.2;\n{extra}"


@pytest.mark.openfoam
def test_static_uniform_porosity_cancels(
    tmp_path, foam_env, dem_solver, dambreak_factory, solver_runner
):
    """Uniform eps = 0.5 gives the eps = 1 flow to round-off; both are interFoam's flow up to
    the continuity-error term -Sp(ddt(eps rho) + div(eps rhoPhi), U) that interFoam omits."""
    from coupling.foam.fields import read_internal_field

    n = dambreak_factory.n_cells
    ref = dambreak_factory(tmp_path / "ref", end_time=0.05)
    u = {}
    for solid in ("0", "0.5"):
        porous = tmp_path / f"porous{solid}"
        shutil.copytree(ref, porous)
        (porous / "constant" / "couplingProperties").write_text(
            "FoamFile { version 2.0; format ascii; class dictionary; object couplingProperties; }\n"
            + _coupling("static")
        )
        _uniform_field(porous, "alphaSolid", "volScalarField", "[0 0 0 0 0 0 0]", solid)
        _uniform_field(porous, "Ksl", "volScalarField", "[1 -3 -1 0 0 0 0]", "0")
        _uniform_field(porous, "Us", "volVectorField", "[0 1 -1 0 0 0 0]", "(0 0 0)")
        log = solver_runner(dem_solver, porous)
        assert "Coupling: mode static" in log
        eps = read_internal_field(porous / "0.05" / "alphac", n)
        np.testing.assert_allclose(eps, 1.0 - float(solid), rtol=0, atol=1e-15)
        u[solid] = read_internal_field(porous / "0.05" / "U", n)

    solver_runner(INSTALLED_BINARY, ref)  # stock interFoam
    u_ref = read_internal_field(ref / "0.05" / "U", n)
    scale = np.abs(u_ref).max()
    assert scale > 0.1
    assert np.abs(u["0.5"] - u["0"]).max() < 1e-10 * scale
    assert np.abs(u["0"] - u_ref).max() < 1e-4 * scale


@pytest.mark.openfoam
def test_exchange_three_macro_steps_then_stop(tmp_path, dem_solver, dambreak_factory):
    from coupling.foam.exchange import dem_endpoints
    from coupling.foam.fields import read_internal_field
    from coupling.foam.runner import LongRunningSolver

    n = dambreak_factory.n_cells
    ksl = 1.0e6
    dt_macro = 0.01
    case = dambreak_factory(
        tmp_path / "exchange",
        end_time=0.03,
        write_interval=1.0,
        coupling=_coupling("exchange", 'exchangeDir "exchange";\nexchangeTimeout 30;\n'),
    )
    ends = dem_endpoints(case / "exchange", n)
    fields = {
        "alphaSolid": np.full(n, 0.4),
        "Us": np.zeros((n, 3)),
        "Ksl": np.full(n, ksl),
    }
    with LongRunningSolver("demInterFoam", case) as solver:
        # the solver signals each message on the channel's wake-up pipe
        first = case / "exchange" / "to_dem" / "step.00000000.json"
        deadline = time.monotonic() + 60
        while not first.exists() and solver.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        # the byte follows the header's rename: wait for it (a fixed sleep raced on a loaded
        # machine, and the pipe is non-blocking)
        poller = select.poll()
        poller.register(ends.incoming.wake.fd, select.POLLIN)
        assert poller.poll(60_000), "no wake-up byte within 60 s of the first header"
        assert os.read(ends.incoming.wake.fd, 16) == b"\x01"
        header, got = ends.incoming.read_step(0, timeout=60, peer=solver)
        assert header.time == 0.0
        assert got["U"].shape == (n, 3) and got["gradp"].shape == (n, 3)
        assert got["p"].shape == (n,) and got["alpha.water"].shape == (n,)
        assert np.abs(got["U"]).max() == 0.0
        # hydrostatic start: grad p = rho_w*g (downwards) inside the water column
        water = got["alpha.water"] > 0.999
        assert water.sum() > 20
        gradp_y = np.median(got["gradp"][water, 1])
        assert abs(gradp_y + RHO_WATER * G) < 0.02 * RHO_WATER * G
        for step in range(3):
            t0, t1 = step * dt_macro, (step + 1) * dt_macro
            ends.outgoing.write_step(step, t0, fields, end_time=t1)
            header, got = ends.incoming.read_step(step + 1, timeout=60, peer=solver)
            assert header.step == step + 1
            assert abs(header.time - t1) < 1e-12
        ends.outgoing.write_step(3, 3 * dt_macro, {}, command="stop")
        assert solver.wait(timeout=60) == 0

    # Darcy bound: the drag balances at most the hydrostatic driving rho_w*g
    assert np.abs(got["U"]).max() < 2.0 * RHO_WATER * G / ksl
    log = (case / "log.demInterFoam").read_text()
    assert "Exchange: stop received at step 3" in log
    alpha_solid = read_internal_field(case / "0.03" / "alphaSolid", n)
    np.testing.assert_allclose(alpha_solid, 0.4, rtol=0, atol=1e-15)
    # every header taken: only the channel's data file and its wake-up pipe are left
    left = sorted(p.name for p in (case / "exchange" / "to_fluid").iterdir())
    assert left == ["fields.bin", "wake.fifo"]


def _resolved_case(factory, dest, end_time, solid_box, water_top=None):
    """Coarse damBreak in static resolved mode with a fixed solid box (alphaSolid = 1, Us = 0).

    ``water_top``: if given, water fills the whole width up to this height (a tank at rest).
    """
    from coupling.foam.runner import run_app

    case = factory(
        dest,
        end_time=end_time,
        coupling=_coupling("static", "resolved on;\ndirectForcingFactor 10;\n"),
    )
    _uniform_field(case, "alphaSolid", "volScalarField", "[0 0 0 0 0 0 0]", "0")
    _uniform_field(case, "Ksl", "volScalarField", "[1 -3 -1 0 0 0 0]", "0")
    _uniform_field(case, "Us", "volVectorField", "[0 1 -1 0 0 0 0]", "(0 0 0)")
    (lo, hi) = solid_box
    regions = (
        f"boxToCell {{ box ({lo[0]} {lo[1]} -1) ({hi[0]} {hi[1]} 1);"
        " fieldValues ( volScalarFieldValue alphaSolid 1 ); }"
    )
    defaults = "volScalarFieldValue alphaSolid 0"
    if water_top is not None:
        regions += (
            f" boxToCell {{ box (-1 -1 -1) (1 {water_top} 1);"
            " fieldValues ( volScalarFieldValue alpha.water 1 ); }"
        )
        defaults += " volScalarFieldValue alpha.water 0"
    (case / "system" / "setSolidDict").write_text(
        "FoamFile { version 2.0; format ascii; class dictionary; object setSolidDict; }\n"
        f"defaultFieldValues ( {defaults} );\nregions ( {regions} );\n"
    )
    run_app("setFields", case, ["-dict", "system/setSolidDict"])
    run_app("postProcess", case, ["-func", "writeCellVolumes", "-time", "0"])
    return case


@pytest.mark.openfoam
def test_resolved_submerged_block_feels_archimedes_force(
    tmp_path, dem_solver, dambreak_factory, solver_runner
):
    """Tank at rest, fixed block fully submerged: force density = rho_w*g upwards in every
    solid cell, and its integral is Archimedes' rho_w*g*V (paper eqs. 11-12)."""
    from coupling.foam.fields import read_internal_field

    n = dambreak_factory.n_cells
    case = _resolved_case(
        dambreak_factory, tmp_path / "tank", 0.02, ((0.1, 0.1), (0.25, 0.2)), water_top=0.4
    )
    log = solver_runner(dem_solver, case)
    assert "resolved 1" in log
    out = case / "0.02"
    solid = read_internal_field(out / "alphaSolid", n) > 0.5
    volume = read_internal_field(case / "0" / "V", n)
    assert solid.sum() >= 12
    force = read_internal_field(out / "forceDensity", n)
    np.testing.assert_allclose(force[solid, 1], RHO_WATER * G, rtol=0.01)
    assert np.abs(force[solid, 0]).max() < 0.01 * RHO_WATER * G
    total = (force[solid, 1] * volume[solid]).sum()
    archimedes = RHO_WATER * G * volume[solid].sum()
    assert abs(total - archimedes) < 0.01 * archimedes
    assert np.abs(read_internal_field(out / "U", n)).max() < 1e-3


@pytest.mark.openfoam
def test_resolved_block_holds_fluid_still_in_collapse(
    tmp_path, dem_solver, dambreak_factory, solver_runner
):
    """A fixed block at the foot of the collapsing column: direct forcing keeps the fluid in it
    nearly still (|U| < 10 % of the flow's maximum) while the water pushes it up and out."""
    from coupling.foam.fields import read_internal_field

    n = dambreak_factory.n_cells
    case = _resolved_case(dambreak_factory, tmp_path / "collapse", 0.02, ((0, 0), (0.06, 0.06)))
    solver_runner(dem_solver, case)
    out = case / "0.02"
    solid = read_internal_field(out / "alphaSolid", n) > 0.5
    volume = read_internal_field(case / "0" / "V", n)
    assert 6 <= solid.sum() <= 20
    speed = np.linalg.norm(read_internal_field(out / "U", n), axis=1)
    assert speed.max() > 0.1
    assert speed[solid].max() < 0.1 * speed.max()
    force = read_internal_field(out / "forceDensity", n)
    total = (force[solid] * volume[solid, None]).sum(axis=0)
    assert total[0] > 0.0 and total[1] > 0.0


@pytest.mark.openfoam
@pytest.mark.parametrize("fault", ["timeout", "out_of_order"])
def test_exchange_faults_stop_the_solver_with_a_message(
    tmp_path, dem_solver, dambreak_factory, fault
):
    from coupling.foam.exchange import dem_endpoints
    from coupling.foam.runner import LongRunningSolver

    n = dambreak_factory.n_cells
    case = dambreak_factory(
        tmp_path / fault,
        end_time=0.03,
        coupling=_coupling("exchange", "exchangeTimeout 1;\n"),
    )
    ends = dem_endpoints(case / "exchange", n)
    fields = {"alphaSolid": np.zeros(n), "Us": np.zeros((n, 3)), "Ksl": np.zeros(n)}
    with LongRunningSolver("demInterFoam", case) as solver:
        ends.incoming.read_step(0, timeout=60, peer=solver)
        if fault == "out_of_order":
            ends.outgoing.write_step(1, 0.01, fields, end_time=0.02)
        code = solver.wait(timeout=30)
    assert code != 0
    log = (case / "log.demInterFoam").read_text()
    if fault == "timeout":
        assert "nothing arrived for step 0 within 1 s (exchangeTimeout)" in log
    else:
        assert "out-of-order message: expected step 0, found step 1" in log


@pytest.mark.openfoam
def test_free_surface_off_is_single_phase_water_at_rest(
    tmp_path, dem_solver, dambreak_factory, solver_runner
):
    """freeSurface off: no alpha transport, alpha.water = 1 everywhere; the damBreak box then is
    a water-filled tank open at the top, which stays at rest with p - p_top = rho_w g (H - y)."""
    from coupling.foam.fields import read_internal_field
    from coupling.foam.runner import run_app

    n = dambreak_factory.n_cells
    case = dambreak_factory(
        tmp_path / "single", end_time=0.02, coupling="mode none;\nfreeSurface off;\n"
    )
    log = solver_runner(dem_solver, case)
    assert "freeSurface 0" in log and "MULES" not in log
    run_app("postProcess", case, ["-func", "writeCellCentres", "-time", "0"])
    out = case / "0.02"
    np.testing.assert_array_equal(read_internal_field(out / "alpha.water", n), 1.0)
    assert np.abs(read_internal_field(out / "U", n)).max() < 1e-3
    y = read_internal_field(case / "0" / "C", n)[:, 1]
    p = read_internal_field(out / "p", n)
    slope = np.polyfit(y, p, 1)[0]
    assert abs(slope + RHO_WATER * G) < 0.01 * RHO_WATER * G

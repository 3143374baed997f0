"""Hard cases of the coupled CFD-DEM run: each must run without NaN or blow-up.

Each test's docstring says why its case is hard. All use :class:`CoupledRun` with the real
demInterFoam on small boxes (seconds each). The pressure / drag coupling is explicit in the
fluid fields of ``t_n`` and implicit in the slip (see :mod:`coupling.physics.checks`).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from coupling.physics.checks import CouplingWarning, response_time, terminal_velocity
from coupling.scene.schema import scene_from_dict


def box_scene(
    name, upper, bodies, *, material, fluid, coupled, end, output, periodic_y=False, x1=None
):
    """A closed coupled box with a floor; ``bodies`` as the scene's explicit list; the wall
    ``x1`` at ``upper`` (or at x = ``x1``, m, inside the box)."""
    data = {
        "name": name,
        "fluid": "coupled",
        "gravity": [0, 0, -9.81],
        "domain": {"lower": [0, 0, 0], "upper": list(upper), "periodic_y": periodic_y},
        "material": {"poisson_ratio": 0.3, **material},
        "walls": [
            {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]},
            {"name": "x0", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
            {
                "name": "x1",
                "kind": "plane",
                "point": list(upper) if x1 is None else [x1, 0, 0],
                "normal": [-1, 0, 0],
            },
        ],
        "particles": {"source": "explicit", "bodies": bodies},
        "time": {"end": end, "output_interval": output, "impact_velocity": 0.5},
        "fluid_properties": {"water_level": upper[2], "added_mass": 0.5, **fluid},
        "coupled": {"mode": "unresolved", "eps_min": 0.3, **coupled},
    }
    return scene_from_dict(data, Path(__file__))


def newton_terminal_velocity(d, rho_s, rho_f, mu, g=9.81):
    """Terminal velocity, m/s, with the full Schiller-Naumann curve (Cd = 0.44 above Re 1000).

    Bisection on ``(rho_s - rho_f) g pi d^3 / 6 = Cd(Re) rho_f w^2 pi d^2 / 8``: an
    independent check of :func:`coupling.physics.checks.terminal_velocity` (which capped Re
    at 1000 and gave 1.12 m/s for this sphere before it was fixed).
    """
    from coupling.physics.drag import schiller_naumann_cd

    lo, hi = 1e-6, 100.0
    for _ in range(200):
        w = 0.5 * (lo + hi)
        cd = float(schiller_naumann_cd(rho_f * d * w / mu))
        if cd * rho_f * w * w * math.pi * d * d / 8 > (rho_s - rho_f) * g * math.pi * d**3 / 6:
            hi = w
        else:
            lo = w
    return 0.5 * (lo + hi)


def finite_fluid(case_dir):
    """Largest |U| over all written time folders (raises on NaN)."""
    from coupling.foam.case import time_directories
    from coupling.foam.fields import read_internal_field, read_n_cells

    n = read_n_cells(case_dir)
    worst = 0.0
    for t, folder in time_directories(case_dir):
        if t == 0.0:  # the start folder holds the template's macros
            continue
        u = read_internal_field(folder / "U", n)
        assert np.isfinite(u).all(), f"NaN in {folder / 'U'}"
        worst = max(worst, float(np.abs(u).max()))
    return worst


@pytest.mark.openfoam
def test_light_particle_with_long_coupling_interval(tmp_path, solver_built):
    """Density ratio 1.05, coupling interval 10 x the explicit limit 2 tau_p.

    Hard because an explicit drag ``beta (u - v_n)`` held over an interval longer than
    ``2 tau_p`` overshoots and diverges (forward Euler on ``dv/dt = -(v - u)/tau_p``); and a
    light particle has a short ``tau_p`` and a large added mass (0.5 of the displaced
    water: half its own mass). Here tau_p = 1.17 ms and the interval 23.4 ms (one macro step
    of 10 fluid steps). The implicit drag must put the sphere on its terminal velocity
    (Stokes, 0.54 mm/s) without overshoot; the check only warns.
    """
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    rho_s, rho_f, mu, d = 1050.0, 1000.0, 0.05, 1e-3
    tau = response_time(d, rho_s, rho_f, mu)
    w = terminal_velocity(d, rho_s, rho_f, mu)
    assert tau == pytest.approx(rho_s * d * d / (18 * mu), rel=0.01)  # Re = 0.01
    dt_macro = 20.0 * tau
    scene = box_scene(
        "light_particle",
        (0.02, 0.02, 0.02),
        [{"position": [0.01, 0.01, 0.012], "diameter": d}],
        material={"density": rho_s, "youngs_modulus": 1e6, "restitution": 0.5},
        fluid={"density": rho_f, "viscosity": mu, "drag_law": "schiller_naumann"},
        coupled={
            "cell_size": 0.005,
            "fluid_dt": dt_macro / 10,
            "fluid_steps_per_macro": 10,
            "free_surface": False,
            "void_fraction": "divided",
        },
        end=10 * dt_macro,
        output=dt_macro,
    )
    with pytest.warns(CouplingWarning, match="response time"):
        h5 = CoupledRun(scene, tmp_path / "run", vtk=False).run()
    vz = read_particle_file(h5).velocity[:, 0, 2]
    assert np.isfinite(vz).all()
    # one interval is 20 tau_p: from the first output on the sphere is at terminal velocity
    assert -vz[1] == pytest.approx(w, rel=0.01)  # no overshoot after the first interval
    # then +2 % in 0.23 s: the sphere drags the water of its 5 mm cell along (two-way)
    np.testing.assert_allclose(-vz[1:], w, rtol=0.03)
    assert np.all(np.diff(-vz[1:]) > -0.005 * w)  # no oscillation (measured: one 0.2 % dip)
    assert finite_fluid(tmp_path / "run" / "fluid") < 10 * w


@pytest.mark.openfoam
def test_compacted_bed_in_cells_smaller_than_the_particles(tmp_path, solver_built):
    """A bed at eps = 0.36 (bcc lattice, 4 mm spheres) on 2.02 mm cells, in still water.

    Hard because the unresolved map then puts up to a whole sphere's volume into a cell
    smaller than it: cells reach alphaSolid > 1 - eps_min and the floor must move the excess
    to neighbours (its redistribution must neither lose volume nor leave eps < eps_min),
    while Ksl of cells inside the bed is huge (Gidaspow's Ergun branch at eps 0.3, 5e5
    kg m^-3 s^-1): the pressure must stay hydrostatic and the bed at rest.
    """
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    d = 4e-3
    r = 0.5 * d
    a = 2.0 * d / math.sqrt(3.0) * 1.02  # bcc cube edge (touching at 1.0), opened by 2 %
    n, layers = 3, 4
    width_x, width_y = (n - 0.5) * a + d, n * a  # walls in x, periodic in y
    cell = width_y / 7  # 2.02 mm; the box is a whole number of these cells on every axis
    bodies = []
    for k in range(layers):
        for j in range(n):
            for i in range(n):
                corner = np.array([r + i * a, (j + 0.25) * a, r + k * a])
                for p in (corner, corner + 0.5 * a):
                    bodies.append({"position": [float(x) for x in p], "diameter": d})
    top = r + (layers - 0.5) * a + r
    eps_bulk = 1.0 - 2.0 * math.pi / 6.0 * d**3 / a**3  # bcc: two spheres per cube
    assert eps_bulk == pytest.approx(0.359, abs=0.001)
    scene = box_scene(
        "compacted_bed",
        tuple(math.ceil(e / cell - 1e-6) * cell for e in (width_x, width_y, top + 3 * d)),
        bodies,
        material={"density": 2650.0, "youngs_modulus": 5e7, "restitution": 0.3},
        fluid={"density": 1000.0, "viscosity": 1e-3, "drag_law": "gidaspow"},
        coupled={
            "cell_size": cell,
            "fluid_dt": 2.5e-4,
            "fluid_steps_per_macro": 1,
            "free_surface": False,
            "void_fraction": "divided",
        },
        end=0.05,
        output=0.01,
        periodic_y=True,
        x1=width_x,  # at the lattice's side; the box (and mesh) is up to a cell wider
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)  # size ratio 0.5: warned, by design
        run = CoupledRun(scene, tmp_path / "run", vtk=False)
        h5 = run.run()
    part = read_particle_file(h5)
    speed = np.linalg.norm(part.velocity, axis=2)
    assert np.isfinite(speed).all()
    # the bcc layers fall 2 % of a cube edge onto each other and rattle; measured max speed
    # 74, 62, 53, 41, 42 mm/s at 10-50 ms (decaying), median 30 -> 2 mm/s: no blow-up
    fastest = speed[1:].max(axis=1)
    assert fastest.max() < 0.1
    assert fastest[-1] < 0.7 * fastest[0]
    assert np.median(speed[-1]) < 0.005
    summary = json.loads((tmp_path / "run" / "timings.json").read_text())
    assert max(s.get("max_alpha_solid", 0.0) for s in summary["steps"]) <= 0.7 + 1e-9
    # known weakness: single sub-particle cells carry interstitial |U| of 0.45 m/s at 10 ms,
    # decaying to 0.23 m/s at 50 ms (mean |U| 22 -> 8 mm/s): bounded, not physical
    assert finite_fluid(tmp_path / "run" / "fluid") < 1.0


@pytest.mark.openfoam
def test_particle_crossing_the_free_surface_at_speed(tmp_path, solver_built):
    """A 5 mm glass sphere hits the free surface at 2 m/s (4.2 x its terminal velocity).

    Hard because within one macro step the sphere goes from air (beta of air, no buoyancy)
    to water: the mixture density and viscosity it sees jump by 1000 and 60, beta by about
    100, and the fluid receives a Ksl that brakes a 2 m/s body inside one interface cell,
    where the VOF alpha and the eps source of continuity meet. The sphere must slow toward
    its water terminal velocity (0.47 m/s) without a rebound or NaN, and the water stay calm
    (no velocity above the impact speed).
    """
    from coupling.runs.coupled_driver import CoupledRun
    from dem.output import read_particle_file

    v0 = 2.0
    scene = box_scene(
        "surface_impact",
        (0.1, 0.04, 0.2),
        [{"position": [0.05, 0.02, 0.16], "velocity": [0.0, 0.0, -v0], "diameter": 0.005}],
        material={"density": 2500.0, "youngs_modulus": 1e7, "restitution": 0.5},
        fluid={
            "density": 1000.0,
            "viscosity": 1e-3,
            "drag_law": "schiller_naumann",
            "water_level": 0.12,
        },
        coupled={
            "cell_size": 0.01,
            "fluid_dt": 5e-4,
            "fluid_steps_per_macro": 2,
            "free_surface": True,
            "void_fraction": "kernel",
            "kernel_width": 0.02,
        },
        end=0.06,
        output=0.005,
        periodic_y=True,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)
        h5 = CoupledRun(scene, tmp_path / "run", vtk=False).run()
    part = read_particle_file(h5)
    vz = part.velocity[:, 0, 2]
    z = part.position[:, 0, 2]
    assert np.isfinite(vz).all()
    assert z[-1] < 0.12 - 0.03  # well under the surface
    w = newton_terminal_velocity(0.005, 2500.0, 1000.0, 1e-3)
    assert w == pytest.approx(0.472, abs=0.001)
    under = z < 0.12 - 0.01
    assert (vz < 0).all()  # no rebound
    assert -vz[-1] < 0.8 * v0 and -vz[-1] > 0.8 * w  # braked toward w
    assert np.all(np.diff(-vz[under]) < 0.05)  # decelerates monotonically in water
    assert finite_fluid(tmp_path / "run" / "fluid") < v0


@pytest.mark.openfoam
def test_particle_leaving_the_fluid_domain_stops_with_a_clear_message(tmp_path, solver_built):
    """A sphere thrown up through the lid of the box leaves the fluid mesh.

    Hard because the fluid mesh ends there: the void fraction map has no cell for it and the
    interpolation none to read, so the run must stop with an error that names the body and
    the time (and the scene option), not index outside the grid or hang; the solver must be
    stopped (no orphan process) and the run marked failed.
    """
    from coupling.runs.coupled_driver import CoupledRun
    from coupling.runs.dem_driver import DomainLeft

    scene = box_scene(
        "leaving",
        (0.1, 0.04, 0.1),
        [
            {"position": [0.05, 0.02, 0.05], "velocity": [0.0, 0.0, 0.0], "diameter": 0.005},
            {"position": [0.03, 0.02, 0.08], "velocity": [0.0, 0.0, 3.0], "diameter": 0.005},
        ],
        material={"density": 2500.0, "youngs_modulus": 1e7, "restitution": 0.5},
        fluid={"density": 1.2, "viscosity": 1.8e-5, "drag_law": "schiller_naumann"},
        coupled={
            "cell_size": 0.01,
            "fluid_dt": 5e-4,
            "fluid_steps_per_macro": 2,
            "free_surface": False,
            "void_fraction": "divided",
        },
        end=0.05,
        output=0.01,
        periodic_y=True,
    )
    run = CoupledRun(scene, tmp_path / "run", vtk=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)
        with pytest.raises(DomainLeft, match=r"left the domain.*first ids \[1\]"):
            run.run()
    assert run.solver.returncode is not None
    with pytest.raises(ProcessLookupError):
        os.killpg(run.solver.pid, 0)
    marker = json.loads((tmp_path / "run" / "gravelfoam-run.json").read_text())
    assert marker["status"] == "failed"


# ------------------------------------------------- resolved bodies near neutral buoyancy
def _near_neutral_scene(rho_s, cells_per_d, end=0.6, fluid_dt=None):
    """The resolved settling sphere (``scenes/examples/resolved_settling_sphere.toml``) at
    density ``rho_s``, with the project's own fluid step unless ``fluid_dt`` is given (particle
    Courant number 0.35 of the wall-corrected terminal velocity, as
    :func:`coupling.physics.settling_validation.settling_scene` chooses it)."""
    import tomllib

    from coupling.physics.settling_validation import COURANT, SCENE_PATH
    from coupling.physics.wall_factor import settling_reference

    data = tomllib.loads(SCENE_PATH.read_text())
    data["material"]["density"] = rho_s
    d = float(data["particles"]["bodies"][0]["diameter"])
    h = d / cells_per_d
    ref = settling_reference(d, rho_s, 1000.0, 0.25, 0.06)
    data["coupled"]["cell_size"] = h
    data["coupled"]["fluid_dt"] = COURANT * h / ref.w if fluid_dt is None else fluid_dt
    data["time"]["end"] = end
    data["time"]["output_interval"] = data["coupled"]["fluid_dt"]
    return scene_from_dict(data, SCENE_PATH)


def test_resolved_feedback_model_meets_the_measured_growth_factors():
    """The model of :func:`coupling.physics.checks.resolved_feedback_amplification` against the
    growth factors measured with demInterFoam (docs/coupling_validation.md, 2025 row)."""
    from coupling.physics.checks import resolved_feedback_amplification
    from coupling.physics.wall_factor import settling_reference

    # (rho_s, macro step s, DEM steps, measured |G|)
    for rho_s, dt, n_sub, measured in (
        (1160.0, 0.04127, 318, 1.77),
        (1160.0, 0.02751, 212, 1.46),
        (1160.0, 0.01179, 91, 1.01),
        (1160.0, 0.007222, 56, 0.88),
        (2000.0, 0.007895, 61, 0.66),
    ):
        wall = settling_reference(0.01, rho_s, 1000.0, 0.25, 0.06).wall_factor
        tau = response_time(0.01, rho_s, 1000.0, 0.25) * wall
        amp = resolved_feedback_amplification(dt, 0.01, rho_s, 1000.0, 0.25, tau, n_sub)
        assert amp == pytest.approx(measured, rel=0.09), (rho_s, dt, amp, measured)
    # the growth factor rises with the step and with rho_f / rho_s
    tau = response_time(0.01, 1160.0, 1000.0, 0.25)
    g = [
        resolved_feedback_amplification(dt, 0.01, 1160.0, 1000.0, 0.25, tau)
        for dt in (1e-3, 4e-3, 1.6e-2, 6.4e-2)
    ]
    assert np.all(np.diff(g) > 0)
    assert resolved_feedback_amplification(1.6e-2, 0.01, 1100.0, 1000.0, 0.25, tau) > g[2]


def test_near_neutral_resolved_sphere_at_the_project_step_is_refused():
    """Density ratio 1.16 at 4 and 6 cells per d with the project's step: the run diverged
    (velocity reversing every 1-2 macro steps from t = 0.1 s, growth 1.77 and 1.46 per step,
    then a DEM fault) while the checks said ok. Now refused before anything is written,
    naming coupled.fluid_dt, its value and the limit; at the limit the scene passes, and the
    validation case (density ratio 2) passes at 4, 8 and 12 cells per d."""
    from coupling.physics.checks import CouplingStabilityError
    from coupling.physics.settling_validation import settling_scene
    from coupling.runs.coupled_driver import CoupledRun

    for cells in (4, 6):
        scene = _near_neutral_scene(1160.0, cells)
        out = Path("/nonexistent-gravelfoam-run")
        with pytest.raises(CouplingStabilityError) as err:
            CoupledRun(scene, out, vtk=False)
        text = str(err.value)
        assert "coupled.fluid_dt = " in text and "resolved_feedback" in text
        assert "density ratio rho_s / rho_f = 1.16" in text
        limit = float(text.split("coupled.fluid_dt <= ")[1].split(" s")[0])
        assert 0.006 < limit < 0.009  # measured stable at 7.2 ms (|G| 0.88 at 4, 0.90 at 6)
        assert not out.exists()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CouplingWarning)
            CoupledRun(_near_neutral_scene(1160.0, cells, fluid_dt=limit), out, vtk=False)
    for cells in (4, 8, 12):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CouplingWarning)
            CoupledRun(settling_scene(cells), Path("/nonexistent-gravelfoam-run"), vtk=False)


def test_a_body_too_light_for_resolved_forcing_names_the_density():
    """Far lighter than the fluid, no step is stable (the added mass alone amplifies)."""
    from coupling.physics.checks import check_coupling

    args = dict(
        d_min=0.01,
        d_max=0.01,
        rho_s=200.0,
        rho_f=1000.0,
        mu=0.25,
        dt_macro=1e-3,
        n_sub=10,
        cell_size=0.00125,
        mode="resolved",
        v_max=0.01,
        eps_bed=1.0,
        drag_law="schiller_naumann",
    )
    found = {f.name: f for f in check_coupling(**args)}["resolved_feedback"]
    assert found.level == "error" and found.limit == 0.0 and "too light" in found.message
    ok = {f.name: f for f in check_coupling(**dict(args, rho_s=1000.0))}["resolved_feedback"]
    assert ok.level == "ok" and ok.limit == 1e-3


@pytest.mark.openfoam
def test_a_diverging_resolved_run_stops_within_a_few_macro_steps(
    tmp_path, solver_built, monkeypatch
):
    """The refused scene (density ratio 1.16, 4 cells per d, 41 ms) forced to run by lifting
    the check's limit: it must stop at the start of a macro step once the sphere reversed
    twice at speeds above 3 x the scene's speed scale (before: it ran until the sphere left
    the box at 0.45 s, speeds of 1.8 m/s), with the solver stopped and the run marked
    failed."""
    import coupling.physics.checks as checks
    from coupling.runs.coupled_driver import CoupledRun, CouplingDiverged

    monkeypatch.setattr(checks, "RESOLVED_FEEDBACK_LIMIT", math.inf)
    run = CoupledRun(_near_neutral_scene(1160.0, 4), tmp_path / "run", vtk=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)
        with pytest.raises(CouplingDiverged, match=r"reversed its direction 2 times") as err:
            run.run()
    assert err.value.field == "body velocity"
    assert err.value.step <= 8  # measured 6 (t = 0.25 s); the growth starts at about 0.1 s
    assert len(run.history) == err.value.step
    assert run.solver.returncode is not None
    marker = json.loads((tmp_path / "run" / "gravelfoam-run.json").read_text())
    assert marker["status"] == "failed"


def test_divergence_watch_reversals_and_solver_cpu():
    """:class:`coupling.runs.divergence.DivergenceWatch` on made-up histories."""
    from coupling.runs.divergence import DivergenceWatch, gradp_bound

    def feed(watch, vz):
        return [watch.bodies(np.array([[0.0, 0.0, v], [0.0, 0.0, -0.01]])) for v in vz]

    # a bounce: one reversal, even a fast one; a body at rest jittering: slow reversals
    assert not any(feed(DivergenceWatch(0.1), [-0.1, -0.35, 0.32, 0.2, 0.1, -0.05]))
    assert not any(feed(DivergenceWatch(0.1), [1e-6, -2e-6, 3e-6, -4e-6, 5e-6]))
    # growing alternation above 3 x 0.1 m/s: found at the second fast reversal
    seen = feed(DivergenceWatch(0.1), [-0.1, 0.2, -0.35, 0.5, -0.8])
    assert seen[:4] == [None] * 4 and "body 0 reversed its direction 2 times" in seen[4]
    # a change of the body count starts again
    w = DivergenceWatch(0.1)
    feed(w, [-0.4, 0.5])
    assert w.bodies(np.array([[0.0, 0.0, -0.6]])) is None

    w = DivergenceWatch(0.1)
    cpu = np.cumsum([0.0, 3.0, 0.3, 0.31, 0.29, 0.3, 0.32, 25.0])  # start, steady, a cut step
    found = [w.solver_cpu(c) for c in cpu]
    assert found[:-1] == [None] * 7 and "cutting its time step" in found[-1]
    w = DivergenceWatch(0.1)  # fast steps: the absolute floor of 2 s
    assert not any(w.solver_cpu(c) for c in np.cumsum([0, 1, 0.01, 0.01, 0.01, 0.01, 1.5]))
    assert w.solver_cpu(None) is None
    # the bound of the resolved case: 20 x (rho_s g + rho v / dt + rho v^2 / h)
    b = gradp_bound(1160.0, 1000.0, 9.81, 0.0298, 0.0413, 0.0025)
    assert b == pytest.approx(
        20 * (1160 * 9.81 + 1000 * 0.0298 / 0.0413 + 1000 * 0.0298**2 / 0.0025)
    )
    # with the viscous term mu v / h^2
    b = gradp_bound(1160.0, 1000.0, 0.0, 0.005, 0.04, 0.0025, viscosity=0.25)
    assert b == pytest.approx(20 * (1000 * 0.005 / 0.04 + 1000 * 0.005**2 / 0.0025 + 200.0))

"""Fluid forces on bodies at the periodic boundary, on the floor and at the walls (issue 13).

A coupled run of the quick spheres slope (0.05 m cells, kernel 0.2 m, fluid_dt 5e-4 s, one
fluid step per macro step) blew up at t = 4.993 s: a 40 mm sphere resting on the floor near
the periodic y boundary got 7.7e6 N from the fluid (speed 6212 m/s = F dt / m in one DEM
step). The DEM side of the fluid forces is not the cause (tests 1-3: the kernel map, the
gather of U, grad p and eps and the loads are exact and continuous across the periodic
boundary, at its exact position, outside [lower, upper), on the floor and at the x walls).
The cause was demInterFoam's time stepping: runTime.value() is a running sum of deltaT and
fell behind the DEM's macro-step ends (n + 1) dt_macro by round-off, 5.5e-13 s after 9985
steps of 5e-4 s; once that passed the end-of-step tolerance the solver took one extra step
of 5.5e-13 s, whose pressure (its 1/deltaT terms) reached ~1e11 Pa/m with U unchanged (the
speed check passed), and -V grad p did the rest. Test 4 is a coupled soak with the real
solver over 10,000 fluid steps (the sliver came at 9,990 with 10 per macro step): bodies
crossing the periodic boundary and resting on the floor and in the wall corners, the fluid
force on every body bounded by buoyancy and drag at every macro step, and exactly
``fluid_steps_per_macro`` fluid steps in every macro step.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from coupling.physics.drag import CoupledFluidForces, drag_beta
from coupling.physics.void_fraction import UniformGrid, VoidFraction

# the failing scene's fluid grid (domain 4 x 0.3 x 2 m, 0.05 m cells, periodic y)
LX, L, LZ, H = 4.0, 0.3, 2.0, 0.05
GRID = UniformGrid.box([0, 0, 0], [LX, L, LZ], (80, 6, 40), (False, True, False))
VF = VoidFraction(GRID, "kernel", eps_min=0.3, kernel_width=0.2)
RHO_W, RHO_S, MU, G, C_A = 1000.0, 2650.0, 8.9e-4, 9.81, 0.5
D = 0.04  # the failing body: a 40 mm sphere
R = D / 2

# positions along y at and around the periodic boundary y = 0 = L
Y_EDGES = [-1e-3, -1e-12, 0.0, 1e-12, 1e-3, L - 1e-3, L - 1e-12, L, L + 1e-12, L + 1e-3]


def _sim(pos, vel=None):
    """The body state CoupledFluidForces.loads reads, for 40 mm spheres at ``pos``."""
    n = len(pos)
    volume = np.pi / 6 * D**3
    bodies = SimpleNamespace(
        position=np.asarray(pos, dtype=float),
        velocity=np.zeros((n, 3)) if vel is None else np.asarray(vel, dtype=float),
        diameter=np.full(n, D),
        mass=np.full(n, RHO_S * volume),
    )
    return SimpleNamespace(bodies=bodies, gravity=np.array([0.0, 0.0, -G]))


def _loads(pos, fields, vel=None):
    """``CoupledFluidForces.loads`` of 40 mm spheres at ``pos`` in the cell ``fields``."""
    sim = _sim(pos, vel)
    cmap = VF.build(sim.bodies.position, np.full(len(pos), R), np.arange(len(pos) + 1))
    forces = CoupledFluidForces("di_felice", RHO_W, MU, added_mass=C_A)
    return forces.loads(sim, cmap, fields["U"], fields["gradp"], fields["alpha"], fields["eps"])


def _uniform_fields(u=(0.1, 0.05, -0.02), eps=0.8):
    n = GRID.n_cells
    return {
        "U": np.tile(u, (n, 1)),
        "gradp": np.tile([0.0, 0.0, -RHO_W * G], (n, 1)),  # hydrostatic
        "alpha": np.ones(n),
        "eps": np.full(n, eps),
    }


def _smooth_fields(centres=None):
    """Smooth fields, periodic in y (period L): U, a hydrostatic gradient plus a wave, eps."""
    c = GRID.cell_centres() if centres is None else centres
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    sy, cy = np.sin(2 * np.pi * y / L), np.cos(2 * np.pi * y / L)
    wave = np.sin(2 * np.pi * x / 1.3) * np.cos(2 * np.pi * z / 0.9)
    u = np.column_stack([0.2 + 0.1 * sy * wave, 0.05 * cy, -0.03 * sy + 0.01 * z])
    gradp = np.column_stack(
        [300.0 * sy + 50 * wave, 200.0 * cy, -RHO_W * G + 400.0 * sy * wave + 100.0 * z]
    )
    eps = 0.65 + 0.3 * sy * np.cos(2 * np.pi * x / 0.7)
    return {"U": u, "gradp": gradp, "alpha": np.ones(len(x)), "eps": eps}


def _closed_form_force():
    """Explicit load of a 40 mm sphere in still hydrostatic water, with the added mass folded
    in (coupling.physics.drag.added_mass_loads): s (1 + C_a) rho_w V g up, s = m/(m + m_a)."""
    v = np.pi / 6 * D**3
    m, m_a = RHO_S * v, C_A * RHO_W * v
    return m / (m + m_a) * (1.0 + C_A) * RHO_W * v * G


# ------------------------------------------------------------------ 1. closed form


def test_closed_form_loads_at_periodic_boundary_floor_and_walls():
    """Uniform U, hydrostatic grad p, uniform eps: every body gets exactly buoyancy (with the
    added mass) and the drag at its slip, wherever it sits: across y = 0 = L (also exactly
    on it, and a round-off outside [0, L) before the DEM wraps it), resting on or pressed
    into the floor, touching the x walls (its kernel reaching beyond them), in the corners."""
    xs = [R, R - 1e-4, 2.757, LX - R, LX - R + 1e-4]
    zs = [R, R - 1e-4, 0.5]
    pos = np.array([[x, y, z] for x in xs for y in Y_EDGES + [0.287, 0.5 * L] for z in zs])
    vel = np.tile([0.0, 0.05, 0.0], (len(pos), 1))
    fields = _uniform_fields()
    loads = _loads(pos, fields, vel)
    up = _closed_form_force()
    np.testing.assert_allclose(loads["force"][:, 2], up, rtol=1e-12)
    np.testing.assert_allclose(loads["force"][:, :2], 0.0, atol=1e-12 * up)
    slip = fields["U"][0] - vel[0]
    beta = drag_beta("di_felice", D, np.linalg.norm(slip), 0.8, RHO_W, MU)
    np.testing.assert_allclose(loads["beta_drag"], beta, rtol=1e-12)
    drag = np.tile(beta * slip, (len(pos), 1))
    np.testing.assert_allclose(loads["drag"], drag, rtol=1e-11, atol=1e-12 * np.abs(drag).max())
    np.testing.assert_allclose(loads["fluid_velocity"], np.tile(fields["U"][0], (len(pos), 1)))


# ------------------------------------------------------------------ 2. periodic boundary


def test_loads_continuous_across_periodic_boundary_and_equal_one_cell_away():
    """Smooth y-periodic fields: the loads of a sphere at y and at y +- L (the same point, as
    the DEM may hand it before wrapping) are the same to round-off; on either side of y = 0
    and y = L they differ by O(distance); and a sphere one cell further in y, in the field
    moved by one cell, gets the same loads as the sphere at the boundary."""
    fields = _smooth_fields()
    for x, z in ((2.757, R), (R, R), (1.3, 0.8)):
        pos = np.array([[x, y, z] for y in Y_EDGES])
        f = _loads(pos, fields)
        total = f["force"] + f["drag"]
        scale = np.abs(total).max()
        by_y = dict(zip(Y_EDGES, total, strict=True))
        # the same point seen from both sides of the period
        for a, b in (
            (-1e-3, L - 1e-3),
            (-1e-12, L - 1e-12),
            (0.0, L),
            (1e-12, L + 1e-12),
            (1e-3, L + 1e-3),
        ):
            np.testing.assert_allclose(by_y[a], by_y[b], rtol=0, atol=1e-12 * scale)
        # continuity across the boundary: the loads change by O(distance), not by a jump
        for a, b, dist in (
            (-1e-12, 1e-12, 2e-12),
            (L - 1e-12, L + 1e-12, 2e-12),
            (-1e-3, 1e-3, 2e-3),
            (L - 1e-3, L + 1e-3, 2e-3),
        ):
            assert np.abs(by_y[a] - by_y[b]).max() <= 1e-10 * scale + 50.0 * dist * scale
        # one cell away: the field moved by one cell in y (rolled along the j index)
        moved = {}
        for key, arr in fields.items():
            shaped = arr.reshape((40, 6, 80) + arr.shape[1:])
            moved[key] = np.roll(shaped, 1, axis=1).reshape(arr.shape)
        g = _loads(pos + [0.0, H, 0.0], moved)
        np.testing.assert_allclose(g["force"] + g["drag"], total, rtol=0, atol=1e-12 * scale)


# ------------------------------------------------------------------ 3. floor and x walls


def test_loads_continuous_through_floor_contact_and_at_x_walls():
    """A sphere sliding down onto the floor (its kernel reaching ever further below z = 0,
    mirrored back) and towards the x walls: the loads change smoothly, bounded by the field
    values around it (no folding artefact), and match the closed form in uniform fields."""
    fields = _smooth_fields()
    # |-V grad p - m_a g| s with s = m / (m + m_a) (the added mass folded in), per component
    v = np.pi / 6 * D**3
    s = RHO_S / (RHO_S + C_A * RHO_W)
    bound = s * (v * np.abs(fields["gradp"]).max(axis=0) + [0.0, 0.0, C_A * RHO_W * v * G])
    bound *= 1.0 + 1e-9
    zs = R + np.linspace(-2e-3, 2e-3, 41)
    for x, y in ((2.757, 0.287), (2.757, 1e-12), (R, L - 1e-12), (LX - R, 0.15)):
        pos = np.column_stack([np.full(zs.size, x), np.full(zs.size, y), zs])
        f = _loads(pos, fields)["force"]
        assert np.all(np.abs(f) <= bound)
        assert np.abs(np.diff(f, axis=0)).max() <= 0.02 * np.abs(f).max()
    xs = np.concatenate([R + np.linspace(-2e-3, 2e-3, 41), LX - R + np.linspace(-2e-3, 2e-3, 41)])
    for y in (0.0, 0.287, L - 1e-12):
        pos = np.column_stack([xs, np.full(xs.size, y), np.full(xs.size, R)])
        f = _loads(pos, fields)["force"]
        assert np.all(np.abs(f) <= bound)
        for half in (f[:41], f[41:]):
            assert np.abs(np.diff(half, axis=0)).max() <= 0.02 * np.abs(half).max()


# ------------------------------------------------------------------ 4. coupled soak


def _soak_scene(end, steps_per_macro):
    from coupling.scene.schema import scene_from_dict

    # 40 mm spheres on the floor: resting on y = 0 = L and a round-off from it, in the wall
    # corners (also across y = 0), and rolling across the periodic boundary both ways
    spots = [
        (0.2, 0.0, 0.0, 0.0),
        (0.1, L - 0.004, 0.0, 0.0),
        (0.0201, 0.003, 0.0, 0.0),
        (0.3799, 0.15, 0.0, 0.0),
        (0.3, 0.28, 0.0, 0.4),
        (0.15, 0.02, 0.0, -0.4),
        (0.0201, 0.2, 0.0, 0.3),
        (0.3799, 0.1, 0.0, -0.3),
    ]
    bodies = [
        {"position": [x, y, 0.0201], "velocity": [vx, vy, 0.0], "diameter": D}
        for x, y, vx, vy in spots
    ]
    data = {
        "name": "periodic_soak",
        "fluid": "coupled",
        "gravity": [0.0, 0.0, -G],
        "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.4, L, 0.4], "periodic_y": True},
        "material": {
            "density": RHO_S,
            "youngs_modulus": 5e7,
            "poisson_ratio": 0.33,
            "restitution": 0.7,
            "friction": 0.5,
        },
        "walls": [
            {"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]},
            {"name": "upstream", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
            {"name": "downstream", "kind": "plane", "point": [0.4, 0, 0], "normal": [-1, 0, 0]},
        ],
        "particles": {"source": "explicit", "bodies": bodies},
        "time": {"end": end, "output_interval": end},
        "fluid_properties": {
            "water_level": 0.3,
            "density": RHO_W,
            "viscosity": MU,
            "drag_law": "di_felice",
            "added_mass": C_A,
        },
        "run": {"checkpoint_interval": 0.0, "max_speed": 20.0},
        "coupled": {
            "mode": "unresolved",
            "cell_size": H,
            "fluid_dt": 5e-4,
            "fluid_steps_per_macro": steps_per_macro,
            "free_surface": True,
            "void_fraction": "kernel",
            "kernel_width": 0.2,
            "eps_min": 0.3,
            "concurrent": True,
        },
    }
    return scene_from_dict(data, Path("periodic_soak.toml"))


@pytest.mark.openfoam
def test_soak_periodic_crossings_floor_and_walls_keep_fluid_forces_physical(tmp_path, solver_built):
    """10,000 fluid steps of 5e-4 s, 10 per macro step (5 s): every body's fluid force stays
    within 3 (buoyancy with added mass + |drag|) at every macro step (measured: 1.3 times
    buoyancy at most; before the fix the extra fluid step of 5.5e-13 s after macro step 998
    gave a resting body 6.8e4 N and a ParticleFault at t = 4.995 s), and the solver takes
    exactly 10 fluid steps in every macro step, landing on each end time."""
    from coupling.runs.coupled_driver import FLUID_DIR, CoupledRun

    m, end = 10, 5.0
    run = CoupledRun(_soak_scene(end, m), tmp_path / "run", vtk=False)
    seen = []
    loads_of = run.forces.loads

    def recorded(sim, cmap, *args, **kwargs):
        out = loads_of(sim, cmap, *args, **kwargs)
        order = np.argsort(sim.bodies.body_id)
        seen.append(
            (
                sim.bodies.position[order].copy(),
                (out["force"] + out["drag"])[order],
                np.linalg.norm(out["drag"][order], axis=1),
            )
        )
        return out

    run.forces.loads = recorded
    run.run()

    n_macro = round(end / (5e-4 * m))
    assert len(seen) == n_macro
    pos = np.array([s[0] for s in seen])
    total = np.linalg.norm(np.array([s[1] for s in seen]), axis=2)
    drag = np.array([s[2] for s in seen])
    buoyancy = (1.0 + C_A) * RHO_W * G * np.pi / 6 * D**3
    ratio = total / (buoyancy + drag)
    worst = np.unravel_index(np.argmax(ratio), ratio.shape)
    assert ratio.max() <= 3.0, (
        f"fluid force {total[worst]:.3g} N on body {worst[1]} at macro step {worst[0]} "
        f"(buoyancy {buoyancy:.3g} N, drag {drag[worst]:.3g} N)"
    )
    # what the soak covered: crossings of y = 0 = L, bodies resting on the floor throughout
    crossings = int((np.abs(np.diff(pos[:, :, 1], axis=0)) > L / 2).sum())
    assert crossings >= 4
    assert (np.abs(pos[:, :, 2] - R) < 2e-3).all(axis=0).sum() >= 6
    assert (pos[:, :, 1].min(axis=0) < 0.02).sum() >= 3  # near the boundary at some time
    # the fluid's time steps: exactly m per macro step, never an extra sliver step
    log = (tmp_path / "run" / FLUID_DIR / "log.demInterFoam").read_text()
    times = re.findall(r"^Time = (\S+)$", log, flags=re.M)
    assert len(times) == n_macro * m
    assert len(set(times)) == len(times)

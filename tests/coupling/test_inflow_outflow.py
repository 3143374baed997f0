"""A current over a bed: coupled scenes with a velocity inlet and a pressure outlet.

``coupled.inlet_velocity`` opens the fluid channel's ends (:mod:`coupling.scene.schema`,
:class:`coupling.foam.case.SlopeCase` with ``ends = "inflow"``). Checked here:

* the scene keys: bad values (not positive, above the Courant limit of the fluid step, an
  inlet of air only) are refused by ``gravelfoam run`` with exit status 2, naming the key;
  the resolved scene of a scene without an inlet is unchanged, one with it reads back;
* the written case: an ``inlet`` and an ``outlet`` patch instead of the wall ``ends``, the
  inlet's alpha.water 1 below the water level and 0 above, VTK-readable start folder;
* two short coupled runs (0.4 s, 1 000 cells, a 5 mm sphere resting on the floor), water
  only and with a free surface: the water flux through the outlet equals the inlet's within
  1 %, the water level stays (volume and the outlet's water height, within 1 mm), the
  solver's log ends cleanly, and the fluid's drag on the sphere points downstream.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from coupling.scene.schema import SceneError, scene_from_dict, scene_text

#: Inlet velocity, m/s, and the channel: 0.4 m long, 0.1 m wide, 0.2 m deep, 2 cm cells.
U_IN = 0.1
LENGTH, WIDTH, DEPTH, CELL = 0.4, 0.1, 0.2, 0.02
LEVEL = 0.12

SCENE = {
    "name": "current_over_bed",
    "fluid": "coupled",
    "gravity": [0.0, 0.0, -9.81],
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [LENGTH, WIDTH, DEPTH]},
    "material": {
        "density": 2650.0,
        "youngs_modulus": 1e6,
        "poisson_ratio": 0.3,
        "restitution": 0.5,
    },
    "walls": [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.2, 0.05, 0.0025], "diameter": 0.005}],
    },
    "time": {"end": 0.4, "output_interval": 0.08, "impact_velocity": 0.1},
    "fluid_properties": {"water_level": DEPTH, "density": 1000.0, "viscosity": 1e-3},
    "coupled": {
        "mode": "unresolved",
        "cell_size": CELL,
        "fluid_dt": 2e-3,
        "fluid_steps_per_macro": 2,
        "free_surface": False,
        "void_fraction": "divided",
        "inlet_velocity": U_IN,
    },
}


def _scene(free_surface=False, **coupled):
    data = copy.deepcopy(SCENE)
    data["coupled"]["free_surface"] = free_surface
    if free_surface:
        data["fluid_properties"]["water_level"] = LEVEL
    data["coupled"].update(coupled)
    data["coupled"] = {k: v for k, v in data["coupled"].items() if v is not None}
    return data


# ----------------------------------------------------------------------------- scene keys


def test_inlet_key_reads_and_round_trips():
    scene = scene_from_dict(_scene())
    assert scene.coupled.inlet_velocity == U_IN
    assert "inlet_velocity = 0.1" in scene_text(scene)
    # without it: None, and the resolved text does not mention it (old runs' text unchanged)
    closed = scene_from_dict(_scene(inlet_velocity=None))
    assert closed.coupled.inlet_velocity is None
    assert "inlet_velocity" not in scene_text(closed)


@pytest.mark.parametrize(
    ("coupled", "free_surface", "level", "pattern"),
    [
        ({"inlet_velocity": 0.0}, False, None, r"coupled\.inlet_velocity = 0\.0: out of range"),
        ({"inlet_velocity": -0.1}, False, None, r"coupled\.inlet_velocity = -0\.1: out of"),
        ({"inlet_velocity": "fast"}, False, None, r"coupled\.inlet_velocity = 'fast': must be"),
        ({"inlet_velocity": 60.0}, False, None, r"coupled\.inlet_velocity = 60\.0: out of"),
        # 6 m/s * 2 ms / 2 cm = 0.6 > 0.5
        ({"inlet_velocity": 6.0}, False, None, r"Courant number .* = 0\.6 exceeds .* limit 0\.5"),
        ({}, True, 0.0, r"coupled\.inlet_velocity = 0\.1: needs water at the inlet"),
    ],
)
def test_bad_inlet_values_are_refused_with_exit_2(
    tmp_path, capsys, coupled, free_surface, level, pattern
):
    import tomllib

    from coupling.runs.cli import main
    from coupling.scene.toml_write import dumps_toml

    data = _scene(free_surface=free_surface, **coupled)
    if level is not None:
        data["fluid_properties"]["water_level"] = level
    with pytest.raises(SceneError, match=pattern):
        scene_from_dict(data)
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(data))
    assert tomllib.loads(path.read_text())["coupled"] == data["coupled"]
    status = main(["run", str(path), "--out", str(tmp_path / "out")])
    assert status == 2
    err = capsys.readouterr().err
    assert "coupled.inlet_velocity" in err
    assert not (tmp_path / "out").exists()


def test_fluid_case_has_an_inlet_and_an_outlet():
    from coupling.runs.coupled_driver import CoupledRun

    case = CoupledRun(scene_from_dict(_scene(free_surface=True)), "/nonexistent").fluid_case()
    assert (case.ends, case.inlet_velocity, case.free_surface) == ("inflow", U_IN, True)
    params = case.case_parameters()
    assert params["slopeEnds"] == "inflow"
    assert params["inletVelocity"] == params["initialVelocity"] == (U_IN, 0.0, 0.0)
    closed = CoupledRun(scene_from_dict(_scene(inlet_velocity=None)), "/x").fluid_case()
    assert (closed.ends, closed.case_parameters()["slopeEnds"]) == ("wall", "wall")


def test_case_refuses_inconsistent_ends():
    from coupling.foam.case import CaseParameterError, SlopeCase

    with pytest.raises(CaseParameterError, match=r"inlet_velocity = 0\.5 needs ends"):
        SlopeCase(cell_size=0.5, inlet_velocity=0.5)
    with pytest.raises(CaseParameterError, match=r"SlopeCase\.inlet_velocity = 0"):
        SlopeCase(cell_size=0.5, ends="inflow")
    with pytest.raises(CaseParameterError, match=r"SlopeCase\.ends = 'open'"):
        SlopeCase(cell_size=0.5, ends="open")
    with pytest.raises(CaseParameterError, match="needs water_depth > 0"):
        SlopeCase(cell_size=0.5, ends="inflow", inlet_velocity=1.0, water_depth=0.0)


# ----------------------------------------------------------------------------- the case


def _patch_arrays(path, time, names=("inlet", "outlet")):
    """Face areas (m^2), U (m/s) and alpha.water of the patches at ``time``, and the
    internal mesh (pyvista's OpenFOAM reader, which reads the binary time folders)."""
    import pyvista as pv

    with pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False) as caught:
        reader = pv.OpenFOAMReader(str(path / "case.foam"))
        reader.skip_zero_time = False
        reader.enable_all_patch_arrays()
        reader.enable_all_cell_arrays()
        reader.set_active_time_value(time)
        blocks = reader.read()
    assert [f"{e.kind}: {e.alert}" for e in caught.events] == []
    out = {}
    for name in names:
        patch = blocks["boundary"][name]
        area = np.asarray(patch.compute_cell_sizes(length=False, volume=False)["Area"])
        out[name] = (
            area,
            np.asarray(patch.cell_data["U"]),
            np.asarray(patch.cell_data["alpha.water"]),
            np.asarray(patch.cell_centers().points),
        )
    return out, blocks["internalMesh"]


@pytest.mark.openfoam
def test_written_case_patches_and_inlet_water(tmp_path, solver_built):
    from coupling.foam.case import generate_case
    from coupling.foam.fields import read_boundary
    from coupling.runs.coupled_driver import CoupledRun

    case = CoupledRun(scene_from_dict(_scene(free_surface=True)), "/x").fluid_case()
    path = generate_case(case, tmp_path, "case")
    patches = read_boundary(path / "constant" / "polyMesh" / "boundary")
    assert {k: p["type"] for k, p in patches.items()} == {
        "floor": "wall",
        "inlet": "patch",
        "outlet": "patch",
        "front": "wall",
        "back": "wall",
        "atmosphere": "patch",
    }
    ny, nz = round(WIDTH / CELL), round(DEPTH / CELL)
    assert int(patches["inlet"]["nFaces"]) == int(patches["outlet"]["nFaces"]) == ny * nz
    arrays, _ = _patch_arrays(path, 0.0)
    area, u, alpha, centre = arrays["inlet"]
    np.testing.assert_array_equal(alpha, (centre[:, 2] < LEVEL).astype(alpha.dtype))
    np.testing.assert_allclose(u, np.tile([U_IN, 0.0, 0.0], (len(u), 1)), atol=1e-7)
    # the outlet starts as the plug flow the channel starts with
    np.testing.assert_allclose(arrays["outlet"][1][:, 0], U_IN, rtol=1e-6)


# ----------------------------------------------------------------------------- coupled runs


def _run(tmp_path, monkeypatch, free_surface):
    """Run the scene; return the run folder, the run and the drag (N, (steps, 3)) the DEM
    felt on the sphere in each macro step."""
    import coupling.runs.coupled_driver as drv
    from coupling.foam.exchange import ExchangeChannel

    drags, seen_u = [], {}
    real_read, real_exchange = ExchangeChannel.read_step, drv.momentum_exchange

    def read_step(self, step, timeout, peer=None):
        header, fields = real_read(self, step, timeout, peer)
        if self.folder.name == "to_dem":
            seen_u["last"] = fields["U"].copy()
        return header, fields

    def momentum_exchange(cell_map, beta, velocity, cell_volume):
        drags.append(beta[:, None] * (cell_map.gather(seen_u["last"]) - velocity))
        return real_exchange(cell_map, beta, velocity, cell_volume)

    monkeypatch.setattr(ExchangeChannel, "read_step", read_step)
    monkeypatch.setattr(drv, "momentum_exchange", momentum_exchange)
    run = drv.CoupledRun(scene_from_dict(_scene(free_surface=free_surface)), tmp_path / "run")
    run.run()
    return tmp_path / "run", run, np.array([d[0] for d in drags])


@pytest.mark.openfoam
@pytest.mark.parametrize("free_surface", [False, True], ids=["water-only", "free-surface"])
def test_current_conserves_mass_keeps_level_and_drags_the_sphere(
    tmp_path, monkeypatch, solver_built, free_surface
):
    from coupling.foam.case import time_directories

    out, run, drag = _run(tmp_path, monkeypatch, free_surface)
    fluid = out / "fluid"
    log = (fluid / "log.demInterFoam").read_text()
    assert "Exchange: stop received at step" in log
    assert "FOAM FATAL" not in log and "nan" not in log.lower()
    assert run.solver.returncode == 0
    times = [t for t, _ in time_directories(fluid)]
    np.testing.assert_allclose(times, np.arange(6) * 0.08, atol=1e-9)

    level = LEVEL if free_surface else DEPTH
    inflow = U_IN * WIDTH * level  # water, m^3/s
    for t in times[1:]:
        arrays, mesh = _patch_arrays(fluid, t)
        area, u, alpha, _ = arrays["outlet"]
        outflow = float(np.sum(area * u[:, 0] * alpha))
        assert outflow == pytest.approx(inflow, rel=0.01), (t, outflow / inflow)
        a_in, u_in, alpha_in, _ = arrays["inlet"]
        assert float(np.sum(a_in * u_in[:, 0] * alpha_in)) == pytest.approx(inflow, rel=1e-6)
        # the water stays at its level: volume and the outlet's water height
        volume = np.asarray(mesh.compute_cell_sizes(length=False, area=False)["Volume"])
        water = float(np.sum(volume * np.asarray(mesh.cell_data["alpha.water"])))
        assert water / (LENGTH * WIDTH) == pytest.approx(level, abs=1e-3)
        assert float(np.sum(area * alpha)) / WIDTH == pytest.approx(level, abs=1e-3)
    # the current drags the resting sphere downstream (+x), far more than across or up
    assert len(drag) == run.n_macro
    late = drag[len(drag) // 2 :]
    assert (late[:, 0] > 0.0).all()
    assert np.abs(late[:, 1:]).max() < 0.5 * late[:, 0].min()

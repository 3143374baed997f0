"""The command line turns every expected failure into one message and a documented exit status.

0 done; 2 input (scene, output folder, missing OpenFOAM or solver), before any computing;
3 DEM fault; 4 an OS error while writing; 128 + signal after SIGINT/SIGTERM. Bad scene files
in detail are in test_bad_scene.py; faults and signals in test_faults.py.
"""

from __future__ import annotations

import errno
import sys
import types
from pathlib import Path

import pytest

import coupling.foam.env as foam_env
import coupling.foam.install as foam_setup
import coupling.foam.runner as foam_runner
from coupling.foam.errors import FoamNotInstalledError
from coupling.runs.cli import main
from coupling.scene.toml_write import dumps_toml

SCENE = {
    "name": "cli",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 0.04}],
    },
    "time": {"end": 0.01, "output_interval": 0.01},
}


def _write(folder: Path, data: dict, name: str = "scene.toml") -> Path:
    path = folder / name
    path.write_text(dumps_toml(data))
    return path


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_missing_scene_file(tmp_path, capsys):
    code, err = _run(capsys, "run", tmp_path / "nowhere.toml", "--out", tmp_path / "o")
    assert code == 2 and "cannot read the scene file" in err and "nowhere.toml" in err
    assert err.count("\n") == 1 and err.startswith("gravelfoam: error: ")
    assert not (tmp_path / "o").exists()


def test_bad_scene_is_refused_before_the_output_folder_is_made(tmp_path, capsys):
    scene = _write(tmp_path, dict(SCENE, material={"youngs_modulus": 5e6, "friction": 7.0}))
    code, err = _run(capsys, "run", scene, "--out", tmp_path / "o")
    assert code == 2 and "material.friction = 7.0" in err and "out of range" in err
    assert not (tmp_path / "o").exists()


def test_unsafe_time_step_is_refused_with_the_safe_one(tmp_path, capsys):
    scene = _write(tmp_path, dict(SCENE, time=dict(SCENE["time"], dt=0.01)))
    code, err = _run(capsys, "run", scene, "--out", tmp_path / "o")
    assert code == 2
    assert "time.dt = 0.01 s is above the stable limit" in err
    assert "allow_unsafe_dt = true" in err and "Rayleigh" in err
    assert not (tmp_path / "o").exists()


def test_unknown_command_and_missing_out(capsys):
    with pytest.raises(SystemExit) as info:
        main(["fly"])
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        main(["run", "scene.toml"])
    assert info.value.code == 2 and "--out" in capsys.readouterr().err


def test_disk_full_while_writing_gives_exit_4_and_the_way_on(tmp_path, capsys, monkeypatch):
    import coupling.runs.dem_driver as dem_driver

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "o" / "x"))

    monkeypatch.setattr(dem_driver, "write_resolved_scene", full)
    code, err = _run(capsys, "run", _write(tmp_path, SCENE), "--out", tmp_path / "o")
    assert code == 4
    assert "cannot write" in err and "No space left on device" in err and "--resume" in err


def test_an_unexpected_error_is_not_swallowed(tmp_path, monkeypatch):
    import coupling.runs.dem_driver as dem_driver

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(dem_driver, "write_resolved_scene", broken)
    with pytest.raises(ZeroDivisionError):
        main(["run", str(_write(tmp_path, SCENE)), "--out", str(tmp_path / "o")])


# --------------------------------------------------------------------------- OpenFOAM missing
# (build_foam_environment without etc files or without blockMesh: tests/foam/test_foam_env.py)


def test_missing_compiled_solver_names_the_command_that_builds_it(tmp_path, monkeypatch):
    case = tmp_path / "case"
    case.mkdir()
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setattr(foam_runner, "foam_environment", lambda: {"PATH": str(empty)})
    with pytest.raises(FoamNotInstalledError) as info:
        foam_runner.build_command("demInterFoam", case)
    assert "'demInterFoam' not found" in str(info.value) and "make openfoam" in str(info.value)


def test_missing_openfoam_package_names_the_apt_command(tmp_path, monkeypatch):
    monkeypatch.setattr(foam_setup, "INSTALLED_BINARY", tmp_path / "usr" / "bin" / "interFoam")
    monkeypatch.setattr(foam_setup, "_is_root", lambda: False)
    with pytest.raises(foam_setup.FoamSetupError) as info:
        foam_setup.ensure_openfoam_installed(quiet=True)
    msg = str(info.value)
    assert "OpenFOAM is not installed" in msg and "apt-get install -y openfoam" in msg
    assert "make openfoam" in msg


def test_cli_reports_missing_openfoam_as_an_input_error(tmp_path, capsys, monkeypatch):
    # The coupled driver asks foam_env for the environment before starting the solver; this
    # stand-in does just that, with the installation moved away.
    missing = tmp_path / "no_openfoam"

    class CoupledRun:
        def __init__(self, scene, out_dir, **kwargs):
            self.scene = scene

        def run(self):
            foam_env.build_foam_environment(project_dir=missing)

    monkeypatch.setitem(
        sys.modules, "coupling.runs.coupled_driver", types.SimpleNamespace(CoupledRun=CoupledRun)
    )
    data = dict(SCENE, fluid="coupled", coupled={"cell_size": 0.05})
    code, err = _run(capsys, "run", _write(tmp_path, data), "--out", tmp_path / "o")
    assert code == 2
    assert f"OpenFOAM etc files not found under {missing}/etc" in err
    assert "run `make openfoam`" in err

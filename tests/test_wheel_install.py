"""The package installs from its wheel and runs outside a checkout.

Builds the wheel of this checkout (no download: setuptools and wheel are dev dependencies),
installs it into a fresh virtual environment in a temporary folder (its dependencies seen
through a path entry to the running interpreter's site-packages, so nothing is downloaded),
and runs ``gravelfoam foam`` on the dam-break example from a folder outside the checkout:
the case templates must come from the package data, the build folder and the Numba cache from
the user cache folder (``XDG_CACHE_HOME``), never from the checkout or site-packages.
"""

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.openfoam]


def _run(cmd, **kw):
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert res.returncode == 0, f"{cmd[:3]} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return res


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not Path("/usr/bin/interFoam").exists():
        pytest.skip("OpenFOAM is not installed (make openfoam)")
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dist),
            str(ROOT),
        ],
        cwd=tmp,
    )
    wheels = list(dist.glob("gravelfoam-*.whl"))
    assert len(wheels) == 1, wheels
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    site = next(env_dir.glob("lib/python*/site-packages"))
    (site / "gravelfoam-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(env_dir / "bin" / "python"),
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            str(wheels[0]),
        ],
        cwd=tmp,
    )
    return tmp, env_dir, site


def test_the_installed_package_is_the_wheels(installed):
    tmp, env_dir, site = installed
    res = _run(
        [
            str(env_dir / "bin" / "python"),
            "-c",
            "import coupling.foam.paths as p, dem.template_data as t; "
            "print(p.in_checkout(), p.templates_dir(), t.DATA_FILE.is_file(), p.build_dir())",
        ],
        cwd=tmp,
        env=dict(os.environ, XDG_CACHE_HOME=str(tmp / "cache")),
    )
    in_checkout, templates, data, build = res.stdout.split()
    assert in_checkout == "False"
    assert Path(templates) == site / "coupling" / "foam" / "templates"
    assert (Path(templates) / "solver" / "demInterFoam" / "demInterFoam.C").is_file()
    assert data == "True"
    assert Path(build) == tmp / "cache" / "gravelfoam" / "build"
    version = _run([str(env_dir / "bin" / "gravelfoam"), "--version"], cwd=tmp).stdout
    assert version.startswith("gravelfoam ")


def test_gravelfoam_foam_runs_the_dam_break_outside_the_checkout(installed):
    tmp, env_dir, site = installed
    out = tmp / "dambreak"
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp / "cache"))
    env.pop("GRAVELFOAM_BUILD_DIR", None)
    env.pop("GRAVELFOAM_NUMBA_CACHE", None)
    scene = ROOT / "scenes" / "examples" / "foam_dambreak.toml"
    _run(
        [str(env_dir / "bin" / "gravelfoam"), "foam", str(scene), "--out", str(out)],
        cwd=tmp,
        env=env,
    )
    assert (out / "fluid" / "0.1" / "alpha.water").is_file()
    assert (out / "gravelfoam-run.json").is_file()
    # nothing was written into the installed package or the checkout's build folder
    assert not (site / "build").exists()
    assert not list(site.rglob("*.tmp"))

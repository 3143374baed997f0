"""Two set-ups at once (``python -m coupling.foam.install`` from two makes): one waits for
the other.

The children run the real :func:`coupling.foam.install.main` and
:func:`~coupling.foam.install.setup`
(the lock included) in a scratch build folder, with the OpenFOAM steps replaced by one light
step that takes a while, counts its runs and writes its stamp only once it has completed, like
the real steps. Nothing of the real ``build/`` folder is touched.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_CHILD = textwrap.dedent(
    """
    import os, sys, time
    from pathlib import Path
    from coupling.foam import install as fs

    build, seconds = Path(sys.argv[1]), float(sys.argv[2])
    build.mkdir(parents=True, exist_ok=True)
    fs.BUILD_DIR, fs.FOAM_BUILD_DIR = build, build / "foam"
    fs.SOURCE_PARENT_DIR = build / "openfoam-src"
    fs.ensure_openfoam_installed = lambda quiet=False: None
    fs.installed_package = lambda: fs.InstalledPackage("1-1", "openfoam", "1-1")

    def light_step(pkg, quiet=False):  # stands for fetching and unpacking the source tree
        tree = fs.SOURCE_PARENT_DIR / "tree"
        if fs._stamp_ok("source", "light\\n"):
            fs._log("source: present", quiet)
            return tree
        with open(build / "runs.log", "a") as log:
            log.write(f"{os.getpid()} start\\n")
        time.sleep(seconds)
        tree.mkdir(parents=True, exist_ok=True)
        with open(build / "runs.log", "a") as log:
            log.write(f"{os.getpid()} done\\n")
        fs._write_atomic(fs._stamp("source"), "light\\n")
        return tree

    fs.ensure_source = light_step
    fs.ensure_wmake_tools = lambda tree, quiet=False: None
    fs.ensure_lninclude = lambda tree, quiet=False: None
    fs.build_solver = lambda tree, quiet=False: build / "foam" / "bin" / "demInterFoam"
    sys.exit(fs.main([]))
    """
)


def _start(build: Path, seconds: float) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(build), str(seconds)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )


def _wait_for_line(path: Path, text: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and text in path.read_text():
            return
        time.sleep(0.02)
    raise AssertionError(f"{text!r} never appeared in {path}")


def _runs(build: Path) -> list[str]:
    return (build / "runs.log").read_text().splitlines()


def test_a_second_setup_waits_for_the_first_then_finds_the_work_done(tmp_path):
    build = tmp_path / "build"
    first = _start(build, 1.5)
    try:
        _wait_for_line(build / "runs.log", f"{first.pid} start")
        second = _start(build, 0.0)
        out2, err2 = second.communicate(timeout=120)
        out1, err1 = first.communicate(timeout=120)
    finally:
        first.kill()
    assert first.returncode == 0, err1
    assert second.returncode == 0, err2
    # the step ran once, in the first process, and was not entered by the second meanwhile
    assert _runs(build) == [f"{first.pid} start", f"{first.pid} done"]
    assert f"another set-up (process {first.pid}) holds {build / 'foam_setup.lock'}" in err2
    assert "waiting for it to finish" in err2 and "Traceback" not in err2
    assert "the other set-up has finished" in out2 and "source: present" in out2
    assert "done in" in out2.splitlines()[-1]


def test_a_setup_killed_half_way_is_redone_by_the_one_waiting(tmp_path):
    build = tmp_path / "build"
    first = _start(build, 60.0)
    try:
        _wait_for_line(build / "runs.log", f"{first.pid} start")
        second = _start(build, 0.2)
        waiting = second.stderr.readline()  # its first line, printed before it blocks
        first.send_signal(signal.SIGKILL)  # killed inside its step, before the stamp
        out2, err2 = second.communicate(timeout=120)
    finally:
        first.kill()
        first.wait(timeout=30)
    assert first.returncode == -signal.SIGKILL
    assert second.returncode == 0, err2
    assert "waiting for it to finish" in waiting and "Traceback" not in err2
    # the killed one left no stamp, so the second did the step itself, from the start
    assert _runs(build) == [f"{first.pid} start", f"{second.pid} start", f"{second.pid} done"]
    assert (build / "foam" / "stamp.source").read_text() == "light\n"
    assert not list((build / "foam").glob("*.tmp"))

"""The output folder: another run, foreign files and a second writer are refused; --overwrite
replaces a run and nothing else; the marker tells how a run ended.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coupling.runs.cli import main
from coupling.runs.run_folder import MARKER, RunFolder, RunFolderError
from coupling.scene.toml_write import dumps_toml

ROOT = Path(__file__).resolve().parents[2]

SCENE = {
    "name": "folder",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "walls": [
        {"name": "floor", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}
    ],
    "particles": {
        "source": "explicit",
        "bodies": [
            {"position": [0.1, 0.1, 0.05], "diameter": 0.04},
            {"position": [0.15, 0.1, 0.05], "diameter": 0.04},
            {"position": [0.125, 0.1, 0.1], "diameter": 0.04},
        ],
    },
    "time": {"end": 0.05, "output_interval": 0.01},
}


def _scene(folder: Path, end: float = 0.05) -> Path:
    data = dict(SCENE, time={"end": end, "output_interval": min(0.01, end)})
    path = folder / "scene.toml"
    path.write_text(dumps_toml(data))
    return path


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _marker(out: Path) -> dict:
    return json.loads((out / MARKER).read_text())


def test_a_fresh_folder_runs_and_the_marker_keeps_the_timings(tmp_path, capsys):
    out = tmp_path / "new" / "out"
    code, err = _run(capsys, "run", _scene(tmp_path), "--out", out)
    assert code == 0, err
    marker = _marker(out)
    assert marker["status"] == "finished" and marker["scene"] == "folder"
    assert marker["n_steps"] > 0 and marker["timings"]["dem_s"] > 0


def test_an_existing_run_is_refused_and_names_both_ways_out(tmp_path, capsys):
    scene, out = _scene(tmp_path), tmp_path / "out"
    assert _run(capsys, "run", scene, "--out", out)[0] == 0
    before = (out / "particles.h5").stat().st_mtime_ns
    code, err = _run(capsys, "run", scene, "--out", out)
    assert code == 2
    assert "holds another run" in err and "'folder'" in err and "'finished'" in err
    assert "--resume" in err and "--overwrite" in err
    assert (out / "particles.h5").stat().st_mtime_ns == before  # untouched


def test_overwrite_replaces_the_run_files(tmp_path, capsys):
    scene, out = _scene(tmp_path), tmp_path / "out"
    assert _run(capsys, "run", scene, "--out", out)[0] == 0
    stale = out / "vtk" / "particles_000099.vtp"
    stale.write_text("left by an older run")
    code, err = _run(capsys, "run", scene, "--out", out, "--overwrite")
    assert code == 0, err
    assert not stale.exists()
    assert (out / "particles.h5").is_file() and _marker(out)["status"] == "finished"


def test_a_folder_with_other_files_is_refused_and_kept(tmp_path, capsys):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("precious")
    for extra in ([], ["--overwrite"]):
        code, err = _run(capsys, "run", _scene(tmp_path), "--out", out, *extra)
        assert code == 2
        assert "not empty and holds no gravelfoam run" in err
    assert sorted(p.name for p in out.iterdir()) == ["chapter1.tex"]


def test_an_empty_existing_folder_is_used(tmp_path, capsys):
    out = tmp_path / "empty"
    out.mkdir()
    assert _run(capsys, "run", _scene(tmp_path), "--out", out)[0] == 0


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    out = tmp_path / "a_file"
    out.write_text("x")
    code, err = _run(capsys, "run", _scene(tmp_path), "--out", out)
    assert code == 2 and "exists and is not a folder" in err
    assert out.read_text() == "x"


def test_overwrite_and_resume_together_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", str(_scene(tmp_path)), "--out", str(tmp_path / "o"), "--overwrite",
              "--resume"])  # fmt: skip
    assert info.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_held_lock_refuses_a_second_writer(tmp_path, capsys):
    scene, out = _scene(tmp_path), tmp_path / "out"
    with RunFolder(out, "folder"):
        code, err = _run(capsys, "run", scene, "--out", out, "--overwrite")
        assert code == 2 and "another process is running" in err and "lock held" in err
        with pytest.raises(RunFolderError, match="lock held"):
            RunFolder(out, "folder", resume=True).open()
    assert _marker(out)["status"] == "finished"  # the holder closed normally


def test_two_runs_at_once_the_second_is_refused_and_the_first_finishes(tmp_path):
    # long enough that the first run is still going when the second starts (~1 s later)
    scene, out = _scene(tmp_path, end=20.0), tmp_path / "out"
    argv = [sys.executable, "-m", "coupling.runs.cli", "run", str(scene), "--out", str(out)]
    first = subprocess.Popen(argv, cwd=ROOT, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)  # fmt: skip
    try:
        t0 = time.monotonic()
        while not (out / "particles.h5").exists():
            assert first.poll() is None, first.communicate()[1]
            assert time.monotonic() - t0 < 60
            time.sleep(0.01)
        second = subprocess.run([*argv, "--overwrite"], cwd=ROOT, capture_output=True,
                                text=True, timeout=60)  # fmt: skip
        first_rc = first.poll()
        if first_rc is None:  # the second one really met a live run
            assert second.returncode == 2, second.stderr
            assert "lock held" in second.stderr
        _, err = first.communicate(timeout=120)
        assert first.returncode == 0, err
        assert first_rc is None, "the first run ended before the second started: test too short"
        assert _marker(out)["status"] == "finished"
    finally:
        if first.poll() is None:
            first.send_signal(signal.SIGKILL)
            first.communicate()

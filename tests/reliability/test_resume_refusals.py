"""A refused command leaves the run folder as it was, bit for bit (the run marker included).

Before: a corrupt or non-object ``gravelfoam-run.json`` gave a traceback; a refused
``--resume`` created a missing folder, marked a finished run "failed" and, for another scene,
wrote that scene's name into the marker. Each probe hashes every file of the folder before and
after the refused command and checks the exit status 2 and the one-line message.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from coupling.runs.cli import main
from coupling.runs.run_folder import MARKER
from coupling.scene.toml_write import dumps_toml

ROOT = Path(__file__).resolve().parents[2]

SCENE = {
    "name": "refusals",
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
    "time": {"end": 0.03, "output_interval": 0.01},
    "run": {"checkpoint_interval": 0.01},
}


def _write_scene(folder: Path, file_name: str = "scene.toml", **edits) -> Path:
    path = folder / file_name
    path.write_text(dumps_toml({**SCENE, **edits}))
    return path


def _tree(folder: Path) -> dict:
    """Every file (hidden ones included) with its SHA-256, and every sub-folder."""
    if not folder.exists():
        return {}
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "<dir>"
    return out


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished DEM run folder with checkpoints (made once, copied by each probe)."""
    root = tmp_path_factory.mktemp("finished")
    scene = _write_scene(root)
    out = root / "out"
    assert main(["run", str(scene), "--out", str(out)]) == 0
    assert json.loads((out / MARKER).read_text())["status"] == "finished"
    assert (out / "checkpoint.npz").is_file()
    return scene, out


def _copy(finished_run, tmp_path: Path, name: str = "out") -> Path:
    dest = tmp_path / name
    shutil.copytree(finished_run[1], dest)
    return dest


def _refused(capsys, argv, *words) -> str:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert lines and lines[-1].startswith("gravelfoam: error: "), err
    assert sum("gravelfoam: error" in line for line in lines) == 1, err
    for word in words:
        assert word in lines[-1], (word, lines[-1])
    return lines[-1]


BAD_MARKERS = [
    (b'{"scene": "refusals", "status": "fini', "is not valid JSON"),
    (b"[1, 2]", "holds an array, not a JSON object"),
    (b'"finished"', "holds a string, not a JSON object"),
    (b"null", "holds null, not a JSON object"),
    (b'{"status": "finished"}', "has no string 'scene'"),
    (b"\xff\xfe{}", "cannot read the run marker"),
]


@pytest.mark.parametrize("content, words", BAD_MARKERS, ids=[w for _, w in BAD_MARKERS])
def test_a_corrupt_or_non_object_marker_is_refused_and_nothing_changes(
    finished_run, tmp_path, capsys, content, words
):
    scene = finished_run[0]
    out = _copy(finished_run, tmp_path)
    (out / MARKER).write_bytes(content)
    before = _tree(out)
    for extra in ([], ["--overwrite"], ["--resume"]):
        _refused(capsys, ["run", scene, "--out", out, *extra], str(out / MARKER), words)
        assert _tree(out) == before, extra  # --overwrite deleted nothing
    _refused(capsys, ["run", out, "--resume"], str(out / MARKER), words)
    assert _tree(out) == before


def test_a_corrupt_marker_through_the_command_line_is_one_line_without_traceback(
    finished_run, tmp_path
):
    out = _copy(finished_run, tmp_path)
    (out / MARKER).write_text("{not json")
    before = _tree(out)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "coupling.runs.cli", "run", str(finished_run[0]), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=ROOT,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert (
        proc.stderr.strip()
        .splitlines()[-1]
        .startswith(f"gravelfoam: error: the run marker {out / MARKER} is not valid JSON")
    )
    assert _tree(out) == before


def test_a_refused_resume_leaves_the_folder_bit_for_bit(finished_run, tmp_path, capsys):
    scene = finished_run[0]
    other = _write_scene(tmp_path, "other.toml", material={"youngs_modulus": 6e6})
    renamed = _write_scene(tmp_path, "renamed.toml", name="another_name")
    cases = []

    out = _copy(finished_run, tmp_path, "other_settings")  # same name, other settings
    cases.append((out, ["run", other, "--out", out, "--resume"], ["written for another scene"]))

    out = _copy(finished_run, tmp_path, "other_name")
    words = ["holds a run of another scene", "'refusals'", "'another_name'"]
    cases.append((out, ["run", renamed, "--out", out, "--resume"], words))

    out = _copy(finished_run, tmp_path, "no_checkpoint")
    for npz in out.glob("checkpoint*.npz"):
        npz.unlink()
    cases.append((out, ["run", scene, "--out", out, "--resume"], ["no complete checkpoint"]))

    out = _copy(finished_run, tmp_path, "truncated_particles")
    h5 = out / "particles.h5"
    os.truncate(h5, h5.stat().st_size // 2)
    words = ["--resume: ", f"{h5} is truncated", "--overwrite"]
    cases.append((out, ["run", out, "--resume"], words))

    out = _copy(finished_run, tmp_path, "killed_then_other_scene")  # marker as after a kill
    marker = json.loads((out / MARKER).read_text())
    (out / MARKER).write_text(json.dumps({**marker, "status": "running"}, indent=1))
    cases.append((out, ["run", other, "--out", out, "--resume"], ["written for another scene"]))

    for out, argv, words in cases:
        before = _tree(out)
        _refused(capsys, argv, *words)
        assert _tree(out) == before, out.name  # the marker too: same status, same scene


def test_resume_into_a_missing_or_empty_folder_creates_nothing(finished_run, tmp_path, capsys):
    scene = finished_run[0]
    missing = tmp_path / "missing" / "out"
    _refused(capsys, ["run", scene, "--out", missing, "--resume"], str(missing), "does not exist")
    assert not missing.exists() and not missing.parent.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(capsys, ["run", scene, "--out", empty, "--resume"], str(empty), MARKER)
    assert list(empty.iterdir()) == []


def test_a_resume_that_is_accepted_still_marks_the_run(finished_run, tmp_path, capsys):
    out = _copy(finished_run, tmp_path)
    marker = json.loads((out / MARKER).read_text())
    (out / MARKER).write_text(json.dumps({**marker, "status": "interrupted"}, indent=1))
    assert main(["run", str(finished_run[0]), "--out", str(out), "--resume"]) == 0
    after = json.loads((out / MARKER).read_text())
    assert after["status"] == "finished" and after["scene"] == "refusals"
    assert after["updated"] > marker["updated"]

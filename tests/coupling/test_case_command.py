"""``gravelfoam case`` behaves like make: a finished run of the same scene is kept, an unfinished
one resumes, a changed one runs again; ``--jobs`` runs scenes in parallel processes and
``--seeds`` runs an ensemble of packings (:mod:`coupling.runs.case`).

The scenes are tiny explicit-body DEM runs (no OpenFOAM); the post-processing is replaced by a
recorder that writes the report file, since these scenes are not slopes.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

import coupling.runs.cli as cli
from coupling.runs.case import (
    TWIN_SUFFIX,
    has_twin,
    plan_job,
    post_groups,
    quiescent_twin,
    seeded_scenes,
    twin_pairs,
    with_twins,
)
from coupling.runs.run_folder import MARKER
from coupling.scene.schema import SceneError, load_scene, scene_digest
from coupling.scene.toml_write import dumps_toml

DEM = {
    "name": "tiny",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "walls": [{"name": "floor", "kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 0.04}],
    },
    "time": {"end": 0.02, "output_interval": 0.01},
    "run": {"checkpoint_interval": 0.01},
}

GENERATED = {
    "source": "generated",
    "diameters": [0.02],
    "volume_fractions": [1.0],
    "seed": 7,
    "packing": {"region_lower": [0.0, 0.0, 0.0], "region_upper": [0.3, 0.2, 0.1]},
}


def _scene(folder: Path, name: str, **edits) -> Path:
    data = copy.deepcopy(DEM)
    data["name"] = name
    for key, value in edits.items():
        section, k = key.split("__")
        data.setdefault(section, {})[k] = value
    path = folder / f"{name}.toml"
    path.write_text(dumps_toml(data))
    return path


@pytest.fixture
def posts(monkeypatch):
    """Replace the post-processing by a recorder that writes each folder's report."""
    calls = []

    def fake_post(dirs, reference, twins=None):
        # one twin or None per folder (cli._post's interface): the recorder lists the twins
        calls.append(
            [Path(d).name for d in dirs]
            + [f"twin:{Path(d).name}" for d in twins or () if d is not None]
        )
        for d in dirs:
            (Path(d) / "results").mkdir(exist_ok=True)
            (Path(d) / "results" / "report.md").write_text("report\n")
        return 0

    monkeypatch.setattr(cli, "_post", fake_post)
    return calls


def _case(capsys, *argv):
    code = cli.main(["case", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out + err


def test_a_second_case_keeps_finished_runs_and_reports_them(tmp_path, capsys, posts):
    a, b = _scene(tmp_path, "a"), _scene(tmp_path, "b")
    root = tmp_path / "root"
    code, text = _case(capsys, a, b, "--out", root)
    assert code == 0, text
    assert posts == [["a", "b"]]
    h5 = root / "a" / "particles.h5"
    stamp = h5.stat().st_mtime_ns
    marker = json.loads((root / "a" / MARKER).read_text())
    assert marker["status"] == "finished"
    assert marker["scene_digest"] == scene_digest(load_scene(a))

    code, text = _case(capsys, a, b, "--out", root)
    assert code == 0, text
    assert "a: up to date" in text and "b: up to date" in text
    assert str(root / "a" / "results" / "report.md") in text
    assert h5.stat().st_mtime_ns == stamp, "a finished run was run again"
    assert posts == [["a", "b"]], "nothing changed, yet the post-processing ran again"
    summary = json.loads((root / "case.json").read_text())
    assert [s["action"] for s in summary] == ["done", "done"]


def test_a_changed_scene_runs_again(tmp_path, capsys, posts):
    a = _scene(tmp_path, "a")
    root = tmp_path / "root"
    assert _case(capsys, a, "--out", root)[0] == 0
    a = _scene(tmp_path, "a", time__end=0.03)
    code, text = _case(capsys, a, "--out", root)
    assert code == 0, text
    assert "a: rerun (the scene changed)" in text
    from dem.output import read_particle_file

    assert read_particle_file(root / "a" / "particles.h5").time.size == 4


def test_an_unfinished_run_resumes_and_one_without_checkpoint_starts_again(tmp_path, capsys, posts):
    a = _scene(tmp_path, "a")
    root = tmp_path / "root"
    assert _case(capsys, a, "--out", root)[0] == 0
    marker_path = root / "a" / MARKER
    marker = json.loads(marker_path.read_text())
    marker["status"] = "interrupted"
    marker_path.write_text(json.dumps(marker))
    scene = load_scene(a)
    assert plan_job(scene, root / "a").action == "resume"
    code, text = _case(capsys, a, "--out", root)
    assert code == 0, text
    assert "a: resume (interrupted, resuming from its checkpoint)" in text
    assert json.loads(marker_path.read_text())["status"] == "finished"

    for ck in (root / "a").glob("checkpoint*.npz"):
        ck.unlink()
    marker = json.loads(marker_path.read_text())
    marker["status"] = "failed"
    marker_path.write_text(json.dumps(marker))
    job = plan_job(scene, root / "a")
    assert job.action == "rerun" and "cannot resume" in job.reason
    assert plan_job(scene, root / "a", overwrite=True).action == "rerun"
    assert plan_job(scene, tmp_path / "nowhere").action == "run"


def test_jobs_run_scenes_in_parallel_processes(tmp_path, capsys, posts):
    a, b = _scene(tmp_path, "a"), _scene(tmp_path, "b")
    root = tmp_path / "root"
    code, text = _case(capsys, a, b, "--out", root, "--jobs", "2")
    assert code == 0, text
    for name in ("a", "b"):
        assert json.loads((root / name / MARKER).read_text())["status"] == "finished"
        log = (root / "logs" / f"{name}.log").read_text()
        assert "particles:" in log
    assert [s["status"] for s in json.loads((root / "case.json").read_text())] == [0, 0]
    assert posts == [["a", "b"]]


def test_a_failing_parallel_run_is_named_with_its_log_and_its_status(tmp_path, capsys, posts):
    a = _scene(tmp_path, "a")
    # the body leaves the open domain at t = 0.02 s: a DEM fault (exit 3) during the run
    bad = copy.deepcopy(DEM["particles"])
    bad["bodies"] = [{"position": [0.1, 0.1, 0.05], "diameter": 0.04, "velocity": [10.0, 0, 0]}]
    data = copy.deepcopy(DEM)
    data["name"] = "bad"
    data["particles"] = bad
    data["run"]["stop_on_leave"] = "stop"
    data["time"]["end"] = 0.05
    b = tmp_path / "bad.toml"
    b.write_text(dumps_toml(data))
    root = tmp_path / "root"
    code, text = _case(capsys, a, b, "--out", root, "--jobs", "2")
    assert code == 3, text
    assert "case: bad stopped with status 3" in text and "DEM fault" in text
    assert posts == [], "post-processing ran although a run failed"


def test_seeds_make_an_ensemble_of_packings(tmp_path):
    data = copy.deepcopy(DEM)
    data["particles"] = GENERATED
    path = tmp_path / "gen.toml"
    path.write_text(dumps_toml(data))
    scene = load_scene(path)
    runs = seeded_scenes([scene, scene], 3)
    assert [s.name for s in runs[:3]] == ["tiny_seed7", "tiny_seed8", "tiny_seed9"]
    assert [s.particles.seed for s in runs] == [7, 8, 9, 7, 8, 9]
    assert len({scene_digest(s) for s in runs[:3]}) == 3
    assert seeded_scenes([scene], 1) == [scene]
    with pytest.raises(SceneError, match=r"--seeds = 0"):
        seeded_scenes([scene], 0)
    with pytest.raises(SceneError, match="no packing seed"):
        seeded_scenes([load_scene(_scene(tmp_path, "x"))], 2)


def test_post_groups_pair_the_two_scenes_by_seed():
    class J:
        def __init__(self, name):
            self.folder = Path(name)

    jobs = [J(n) for n in ("s0", "s1", "s2", "g0", "g1", "g2")]
    assert post_groups(jobs, 2, 3) == [
        [Path("s0"), Path("g0")],
        [Path("s1"), Path("g1")],
        [Path("s2"), Path("g2")],
    ]
    assert post_groups(jobs[:3], 3, 1) == [[Path("s0")], [Path("s1")], [Path("s2")]]


def test_seeds_of_explicit_bodies_are_refused_before_anything_runs(tmp_path, capsys, posts):
    a = _scene(tmp_path, "a")
    root = tmp_path / "root"
    code, text = _case(capsys, a, "--out", root, "--seeds", "2")
    assert code == 2 and "no packing seed" in text
    assert not root.exists()


COUPLED = {
    "fluid": "coupled",
    "fluid_properties": {"water_level": 0.25, "drag_law": "di_felice"},
    "coupled": {
        "mode": "unresolved",
        "cell_size": 0.05,
        "fluid_dt": 1e-3,
        "fluid_steps_per_macro": 1,
        "free_surface": True,
        "void_fraction": "kernel",
        "kernel_width": 0.1,
    },
}


def _coupled_scene(folder: Path, name: str, particles=None, box=False) -> Path:
    data = copy.deepcopy(DEM)
    data.update(copy.deepcopy(COUPLED))
    data["name"] = name
    if box:  # a 0.2 m x 0.1 m periodic slice with end walls
        data["domain"] = {"lower": [0, 0, 0], "upper": [0.2, 0.1, 0.2], "periodic_y": True}
        data["walls"] = data["walls"] + [
            {"name": "x0", "kind": "plane", "point": [0, 0, 0], "normal": [1, 0, 0]},
            {"name": "x1", "kind": "plane", "point": [0.2, 0, 0], "normal": [-1, 0, 0]},
        ]
        data["fluid_properties"]["water_level"] = 0.15
    data["particles"] = copy.deepcopy(particles or GENERATED)
    path = folder / f"{name}.toml"
    path.write_text(dumps_toml(data))
    return path


def test_the_quiescent_twin_is_the_same_scene_in_still_water(tmp_path):
    scene = load_scene(_coupled_scene(tmp_path, "wet"))
    twin = quiescent_twin(scene)
    assert twin.name == "wet" + TWIN_SUFFIX
    assert (twin.fluid, twin.coupled) == ("quiescent", None)
    for field in ("particles", "material", "walls", "time", "domain", "fluid_properties"):
        assert getattr(twin, field) == getattr(scene, field), field
    assert has_twin(scene) and not has_twin(twin)
    explicit = load_scene(_coupled_scene(tmp_path, "x", DEM["particles"]))
    assert not has_twin(explicit)  # nothing is packed: no packing to share
    runs = with_twins([scene, twin, explicit])
    assert [s.name for s in runs] == ["wet", "wet" + TWIN_SUFFIX, "x", "wet" + TWIN_SUFFIX]
    with pytest.raises(SceneError, match="has no quiescent twin"):
        quiescent_twin(twin)

    class J:
        def __init__(self, name):
            self.scene = type("S", (), {"name": name})
            self.folder = Path(name)

    pairs = twin_pairs([J("a"), J("b"), J("a" + TWIN_SUFFIX), J("c" + TWIN_SUFFIX)])
    assert pairs == {Path("a"): Path("a" + TWIN_SUFFIX)}


@pytest.mark.openfoam
def test_case_runs_each_coupled_scene_with_its_twin_from_the_same_packing(
    solver_built, tmp_path, capsys, posts
):
    """The coupled run and its twin start from the same packed bodies; the twin is
    post-processed first and the coupled run's report is given it; --no-twin skips it."""
    from dem.particle_file import read_particle_file

    small = dict(GENERATED, packing={"region_lower": [0, 0, 0], "region_upper": [0.2, 0.1, 0.04]})
    path = _coupled_scene(tmp_path, "wet", small, box=True)
    root = tmp_path / "root"
    code, text = _case(capsys, path, "--out", root)
    assert code == 0, text
    assert posts == [["wet" + TWIN_SUFFIX], ["wet", "twin:wet" + TWIN_SUFFIX]]
    wet = read_particle_file(root / "wet" / "particles.h5")
    still = read_particle_file(root / ("wet" + TWIN_SUFFIX) / "particles.h5")
    assert wet.position.shape == still.position.shape and wet.position.shape[1] > 5
    assert (wet.position[0] == still.position[0]).all()
    # the coupled run shortens the DEM step to divide its macro step (here by 3 %), the twin
    # keeps the scene's own: the frame times differ by that much
    assert wet.time == pytest.approx(still.time, rel=0.05)
    assert not (wet.position[-1] == still.position[-1]).all()  # the fluids differ
    summary = json.loads((root / "case.json").read_text())
    assert [r["scene"] for r in summary] == ["wet", "wet" + TWIN_SUFFIX]
    code, text = _case(capsys, path, "--out", tmp_path / "alone", "--no-twin")
    assert code == 0, text
    assert not (tmp_path / "alone" / ("wet" + TWIN_SUFFIX)).exists()

"""No shell anywhere, and no scene value can steer a path out of where it belongs.

The source check walks the syntax tree of every module under dem/, coupling/, postprocess/ and
bench/ (comments and strings that merely mention the words do not count). The path checks go
through the command line: a scene whose name or wall name could inject into a path or a
command is refused with exit status 2 before anything is written.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from coupling.runs.cli import main
from coupling.scene.toml_write import dumps_toml

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("dem", "coupling", "postprocess", "bench")
#: os functions that run a command line through a shell, or replace/spawn processes by path.
SHELL_CALLS = {("os", "system"), ("os", "popen"), ("subprocess", "getoutput"),
               ("subprocess", "getstatusoutput")}  # fmt: skip


def shell_uses(source: str, filename: str = "<src>") -> list[str]:
    """Lines that call a shell: ``shell=<anything but False>``, os.system/os.popen and friends.

    Returns
    -------
    list of str
        ``"file:line: what"`` per finding.
    """
    found = []
    tree = ast.parse(source, filename)
    aliases = {}  # from os import system as s -> s: ("os", "system")
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in ("os", "subprocess"):
            for alias in node.names:
                if (node.module, alias.name) in SHELL_CALLS:
                    aliases[alias.asname or alias.name] = (node.module, alias.name)
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        for kw in node.keywords:
            if kw.arg == "shell" and not (
                isinstance(kw.value, ast.Constant) and kw.value.value is False
            ):
                found.append(f"{filename}:{node.lineno}: shell={ast.unparse(kw.value)}")
        func = node.func
        if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
            if (func.value.id, func.attr) in SHELL_CALLS:
                found.append(f"{filename}:{node.lineno}: {func.value.id}.{func.attr}")
        elif isinstance(func, ast.Name) and func.id in aliases:
            found.append(f"{filename}:{node.lineno}: {'.'.join(aliases[func.id])}")
    return found


def _modules():
    files = []
    for pkg in PACKAGES:
        files += sorted((ROOT / pkg).rglob("*.py"))
    return files


def test_the_checker_finds_what_it_looks_for():
    bad = (
        "import os, subprocess\nfrom os import popen as p\n"
        "subprocess.run('ls', shell=True)\nsubprocess.Popen(['ls'], shell=flag)\n"
        "os.system('ls')\np('ls')\nsubprocess.getoutput('ls')\n"
    )
    found = shell_uses(bad)
    assert [f.split(":")[1] for f in found] == ["3", "4", "5", "6", "7"], found
    good = "import subprocess\nsubprocess.run(['ls'], shell=False)\n# os.system is banned\n"
    assert shell_uses(good) == []


def test_no_module_uses_a_shell():
    files = _modules()
    assert len(files) > 20, "the source tree was not found"
    found = []
    for path in files:
        found += shell_uses(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    assert found == [], "\n".join(found)


# --------------------------------------------------------------------------- names and paths

SCENE = {
    "name": "safe",
    "domain": {"lower": [0.0, 0.0, 0.0], "upper": [0.3, 0.2, 0.3]},
    "material": {"youngs_modulus": 5e6},
    "walls": [
        {"name": "floor", "kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}
    ],
    "particles": {
        "source": "explicit",
        "bodies": [{"position": [0.1, 0.1, 0.05], "diameter": 0.04}],
    },
    "time": {"end": 0.01, "output_interval": 0.01},
}

EVIL = [
    "../escaped",
    "/tmp/absolute",
    "a/b",
    "x; touch pwned",
    "$(touch pwned)",
    "`touch pwned`",
    "name\nwith_newline",
    "..",
    ".",
    "with space",
    "",
]


def _write(folder: Path, name: str, data: dict) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(dumps_toml(data))
    return path


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("evil", EVIL)
def test_a_scene_name_cannot_inject(tmp_path, capsys, evil):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    scene = _write(scenes, "evil", dict(SCENE, name=evil))
    root = tmp_path / "root" / "runs"
    root.mkdir(parents=True)
    before = _tree(tmp_path)
    code = main(["case", str(scene), "--out", str(root)])  # case uses the name as a folder
    err = capsys.readouterr().err
    assert code == 2 and "name" in err and "[A-Za-z0-9_-]{1,64}" in err
    assert _tree(tmp_path) == before, "something was written"


@pytest.mark.parametrize("evil", EVIL)
def test_a_wall_name_cannot_inject(tmp_path, capsys, evil):
    walls = [dict(SCENE["walls"][0], name=evil)]
    scene = _write(tmp_path, "walls", dict(SCENE, walls=walls))
    out = tmp_path / "out"
    code = main(["run", str(scene), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "walls[0].name" in err
    assert not out.exists()


def test_case_checks_every_scene_before_running_any(tmp_path, capsys):
    good = _write(tmp_path, "good", SCENE)
    bad = _write(tmp_path, "bad", dict(SCENE, name="../bad"))
    root = tmp_path / "runs"
    code = main(["case", str(good), str(bad), "--out", str(root)])
    assert code == 2 and "bad.toml" in capsys.readouterr().err
    assert not root.exists(), "the good scene ran before the bad one was checked"

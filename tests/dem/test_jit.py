"""The kernel cache key covers every file that defines or inlines a kernel."""

import shutil
from pathlib import Path

from dem.jit import kernel_sources, source_hash

ROOT = Path(__file__).resolve().parents[2]


def _tree(tmp_path):
    for pkg in ("dem", "coupling", "postprocess"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_coupling_kernel_files_are_in_the_key(tmp_path):
    names = {p.relative_to(ROOT).as_posix() for p in kernel_sources()}
    # kernels of the void fraction inline coupling/physics/cell_index.py
    assert {
        "coupling/physics/cell_index.py",
        "coupling/physics/void_fraction.py",
        "dem/contact.py",
    } <= names
    assert "coupling/scene/schema.py" not in names


def test_a_change_to_an_inlined_coupling_kernel_changes_the_key(tmp_path):
    root = _tree(tmp_path)
    before = source_hash(root)
    assert before == source_hash(root)
    cell_index = root / "coupling" / "physics" / "cell_index.py"
    cell_index.write_text(cell_index.read_text() + "\n# changed\n")
    assert source_hash(root) != before
    # a file without kernels leaves the cache alone
    after = source_hash(root)
    config = root / "coupling" / "scene" / "schema.py"
    config.write_text(config.read_text() + "\n# changed\n")
    assert source_hash(root) == after

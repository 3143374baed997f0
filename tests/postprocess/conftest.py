"""Fixtures of the post-processing tests: the synthetic run-file helpers as ``syn``.

The suite runs with ``--import-mode=importlib`` (test folders are not on ``sys.path``), so the
helper module is loaded from its path here.
"""

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "postprocess_synthetic_runs", Path(__file__).with_name("synthetic_runs.py")
)
_synthetic = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_synthetic)


@pytest.fixture(scope="session")
def syn():
    """The :mod:`synthetic_runs` helpers (seeded synthetic particle files)."""
    return _synthetic

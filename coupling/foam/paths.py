"""Where the OpenFOAM templates and the build folder are, in a checkout and when installed.

* **Templates** (case dictionaries and the solver's C++ source): ``foamcase_templates/`` of a
  checkout; in an installed package the same tree is package data of
  ``coupling.foam.templates`` (the wheel maps ``foamcase_templates`` there).
* **Build folder** (the Debian source tree, wmake's tools, the compiled ``demInterFoam``):
  ``$GRAVELFOAM_BUILD_DIR`` when set; else ``build/`` of a checkout; else
  ``$XDG_CACHE_HOME/gravelfoam/build`` (``~/.cache/gravelfoam/build``), so an installed
  package never writes into site-packages.

A checkout is recognised by ``pyproject.toml`` and ``foamcase_templates/`` two folders above
this file.
"""

import os
from pathlib import Path

BUILD_DIR_VARIABLE = "GRAVELFOAM_BUILD_DIR"
"""Environment variable that overrides the build folder."""

_HERE = Path(__file__).resolve().parent
CHECKOUT_ROOT = _HERE.parents[1]
"""The folder a checkout's packages sit in (meaningful only when :func:`in_checkout`)."""


def in_checkout() -> bool:
    """True when this code runs from a source checkout (not from an installed wheel)."""
    return (CHECKOUT_ROOT / "pyproject.toml").is_file() and (
        CHECKOUT_ROOT / "foamcase_templates"
    ).is_dir()


def templates_dir() -> Path:
    """The template tree (``common/``, ``slope/``, ..., ``solver/demInterFoam/``)."""
    if in_checkout():
        return CHECKOUT_ROOT / "foamcase_templates"
    return _HERE / "templates"


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/gravelfoam`` (default ``~/.cache/gravelfoam``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gravelfoam"


def build_dir() -> Path:
    """The build folder: ``$GRAVELFOAM_BUILD_DIR``, a checkout's ``build/``, or the cache."""
    override = os.environ.get(BUILD_DIR_VARIABLE)
    if override:
        return Path(override).expanduser().resolve()
    if in_checkout():
        return CHECKOUT_ROOT / "build"
    return user_cache_dir() / "build"

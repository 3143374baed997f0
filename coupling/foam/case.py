"""Generate OpenFOAM case folders from the templates in ``foamcase_templates/``.

A case is made of two template folders copied verbatim -- ``common/`` (fields, physics,
numerics) and the kind's own folder (``slope/``, ``column/`` or ``dambreak/``: the
``blockMeshDict`` and ``setFieldsDict``) -- plus one generated file,
``system/caseParameters``: a flat OpenFOAM dictionary of scalars, labels, switches, words and
vectors. Every template file ``#include``\\ s it and takes each number from it, so Python never
writes OpenFOAM syntax other than ``name value;`` lines (see :func:`case_parameters_text`).

Each case kind has a frozen dataclass whose constructor checks every parameter against its
allowed range and raises :class:`CaseParameterError` naming the parameter and the range:

* :class:`SlopeCase`: the paper's channel (8 m x 1 m x 3 m, water 3 m, 0.01 m cells);
  x along the channel, y across (centred on 0, or from a given lower corner ``origin``: a
  coupled run's DEM domain), z up; side walls, periodic (cyclic), slip or empty (2-D) sides;
  an ``atmosphere`` patch on top when the free surface is on; wall ends, or a velocity
  ``inlet`` at x = 0 and a pressure ``outlet`` at x = length (a current over a bed).
* :class:`ColumnCase`: a settling column / packed-bed box with a wall or inlet bottom, a wall,
  slip, outlet or atmosphere top, and an optional fixed porous block (:class:`SolidBlock`).
* :class:`DamBreakCase`: the dam break of Martin & Moyce (1952), a water column a x n^2 a in
  the corner of a tank (2-D by default: one cell thick, ``empty`` front and back).

:func:`generate_case` builds the case in a temporary folder beside the target (copy, write
``caseParameters``, keep ``0.orig``, run ``blockMesh`` and ``setFields`` through
:func:`coupling.foam.runner.run_app`) and renames it into place, so a case folder is either
complete or absent. It refuses case names that are not a single plain path component and any
path that would leave the parent folder. The slope kind's ``setFieldsDict`` lists every field
of ``0/``, so setFields writes them all back with literal values, one entry per patch, as
OpenFOAM writes a time folder: VTK's OpenFOAM reader (ParaView, pyvista) reads the start
folder, which it could not with the templates' ``$name`` values and ``#includeEtc``.

Conventions: SI units throughout; gravity along -z; ``constant/hRef`` is the still water
level (the top of the water column for the dam break), so the initial ``p_rgh = 0`` is the
exact hydrostatic state across a flat free surface (without it a closed tank at rest develops
air currents of centimetres per second within a second); the cell count per direction is
``max(1, round(extent / cell_size))``, so the actual cell size differs from the requested one
by less than half a cell per extent (:meth:`SlopeCase.cell_counts` tells).
"""

from __future__ import annotations

import math
import numbers
import os
import re
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from coupling.foam.fields import processor_dirs
from coupling.foam.paths import templates_dir
from dem.atomic_write import write_text_atomic

#: Root of the case templates.
TEMPLATE_ROOT = templates_dir()
#: Template folder shared by all case kinds (copied first).
COMMON_TEMPLATE = "common"
#: Name of the generated parameter dictionary, relative to the case folder.
CASE_PARAMETERS = Path("system") / "caseParameters"
#: Largest mesh :func:`generate_case` accepts (the paper's channel at 0.01 m has 2.4e7).
MAX_CELLS = 300_000_000
#: Coupling modes understood by ``demInterFoam`` (``constant/couplingProperties``).
SOLVER_COUPLING_MODES = ("none", "static", "exchange")

_PARAM_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.:+-]*")
_CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
_PATH_TEXT = re.compile(r"[A-Za-z0-9_.+/-]+")
#: Keywords that appear in the template dictionaries; a parameter of that name would be
#: merged into the including dictionary and silently change its meaning.
RESERVED_NAMES = frozenset(
    {
        "FoamFile", "application", "blocks", "boundary", "boundaryField", "box", "cAlpha",
        "defaultFieldValues", "deltaT", "dimensions", "edges", "endTime", "faces",
        "fieldValues", "inGroups", "include", "internalField", "maxAlphaCo", "maxCo",
        "maxDeltaT", "method", "mode", "neighbourPatch", "nu", "numberOfSubdomains", "phases",
        "referenceLevel", "regions", "rho", "scale", "sigma", "simulationType", "solvers",
        "startTime", "type", "value", "vertices", "writeInterval",
    }
)  # fmt: skip


class CaseParameterError(ValueError):
    """A case parameter is outside its allowed range or of the wrong type."""


class FoamString(str):
    """A string written double-quoted in ``caseParameters`` (e.g. the exchange folder).

    Only letters, digits and ``_ . + - /`` are allowed and no ``..`` component, so the value
    can neither break the dictionary syntax nor climb out of the folder it names.
    """


# --------------------------------------------------------------------------------------------
# caseParameters writer
# --------------------------------------------------------------------------------------------


def format_value(name: str, value: object) -> str:
    """Return the OpenFOAM text of one ``caseParameters`` value.

    Parameters
    ----------
    name : str
        Parameter name (used in error messages only).
    value : bool, int, float, str, FoamString or sequence of 3 numbers
        ``bool`` -> ``true``/``false``; integer -> label; real -> scalar (shortest exact
        repr); ``str`` -> word (``[A-Za-z_][A-Za-z0-9_.:+-]*``); :class:`FoamString` ->
        quoted string; a length-3 sequence of reals -> vector ``(x y z)``.

    Raises
    ------
    TypeError
        For any other type.
    ValueError
        For non-finite numbers, malformed words or strings, or a vector of wrong length.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"caseParameters entry {name!r}: {value!r} is not finite")
        return repr(x)
    if isinstance(value, FoamString):
        text = str(value)
        if _PATH_TEXT.fullmatch(text) is None or ".." in text.split("/"):
            raise ValueError(
                f"caseParameters entry {name!r}: {text!r} is not a path of "
                "[A-Za-z0-9_.+-/] without '..'"
            )
        return f'"{text}"'
    if isinstance(value, str):
        if _WORD.fullmatch(value) is None:
            raise ValueError(
                f"caseParameters entry {name!r}: {value!r} is not an OpenFOAM word "
                "([A-Za-z_][A-Za-z0-9_.:+-]*)"
            )
        return value
    if isinstance(value, tuple | list):
        if len(value) != 3 or any(
            isinstance(v, bool) or not isinstance(v, numbers.Real) for v in value
        ):
            raise ValueError(f"caseParameters entry {name!r}: {value!r} is not a 3-vector")
        return "(" + " ".join(format_value(name, v) for v in value) + ")"
    raise TypeError(f"caseParameters entry {name!r}: unsupported type {type(value).__name__}")


def case_parameters_text(params: Mapping[str, object]) -> str:
    """Return the text of a ``system/caseParameters`` dictionary.

    Parameters
    ----------
    params : mapping of str to value
        Flat name -> value mapping (see :func:`format_value`). Names are
        ``[A-Za-z][A-Za-z0-9_]*`` and not in :data:`RESERVED_NAMES`.

    Returns
    -------
    str
        A complete OpenFOAM dictionary with a ``FoamFile`` header, one ``name value;``
        line per entry, in sorted order.
    """
    lines = [
        "// Generated by gravelfoam (coupling.foam.case); every template #includes this file.",
        "FoamFile",
        "{",
        "    version     2.0;",
        "    format      ascii;",
        "    class       dictionary;",
        '    location    "system";',
        "    object      caseParameters;",
        "}",
        "",
    ]
    for name in sorted(params):
        if not isinstance(name, str) or _PARAM_NAME.fullmatch(name) is None:
            raise ValueError(f"invalid caseParameters name {name!r} ([A-Za-z][A-Za-z0-9_]*)")
        if name in RESERVED_NAMES:
            raise ValueError(f"caseParameters name {name!r} is a reserved OpenFOAM keyword")
        lines.append(f"{name:<24s}{format_value(name, params[name])};")
    return "\n".join(lines) + "\n"


def write_case_parameters(case_dir: Path, params: Mapping[str, object]) -> Path:
    """Write ``<case_dir>/system/caseParameters`` atomically and return its path."""
    path = Path(case_dir) / CASE_PARAMETERS
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, case_parameters_text(params))
    return path


# --------------------------------------------------------------------------------------------
# range checks
# --------------------------------------------------------------------------------------------


def _check_real(
    owner: str,
    name: str,
    value: object,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as float if it is a real number within the interval, else raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise CaseParameterError(f"{owner}.{name} must be a number, got {value!r}")
    x = float(value)
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise CaseParameterError(
            f"{owner}.{name} = {value!r} is outside the allowed range {interval}"
        )
    return x


def _check_int(owner: str, name: str, value: object, lo: int, hi: int) -> int:
    """Return ``value`` if it is an integer in ``[lo, hi]``, else raise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise CaseParameterError(f"{owner}.{name} = {value!r} must be an integer in [{lo}, {hi}]")
    return int(value)


def _check_choice(owner: str, name: str, value: object, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise."""
    if value not in choices:
        raise CaseParameterError(f"{owner}.{name} = {value!r} must be one of {choices}")
    return value


def _check_bool(owner: str, name: str, value: object) -> bool:
    """Return ``value`` if it is a bool, else raise."""
    if not isinstance(value, bool):
        raise CaseParameterError(f"{owner}.{name} must be True or False, got {value!r}")
    return value


def _check_vector(owner: str, name: str, value: object, bound: float) -> tuple[float, ...]:
    """Return ``value`` as a 3-tuple of floats with components in [-bound, bound], else raise."""
    if not isinstance(value, tuple | list) or len(value) != 3:
        raise CaseParameterError(f"{owner}.{name} must be a 3-vector, got {value!r}")
    return tuple(_check_real(owner, f"{name}[{i}]", v, -bound, bound) for i, v in enumerate(value))


def cell_count(extent: float, cell_size: float) -> int:
    """Return the number of cells along ``extent`` (m) for a requested ``cell_size`` (m)."""
    return max(1, round(extent / cell_size))


# --------------------------------------------------------------------------------------------
# settings shared by all kinds
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CaseFluid:
    """Water and air properties (defaults: the paper's Table 1 for water).

    Attributes
    ----------
    rho_water, rho_air : float
        Densities, kg m^-3, in (0, 1e5].
    mu_water, mu_air : float
        Dynamic viscosities, Pa s, in (0, 1e3].
    surface_tension : float
        Water-air surface tension, N m^-1, in [0, 1].
    gravity : tuple of float, shape (3,)
        Gravitational acceleration, m s^-2 (components within +-100).
    """

    rho_water: float = 1000.0
    mu_water: float = 8.9e-4
    rho_air: float = 1.0
    mu_air: float = 1.48e-5
    surface_tension: float = 0.07
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)

    def __post_init__(self) -> None:
        own = type(self).__name__
        for name in ("rho_water", "rho_air"):
            _check_real(own, name, getattr(self, name), 0.0, 1e5, lo_open=True)
        for name in ("mu_water", "mu_air"):
            _check_real(own, name, getattr(self, name), 0.0, 1e3, lo_open=True)
        _check_real(own, "surface_tension", self.surface_tension, 0.0, 1.0)
        object.__setattr__(self, "gravity", _check_vector(own, "gravity", self.gravity, 100.0))

    def case_parameters(self) -> dict[str, object]:
        """Return the ``caseParameters`` entries (kinematic viscosities nu = mu / rho)."""
        return {
            "rhoWater": self.rho_water,
            "nuWater": self.mu_water / self.rho_water,
            "rhoAir": self.rho_air,
            "nuAir": self.mu_air / self.rho_air,
            "surfaceTension": self.surface_tension,
            "gravity": self.gravity,
        }


@dataclass(frozen=True)
class RunControl:
    """Solver, time stepping and output (``system/controlDict``).

    Attributes
    ----------
    solver : str
        Application name written to ``controlDict`` (``demInterFoam`` or ``interFoam``).
    end_time : float
        Simulated end time, s, in (0, 1e6].
    delta_t : float
        (Initial) time step, s, in (0, 10].
    write_interval : float
        Output interval, s, in (0, 1e6].
    adjust_time_step : bool
        Adapt the step to ``max_co`` / ``max_alpha_co``.
    max_co, max_alpha_co : float
        Courant limits, in (0, 10].
    max_delta_t : float
        Largest adapted step, s, in (0, 10].
    write_format : str
        ``"ascii"`` or ``"binary"``.
    write_precision : int
        Significant digits of written fields and time names, in [4, 17].
    n_procs : int
        MPI ranks for ``decomposeParDict``, in [1, 4096].
    turbulence : str
        ``"laminar"`` or ``"LES"`` (Smagorinsky, the paper's eq. 5).
    """

    solver: str = "demInterFoam"
    end_time: float = 1.0
    delta_t: float = 1e-3
    write_interval: float = 0.1
    adjust_time_step: bool = True
    max_co: float = 0.5
    max_alpha_co: float = 0.5
    max_delta_t: float = 0.01
    write_format: str = "ascii"
    write_precision: int = 8
    n_procs: int = 1
    turbulence: str = "laminar"

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_choice(own, "solver", self.solver, ("demInterFoam", "interFoam"))
        _check_real(own, "end_time", self.end_time, 0.0, 1e6, lo_open=True)
        _check_real(own, "delta_t", self.delta_t, 0.0, 10.0, lo_open=True)
        _check_real(own, "write_interval", self.write_interval, 0.0, 1e6, lo_open=True)
        _check_bool(own, "adjust_time_step", self.adjust_time_step)
        _check_real(own, "max_co", self.max_co, 0.0, 10.0, lo_open=True)
        _check_real(own, "max_alpha_co", self.max_alpha_co, 0.0, 10.0, lo_open=True)
        _check_real(own, "max_delta_t", self.max_delta_t, 0.0, 10.0, lo_open=True)
        _check_choice(own, "write_format", self.write_format, ("ascii", "binary"))
        _check_int(own, "write_precision", self.write_precision, 4, 17)
        _check_int(own, "n_procs", self.n_procs, 1, 4096)
        _check_choice(own, "turbulence", self.turbulence, ("laminar", "LES"))

    def case_parameters(self) -> dict[str, object]:
        """Return the ``caseParameters`` entries."""
        return {
            "solverApplication": self.solver,
            "runEndTime": self.end_time,
            "runDeltaT": self.delta_t,
            "runWriteInterval": self.write_interval,
            "runAdjustTimeStep": self.adjust_time_step,
            "runMaxCo": self.max_co,
            "runMaxAlphaCo": self.max_alpha_co,
            "runMaxDeltaT": self.max_delta_t,
            "runWriteFormat": self.write_format,
            "runWritePrecision": self.write_precision,
            "nProcs": self.n_procs,
            "turbulenceType": self.turbulence,
            "smagorinskyCk": 0.094,
            "smagorinskyCe": 1.048,
        }


@dataclass(frozen=True)
class Numerics:
    """Linear-solver tolerances and PIMPLE / MULES settings (``system/fvSolution``).

    Attributes
    ----------
    n_alpha_corr, n_alpha_subcycles, n_limiter_iter : int
        MULES settings, in [1, 100].
    c_alpha : float
        Interface compression factor, in [0, 4].
    alpha_tolerance, p_tolerance, pcorr_tolerance, u_tolerance : float
        Absolute solver tolerances, in (0, 1].
    p_rel_tol : float
        Relative tolerance of the non-final pressure solves, in [0, 1).
    momentum_predictor : bool
        Solve the momentum predictor.
    n_outer_correctors, n_correctors : int
        PIMPLE outer and pressure correctors, in [1, 100].
    p_ref_cell : int
        Cell whose pressure is fixed in a closed domain, >= 0.
    p_ref_value : float
        Its pressure p, Pa.
    """

    n_alpha_corr: int = 2
    n_alpha_subcycles: int = 1
    c_alpha: float = 1.0
    n_limiter_iter: int = 5
    alpha_tolerance: float = 1e-8
    pcorr_tolerance: float = 1e-5
    p_tolerance: float = 1e-7
    p_rel_tol: float = 0.05
    u_tolerance: float = 1e-7
    momentum_predictor: bool = False
    n_outer_correctors: int = 1
    n_correctors: int = 3
    p_ref_cell: int = 0
    p_ref_value: float = 0.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        for name in ("n_alpha_corr", "n_alpha_subcycles", "n_limiter_iter"):
            _check_int(own, name, getattr(self, name), 1, 100)
        _check_real(own, "c_alpha", self.c_alpha, 0.0, 4.0)
        for name in ("alpha_tolerance", "pcorr_tolerance", "p_tolerance", "u_tolerance"):
            _check_real(own, name, getattr(self, name), 0.0, 1.0, lo_open=True)
        _check_real(own, "p_rel_tol", self.p_rel_tol, 0.0, 1.0, hi_open=True)
        _check_bool(own, "momentum_predictor", self.momentum_predictor)
        _check_int(own, "n_outer_correctors", self.n_outer_correctors, 1, 100)
        _check_int(own, "n_correctors", self.n_correctors, 1, 100)
        _check_int(own, "p_ref_cell", self.p_ref_cell, 0, MAX_CELLS)
        _check_real(own, "p_ref_value", self.p_ref_value, -1e9, 1e9)

    def case_parameters(self) -> dict[str, object]:
        """Return the ``caseParameters`` entries."""
        return {
            "nAlphaCorr": self.n_alpha_corr,
            "nAlphaSubCycles": self.n_alpha_subcycles,
            "alphaCompression": self.c_alpha,
            "nLimiterIter": self.n_limiter_iter,
            "alphaTolerance": self.alpha_tolerance,
            "pcorrTolerance": self.pcorr_tolerance,
            "pTolerance": self.p_tolerance,
            "pRelTol": self.p_rel_tol,
            "UTolerance": self.u_tolerance,
            "momentumPredictor": self.momentum_predictor,
            "nOuterCorrectors": self.n_outer_correctors,
            "nCorrectors": self.n_correctors,
            "pRefCell": self.p_ref_cell,
            "pRefValue": self.p_ref_value,
        }


@dataclass(frozen=True)
class CouplingSettings:
    """``constant/couplingProperties``, as ``demInterFoam`` reads it (ignored by interFoam).

    Attributes
    ----------
    mode : str
        One of :data:`SOLVER_COUPLING_MODES`: ``none`` (plain VOF, eps = 1), ``static``
        (``alphaSolid``, ``Us``, ``Ksl`` read once from the start time folder: porous blocks,
        validation) or ``exchange`` (fields exchanged with the DEM every macro step).
    resolved : bool
        Direct forcing inside particles larger than a few cells (needs static or exchange).
    eps_min : float
        Floor of the fluid volume fraction eps = 1 - alphaSolid, in [0.01, 0.99].
    direct_forcing_factor : float
        Resolved mode with the solver's legacy ``resolvedForcing penalty`` only:
        K_df = factor alphaSolid rho / dt, in (0, 1e6]. The default forcing (``fraction``,
        demInterFoam's ``UEqn.H``) does not use it.
    exchange_dir : str
        Exchange folder, relative to the case or absolute (letters, digits, ``_ . + - /``;
        no ``..``).
    exchange_timeout : float
        Longest wait for the DEM's message, s, in (0, 1e5].
    """

    mode: str = "none"
    resolved: bool = False
    eps_min: float = 0.3
    direct_forcing_factor: float = 10.0
    exchange_dir: str = "exchange"
    exchange_timeout: float = 600.0

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_choice(own, "mode", self.mode, SOLVER_COUPLING_MODES)
        _check_bool(own, "resolved", self.resolved)
        if self.resolved and self.mode == "none":
            raise CaseParameterError(f"{own}.resolved = True needs mode 'static' or 'exchange'")
        _check_real(own, "eps_min", self.eps_min, 0.01, 0.99)
        _check_real(
            own, "direct_forcing_factor", self.direct_forcing_factor, 0.0, 1e6, lo_open=True
        )
        try:
            format_value("exchangeDir", FoamString(self.exchange_dir))
        except ValueError as exc:
            raise CaseParameterError(f"{own}.exchange_dir: {exc}") from None
        _check_real(own, "exchange_timeout", self.exchange_timeout, 0.0, 1e5, lo_open=True)

    def case_parameters(self) -> dict[str, object]:
        """Return the ``caseParameters`` entries."""
        return {
            "couplingMode": self.mode,
            "couplingResolved": self.resolved,
            "epsMin": self.eps_min,
            "directForcingFactor": self.direct_forcing_factor,
            "exchangeDir": FoamString(self.exchange_dir),
            "exchangeTimeout": self.exchange_timeout,
        }


def _common_parameters(case) -> dict[str, object]:
    """Return the entries every kind writes: physics, run control, numerics, coupling."""
    params: dict[str, object] = {}
    for part in (case.fluid, case.run, case.numerics, case.coupling):
        params.update(part.case_parameters())
    params["freeSurface"] = case.free_surface
    # Defaults for the inlet/outlet entries of the shared 0/ fields (unused without them).
    params.setdefault("initialVelocity", (0.0, 0.0, 0.0))
    params.setdefault("inletVelocity", (0.0, 0.0, 0.0))
    params.setdefault("inletAlphaWater", 1.0)
    params.setdefault("outletPressure", 0.0)
    params.setdefault("outletVelocityType", "zeroGradient")
    return params


def _check_common(case) -> None:
    """Check the shared sub-settings have the right types."""
    own = type(case).__name__
    for name, cls in (
        ("fluid", CaseFluid),
        ("run", RunControl),
        ("numerics", Numerics),
        ("coupling", CouplingSettings),
    ):
        if not isinstance(getattr(case, name), cls):
            raise CaseParameterError(f"{own}.{name} must be a {cls.__name__}")
    _check_bool(own, "free_surface", case.free_surface)


def _box_parameters(
    lo: tuple[float, float, float], hi: tuple[float, float, float], counts: tuple[int, int, int]
) -> dict[str, object]:
    """Return the mesh-box entries of a blockMeshDict (corners in m, cells per direction)."""
    return {
        "xMin": lo[0], "yMin": lo[1], "zMin": lo[2],
        "xMax": hi[0], "yMax": hi[1], "zMax": hi[2],
        "nCellsX": counts[0], "nCellsY": counts[1], "nCellsZ": counts[2],
    }  # fmt: skip


def _selection_box(lo, hi, top: float) -> dict[str, object]:
    """Return a ``boxToCell`` box around the mesh box ``lo``..``hi`` cut at height ``top``."""
    pad = [max(1.0, h - low) for low, h in zip(lo, hi, strict=True)]
    return {
        "waterBoxMin": tuple(low - p for low, p in zip(lo, pad, strict=True)),
        "waterBoxMax": (hi[0] + pad[0], hi[1] + pad[1], top),
    }


_SIDE_TYPES = {"wall": "wall", "cyclic": "cyclic", "empty": "empty", "slip": "symmetryPlane"}


def _check_cells(own: str, counts: tuple[int, int, int]) -> None:
    """Raise if the mesh would exceed :data:`MAX_CELLS`."""
    n = counts[0] * counts[1] * counts[2]
    if n > MAX_CELLS:
        raise CaseParameterError(
            f"{own}: {counts[0]} x {counts[1]} x {counts[2]} = {n} cells exceeds {MAX_CELLS}"
        )


# --------------------------------------------------------------------------------------------
# case kinds
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SlopeCase:
    """The paper's channel: x in [0, length], y in [-width/2, width/2], z in [0, depth].

    Attributes
    ----------
    length, width, depth : float
        Channel extents, m: length in (0, 100], width in (0, 20], depth in (0, 50].
    origin : tuple of float, shape (3,), or None
        Lower corner of the mesh box, m (components within +-1e4); ``None``: the paper's
        frame ``(0, -width/2, 0)``. A coupled run puts it at the DEM domain's lower corner,
        so fluid and particles share one frame. The still water level, the water box and
        ``hRef`` move with it: ``hRef = water_depth + up . (origin - (0, -width/2, 0))``
        (``up = -g / |g|``), so ``gh`` and ``p_rgh`` in every cell equal those of the
        paper's frame and only the coordinates change.
    water_depth : float
        Still water level above the floor, m, in [0, depth]; with ``free_surface`` off the
        whole channel is water.
    cell_size : float
        Requested cell edge, m, in (0, min(length, depth)].
    sides : str
        ``"wall"``, ``"cyclic"`` (periodic slice), ``"slip"`` or ``"empty"`` (2-D, one cell
        across).
    free_surface : bool
        VOF water and air with an ``atmosphere`` patch on top; off: single phase.
    top : str
        Lid without free surface: ``"wall"`` or ``"slip"``.
    ends : str
        ``"wall"``: both channel ends are one wall patch ``ends``. ``"inflow"``: a velocity
        ``inlet`` at the upstream end (x = origin x) and a pressure ``outlet`` at the
        downstream end (x = origin x + length): the inlet holds U = (inlet_velocity, 0, 0)
        over its whole face and, with the free surface, alpha.water = 1 on its faces below
        the water level and 0 above (with none, 1); the outlet holds p_rgh = 0 (the still
        water level's hydrostatic state), U zeroGradient with backflow held at rest
        (inletOutlet), alpha.water zeroGradient. The channel starts as plug flow at the
        inlet velocity.
    inlet_velocity : float
        Mean inlet velocity along +x, m s^-1, in (0, 100] with ``ends = "inflow"``; it must
        be 0 (the default) with wall ends.
    """

    kind: ClassVar[str] = "slope"

    length: float = 8.0
    width: float = 1.0
    depth: float = 3.0
    water_depth: float = 3.0
    cell_size: float = 0.01
    sides: str = "wall"
    free_surface: bool = True
    top: str = "slip"
    origin: tuple[float, float, float] | None = None
    ends: str = "wall"
    inlet_velocity: float = 0.0
    fluid: CaseFluid = field(default_factory=CaseFluid)
    run: RunControl = field(default_factory=RunControl)
    numerics: Numerics = field(default_factory=Numerics)
    coupling: CouplingSettings = field(default_factory=CouplingSettings)

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_common(self)
        if self.origin is not None:
            object.__setattr__(self, "origin", _check_vector(own, "origin", self.origin, 1e4))
        _check_real(own, "length", self.length, 0.0, 100.0, lo_open=True)
        _check_real(own, "width", self.width, 0.0, 20.0, lo_open=True)
        _check_real(own, "depth", self.depth, 0.0, 50.0, lo_open=True)
        _check_real(own, "water_depth", self.water_depth, 0.0, self.depth)
        _check_real(
            own, "cell_size", self.cell_size, 0.0, min(self.length, self.depth), lo_open=True
        )
        _check_choice(own, "sides", self.sides, tuple(_SIDE_TYPES))
        _check_choice(own, "top", self.top, ("wall", "slip"))
        _check_choice(own, "ends", self.ends, ("wall", "inflow"))
        if self.ends == "inflow":
            _check_real(own, "inlet_velocity", self.inlet_velocity, 0.0, 100.0, lo_open=True)
            if self.free_surface and self.water_depth <= 0.0:
                raise CaseParameterError(
                    f"{own}.ends = 'inflow' with free_surface needs water_depth > 0 "
                    f"(got {self.water_depth!r}): the inlet would carry air only"
                )
        elif self.inlet_velocity != 0.0:
            raise CaseParameterError(
                f"{own}.inlet_velocity = {self.inlet_velocity!r} needs ends = 'inflow' "
                f"(got {self.ends!r})"
            )
        _check_cells(own, self.cell_counts())

    def cell_counts(self) -> tuple[int, int, int]:
        """Return the cells along x, y, z (one across for ``sides="empty"``)."""
        ny = 1 if self.sides == "empty" else cell_count(self.width, self.cell_size)
        return (cell_count(self.length, self.cell_size), ny, cell_count(self.depth, self.cell_size))

    def case_parameters(self) -> dict[str, object]:
        """Return the flat ``caseParameters`` mapping of this case."""
        paper = (0.0, -0.5 * self.width, 0.0)
        lo = paper if self.origin is None else self.origin
        hi = (lo[0] + self.length, lo[1] + self.width, lo[2] + self.depth)
        params = _common_parameters(self)
        params.update(_box_parameters(lo, hi, self.cell_counts()))
        params["sideType"] = _SIDE_TYPES[self.sides]
        if self.free_surface:
            params.update(topName="atmosphere", topType="patch")
        else:
            params.update(topName="top", topType=_SIDE_TYPES[self.top])
        level = self.water_depth if self.free_surface else self.depth + 1.0
        params.update(_selection_box(lo, hi, lo[2] + level))
        ref = self.water_depth if self.free_surface else self.depth
        g = self.fluid.gravity
        g_norm = math.sqrt(sum(c * c for c in g))
        if self.origin is not None and g_norm > 0.0:
            # the height along -g of the box's move: keeps gh = g . C + |g| hRef per cell
            ref -= sum(gc * (o - p) for gc, o, p in zip(g, lo, paper, strict=True)) / g_norm
        params["hydrostaticRefHeight"] = ref
        params.update(self._end_parameters(lo, hi, level))
        return params

    def _end_parameters(self, lo, hi, level: float) -> dict[str, object]:
        """The ``slopeEnds`` switch and the inlet / outlet entries (``level``: the water
        level above the floor, m; above the box without free surface)."""
        params: dict[str, object] = {"slopeEnds": self.ends}
        # no inlet (or no free surface): an empty box outside the mesh selects no face
        outside = tuple(low - 2.0 * (h - low) - 1.0 for low, h in zip(lo, hi, strict=True))
        box_min, box_max = outside, outside
        if self.ends == "inflow":
            u = (self.inlet_velocity, 0.0, 0.0)
            params.update(
                inletVelocity=u,
                initialVelocity=u,  # plug flow from the start: no start-up surge
                inletAlphaWater=0.0 if self.free_surface else 1.0,
                outletVelocityType="inletOutlet",
            )
            if self.free_surface:
                # the inlet's faces (centres at x = lo[0]) below the level; the faces of the
                # first cell layer have centres half a cell downstream, outside the box
                dx = self.length / self.cell_counts()[0]
                pad = [max(1.0, h - low) for low, h in zip(lo, hi, strict=True)]
                box_min = (lo[0] - pad[0], lo[1] - pad[1], lo[2] - pad[2])
                box_max = (lo[0] + 0.25 * dx, hi[1] + pad[1], lo[2] + level)
        params.update(inletWaterBoxMin=box_min, inletWaterBoxMax=box_max)
        return params


@dataclass(frozen=True)
class SolidBlock:
    """A fixed porous block spanning the column's cross-section, z in [z_min, z_max].

    Attributes
    ----------
    z_min, z_max : float
        Bottom and top of the block, m (checked against the column height).
    alpha_solid : float
        Solid volume fraction, in [0, 0.99] (and at most 1 - eps_min).
    ksl : float
        Momentum-exchange coefficient Ksl, kg m^-3 s^-1, in [0, 1e12].
    """

    z_min: float
    z_max: float
    alpha_solid: float
    ksl: float

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_real(own, "z_min", self.z_min, -1e3, 1e3)
        _check_real(own, "z_max", self.z_max, self.z_min, 1e3, lo_open=True)
        _check_real(own, "alpha_solid", self.alpha_solid, 0.0, 0.99)
        _check_real(own, "ksl", self.ksl, 0.0, 1e12)


@dataclass(frozen=True)
class ColumnCase:
    """Settling column / packed bed: x in [0, width_x], y in [0, width_y], z in [0, height].

    Attributes
    ----------
    width_x, width_y : float
        Cross-section, m, in (0, 10].
    height : float
        Column height, m, in (0, 50].
    cell_size : float
        Requested cell edge, m, in (0, height].
    bottom : str
        ``"wall"`` (closed) or ``"inlet"`` (fixed velocity ``inlet_velocity``).
    top : str
        ``"wall"``, ``"slip"``, ``"outlet"`` (fixed p_rgh ``outlet_pressure``) or
        ``"atmosphere"`` (needs ``free_surface``). An inlet needs an outlet or atmosphere.
    sides : str
        ``"wall"``, ``"slip"``, ``"cyclic"`` or ``"empty"`` (one cell across: 1-D column).
    inlet_velocity : float
        Upward (superficial) inlet velocity, m s^-1, in [-100, 100]; with an inlet the
        column starts with this velocity everywhere (plug flow).
    outlet_pressure : float
        p_rgh at the outlet / atmosphere, Pa, in [-1e9, 1e9].
    free_surface : bool
        Water and air (water up to ``water_depth``) or water only.
    water_depth : float or None
        Water level, m, in [0, height]; ``None``: full.
    block : SolidBlock or None
        Optional fixed porous block (``alphaSolid``, ``Ksl`` set by setFields).
    """

    kind: ClassVar[str] = "column"

    width_x: float = 0.1
    width_y: float = 0.1
    height: float = 0.5
    cell_size: float = 0.01
    bottom: str = "wall"
    top: str = "wall"
    sides: str = "wall"
    inlet_velocity: float = 0.0
    outlet_pressure: float = 0.0
    free_surface: bool = False
    water_depth: float | None = None
    block: SolidBlock | None = None
    fluid: CaseFluid = field(default_factory=CaseFluid)
    run: RunControl = field(default_factory=RunControl)
    numerics: Numerics = field(default_factory=Numerics)
    coupling: CouplingSettings = field(default_factory=CouplingSettings)

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_common(self)
        _check_real(own, "width_x", self.width_x, 0.0, 10.0, lo_open=True)
        _check_real(own, "width_y", self.width_y, 0.0, 10.0, lo_open=True)
        _check_real(own, "height", self.height, 0.0, 50.0, lo_open=True)
        _check_real(own, "cell_size", self.cell_size, 0.0, self.height, lo_open=True)
        _check_choice(own, "bottom", self.bottom, ("wall", "inlet"))
        _check_choice(own, "top", self.top, ("wall", "slip", "outlet", "atmosphere"))
        _check_choice(own, "sides", self.sides, tuple(_SIDE_TYPES))
        _check_real(own, "inlet_velocity", self.inlet_velocity, -100.0, 100.0)
        _check_real(own, "outlet_pressure", self.outlet_pressure, -1e9, 1e9)
        if self.top == "atmosphere" and not self.free_surface:
            raise CaseParameterError(f"{own}.top = 'atmosphere' needs free_surface = True")
        if self.bottom == "inlet" and self.top not in ("outlet", "atmosphere"):
            raise CaseParameterError(
                f"{own}.bottom = 'inlet' needs top in ('outlet', 'atmosphere'), got {self.top!r}"
            )
        if self.water_depth is not None:
            _check_real(own, "water_depth", self.water_depth, 0.0, self.height)
        if self.block is not None:
            if not isinstance(self.block, SolidBlock):
                raise CaseParameterError(f"{own}.block must be a SolidBlock or None")
            _check_real(own, "block.z_min", self.block.z_min, 0.0, self.height)
            _check_real(own, "block.z_max", self.block.z_max, 0.0, self.height)
            _check_real(
                own, "block.alpha_solid", self.block.alpha_solid, 0.0, 1.0 - self.coupling.eps_min
            )
        _check_cells(own, self.cell_counts())

    def cell_counts(self) -> tuple[int, int, int]:
        """Return the cells along x, y, z (one across each side pair set to ``"empty"``)."""
        if self.sides == "empty":
            nx = ny = 1
        else:
            nx = cell_count(self.width_x, self.cell_size)
            ny = cell_count(self.width_y, self.cell_size)
        return (nx, ny, cell_count(self.height, self.cell_size))

    def case_parameters(self) -> dict[str, object]:
        """Return the flat ``caseParameters`` mapping of this case."""
        lo = (0.0, 0.0, 0.0)
        hi = (self.width_x, self.width_y, self.height)
        params = _common_parameters(self)
        params.update(_box_parameters(lo, hi, self.cell_counts()))
        params["sideTypeX"] = params["sideTypeY"] = _SIDE_TYPES[self.sides]
        if self.bottom == "inlet":
            params.update(bottomName="inlet", bottomType="patch")
        else:
            params.update(bottomName="floor", bottomType="wall")
        params["topName"], params["topType"] = {
            "wall": ("top", "wall"),
            "slip": ("top", "symmetryPlane"),
            "outlet": ("outlet", "patch"),
            "atmosphere": ("atmosphere", "patch"),
        }[self.top]
        params["inletVelocity"] = (0.0, 0.0, self.inlet_velocity)
        if self.bottom == "inlet":  # start as plug flow: no start-up transient in clear fluid
            params["initialVelocity"] = params["inletVelocity"]
        params["outletPressure"] = self.outlet_pressure
        full = not self.free_surface or self.water_depth is None
        params.update(_selection_box(lo, hi, self.height + 1.0 if full else self.water_depth))
        params["hydrostaticRefHeight"] = self.height if full else self.water_depth
        if self.block is None:
            outside = (-2.0 * self.width_x - 1.0, -2.0 * self.width_y - 1.0, -self.height - 1.0)
            params.update(
                solidBoxMin=outside, solidBoxMax=outside, solidAlphaSolid=0.0, solidKsl=0.0
            )
        else:
            pad_x, pad_y = self.width_x + 1.0, self.width_y + 1.0
            params.update(
                solidBoxMin=(-pad_x, -pad_y, self.block.z_min),
                solidBoxMax=(self.width_x + pad_x, self.width_y + pad_y, self.block.z_max),
                solidAlphaSolid=self.block.alpha_solid,
                solidKsl=self.block.ksl,
            )
        return params


@dataclass(frozen=True)
class DamBreakCase:
    """Dam break of Martin & Moyce (1952): a column a wide, n^2 a high, at x = 0 of a tank.

    Attributes
    ----------
    column_width : float
        a, m, in (0, 10] (Martin & Moyce: 2.25 in = 0.05715 m).
    height_ratio : float
        n^2 = column height / a, in (0, 10] (2 in the classic case).
    tank_length_ratio, tank_height_ratio : float
        Tank length / a in [1, 100] (> 1) and tank height / a in [n^2, 100].
    cell_size : float
        Requested cell edge, m, in (0, a].
    thickness : float or None
        Tank extent in y, m; ``None``: 2-D (one cell, ``empty`` front and back).
    top : str
        ``"atmosphere"`` (open tank) or ``"wall"``.
    """

    kind: ClassVar[str] = "dambreak"

    column_width: float = 0.05715
    height_ratio: float = 2.0
    tank_length_ratio: float = 5.0
    tank_height_ratio: float = 3.0
    cell_size: float = 0.05715 / 20
    thickness: float | None = None
    top: str = "atmosphere"
    fluid: CaseFluid = field(default_factory=CaseFluid)
    run: RunControl = field(default_factory=RunControl)
    numerics: Numerics = field(default_factory=Numerics)
    coupling: CouplingSettings = field(default_factory=CouplingSettings)
    free_surface: ClassVar[bool] = True

    def __post_init__(self) -> None:
        own = type(self).__name__
        _check_common(self)
        a = _check_real(own, "column_width", self.column_width, 0.0, 10.0, lo_open=True)
        n2 = _check_real(own, "height_ratio", self.height_ratio, 0.0, 10.0, lo_open=True)
        _check_real(own, "tank_length_ratio", self.tank_length_ratio, 1.0, 100.0, lo_open=True)
        _check_real(own, "tank_height_ratio", self.tank_height_ratio, n2, 100.0)
        _check_real(own, "cell_size", self.cell_size, 0.0, a, lo_open=True)
        if self.thickness is not None:
            _check_real(own, "thickness", self.thickness, 0.0, 10.0, lo_open=True)
        _check_choice(own, "top", self.top, ("atmosphere", "wall"))
        _check_cells(own, self.cell_counts())

    @property
    def tank_length(self) -> float:
        """Tank length, m."""
        return self.tank_length_ratio * self.column_width

    @property
    def tank_height(self) -> float:
        """Tank height, m."""
        return self.tank_height_ratio * self.column_width

    def cell_counts(self) -> tuple[int, int, int]:
        """Return the cells along x, y, z."""
        ny = 1 if self.thickness is None else cell_count(self.thickness, self.cell_size)
        return (
            cell_count(self.tank_length, self.cell_size),
            ny,
            cell_count(self.tank_height, self.cell_size),
        )

    def case_parameters(self) -> dict[str, object]:
        """Return the flat ``caseParameters`` mapping of this case."""
        thick = self.cell_size if self.thickness is None else self.thickness
        lo = (0.0, 0.0, 0.0)
        hi = (self.tank_length, thick, self.tank_height)
        params = _common_parameters(self)
        params.update(_box_parameters(lo, hi, self.cell_counts()))
        params["sideType"] = "empty" if self.thickness is None else "wall"
        if self.top == "atmosphere":
            params.update(topName="atmosphere", topType="patch")
        else:
            params.update(topName="top", topType="wall")
        box = _selection_box(lo, hi, self.height_ratio * self.column_width)
        box["waterBoxMax"] = (self.column_width, box["waterBoxMax"][1], box["waterBoxMax"][2])
        params.update(box)
        params["hydrostaticRefHeight"] = self.height_ratio * self.column_width
        return params


#: The case kinds by name.
CASE_KINDS = {cls.kind: cls for cls in (SlopeCase, ColumnCase, DamBreakCase)}


# --------------------------------------------------------------------------------------------
# case generation
# --------------------------------------------------------------------------------------------


def _inside(path: Path, root: Path) -> bool:
    """True if the resolved ``path`` is ``root`` or below it."""
    try:
        path.resolve().relative_to(root.resolve())
    except ValueError:
        return False
    return True


def copy_template(src: Path, dest: Path) -> list[Path]:
    """Copy the template folder ``src`` verbatim into ``dest`` (merged over what is there).

    Symbolic links in the template and destinations outside ``dest`` are refused.

    Returns
    -------
    list of Path
        The files written, relative to ``dest``.
    """
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise FileNotFoundError(f"case template folder {src} does not exist")
    written = []
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if path.is_symlink():
            raise ValueError(f"template {src} contains a symbolic link {rel}; refused")
        target = dest / rel
        if not _inside(target, dest):
            raise ValueError(f"template file {rel} would be written outside {dest}")
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        elif path.is_file() and not path.name.endswith((".tmp", "~")):
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target)
            written.append(rel)
    return written


def case_path(parent_dir: Path, name: str) -> Path:
    """Return ``parent_dir / name`` after checking ``name`` is one plain path component.

    Raises
    ------
    ValueError
        If ``name`` is empty, contains a separator, starts with ``.`` or ``-``, or resolves
        outside ``parent_dir`` (e.g. through a symbolic link).
    """
    if not isinstance(name, str) or _CASE_NAME.fullmatch(name) is None:
        raise ValueError(
            f"case name {name!r} must match {_CASE_NAME.pattern} (one plain component)"
        )
    parent = Path(parent_dir).resolve()
    path = parent / name
    if path.resolve().parent != parent:
        raise ValueError(f"case folder {path} escapes its parent folder {parent}")
    return path


def generate_case(
    case,
    parent_dir: Path,
    name: str,
    *,
    overwrite: bool = False,
    mesh: bool = True,
    timeout: float | None = 600.0,
) -> Path:
    """Create the OpenFOAM case ``parent_dir/name`` for ``case`` and return its path.

    Steps: copy ``common/`` and the kind's template folder, write ``system/caseParameters``
    and an empty ``case.foam`` (for ParaView), keep the template fields as ``0.orig``, and
    (``mesh=True``) run ``blockMesh`` and ``setFields``. Everything happens in a temporary
    folder beside the target, renamed into place at the end, so a failed generation leaves
    no half-made case.

    Parameters
    ----------
    case : SlopeCase, ColumnCase or DamBreakCase
        The validated parameters.
    parent_dir : Path
        Existing folder that receives the case.
    name : str
        Case folder name, one plain path component (see :func:`case_path`).
    overwrite : bool
        Replace an existing case of that name (only a folder with ``system/caseParameters``).
    mesh : bool
        Run ``blockMesh`` and ``setFields``.
    timeout : float or None
        Limit per OpenFOAM application, s.

    Raises
    ------
    FileExistsError
        If the case exists and ``overwrite`` is false, or the folder is not a generated case.
    coupling.foam.errors.FoamAppError
        If ``blockMesh`` or ``setFields`` fails (the message quotes its log).
    """
    if not isinstance(case, tuple(CASE_KINDS.values())):
        raise TypeError(f"case must be one of {sorted(CASE_KINDS)} parameters, got {case!r}")
    parent = Path(parent_dir)
    if not parent.is_dir():
        raise FileNotFoundError(f"parent folder {parent} does not exist")
    dest = case_path(parent, name)
    if dest.exists() or dest.is_symlink():
        if not overwrite:
            raise FileExistsError(f"case folder {dest} exists (pass overwrite=True to replace it)")
        if dest.is_symlink() or not (dest / CASE_PARAMETERS).is_file():
            raise FileExistsError(f"{dest} is not a generated case folder; not replaced")
    params = case.case_parameters()
    work = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=dest.parent))
    try:
        copy_template(TEMPLATE_ROOT / COMMON_TEMPLATE, work)
        copy_template(TEMPLATE_ROOT / case.kind, work)
        write_case_parameters(work, params)
        write_text_atomic(work / "case.foam", "")
        shutil.copytree(work / "0", work / "0.orig")
        if mesh:
            from coupling.foam.runner import run_app

            run_app("blockMesh", work, timeout=timeout)
            run_app("setFields", work, timeout=timeout)
        if dest.exists():
            old = dest.with_name(f".{name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(dest, old)
            os.replace(work, dest)
            shutil.rmtree(old)
        else:
            os.replace(work, dest)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return dest


#: The line OpenFOAM ends every file it writes with (ascii and binary format alike): a file of a
#: time folder without it was cut short (the solver stopped while writing it).
END_DIVIDER = b"// " + b"*" * 73 + b" //"


def _files(folder: Path) -> set[str]:
    """The regular files under ``folder``, as paths relative to it."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def _cut_short(path: Path) -> bool:
    """True when ``path`` does not end with :data:`END_DIVIDER` (trailing blanks ignored)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4 * len(END_DIVIDER)))
            tail = f.read()
    except OSError:
        return True
    return not tail.rstrip().endswith(END_DIVIDER)


def incomplete_times(case_dir: Path) -> list[tuple[Path, list[str]]]:
    """The written time folders of a case that were not completely written, with why.

    The first time folder (the initial fields, written by the case generator) is not judged.
    Each later one is complete when every file in it ends with :data:`END_DIVIDER` and it
    holds every file the previous complete written folder holds (a solver stopped while
    writing leaves the folder's last file cut short and the rest missing).

    Parameters
    ----------
    case_dir : Path
        A case folder, or a ``processorN`` folder of a decomposed case.

    Returns
    -------
    list of (Path, list of str)
        Each incomplete folder and its missing or cut-short files (relative paths).
    """
    times = time_directories(case_dir)
    out = []
    reference: set[str] | None = None
    for _, folder in times[1:]:
        files = _files(folder)
        bad = sorted(f"{name} (cut short)" for name in files if _cut_short(folder / name))
        if reference is not None:
            bad += sorted(f"{name} (missing)" for name in reference - files)
        if bad or not files:
            out.append((folder, bad or ["no files"]))
        else:
            reference = files
    return out


def set_aside_incomplete_times(case_dir: Path) -> list[str]:
    """Rename each incomplete time folder ``T`` of :func:`incomplete_times` to
    ``T.incomplete`` (replacing an earlier one), so ``startFrom latestTime`` starts from the
    newest complete one. Returns one line per folder set aside, naming its files."""
    lines = []
    for folder, why in incomplete_times(case_dir):
        aside = folder.with_name(folder.name + ".incomplete")
        if aside.exists():
            shutil.rmtree(aside)
        os.replace(folder, aside)
        lines.append(f"time folder {folder.name} was not completely written ({', '.join(why)})")
    return lines


def time_roots(case_dir: Path) -> list[Path]:
    """The folders that hold a case's time folders: its ``processorN`` folders (sorted by N)
    once it is decomposed, else the case itself."""
    return processor_dirs(case_dir) or [Path(case_dir)]


def time_directories(case_dir: Path) -> list[tuple[float, Path]]:
    """Return the written time folders of a case, ``(time in s, path)`` sorted by time.

    Folders whose name is not a number (``0.orig``, ``constant``, ...) are skipped.
    """
    out = []
    for path in Path(case_dir).iterdir():
        if not path.is_dir():
            continue
        try:
            t = float(path.name)
        except ValueError:
            continue
        if math.isfinite(t):
            out.append((t, path))
    return sorted(out, key=lambda item: item[0])

"""Fluid-only scene files: one OpenFOAM case (slope, column or dam break) described in TOML.

A fluid-only scene runs OpenFOAM alone, with no particles: ``gravelfoam foam SCENE --out DIR``
(or ``gravelfoam run``, which recognises it) generates the case from
``foamcase_templates/`` and runs it (:mod:`coupling.runs.fluid_only`). The file is::

    kind = "fluid"                     # optional marker; the [foam_case] table is what counts
    name = "foam_dambreak"             # [A-Za-z0-9_-]{1,64}
    description = "free text"

    [foam_case]
    case = "dambreak"                  # slope | column | dambreak
    cell_size = 0.0057                 # required, m
    ...                                # the geometry of that case kind (see below)
    [foam_case.block]                  # column only: z_min, z_max, alpha_solid, ksl
    [foam_case.fluid]                  # rho_water, mu_water, rho_air, mu_air, surface_tension,
                                       # gravity
    [foam_case.run]                    # solver, end_time, delta_t, write_interval,
                                       # adjust_time_step, max_co, max_alpha_co, max_delta_t,
                                       # write_format, write_precision, n_procs, turbulence
    [foam_case.numerics]               # the fields of coupling.foam.case.Numerics
    [foam_case.coupling]               # mode = none | static, resolved, eps_min,
                                       # direct_forcing_factor

The keys are the attributes of :class:`coupling.foam.case.SlopeCase`,
:class:`~coupling.foam.case.ColumnCase`, :class:`~coupling.foam.case.DamBreakCase` and their
settings classes, with the same defaults and ranges (SI units); a missing key takes the
dataclass default, except ``cell_size``, which is required (the slope's default geometry at
a guessed cell size could be a mesh of millions of cells). The parsed scene is a frozen
:class:`FoamScene` holding the validated case dataclass.

Errors are :class:`coupling.scene.schema.SceneError`, in the style of DEM scenes (the same
``_Table`` helpers): the file, the key path (``foam_case.run.max_co``), the value and the
allowed range or choices; unknown keys get a did-you-mean. Checking stops at the first
problem. Decisions written down here:

* **Whole cells.** The mesh has ``round(extent / cell_size)`` cells per direction, so every
  length of the case must be a whole number of cells within a relative
  :data:`CELL_TOLERANCE`: slope ``length``, ``width`` (unless ``sides = "empty"``),
  ``depth`` and, with a free surface, ``water_depth``; column ``width_x``, ``width_y``
  (unless ``"empty"``), ``height``, ``water_depth`` and the block's ``z_min`` / ``z_max``;
  dam break ``column_width``, the column height ``height_ratio * column_width``, the tank
  length and height and ``thickness``. setFields selects cells by their centre, so a water
  level or block face between two cell faces would be moved to one of them; the error names
  the nearest cell sizes that fit.
* **Keys that would do nothing are errors**, so a mistake is not silent: the slope's ``top``
  and ``water_depth`` only apply with / without a free surface as documented in
  :class:`~coupling.foam.case.SlopeCase`; the column's ``inlet_velocity`` needs
  ``bottom = "inlet"``, ``outlet_pressure`` a top ``"outlet"`` or ``"atmosphere"``,
  ``water_depth`` a free surface; ``[foam_case.block]`` needs ``coupling.mode = "static"``.
* **Solver.** ``coupling.mode = "static"`` (porous block: alphaSolid, Ksl read once) and
  ``coupling.resolved`` need ``run.solver = "demInterFoam"``; the stock ``interFoam``
  ignores ``couplingProperties``. ``mode = "exchange"`` is not offered: it needs a DEM peer
  (coupled scenes, :mod:`coupling.scene.schema`).
* **Run control.** ``delta_t`` and ``write_interval`` may not exceed ``end_time``, and
  ``end_time`` must be a whole number of write intervals (so the final state is written);
  with ``adjust_time_step = false`` the write interval must be a whole number of steps.
* **Parallel.** ``run.n_procs > 1`` decomposes the mesh with the ``simple`` method
  (:func:`decomposition_split`, never across a direction with one cell) and runs
  ``mpirun -np N``; a count that cannot be split into subdomains of at least one cell is an
  error.

The resolved scene (:func:`foam_scene_to_dict`, :func:`write_resolved_foam_scene`) lists every
value that applies, defaults included, and loads back to an equal :class:`FoamScene`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

from coupling.foam.case import (
    CaseFluid,
    CaseParameterError,
    ColumnCase,
    CouplingSettings,
    DamBreakCase,
    Numerics,
    RunControl,
    SlopeCase,
    SolidBlock,
)
from coupling.scene.schema import (
    _NAME_PATTERN,
    _REQUIRED,
    RESOLVED_SCENE_NAME,
    SceneError,
    _num,
    _Table,
)
from coupling.scene.toml_write import dumps_toml
from dem.atomic_write import write_text_atomic

__all__ = [
    "FoamScene",
    "load_foam_scene",
    "foam_scene_from_dict",
    "foam_scene_to_dict",
    "write_resolved_foam_scene",
    "is_foam_scene",
    "decomposition_split",
    "FOAM_SCENE_KIND",
    "CASE_NAMES",
    "FOAM_SOLVERS",
    "SCENE_COUPLING_MODES",
    "CELL_TOLERANCE",
]

#: Value of the top-level ``kind`` marker of a fluid-only scene.
FOAM_SCENE_KIND = "fluid"
#: The case kinds, as ``foam_case.case`` names them.
CASE_NAMES = ("slope", "column", "dambreak")
#: Solvers a fluid-only scene may run.
FOAM_SOLVERS = ("interFoam", "demInterFoam")
#: Coupling modes of a fluid-only scene (``exchange`` needs a DEM).
SCENE_COUPLING_MODES = ("none", "static")
#: Largest relative misfit of a length against a whole number of cells.
CELL_TOLERANCE = 1e-6

_TOP_KEYS = ("kind", "name", "description", "foam_case")
_SETTINGS = ("fluid", "run", "numerics", "coupling")
_CASE_CLASSES = {"slope": SlopeCase, "column": ColumnCase, "dambreak": DamBreakCase}
_GEOMETRY = {
    "slope": ("length", "width", "depth", "water_depth", "cell_size", "sides", "free_surface",
              "top"),
    "column": ("width_x", "width_y", "height", "cell_size", "bottom", "top", "sides",
               "inlet_velocity", "outlet_pressure", "free_surface", "water_depth"),
    "dambreak": ("column_width", "height_ratio", "tank_length_ratio", "tank_height_ratio",
                 "cell_size", "thickness", "top"),
}  # fmt: skip
_SIDES = ("wall", "cyclic", "empty", "slip")
_COUPLING_KEYS = ("mode", "resolved", "eps_min", "direct_forcing_factor")
_BLOCK_KEYS = ("z_min", "z_max", "alpha_solid", "ksl")
#: Keys of a DEM scene that a fluid-only one never has (to point at the right command).
_DEM_KEYS = ("domain", "particles", "material", "walls", "time", "fluid", "coupled")


@dataclass(frozen=True)
class FoamScene:
    """A checked fluid-only scene.

    Attributes
    ----------
    name : str
        ``[A-Za-z0-9_-]{1,64}``.
    description : str
        Free text.
    case : SlopeCase, ColumnCase or DamBreakCase
        The validated case parameters (geometry, fluid, run control, numerics, coupling).
    source_path : pathlib.Path or None
        Absolute path of the scene file (not compared).
    """

    name: str
    description: str
    case: SlopeCase | ColumnCase | DamBreakCase
    source_path: Path | None = field(default=None, compare=False)

    @property
    def kind(self) -> str:
        """The case kind: ``"slope"``, ``"column"`` or ``"dambreak"``."""
        return self.case.kind

    @property
    def solver(self) -> str:
        """The solver application, ``"interFoam"`` or ``"demInterFoam"``."""
        return self.case.run.solver

    @property
    def n_procs(self) -> int:
        """MPI ranks of the solver (1: serial)."""
        return self.case.run.n_procs

    @property
    def cell_counts(self) -> tuple[int, int, int]:
        """Cells along x, y, z."""
        return self.case.cell_counts()

    @property
    def n_cells(self) -> int:
        """Number of mesh cells."""
        nx, ny, nz = self.cell_counts
        return nx * ny * nz

    @property
    def split(self) -> tuple[int, int, int]:
        """Subdomains along x, y, z of the ``simple`` decomposition (1, 1, 1 when serial)."""
        split = decomposition_split(self.n_procs, self.cell_counts)
        if split is None:  # excluded by the checks of foam_scene_from_dict
            raise ValueError(f"{self.n_procs} ranks cannot split {self.cell_counts} cells")
        return split


# --------------------------------------------------------------------------- helpers


def _default(cls, name: str) -> object:
    """The dataclass default of ``cls.name``."""
    for f in fields(cls):
        if f.name == name:
            if f.default is not MISSING:
                return f.default
            if f.default_factory is not MISSING:
                return f.default_factory()
            return _REQUIRED
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def _prime_factors(n: int) -> list[int]:
    """Prime factors of ``n >= 1``, largest first."""
    out, p = [], 2
    while p * p <= n:
        while n % p == 0:
            out.append(p)
            n //= p
        p += 1
    if n > 1:
        out.append(n)
    return sorted(out, reverse=True)


def decomposition_split(n_procs: int, cells: tuple[int, int, int]) -> tuple[int, int, int] | None:
    """Return subdomains per direction for a ``simple`` decomposition, or None if impossible.

    Each prime factor of ``n_procs`` (largest first) goes to the direction with the most cells
    per subdomain that can still be divided by it, so a 2-D mesh (one cell across) is never
    split across its thin direction.

    Parameters
    ----------
    n_procs : int
        Number of subdomains, >= 1.
    cells : tuple of int, shape (3,)
        Cells along x, y, z.

    Returns
    -------
    tuple of int, shape (3,), or None
        ``(nx, ny, nz)`` with product ``n_procs`` and ``n[i] <= cells[i]``; None when no such
        split exists.
    """
    split = [1, 1, 1]
    for p in _prime_factors(int(n_procs)):
        fits = [i for i in range(3) if cells[i] >= split[i] * p]
        if not fits:
            return None
        best = max(fits, key=lambda i: (cells[i] / (split[i] * p), -i))
        split[best] *= p
    return tuple(split)


def _whole_cells(t: _Table, key: str, length: float, h: float, what: str) -> None:
    """Raise unless ``length`` (m) is a whole number of cells of ``h`` m (``key`` is blamed)."""
    n = length / h
    k = round(n)
    if length == 0.0 or (k >= 1 and abs(length - k * h) <= CELL_TOLERANCE * length):
        return
    lower = max(1, math.floor(n))
    fits = sorted({lower, lower + 1})
    options = " or ".join(f"{_num(length / m)} ({m} cells)" for m in fits)
    raise t.error(
        key,
        t.data.get(key, length),
        f"{what} = {_num(length)} m is {n:.6g} cells of cell_size = {_num(h)} m; every length "
        f"must be a whole number of cells (relative tolerance {CELL_TOLERANCE:g}): "
        f"cell sizes that fit it: {options}",
    )


def _not_applicable(t: _Table, key: str, reason: str) -> None:
    """Raise if ``key`` was given although it does nothing in this configuration."""
    if t.has(key):
        raise t.error(key, t.data[key], f"does not apply: {reason}")


def _positive(t: _Table, cls, key: str, hi: float) -> float:
    """A number in (0, hi] with the dataclass default."""
    return t.number(key, _default(cls, key), 0.0, hi, lo_open=True)


# --------------------------------------------------------------------------- settings


def _read_fluid(case_t: _Table) -> CaseFluid:
    t = case_t.sub("fluid")
    t.expect_keys(tuple(f.name for f in fields(CaseFluid)))
    gravity = t.vec("gravity", list(_default(CaseFluid, "gravity")))
    for i, g in enumerate(gravity):
        if abs(g) > 100.0:
            raise t.error(
                "gravity", t.data["gravity"], f"component {i} out of range: must be in [-100, 100]"
            )
    return CaseFluid(
        rho_water=_positive(t, CaseFluid, "rho_water", 1e5),
        mu_water=_positive(t, CaseFluid, "mu_water", 1e3),
        rho_air=_positive(t, CaseFluid, "rho_air", 1e5),
        mu_air=_positive(t, CaseFluid, "mu_air", 1e3),
        surface_tension=t.number(
            "surface_tension", _default(CaseFluid, "surface_tension"), 0.0, 1.0
        ),
        gravity=gravity,
    )


def _multiple(a: float, b: float) -> bool:
    """True if ``a`` is a whole, positive number of ``b`` (relative tolerance 1e-6)."""
    k = round(a / b)
    return k >= 1 and abs(a - k * b) <= 1e-6 * a


def _read_run(case_t: _Table) -> RunControl:
    t = case_t.sub("run")
    t.expect_keys(tuple(f.name for f in fields(RunControl)))
    d = RunControl
    end_time = _positive(t, d, "end_time", 1e6)
    delta_t = _positive(t, d, "delta_t", 10.0)
    write_interval = _positive(t, d, "write_interval", 1e6)
    adjust = t.flag("adjust_time_step", _default(d, "adjust_time_step"))
    if delta_t > end_time:
        raise t.error("delta_t", delta_t, f"must be <= run.end_time = {_num(end_time)} s")
    if write_interval > end_time:
        raise t.error(
            "write_interval", write_interval, f"must be <= run.end_time = {_num(end_time)} s"
        )
    if not _multiple(end_time, write_interval):
        raise t.error(
            "end_time",
            end_time,
            f"must be a whole number of run.write_interval = {_num(write_interval)} s "
            f"(it is {end_time / write_interval:.6g}), so that the final state is written",
        )
    if not adjust and not _multiple(write_interval, delta_t):
        raise t.error(
            "write_interval",
            write_interval,
            f"with adjust_time_step = false it must be a whole number of run.delta_t = "
            f"{_num(delta_t)} s (it is {write_interval / delta_t:.6g})",
        )
    return RunControl(
        solver=t.choice("solver", FOAM_SOLVERS, _default(d, "solver")),
        end_time=end_time,
        delta_t=delta_t,
        write_interval=write_interval,
        adjust_time_step=adjust,
        max_co=_positive(t, d, "max_co", 10.0),
        max_alpha_co=_positive(t, d, "max_alpha_co", 10.0),
        max_delta_t=_positive(t, d, "max_delta_t", 10.0),
        write_format=t.choice("write_format", ("ascii", "binary"), _default(d, "write_format")),
        write_precision=t.integer("write_precision", _default(d, "write_precision"), 4, 17),
        n_procs=t.integer("n_procs", _default(d, "n_procs"), 1, 4096),
        turbulence=t.choice("turbulence", ("laminar", "LES"), _default(d, "turbulence")),
    )


def _read_numerics(case_t: _Table) -> Numerics:
    t = case_t.sub("numerics")
    t.expect_keys(tuple(f.name for f in fields(Numerics)))
    d = Numerics
    values = {}
    for key in ("n_alpha_corr", "n_alpha_subcycles", "n_limiter_iter"):
        values[key] = t.integer(key, _default(d, key), 1, 100)
    values["c_alpha"] = t.number("c_alpha", _default(d, "c_alpha"), 0.0, 4.0)
    for key in ("alpha_tolerance", "pcorr_tolerance", "p_tolerance", "u_tolerance"):
        values[key] = t.number(key, _default(d, key), 0.0, 1.0, lo_open=True)
    values["p_rel_tol"] = t.number("p_rel_tol", _default(d, "p_rel_tol"), 0.0, 1.0, hi_open=True)
    values["momentum_predictor"] = t.flag("momentum_predictor", _default(d, "momentum_predictor"))
    for key in ("n_outer_correctors", "n_correctors"):
        values[key] = t.integer(key, _default(d, key), 1, 100)
    values["p_ref_cell"] = t.integer("p_ref_cell", _default(d, "p_ref_cell"), 0)
    values["p_ref_value"] = t.number("p_ref_value", _default(d, "p_ref_value"), -1e9, 1e9)
    return Numerics(**values)


def _read_coupling(case_t: _Table, solver: str) -> CouplingSettings:
    t = case_t.sub("coupling")
    t.expect_keys(_COUPLING_KEYS, context=' (mode "exchange" needs a coupled DEM scene)')
    d = CouplingSettings
    mode = t.choice("mode", SCENE_COUPLING_MODES, _default(d, "mode"))
    resolved = t.flag("resolved", _default(d, "resolved"))
    if resolved and mode == "none":
        raise t.error("resolved", True, 'needs coupling.mode = "static"')
    if solver != "demInterFoam":
        if mode != "none":
            raise t.error("mode", mode, f'needs run.solver = "demInterFoam" ({solver} ignores it)')
    return CouplingSettings(
        mode=mode,
        resolved=resolved,
        eps_min=t.number("eps_min", _default(d, "eps_min"), 0.01, 0.99),
        direct_forcing_factor=_positive(t, d, "direct_forcing_factor", 1e6),
    )


def _read_settings(case_t: _Table) -> dict[str, object]:
    run = _read_run(case_t)
    return {
        "fluid": _read_fluid(case_t),
        "run": run,
        "numerics": _read_numerics(case_t),
        "coupling": _read_coupling(case_t, run.solver),
    }


# --------------------------------------------------------------------------- case kinds


def _read_slope(t: _Table) -> dict[str, object]:
    d = SlopeCase
    length = _positive(t, d, "length", 100.0)
    width = _positive(t, d, "width", 20.0)
    depth = _positive(t, d, "depth", 50.0)
    h = t.number("cell_size", _REQUIRED, 0.0, min(length, depth), lo_open=True)
    sides = t.choice("sides", _SIDES, _default(d, "sides"))
    free_surface = t.flag("free_surface", _default(d, "free_surface"))
    if free_surface:
        _not_applicable(t, "top", "with free_surface = true the top is the atmosphere patch")
        water_depth = t.number("water_depth", _default(d, "water_depth"), 0.0, depth)
        top = _default(d, "top")
    else:
        _not_applicable(t, "water_depth", "with free_surface = false the channel is full")
        water_depth = depth
        top = t.choice("top", ("wall", "slip"), _default(d, "top"))
    _whole_cells(t, "length", length, h, "length")
    if sides != "empty":
        _whole_cells(t, "width", width, h, "width")
    _whole_cells(t, "depth", depth, h, "depth")
    if free_surface:
        _whole_cells(t, "water_depth", water_depth, h, "water_depth")
    return dict(
        length=length,
        width=width,
        depth=depth,
        water_depth=water_depth,
        cell_size=h,
        sides=sides,
        free_surface=free_surface,
        top=top,
    )


def _read_block(t: _Table, height: float, h: float, coupling: CouplingSettings):
    if not t.has("block"):
        return None
    b = t.sub("block")
    b.expect_keys(_BLOCK_KEYS)
    if coupling.mode != "static":
        raise t.error(
            "block",
            t.data["block"],
            f'needs coupling.mode = "static" (mode {coupling.mode!r} ignores alphaSolid and Ksl)',
        )
    z_min = b.number("z_min", _REQUIRED, 0.0, height)
    z_max = b.number("z_max", _REQUIRED, 0.0, height)
    if not z_max > z_min:
        raise b.error("z_max", z_max, f"must be > block.z_min = {_num(z_min)} m")
    a_max = round(1.0 - coupling.eps_min, 12)
    alpha = b.number("alpha_solid", _REQUIRED, 0.0, min(0.99, a_max))
    ksl = b.number("ksl", _REQUIRED, 0.0, 1e12)
    _whole_cells(b, "z_min", z_min, h, "block.z_min")
    _whole_cells(b, "z_max", z_max, h, "block.z_max")
    return SolidBlock(z_min=z_min, z_max=z_max, alpha_solid=alpha, ksl=ksl)


def _read_column(t: _Table, coupling: CouplingSettings) -> dict[str, object]:
    d = ColumnCase
    width_x = _positive(t, d, "width_x", 10.0)
    width_y = _positive(t, d, "width_y", 10.0)
    height = _positive(t, d, "height", 50.0)
    h = t.number("cell_size", _REQUIRED, 0.0, height, lo_open=True)
    bottom = t.choice("bottom", ("wall", "inlet"), _default(d, "bottom"))
    top = t.choice("top", ("wall", "slip", "outlet", "atmosphere"), _default(d, "top"))
    sides = t.choice("sides", _SIDES, _default(d, "sides"))
    free_surface = t.flag("free_surface", _default(d, "free_surface"))
    if top == "atmosphere" and not free_surface:
        raise t.error("top", top, "needs free_surface = true")
    if bottom == "inlet" and top not in ("outlet", "atmosphere"):
        raise t.error("bottom", bottom, f"needs top = 'outlet' or 'atmosphere', got {top!r}")
    if bottom == "inlet":
        inlet_velocity = t.number("inlet_velocity", _default(d, "inlet_velocity"), -100.0, 100.0)
    else:
        _not_applicable(t, "inlet_velocity", "needs bottom = 'inlet'")
        inlet_velocity = _default(d, "inlet_velocity")
    if top in ("outlet", "atmosphere"):
        outlet_pressure = t.number("outlet_pressure", _default(d, "outlet_pressure"), -1e9, 1e9)
    else:
        _not_applicable(t, "outlet_pressure", "needs top = 'outlet' or 'atmosphere'")
        outlet_pressure = _default(d, "outlet_pressure")
    if free_surface:
        water_depth = t.number("water_depth", None, 0.0, height) if t.has("water_depth") else None
    else:
        _not_applicable(t, "water_depth", "needs free_surface = true (else the column is full)")
        water_depth = None
    if sides != "empty":
        _whole_cells(t, "width_x", width_x, h, "width_x")
        _whole_cells(t, "width_y", width_y, h, "width_y")
    _whole_cells(t, "height", height, h, "height")
    if water_depth is not None:
        _whole_cells(t, "water_depth", water_depth, h, "water_depth")
    return dict(
        width_x=width_x,
        width_y=width_y,
        height=height,
        cell_size=h,
        bottom=bottom,
        top=top,
        sides=sides,
        inlet_velocity=inlet_velocity,
        outlet_pressure=outlet_pressure,
        free_surface=free_surface,
        water_depth=water_depth,
        block=_read_block(t, height, h, coupling),
    )


def _read_dambreak(t: _Table) -> dict[str, object]:
    d = DamBreakCase
    a = _positive(t, d, "column_width", 10.0)
    n2 = _positive(t, d, "height_ratio", 10.0)
    length_ratio = t.number(
        "tank_length_ratio", _default(d, "tank_length_ratio"), 1.0, 100.0, lo_open=True
    )
    height_ratio = t.number(
        "tank_height_ratio", max(n2, _default(d, "tank_height_ratio")), n2, 100.0
    )
    h = t.number("cell_size", _REQUIRED, 0.0, a, lo_open=True)
    thickness = t.number("thickness", None, 0.0, 10.0, lo_open=True) if t.has("thickness") else None
    top = t.choice("top", ("atmosphere", "wall"), _default(d, "top"))
    _whole_cells(t, "column_width", a, h, "column_width")
    _whole_cells(t, "height_ratio", n2 * a, h, "the column height height_ratio * column_width")
    _whole_cells(
        t,
        "tank_length_ratio",
        length_ratio * a,
        h,
        "the tank length tank_length_ratio * column_width",
    )
    _whole_cells(
        t,
        "tank_height_ratio",
        height_ratio * a,
        h,
        "the tank height tank_height_ratio * column_width",
    )
    if thickness is not None:
        _whole_cells(t, "thickness", thickness, h, "thickness")
    return dict(
        column_width=a,
        height_ratio=n2,
        tank_length_ratio=length_ratio,
        tank_height_ratio=height_ratio,
        cell_size=h,
        thickness=thickness,
        top=top,
    )


# --------------------------------------------------------------------------- the scene


def _missing_case(top: _Table) -> None:
    """Raise the error for a scene without ``[foam_case]`` (pointing DEM scenes elsewhere)."""
    dem = [k for k in _DEM_KEYS if top.has(k)]
    hint = (
        f" (this looks like a DEM scene, it has {', '.join(dem)}: run it with `gravelfoam run`)"
        if dem
        else ""
    )
    raise SceneError(
        f"{top.file}: required table [foam_case] is missing (a fluid-only scene names its "
        f"OpenFOAM case there: case = {' | '.join(CASE_NAMES)}){hint}"
    )


def _read_case(top: _Table):
    t = top.sub("foam_case", required=True)
    kind = t.choice("case", CASE_NAMES)
    allowed = ("case", *_GEOMETRY[kind], *_SETTINGS) + (("block",) if kind == "column" else ())
    t.expect_keys(allowed, context=f" for case = {kind!r}")
    settings = _read_settings(t)
    if kind == "slope":
        geometry = _read_slope(t)
    elif kind == "column":
        geometry = _read_column(t, settings["coupling"])
    else:
        geometry = _read_dambreak(t)
    try:
        case = _CASE_CLASSES[kind](**geometry, **settings)
    except CaseParameterError as exc:  # e.g. too many cells: the dataclass has the last word
        raise SceneError(f"{top.file}: foam_case: {exc}") from None
    run = t.sub("run")
    if decomposition_split(case.run.n_procs, case.cell_counts()) is None:
        cells = " x ".join(str(c) for c in case.cell_counts())
        raise run.error(
            "n_procs",
            case.run.n_procs,
            f"cannot split the {cells} cells into {case.run.n_procs} subdomains of whole "
            "cells (simple decomposition): use fewer ranks or a finer grid",
        )
    return case


def foam_scene_from_dict(data: Mapping, scene_file: str | Path = "<scene>") -> FoamScene:
    """Check parsed TOML data and build a :class:`FoamScene`.

    Parameters
    ----------
    data : Mapping
        The parsed top-level table.
    scene_file : str or pathlib.Path
        The file the data came from (named in messages).

    Returns
    -------
    FoamScene

    Raises
    ------
    SceneError
        For the first problem found.
    """
    scene_file = Path(scene_file)
    top = _Table(str(scene_file), "", data)
    if not top.has("foam_case"):
        _missing_case(top)
    top.expect_keys(_TOP_KEYS, context=" of a fluid-only scene")
    top.choice("kind", (FOAM_SCENE_KIND,), FOAM_SCENE_KIND)
    name = top.text("name", pattern=_NAME_PATTERN)
    description = top.text("description", "")
    return FoamScene(
        name=name,
        description=description,
        case=_read_case(top),
        source_path=scene_file.absolute(),
    )


def _read_toml(path: Path) -> dict:
    """Parse a TOML file; every failure is a SceneError naming the file."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise SceneError(f"{path}: tables or arrays nested too deeply to read") from None


def load_foam_scene(path: str | Path) -> FoamScene:
    """Read and check a fluid-only scene file.

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.

    Returns
    -------
    FoamScene
        Frozen, with every default filled in.

    Raises
    ------
    SceneError
        Unreadable file, TOML syntax error (line and column), unknown key, wrong type,
        out-of-range value, missing required key or failed cross-check.
    """
    path = Path(path)
    return foam_scene_from_dict(_read_toml(path), path)


def is_foam_scene(path: str | Path) -> bool:
    """True if ``path`` is a TOML file with ``kind = "fluid"`` or a ``[foam_case]`` table.

    A file that cannot be read or parsed gives False (the DEM scene loader then reports it).
    """
    try:
        data = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        return False
    return data.get("kind") == FOAM_SCENE_KIND or "foam_case" in data


# --------------------------------------------------------------------------- writing


def _plain(obj, names) -> dict:
    """The named attributes of a dataclass as TOML-ready values (tuples -> lists)."""
    out = {}
    for name in names:
        value = getattr(obj, name)
        out[name] = list(value) if isinstance(value, tuple) else value
    return out


def foam_scene_to_dict(scene: FoamScene) -> dict:
    """Return the resolved scene as plain data: every key that applies, defaults included.

    Parameters
    ----------
    scene : FoamScene

    Returns
    -------
    dict
        Nested data that :func:`coupling.scene.toml_write.dumps_toml` writes and
        :func:`foam_scene_from_dict` reads back to an equal scene (``None`` = key left out).
    """
    case = scene.case
    geometry = _plain(case, _GEOMETRY[case.kind])
    if case.kind == "slope":
        geometry.pop("top" if case.free_surface else "water_depth")
    elif case.kind == "column":
        if case.bottom != "inlet":
            geometry.pop("inlet_velocity")
        if case.top not in ("outlet", "atmosphere"):
            geometry.pop("outlet_pressure")
    table = {"case": case.kind, **{k: v for k, v in geometry.items() if v is not None}}
    if getattr(case, "block", None) is not None:
        table["block"] = _plain(case.block, _BLOCK_KEYS)
    table["fluid"] = _plain(case.fluid, [f.name for f in fields(CaseFluid)])
    table["run"] = _plain(case.run, [f.name for f in fields(RunControl)])
    table["numerics"] = _plain(case.numerics, [f.name for f in fields(Numerics)])
    table["coupling"] = _plain(case.coupling, _COUPLING_KEYS)
    return {
        "kind": FOAM_SCENE_KIND,
        "name": scene.name,
        "description": scene.description,
        "foam_case": table,
    }


def write_resolved_foam_scene(scene: FoamScene, folder: str | Path) -> Path:
    """Write ``folder/scene.resolved.toml`` (atomically) and return its path.

    Parameters
    ----------
    scene : FoamScene
    folder : str or pathlib.Path
        Existing folder (the run folder).
    """
    header = (
        f"Resolved fluid-only scene {scene.name!r}: every value that applies, defaults "
        "included.\nWritten by gravelfoam; `gravelfoam foam` runs it as it is."
    )
    text = dumps_toml(foam_scene_to_dict(scene), header=header)
    return write_text_atomic(Path(folder) / RESOLVED_SCENE_NAME, text)

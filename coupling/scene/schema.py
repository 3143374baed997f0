"""Scene files: TOML parsed and checked into frozen dataclasses, with errors that say what to fix.

A scene is one TOML file; the dataclasses below are its schema (one per section, attributes =
keys, with defaults and ranges; all values SI), except ``[material]``, which is read into the
DEM's own :class:`dem.material.ContactMaterial`. :func:`load_scene` reads it, fills every
default, checks types, ranges and the cross-conditions between sections *before* anything is
computed, and returns a :class:`Scene`; :func:`scene_from_text` does the same for TOML text
(the resolved scene a run file records, read back by the post-processing). Every problem
raises :class:`SceneError` (a :class:`ValueError`) whose message names the file, the key path
(``material.poisson_ratio``, ``walls[1].normal``), the value and the allowed range or
choices; unknown keys get a did-you-mean suggestion and TOML syntax errors keep tomllib's line
and column. Checking stops at the first problem.

Explicit bodies come inline (``particles.bodies = [{position, velocity, angular_velocity,
diameter, shape}, ...]``) or from a CSV file (``particles.csv``) with a header naming the
columns ``x,y,z,diameter`` and optionally ``vx,vy,vz,wx,wy,wz,shape`` in any order (missing
velocities are 0, a missing or empty shape is ``sphere``; blank lines are skipped). Errors in
the CSV name its line.

Decisions written down here:

* Ints are accepted where floats are expected, bools never are; integer fields take ints only.
  Non-finite floats (TOML's ``inf``/``nan``) are rejected everywhere.
* Every number has physical bounds, written once, in the reader of its section (and listed
  in the section's dataclass docstring): gravity components within +-:data:`GRAVITY_MAX`,
  coordinates within +-:data:`COORD_MAX`, diameters in :data:`DIAMETER_RANGE`, times up to
  :data:`TIME_MAX` and at most :data:`MAX_FRAMES` output frames, so that no accepted value
  overflows, underflows, makes a step zero or a run endless. (The number of DEM steps and
  the memory a run needs depend on the step the time-step code picks and on this machine:
  :mod:`coupling.scene.budget` checks them when a run is set up, before anything is written.)
  Explicit bodies may not start faster than ``run.max_speed`` (they would be a fault at the
  first step). A file that nests tables or arrays more than :data:`MAX_DEPTH` levels deep
  is refused.
* ``time.dt = "auto"`` is stored as ``TimeConfig.dt = None``; a gate-less wall has
  ``remove_at = None``; ``impact_velocity = 0`` and ``packing.n_sets = 0`` keep meaning "auto"
  (the time-step code and the packer choose), they are not resolved here.
* A plane wall's normal is normalised (unless it already has unit length to 1e-14, which keeps
  the resolved-scene round trip exact). Walls are "inside the domain" when the plane's point or
  all four rectangle corners lie in the closed domain box (tolerance 1e-9 of its diagonal).
* A wall's own material keys (``youngs_modulus``, ``poisson_ratio``, ``restitution``,
  ``rigid``) are each optional, an absent one meaning the particles' value; ``rigid = true``
  excludes the two elastic constants. The resolved scene lists only those given (``rigid``
  only when true), so a scene without them resolves to the same text as before they existed.
* ``packing.fill_height`` may not exceed the packing region's height.
* ``packing.bed_height`` > 0 adds a movable bed: a layer of the same particles rained over the
  whole domain floor before the block, so the block's region must start at or above the bed's
  top (``region_lower[2] >= domain.lower[2] + bed_height``).
* Explicit particles: ``spheres_per_clump`` (default 8) is accepted there too, because gravel
  bodies need it. Overlaps are checked between volume-equivalent spheres, across the periodic
  y boundary when ``domain.periodic_y``; along that axis only the centre must be inside.
* Paths (``particles.csv``) are relative to the folder the scene file is in, and must stay in
  it after resolving ``..`` and symlinks.
* ``[coupled]`` is only allowed (and ``coupled.cell_size`` required) when ``fluid = "coupled"``;
  the cell size may not exceed the smallest domain extent, and must divide every extent into
  a whole number of cells (to :data:`CELL_FIT_TOL` of a cell): the fluid mesh is made of cubes
  of exactly that size, so the checks, the run log and the mesh agree; a size that does not
  divide is refused with the two nearest sizes that do.
* ``coupled.inlet_velocity`` (absent: closed channel ends) opens the fluid's x ends, a
  velocity inlet upstream and a pressure outlet downstream; its Courant number at
  ``fluid_dt`` and ``cell_size`` may not exceed :data:`INLET_COURANT_MAX`, nor the speed
  ``run.max_speed``, and with a free surface the water level must be above the floor. Absent,
  it is None and the resolved scene does not list it (its text is as before the key existed).
* Shape names come from :data:`dem.shape_table.SHAPE_NAMES` (the paper's Table 2, a module
  without Numba, so validation stays fast).

The resolved scene (:func:`scene_to_dict`, :func:`write_resolved_scene`) lists every value,
defaults included, with explicit bodies written inline (or, beyond 1000 of them, to a CSV file
beside it), and loads back to an equal Scene.
"""

from __future__ import annotations

import csv
import difflib
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import ClassVar

import numpy as np

from coupling.physics import drag
from coupling.scene.toml_write import dumps_toml, escape_control_characters
from dem.atomic_write import write_text_atomic
from dem.material import DAMPING_MAPPINGS, ContactMaterial

__all__ = [
    "SceneError",
    "Scene",
    "DomainConfig",
    "MATERIAL_KEYS",
    "WallConfig",
    "GeneratedParticles",
    "PackingConfig",
    "ExplicitParticles",
    "TimeConfig",
    "NeighbourConfig",
    "FluidProperties",
    "CoupledConfig",
    "RunConfig",
    "load_scene",
    "scene_from_dict",
    "scene_from_text",
    "scene_to_dict",
    "scene_text",
    "write_resolved_scene",
    "RESOLVED_SCENE_NAME",
    "RESOLVED_BODIES_NAME",
    "shape_names",
    "FLUID_MODES",
    "DRAG_LAWS",
]

RESOLVED_SCENE_NAME = "scene.resolved.toml"
RESOLVED_BODIES_NAME = "scene.resolved.bodies.csv"
INLINE_BODIES_MAX = 1000
FLUID_MODES = ("none", "quiescent", "coupled")
DRAG_LAWS = tuple(drag.DRAG_LAWS)  # the names of the drag registry, in its order
WALL_KINDS = ("plane", "rectangle")
WALL_MATERIAL_KEYS = ("youngs_modulus", "poisson_ratio", "restitution", "rigid")
PARTICLE_SOURCES = ("generated", "explicit")
PACKING_METHODS = ("rain",)
COUPLING_MODES = ("unresolved", "resolved")
VOID_FRACTION_METHODS = ("divided", "kernel", "exact")
LEAVE_ACTIONS = ("stop", "remove", "ignore")
CSV_REQUIRED_COLUMNS = ("x", "y", "z", "diameter")
CSV_OPTIONAL_COLUMNS = ("vx", "vy", "vz", "wx", "wy", "wz", "shape")
_NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
_REQUIRED = object()
#: Largest gravity component, m/s^2 (the fluid case's bound, :class:`coupling.foam.case`).
GRAVITY_MAX = 100.0
#: Largest coordinate of the domain corners (and the water level), m.
COORD_MAX = 1e4
#: Smallest and largest body diameter, m.
DIAMETER_RANGE = (1e-6, 10.0)
#: Longest simulated time (``time.end``, ``run.checkpoint_interval``), s.
TIME_MAX = 1e6
#: Most output frames of a run, ``time.end / time.output_interval``.
MAX_FRAMES = 1_000_000
#: Deepest nesting of tables and arrays in a scene file (the schema itself needs 5: the top,
#: ``particles``, ``bodies``, a body, its ``position``).
MAX_DEPTH = 16
#: A cell size fits an extent when ``extent / cell_size`` is this close to a whole number.
CELL_FIT_TOL = 1e-6
#: Largest Courant number ``coupled.inlet_velocity * coupled.fluid_dt / coupled.cell_size``:
#: the coupled case's ``RunControl.max_co`` (:mod:`coupling.foam.case`), above which the
#: solver's adaptive step would cut its step below ``fluid_dt``.
INLET_COURANT_MAX = 0.5
#: Largest inlet velocity, m/s (the fluid case's bound).
INLET_VELOCITY_MAX = 100.0

Vec3 = tuple[float, float, float]


class SceneError(ValueError):
    """A scene file that cannot be used; the message says which file, key and value, and why."""


def shape_names() -> tuple[str, ...]:
    """Return the known particle shape names (:data:`dem.shape_table.SHAPE_NAMES`).

    That module holds only the paper's Table 2, so this imports neither Numba nor scipy.

    Returns
    -------
    tuple of str
        The shape names, in the DEM's order.
    """
    from dem.shape_table import SHAPE_NAMES

    return tuple(SHAPE_NAMES)


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True, slots=True)
class DomainConfig:
    """Axis-aligned simulation box.

    Attributes
    ----------
    lower, upper : tuple of 3 float
        Box corners, m; ``upper > lower`` on every axis.
    periodic_y : bool
        Periodic boundaries in y (slice scenes).
    """

    lower: Vec3
    upper: Vec3
    periodic_y: bool = False

    @property
    def extent(self) -> Vec3:
        """Box edge lengths ``upper - lower``, m, shape (3,)."""
        return tuple(u - lo for u, lo in zip(self.upper, self.lower, strict=True))


#: The keys of ``[material]``: the section is :class:`dem.material.ContactMaterial` itself,
#: whose fields, defaults, ranges and docs are written once, there.
MATERIAL_KEYS = tuple(f.name for f in fields(ContactMaterial))


@dataclass(frozen=True, slots=True)
class WallConfig:
    """A rigid wall: an infinite plane or a bounded rectangle (parallelogram).

    Attributes
    ----------
    name : str
        Unique name, ``[A-Za-z0-9_-]+``.
    kind : str
        ``"plane"`` or ``"rectangle"``.
    point, normal : tuple of 3 float or None
        Plane only: a point on it, m, and its unit normal (pointing into the particle side).
    origin, edge_u, edge_v : tuple of 3 float or None
        Rectangle only: one corner and its two edge vectors, m (nonzero, not parallel).
    friction : float
        Particle-wall friction coefficient, [0, 2].
    remove_at : float or None
        Simulated time at which the wall is removed (the gate), s; None = never.
    youngs_modulus : float or None
        The wall's own Young's modulus, Pa, [1e4, 1e12]; None = the particles'.
    poisson_ratio : float or None
        The wall's own Poisson ratio, (0, 0.5); None = the particles'.
    restitution : float or None
        Restitution of a particle-wall impact, (0, 1]; None = ``material.restitution``.
    rigid : bool
        A rigid wall: E* = E / (1 - nu^2) of the particles alone; excludes
        ``youngs_modulus`` and ``poisson_ratio``.

    Without any of the last four keys a wall is a half-space of the particles' material
    (E* = E / (2 (1 - nu^2))), as before walls had a material; see :mod:`dem.walls` for the
    effective modulus and the mixing rule (the wall's value when given, else the particles').
    """

    name: str
    kind: str
    point: Vec3 | None = None
    normal: Vec3 | None = None
    origin: Vec3 | None = None
    edge_u: Vec3 | None = None
    edge_v: Vec3 | None = None
    friction: float = 0.5
    remove_at: float | None = None
    youngs_modulus: float | None = None
    poisson_ratio: float | None = None
    restitution: float | None = None
    rigid: bool = False

    @property
    def unit_normal(self) -> Vec3:
        """Unit normal, shape (3,): ``normal`` for a plane, ``edge_u x edge_v`` normalised."""
        if self.kind == "plane":
            return self.normal
        n = np.cross(self.edge_u, self.edge_v)
        return tuple(float(c) for c in n / np.linalg.norm(n))

    @property
    def corners(self) -> tuple[Vec3, ...]:
        """Rectangle corners, m, shape (4, 3) as tuples; empty for a plane."""
        if self.kind != "rectangle":
            return ()
        o, u, v = (np.asarray(a) for a in (self.origin, self.edge_u, self.edge_v))
        return tuple(tuple(float(c) for c in p) for p in (o, o + u, o + u + v, o + v))


@dataclass(frozen=True, slots=True)
class PackingConfig:
    """How the generated block is packed (random rain, set by set) and settled.

    Attributes
    ----------
    method : str
        ``"rain"``.
    region_lower, region_upper : tuple of 3 float
        The box the block fills, m; inside the domain.
    fill_height : float
        Height of the block above ``region_lower[2]``, m, (0, region height].
    n_sets : int
        Number of size-distribution sets to rain in, [0, 1e6]; 0 = chosen by the packer.
    settle_kinetic_energy : float
        Settling stops when the kinetic energy per mass falls below this, J/kg, [1e-12, 1e3].
    max_settle_time : float
        Upper bound on the settling time, s, (0, 1000].
    solid_fraction_guess : float
        Expected solid fraction of the packed block, [0.3, 0.74] (sizes the particle count).
    bed_height : float
        Height of a movable bed of the same particles over the whole domain floor, packed
        before the block, m, [0, domain height); 0 = a fixed floor (no bed).
    """

    region_lower: Vec3
    region_upper: Vec3
    fill_height: float
    method: str = "rain"
    n_sets: int = 0
    settle_kinetic_energy: float = 1e-6
    max_settle_time: float = 5.0
    solid_fraction_guess: float = 0.6
    bed_height: float = 0.0


@dataclass(frozen=True, slots=True)
class GeneratedParticles:
    """A block of particles generated from a size distribution and packed.

    Attributes
    ----------
    diameters : tuple of float
        Volume-equivalent diameters of the size classes, m, each in [1e-6, 10], strictly
        increasing, (K,).
    volume_fractions : tuple of float
        Solid-volume fraction of each class, each >= 0, summing to 1, (K,).
    shapes : tuple of str
        Shape names used, equal numbers of each in every class.
    spheres_per_clump : int
        Spheres per gravel clump template, [1, 64].
    seed : int
        Random seed, >= 0.
    packing : PackingConfig
        Packing region and settling.
    """

    source: ClassVar[str] = "generated"
    diameters: tuple[float, ...]
    volume_fractions: tuple[float, ...]
    packing: PackingConfig
    shapes: tuple[str, ...] = ("sphere",)
    spheres_per_clump: int = 8
    seed: int = 0

    @property
    def d_max(self) -> float:
        """Largest volume-equivalent diameter, m."""
        return max(self.diameters)


@dataclass(frozen=True, slots=True, eq=False)
class ExplicitParticles:
    """Particles given one by one (inline ``bodies`` or a CSV file).

    Arrays are read-only float64 numpy arrays; equality compares their values.

    Attributes
    ----------
    position : numpy.ndarray
        Body centres, m, shape (N, 3).
    velocity : numpy.ndarray
        Initial velocities, m/s, shape (N, 3).
    angular_velocity : numpy.ndarray
        Initial angular velocities (world frame), rad/s, shape (N, 3).
    diameter : numpy.ndarray
        Volume-equivalent diameters, m, shape (N,).
    shape : tuple of str
        Shape name of each body, length N.
    overlap_tolerance : float
        Allowed initial overlap as a fraction of the smaller diameter, [0, 0.5].
    spheres_per_clump : int
        Spheres per gravel clump template, [1, 64].
    source_csv : pathlib.Path or None
        The CSV file the bodies came from (not compared).
    """

    source: ClassVar[str] = "explicit"
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    diameter: np.ndarray
    shape: tuple[str, ...]
    overlap_tolerance: float = 0.01
    spheres_per_clump: int = 8
    source_csv: Path | None = field(default=None, compare=False)

    @property
    def n_bodies(self) -> int:
        """Number of bodies N."""
        return int(self.diameter.shape[0])

    @property
    def d_max(self) -> float:
        """Largest volume-equivalent diameter, m."""
        return float(self.diameter.max())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ExplicitParticles):
            return NotImplemented
        return (
            self.shape == other.shape
            and self.overlap_tolerance == other.overlap_tolerance
            and self.spheres_per_clump == other.spheres_per_clump
            and all(
                np.array_equal(getattr(self, name), getattr(other, name))
                for name in ("position", "velocity", "angular_velocity", "diameter")
            )
        )

    __hash__ = None


@dataclass(frozen=True, slots=True)
class TimeConfig:
    """Simulated time span and DEM time step.

    Attributes
    ----------
    end : float
        End time, s, (0, 1e6].
    output_interval : float
        Time between outputs, s, (0, end], at least end / 1e6 (:data:`MAX_FRAMES`).
    dt : float or None
        DEM time step, s, [1e-12, 1]; None = "auto" (Rayleigh and Hertz criteria).
    rayleigh_fraction : float
        Safety fraction of the Rayleigh time, [0.01, 0.5].
    steps_per_contact : int
        Minimum steps per Hertz contact duration, [5, 10000].
    impact_velocity : float
        Impact speed for the Hertz contact time, m/s, [0, 1000]; 0 = from gravity and domain
        height.
    allow_unsafe_dt : bool
        Accept an explicit ``dt`` above the safe step.
    until_rest : bool
        Stop before ``end`` once every body has been at rest (:mod:`dem.rest`) for
        ``rest_hold`` seconds after the gate's removal; ``end`` is then the longest the run
        may take.
    rest_hold : float
        Seconds the deposit must stay at rest, s, [output_interval, end].
    """

    end: float
    output_interval: float
    dt: float | None = None
    rayleigh_fraction: float = 0.2
    steps_per_contact: int = 20
    impact_velocity: float = 0.0
    allow_unsafe_dt: bool = False
    until_rest: bool = False
    rest_hold: float = 0.5


@dataclass(frozen=True, slots=True)
class NeighbourConfig:
    """Verlet list settings.

    Attributes
    ----------
    skin : float
        Skin as a fraction of the largest sphere diameter, [0.01, 1].
    sort_every : int
        Neighbour-list rebuilds between spatial sorts, >= 1.
    """

    skin: float = 0.1
    sort_every: int = 20


@dataclass(frozen=True, slots=True)
class FluidProperties:
    """Water and air properties and the particle-fluid force models.

    Attributes
    ----------
    density, viscosity : float
        Water density, kg/m^3, [0.01, 2e4], and dynamic viscosity, Pa s, [1e-6, 1000].
    water_level : float
        Free-surface height, m, [-1e4, the domain top].
    air_density, air_viscosity : float
        Air density, kg/m^3, [0.01, 2e4], and dynamic viscosity, Pa s, [1e-6, 1000].
    drag_law : str
        One of :data:`DRAG_LAWS`.
    added_mass : float
        Added-mass coefficient, [0, 1]; 0 = off.
    """

    water_level: float
    density: float = 1000.0
    viscosity: float = 8.9e-4
    air_density: float = 1.2
    air_viscosity: float = 1.8e-5
    drag_law: str = "di_felice"
    added_mass: float = 0.5


@dataclass(frozen=True, slots=True)
class CoupledConfig:
    """CFD-DEM coupling settings (only for ``fluid = "coupled"``).

    Attributes
    ----------
    cell_size : float
        Fluid mesh cell edge, m, > 0, not above the smallest domain extent, dividing every
        extent into whole cells (the memory of the mesh is checked when a run is set up:
        :mod:`coupling.scene.budget`).
    kernel_width : float
        Smoothing kernel width for ``void_fraction = "kernel"``, m, (0, the largest domain
        extent]; default 3 d_max.
    mode : str
        ``"unresolved"`` or ``"resolved"``.
    fluid_dt : float
        Fluid time step, s, [1e-7, 1].
    fluid_steps_per_macro : int
        Fluid steps per coupling (macro) step, [1, 10000].
    free_surface : bool
        Transport the VOF free surface (off for fully submerged scenes).
    void_fraction : str
        ``"divided"``, ``"kernel"`` or ``"exact"``.
    eps_min : float
        Floor on the fluid volume fraction, [0.05, 0.9].
    concurrent : bool
        Pipeline the fluid and the DEM (unresolved mode only): the particle fields of t_n
        go out as soon as the DEM reaches t_n, before it reads the fluid's fields of t_n, so
        the two advance at once; the fluid sees the particles one macro step late and Ksl
        (the drag coefficients) two.
    n_procs : int
        MPI ranks for the fluid, [1, 4096]: > 1 decomposes the case (``decomposePar``, the
        ``simple`` split of :func:`coupling.foam.scene.decomposition_split`, refused before
        the run when the cells cannot be split so) and runs demInterFoam under ``mpirun``,
        each rank exchanging the fields of its own cells (docs/coupled_mpi.md).
    inlet_velocity : float or None
        None (default): the fluid's channel ends (x = domain.lower[0] and domain.upper[0])
        are walls. A number: the mean velocity, m/s, along +x, of a velocity inlet at
        x = domain.lower[0] (water below ``fluid_properties.water_level``, air above, with
        ``free_surface``), with a pressure outlet at x = domain.upper[0]; in
        (0, min(100, run.max_speed)], its Courant number ``inlet_velocity * fluid_dt /
        cell_size`` at most :data:`INLET_COURANT_MAX`, and with ``free_surface`` the water
        level above ``domain.lower[2]``. The DEM walls are independent of it.
    """

    cell_size: float
    kernel_width: float
    mode: str = "unresolved"
    fluid_dt: float = 5e-4
    fluid_steps_per_macro: int = 1
    free_surface: bool = True
    void_fraction: str = "divided"
    eps_min: float = 0.3
    concurrent: bool = False
    n_procs: int = 1
    inlet_velocity: float | None = None


@dataclass(frozen=True, slots=True)
class RunConfig:
    """Run control.

    Attributes
    ----------
    checkpoint_interval : float
        Simulated time between checkpoints, s, [0, 1e6]; 0 = off.
    stop_on_leave : str
        What a particle leaving the domain does: ``"stop"``, ``"remove"`` or ``"ignore"``.
    max_speed : float
        A particle faster than this is a fault, m/s, [1e-3, 1e4].
    """

    checkpoint_interval: float = 0.0
    stop_on_leave: str = "stop"
    max_speed: float = 50.0


@dataclass(frozen=True, slots=True)
class Scene:
    """A complete, checked scene.

    Attributes
    ----------
    name : str
        ``[A-Za-z0-9_-]{1,64}``.
    description : str
        Free text.
    fluid : str
        ``"none"``, ``"quiescent"`` or ``"coupled"``.
    gravity : tuple of 3 float
        Gravitational acceleration, m/s^2.
    domain, material, walls, particles, time, neighbours, fluid_properties, coupled, run
        The sections; ``walls`` is a tuple of :class:`WallConfig`, ``particles`` is
        :class:`GeneratedParticles` or :class:`ExplicitParticles` (``particles.source`` tells),
        ``coupled`` is None unless ``fluid == "coupled"``; ``material`` is the DEM's
        :class:`dem.material.ContactMaterial`.
    source_path : pathlib.Path or None
        Absolute path of the scene file (not compared).
    """

    name: str
    description: str
    fluid: str
    gravity: Vec3
    domain: DomainConfig
    material: ContactMaterial
    walls: tuple[WallConfig, ...]
    particles: GeneratedParticles | ExplicitParticles
    time: TimeConfig
    neighbours: NeighbourConfig
    fluid_properties: FluidProperties
    coupled: CoupledConfig | None
    run: RunConfig
    source_path: Path | None = field(default=None, compare=False)


# --------------------------------------------------------------------------- reading helpers


def _short(value: object, limit: int = 80) -> str:
    """``repr`` of a value, cut to ``limit`` characters for messages."""
    try:
        text = repr(value)
    except RecursionError:
        text = f"<{type(value).__name__} nested too deeply to show>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _num(x: float) -> str:
    """A number for messages: 6 significant digits."""
    return f"{x:.6g}"


def _vec_text(v) -> str:
    """A vector for messages."""
    return "[" + ", ".join(_num(float(c)) for c in v) + "]"


def _range_text(lo, hi, lo_open: bool, hi_open: bool) -> str:
    """Describe an allowed interval, e.g. ``in (0, 0.5)`` or ``>= 0``."""
    if lo is not None and hi is not None:
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        return f"in {left}{_num(lo)}, {_num(hi)}{right}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    return f"{'<' if hi_open else '<='} {_num(hi)}"


def _is_number(value: object) -> bool:
    """True for int or float, never bool."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_finite_number(value: object) -> bool:
    """True for an int or float (not bool) that is a finite double."""
    if not _is_number(value):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the double range
        return False


class _Table:
    """One TOML table being read: knows its file and key path, and builds the error messages.

    Parameters
    ----------
    file : str
        Scene file name for messages.
    path : str
        Dotted key path of this table ("" at the top).
    data : Mapping
        The parsed table.
    """

    def __init__(self, file: str, path: str, data: Mapping):
        self.file = file
        self.path = path
        self.data = data

    def key_path(self, key: str) -> str:
        """Dotted path of ``key`` in this table."""
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, value: object, problem: str) -> SceneError:
        """A SceneError for ``key = value`` with the problem text."""
        return SceneError(f"{self.file}: {self.key_path(key)} = {_short(value)}: {problem}")

    def expect_keys(self, allowed, context: str = "") -> None:
        """Raise for the first key not in ``allowed``, with a did-you-mean suggestion."""
        allowed = tuple(allowed)
        for key, value in self.data.items():
            if key in allowed:
                continue
            close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}? " if close else ""
            where = f"[{self.path}]" if self.path else "the top level"
            raise SceneError(
                f"{self.file}: unknown key {self.key_path(key)} = {_short(value)}; {hint}"
                f"allowed keys at {where}{context}: {', '.join(allowed)}"
            )

    def _raw(self, key: str, default: object, expected: str) -> object:
        """The raw value, the default, or a missing-key error naming the expected type."""
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise SceneError(
                f"{self.file}: required key {self.key_path(key)} is missing (expected {expected})"
            )
        return default

    def has(self, key: str) -> bool:
        """Whether ``key`` was given."""
        return key in self.data

    def number(
        self,
        key: str,
        default: object = _REQUIRED,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        """A finite float (ints accepted, bools not) inside the given interval."""
        rng = _range_text(lo, hi, lo_open, hi_open) if (lo is not None or hi is not None) else ""
        expected = f"a number {rng}".strip()
        value = self._raw(key, default, expected)
        return self.check_float(key, value, lo, hi, lo_open, hi_open)

    def check_float(self, key, value, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
        """Check that ``value`` (of ``key``) is a finite number in the interval; return it."""
        rng = _range_text(lo, hi, lo_open, hi_open) if (lo is not None or hi is not None) else ""
        if not _is_number(value):
            raise self.error(key, value, f"must be a number {rng}".rstrip())
        if not _is_finite_number(value):
            raise self.error(key, value, f"must be a finite number {rng}".rstrip())
        x = float(value)
        too_low = lo is not None and (x < lo or (lo_open and x == lo))
        too_high = hi is not None and (x > hi or (hi_open and x == hi))
        if too_low or too_high:
            raise self.error(key, value, f"out of range: must be {rng}")
        return x

    def integer(self, key: str, default: object = _REQUIRED, lo=None, hi=None) -> int:
        """An int (not bool, not float) inside ``[lo, hi]``."""
        rng = _range_text(lo, hi, False, False) if (lo is not None or hi is not None) else ""
        value = self._raw(key, default, f"an integer {rng}".strip())
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.error(key, value, f"must be an integer {rng}".rstrip())
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(key, value, f"out of range: must be {rng}")
        return value

    def flag(self, key: str, default: object = _REQUIRED) -> bool:
        """A TOML boolean."""
        value = self._raw(key, default, "true or false")
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def text(self, key: str, default: object = _REQUIRED, pattern: re.Pattern | None = None) -> str:
        """A string, optionally matching ``pattern``."""
        what = f"a string matching {pattern.pattern}" if pattern else "a string"
        value = self._raw(key, default, what)
        if not isinstance(value, str) or (pattern is not None and not pattern.fullmatch(value)):
            raise self.error(key, value, f"must be {what}")
        return value

    def choice(self, key: str, choices, default: object = _REQUIRED) -> str:
        """One of ``choices`` (strings), with a did-you-mean for near misses."""
        choices = tuple(choices)
        listed = ", ".join(repr(c) for c in choices)
        value = self._raw(key, default, f"one of {listed}")
        return self.check_choice(key, value, choices)

    def check_choice(self, key: str, value: object, choices) -> str:
        """Check that ``value`` is one of ``choices``; return it."""
        choices = tuple(choices)
        if isinstance(value, str) and value in choices:
            return value
        listed = ", ".join(repr(c) for c in choices)
        close = (
            difflib.get_close_matches(value, choices, n=1, cutoff=0.6)
            if isinstance(value, str)
            else []
        )
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise self.error(key, value, f"must be one of {listed}{hint}")

    def vec(self, key: str, default: object = _REQUIRED, bound: float | None = None) -> Vec3:
        """A list of 3 finite numbers (each in ``[-bound, bound]`` when given), as floats."""
        value = self._raw(key, default, "a list of 3 numbers")
        return self.check_vec(key, value, bound)

    def check_vec(self, key: str, value: object, bound: float | None = None) -> Vec3:
        """Check that ``value`` is a list of 3 finite numbers (each within +-``bound`` when
        given); return it as floats."""
        if (
            not isinstance(value, list | tuple)
            or len(value) != 3
            or not all(_is_finite_number(c) for c in value)
        ):
            raise self.error(key, value, "must be a list of 3 finite numbers [x, y, z]")
        out = tuple(float(c) for c in value)
        for axis, c in enumerate(out):
            if bound is not None and abs(c) > bound:
                raise self.error(
                    key,
                    value,
                    f"out of range: each component must be in [{_num(-bound)}, {_num(bound)}] "
                    f"({'xyz'[axis]}: {_num(c)})",
                )
        return out

    def array(self, key: str, default: object = _REQUIRED, what: str = "a list") -> list:
        """A non-empty TOML array."""
        value = self._raw(key, default, what)
        if not isinstance(value, list) or not value:
            raise self.error(key, value, f"must be {what} (non-empty)")
        return value

    def sub(self, key: str, required: bool = False) -> _Table:
        """The sub-table ``key`` (an empty one when it is absent and not required)."""
        value = self._raw(key, _REQUIRED if required else {}, "a table")
        if not isinstance(value, Mapping):
            raise self.error(key, value, f"must be a table [{self.key_path(key)}]")
        return _Table(self.file, self.key_path(key), value)

    def item(self, key: str, index: int, value: object) -> _Table:
        """Element ``index`` of the array of tables ``key``."""
        path = f"{self.key_path(key)}[{index}]"
        if not isinstance(value, Mapping):
            raise SceneError(f"{self.file}: {path} = {_short(value)}: must be a table")
        return _Table(self.file, path, value)


# --------------------------------------------------------------------------- sections


def _read_domain(top: _Table) -> DomainConfig:
    t = top.sub("domain", required=True)
    t.expect_keys(("lower", "upper", "periodic_y"))
    lower, upper = t.vec("lower", bound=COORD_MAX), t.vec("upper", bound=COORD_MAX)
    periodic_y = t.flag("periodic_y", False)
    for axis, lo, up in zip("xyz", lower, upper, strict=True):
        if not up > lo:
            raise t.error(
                "upper",
                list(upper),
                f"must be > domain.lower = {_vec_text(lower)} on every axis "
                f"({axis}: {_num(up)} <= {_num(lo)})",
            )
    return DomainConfig(lower=lower, upper=upper, periodic_y=periodic_y)


def _read_material(top: _Table) -> ContactMaterial:
    t = top.sub("material")
    t.expect_keys(MATERIAL_KEYS)
    d = ContactMaterial()  # the defaults
    friction = t.number("friction", d.friction, 0.0, 2.0)
    return ContactMaterial(
        density=t.number("density", d.density, 10.0, 20000.0),
        youngs_modulus=t.number("youngs_modulus", d.youngs_modulus, 1e4, 1e12),
        poisson_ratio=t.number(
            "poisson_ratio", d.poisson_ratio, 0.0, 0.5, lo_open=True, hi_open=True
        ),
        restitution=t.number("restitution", d.restitution, 0.0, 1.0, lo_open=True),
        friction=friction,
        wall_friction=t.number("wall_friction", friction, 0.0, 2.0),
        rolling_friction=t.number("rolling_friction", d.rolling_friction, 0.0, 1.0),
        damping_mapping=t.choice("damping_mapping", DAMPING_MAPPINGS, d.damping_mapping),
    )


def _unit_or_normalised(t: _Table, key: str, v: Vec3) -> Vec3:
    """Normalise a nonzero vector (kept as is when already of unit length to 1e-14)."""
    norm = math.hypot(*v)  # no overflow or underflow of the squares
    if norm == 0.0:
        raise t.error(key, list(v), "must be a nonzero vector")
    if abs(norm - 1.0) <= 1e-14:
        return v
    return tuple(c / norm for c in v)


def _inside_box(points, lower, upper, tol: float) -> tuple[int, int] | None:
    """First (point index, axis) outside the closed box [lower, upper] +- tol, or None."""
    for i, p in enumerate(points):
        for axis in range(3):
            if p[axis] < lower[axis] - tol or p[axis] > upper[axis] + tol:
                return i, axis
    return None


def _domain_tol(domain: DomainConfig) -> float:
    """Geometric tolerance for inside-the-domain checks: 1e-9 of the box diagonal, m."""
    return 1e-9 * math.sqrt(sum(e * e for e in domain.extent))


def _read_wall_material(t: _Table) -> dict:
    """The wall's own material keys (each optional; absent = the particles' value)."""
    rigid = t.flag("rigid", False)
    if rigid:
        for key in ("youngs_modulus", "poisson_ratio"):
            if t.has(key):
                raise t.error(
                    key,
                    t.data[key],
                    "must not be given with rigid = true (a rigid wall has no elastic "
                    "constants): drop one of the two",
                )
    ranges = {
        "youngs_modulus": {"lo": 1e4, "hi": 1e12},
        "poisson_ratio": {"lo": 0.0, "hi": 0.5, "lo_open": True, "hi_open": True},
        "restitution": {"lo": 0.0, "hi": 1.0, "lo_open": True},
    }
    own = {key: t.number(key, None, **r) if t.has(key) else None for key, r in ranges.items()}
    return own | {"rigid": rigid}


def _read_wall(t: _Table, material: ContactMaterial, domain: DomainConfig) -> WallConfig:
    kind = t.choice("kind", WALL_KINDS)
    common = ("name", "kind", "friction", "remove_at") + WALL_MATERIAL_KEYS
    specific = ("point", "normal") if kind == "plane" else ("origin", "edge_u", "edge_v")
    t.expect_keys(common + specific, context=f" of a {kind} wall")
    name = t.text("name", pattern=_NAME_PATTERN)
    friction = t.number("friction", material.wall_friction, 0.0, 2.0)
    remove_at = t.number("remove_at", None, 0.0) if t.has("remove_at") else None
    own = _read_wall_material(t)
    tol = _domain_tol(domain)
    axis_names = "xyz"
    if kind == "plane":
        point = t.vec("point")
        normal = _unit_or_normalised(t, "normal", t.vec("normal"))
        bad = _inside_box([point], domain.lower, domain.upper, tol)
        if bad is not None:
            raise t.error(
                "point",
                list(point),
                f"lies outside the domain [{_vec_text(domain.lower)}, "
                f"{_vec_text(domain.upper)}] along {axis_names[bad[1]]}",
            )
        return WallConfig(
            name, kind, point=point, normal=normal, friction=friction, remove_at=remove_at, **own
        )
    origin, edge_u, edge_v = t.vec("origin"), t.vec("edge_u"), t.vec("edge_v")
    for key, edge in (("edge_u", edge_u), ("edge_v", edge_v)):
        if not any(edge):
            raise t.error(key, list(edge), "must be a nonzero vector")
    u, v = np.asarray(edge_u), np.asarray(edge_v)
    if np.linalg.norm(np.cross(u, v)) <= 1e-9 * np.linalg.norm(u) * np.linalg.norm(v):
        raise t.error("edge_v", list(edge_v), f"must not be parallel to edge_u = {_vec_text(u)}")
    wall = WallConfig(
        name,
        kind,
        origin=origin,
        edge_u=edge_u,
        edge_v=edge_v,
        friction=friction,
        remove_at=remove_at,
        **own,
    )
    bad = _inside_box(wall.corners, domain.lower, domain.upper, tol)
    if bad is not None:
        corner = wall.corners[bad[0]]
        raise t.error(
            "origin",
            list(origin),
            f"rectangle corner {_vec_text(corner)} lies outside the domain "
            f"[{_vec_text(domain.lower)}, {_vec_text(domain.upper)}] along {axis_names[bad[1]]}",
        )
    return wall


def _read_walls(top: _Table, material: ContactMaterial, domain: DomainConfig):
    if not top.has("walls"):
        return ()
    items = top.data["walls"]
    if not isinstance(items, list):
        raise top.error("walls", items, "must be an array of tables [[walls]]")
    walls, seen = [], {}
    for index, raw in enumerate(items):
        t = top.item("walls", index, raw)
        wall = _read_wall(t, material, domain)
        if wall.name in seen:
            raise t.error("name", wall.name, f"duplicate wall name (also walls[{seen[wall.name]}])")
        seen[wall.name] = index
        walls.append(wall)
    return tuple(walls)


def _read_shape_list(t: _Table, key: str, known) -> tuple[str, ...]:
    shapes = t.array(key, ["sphere"], "a list of shape names")
    for i, name in enumerate(shapes):
        t.check_choice(f"{key}[{i}]", name, known)
    if len(set(shapes)) != len(shapes):
        raise t.error(key, shapes, "must not repeat a shape name")
    return tuple(shapes)


def _read_packing(t: _Table, domain: DomainConfig) -> PackingConfig:
    t.expect_keys(PackingConfig.__slots__)
    method = t.choice("method", PACKING_METHODS, "rain")
    lower, upper = t.vec("region_lower"), t.vec("region_upper")
    for axis, lo, up in zip("xyz", lower, upper, strict=True):
        if not up > lo:
            raise t.error(
                "region_upper",
                list(upper),
                f"must be > region_lower = {_vec_text(lower)} on every axis "
                f"({axis}: {_num(up)} <= {_num(lo)})",
            )
    tol = _domain_tol(domain)
    for key, corner in (("region_lower", lower), ("region_upper", upper)):
        bad = _inside_box([corner], domain.lower, domain.upper, tol)
        if bad is not None:
            raise t.error(
                key,
                list(corner),
                f"the packing region must lie inside the domain [{_vec_text(domain.lower)}, "
                f"{_vec_text(domain.upper)}] (outside along {'xyz'[bad[1]]})",
            )
    height = upper[2] - lower[2]
    fill_height = t.number("fill_height", height, 0.0, lo_open=True)
    if fill_height > height * (1.0 + 1e-12):
        raise t.error(
            "fill_height",
            fill_height,
            f"out of range: must be in (0, {_num(height)}] (the packing region's height)",
        )
    domain_height = domain.upper[2] - domain.lower[2]
    bed_height = t.number("bed_height", 0.0, 0.0, domain_height, hi_open=True)
    bed_top = domain.lower[2] + bed_height
    if bed_height > 0.0 and lower[2] < bed_top - tol:
        raise t.error(
            "region_lower",
            list(lower),
            f"with bed_height = {_num(bed_height)} the block stands on the bed: region_lower[2] "
            f"must be >= {_num(bed_top)} (the bed's top)",
        )
    return PackingConfig(
        region_lower=lower,
        region_upper=upper,
        fill_height=fill_height,
        method=method,
        n_sets=t.integer("n_sets", 0, 0, 1_000_000),
        settle_kinetic_energy=t.number("settle_kinetic_energy", 1e-6, 1e-12, 1e3),
        max_settle_time=t.number("max_settle_time", 5.0, 0.0, 1e3, lo_open=True),
        solid_fraction_guess=t.number("solid_fraction_guess", 0.6, 0.3, 0.74),
        bed_height=bed_height,
    )


def _read_generated(t: _Table, domain: DomainConfig) -> GeneratedParticles:
    t.expect_keys(
        (
            "source",
            "diameters",
            "volume_fractions",
            "shapes",
            "spheres_per_clump",
            "seed",
            "packing",
        ),
        context=' for source = "generated"',
    )
    raw_d = t.array("diameters", what="a list of diameters > 0, strictly increasing (m)")
    diameters = tuple(
        t.check_float(f"diameters[{i}]", d, *DIAMETER_RANGE) for i, d in enumerate(raw_d)
    )
    for i in range(1, len(diameters)):
        if not diameters[i] > diameters[i - 1]:
            raise t.error(
                "diameters",
                raw_d,
                f"must be strictly increasing (diameters[{i}] = {_num(diameters[i])} <= "
                f"diameters[{i - 1}] = {_num(diameters[i - 1])})",
            )
    raw_f = t.array("volume_fractions", what=f"a list of {len(diameters)} fractions >= 0")
    if len(raw_f) != len(diameters):
        raise t.error(
            "volume_fractions",
            raw_f,
            f"must have one entry per diameter ({len(diameters)}), got {len(raw_f)}",
        )
    fractions = tuple(
        t.check_float(f"volume_fractions[{i}]", f, 0.0, 1.0) for i, f in enumerate(raw_f)
    )
    total = math.fsum(fractions)
    if abs(total - 1.0) > 1e-6:
        raise t.error("volume_fractions", raw_f, f"must sum to 1 (to 1e-6), sum = {total:.9g}")
    packing_table = t.sub("packing", required=True)
    return GeneratedParticles(
        diameters=diameters,
        volume_fractions=fractions,
        packing=_read_packing(packing_table, domain),
        shapes=_read_shape_list(t, "shapes", shape_names()),
        spheres_per_clump=t.integer("spheres_per_clump", 8, 1, 64),
        seed=t.integer("seed", 0, 0),
    )


def _safe_scene_file(scene_file: Path, t: _Table, key: str) -> Path:
    """Resolve a scene-relative file path; it must stay inside the scene's folder and exist."""
    value = t.text(key)
    folder = scene_file.absolute().parent.resolve()
    if not value or "\0" in value:
        raise t.error(key, value, "must be a file name relative to the scene's folder")
    if Path(value).is_absolute() or Path(value).drive:
        raise t.error(key, value, f"must be relative to the scene's folder {folder}, not absolute")
    target = (folder / value).resolve()
    if not target.is_relative_to(folder):
        raise t.error(
            key,
            value,
            f"resolves to {target}, outside the scene's folder {folder} (no '..' or symlink "
            "may leave it)",
        )
    if not target.is_file():
        raise t.error(key, value, f"no such file: {target}")
    return target


def _csv_column(t: _Table, key: str, path: Path, name: str, cells: list[str], lines) -> np.ndarray:
    """One numeric CSV column as float64, shape (N,); the first bad cell is named by line."""
    try:
        column = np.asarray(cells, dtype=np.float64)
    except ValueError:
        column = np.empty(len(cells))
        for i, text in enumerate(cells):
            try:
                column[i] = float(text)
            except ValueError:
                raise t.error(
                    key, path.name, f"line {lines[i]}: column {name} = {text!r} is not a number"
                ) from None
    bad = np.flatnonzero(~np.isfinite(column))
    if bad.size:
        i = int(bad[0])
        raise t.error(
            key, path.name, f"line {lines[i]}: column {name} = {cells[i]!r} is not a finite number"
        )
    return column


def _read_csv_records(t: _Table, key: str, path: Path):
    """Header (list of names) and the data rows with their line numbers of a body CSV."""
    allowed = CSV_REQUIRED_COLUMNS + CSV_OPTIONAL_COLUMNS
    header, rows, lines = None, [], []
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            for record in reader:
                if not "".join(record).strip():
                    continue
                if header is not None:
                    if len(record) != len(header):
                        raise t.error(
                            key,
                            path.name,
                            f"line {reader.line_num}: {len(record)} fields, the header has "
                            f"{len(header)}",
                        )
                    rows.append(record)
                    lines.append(reader.line_num)
                    continue
                header = [cell.strip() for cell in record]
                for name in header:
                    if name not in allowed:
                        close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
                        hint = f" (did you mean {close[0]!r}?)" if close else ""
                        raise t.error(
                            key,
                            path.name,
                            f"line {reader.line_num}: unknown column {name!r}{hint}; "
                            f"allowed: {', '.join(allowed)}",
                        )
                missing = [c for c in CSV_REQUIRED_COLUMNS if c not in header]
                if missing or len(set(header)) != len(header):
                    raise t.error(
                        key,
                        path.name,
                        f"line {reader.line_num}: header {','.join(header)} must name "
                        f"{', '.join(CSV_REQUIRED_COLUMNS)} once each (missing: "
                        f"{', '.join(missing) or 'none'})",
                    )
    except UnicodeDecodeError as exc:
        raise t.error(key, path.name, f"not a UTF-8 text file ({exc})") from None
    except csv.Error as exc:
        raise t.error(key, path.name, f"malformed CSV: {exc}") from None
    except OSError as exc:
        raise t.error(key, path.name, f"cannot read: {exc.strerror or exc}") from None
    if not rows:
        raise t.error(key, path.name, "contains no bodies (a header and at least one row)")
    return header, rows, lines


def _read_bodies_csv(t: _Table, key: str, path: Path, known):
    """Bodies from a CSV file; returns (arrays dict, shapes, labels)."""
    header, rows, lines = _read_csv_records(t, key, path)
    n = len(rows)
    cols = {}
    for name in CSV_REQUIRED_COLUMNS + CSV_OPTIONAL_COLUMNS[:-1]:
        if name in header:
            index = header.index(name)
            cols[name] = _csv_column(t, key, path, name, [r[index] for r in rows], lines)
        else:
            cols[name] = np.zeros(n)
    lo, hi = DIAMETER_RANGE
    bad = np.flatnonzero(~((cols["diameter"] >= lo) & (cols["diameter"] <= hi)))
    if bad.size:
        i = int(bad[0])
        raise t.error(
            key,
            path.name,
            f"line {lines[i]}: diameter = {_num(cols['diameter'][i])} must be in "
            f"[{_num(lo)}, {_num(hi)}] m",
        )
    if "shape" in header:
        index = header.index("shape")
        shapes = tuple(r[index].strip() or "sphere" for r in rows)
        for i in np.flatnonzero([name not in known for name in shapes]):
            raise t.error(
                key,
                path.name,
                f"line {lines[i]}: shape = {shapes[i]!r} must be one of "
                f"{', '.join(repr(k) for k in known)}",
            )
    else:
        shapes = ("sphere",) * n
    arrays = {
        "position": np.column_stack([cols["x"], cols["y"], cols["z"]]),
        "velocity": np.column_stack([cols["vx"], cols["vy"], cols["vz"]]),
        "angular_velocity": np.column_stack([cols["wx"], cols["wy"], cols["wz"]]),
        "diameter": cols["diameter"],
    }
    return arrays, shapes, [f"body {i} (line {ln})" for i, ln in enumerate(lines)]


def _read_bodies_inline(t: _Table, known):
    """Bodies from the inline ``bodies`` array of tables."""
    items = t.array("bodies", what="an array of body tables")
    n = len(items)
    pos, vel, omega, diam, shapes = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), [], []
    zero = [0.0, 0.0, 0.0]
    for i, raw in enumerate(items):
        b = t.item("bodies", i, raw)
        b.expect_keys(("position", "velocity", "angular_velocity", "diameter", "shape"))
        pos[i] = b.vec("position")
        vel[i] = b.vec("velocity", zero)
        omega[i] = b.vec("angular_velocity", zero)
        diam.append(b.number("diameter", lo=DIAMETER_RANGE[0], hi=DIAMETER_RANGE[1]))
        shapes.append(b.choice("shape", known, "sphere"))
    arrays = {
        "position": pos,
        "velocity": vel,
        "angular_velocity": omega,
        "diameter": np.asarray(diam, dtype=float),
    }
    return arrays, tuple(shapes), [f"body {i}" for i in range(n)]


def _check_bodies_in_domain(t: _Table, locate, arrays, labels, domain: DomainConfig) -> None:
    """Each body's centre +- d/2 inside the domain (only the centre along a periodic axis)."""
    pos, radius = arrays["position"], 0.5 * arrays["diameter"]
    tol = _domain_tol(domain)
    for axis in range(3):
        lower, upper = domain.lower[axis], domain.upper[axis]
        r = np.zeros_like(radius) if (axis == 1 and domain.periodic_y) else radius
        outside = (pos[:, axis] - r < lower - tol) | (pos[:, axis] + r > upper + tol)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            what = "centre" if r is not radius else "centre +- d/2"
            raise t.error(
                *locate(i),
                f"{labels[i]} at {_vec_text(pos[i])} with diameter {_num(2 * radius[i])}: its "
                f"{what} leaves the domain [{_num(lower)}, {_num(upper)}] along "
                f"{'xyz'[axis]} (bodies outside: {int(outside.sum())})",
            )


def _check_overlaps(t: _Table, locate, arrays, labels, tolerance, domain) -> None:
    """Pairs of volume-equivalent spheres overlapping by more than the tolerance."""
    diam = arrays["diameter"]
    if diam.shape[0] < 2:
        return
    from scipy.spatial import cKDTree

    data = arrays["position"] - np.asarray(domain.lower)
    boxsize = None
    width = domain.extent[1]
    if domain.periodic_y:
        data = data.copy()
        y = np.mod(data[:, 1], width)
        y[y >= width] = 0.0
        data[:, 1] = y
        boxsize = [0.0, width, 0.0]
    tree = cKDTree(data, boxsize=boxsize)
    pairs = tree.query_pairs(r=float(diam.max()), output_type="ndarray")
    if pairs.shape[0] == 0:
        return
    i, j = pairs[:, 0], pairs[:, 1]
    delta = data[i] - data[j]
    if domain.periodic_y:
        delta[:, 1] -= width * np.round(delta[:, 1] / width)
    overlap = 0.5 * (diam[i] + diam[j]) - np.linalg.norm(delta, axis=1)
    relative = overlap / np.minimum(diam[i], diam[j])
    bad = relative > tolerance
    if bad.any():
        k = int(np.argmax(relative))
        a, b = sorted((int(i[k]), int(j[k])))
        raise t.error(
            *locate(a),
            f"{labels[a]} and {labels[b]} overlap by {_num(overlap[k])} m = "
            f"{_num(relative[k])} of the smaller diameter {_num(min(diam[a], diam[b]))} m, more "
            f"than overlap_tolerance = {_num(tolerance)} (pairs too close: {int(bad.sum())})",
        )


def _check_speeds(t: _Table, locate, arrays, labels, max_speed: float) -> None:
    """No body may start faster than ``run.max_speed`` (translation, or its surface's spin)."""
    with np.errstate(over="ignore"):
        v = arrays["velocity"]
        w = arrays["angular_velocity"]
        speed = np.hypot(np.hypot(v[:, 0], v[:, 1]), v[:, 2])
        spin = 0.5 * arrays["diameter"] * np.hypot(np.hypot(w[:, 0], w[:, 1]), w[:, 2])
    checks = (
        (speed, "velocity", "moves at"),
        (spin, "angular_velocity", "spins at (its surface: |w| d / 2)"),
    )
    for value, name, what in checks:
        bad = np.flatnonzero(~(value <= max_speed))
        if bad.size:
            i = int(bad[0])
            raise t.error(
                *locate(i, name),
                f"{labels[i]} {what} {_num(value[i])} m/s, faster than run.max_speed = "
                f"{_num(max_speed)} m/s: it would be a fault at the first step (bodies too "
                f"fast: {bad.size})",
            )


def _read_explicit(
    t: _Table, domain: DomainConfig, scene_file: Path, max_speed: float
) -> ExplicitParticles:
    t.expect_keys(
        ("source", "csv", "bodies", "overlap_tolerance", "spheres_per_clump"),
        context=' for source = "explicit"',
    )
    if t.has("csv") == t.has("bodies"):
        raise SceneError(
            f"{t.file}: {t.path}: give exactly one of particles.csv or particles.bodies "
            f"(got {'both' if t.has('csv') else 'neither'})"
        )
    tolerance = t.number("overlap_tolerance", 0.01, 0.0, 0.5)
    known = shape_names()
    csv_path = None
    if t.has("csv"):
        csv_path = _safe_scene_file(scene_file, t, "csv")
        arrays, shapes, labels = _read_bodies_csv(t, "csv", csv_path, known)

        def locate(i: int, name: str = "position") -> tuple[str, object]:
            return "csv", t.data["csv"]
    else:
        arrays, shapes, labels = _read_bodies_inline(t, known)

        def locate(i: int, name: str = "position") -> tuple[str, object]:
            return f"bodies[{i}].{name}", t.data["bodies"][i].get(name, [0.0, 0.0, 0.0])

    _check_bodies_in_domain(t, locate, arrays, labels, domain)
    _check_speeds(t, locate, arrays, labels, max_speed)
    _check_overlaps(t, locate, arrays, labels, tolerance, domain)
    for array in arrays.values():
        array.setflags(write=False)
    return ExplicitParticles(
        shape=shapes,
        overlap_tolerance=tolerance,
        spheres_per_clump=t.integer("spheres_per_clump", 8, 1, 64),
        source_csv=csv_path,
        **arrays,
    )


def _read_particles(top: _Table, domain: DomainConfig, scene_file: Path, max_speed: float):
    t = top.sub("particles", required=True)
    source = t.choice("source", PARTICLE_SOURCES)
    if source == "generated":
        return _read_generated(t, domain)
    return _read_explicit(t, domain, scene_file, max_speed)


def _read_output_interval(t: _Table, end: float) -> float:
    """``time.output_interval`` in (0, end], with at most :data:`MAX_FRAMES` frames."""
    interval = t.number("output_interval", lo=0.0, hi=end, lo_open=True)
    if end / interval > MAX_FRAMES * (1.0 + 1e-9):
        raise t.error(
            "output_interval",
            t.data["output_interval"],
            f"out of range: time.end / output_interval = {_num(end / interval)} frames, more "
            f"than {MAX_FRAMES}; must be >= {_num(end / MAX_FRAMES)} s",
        )
    return interval


def _read_time(top: _Table) -> TimeConfig:
    t = top.sub("time", required=True)
    t.expect_keys(TimeConfig.__slots__)
    end = t.number("end", lo=0.0, hi=TIME_MAX, lo_open=True)
    dt_raw = t.data.get("dt", "auto")
    if dt_raw == "auto":
        dt = None
    elif _is_number(dt_raw):
        dt = t.number("dt", lo=1e-12, hi=1.0)
    else:
        raise t.error("dt", dt_raw, 'must be "auto" or a number > 0 (s)')
    return TimeConfig(
        end=end,
        output_interval=_read_output_interval(t, end),
        dt=dt,
        rayleigh_fraction=t.number("rayleigh_fraction", 0.2, 0.01, 0.5),
        steps_per_contact=t.integer("steps_per_contact", 20, 5, 10_000),
        impact_velocity=t.number("impact_velocity", 0.0, 0.0, 1e3),
        allow_unsafe_dt=t.flag("allow_unsafe_dt", False),
        until_rest=t.flag("until_rest", False),
        rest_hold=_read_rest_hold(t, end),
    )


def _read_rest_hold(t: _Table, end: float) -> float:
    """``time.rest_hold`` in [output_interval, end]: at least two frames at rest."""
    interval = t.number("output_interval", lo=0.0, hi=end, lo_open=True)
    default = min(max(0.5, interval), end)
    return t.number("rest_hold", default, interval, end)


def _read_neighbours(top: _Table) -> NeighbourConfig:
    t = top.sub("neighbours")
    t.expect_keys(NeighbourConfig.__slots__)
    return NeighbourConfig(
        skin=t.number("skin", 0.1, 0.01, 1.0), sort_every=t.integer("sort_every", 20, 1)
    )


def _read_fluid_properties(top: _Table, domain: DomainConfig) -> FluidProperties:
    t = top.sub("fluid_properties")
    t.expect_keys(FluidProperties.__slots__)
    top_z = domain.upper[2]
    water_level = t.number("water_level", top_z, -COORD_MAX)
    if water_level > top_z:
        raise t.error(
            "water_level",
            t.data["water_level"],
            f"out of range: must be <= the domain top domain.upper[2] = {_num(top_z)}",
        )
    return FluidProperties(
        water_level=water_level,
        density=t.number("density", 1000.0, 1e-2, 2e4),
        viscosity=t.number("viscosity", 8.9e-4, 1e-6, 1e3),
        air_density=t.number("air_density", 1.2, 1e-2, 2e4),
        air_viscosity=t.number("air_viscosity", 1.8e-5, 1e-6, 1e3),
        drag_law=t.choice("drag_law", DRAG_LAWS, "di_felice"),
        added_mass=t.number("added_mass", 0.5, 0.0, 1.0),
    )


def _fits(extents, h: float) -> bool:
    """True when ``h`` (m) divides every extent (m) into whole cells (:data:`CELL_FIT_TOL`)."""
    return all(abs(e / h - round(e / h)) <= CELL_FIT_TOL for e in extents)


def nearest_fitting_cell_sizes(extents, h: float, search: int = 100_000):
    """The nearest cell sizes at or below and at or above ``h`` that divide every extent.

    Parameters
    ----------
    extents : sequence of float
        Domain extents, m.
    h : float
        Requested cell size, m, in (0, min(extents)].
    search : int
        Sizes ``min(extents) / n`` tried each way from ``h``.

    Returns
    -------
    (float or None, float or None)
        The largest fitting size <= ``h`` and the smallest >= ``h`` (m; ``h`` itself when it
        fits, see :data:`CELL_FIT_TOL`), None where the search finds none.
    """
    e_min = min(extents)
    n0 = e_min / h

    def first(counts):
        counts = counts[counts >= 1]
        if counts.size == 0:
            return None
        sizes = e_min / counts
        ok = np.ones(counts.size, dtype=bool)
        for e in extents:
            cells = e / sizes
            ok &= np.abs(cells - np.rint(cells)) <= CELL_FIT_TOL
        hits = np.flatnonzero(ok)
        return float(sizes[hits[0]]) if hits.size else None

    up = math.ceil(n0)
    smaller = first(np.arange(up, up + search, dtype=np.float64))
    down = math.floor(n0)
    larger = first(np.arange(down, max(down - search, 0), -1, dtype=np.float64))
    return smaller, larger


def _check_cell_fit(t: _Table, domain: DomainConfig, cell_size: float) -> None:
    """Refuse a cell size that does not divide every domain extent into whole cells."""
    extents = domain.extent
    if _fits(extents, cell_size):
        return
    smaller, larger = nearest_fitting_cell_sizes(extents, cell_size)
    counts = ", ".join(
        f"{axis} {_num(e)} m / {_num(cell_size)} = {e / cell_size:.6g}"
        for axis, e in zip("xyz", extents, strict=True)
    )
    if smaller is not None and larger is not None:
        hint = f"the nearest sizes that do are {smaller:.12g} and {larger:.12g} m"
    elif smaller is not None:
        hint = f"the nearest size that does is {smaller:.12g} m (no larger one does)"
    elif larger is not None:
        hint = f"the nearest size that does is {larger:.12g} m (none near it below does)"
    else:
        hint = "no size near it does: make the domain extents whole multiples of one cell size"
    raise t.error(
        "cell_size",
        t.data["cell_size"],
        f"must divide every domain extent into a whole number of cells ({counts}); {hint}",
    )


def _read_inlet(t: _Table, fluid_dt, cell_size, free_surface, water_level, domain, max_speed):
    """``coupled.inlet_velocity`` (m/s) checked against its range, the fluid step's Courant
    limit, ``run.max_speed`` and (with a free surface) the water level; None when absent."""
    if not t.has("inlet_velocity"):
        return None
    hi = min(INLET_VELOCITY_MAX, max_speed)
    u = t.number("inlet_velocity", lo=0.0, hi=hi, lo_open=True)
    value = t.data["inlet_velocity"]
    courant = u * fluid_dt / cell_size
    if courant > INLET_COURANT_MAX:
        raise t.error(
            "inlet_velocity",
            value,
            f"Courant number inlet_velocity * fluid_dt / cell_size = {_num(u)} * "
            f"{_num(fluid_dt)} / {_num(cell_size)} = {courant:.4g} exceeds the fluid solver's "
            f"limit {_num(INLET_COURANT_MAX)}: lower coupled.fluid_dt to at most "
            f"{INLET_COURANT_MAX * cell_size / u:.6g} s",
        )
    if free_surface and water_level <= domain.lower[2]:
        raise t.error(
            "inlet_velocity",
            value,
            f"needs water at the inlet: fluid_properties.water_level = {_num(water_level)} "
            f"must be above the floor domain.lower[2] = {_num(domain.lower[2])} (or set "
            "free_surface = false)",
        )
    return u


def _read_coupled(
    top: _Table,
    fluid: str,
    domain: DomainConfig,
    d_max: float,
    water_level: float = 0.0,
    max_speed: float = 50.0,
):
    if fluid != "coupled":
        if top.has("coupled"):
            raise top.error(
                "coupled", top.data["coupled"], f'given but fluid = {fluid!r}; needs "coupled"'
            )
        return None
    t = top.sub("coupled", required=True)
    t.expect_keys(CoupledConfig.__slots__)
    smallest = min(domain.extent)
    cell_size = t.number("cell_size", lo=0.0, lo_open=True)
    if cell_size > smallest:
        raise t.error(
            "cell_size",
            t.data["cell_size"],
            f"out of range: must be in (0, {_num(smallest)}] (the smallest domain extent)",
        )
    _check_cell_fit(t, domain, cell_size)
    mode = t.choice("mode", COUPLING_MODES, "unresolved")
    concurrent = t.flag("concurrent", False)
    if concurrent and mode == "resolved":
        raise t.error(
            "concurrent",
            True,
            'only with mode = "unresolved": resolved forcing needs the bodies\' velocity of '
            "the same step, which a pipelined fluid does not have",
        )
    fluid_dt = t.number("fluid_dt", 5e-4, 1e-7, 1.0)
    free_surface = t.flag("free_surface", True)
    return CoupledConfig(
        cell_size=cell_size,
        kernel_width=t.number("kernel_width", 0.0, 0.0, max(domain.extent), lo_open=True)
        if t.has("kernel_width")
        else 3.0 * d_max,
        mode=mode,
        fluid_dt=fluid_dt,
        fluid_steps_per_macro=t.integer("fluid_steps_per_macro", 1, 1, 10_000),
        free_surface=free_surface,
        void_fraction=t.choice("void_fraction", VOID_FRACTION_METHODS, "divided"),
        eps_min=t.number("eps_min", 0.3, 0.05, 0.9),
        concurrent=concurrent,
        n_procs=t.integer("n_procs", 1, 1, 4096),
        inlet_velocity=_read_inlet(
            t, fluid_dt, cell_size, free_surface, water_level, domain, max_speed
        ),
    )


def _read_run(top: _Table) -> RunConfig:
    t = top.sub("run")
    t.expect_keys(RunConfig.__slots__)
    return RunConfig(
        checkpoint_interval=t.number("checkpoint_interval", 0.0, 0.0, TIME_MAX),
        stop_on_leave=t.choice("stop_on_leave", LEAVE_ACTIONS, "stop"),
        max_speed=t.number("max_speed", 50.0, 1e-3, 1e4),
    )


_TOP_KEYS = (
    "name",
    "description",
    "fluid",
    "gravity",
    "domain",
    "material",
    "walls",
    "particles",
    "time",
    "neighbours",
    "fluid_properties",
    "coupled",
    "run",
)


def _check_depth(data: Mapping, scene_file) -> None:
    """Refuse data nesting tables or arrays more than :data:`MAX_DEPTH` levels deep (looked
    at without recursion, so that any depth gives this message)."""
    stack = [(data, 1, "")]
    while stack:
        node, depth, where = stack.pop()
        if depth > MAX_DEPTH:
            raise SceneError(
                f"{scene_file}: {_short(where, 60)[1:-1]} nests tables or arrays more than "
                f"{MAX_DEPTH} levels deep (a scene needs at most 5)"
            )
        items = node.items() if isinstance(node, Mapping) else enumerate(node)
        for key, value in items:
            if isinstance(value, Mapping | list):
                sub = f"{where}.{key}" if isinstance(key, str) else f"{where}[{key}]"
                stack.append((value, depth + 1, sub.lstrip(".")))


def scene_from_dict(data: Mapping, scene_file: str | Path = "<scene>") -> Scene:
    """Check parsed TOML data and build a Scene.

    Parameters
    ----------
    data : Mapping
        The parsed top-level table.
    scene_file : str or pathlib.Path
        The file the data came from: named in messages; relative paths in the scene (the
        particle CSV) are taken from its folder.

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        For the first problem found.
    """
    scene_file = Path(scene_file)
    _check_depth(data, scene_file)
    top = _Table(str(scene_file), "", data)
    top.expect_keys(_TOP_KEYS)
    name = top.text("name", pattern=_NAME_PATTERN)
    description = top.text("description", "")
    fluid = top.choice("fluid", FLUID_MODES, "none")
    gravity = top.vec("gravity", [0.0, 0.0, -9.81], bound=GRAVITY_MAX)
    domain = _read_domain(top)
    material = _read_material(top)
    walls = _read_walls(top, material, domain)
    run = _read_run(top)
    particles = _read_particles(top, domain, scene_file, run.max_speed)
    time, neighbours = _read_time(top), _read_neighbours(top)
    fluid_properties = _read_fluid_properties(top, domain)
    return Scene(
        name=name,
        description=description,
        fluid=fluid,
        gravity=gravity,
        domain=domain,
        material=material,
        walls=walls,
        particles=particles,
        time=time,
        neighbours=neighbours,
        fluid_properties=fluid_properties,
        coupled=_read_coupled(
            top, fluid, domain, particles.d_max, fluid_properties.water_level, run.max_speed
        ),
        run=run,
        source_path=scene_file.absolute(),
    )


def load_scene(path: str | Path) -> Scene:
    """Read, check and resolve a scene file.

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML scene file.

    Returns
    -------
    Scene
        Frozen, with every default filled in.

    Raises
    ------
    SceneError
        Unreadable file, TOML syntax error (with line and column), unknown key, wrong type,
        out-of-range value, missing required key or failed cross-check.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not UTF-8 text: {exc}") from None
    return scene_from_text(text, path)


def scene_from_text(text: str, scene_file: str | Path = "<scene>") -> Scene:
    """Parse scene TOML text, check it and build a Scene (what :func:`load_scene` does after
    reading the file; the run file's ``scene`` attribute, :func:`scene_text`, reads back here).

    Parameters
    ----------
    text : str
        The TOML text.
    scene_file : str or pathlib.Path
        Where the text came from: named in messages (and the folder of relative paths, as
        for :func:`scene_from_dict`).

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        TOML syntax error (with line and column), or the first problem
        :func:`scene_from_dict` finds.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{scene_file}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise SceneError(
            f"{scene_file}: tables or arrays nested too deeply to read (a scene needs at most 5 "
            f"levels, {MAX_DEPTH} are allowed)"
        ) from None
    return scene_from_dict(data, scene_file)


# --------------------------------------------------------------------------- writing


def _vec_list(v) -> list[float]:
    return [float(c) for c in v]


def _wall_dict(w: WallConfig) -> dict:
    d = {"name": w.name, "kind": w.kind}
    if w.kind == "plane":
        d |= {"point": _vec_list(w.point), "normal": _vec_list(w.normal)}
    else:
        d |= {
            "origin": _vec_list(w.origin),
            "edge_u": _vec_list(w.edge_u),
            "edge_v": _vec_list(w.edge_v),
        }
    d |= {"friction": w.friction, "remove_at": w.remove_at}
    # the wall's own material: only what is set (rigid only when true), so the resolved text
    # of a scene without wall materials (and the checkpoints that carry it) stays as it was
    d |= {key: getattr(w, key) for key in WALL_MATERIAL_KEYS[:3]}
    d["rigid"] = True if w.rigid else None
    return d


def _particles_dict(p: GeneratedParticles | ExplicitParticles) -> dict:
    if isinstance(p, GeneratedParticles):
        k = p.packing
        return {
            "source": p.source,
            "diameters": list(p.diameters),
            "volume_fractions": list(p.volume_fractions),
            "shapes": list(p.shapes),
            "spheres_per_clump": p.spheres_per_clump,
            "seed": p.seed,
            "packing": {
                "method": k.method,
                "region_lower": _vec_list(k.region_lower),
                "region_upper": _vec_list(k.region_upper),
                "fill_height": k.fill_height,
                "n_sets": k.n_sets,
                "settle_kinetic_energy": k.settle_kinetic_energy,
                "max_settle_time": k.max_settle_time,
                "solid_fraction_guess": k.solid_fraction_guess,
                "bed_height": k.bed_height,
            },
        }
    columns = (p.position.tolist(), p.velocity.tolist(), p.angular_velocity.tolist(),
               p.diameter.tolist(), p.shape)  # fmt: skip
    names = ("position", "velocity", "angular_velocity", "diameter", "shape")
    bodies = [dict(zip(names, values, strict=True)) for values in zip(*columns, strict=True)]
    return {
        "source": p.source,
        "overlap_tolerance": p.overlap_tolerance,
        "spheres_per_clump": p.spheres_per_clump,
        "bodies": bodies,
    }


def _plain(obj, names) -> dict:
    return {
        n: (_vec_list(v) if isinstance(v, tuple) else v) for n in names for v in [getattr(obj, n)]
    }


def scene_to_dict(scene: Scene) -> dict:
    """The fully resolved scene as plain nested data (the TOML schema, every default filled).

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    dict
        Only dict, list, str, int, float, bool; ``time.dt`` is ``"auto"`` when automatic,
        keys whose value is "not set" (a wall's ``remove_at`` and own material keys, its
        ``rigid`` when false, ``coupled`` without coupling) are None. Explicit bodies are
        listed inline under ``particles.bodies``.
    """
    t = scene.time
    return {
        "name": scene.name,
        "description": scene.description,
        "fluid": scene.fluid,
        "gravity": _vec_list(scene.gravity),
        "domain": _plain(scene.domain, DomainConfig.__slots__),
        "material": _plain(scene.material, MATERIAL_KEYS),
        "walls": [_wall_dict(w) for w in scene.walls],
        "particles": _particles_dict(scene.particles),
        "time": _plain(t, TimeConfig.__slots__) | {"dt": "auto" if t.dt is None else t.dt},
        "neighbours": _plain(scene.neighbours, NeighbourConfig.__slots__),
        "fluid_properties": _plain(scene.fluid_properties, FluidProperties.__slots__),
        "coupled": None
        if scene.coupled is None
        else _plain(scene.coupled, CoupledConfig.__slots__),
        "run": _plain(scene.run, RunConfig.__slots__),
    }


def _bodies_csv_text(p: ExplicitParticles) -> str:
    """All bodies as CSV text with every column, floats written exactly (``repr``)."""
    header = ",".join(CSV_REQUIRED_COLUMNS[:3] + CSV_OPTIONAL_COLUMNS[:6] + ("diameter", "shape"))
    table = np.column_stack([p.position, p.velocity, p.angular_velocity, p.diameter]).tolist()
    rows = [
        ",".join(map(repr, row)) + "," + shape for row, shape in zip(table, p.shape, strict=True)
    ]
    return header + "\n" + "\n".join(rows) + "\n"


def scene_text(scene: Scene) -> str:
    """The fully resolved scene as TOML text: what ``particles.h5`` and checkpoints record.

    Two scenes that run the same give the same text (the source file's path is not in it).
    """
    return dumps_toml(scene_to_dict(scene))


def scene_digest(scene: Scene) -> str:
    """SHA-256 (hex) of :func:`scene_text`: the run marker's record of what was run."""
    import hashlib

    return hashlib.sha256(scene_text(scene).encode("utf-8")).hexdigest()


def write_resolved_scene(
    scene: Scene, folder: str | Path, inline_bodies_max: int = INLINE_BODIES_MAX
) -> Path:
    """Write ``scene.resolved.toml`` (every value explicit) into ``folder``, atomically.

    Explicit bodies are listed inline up to ``inline_bodies_max`` of them; beyond that
    (tomllib needs about 0.1 ms per inline body) they go to ``scene.resolved.bodies.csv``
    next to it, also written atomically, with floats written exactly.

    Parameters
    ----------
    scene : Scene
    folder : str or pathlib.Path
        Destination folder; created when missing.
    inline_bodies_max : int, optional
        Most explicit bodies written inline in the TOML file.

    Returns
    -------
    pathlib.Path
        The written TOML file; :func:`load_scene` of it gives a Scene equal to ``scene``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = scene_to_dict(scene)
    if not data["walls"]:
        del data["walls"]
    particles = scene.particles
    if isinstance(particles, ExplicitParticles) and particles.n_bodies > inline_bodies_max:
        write_text_atomic(folder / RESOLVED_BODIES_NAME, _bodies_csv_text(particles))
        del data["particles"]["bodies"]
        data["particles"]["csv"] = RESOLVED_BODIES_NAME
    header = (
        f"Resolved scene {scene.name!r}: every value explicit, defaults filled in.\n"
        f"Written by gravelfoam from {escape_control_characters(str(scene.source_path))}."
    )
    return write_text_atomic(folder / RESOLVED_SCENE_NAME, dumps_toml(data, header=header))

"""What a run will need, estimated from the scene before anything is allocated or written.

:func:`estimate_run` counts the bodies and member spheres a scene will have (for a generated
block: the packer's own set arithmetic, in floating point, without building a set), the DEM
steps, the fluid cells and the memory of all of them; :func:`check_run` refuses, with a
:class:`coupling.scene.schema.SceneError`, a run that cannot finish: more than :data:`MAX_STEPS`
DEM steps, or more memory than :func:`memory_limit` allows on this machine. The drivers call
it in their constructors, so a refused scene leaves no output folder behind; an accepted run
writes :meth:`RunEstimate.describe` as its first progress line (and into ``run.log``).

Memory model (bytes; "measured" means with this project's code on the development machine):

* :data:`BASE_BYTES` for the Python process with numpy, Numba's compiled kernels and h5py
  (a one-body run peaked at 260 MB);
* :data:`BODY_BYTES` per body: the body state (156 B), the simulation's per-body forces,
  loads and fluid coupling arrays (144 B), snapshots and output buffers;
* :data:`SPHERE_BYTES` per member sphere: sphere table, placement state and loads (about
  400 B), the per-thread spill buffer (48 B a thread), and :data:`PAIRS_PER_SPHERE` listed
  pairs (4 B index + 24 B history each), held twice while the list is rebuilt; measured
  800 B per sphere for a touching cubic lattice (2.9 pairs per sphere, two threads); plus
  24 B per wall and sphere (the wall history; 48 B with rolling friction);
* 16 B per cell of the neighbour grid (capped at 8 M cells by :class:`dem.neighbours.VerletList`);
* coupled runs: :data:`FOAM_CELL_BYTES` per fluid cell for demInterFoam (measured with its
  coupling fields read once, ``static``: 1.96 kB per cell between 5.4e4 and 4.3e5 cells,
  interFoam 1.62 to 1.69 kB up to 1e6 cells, blockMesh + setFields 0.86 to 0.92 kB; the
  exchange's buffers add about 0.2 kB) and :data:`DEM_CELL_BYTES` for the fields the DEM process
  reads, sends and floors per cell, plus the void-fraction map: 16 B per (sphere, cell)
  entry, 29 entries a sphere for ``"divided"``, ``3 (w / h + 2)`` for the product-form
  ``"kernel"`` map, ``(d_s / h + 2)^3`` for ``"exact"``.

The limit is :data:`MEMORY_SHARE` of the machine's memory: the physical memory
(``os.sysconf``), or the control group's limit (``/sys/fs/cgroup/memory.max``) where that is
lower. The free memory at the time is reported but not used: it changes while a run is set
up, and a run refused on a busy machine would be accepted on the same machine a minute later.

The time is given as body-steps and sphere-steps (bodies x DEM steps), the numbers the DEM's
cost scales with; it is shown, not limited beyond :data:`MAX_STEPS`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from coupling.scene.schema import SceneError, nearest_fitting_cell_sizes

#: Share of this machine's memory one run may plan to use.
MEMORY_SHARE = 0.8
#: Most DEM steps one run may take (``time.end / dt``).
MAX_STEPS = 10**9
#: The process itself: interpreter, numpy, Numba's kernels, h5py, bytes.
BASE_BYTES = 400e6
#: Per body, bytes.
BODY_BYTES = 800.0
#: Per member sphere without its pairs and spill buffers, bytes.
SPHERE_BYTES = 450.0
#: Listed neighbour pairs per sphere assumed (a dense random packing has about 3 contacts
#: and 2 to 5 more pairs within the skin per sphere in the half list).
PAIRS_PER_SPHERE = 8.0
#: Per listed pair: neighbour index (4 B) and tangential spring (24 B), bytes.
PAIR_BYTES = 28.0
#: Per thread and sphere: the pair loop's spill buffer, bytes.
SPILL_BYTES = 48.0
#: Per cell of the DEM's neighbour grid, bytes (cell starts and counts).
GRID_CELL_BYTES = 16.0
#: The neighbour grid's cap on cells (:class:`dem.neighbours.VerletList`).
GRID_MAX_CELLS = 8_000_000
#: demInterFoam per fluid cell, bytes.
FOAM_CELL_BYTES = 2200.0
#: The DEM process per fluid cell: received, sent and floored fields, bytes.
DEM_CELL_BYTES = 400.0
#: Per (sphere, cell) entry of the void-fraction map, bytes.
MAP_ENTRY_BYTES = 16.0
#: Entries per sphere of the ``"divided"`` map (its 29 points).
DIVIDED_ENTRIES = 29
_CGROUP_LIMIT = Path("/sys/fs/cgroup/memory.max")


def _bytes_text(n: float) -> str:
    """A byte count for messages: ``512 MB``, ``2.1 TB``."""
    if not math.isfinite(n):
        return "more than 1e300 B"
    for unit, size in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def _count_text(n: float) -> str:
    """A count for messages: exact below a million, else 3 significant digits."""
    if not math.isfinite(n):
        return "more than 1e300"
    return f"{n:.0f}" if n < 1e6 else f"{n:.3g}"


@dataclass(frozen=True)
class MachineMemory:
    """This machine's memory as a run sees it.

    Attributes
    ----------
    total : float
        Physical memory, or the control group's limit where lower, bytes.
    available : float
        Free physical memory now (``SC_AVPHYS_PAGES``), bytes (reported only).
    source : str
        Where ``total`` comes from: ``"physical memory"`` or ``"cgroup limit"``.
    """

    total: float
    available: float
    source: str

    @property
    def limit(self) -> float:
        """Most memory one run may plan to use, bytes (:data:`MEMORY_SHARE` of ``total``)."""
        return MEMORY_SHARE * self.total

    def describe(self) -> str:
        """``18.8 GB (80 % of this machine's 23.5 GB physical memory)``."""
        return (
            f"{_bytes_text(self.limit)} ({100 * MEMORY_SHARE:.0f} % of this machine's "
            f"{_bytes_text(self.total)} {self.source})"
        )


def machine_memory() -> MachineMemory:
    """Read this machine's memory with :func:`os.sysconf` (and the cgroup limit, if any).

    Returns
    -------
    MachineMemory
    """
    page = os.sysconf("SC_PAGE_SIZE")
    total = float(os.sysconf("SC_PHYS_PAGES") * page)
    available = float(os.sysconf("SC_AVPHYS_PAGES") * page)
    source = "physical memory"
    try:
        text = _CGROUP_LIMIT.read_text().strip()
    except OSError:
        text = "max"
    if text.isdigit() and 0 < int(text) < total:
        total, source = float(text), "cgroup limit"
    return MachineMemory(total=total, available=min(available, total), source=source)


@dataclass(frozen=True)
class RunEstimate:
    """Size, memory and work of a run, from its scene.

    Attributes
    ----------
    n_bodies, n_spheres : float
        Bodies and member spheres (generated: before the bodies above the fill height are
        removed).
    n_steps : float
        DEM steps, ``time.end / dt``.
    n_cells : int
        Fluid cells (0 without a fluid mesh).
    dem_bytes, fluid_bytes, map_bytes : float
        Memory of the DEM process without the fluid fields, of demInterFoam and the DEM's
        per-cell fields, and of the void-fraction map, bytes.
    memory : MachineMemory
    """

    n_bodies: float
    n_spheres: float
    n_steps: float
    n_cells: int
    dem_bytes: float
    fluid_bytes: float
    map_bytes: float
    memory: MachineMemory

    @property
    def total_bytes(self) -> float:
        """Memory of the whole run, bytes."""
        return self.dem_bytes + self.fluid_bytes + self.map_bytes

    @property
    def body_steps(self) -> float:
        """Bodies times DEM steps (the DEM's work)."""
        return self.n_bodies * self.n_steps

    def describe(self) -> str:
        """One line: counts, steps, work and memory against the limit."""
        cells = f", {_count_text(self.n_cells)} fluid cells" if self.n_cells else ""
        return (
            f"estimate: {_count_text(self.n_bodies)} bodies, {_count_text(self.n_spheres)} "
            f"spheres{cells}, {_count_text(self.n_steps)} DEM steps = "
            f"{self.body_steps:.3g} body-steps ({self.n_spheres * self.n_steps:.3g} "
            f"sphere-steps); memory about {_bytes_text(self.total_bytes)} of the "
            f"{self.memory.describe()} a run may use"
        )


def _set_counts(diameters, fractions) -> list[float]:
    """Bodies per shape of each size class in one rain set (:func:`dem.packing.set_composition`
    in floating point: no integer overflow, nothing allocated)."""
    weight = [f / d**3 if f > 0.0 else 0.0 for d, f in zip(diameters, fractions, strict=True)]
    smallest = min(w for w in weight if w > 0.0)
    return [float(round(w / smallest)) if math.isfinite(w / smallest) else math.inf for w in weight]


def generated_body_count(scene) -> float:
    """Bodies a generated scene's packer will rain in (bed and block), before any removal.

    The packer's arithmetic (:meth:`dem.packing.RainPacker.n_sets`) with the body volume
    ``pi / 6 d^3`` of the volume-equivalent diameter.
    """
    p = scene.particles
    k = p.packing
    per_shape = _set_counts(p.diameters, p.volume_fractions)
    n_shapes = len(p.shapes)
    per_set = n_shapes * math.fsum(per_shape)
    v_set = n_shapes * math.fsum(
        c * math.pi / 6.0 * d**3 for c, d in zip(per_shape, p.diameters, strict=True) if c
    )
    lo, up = scene.domain.lower, scene.domain.upper
    stages = []
    if k.bed_height > 0.0:
        stages.append(((up[0] - lo[0]) * (up[1] - lo[1]), k.bed_height, 0))
    block_area = (k.region_upper[0] - k.region_lower[0]) * (k.region_upper[1] - k.region_lower[1])
    stages.append((block_area, k.fill_height, k.n_sets))
    total = 0.0
    for area, fill, n_given in stages:
        if n_given > 0:
            n_sets = float(n_given)
        else:
            wanted = area * fill * k.solid_fraction_guess / v_set if v_set > 0.0 else 1.0
            n_sets = max(1.0, float(math.ceil(wanted))) if math.isfinite(wanted) else 1.0
        total += n_sets * per_set
    return total


def _sphere_stats(scene, shapes):
    """Bodies, spheres and the largest member-sphere diameter (m) of a scene."""
    p = scene.particles
    count = {
        n: int(t.sphere_radii.shape[0]) for n, t in zip(shapes.names, shapes.templates, strict=True)
    }
    rel = {
        n: 2.0 * float(t.sphere_radii.max())
        for n, t in zip(shapes.names, shapes.templates, strict=True)
    }
    if p.source == "generated":
        n_bodies = generated_body_count(scene)
        per_body = math.fsum(count[n] for n in p.shapes) / len(p.shapes)
        d_sphere = max(p.diameters) * max(rel[n] for n in p.shapes)
        return n_bodies, n_bodies * per_body, d_sphere
    import numpy as np

    per = np.array([count[n] for n in shapes.names])
    rel_d = np.array([rel[n] for n in shapes.names])
    index = np.array([shapes.index(n) for n in p.shape])
    d_sphere = float(np.max(rel_d[index] * p.diameter))
    return float(p.n_bodies), float(per[index].sum()), d_sphere


def _map_entries(scene, d_sphere: float, spacing: float) -> float:
    """Void-fraction map entries per sphere of a coupled scene (see the module docstring)."""
    c = scene.coupled
    method = "exact" if c.mode == "resolved" else c.void_fraction
    if method == "divided":
        return float(DIVIDED_ENTRIES)
    if method == "kernel":
        return 3.0 * (c.kernel_width / spacing + 2.0)
    return (d_sphere / spacing + 2.0) ** 3


def estimate_run(
    scene, shapes, dt: float, fluid_cells=(0, 0, 0), memory=None, n_steps=None
) -> RunEstimate:
    """Estimate a run's bodies, spheres, steps and memory from its scene (nothing allocated).

    Parameters
    ----------
    scene : coupling.scene.schema.Scene
    shapes : coupling.scene.build.ShapeSet
        The scene's shape templates.
    dt : float
        The DEM step the run takes, s.
    fluid_cells : tuple of 3 int
        Fluid cells along x, y, z; zeros without a fluid mesh.
    memory : MachineMemory, optional
        Default: :func:`machine_memory`.
    n_steps : int, optional
        DEM steps of the run; default ``ceil(time.end / dt)``.

    Returns
    -------
    RunEstimate
    """
    memory = machine_memory() if memory is None else memory
    if n_steps is None:
        steps = scene.time.end / dt
        n_steps = float(math.ceil(steps * (1.0 - 1e-12))) if math.isfinite(steps) else math.inf
    n_bodies, n_spheres, d_sphere = _sphere_stats(scene, shapes)
    threads = max(1, os.cpu_count() or 1)
    h_width = 6 if scene.material.rolling_friction > 0.0 else 3
    per_sphere = (
        SPHERE_BYTES
        + threads * SPILL_BYTES
        + 2.0 * PAIRS_PER_SPHERE * (4.0 + 8.0 * h_width)
        + len(scene.walls) * 8.0 * h_width
    )
    skin = scene.neighbours.skin * scene.particles.d_max
    cut = d_sphere + skin
    grid = 1.0
    for e in scene.domain.extent:
        grid *= max(1.0, math.floor(e / cut))
    grid = min(grid, float(GRID_MAX_CELLS))
    dem_bytes = BASE_BYTES + n_bodies * BODY_BYTES + n_spheres * per_sphere + grid * GRID_CELL_BYTES
    n_cells = int(math.prod(fluid_cells)) if all(fluid_cells) else 0
    fluid_bytes = map_bytes = 0.0
    if n_cells:
        fluid_bytes = n_cells * (FOAM_CELL_BYTES + DEM_CELL_BYTES)
        spacing = min(e / n for e, n in zip(scene.domain.extent, fluid_cells, strict=True))
        map_bytes = n_spheres * _map_entries(scene, d_sphere, spacing) * MAP_ENTRY_BYTES
    return RunEstimate(
        n_bodies=n_bodies,
        n_spheres=n_spheres,
        n_steps=float(n_steps),
        n_cells=n_cells,
        dem_bytes=dem_bytes,
        fluid_bytes=fluid_bytes,
        map_bytes=map_bytes,
        memory=memory,
    )


def _too_big(scene, est: RunEstimate) -> SceneError:
    """The SceneError of a run that does not fit, naming the key that makes it big."""
    where = scene.source_path
    need = (
        f"the run needs about {_bytes_text(est.total_bytes)} of memory, more than the "
        f"{est.memory.describe()} a run may use"
    )
    parts = {"bodies": est.dem_bytes, "fluid": est.fluid_bytes, "map": est.map_bytes}
    largest = max(parts, key=parts.get)
    if largest == "fluid":
        c = scene.coupled
        fit = max(0.0, est.memory.limit - est.dem_bytes - est.map_bytes)
        most = fit / (FOAM_CELL_BYTES + DEM_CELL_BYTES)
        extents = scene.domain.extent
        h_min = (math.prod(extents) / most) ** (1.0 / 3.0) if most >= 1.0 else math.inf
        hint = f"cell_size >= about {h_min:.3g} m"
        if h_min <= min(extents):
            size = nearest_fitting_cell_sizes(extents, h_min)[1]
            if size is not None:
                hint = f"coupled.cell_size >= {size:.12g} m, the smallest that divides the domain"
        return SceneError(
            f"{where}: coupled.cell_size = {c.cell_size!r}: {_count_text(est.n_cells)} fluid "
            f"cells at {_bytes_text(FOAM_CELL_BYTES + DEM_CELL_BYTES)} each "
            f"(demInterFoam and the DEM's fields): {need}; at most "
            f"{_count_text(math.floor(most))} cells fit: {hint}"
        )
    if largest == "map":
        c = scene.coupled
        key = "kernel_width" if c.void_fraction == "kernel" else "cell_size"
        return SceneError(
            f"{where}: coupled.{key} = {getattr(c, key)!r}: the void-fraction map of "
            f"{_count_text(est.n_spheres)} spheres takes {_bytes_text(est.map_bytes)}: {need}"
        )
    p = scene.particles
    if p.source == "generated":
        key, value = "particles.diameters", list(p.diameters)
        what = (
            f"the packing region (and bed) holds about {_count_text(est.n_bodies)} bodies of "
            "these sizes"
        )
    else:
        key, value = "particles.bodies", f"<{p.n_bodies} bodies>"
        what = f"{_count_text(est.n_bodies)} bodies"
    return SceneError(
        f"{where}: {key} = {value}: {what} ({_count_text(est.n_spheres)} spheres): {need}"
    )


def check_run(
    scene, shapes, dt: float, fluid_cells=(0, 0, 0), memory=None, n_steps=None
) -> RunEstimate:
    """Estimate a run (:func:`estimate_run`) and refuse one that cannot finish.

    Parameters
    ----------
    scene, shapes, dt, fluid_cells, memory, n_steps
        As for :func:`estimate_run`.

    Returns
    -------
    RunEstimate

    Raises
    ------
    coupling.scene.schema.SceneError
        More than :data:`MAX_STEPS` DEM steps, more memory than
        :attr:`MachineMemory.limit`, or a periodic width below twice the neighbour cut-off;
        the message names the key, its value and the limit.
    """
    where = scene.source_path
    est = estimate_run(scene, shapes, dt, fluid_cells, memory, n_steps)
    if not est.n_steps <= MAX_STEPS:
        t = scene.time
        if t.dt is None:
            head = f"time.end = {t.end!r} s with the automatic DEM step {dt:.4g} s"
        else:
            head = f"time.dt = {t.dt!r} s with time.end = {t.end!r} s"
        raise SceneError(
            f"{where}: {head}: {_count_text(est.n_steps)} DEM steps, more than the "
            f"{MAX_STEPS:.0e} one run may take; shorten time.end or use larger or softer "
            "particles"
        )
    if not est.total_bytes <= est.memory.limit:
        raise _too_big(scene, est)
    d = scene.domain
    if d.periodic_y:
        _, _, d_sphere = _sphere_stats(scene, shapes)
        cut = d_sphere + scene.neighbours.skin * scene.particles.d_max
        width = d.extent[1]
        if width < 2.0 * cut:
            raise SceneError(
                f"{where}: domain.upper[1] - domain.lower[1] = {width:.6g} m (the periodic "
                f"width): must be >= {2.0 * cut:.6g} m, twice the neighbour cut-off (largest "
                "sphere diameter + neighbours.skin x largest diameter)"
            )
    return est

"""LIGGGHTS 3.8 peer for the DEM speed benchmark.

This module drives the Debian ``liggghts`` binary (LIGGGHTS-PUBLIC 3.8.0) so that
``bench/bench_dem.py`` can time it on the very bed that gravelfoam's DEM runs, side by side in one
invocation. It does three things:

* :func:`make_settled_bed` lets LIGGGHTS build a settled bed of monodisperse spheres in a closed
  box: a simple-cubic lattice with seeded jitter is rained under gravity and run until the
  translational kinetic energy falls below a small fraction of ``N m g d``. The positions (m) and
  the box bounds (m) are stored in an ``.npz`` file, together with the contact parameters, so
  both codes read the same numbers. The file name carries a digest of the parameters; an
  existing file for the same parameters is reused.
* :func:`make_settled_clump_bed` does the same for rigid clumps of spheres (LIGGGHTS ``fix
  multisphere``, present in this build), inserted by ``fix insert/pack`` at random orientations.
* :func:`save_collapse_bed` stores a state that gravelfoam made (the packed block of a scene,
  its gate gone): polydisperse spheres, the scene's walls and its periodic y, so that both
  codes time the same flowing collapse from the same positions.
* :func:`time_liggghts` restarts a bed from its stored positions at rest, runs it
  for a number of steps on 1 or more MPI ranks and reads LIGGGHTS's own loop timing (the
  ``Loop time of ...`` line and the ``Pair time (%)`` breakdown), so set-up is excluded.

Contact model, as the benchmark issue asks: ``pair_style gran model hertz tangential history``
(no rolling resistance, no cohesion) between spheres and the same model against the six plane
walls of the box (``fix wall/gran ... primitive``), Young's modulus 5 MPa, Poisson ratio 0.3,
restitution 0.5, friction 0.5, density 2500 kg/m3, time step 1e-5 s, neighbour skin 0.1 d with
a rebuild check every step (``neigh_modify delay 0``), gravity 9.81 m/s2 along -z.

Decisions worth knowing:

* The processor grid never splits z (``processors * * 1``): the bed fills only the lower part of
  the box, and a z split would leave one rank nearly idle. A collapse bed splits only y, across
  the periodic slice (``processors 1 * 1``), where its grains stay evenly spread while the mass
  moves along x: LIGGGHTS 3.8 has no load balancing (no ``balance`` command, no ``fix
  balance``), and the default x split put nearly every grain on one of two ranks (8,591 against
  299 after 1 s; the run on 2 ranks took 2.0 times as long as the y split on 2,000 steps).
  The bed refuses a rank count whose y slabs would be narrower than the contact reach.
* Clump beds cannot be read back into ``fix multisphere`` from positions, so a clump bed keeps a
  LIGGGHTS restart file of the settled state and the timed run starts from it. The bodies'
  velocities are not zeroed (``fix multisphere`` owns them, setting atom velocities would not
  reach them), so a timed clump run starts from the settled state itself, whose kinetic energy
  is below the settling tolerance. The ``.npz`` holds every member sphere's position, its
  body index and each body's fitted pose (template origin and quaternion) for gravelfoam.
* ``-screen none`` is not used: with a null screen, ``fix insert/pack`` of this build crashes
  (``Region::reset_random`` prints to the screen unchecked); the screen output (stdout) is
  discarded instead, ``log.liggghts`` holds the same text.
* Timings on a shared machine: :func:`time_liggghts` can split the steps into several ``run``
  blocks of one process and reports the fastest block besides the total, and the CPU time of
  the LIGGGHTS process tree from ``wait4``.
* Every script is generated here from validated numbers (no templates, no user strings). Input
  and data files are written atomically inside the work folder. LIGGGHTS runs as a subprocess
  list, never through a shell, with ``log.liggghts`` in the work folder; a failure raises
  :class:`LiggghtsError` quoting the log tail.

Run ``python bench/liggghts_peer.py --help`` for a small command line that builds a bed and
prints the timings for 1 and 2 ranks.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dem.atomic_write import write_text_atomic
from dem.quaternion import quaternions_from_matrices

GRAVITY = 9.81
"""Gravitational acceleration (m/s2), along -z."""

LOG_NAME = "log.liggghts"
"""Name of the LIGGGHTS log file written in every work folder."""

_BINARY_NAMES = ("liggghts", "lmp_auto", "lmp_debian", "lmp_serial", "lmp_mpi", "lmp")
_MPI_LAUNCHERS = ("mpirun", "mpiexec")
_VERSION_RE = re.compile(r"LIGGGHTS \(Version ([^,)]+)")
_LOOP_RE = re.compile(
    r"Loop time of\s+(?P<wall>\S+)\s+on\s+(?P<procs>\d+)\s+procs\s+for\s+(?P<steps>\d+)\s+steps"
    r"\s+with\s+(?P<atoms>\d+)\s+atoms"
)
_BREAKDOWN_RE = re.compile(r"^(?P<name>\w+)\s+time \(%\)\s*=\s*(?P<time>\S+)\s+\((?P<pct>\S+)\)")
_BUILDS_RE = re.compile(r"^Neighbor list builds\s*=\s*(\d+)", re.MULTILINE)
_LOG_TAIL_LINES = 30
_WRITE_DUMP_LINE = (
    'write_dump all custom settled.dump id x y z modify sort id format "%d %.17g %.17g %.17g"'
)


class LiggghtsError(RuntimeError):
    """LIGGGHTS (or its MPI launcher) failed, or its log could not be understood."""


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GranularParameters:
    """Contact and integration parameters shared by the settling and the timed runs.

    Attributes
    ----------
    youngs_modulus : float
        Young's modulus E of spheres and walls (Pa).
    poisson_ratio : float
        Poisson ratio nu (-), in (0, 0.5).
    restitution : float
        Normal coefficient of restitution e (-), in (0, 1].
    friction : float
        Coulomb friction coefficient mu (-), >= 0.
    density : float
        Solid density (kg/m3).
    timestep : float
        DEM time step (s).
    skin_fraction : float
        Neighbour-list skin as a fraction of the sphere diameter (-).
    """

    youngs_modulus: float = 5e6
    poisson_ratio: float = 0.3
    restitution: float = 0.5
    friction: float = 0.5
    density: float = 2500.0
    timestep: float = 1e-5
    skin_fraction: float = 0.1

    def validate(self) -> None:
        """Raise ``ValueError`` unless every value is finite and physically meaningful."""
        _check_positive("youngs_modulus", self.youngs_modulus)
        _check_range("poisson_ratio", self.poisson_ratio, 0.0, 0.5, closed_high=False)
        _check_range("restitution", self.restitution, 0.0, 1.0, closed_low=False)
        _check_range("friction", self.friction, 0.0, 10.0)
        _check_positive("density", self.density)
        _check_positive("timestep", self.timestep)
        _check_range("skin_fraction", self.skin_fraction, 0.0, 2.0, closed_low=False)

    def rayleigh_time(self, diameter: float) -> float:
        """Rayleigh time step of a sphere of ``diameter`` (m), in s."""
        shear = self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
        radius = 0.5 * diameter
        return (
            math.pi
            * radius
            * math.sqrt(self.density / shear)
            / (0.1631 * self.poisson_ratio + 0.8766)
        )


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


def _check_range(
    name: str,
    value: float,
    low: float,
    high: float,
    closed_low: bool = True,
    closed_high: bool = True,
) -> None:
    ok = isinstance(value, int | float) and math.isfinite(value)
    if ok:
        ok = (value >= low if closed_low else value > low) and (
            value <= high if closed_high else value < high
        )
    if not ok:
        raise ValueError(f"{name} must lie in {low}..{high}, got {value!r}")


def _check_count(name: str, value: int, low: int = 1, high: int = 50_000_000) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | np.integer)
        or not low <= value <= high
    ):
        raise ValueError(f"{name} must be an integer in {low}..{high}, got {value!r}")


def _fmt(value: float) -> str:
    """Format a validated float for a LIGGGHTS script (round-trip exact, no locale)."""
    if not math.isfinite(value):
        raise ValueError(f"refusing to write a non-finite number {value!r} into a script")
    return repr(float(value))


def _digest(payload: dict) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


# --------------------------------------------------------------------------------------------
# Finding and running LIGGGHTS
# --------------------------------------------------------------------------------------------


def find_liggghts() -> Path | None:
    """Path of the LIGGGHTS executable on ``PATH`` (``liggghts`` or an ``lmp_*`` build), or None."""
    for name in _BINARY_NAMES:
        found = shutil.which(name)
        if found:
            return Path(found)
    return None


def find_mpi_launcher() -> Path | None:
    """Path of the MPI launcher (``mpirun`` or ``mpiexec``) on ``PATH``, or None."""
    for name in _MPI_LAUNCHERS:
        found = shutil.which(name)
        if found:
            return Path(found)
    return None


def _help_text() -> str:
    binary = find_liggghts()
    if binary is None:
        return ""
    try:
        proc = subprocess.run(
            [str(binary), "-h"],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return proc.stdout + proc.stderr


def liggghts_available() -> bool:
    """True when a LIGGGHTS executable is found and answers ``-h`` with its version banner."""
    return _VERSION_RE.search(_help_text()) is not None


def liggghts_version() -> str:
    """Version string of the installed LIGGGHTS, e.g. ``'LIGGGHTS-PUBLIC 3.8.0'``.

    Raises
    ------
    LiggghtsError
        When no LIGGGHTS executable is found or it prints no version banner.
    """
    match = _VERSION_RE.search(_help_text())
    if match is None:
        raise LiggghtsError(
            "LIGGGHTS not found on PATH (looked for " + ", ".join(_BINARY_NAMES) + ")"
        )
    return match.group(1).strip()


def liggghts_has_style(kind: str, name: str) -> bool:
    """True when this LIGGGHTS build lists style ``name`` under the ``-h`` section ``kind``.

    Parameters
    ----------
    kind : str
        Section of the ``-h`` listing, e.g. ``"Fix styles"`` or ``"Pair styles"``.
    name : str
        Style name, e.g. ``"multisphere"``.
    """
    text = _help_text()
    section = re.search(r"\* " + re.escape(kind) + r"[^\n]*\n(.*?)(?:\n\* |\Z)", text, re.DOTALL)
    return bool(section) and name in section.group(1).split()


def _is_root() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0


def _command(n_ranks: int, script_name: str) -> list[str]:
    binary = find_liggghts()
    if binary is None:
        raise LiggghtsError(
            "LIGGGHTS not found on PATH (looked for " + ", ".join(_BINARY_NAMES) + ")"
        )
    # No "-screen none": with a null screen, fix insert/pack crashes in Region::reset_random
    # (it prints to the screen without checking it); stdout is discarded instead.
    app = [str(binary), "-in", script_name, "-log", LOG_NAME, "-echo", "none", "-nocite"]
    if n_ranks == 1:
        return app
    launcher = find_mpi_launcher()
    if launcher is None:
        raise LiggghtsError(f"LIGGGHTS: {n_ranks} ranks asked, but no mpirun/mpiexec on PATH")
    cmd = [str(launcher)]
    if _is_root():
        cmd.append("--allow-run-as-root")
    return cmd + ["-np", str(n_ranks)] + app


def _log_tail(work_dir: Path, extra: str = "") -> str:
    log = work_dir / LOG_NAME
    lines: list[str] = []
    if log.is_file():
        lines = log.read_text(errors="replace").splitlines()[-_LOG_TAIL_LINES:]
    if extra.strip():
        lines += ["--- stderr ---"] + extra.strip().splitlines()[-10:]
    return "\n".join(lines) if lines else "(no log written)"


def run_liggghts(script: str, work_dir: Path, n_ranks: int = 1, timeout_s: float = 3600.0) -> str:
    """Write ``in.liggghts`` into ``work_dir``, run it and return the text of ``log.liggghts``.

    Parameters
    ----------
    script : str
        Complete LIGGGHTS input script.
    work_dir : Path
        Existing folder; the script, the log and every output file live there.
    n_ranks : int
        Number of MPI ranks (1 runs the binary without a launcher).
    timeout_s : float
        Wall-clock limit (s).

    Raises
    ------
    LiggghtsError
        When LIGGGHTS exits non-zero, times out or its log reports an ``ERROR``; the message
        quotes the tail of ``log.liggghts``.
    """
    return _execute(script, work_dir, n_ranks, timeout_s)[0]


def _execute(script: str, work_dir: Path, n_ranks: int, timeout_s: float) -> tuple[str, float]:
    """Run as :func:`run_liggghts`; also return the CPU time (s) of LIGGGHTS and its launcher."""
    _check_count("n_ranks", n_ranks, 1, 1024)
    _check_positive("timeout_s", timeout_s)
    work_dir = Path(work_dir).resolve()
    if not work_dir.is_dir():
        raise LiggghtsError(f"LIGGGHTS work folder {work_dir} does not exist")
    script_name = "in.liggghts"
    write_text_atomic(work_dir / script_name, script)
    log = work_dir / LOG_NAME
    log.unlink(missing_ok=True)
    cmd = _command(n_ranks, script_name)
    stderr_path = work_dir / (LOG_NAME + ".stderr")
    with open(stderr_path, "w") as stderr:
        proc = subprocess.Popen(
            cmd, cwd=work_dir, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr
        )
        status, cpu_s = _wait_with_rusage(proc, timeout_s)
    stderr_text = stderr_path.read_text(errors="replace")
    if status is None:
        raise LiggghtsError(
            f"LIGGGHTS ran past {timeout_s:.0f} s in {work_dir}; tail of {LOG_NAME}:\n"
            + _log_tail(work_dir)
        )
    text = log.read_text(errors="replace") if log.is_file() else ""
    if status != 0 or re.search(r"^ERROR", text, re.MULTILINE):
        raise LiggghtsError(
            f"LIGGGHTS failed (exit code {status}) in {work_dir}; tail of {LOG_NAME}:\n"
            + _log_tail(work_dir, stderr_text)
        )
    return text, cpu_s


def _wait_with_rusage(proc: subprocess.Popen, timeout_s: float) -> tuple[int | None, float]:
    """Wait for ``proc``; return (exit status or None on timeout, user + system CPU s).

    The CPU time comes from ``wait4`` on this child, so it covers LIGGGHTS (and, under MPI, the
    launcher and all ranks it reaped) and nothing else running on the machine.
    """
    deadline = time.monotonic() + timeout_s
    pause = 0.01
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            proc.returncode = os.waitstatus_to_exitcode(status)
            return proc.returncode, usage.ru_utime + usage.ru_stime
        if time.monotonic() > deadline:
            proc.terminate()  # mpirun forwards SIGTERM to its ranks
            for _ in range(100):
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                if pid == proc.pid:
                    break
                time.sleep(0.1)
            else:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
            return None, usage.ru_utime + usage.ru_stime
        time.sleep(pause)
        pause = min(0.2, 2.0 * pause)


def _save_npz_atomic(path: Path, **arrays) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --------------------------------------------------------------------------------------------
# Log parsing
# --------------------------------------------------------------------------------------------


def parse_loop_timings(log_text: str) -> list[dict]:
    """Read every ``Loop time`` block of a LIGGGHTS 3.8 log, in order.

    Parameters
    ----------
    log_text : str
        Text of ``log.liggghts``.

    Returns
    -------
    list of dict
        One entry per ``run``: ``wall_s`` (loop wall time, s), ``ranks``, ``n_steps``,
        ``n_particles`` (atoms, i.e. spheres), ``ns_per_particle_step`` (1e9 wall_s /
        (n_steps n_particles)), ``breakdown`` ({section: fraction of the loop time} for Pair,
        Neigh, Comm, Outpt, Modify when printed, Other), ``pair_time_fraction``
        (``breakdown["Pair"]``) and ``rebuilds`` (the run's "Neighbor list builds", None when
        the log has none).
    """
    matches = list(_LOOP_RE.finditer(log_text))
    blocks = []
    for k, match in enumerate(matches):
        stop = matches[k + 1].start() if k + 1 < len(matches) else len(log_text)
        breakdown: dict[str, float] = {}
        for line in log_text[match.end() : stop].splitlines():
            found = _BREAKDOWN_RE.match(line.strip())
            if found:
                breakdown[found.group("name")] = float(found.group("pct")) / 100.0
            elif breakdown and line.strip():
                break
        wall = float(match.group("wall"))
        steps = int(match.group("steps"))
        atoms = int(match.group("atoms"))
        per = 1e9 * wall / (steps * atoms) if steps > 0 and atoms > 0 else float("nan")
        builds = _BUILDS_RE.search(log_text, match.end(), stop)
        blocks.append(
            {
                "wall_s": wall,
                "ranks": int(match.group("procs")),
                "n_steps": steps,
                "n_particles": atoms,
                "ns_per_particle_step": per,
                "pair_time_fraction": breakdown.get("Pair", float("nan")),
                "breakdown": breakdown,
                "rebuilds": int(builds.group(1)) if builds else None,
            }
        )
    return blocks


def parse_loop_timing(log_text: str) -> dict:
    """The last ``Loop time`` block of a LIGGGHTS 3.8 log (see :func:`parse_loop_timings`).

    Raises
    ------
    LiggghtsError
        When the log holds no loop timing.
    """
    blocks = parse_loop_timings(log_text)
    if not blocks:
        raise LiggghtsError("LIGGGHTS log holds no 'Loop time of ...' line")
    return blocks[-1]


def combine_loop_timings(blocks: list[dict]) -> dict:
    """Merge consecutive ``run`` blocks of one bed into one timing.

    Parameters
    ----------
    blocks : list of dict
        Entries of :func:`parse_loop_timings`, same ranks and particle count.

    Returns
    -------
    dict
        Keys of a block for the whole: summed ``wall_s`` and ``n_steps``, ``ns_per_particle_step``
        of the sums, ``breakdown`` weighted by each block's wall time; plus
        ``best_ns_per_particle_step`` (the fastest block, the least disturbed by other load on
        a shared machine) and ``block_ns_per_particle_step`` (list, per block).
    """
    if not blocks:
        raise LiggghtsError("LIGGGHTS log holds no 'Loop time of ...' line")
    if len({(b["ranks"], b["n_particles"]) for b in blocks}) != 1:
        raise LiggghtsError("LIGGGHTS timing blocks differ in ranks or particle count")
    wall = sum(b["wall_s"] for b in blocks)
    steps = sum(b["n_steps"] for b in blocks)
    atoms = blocks[0]["n_particles"]
    names = {name for b in blocks for name in b["breakdown"]}
    breakdown = {
        name: sum(b["wall_s"] * b["breakdown"].get(name, 0.0) for b in blocks) / wall
        if wall > 0
        else float("nan")
        for name in sorted(names)
    }
    per_block = [b["ns_per_particle_step"] for b in blocks]
    builds = [b.get("rebuilds") for b in blocks]
    return {
        "rebuilds": None if None in builds else sum(builds),
        "wall_s": wall,
        "ranks": blocks[0]["ranks"],
        "n_steps": steps,
        "n_particles": atoms,
        "ns_per_particle_step": 1e9 * wall / (steps * atoms),
        "pair_time_fraction": breakdown.get("Pair", float("nan")),
        "breakdown": breakdown,
        "best_ns_per_particle_step": min(per_block),
        "block_ns_per_particle_step": per_block,
    }


# --------------------------------------------------------------------------------------------
# Script generation
# --------------------------------------------------------------------------------------------


def _header_lines(periodic_y: bool = False, grid: str = "* * 1") -> list[str]:
    """Granular atom style, fixed boundaries (y periodic if asked), SI units; ``grid``: the
    ``processors`` grid (default: never split z)."""
    return [
        "# generated by gravelfoam bench/liggghts_peer.py",
        "atom_style granular",
        "atom_modify map array",
        "boundary f p f" if periodic_y else "boundary f f f",
        "newton off",
        "communicate single vel yes",
        "units si",
        f"processors {grid}",
    ]


def _physics_lines(
    params: GranularParameters, diameter: float, box_lo, box_hi, planes=None
) -> list[str]:
    """Material, contact model, gravity and the walls; needs the box to exist.

    ``planes``: the walls as (axis 0-2, coordinate m) pairs (default: the six faces of the box);
    ``diameter`` (m) scales the skin."""
    skin = params.skin_fraction * diameter
    lines = [
        f"neighbor {_fmt(skin)} bin",
        "neigh_modify delay 0 every 1 check yes",
        f"fix gf_m1 all property/global youngsModulus peratomtype {_fmt(params.youngs_modulus)}",
        f"fix gf_m2 all property/global poissonsRatio peratomtype {_fmt(params.poisson_ratio)}",
        "fix gf_m3 all property/global coefficientRestitution peratomtypepair 1 "
        + _fmt(params.restitution),
        "fix gf_m4 all property/global coefficientFriction peratomtypepair 1 "
        + _fmt(params.friction),
        "pair_style gran model hertz tangential history",
        "pair_coeff * *",
        f"timestep {_fmt(params.timestep)}",
        f"fix gf_gravity all gravity {_fmt(GRAVITY)} vector 0.0 0.0 -1.0",
    ]
    wall = "wall/gran model hertz tangential history primitive type 1"
    if planes is None:
        planes = [(axis, box[axis]) for axis in range(3) for box in (box_lo, box_hi)]
    for k, (axis, value) in enumerate(planes):
        name = "xyz"[int(axis)]
        lines.append(f"fix gf_wall_{k} all {wall} {name}plane {_fmt(float(value))}")
    return lines


def _data_file_text(positions: np.ndarray, diameter, density: float, box_lo, box_hi) -> str:
    """LIGGGHTS ``read_data`` file for atom style granular (id type diameter density x y z).

    ``diameter``: one value for all (m) or one per sphere, shape (N,)."""
    n = positions.shape[0]
    head = [
        "gravelfoam bed for LIGGGHTS (SI units)",
        "",
        f"{n} atoms",
        "1 atom types",
        "",
    ]
    for axis, name in enumerate("xyz"):
        head.append(f"{_fmt(box_lo[axis])} {_fmt(box_hi[axis])} {name}lo {name}hi")
    head += ["", "Atoms", ""]
    rho = _fmt(density)
    diameters = np.broadcast_to(np.asarray(diameter, dtype=float), (n,)).tolist()
    rows = zip(positions.astype(float).tolist(), diameters, strict=True)
    body = [f"{i + 1} 1 {d!r} {rho} {x!r} {y!r} {z!r}" for i, ((x, y, z), d) in enumerate(rows)]
    return "\n".join(head + body) + "\n"


def _settle_loop_lines(ke_name: str, threshold: float, chunk: int, max_chunks: int) -> list[str]:
    """Run in chunks until the kinetic energy ``c_<ke_name>`` (J) is below ``threshold``."""
    return [
        f"thermo_style custom step atoms c_{ke_name} cpu",
        "thermo_modify norm no lost error",
        f"thermo {chunk}",
        f"variable gf_chunk loop {max_chunks}",
        "label gf_settle",
        f"run {chunk}",
        f"variable gf_ke equal c_{ke_name}",
        f'if "${{gf_ke}} < {_fmt(threshold)}" then "jump SELF gf_settled"',
        "next gf_chunk",
        "jump SELF gf_settle",
        'print "GF_NOT_SETTLED"',
        "jump SELF gf_finish",
        "label gf_settled",
        'print "GF_SETTLED ke=${gf_ke}"',
        "label gf_finish",
    ]


# --------------------------------------------------------------------------------------------
# Beds
# --------------------------------------------------------------------------------------------


def jittered_lattice(
    n_spheres: int, diameter: float, box_width: float, spacing: float, jitter: float, seed: int
) -> tuple[np.ndarray, float]:
    """Simple-cubic lattice of ``n_spheres`` centres with seeded uniform jitter.

    Parameters
    ----------
    n_spheres : int
        Number of centres N.
    diameter : float
        Sphere diameter d (m).
    box_width : float
        Inner width of the square box in x and y (m); the lattice starts at x = y = z = 0.
    spacing : float
        Lattice spacing (m), > d + 2 jitter so that no two spheres overlap.
    jitter : float
        Half-width of the uniform jitter of every coordinate (m).
    seed : int
        Seed of the random generator.

    Returns
    -------
    positions : ndarray, shape (N, 3)
        Centres (m), layer by layer from the floor up.
    top : float
        Highest sphere top (m).
    """
    if spacing <= diameter + 2.0 * jitter:
        raise ValueError("lattice spacing must exceed diameter + 2 jitter (no initial overlaps)")
    margin = 0.5 * spacing
    per_side = int(math.floor((box_width - 2.0 * margin) / spacing)) + 1
    if per_side < 1:
        raise ValueError(f"box width {box_width} m holds no sphere of diameter {diameter} m")
    per_layer = per_side * per_side
    layers = -(-n_spheres // per_layer)
    k, j, i = np.meshgrid(
        np.arange(layers), np.arange(per_side), np.arange(per_side), indexing="ij"
    )
    grid = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)[:n_spheres].astype(float)
    positions = margin + grid * spacing
    rng = np.random.default_rng(seed)
    positions += rng.uniform(-jitter, jitter, size=positions.shape)
    return positions, float(positions[:, 2].max() + 0.5 * diameter)


def _bed_path(out_dir: Path, kind: str, payload: dict) -> Path:
    return Path(out_dir) / f"bed_{kind}_{_digest(payload)}.npz"


def _cached(path: Path, payload: dict) -> bool:
    if not path.is_file():
        return False
    try:
        with np.load(path) as data:
            return json.loads(str(data["params_json"])) == payload
    except (OSError, ValueError, KeyError):
        return False  # unreadable or foreign file: build it again


def _read_dump_positions(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Atom ids (N,) and positions (N, 3) in m from a ``write_dump ... custom id x y z`` file."""
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("ITEM: ATOMS")) + 1
    table = np.loadtxt(lines[start:], ndmin=2)
    order = np.argsort(table[:, 0])
    table = table[order]
    return table[:, 0].astype(np.int64), table[:, 1:4]


def _settled_from_log(log_text: str, path_hint: Path) -> None:
    if "GF_SETTLED" not in log_text:
        raise LiggghtsError(
            "LIGGGHTS did not settle the bed within the step limit; see "
            f"{path_hint / LOG_NAME}. Tail:\n" + "\n".join(log_text.splitlines()[-15:])
        )


def make_settled_bed(
    out_dir: Path,
    n_spheres: int = 32000,
    diameter: float = 2e-3,
    youngs_modulus: float = 5e6,
    poisson_ratio: float = 0.3,
    restitution: float = 0.5,
    friction: float = 0.5,
    density: float = 2500.0,
    timestep: float = 1e-5,
    skin_fraction: float = 0.1,
    box_width_d: float = 40.0,
    ke_tolerance: float = 1e-6,
    max_settle_steps: int = 200_000,
    n_ranks: int = 2,
    seed: int = 1,
) -> Path:
    """Let LIGGGHTS build and settle a bed of monodisperse spheres in a closed box.

    Parameters
    ----------
    out_dir : Path
        Folder for the bed file; the LIGGGHTS run happens in a sub-folder ``settle_<digest>``.
    n_spheres : int
        Number of spheres N.
    diameter : float
        Sphere diameter d (m).
    youngs_modulus, poisson_ratio, restitution, friction, density, timestep, skin_fraction
        See :class:`GranularParameters` (SI units).
    box_width_d : float
        Inner box width in x and y, in diameters (-). The box height is the height of the
        initial lattice (spacing 1.1 d) plus 2 d.
    ke_tolerance : float
        The bed counts as settled when its translational kinetic energy is below
        ``ke_tolerance * N * m * g * d`` (-), checked every 1000 steps.
    max_settle_steps : int
        Step limit for settling; reaching it raises :class:`LiggghtsError`.
    n_ranks : int
        MPI ranks used to settle.
    seed : int
        Seed of the lattice jitter.

    Returns
    -------
    Path
        ``bed_spheres_<digest>.npz`` with ``positions`` (N, 3) m, ``box_lo`` (3,) m, ``box_hi``
        (3,) m, ``diameter`` (m), ``params_json`` (the parameters as JSON) and ``settle_steps``.
        Reused without running LIGGGHTS when it exists for the same parameters.
    """
    params = GranularParameters(
        youngs_modulus, poisson_ratio, restitution, friction, density, timestep, skin_fraction
    )
    params.validate()
    _check_count("n_spheres", n_spheres, 1)
    _check_positive("diameter", diameter)
    _check_range("box_width_d", box_width_d, 2.0, 1e4)
    _check_range("ke_tolerance", ke_tolerance, 0.0, 1.0, closed_low=False)
    _check_count("max_settle_steps", max_settle_steps, 1000, 100_000_000)
    _check_count("n_ranks", n_ranks, 1, 1024)
    _check_count("seed", seed, 0, 2**31 - 1)
    payload = {
        "kind": "spheres",
        "n_spheres": int(n_spheres),
        "diameter": float(diameter),
        "granular": asdict(params),
        "box_width_d": float(box_width_d),
        "ke_tolerance": float(ke_tolerance),
        "seed": int(seed),
    }
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = _bed_path(out_dir, "spheres", payload)
    if _cached(path, payload):
        return path

    if params.timestep > 0.3 * params.rayleigh_time(diameter):
        raise ValueError(
            f"time step {params.timestep} s exceeds 30 % of the Rayleigh time "
            f"{params.rayleigh_time(diameter):.3e} s"
        )
    width = box_width_d * diameter
    positions, top = jittered_lattice(
        n_spheres, diameter, width, spacing=1.1 * diameter, jitter=0.04 * diameter, seed=seed
    )
    box_lo = np.zeros(3)
    box_hi = np.array([width, width, top + 2.0 * diameter])
    work = out_dir / f"settle_{path.stem.removeprefix('bed_')}"
    work.mkdir(exist_ok=True)
    write_text_atomic(
        work / "initial.data", _data_file_text(positions, diameter, density, box_lo, box_hi)
    )
    mass = density * math.pi / 6.0 * diameter**3
    threshold = ke_tolerance * n_spheres * mass * GRAVITY * diameter
    chunk = 1000
    lines = _header_lines()
    lines += ["read_data initial.data"]
    lines += _physics_lines(params, diameter, box_lo, box_hi)
    lines += ["fix gf_integrate all nve/sphere", "compute gf_ke all ke"]
    lines += _settle_loop_lines("gf_ke", threshold, chunk, -(-max_settle_steps // chunk))
    lines += [_WRITE_DUMP_LINE]
    log = run_liggghts("\n".join(lines) + "\n", work, n_ranks=n_ranks)
    _settled_from_log(log, work)
    ids, settled = _read_dump_positions(work / "settled.dump")
    if ids.size != n_spheres:
        raise LiggghtsError(f"LIGGGHTS lost spheres while settling: {ids.size} of {n_spheres}")
    steps = _last_step(log)
    _save_npz_atomic(
        path,
        positions=settled,
        box_lo=box_lo,
        box_hi=box_hi,
        diameter=np.float64(diameter),
        params_json=np.array(json.dumps(payload, sort_keys=True)),
        settle_steps=np.int64(steps),
    )
    return path


def save_collapse_bed(
    out_dir: Path,
    positions: np.ndarray,
    diameters: np.ndarray,
    box_lo,
    box_hi,
    planes,
    params: GranularParameters,
    source: str,
) -> Path:
    """Store a flowing-collapse start state made elsewhere (gravelfoam's packing of a scene).

    Parameters
    ----------
    out_dir : Path
    positions : ndarray, shape (N, 3)
        Sphere centres, m, at rest.
    diameters : ndarray, shape (N,)
        m.
    box_lo, box_hi : array_like, shape (3,)
        The box, m; y is periodic between its bounds.
    planes : sequence of (int, float)
        The walls: axis (0-2) and coordinate (m) of each plane (the gate is not among them).
    params : GranularParameters
        The contact parameters; ``skin_fraction`` is of the largest diameter.
    source : str
        Where the state comes from (a scene file), kept in the parameters.

    Returns
    -------
    Path
        ``bed_collapse_<digest>.npz`` with ``positions``, ``diameters``, ``box_lo``, ``box_hi``,
        ``planes`` (P, 2), ``diameter`` (the largest, m) and ``params_json``.
    """
    params.validate()
    positions = np.ascontiguousarray(positions, dtype=float)
    diameters = np.ascontiguousarray(diameters, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or diameters.shape != positions.shape[:1]:
        raise ValueError("positions must have shape (N, 3) and diameters (N,)")
    digest = hashlib.sha256(positions.tobytes() + diameters.tobytes()).hexdigest()[:16]
    payload = {
        "kind": "collapse",
        "n_spheres": int(positions.shape[0]),
        "granular": asdict(params),
        "planes": [[int(a), float(v)] for a, v in planes],
        "source": str(source),
        "state_digest": digest,
    }
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = _bed_path(out_dir, "collapse", payload)
    if not _cached(path, payload):
        _save_npz_atomic(
            path,
            positions=positions,
            diameters=diameters,
            box_lo=np.asarray(box_lo, dtype=float),
            box_hi=np.asarray(box_hi, dtype=float),
            planes=np.asarray(payload["planes"], dtype=float),
            diameter=np.float64(diameters.max()),
            params_json=np.array(json.dumps(payload, sort_keys=True)),
        )
    return path


def _last_step(log_text: str) -> int:
    """Last step number printed in a thermo table of the log (0 when none)."""
    steps = re.findall(r"^\s*(\d+)\s+\d+\s+\S+\s+\S+\s*$", log_text, re.MULTILINE)
    return int(steps[-1]) if steps else 0


def load_bed(bed_file: Path) -> dict:
    """Read a bed file written by :func:`make_settled_bed` or :func:`make_settled_clump_bed`.

    Returns
    -------
    dict
        ``positions`` (N, 3) m, ``box_lo`` and ``box_hi`` (3,) m, ``diameter`` (m), ``params``
        (the parameter dictionary), plus for clump beds ``body_index`` (N,) and
        ``template_offsets`` (k, 3) m.
    """
    with np.load(Path(bed_file)) as data:
        bed = {key: data[key] for key in data.files if key != "params_json"}
        bed["params"] = json.loads(str(data["params_json"]))
    bed["diameter"] = float(bed["diameter"])
    return bed


def bed_parameters(bed_file: Path) -> GranularParameters:
    """Contact and integration parameters a bed file was settled with (for the gravelfoam run)."""
    params = GranularParameters(**load_bed(bed_file)["params"]["granular"])
    params.validate()
    return params


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def time_liggghts(
    bed_file: Path,
    n_steps: int,
    n_ranks: int,
    work_dir: Path,
    n_blocks: int = 1,
    timeout_s: float = 3600.0,
) -> dict:
    """Run a stored bed in LIGGGHTS from rest for ``n_steps`` and report its own loop timing.

    Parameters
    ----------
    bed_file : Path
        ``.npz`` from :func:`make_settled_bed`, :func:`make_settled_clump_bed` or
        :func:`save_collapse_bed`; its contact parameters are used.
    n_steps : int
        Number of timed steps.
    n_ranks : int
        MPI ranks.
    work_dir : Path
        Folder for the script, data file and ``log.liggghts`` (created if missing).
    n_blocks : int
        Split the steps into this many consecutive ``run`` commands of one LIGGGHTS process
        (each is timed by LIGGGHTS; the contact history carries over); ``n_steps`` must be a
        multiple of it.
    timeout_s : float
        Wall-clock limit (s).

    Returns
    -------
    dict
        ``ns_per_particle_step`` (ns per sphere per step), ``wall_s`` (loop time, s, set-up
        excluded), ``n_particles`` (spheres), ``n_steps``, ``ranks``, ``pair_time_fraction``
        (-), ``breakdown`` (fractions per timing section), ``best_ns_per_particle_step`` and
        ``block_ns_per_particle_step`` (see :func:`combine_loop_timings`), ``n_bodies``, ``kind``
        (``"spheres"``, ``"clumps"`` or ``"collapse"``), ``rebuilds`` (neighbour-list builds),
        ``version`` and ``process_cpu_s``: user + system CPU
        time (s) of the whole LIGGGHTS process tree, set-up included. On a shared machine the
        single-rank ``1e9 process_cpu_s / (n_steps n_particles)`` is a steadier estimate of the
        idle-machine cost than the wall-clock loop time; with MPI it also counts busy-waiting.
    """
    _check_count("n_steps", n_steps, 1, 100_000_000)
    _check_count("n_ranks", n_ranks, 1, 1024)
    _check_count("n_blocks", n_blocks, 1, n_steps)
    if n_steps % n_blocks:
        raise ValueError(f"n_steps {n_steps} is not a multiple of n_blocks {n_blocks}")
    bed = load_bed(bed_file)
    payload = bed["params"]
    params = bed_parameters(bed_file)
    diameter = bed["diameter"]
    _check_positive("diameter", diameter)
    collapse = payload["kind"] == "collapse"
    if collapse:
        reach = diameter * (1.0 + params.skin_fraction)
        slab = (bed["box_hi"][1] - bed["box_lo"][1]) / n_ranks
        if slab < reach:
            raise ValueError(
                f"{n_ranks} ranks split the collapse bed's y into slabs of {slab:.4g} m, "
                f"narrower than the contact reach {reach:.4g} m"
            )
    work_dir = Path(work_dir).resolve()
    work_dir.mkdir(parents=True, exist_ok=True)
    lines = _header_lines(periodic_y=collapse, grid="1 * 1" if collapse else "* * 1")
    if collapse:
        positions = np.asarray(bed["positions"], dtype=float)
        write_text_atomic(
            work_dir / "bed.data",
            _data_file_text(
                positions, bed["diameters"], params.density, bed["box_lo"], bed["box_hi"]
            ),
        )
        lines += ["read_data bed.data"]
        lines += _physics_lines(
            params, diameter, bed["box_lo"], bed["box_hi"], planes=payload["planes"]
        )
        lines += ["fix gf_integrate all nve/sphere"]
        n_bodies = positions.shape[0]
    elif payload["kind"] == "spheres":
        positions = np.asarray(bed["positions"], dtype=float)
        write_text_atomic(
            work_dir / "bed.data",
            _data_file_text(positions, diameter, params.density, bed["box_lo"], bed["box_hi"]),
        )
        lines += ["read_data bed.data"]
        lines += _physics_lines(params, diameter, bed["box_lo"], bed["box_hi"])
        lines += ["fix gf_integrate all nve/sphere"]
        n_bodies = positions.shape[0]
    elif payload["kind"] == "clumps":
        restart = Path(bed_file).resolve().with_suffix(".restart")
        if not restart.is_file():
            raise LiggghtsError(f"clump bed {bed_file} has no LIGGGHTS restart file {restart}")
        shutil.copyfile(restart, work_dir / "bed.restart")
        lines += ["read_restart bed.restart"]
        lines += _clump_physics_lines(params, diameter, bed["box_lo"], bed["box_hi"])
        n_bodies = int(bed["body_index"].max()) + 1
    else:
        raise ValueError(f"unknown bed kind {payload['kind']!r} in {bed_file}")
    if payload["kind"] in ("spheres", "collapse"):
        lines += ["velocity all set 0.0 0.0 0.0"]
    lines += [
        "thermo_style custom step atoms ke cpu",
        "thermo_modify norm no lost error",
        f"thermo {n_steps // n_blocks}",
    ]
    lines += [f"run {n_steps // n_blocks}"] * n_blocks
    log, cpu_s = _execute("\n".join(lines) + "\n", work_dir, n_ranks, timeout_s)
    blocks = parse_loop_timings(log)
    if len(blocks) != n_blocks:
        raise LiggghtsError(f"LIGGGHTS log in {work_dir} holds {len(blocks)} of {n_blocks} runs")
    timing = combine_loop_timings(blocks)
    timing["process_cpu_s"] = cpu_s
    if timing["n_steps"] != n_steps or timing["ranks"] != n_ranks:
        raise LiggghtsError(f"LIGGGHTS log in {work_dir} does not match the run asked for")
    timing["n_bodies"] = n_bodies
    timing["kind"] = payload["kind"]
    timing["version"] = liggghts_version()
    return timing


# --------------------------------------------------------------------------------------------
# Clump beds (fix multisphere)
# --------------------------------------------------------------------------------------------


def tetrahedral_clump_offsets(diameter: float, arm: float = 0.5) -> np.ndarray:
    """Body-frame centres of a 5-sphere clump: one centre sphere and four at tetrahedron corners.

    Parameters
    ----------
    diameter : float
        Member sphere diameter d (m).
    arm : float
        Distance of the four outer centres from the centre sphere, in diameters (-).

    Returns
    -------
    ndarray, shape (5, 3)
        Member centres (m); their mean, and the union's centre of mass, is the origin.
    """
    corners = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
    corners *= arm * diameter / math.sqrt(3.0)
    return np.vstack([np.zeros((1, 3)), corners])


def _multisphere_lines(
    params: GranularParameters,
    offsets: np.ndarray,
    diameter: float,
    n_clumps: int,
    seed: int,
    insert_lo,
    insert_hi,
) -> list[str]:
    radius = _fmt(0.5 * diameter)
    spheres = " ".join(f"{_fmt(x)} {_fmt(y)} {_fmt(z)} {radius}" for x, y, z in offsets)
    seeds = [_prime_seed(seed, k) for k in range(3)]
    box = " ".join(_fmt(v) for pair in zip(insert_lo, insert_hi, strict=True) for v in pair)
    return [
        f"fix gf_template all particletemplate/multisphere {seeds[0]} atom_type 1 "
        f"density constant {_fmt(params.density)} nspheres {offsets.shape[0]} ntry 1000000 "
        f"spheres {spheres} type 1",
        f"fix gf_pdd all particledistribution/discrete {seeds[1]} 1 gf_template 1.0",
        "fix gf_ms all multisphere",
        f"region gf_insert block {box} units box",
        f"fix gf_insert all insert/pack seed {seeds[2]} distributiontemplate gf_pdd "
        f"insert_every once overlapcheck yes all_in yes particles_in_region {n_clumps} "
        "region gf_insert ntry_mc 10000",
    ]


def _prime_seed(seed: int, k: int) -> int:
    """A prime above 10000 derived from ``seed`` (LIGGGHTS wants prime seeds > 10000)."""
    candidate = 10007 + 1000 * (seed % 100_000) + 97 * k
    while not _is_prime(candidate):
        candidate += 1
    return candidate


def _is_prime(n: int) -> bool:
    if n < 2:
        return False
    return all(n % p for p in range(2, math.isqrt(n) + 1))


def fit_rigid_poses(
    positions: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares rigid pose of every clump from its member sphere centres (Kabsch).

    Parameters
    ----------
    positions : ndarray, shape (n_bodies * k, 3)
        Member centres (m), ``k`` consecutive rows per body in template order.
    offsets : ndarray, shape (k, 3)
        Template member centres in the body frame (m).

    Returns
    -------
    origins : ndarray, shape (n_bodies, 3)
        World position of the template origin (m).
    quaternions : ndarray, shape (n_bodies, 4)
        Unit quaternions (w, x, y, z) rotating the body frame to the world frame.
    max_residual : float
        Largest distance between a member centre and its fitted position (m).
    """
    k = offsets.shape[0]
    members = positions.reshape(-1, k, 3)
    centre_world = members.mean(axis=1)
    centre_body = offsets.mean(axis=0)
    p = offsets - centre_body
    q = members - centre_world[:, None, :]
    cov = np.einsum("ki,bkj->bij", p, q)
    u, _, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", u, vt)))
    fix = np.ones((members.shape[0], 3))
    fix[:, 2] = sign
    rot = np.einsum("bji,bj,bkj->bik", vt, fix, u)
    origins = centre_world - np.einsum("bij,j->bi", rot, centre_body)
    fitted = origins[:, None, :] + np.einsum("bij,kj->bki", rot, offsets)
    residual = float(np.linalg.norm(fitted - members, axis=2).max())
    return origins, quaternions_from_matrices(rot), residual


def make_settled_clump_bed(
    out_dir: Path,
    n_clumps: int = 6400,
    diameter: float = 2e-3,
    template_offsets: np.ndarray | None = None,
    youngs_modulus: float = 5e6,
    poisson_ratio: float = 0.3,
    restitution: float = 0.5,
    friction: float = 0.5,
    density: float = 2500.0,
    timestep: float = 1e-5,
    skin_fraction: float = 0.1,
    box_width_d: float = 40.0,
    insert_height_d: float | None = None,
    ke_tolerance: float = 1e-6,
    max_settle_steps: int = 200_000,
    n_ranks: int = 2,
    seed: int = 1,
) -> Path:
    """Let LIGGGHTS (``fix multisphere``) build and settle a bed of rigid sphere clumps.

    Parameters
    ----------
    out_dir : Path
        Folder for the bed file; the LIGGGHTS run happens in a sub-folder ``settle_<digest>``.
    n_clumps : int
        Number of clumps.
    diameter : float
        Member sphere diameter d (m).
    template_offsets : ndarray, shape (k, 3), optional
        Member centres in the body frame (m); default :func:`tetrahedral_clump_offsets`.
    youngs_modulus, poisson_ratio, restitution, friction, density, timestep, skin_fraction
        See :class:`GranularParameters` (SI units); the clump mass is ``density`` times the
        union volume (LIGGGHTS integrates it by Monte Carlo).
    box_width_d : float
        Inner box width in x and y, in member diameters (-).
    insert_height_d : float, optional
        Height of the insertion region, in diameters; default sized for a loose random packing
        of the clumps' bounding spheres (solid fraction 0.2).
    ke_tolerance, max_settle_steps, n_ranks, seed
        As in :func:`make_settled_bed`; ``N m g d`` uses the clump count and clump mass.

    Returns
    -------
    Path
        ``bed_clumps_<digest>.npz`` with ``positions`` (n_clumps k, 3) m of every member sphere,
        ``body_index`` (n_clumps k,), ``template_offsets`` (k, 3) m, ``body_origin``
        (n_clumps, 3) m and ``body_quaternion`` (n_clumps, 4) (w, x, y, z) fitted to the members,
        ``box_lo``/``box_hi`` (3,) m, ``diameter``, ``params_json``, ``settle_steps``,
        ``liggghts_template_mass`` (kg) and ``liggghts_template_inertia`` (3,) kg m2; beside
        it ``bed_clumps_<digest>.restart``, the LIGGGHTS restart that :func:`time_liggghts`
        reads.
    """
    params = GranularParameters(
        youngs_modulus, poisson_ratio, restitution, friction, density, timestep, skin_fraction
    )
    params.validate()
    _check_count("n_clumps", n_clumps, 1)
    _check_positive("diameter", diameter)
    _check_range("box_width_d", box_width_d, 4.0, 1e4)
    _check_range("ke_tolerance", ke_tolerance, 0.0, 1.0, closed_low=False)
    _check_count("max_settle_steps", max_settle_steps, 1000, 100_000_000)
    _check_count("n_ranks", n_ranks, 1, 1024)
    _check_count("seed", seed, 0, 2**31 - 1)
    offsets = (
        tetrahedral_clump_offsets(diameter)
        if template_offsets is None
        else np.asarray(template_offsets, dtype=float)
    )
    if offsets.ndim != 2 or offsets.shape[1] != 3 or not 1 <= offsets.shape[0] <= 100:
        raise ValueError(f"template_offsets must have shape (k, 3), got {offsets.shape}")
    if not np.all(np.isfinite(offsets)):
        raise ValueError("template_offsets must be finite")
    k = offsets.shape[0]
    bounding_radius = float(np.linalg.norm(offsets - offsets.mean(axis=0), axis=1).max())
    bounding_radius += 0.5 * diameter
    width = box_width_d * diameter
    if insert_height_d is None:
        volume = n_clumps * 4.0 / 3.0 * math.pi * bounding_radius**3 / 0.2
        insert_height = volume / (width - 2.0 * bounding_radius) ** 2 + 2.0 * bounding_radius
    else:
        _check_range("insert_height_d", insert_height_d, 2.0, 1e5)
        insert_height = insert_height_d * diameter
    payload = {
        "kind": "clumps",
        "n_clumps": int(n_clumps),
        "diameter": float(diameter),
        "template_offsets": offsets.tolist(),
        "granular": asdict(params),
        "box_width_d": float(box_width_d),
        "insert_height": float(insert_height),
        "ke_tolerance": float(ke_tolerance),
        "seed": int(seed),
    }
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = _bed_path(out_dir, "clumps", payload)
    restart_path = path.with_suffix(".restart")
    if _cached(path, payload) and restart_path.is_file():
        return path
    if params.timestep > 0.3 * params.rayleigh_time(diameter):
        raise ValueError(
            f"time step {params.timestep} s exceeds 30 % of the Rayleigh time "
            f"{params.rayleigh_time(diameter):.3e} s"
        )
    box_lo = np.zeros(3)
    box_hi = np.array([width, width, insert_height + 2.0 * diameter])
    margin = 1.01 * bounding_radius
    insert_lo = [margin, margin, margin]
    insert_hi = [width - margin, width - margin, insert_height]
    work = out_dir / f"settle_{path.stem.removeprefix('bed_')}"
    work.mkdir(exist_ok=True)
    sphere_mass = density * math.pi / 6.0 * diameter**3
    threshold = ke_tolerance * n_clumps * k * sphere_mass * GRAVITY * diameter
    chunk = 1000
    lines = _header_lines()
    box = " ".join(_fmt(v) for pair in zip(box_lo, box_hi, strict=True) for v in pair)
    lines += [f"region gf_box block {box} units box", "create_box 1 gf_box"]
    lines += _physics_lines(params, diameter, box_lo, box_hi)
    lines += _multisphere_lines(params, offsets, diameter, n_clumps, seed, insert_lo, insert_hi)
    lines += ["compute gf_ke all ke/multisphere"]
    lines += _settle_loop_lines("gf_ke", threshold, chunk, -(-max_settle_steps // chunk))
    lines += [
        "write_restart settled.restart",
        _WRITE_DUMP_LINE,
    ]
    log = run_liggghts("\n".join(lines) + "\n", work, n_ranks=n_ranks)
    _settled_from_log(log, work)
    ids, settled = _read_dump_positions(work / "settled.dump")
    if ids.size != n_clumps * k:
        raise LiggghtsError(
            f"LIGGGHTS holds {ids.size} spheres after settling, expected {n_clumps} x {k}"
        )
    origins, quaternions, residual = fit_rigid_poses(settled, offsets)
    if residual > 1e-3 * diameter:
        raise LiggghtsError(
            "LIGGGHTS clump members are not consecutive in template order (rigid fit residual "
            f"{residual:.3e} m); cannot assign spheres to bodies"
        )
    shutil.copyfile(work / "settled.restart", restart_path.with_suffix(".restart.tmp"))
    os.replace(restart_path.with_suffix(".restart.tmp"), restart_path)
    _save_npz_atomic(
        path,
        positions=settled,
        body_index=np.repeat(np.arange(n_clumps, dtype=np.int64), k),
        template_offsets=offsets,
        body_origin=origins,
        body_quaternion=quaternions,
        box_lo=box_lo,
        box_hi=box_hi,
        diameter=np.float64(diameter),
        params_json=np.array(json.dumps(payload, sort_keys=True)),
        settle_steps=np.int64(_last_step(log)),
        **template_properties(log),
    )
    return path


def template_properties(log_text: str) -> dict:
    """Mass and principal moments of a multisphere template as LIGGGHTS computed them.

    LIGGGHTS integrates the union of the member spheres by Monte Carlo; gravelfoam's own
    union-volume integration can be checked against these numbers.

    Returns
    -------
    dict
        ``liggghts_template_mass`` (kg) and ``liggghts_template_inertia`` (3,) kg m2 (principal
        moments); empty when the log does not print them.
    """
    mass = re.search(r"^\s*mass = (\S+?),", log_text, re.MULTILINE)
    inertia = re.search(r"Principal moments of inertia_?:\s*(\S+),\s*(\S+),\s*(\S+)", log_text)
    if mass is None or inertia is None:
        return {}
    return {
        "liggghts_template_mass": np.float64(mass.group(1)),
        "liggghts_template_inertia": np.array([float(v) for v in inertia.groups()]),
    }


def _clump_physics_lines(params: GranularParameters, diameter: float, box_lo, box_hi) -> list[str]:
    """Physics of a timed clump run after ``read_restart`` (fixes are not stored in restarts)."""
    return _physics_lines(params, diameter, box_lo, box_hi) + ["fix gf_ms all multisphere"]


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def _print_timing(label: str, result: dict) -> None:
    rate = 1e-6 * result["n_particles"] * result["n_steps"] / result["wall_s"]
    cpu_ns = 1e9 * result["process_cpu_s"] / (result["n_particles"] * result["n_steps"])
    print(
        f"{label} ranks={result['ranks']} spheres={result['n_particles']} "
        f"bodies={result['n_bodies']} steps={result['n_steps']} loop={result['wall_s']:.3f} s "
        f"{result['ns_per_particle_step']:.1f} ns/particle-step {rate:.2f} M particle-steps/s "
        f"best block {result['best_ns_per_particle_step']:.1f} ns "
        f"pair={100 * result['pair_time_fraction']:.1f} % cpu={cpu_ns:.1f} ns/particle-step"
    )


def main(argv: list[str] | None = None) -> int:
    """Build (or reuse) the beds and print LIGGGHTS timings for the given rank counts."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/liggghts"))
    parser.add_argument("--n-spheres", type=int, default=32000, help="0 skips the sphere bed")
    parser.add_argument("--n-clumps", type=int, default=0, help="5-sphere clumps; 0 skips")
    parser.add_argument("--clump-box-width-d", type=float, default=40.0)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--blocks", type=int, default=4, help="timed runs per LIGGGHTS process")
    args = parser.parse_args(argv)
    print(f"LIGGGHTS {liggghts_version()}")
    beds = []
    if args.n_spheres > 0:
        beds.append(("spheres", make_settled_bed(args.out, n_spheres=args.n_spheres)))
    if args.n_clumps > 0:
        clumps = make_settled_clump_bed(
            args.out, n_clumps=args.n_clumps, box_width_d=args.clump_box_width_d
        )
        beds.append(("clumps", clumps))
    for label, bed in beds:
        print(f"{label} bed: {bed}")
        for ranks in args.ranks:
            work = args.out / f"time_{label}_{bed.stem}_np{ranks}"
            result = time_liggghts(bed, args.steps, ranks, work, n_blocks=args.blocks)
            _print_timing(label, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

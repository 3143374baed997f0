"""CPU time of MPI ranks that wait for rank 0: the cost a gathered exchange would add.

A coupled fluid on N ranks that exchanged with the DEM through rank 0 only would keep ranks
1..N-1 in an MPI collective while rank 0 waits for the DEM; the per-rank exchange the project
uses (``docs/coupled_mpi.md``) has every rank wait in a poll on its own channel, which costs no
CPU. ``bench/mpi_idle_wait.c`` (compiled here with ``mpicc`` into ``build/bench/``) stands for
that wait: rank 0 sleeps ``--wait`` seconds, the others are in ``MPI_Bcast``. It runs through
the same ``mpirun`` prefix as the solver (:func:`coupling.foam.runner.mpirun_prefix`), with
Open MPI's default settings and with ``--mca mpi_yield_when_idle 1``, ``--repeats`` times
each, alternately, on an otherwise idle machine and with one busy process per core (standing
for the concurrent DEM and other ranks' work: what a waiting rank takes from them), and reports
the median CPU seconds per wall second of the waiting ranks (1.0: a whole core spent on
waiting), with the load average before and after. Writes ``docs/bench/mpi_idle_wait.md``.

Usage: ``python bench/mpi_idle_wait.py [--ranks 2] [--wait 3] [--repeats 3]``
(``make bench-mpi-wait``; needs ``mpicc``, Debian's libopenmpi-dev).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import provenance  # noqa: E402

from coupling.foam.runner import mpirun_prefix  # noqa: E402
from dem.atomic_write import write_text_atomic  # noqa: E402

SOURCE = ROOT / "bench" / "mpi_idle_wait.c"
BINARY = ROOT / "build" / "bench" / "mpi_idle_wait"
DOCS = ROOT / "docs" / "bench" / "mpi_idle_wait.md"
#: Open MPI settings compared: name, extra mpirun arguments.
SETTINGS = (
    ("default", []),
    ("mpi_yield_when_idle 1", ["--mca", "mpi_yield_when_idle", "1"]),
)
#: The busy process: pure CPU work until it is killed.
BUSY = "while True:\n    pass\n"
LINE = re.compile(r"rank (\d+) wall_s ([0-9.]+) cpu_s ([0-9.]+)")


def build():
    """Compile :data:`SOURCE` into :data:`BINARY` when it is missing or older."""
    mpicc = shutil.which("mpicc")
    if mpicc is None:
        raise SystemExit("mpicc not found: install Debian's libopenmpi-dev")
    if BINARY.is_file() and BINARY.stat().st_mtime >= SOURCE.stat().st_mtime:
        return
    BINARY.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([mpicc, "-O2", "-Wall", "-o", str(BINARY), str(SOURCE)], check=True)


def one_run(n_ranks, wait_s, extra):
    """CPU seconds per wall second of each waiting rank (ranks 1..N-1) in one run."""
    cmd = [*mpirun_prefix(n_ranks, dict(os.environ)), *extra, str(BINARY), str(wait_s)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    ranks = {int(m[1]): (float(m[2]), float(m[3])) for m in LINE.finditer(out)}
    if sorted(ranks) != list(range(n_ranks)):
        raise RuntimeError(f"mpi_idle_wait printed {sorted(ranks)} of {n_ranks} ranks:\n{out}")
    return [cpu / wall for r, (wall, cpu) in sorted(ranks.items()) if r > 0]


def with_busy(n_busy, fn):
    """``fn()`` while ``n_busy`` busy processes run."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n_busy)]
    try:
        return fn()
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def main(argv=None):
    """Measure every setting with and without busy processes and write the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--wait", type=float, default=3.0, help="rank 0's wait, s")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    build()
    load0 = os.getloadavg()[0]
    cores = os.cpu_count() or 1
    runs = {(name, busy): [] for busy in (0, cores) for name, _ in SETTINGS}
    for _ in range(args.repeats):
        for name, busy in runs:
            extra = dict(SETTINGS)[name]
            runs[name, busy] += with_busy(
                busy, lambda extra=extra: one_run(args.ranks, args.wait, extra)
            )
    load1 = os.getloadavg()[0]
    lines = [
        "# CPU time of MPI ranks waiting for rank 0",
        "",
        provenance.generated(
            f"python bench/mpi_idle_wait.py --ranks {args.ranks} --wait {args.wait:g} "
            f"--repeats {args.repeats}",
            load0,
            load1,
        )
        + f". Rank 0 sleeps {args.wait:g} s, ranks 1..{args.ranks - 1} "
        "wait in MPI_Bcast (`bench/mpi_idle_wait.c`), started as the solver is "
        "(`mpirun -np N --oversubscribe`). CPU s per wall s of the waiting ranks: 1 is a "
        "whole core spent on waiting.",
        "",
        "| Open MPI setting | busy processes beside | median | min | max | waits |",
        "|---|---|---|---|---|---|",
    ]
    for (name, busy), vals in runs.items():
        lines.append(
            f"| {name} | {busy} | {statistics.median(vals):.2f} | {min(vals):.2f} | "
            f"{max(vals):.2f} | {len(vals)} |"
        )
    DOCS.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(DOCS, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Where a benchmark table comes from: the date, the checkout's commit, the command and the
machine's load, for the table's header line."""

import datetime
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def commit():
    """The checkout's short commit, with ``+changes`` when tracked files other than the bench
    tables themselves (``docs/bench``, which a bench rewrites as it goes) differ from it
    (``unknown`` outside a git checkout)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "diff", "--quiet", "HEAD", "--", ".", ":(exclude)docs/bench"], cwd=ROOT
            ).returncode
            != 0
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def generated(command, load_before, load_after):
    """The opening of a bench table's header line: date, commit, command, load and cores.

    Parameters
    ----------
    command : str
        The command that made the table, as a user would type it.
    load_before, load_after : float
        One-minute load average before and after the measurement.
    """
    return (
        f"Generated {datetime.date.today().isoformat()} at commit {commit()} by `{command}`; "
        f"load average {load_before:.2f} before and {load_after:.2f} after, "
        f"{os.cpu_count()} cores"
    )

"""Cost of the fluid solver per cell and time step on the paper's slope channel.

Used by the slope-case test (the cost is grid independent within a factor 3) and by the
scaling bench (the cost against the cell count, with a fitted exponent). The cost is CPU
time from the solver's own ``ExecutionTime`` lines, so a busy machine changes it less than
it would change wall time.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from coupling.foam.case import CouplingSettings, RunControl, SlopeCase, generate_case
from coupling.foam.runner import run_app

#: Fixed fluid time step of the measurement, s (the paper's Table 1).
COST_DT = 5e-4

_EXECUTION_TIME = re.compile(r"^ExecutionTime = ([0-9.eE+-]+) s", re.MULTILINE)


def measure_solver_cost(
    parent: Path, cell_size: float, steps: int = 6, solver: str = "demInterFoam"
) -> dict[str, float]:
    """Return the solver cost per cell and time step on the paper's slope channel.

    The channel is 8 m x 1 m x 3 m with 2.5 m of still water under air (free surface on,
    side walls), coupling mode none, fixed time step :data:`COST_DT`. The first step
    (start-up, first solves) is left out: cost = (CPU time after the last step - after the
    first) / ((steps - 1) n_cells), from the ``ExecutionTime`` lines of the solver log.

    Parameters
    ----------
    parent : Path
        Folder that receives the case ``slope_cost_<cell_size>`` (replaced if present).
    cell_size : float
        Cell edge, m.
    steps : int
        Fluid time steps to run (at least 2).
    solver : str
        ``"demInterFoam"`` or ``"interFoam"``.

    Returns
    -------
    dict
        ``n_cells``, ``seconds_per_step`` (CPU s) and ``us_per_cell_step`` (microseconds).
    """
    if steps < 2:
        raise ValueError(f"steps must be >= 2 (got {steps})")
    case = SlopeCase(
        water_depth=2.5,
        cell_size=cell_size,
        run=RunControl(
            solver=solver,
            end_time=steps * COST_DT,
            delta_t=COST_DT,
            write_interval=1.0,
            adjust_time_step=False,
        ),
        coupling=CouplingSettings(mode="none"),
    )
    path = generate_case(case, parent, f"slope_cost_{cell_size:g}", overwrite=True)
    log = run_app(solver, path, timeout=600)
    cpu = [float(m) for m in _EXECUTION_TIME.findall(log.read_text())]
    if len(cpu) != steps:
        raise RuntimeError(f"expected {steps} steps in {log}, found {len(cpu)}")
    n_cells = math.prod(case.cell_counts())
    per_step = (cpu[-1] - cpu[0]) / (steps - 1)
    return {
        "n_cells": n_cells,
        "seconds_per_step": per_step,
        "us_per_cell_step": 1e6 * per_step / n_cells,
    }

"""Signs that a coupled run diverges, watched every macro step so that it stops within a few.

A coupled run that has gone unstable (for example the lagged resolved forcing of a body near
neutral buoyancy, :mod:`coupling.physics.checks`) shows it long before a DEM fault or a fluid
speed above ``run.max_speed``: the bodies' velocities reverse every one or two macro steps at
growing speeds, and the solver, whose step adapts to the Courant number, cuts its step inside
each coupling step so that one macro step costs many times the usual CPU time (one took 25 s
where its neighbours took 0.3 s). :class:`DivergenceWatch` looks for both at the start of each
macro step, with the velocities and the solver's CPU time up to ``t_n``; the coupled driver
turns a finding into :class:`coupling.runs.coupled_driver.CouplingDiverged` (exit 5).
:func:`gradp_bound` is the largest pressure gradient a healthy run of the scene can produce
(the driver's check of the received fields uses it).

Why these bounds
----------------
* Body reversals: a body that reverses its direction (``v_n . v_{n-1} < 0``) twice within the
  last :data:`WINDOW` macro steps, at speeds above :data:`SPEED_FACTOR` times the scene's
  speed scale (the larger of the bodies' terminal velocity and their fastest start,
  :meth:`coupling.runs.coupled_driver.CoupledRun._v_max`) both times. A healthy body does not
  do that: a bounce off the floor or a neighbour reverses it once, at less than its impact
  speed, and a body falling through still water does not exceed its terminal velocity.
* Solver CPU time: the CPU time (not the wall time: the machine may be shared) of the solver
  over one macro step above :data:`CPU_FACTOR` times the median of the steps before (after
  :data:`CPU_WARMUP` steps, the first not counted: it includes the start) and above
  :data:`CPU_MIN_S`.
* Pressure gradient: the hydrostatic gradient of the densest phase ``rho_max g`` (the weight
  of a packed bed is carried by the fluid at most at ``(rho_s - rho_f) g``), the gradient that
  stops fluid moving at the speed scale within one macro step ``rho_f v / dt_m`` and the
  convective one ``rho_f v^2 / h`` and the viscous one ``mu v / h^2`` (``v`` the flow's
  speed scale: the bodies', their spin's surface speed ``|omega| d / 2`` and an inlet's
  velocity, the largest): a healthy run stays within a small multiple of their sum (a body's
  impact peaks in one cell); :data:`GRADP_FACTOR` times the sum is the bound. (Without the
  spin and the viscous term a held sphere spinning in still, gravity-free water was stopped
  as diverged at its first step.)
"""

from __future__ import annotations

import os
from collections import deque

import numpy as np

#: Bodies reversing above this multiple of the speed scale count (see the module docstring).
SPEED_FACTOR = 3.0
#: Macro steps over which two fast reversals stop the run.
WINDOW = 3
#: Solver CPU time of a macro step above this multiple of the median stops the run.
CPU_FACTOR = 20.0
#: ... and above this many seconds.
CPU_MIN_S = 2.0
#: Macro steps of solver CPU time needed before the median counts (after the first).
CPU_WARMUP = 4
#: The pressure-gradient bound is this multiple of the scene's scale (:func:`gradp_bound`).
GRADP_FACTOR = 20.0


def gradp_bound(rho_s, rho_f, g, speed, dt_macro, cell_size, viscosity=0.0):
    """Largest |grad p| (Pa/m) a healthy coupled run of the scene produces (module docstring).

    Parameters
    ----------
    rho_s, rho_f : float
        Solid and water densities, kg/m^3.
    g : float
        Gravity magnitude, m/s^2.
    speed : float
        Speed scale of the flow, m/s: the bodies' speed scale, their spin's surface speed and
        an inlet's velocity, the largest of them.
    dt_macro : float
        Coupling interval, s.
    cell_size : float
        Fluid cell edge, m.
    viscosity : float
        Water's dynamic viscosity, Pa s (the viscous gradient ``mu v / h^2``).
    """
    scale = (
        max(rho_s, rho_f) * g
        + rho_f * speed / dt_macro
        + rho_f * speed * speed / cell_size
        + viscosity * speed / cell_size**2
    )
    return GRADP_FACTOR * scale


def process_cpu_seconds(pid):
    """User + system CPU time of a running process, s (``/proc/<pid>/stat``); None if unknown."""
    try:
        with open(f"/proc/{int(pid)}/stat") as fh:
            text = fh.read()
    except (OSError, TypeError, ValueError):
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    try:
        ticks = int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15)
    except (IndexError, ValueError):
        return None
    return ticks / os.sysconf("SC_CLK_TCK")


def _children(pid):
    """The live child process ids of ``pid`` (``/proc/<pid>/task/*/children``)."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{int(pid)}/task")
    except (OSError, TypeError, ValueError):
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{int(pid)}/task/{tid}/children") as fh:
                out += [int(c) for c in fh.read().split()]
        except (OSError, ValueError):
            continue
    return out


def process_tree_cpu_seconds(pid):
    """User + system CPU time of a running process and all its live descendants, s (the MPI
    ranks under ``mpirun``); None if the process is unknown."""
    total = process_cpu_seconds(pid)
    if total is None:
        return None
    todo, seen = _children(pid), {int(pid)}
    while todo:
        child = todo.pop()
        if child in seen:
            continue
        seen.add(child)
        cpu = process_cpu_seconds(child)
        if cpu is not None:
            total += cpu
            todo += _children(child)
    return total


class DivergenceWatch:
    """Body reversals and solver CPU time of the macro steps so far.

    Parameters
    ----------
    speed_scale : float
        The bodies' speed scale, m/s (> 0).
    """

    def __init__(self, speed_scale):
        self.speed_limit = SPEED_FACTOR * float(speed_scale)
        self._velocity = deque(maxlen=WINDOW + 1)  # user-order (B, 3) arrays
        self._cpu = []  # solver CPU time of each macro step, s
        self._cpu_last = None

    def bodies(self, velocity):
        """Take the bodies' velocities at the start of a macro step; return a finding or None.

        Parameters
        ----------
        velocity : ndarray, shape (B, 3)
            Velocities in user order, m/s (a change of B starts the history again).

        Returns
        -------
        str or None
            What was seen (the body's user index, its last velocities), or None.
        """
        v = np.array(velocity, dtype=np.float64)
        if self._velocity and self._velocity[-1].shape != v.shape:
            self._velocity.clear()
        self._velocity.append(v)
        if len(self._velocity) < 3:
            return None
        hist = np.stack(self._velocity)  # (k, B, 3)
        speed = np.sqrt(np.einsum("kbi,kbi->kb", hist, hist))
        dots = np.einsum("kbi,kbi->kb", hist[1:], hist[:-1])
        fast = (speed[1:] > self.speed_limit) & (speed[:-1] > self.speed_limit)
        count = ((dots < 0.0) & fast).sum(axis=0)
        bad = np.flatnonzero(count >= 2)
        if bad.size == 0:
            return None
        b = int(bad[np.argmax(speed[-1, bad])])
        seen = ", ".join(f"{x[b, 2]:.3g}" for x in hist)
        return (
            f"body {b} reversed its direction {int(count[b])} times in the last "
            f"{hist.shape[0] - 1} macro steps at speeds above {self.speed_limit:.3g} m/s "
            f"({SPEED_FACTOR:g} x the scene's speed scale; its vertical velocities {seen} m/s): "
            "a growing oscillation of the coupling"
        )

    def solver_cpu(self, seconds):
        """Take the solver's total CPU time at the start of a macro step (s, or None when
        unknown); return a finding about the step just done, or None."""
        if seconds is None:
            return None
        last, self._cpu_last = self._cpu_last, float(seconds)
        if last is None:
            return None
        step = self._cpu_last - last
        done = self._cpu[1:]  # the first step includes the solver's start
        self._cpu.append(step)
        if len(done) < CPU_WARMUP:
            return None
        median = float(np.median(done))
        if step > max(CPU_FACTOR * median, CPU_MIN_S):
            return (
                f"demInterFoam took {step:.3g} s of CPU time for the last macro step, "
                f"{step / max(median, 1e-300):.3g} x the median {median:.3g} s of the steps before "
                f"(limit {CPU_FACTOR:g} x and {CPU_MIN_S:g} s): it is cutting its time step inside "
                "the coupling step, the fluid is diverging"
            )
        return None

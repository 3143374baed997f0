"""The fluid forces of a DEM run behind one interface, and the DEM advance that uses them.

A :class:`FluidForces` sets the fluid loads on a :class:`dem.simulation.Simulation`
(:meth:`FluidForces.apply`) and says how many DEM steps those loads hold for
(:meth:`FluidForces.steps_until`); :func:`advance_to` steps a simulation to a time with them,
looking for a stop signal between chunks. The run loop (:mod:`coupling.runs.loop`) thus never
asks which fluid a scene has:

* ``fluid = "none"``: :class:`NoFluid`, no loads, chunks of :data:`STEPS_PER_CHECK` steps;
* ``fluid = "quiescent"``: :class:`coupling.physics.quiescent.QuiescentFluid`, buoyancy, drag
  and added mass of still water, refreshed every :data:`QUIESCENT_EVERY` steps;
* ``fluid = "coupled"``: the exchange with the fluid solver, whose loads come from the fluid
  fields of each macro step (:mod:`coupling.runs.coupled_driver`).

:func:`fluid_forces` builds the first two from a scene.
"""

from __future__ import annotations

import math
from typing import Protocol

#: DEM steps between checks for a stop signal (dry runs).
STEPS_PER_CHECK = 200
#: DEM steps between quiescent-water load updates: a lag far below the particles' response time.
QUIESCENT_EVERY = 10


class FluidForces(Protocol):
    """The fluid's side of a DEM advance."""

    def apply(self, sim):
        """Set the fluid loads on ``sim`` (``Simulation.set_fluid_loads``) for the next steps."""

    def steps_until(self, sim, t_end):
        """DEM steps to take with the loads just applied towards ``t_end`` (s); 0 once there."""


class NoFluid:
    """``fluid = "none"``: no loads; chunks of at most ``every`` steps between signal checks."""

    def __init__(self, every=STEPS_PER_CHECK):
        self.every = int(every)

    def apply(self, sim):
        """Nothing to set: a dry run."""

    def steps_until(self, sim, t_end):
        """The steps left to ``t_end`` (rounded to whole steps), at most :attr:`every`."""
        n = int(math.floor((t_end - sim.time) / sim.dt + 0.5))
        return min(n, self.every) if n > 0 else 0


def advance_to(sim, fluid, t_end, signals):
    """Advance ``sim`` to ``t_end`` (s) with the loads of ``fluid`` (a :class:`FluidForces`).

    Between chunks of :meth:`FluidForces.steps_until` steps the loads are applied again and
    ``signals.signum`` is looked at; returns True if a stop signal came first (the simulation
    then stands after the chunk it was in), else False.
    """
    while True:
        n = fluid.steps_until(sim, t_end)
        if n <= 0:
            return False
        fluid.apply(sim)
        sim.step(n)
        if signals.signum is not None:
            return True


def fluid_forces(scene):
    """The :class:`FluidForces` of a scene whose fluid is ``"none"`` or ``"quiescent"``."""
    if scene.fluid == "none":
        return NoFluid()
    if scene.fluid != "quiescent":
        raise ValueError(f"fluid = {scene.fluid!r}: the coupled driver owns its fluid forces")
    from coupling.physics.quiescent import QuiescentFluid

    fp = scene.fluid_properties
    return QuiescentFluid(
        water_level=fp.water_level,
        density=fp.density,
        viscosity=fp.viscosity,
        air_density=fp.air_density,
        air_viscosity=fp.air_viscosity,
        drag_law=fp.drag_law,
        added_mass=fp.added_mass,
        eps="local",
        every=QUIESCENT_EVERY,
    )

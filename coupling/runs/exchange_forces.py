"""The fluid forces of a coupled run, unresolved or resolved, behind one interface.

At the start of each macro step the coupled driver (:mod:`coupling.runs.coupled_driver`) reads
the fluid's fields of ``t_n`` and maps its bodies (:class:`Received`); the exchange forces then

* :meth:`apply` set the bodies' fluid loads on the simulation for the macro step and return
  the drag coefficients the step's message to the fluid carries, and
* :meth:`solid_fields` give the solid fraction and solid velocity that message sends,

so the driver never asks which mode the scene has. :class:`UnresolvedExchange`
(``coupled.mode = "unresolved"``): drag ``beta (u - v)`` (implicit in the DEM) and
``-V grad p`` from :class:`coupling.physics.drag.CoupledFluidForces`, and the floored solid
fraction of the void-fraction map. :class:`ResolvedExchange` (``"resolved"``): the
direct-forcing reaction and torque of :class:`coupling.physics.resolved_forces.ResolvedForces`,
no drag coefficient (``beta = 0``), and the unfloored solid fraction and rigid velocity (with
the bodies' spin, :attr:`sends_spin`) of its forcing map. These are the coupled counterparts
of :class:`coupling.runs.fluid_forces.FluidForces`, whose loads need no fluid message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coupling.physics.void_fraction import EpsFloorResult, body_volumes
from dem.state import to_user_order


@dataclass
class Received:
    """The fluid's message of one macro step, with the map of the bodies at its time.

    Attributes
    ----------
    fields : dict of str to ndarray
        The fluid's cell fields (``U`` (C, 3) m/s, ``gradp`` (C, 3) Pa/m, ``alpha.water``
        (C,), ``solidForcing`` (C, 3) N/m^3 in resolved mode, ...).
    vf : coupling.physics.void_fraction.VoidFraction
        The run's void-fraction map maker.
    cell_map : coupling.physics.void_fraction.CellMap
        The map of the bodies as they are now.
    eps : ndarray, shape (C,)
        The floored fluid fraction of that map.
    """

    fields: dict
    vf: object
    cell_map: object
    eps: np.ndarray


class UnresolvedExchange:
    """Unresolved coupling: drag and pressure-gradient force from the mapped fluid fields.

    Parameters
    ----------
    forces : coupling.physics.drag.CoupledFluidForces
    """

    #: the message carries no body spin
    sends_spin = False

    def __init__(self, forces):
        self.forces = forces

    def checkpoint_meta(self):
        """Nothing: the drag of a macro step depends on that step's fields and state only."""
        return {}

    def resumed(self, meta):
        """Nothing to take back (:meth:`checkpoint_meta`)."""

    def apply(self, sim, received):
        """Set the loads of the macro step on ``sim``.

        Returns
        -------
        beta : ndarray, shape (B,)
            The drag law's coefficients, kg/s, in user order (for the message's Ksl).
        record : dict
            Entries for the macro step's history (none here).
        """
        f = received.fields
        loads = self.forces.apply(
            sim, received.cell_map, f["U"], f["gradp"], f["alpha.water"], received.eps
        )
        return to_user_order(loads["beta_drag"], sim.bodies.body_id), {}

    def solid_fields(self, sim, vf, floor, us, velocity, angular_velocity=None):
        """The message's solid fraction and solid velocity: the map's floored ``floor``
        (:class:`coupling.physics.void_fraction.EpsFloorResult`) and the beta-weighted
        ``us`` (C, 3), m/s, unchanged."""
        return floor, us


class ResolvedExchange:
    """Resolved coupling: the direct-forcing reaction on each body.

    Parameters
    ----------
    resolved : coupling.physics.resolved_forces.ResolvedForces
    """

    #: the message's rigid velocity includes the bodies' spin
    sends_spin = True

    def __init__(self, resolved):
        self.resolved = resolved

    def checkpoint_meta(self):
        """The forcing's history (the velocities sent one and two exchanges ago): without it a
        resumed run's first forces differ from the straight run's."""
        return {"resolved_history": self.resolved.history_state()}

    def resumed(self, meta):
        """Take the forcing's history from a checkpoint's meta (if it has one)."""
        self.resolved.restore_history(meta.get("resolved_history", {}))

    def apply(self, sim, received):
        """Set the force and torque of the macro step on ``sim`` (no drag coefficient).

        Returns
        -------
        beta : ndarray, shape (B,)
            Zeros (no Ksl in resolved mode).
        record : dict
            ``resolved_force`` and ``resolved_torque``: their sums over the bodies, N and N m.
        """
        rf, vf, fields = self.resolved, received.vf, received.fields
        ids = sim.bodies.body_id
        volume = body_volumes(sim.bodies.diameter)
        fmap, forced = rf.forcing_map(vf, sim)
        force = rf.force(fmap, forced, volume, ids, fields)
        lever = rf.lever(vf, sim)
        torque = rf.torque(fmap, forced, lever, ids, fields)
        sim.set_fluid_loads(
            force=to_user_order(force, ids),
            torque=to_user_order(torque, ids),
            beta=np.zeros(sim.bodies.n),
        )
        record = {
            "resolved_force": [float(x) for x in force.sum(axis=0)],
            "resolved_torque": [float(x) for x in torque.sum(axis=0)],
        }
        return np.zeros(sim.bodies.n), record

    def solid_fields(self, sim, vf, floor, us, velocity, angular_velocity=None):
        """The forcing map's unfloored solid fraction (as an
        :class:`coupling.physics.void_fraction.EpsFloorResult` with no floor) and the rigid
        velocity (C, 3), m/s, of bodies moving at ``velocity`` (B, 3), m/s, and spinning at
        ``angular_velocity`` (B, 3), rad/s (``sim``'s order); ``floor`` and ``us`` are not
        used."""
        rf = self.resolved
        fmap, forced = rf.forcing_map(vf, sim)
        lever = rf.lever(vf, sim)
        alpha, us = rf.solid_fields(
            fmap, forced, velocity, vf.grid.cell_volume, angular_velocity, lever
        )
        rf.sent(velocity, sim.bodies.body_id, angular_velocity)
        return EpsFloorResult(1.0 - alpha, alpha, 0.0, 0.0, 0), us

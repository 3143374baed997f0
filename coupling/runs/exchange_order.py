"""Serial or concurrent: the order of the DEM's advance and its message in a coupled macro step.

The coupled driver (:mod:`coupling.runs.coupled_driver`) reads the fluid's fields of ``t_n``
and sets the bodies' loads; then the run's order object advances the DEM over the macro step
and sends the particle fields (:meth:`SerialOrder.dem_step`, :meth:`ConcurrentOrder.dem_step`):

* :class:`SerialOrder` (default): the DEM advances ``m`` steps one at a time, averaging each
  body's velocity (and, for resolved forcing, spin) over them, then sends the fields of
  ``t_n+1`` (the step's drag coefficients and mean velocities); the fluid advances while the
  DEM waits.
* :class:`ConcurrentOrder` (``coupled.concurrent``): the message of ``t_n+1`` goes out as soon
  as the DEM reaches it, before the fluid's fields of ``t_n+1`` are read, so the fluid and the
  DEM advance at once; the fluid sees the particles one macro step late and Ksl two. The
  coefficients a message carries go into the checkpoint (:meth:`ConcurrentOrder.checkpoint_meta`)
  so that a resumed run sends the same message.

Both say when a stop signal may stop the run (:meth:`may_stop`) and whether the DEM and the
fluid overlap (:attr:`overlapped`, for :func:`coupling.runs.coupled_driver.coupling_loss`).
"""

from __future__ import annotations

import time

import numpy as np


class SerialOrder:
    """The DEM advances, then sends; the fluid then advances while the DEM waits."""

    #: the DEM and the fluid take turns
    overlapped = False

    def may_stop(self, n):
        """True: a stop signal stops the run at the start of any macro step ``n``."""
        return True

    def checkpoint_meta(self):
        """Nothing to add to a checkpoint."""
        return {}

    def resumed(self, meta):
        """Nothing to take from a checkpoint's ``meta``."""

    def dem_step(self, run, n, rec, sim, vf, beta_user, u, ends, solver):
        """Advance the DEM over macro step ``n`` and send message ``n`` (the fields of t_n+1).

        Parameters
        ----------
        run : coupling.runs.coupled_driver.CoupledRun
        n : int
            Macro step.
        rec : dict
            The step's history record (``dem_s`` and the message's entries are added).
        sim : dem.simulation.Simulation
        vf : coupling.physics.void_fraction.VoidFraction
        beta_user : ndarray, shape (B,)
            The step's drag coefficients, kg/s, user order.
        u : ndarray, shape (C, 3)
            The fluid velocity of the step, m/s.
        ends : coupling.foam.exchange endpoints
        solver : coupling.foam.runner.LongRunningSolver
        """
        clock = time.monotonic
        t = clock()
        spin = run.exchange_forces.sends_spin
        v_sum = np.zeros((sim.bodies.n, 3))
        w_sum = np.zeros((sim.bodies.n, 3))
        for _ in range(run.n_sub):
            sim.step(1)
            v_sum[sim.bodies.body_id] += sim.bodies.velocity
            if spin:  # the spin the forcing holds the fluid at
                w_sum[sim.bodies.body_id] += sim.bodies.omega_world()
        rec["dem_s"] = clock() - t
        ids = sim.bodies.body_id
        v_mean = v_sum[ids] / run.n_sub
        w_mean = w_sum[ids] / run.n_sub
        beta = beta_user[ids]
        keep = run.dem.check_domain(sim)  # run.stop_on_leave: the fluid mesh ends there
        if keep is not None:  # bodies were removed: the per-body arrays follow
            v_mean, w_mean, beta = v_mean[keep], w_mean[keep], beta[keep]
        run.send(n, rec, sim, vf, beta, v_mean, u, ends, w_mean if spin else None)


class ConcurrentOrder:
    """The DEM sends the fields of t_n+1 as soon as it reaches t_n+1 (``coupled.concurrent``).

    Attributes
    ----------
    sent_ahead : int or None
        The macro step whose message went out at the end of the step before it.
    beta_sent : ndarray, shape (B,), or None
        The drag coefficients (user order) that message carried.
    """

    #: the DEM and the fluid advance at once
    overlapped = True

    def __init__(self):
        self.sent_ahead = None
        self.beta_sent = None

    def may_stop(self, n):
        """False while message ``n``, sent ahead, is being worked on: stop one step later."""
        return self.sent_ahead != n

    def checkpoint_meta(self):
        """``beta_sent``: message n carries (or, after a stop, would carry) the coefficients
        of step n-1."""
        if self.beta_sent is None:
            return {}
        return {"beta_sent": [float(b) for b in self.beta_sent]}

    def resumed(self, meta):
        """Take the coefficients of the checkpoint's message (if it has them)."""
        if "beta_sent" in meta:
            self.beta_sent = np.asarray(meta["beta_sent"], dtype=np.float64)

    def dem_step(self, run, n, rec, sim, vf, beta_user, u, ends, solver):
        """The DEM part of a pipelined macro step (parameters as :meth:`SerialOrder.dem_step`).

        The particle fields of t_n+1 (the bodies' solid fraction and velocity there, Ksl from
        this step's drag coefficients ``beta_user``, user order) go out as soon as the DEM
        reaches t_n+1, before the fluid's fields of t_n+1 are read: the fluid finds its next
        message waiting and never waits for the mapping. Message n itself goes out here only
        when the step before did not send it (the first step, a resumed run: from the
        coefficients in the checkpoint, or after a step that stopped early); a pending
        SIGINT/SIGTERM, bodies removed from the domain or a deposit at rest
        (``time.until_rest``: :meth:`coupling.runs.coupled_driver.CoupledRun.at_rest`) keep
        the next message back, so that the run can stop, or map again, at t_n+1.
        """
        clock = time.monotonic
        if self.sent_ahead != n:
            beta = beta_user if self.beta_sent is None else self.beta_sent
            ids = sim.bodies.body_id
            run.send(n, rec, sim, vf, beta[ids], sim.bodies.velocity.copy(), u, ends)
        t = clock()
        sim.step(run.n_sub)
        rec["dem_s"] = clock() - t
        keep = run.dem.check_domain(sim)  # run.stop_on_leave; the next step maps what is left
        # (removed bodies renumber the rest: the next message then takes its own step's)
        self.beta_sent = beta_user if keep is None else None
        ahead = (
            n + 1 < run.n_macro
            and keep is None
            and run.dem.signals.signum is None
            and not run.at_rest(n + 1, sim)
        )
        if ahead:
            t = clock()
            ends.outgoing.wait_taken(n, run.exchange_timeout, peer=solver)
            rec["fluid_wait_s"] += clock() - t
            ids = sim.bodies.body_id
            run.send(n + 1, rec, sim, vf, beta_user[ids], sim.bodies.velocity.copy(), u, ends)
        self.sent_ahead = n + 1 if ahead else None

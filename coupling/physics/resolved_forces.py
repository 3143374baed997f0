"""Resolved coupling: the solid fields sent to the fluid and the fluid force on each body.

In resolved mode (``coupled.mode = "resolved"``, bodies spanning many cells) demInterFoam
drives the fluid in each cell towards the rigid-body velocity ``Us`` with an implicit direct
forcing ``f = K_df (Us - U)`` (N/m^3), ``K_df = A0 min(alpha_s / (1 - alpha_s), r_max)`` with
``A0`` the momentum diagonal, so that a cell ends at ``(1 - alpha_s) U* + alpha_s Us``
(volume-fraction weighting; the solver's ``UEqn.H``). This module builds the fields the
fluid needs and turns the solver's answer into body forces.

Forcing map
-----------
The solid fraction that drives the forcing is the exact sphere-cell overlap
(:class:`coupling.physics.void_fraction.CellMap`, ``"exact"``) of the member spheres grown by
``shift * h`` (``h`` the cell size, ``shift`` = :data:`SURFACE_SHIFT`), clipped to [0, 1],
*without* the eps floor of the unresolved modes (the floor moves solid volume from full
cells into the fluid around them). Why grow it: with volume-fraction weighting the no-slip
surface the fluid sees lies inside the body. In a 1-D shear flow over a plane wall cut by a
cell at solid fraction ``s`` (full cells held at the wall velocity, steady viscous balance
``u_0 = (1 - s) (u_-1 + u_1) / 2``) the linear profile extrapolates to zero at
``-(1/2 - s/2 + s^2) / (1 + s) h`` from the true wall, between ``-0.328 h`` and ``-h/2``;
its mean over ``s`` is ``-(2 ln 2 - 1) h = -0.386 h``. Growing the spheres by that mean puts
the effective surface at the true one to within ``-0.114 h .. +0.058 h`` whatever the
alignment (tested in ``tests/coupling/test_validation_resolved_settling.py``). The shift
is derived from that model, not fitted: with it (and the momentum predictor, below) the
settling sphere of the validation comes within -0.1 % / +7.7 % of its reference at 4 / 8 cells
per diameter (``docs/bench/resolved_settling.md``). Buoyancy uses the true body volume;
the forced (grown) volume carries the inside fluid.

Body force
----------
The fictitious fluid in the forced region of body b obeys ``d/dt P_b = T_b + F_forcing``
(``T_b`` the traction of the outside fluid's dynamic pressure ``p_rgh`` and viscous stress),
so the hydrodynamic force is ::

    F_b = V_f gather_b(solidForcing) + rho_b V_f (Us_b^(n-1) - Us_b^(n-2)) / dt_m
          - rho_b V_b g

with ``solidForcing = K_df (U - Us) / alpha_s`` the forcing's force on the solid per unit
forced volume (the solver's mean over the macro step), ``V_f`` the forced volume, the middle
term the rate of change of the inside fluid's momentum (the forcing moved it from the target
sent two exchanges ago to the one sent last), and the last the buoyancy of the hydrostatic
``rho g h`` that ``p_rgh`` leaves out, exact for the true volume ``V_b``. ``rho_b`` is the
fluid density gathered over the body (``alpha.water`` mixes water and air). Newton's third
law holds by construction: the fluid receives minus the first term.

Torque (the paper's eq. 12)
---------------------------
The same balance for angular momentum about the body's centre ``X_b``: with ``r`` the lever
arm of a map entry (its cell centre minus ``X_b``, minimum image across periodic sides) ::

    T_b = V_f sum_k w_k r_k x solidForcing_k + I_f (omega_b^(n-1) - omega_b^(n-2)) / dt_m

``w_k`` the map's weights and ``I_f = rho_b V_f sum_k w_k (|r_k|^2 1 - r_k r_k^T)`` the
forced fluid's inertia tensor about the centre; buoyancy acts at the centre of volume and
adds none. The rigid velocity sent to a cell is then that of the body's motion at the cell
centre, ``v_b + omega_b x r_k`` (volume-weighted over the bodies in the cell), so a spinning
body drags the fluid round and the fluid brakes it.

Before this module the force was ``V_b gather(-grad p + div tau)`` (the solver's
``forceDensity``) with a penalty ``K = 10 alpha_s rho / dt``: in the viscous settling test the
penalty was weaker than the viscous coupling of the cells (``mu / h^2 > rho / dt``), the fluid
inside the sphere lagged it, the cell-weighted stress divergence missed most of the drag and
the sphere accelerated through its terminal velocity until the run diverged
(``docs/coupling_validation.md``). The driver also solves the momentum predictor in resolved
mode (:meth:`coupling.runs.coupled_driver.CoupledRun.fluid_case`): without it three pressure
correctors leave the viscous coupling of the forced cells unconverged (at 8 cells per
diameter the sphere settled 9 % slower than with it; 12 correctors came within 1.4 %).
"""

from __future__ import annotations

import math

import numpy as np

from dem.state import to_user_order

#: Growth of the forcing map's spheres, in cells: the mean inward offset of the no-slip
#: surface of volume-fraction forcing, 2 ln 2 - 1 (module docstring).
SURFACE_SHIFT = 2.0 * math.log(2.0) - 1.0


def lever_arms(cell_map, grid, centre):
    """Cell centre minus body centre of every map entry, m.

    Parameters
    ----------
    cell_map : coupling.physics.void_fraction.CellMap
    grid : coupling.physics.void_fraction.UniformGrid
    centre : ndarray, shape (n_bodies, 3)
        Body centres (internal order), m.

    Returns
    -------
    ndarray, shape (nnz, 3)
        Lever arms, the minimum image along the grid's periodic axes.
    """
    n = grid.shape
    c = np.asarray(cell_map.cell, dtype=np.int64)
    ijk = np.stack([c % n[0], (c // n[0]) % n[1], c // (n[0] * n[1])], axis=1)
    rows = _entry_rows(cell_map)
    r = grid.origin + (ijk + 0.5) * grid.spacing - np.asarray(centre, dtype=np.float64)[rows]
    for a in np.flatnonzero(grid.periodic):
        length = grid.spacing[a] * n[a]
        r[:, a] -= length * np.rint(r[:, a] / length)
    return r


def _entry_rows(cell_map):
    return np.repeat(np.arange(cell_map.n_bodies), np.diff(cell_map.body_start))


def _row_sums(cell_map, values):
    """Per-body sums of per-entry values (nnz, k) -> (n_bodies, k)."""
    out = np.zeros((cell_map.n_bodies, values.shape[1]))
    np.add.at(out, _entry_rows(cell_map), values)
    return out


def rigid_velocity(cell_map, body_volume, velocity, angular_velocity=None, lever=None):
    """Volume-weighted mean rigid-body velocity in each cell, m/s, zero in fluid cells.

    Parameters
    ----------
    cell_map : coupling.physics.void_fraction.CellMap
    body_volume : ndarray, shape (n_bodies,)
        Mapped volumes, m^3.
    velocity : ndarray, shape (n_bodies, 3)
        Body velocities (internal order), m/s.
    angular_velocity : ndarray, shape (n_bodies, 3), optional
        World-frame angular velocities, rad/s; with ``lever`` each entry moves at
        ``v + omega x r``.
    lever : ndarray, shape (nnz, 3), optional
        :func:`lever_arms` of the map, m.

    Returns
    -------
    ndarray, shape (n_cells, 3)
    """
    vol = np.asarray(body_volume, dtype=np.float64)
    vel = np.asarray(velocity, dtype=np.float64)
    if angular_velocity is not None and lever is not None:
        rows = _entry_rows(cell_map)
        w = (vol[rows] * cell_map.weight)[:, None]
        entry = vel[rows] + np.cross(np.asarray(angular_velocity, dtype=np.float64)[rows], lever)
        us = np.zeros((cell_map.n_cells, 3))
        np.add.at(us, cell_map.cell, w * entry)
    else:
        us = cell_map.scatter(vol[:, None] * vel)
    vs = cell_map.scatter(vol)
    has = vs > 0.0
    us[has] /= vs[has, None]
    us[~has] = 0.0
    return us


class ResolvedForces:
    """Forcing map, solid fields and body forces of resolved mode, macro step by macro step.

    Parameters
    ----------
    water_density, air_density : float
        Densities of the two phases, kg/m^3 (mixed by ``alpha.water``).
    gravity : sequence of 3 float
        Gravity vector, m/s^2.
    dt_macro : float
        Coupling interval, s.
    shift : float
        Growth of the member spheres in the forcing map, in cells (>= 0); default
        :data:`SURFACE_SHIFT`.

    Attributes
    ----------
    last : dict
        Parts of the last force (user order, N, each (n_bodies, 3)): ``"forcing"``,
        ``"inertia"``, ``"buoyancy"``.
    """

    def __init__(self, water_density, air_density, gravity, dt_macro, shift=SURFACE_SHIFT):
        self.rho_w = float(water_density)
        self.rho_a = float(air_density)
        self.g = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.dt_macro = float(dt_macro)
        self.shift = float(shift)
        if not self.shift >= 0.0:
            raise ValueError(f"shift must be >= 0 cells, got {shift}")
        self._targets = None  # Us sent two and one exchanges ago, user order
        self._spins = None  # the same for the angular velocities
        self._cached = None  # (step count, map, volumes) of the last forcing map
        self._lever = None  # (map, lever arms) of the last forcing map
        self.last = {}

    def forcing_map(self, vf, sim):
        """The map of the grown bodies and their forced volumes (internal order).

        Parameters
        ----------
        vf : coupling.physics.void_fraction.VoidFraction
            The ``"exact"`` mapper of the run.
        sim : dem.simulation.Simulation

        Returns
        -------
        cell_map : coupling.physics.void_fraction.CellMap
        volume : ndarray, shape (n_bodies,)
            Forced volume of each body, m^3: ``pi / 6 (d + 2 shift h)^3`` for one-sphere
            bodies, the sampled volume of the grown union for clumps.

        The map built at the end of a macro step is the one the next step starts from: it
        is kept and returned again while the DEM has not stepped (``sim.n_steps``).
        """
        key = (int(sim.n_steps), self.shift)
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1], self._cached[2]
        h = float(np.cbrt(vf.grid.cell_volume))
        grow = self.shift * h
        first = sim.spheres.first
        radius = sim.spheres.radius + grow
        single = np.diff(first) == 1
        target = np.full(single.shape[0], -vf.grid.cell_volume)  # -1 cell: use the sampled
        target[single] = math.pi / 6.0 * (2.0 * radius[first[:-1][single]]) ** 3
        cmap = vf.build(sim.sph_pos, radius, first, target)
        volume = np.where(single, target, vf.last_sampled)
        self._cached = (key, cmap, volume)
        return cmap, volume

    def lever(self, vf, sim):
        """Lever arms (nnz, 3), m, of the current forcing map, kept with it: the map of the end
        of a macro step is the next step's start map, so its arms are computed once."""
        cmap, _ = self.forcing_map(vf, sim)
        if self._lever is None or self._lever[0] is not cmap:
            self._lever = (cmap, lever_arms(cmap, vf.grid, sim.bodies.position))
        return self._lever[1]

    @staticmethod
    def solid_fields(cell_map, volume, velocity, cell_volume, angular_velocity=None, lever=None):
        """``alphaSolid`` (clipped to [0, 1], no floor) and ``Us`` for the fluid.

        Parameters
        ----------
        cell_map : coupling.physics.void_fraction.CellMap
            The forcing map (:meth:`forcing_map`).
        volume : ndarray, shape (n_bodies,)
            Forced volumes, m^3.
        velocity : ndarray, shape (n_bodies, 3)
            Body velocities to hold the fluid at (internal order), m/s.
        cell_volume : float
            m^3.
        angular_velocity, lever : ndarray, optional
            World angular velocities (n_bodies, 3), rad/s, and the map's lever arms
            (:func:`lever_arms`): ``Us`` then includes the rotation.

        Returns
        -------
        alpha_solid : ndarray, shape (n_cells,)
        us : ndarray, shape (n_cells, 3)
        """
        alpha = np.clip(cell_map.scatter(np.asarray(volume)) / float(cell_volume), 0.0, 1.0)
        return alpha, rigid_velocity(cell_map, volume, velocity, angular_velocity, lever)

    def force(self, cell_map, forced_volume, body_volume, body_id, fields):
        """Hydrodynamic force on each body at the start of the macro step, N.

        Parameters
        ----------
        cell_map : coupling.physics.void_fraction.CellMap
            The forcing map now (the mask the fluid held during its last advance).
        forced_volume : ndarray, shape (n_bodies,)
            Forced volumes, m^3 (:meth:`forcing_map`).
        body_volume : ndarray, shape (n_bodies,)
            True body volumes, m^3.
        body_id : ndarray of int, shape (n_bodies,)
            User id of each internal body.
        fields : dict of str to ndarray
            The solver's message: ``solidForcing`` (n_cells, 3), ``alpha.water`` (n_cells,)
            and ``U`` (n_cells, 3; at the first call, after a resume and when bodies were
            removed, the inside fluid's velocity stands for the targets sent before).

        Returns
        -------
        ndarray, shape (n_bodies, 3)
            Force in internal order.
        """
        v_f = np.asarray(forced_volume, dtype=np.float64)
        v_b = np.asarray(body_volume, dtype=np.float64)
        ids = np.asarray(body_id)
        if self._targets is None or self._targets[0].shape[0] != ids.shape[0]:
            # first step, or bodies were removed: the inside fluid's velocity stands in
            u0 = to_user_order(cell_map.gather(fields["U"]), ids)
            self._targets = [u0, u0.copy()]
        alpha_w = np.clip(fields["alpha.water"], 0.0, 1.0)
        rho = cell_map.gather(self.rho_a + (self.rho_w - self.rho_a) * alpha_w)
        forcing = v_f[:, None] * cell_map.gather(fields["solidForcing"])
        dv = (self._targets[1] - self._targets[0])[ids]
        inertia = (rho * v_f)[:, None] * dv / self.dt_macro
        buoyancy = -(rho * v_b)[:, None] * self.g[None, :]
        self.last = {
            "forcing": to_user_order(forcing, ids),
            "inertia": to_user_order(inertia, ids),
            "buoyancy": to_user_order(buoyancy, ids),
        }
        return forcing + inertia + buoyancy

    def torque(self, cell_map, forced_volume, lever, body_id, fields):
        """Hydrodynamic torque on each body about its centre at the start of the step, N m.

        Parameters
        ----------
        cell_map : coupling.physics.void_fraction.CellMap
            The forcing map now.
        forced_volume : ndarray, shape (n_bodies,)
            Forced volumes, m^3.
        lever : ndarray, shape (nnz, 3)
            :func:`lever_arms` of ``cell_map``, m.
        body_id : ndarray of int, shape (n_bodies,)
        fields : dict of str to ndarray
            ``solidForcing`` (n_cells, 3), ``alpha.water`` (n_cells,) and ``U`` (n_cells, 3;
            at the first call, and when bodies were removed, the inside fluid's mean spin
            stands for the spins sent before).

        Returns
        -------
        ndarray, shape (n_bodies, 3)
            Torque in internal order (module docstring); the parts go to ``last``
            (``"torque_forcing"``, ``"torque_inertia"``, user order).
        """
        v_f = np.asarray(forced_volume, dtype=np.float64)
        ids = np.asarray(body_id)
        w = cell_map.weight[:, None]
        arm = np.cross(lever, fields["solidForcing"][cell_map.cell])
        forcing = v_f[:, None] * _row_sums(cell_map, w * arm)
        alpha_w = np.clip(fields["alpha.water"], 0.0, 1.0)
        rho = cell_map.gather(self.rho_a + (self.rho_w - self.rho_a) * alpha_w)
        # the forced fluid's inertia tensor about the centre, (n_bodies, 3, 3)
        r2 = np.einsum("ki,ki->k", lever, lever)
        outer = r2[:, None, None] * np.eye(3)[None] - lever[:, :, None] * lever[:, None, :]
        rows = _entry_rows(cell_map)
        inertia_t = np.zeros((cell_map.n_bodies, 3, 3))
        np.add.at(inertia_t, rows, cell_map.weight[:, None, None] * outer)
        inertia_t *= (rho * v_f)[:, None, None]
        if self._spins is None or self._spins[0].shape[0] != ids.shape[0]:
            # first step, or bodies were removed: the inside fluid's mean spin stands in
            # for the spins sent before (I_f omega = its angular momentum)
            mom = _row_sums(cell_map, w * np.cross(lever, fields["U"][cell_map.cell]))
            mom *= (rho * v_f)[:, None]
            spin = np.zeros_like(mom)
            ok = np.abs(np.linalg.det(inertia_t)) > 0.0
            spin[ok] = np.linalg.solve(inertia_t[ok], mom[ok][:, :, None])[:, :, 0]
            self._spins = [to_user_order(spin, ids), to_user_order(spin, ids)]
        dw = (self._spins[1] - self._spins[0])[ids]
        inertia = np.einsum("bij,bj->bi", inertia_t, dw) / self.dt_macro
        self.last["torque_forcing"] = to_user_order(forcing, ids)
        self.last["torque_inertia"] = to_user_order(inertia, ids)
        return forcing + inertia

    def history_state(self):
        """What the next forces depend on besides the fields: the rigid velocities (and spins)
        sent one and two exchanges ago, user order, as plain lists (a checkpoint's meta).

        Returns
        -------
        dict
            ``{"targets": [(B, 3), (B, 3)], "spins": ...}`` as nested lists; entries that
            were never set are absent.
        """
        out = {}
        if self._targets is not None:
            out["targets"] = [a.tolist() for a in self._targets]
        if self._spins is not None:
            out["spins"] = [a.tolist() for a in self._spins]
        return out

    def restore_history(self, state):
        """Take back :meth:`history_state` (a resumed run goes on as the straight one)."""
        if "targets" in state:
            self._targets = [np.asarray(a, dtype=np.float64) for a in state["targets"]]
        if "spins" in state:
            self._spins = [np.asarray(a, dtype=np.float64) for a in state["spins"]]

    def sent(self, velocity, body_id, angular_velocity=None):
        """Record the body velocities (and angular velocities) sent this macro step, in
        internal order."""
        ids = np.asarray(body_id)
        v = to_user_order(np.asarray(velocity, dtype=np.float64), ids)
        same = self._targets is not None and self._targets[1].shape == v.shape
        self._targets = [self._targets[1] if same else v, v]
        w = np.zeros_like(v) if angular_velocity is None else angular_velocity
        w = to_user_order(np.asarray(w, dtype=np.float64), ids)
        same = self._spins is not None and self._spins[1].shape == w.shape
        self._spins = [self._spins[1] if same else w, w]

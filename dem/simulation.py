"""The DEM simulation object: owns the arrays and advances them step by step.

One step (velocity Verlet with the rotational splitting of :mod:`dem.integrator`)::

    kick(dt/2) -> drift(dt) -> walls/gate update -> place member spheres ->
    rebuild the neighbour list if any sphere moved more than skin/2 (spatial sort every
    ``sort_every`` rebuilds) -> contact forces (pairs; walls only for the spheres that were
    within a skin of them at the last rebuild) -> body loads and kick(dt/2) in one pass

The contact loops read the spheres from one packed array (``sph_state``, see
:data:`dem.integrator.STATE_COLUMNS`) and add into one (S, 6) load array that the gather
zeroes as it reads. With several threads the pair loop runs one contiguous range of spheres
per thread (ranges of equal work, :func:`dem.contact.pair_chunks`), so results do not depend
on the thread schedule. What follows from the list and the bodies (ranges, wall candidates,
packed radius and mass) is recomputed whenever those arrays are replaced: after a rebuild, a
spatial sort or a checkpoint restore.

Fluid coupling enters through per-body arrays in user order: an explicit force and torque,
and an implicit linear drag ``beta (u - v)`` (see :meth:`Simulation.set_fluid_loads`).

Removing bodies (:meth:`Simulation.remove_bodies`, for ``run.stop_on_leave = "remove"``)
deletes them from every array; the contact history of the pairs left is kept. Two orders
then exist: ``bodies.body_id`` is the *user order of the bodies present* (renumbered
0..B-1 after each removal, relative order kept), which every per-body argument and result
uses (loads, :meth:`bodies_outside`); the *original order* of all N bodies the run started
with is what :meth:`snapshot` returns (NaN rows for removed bodies), with the removal times
in :attr:`Simulation.removed_at` and the static data in :attr:`Simulation.user_static`.
"""

import math

import numba
import numpy as np

from dem.contact import pair_chunks, pair_elastic_energy, pair_forces
from dem.integrator import drift, gather_and_kick, kick, place_spheres
from dem.neighbours import VerletList
from dem.state import to_user_order
from dem.walls import wall_candidates, wall_elastic_energy, wall_forces, wall_laws, wall_table


class ParticleFault(RuntimeError):
    """A body got a non-finite state or a speed above the physical bound."""

    def __init__(self, message, body_id, step, time):
        super().__init__(message)
        self.body_id = body_id
        self.step = step
        self.time = time


class Simulation:
    """A DEM run of rigid bodies made of spheres.

    Parameters
    ----------
    bodies : dem.state.BodyState
    spheres : dem.state.SphereTable
    material : dem.material.ContactMaterial
    dt : float
        Time step, s.
    domain_lower, domain_upper : array_like, shape (3,)
        Box used for the cell grid and the periodic y bounds, m.
    walls : sequence of dem.walls.Wall
    gravity : array_like, shape (3,)
        m/s^2.
    periodic_y : bool
        Periodic boundaries along y between the domain's y bounds.
    skin : float
        Verlet skin, m.
    sort_every : int
        Spatial sort of bodies every this many neighbour-list rebuilds (0 = never).
    max_speed : float
        A body faster than this (m/s), or with a non-finite velocity, raises ParticleFault.
    n_threads : int, optional
        Numba threads for the kernels. Default: 1 below 20,000 spheres (thread launches cost
        more than they save there), else all of Numba's threads.
    """

    def __init__(
        self,
        bodies,
        spheres,
        material,
        dt,
        domain_lower,
        domain_upper,
        walls=(),
        gravity=(0.0, 0.0, -9.81),
        periodic_y=False,
        skin=None,
        sort_every=20,
        max_speed=50.0,
        n_threads=None,
    ):
        self.bodies = bodies
        self.spheres = spheres
        self.material = material
        self.dt = float(dt)
        self.lower = np.asarray(domain_lower, dtype=np.float64)
        self.upper = np.asarray(domain_upper, dtype=np.float64)
        self.walls = list(walls)
        self.wall_table = wall_table(self.walls)
        #: contact law of each wall against the particles, (W, 6) (dem.walls.wall_laws)
        self.wall_law = wall_laws(self.walls, material)
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self.period_y = float(self.upper[1] - self.lower[1]) if periodic_y else 0.0
        self.law = material.law_parameters()
        max_d = 2.0 * float(spheres.radius.max())
        self.skin = 0.1 * max_d if skin is None else float(skin)
        self.sort_every = int(sort_every)
        self.max_speed = float(max_speed)
        self.time = 0.0
        self.n_steps = 0
        h_width = 6 if material.rolling_friction > 0.0 else 3
        self.neighbours = VerletList(
            self.lower, self.upper, max_d, self.skin, self.period_y, h_width
        )
        n_b, n_s = bodies.n, spheres.n
        if n_threads is None:
            n_threads = 1 if n_s < 20000 else numba.config.NUMBA_NUM_THREADS
        self.n_threads = max(1, min(int(n_threads), numba.config.NUMBA_NUM_THREADS))
        # sphere load accumulators (zero between steps) and the per-chunk spill slots of
        # the pair loop (dem.contact.pair_forces); one chunk per thread
        self.sph_loads = np.zeros((n_s, 6))
        self.spill_loads = np.zeros((self.n_threads, n_s if self.n_threads > 1 else 0, 6))
        self.spill_top = np.full(self.n_threads, -1, dtype=np.int64)
        self.speed_sq = np.zeros(n_b)
        self._derived_key = None
        self.wall_hist = np.zeros((n_s, len(self.walls), h_width))
        self.sph_pos = np.zeros((n_s, 3))
        # sphere centre, velocity and angular velocity packed with radius and body mass for
        # the contact loops (dem.integrator.STATE_COLUMNS); refilled by every placement.
        # sph_vel and sph_omega are views into it.
        self.sph_state = np.zeros((n_s, 12))
        self.force = np.zeros((n_b, 3))
        self.torque = np.zeros((n_b, 3))
        self.ext_force = np.zeros((n_b, 3))
        self.ext_torque = np.zeros((n_b, 3))
        self.beta = np.zeros(n_b)
        self.fluid_vel = np.zeros((n_b, 3))
        self._builds_since_sort = 0
        #: per original body: simulated time it was removed at, s (NaN: still in)
        self.removed_at = np.full(n_b, np.nan)
        #: diameter, mass and shape of all original bodies, in original order
        self.user_static = {
            "diameter": self._in_user_order(bodies.diameter),
            "mass": self._in_user_order(bodies.mass),
            "shape": self._in_user_order(bodies.shape),
        }
        self._update_walls()
        previous = numba.get_num_threads()
        numba.set_num_threads(self.n_threads)
        try:
            self._place()
            if self.sort_every > 0:
                self._spatial_sort()  # memory order = space order from the first step
            self.neighbours.build(self.sph_pos, self.spheres.radius, self.spheres.body)
            self._refresh_derived()
            self._compute_forces()
        finally:
            numba.set_num_threads(previous)

    @property
    def sph_vel(self):
        """Sphere velocities, world frame, m/s: (S, 3) view into ``sph_state``."""
        return self.sph_state[:, 4:7]

    @sph_vel.setter
    def sph_vel(self, value):
        self.sph_state[:, 4:7] = value

    @property
    def sph_omega(self):
        """Sphere angular velocities, world frame, rad/s: (S, 3) view into ``sph_state``."""
        return self.sph_state[:, 8:11]

    @sph_omega.setter
    def sph_omega(self, value):
        self.sph_state[:, 8:11] = value

    # ----------------------------------------------------------------- stepping
    def step(self, n=1):
        """Advance ``n`` time steps."""
        previous = numba.get_num_threads()
        numba.set_num_threads(self.n_threads)
        try:
            self._step(n)
        finally:
            numba.set_num_threads(previous)

    def _step(self, n):
        b = self.bodies
        half = 0.5 * self.dt
        nl = self.neighbours
        for _ in range(n):
            self._refresh_derived()
            kick(
                half,
                b.velocity,
                b.omega_body,
                b.quaternion,
                self.force,
                self.torque,
                b.mass,
                b.inertia,
                self.gravity,
                self.beta,
                self.fluid_vel,
            )
            drift(
                self.dt,
                b.position,
                b.velocity,
                b.quaternion,
                b.omega_body,
                b.inertia,
                self.period_y,
                self.lower[1],
            )
            self.n_steps += 1
            self.time = self.n_steps * self.dt
            self._update_walls()
            self._place()
            if nl.needs_rebuild(self.sph_pos):
                self._rebuild()
                self._refresh_derived()
            self._compute_forces(half)
            self._check_state()

    def run_until(self, t_end):
        """Advance until ``time >= t_end`` (to within half a step)."""
        n = int(math.floor((t_end - self.time) / self.dt + 0.5))
        if n > 0:
            self.step(n)

    # ----------------------------------------------------------------- internals
    def _update_walls(self):
        for w, wall in enumerate(self.walls):
            self.wall_table[w, 12] = 1.0 if self.time < wall.remove_at else 0.0

    def _place(self):
        b, s = self.bodies, self.spheres
        place_spheres(
            b.position,
            b.velocity,
            b.quaternion,
            b.omega_body,
            s.first,
            s.offset,
            self.sph_pos,
            self.sph_state,
        )

    def _refresh_derived(self):
        """Recompute what follows from the list, the bodies and the walls when they changed
        (after a rebuild, a spatial sort or a checkpoint restore): per-sphere masses, the
        work ranges of the pair loop and the spheres near each wall."""
        b, s, nl = self.bodies, self.spheres, self.neighbours
        key = (nl.row_start, nl.ref_pos, s.body, s.radius, b.mass, self.wall_table)
        old = self._derived_key
        if old is not None and all(x is y for x, y in zip(key, old, strict=True)):
            return
        self._derived_key = key
        self.sph_state[:, 3] = s.radius
        self.sph_state[:, 7] = b.mass[s.body]
        self.chunks = pair_chunks(nl.row_start, self.n_threads)
        if self.walls:
            ref = nl.ref_pos if nl.ref_pos is not None else self.sph_pos
            self.wall_spheres, self.wall_near = wall_candidates(
                self.wall_table, ref, s.radius, nl.skin, self.wall_hist
            )

    def _compute_forces(self, half_dt=0.0):
        """Contact loads on the bodies, then a kick by ``half_dt`` (0: loads only)."""
        b, s = self.bodies, self.spheres
        nl = self.neighbours
        pair_forces(
            nl.row_start,
            nl.neighbours,
            nl.hist,
            self.sph_state,
            self.law,
            self.dt,
            self.period_y,
            self.chunks,
            self.sph_loads,
            self.spill_loads,
            self.spill_top,
        )
        if self.walls:
            wall_forces(
                self.wall_table,
                self.wall_law,
                self.wall_hist,
                self.wall_spheres,
                self.wall_near,
                self.sph_state,
                self.law,
                self.dt,
                self.sph_loads,
            )
        gather_and_kick(
            half_dt,
            s.first,
            self.sph_pos,
            self.sph_loads,
            self.spill_loads,
            self.chunks[1:],
            self.spill_top,
            self.ext_force,
            self.ext_torque,
            self.force,
            self.torque,
            b.position,
            b.velocity,
            b.quaternion,
            b.omega_body,
            b.mass,
            b.inertia,
            self.gravity,
            self.beta,
            self.fluid_vel,
            self.speed_sq,
        )

    def _rebuild(self):
        s = self.spheres
        new_index = None
        self._builds_since_sort += 1
        if self.sort_every > 0 and self._builds_since_sort >= self.sort_every:
            new_index = self._spatial_sort()
            self._builds_since_sort = 0
        self.neighbours.build(self.sph_pos, s.radius, s.body, new_index)

    def _spatial_sort(self):
        """Reorder bodies (and their spheres) by cell; return each old sphere's new index."""
        b, s = self.bodies, self.spheres
        nl = self.neighbours
        n = nl.cutoff_n_cells
        rel = (b.position - nl.lower) * nl.cutoff_inv_cell
        c = np.clip(np.floor(rel).astype(np.int64), 0, n - 1)
        key = (c[:, 2] * n[1] + c[:, 1]) * n[0] + c[:, 0]
        order = np.argsort(key, kind="stable")
        if np.array_equal(order, np.arange(b.n)):
            return None
        counts = np.diff(s.first)
        sph_order = (
            np.concatenate([np.arange(s.first[k], s.first[k + 1]) for k in order])
            if s.n != b.n
            else order.copy()
        )
        new_index = np.empty(s.n, dtype=np.int64)
        new_index[sph_order] = np.arange(s.n)
        b.permute(order)
        new_counts = counts[order]
        s.first = np.zeros(b.n + 1, dtype=np.int64)
        np.cumsum(new_counts, out=s.first[1:])
        s.body = np.repeat(np.arange(b.n, dtype=np.int32), new_counts)
        s.offset = np.ascontiguousarray(s.offset[sph_order])
        s.radius = np.ascontiguousarray(s.radius[sph_order])
        for name in ("force", "torque", "ext_force", "ext_torque", "beta", "fluid_vel"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))
        self.wall_hist = np.ascontiguousarray(self.wall_hist[sph_order])
        self._place()
        return new_index

    def _check_state(self):
        v2 = self.speed_sq
        k = int(np.argmax(v2))
        if not v2[k] <= self.max_speed**2:
            bid = int(self.bodies.body_id[k])
            state = (
                f"position {self.bodies.position[k]}, velocity {self.bodies.velocity[k]}, "
                f"force {self.force[k]}"
            )
            raise ParticleFault(
                f"body {bid} has speed {math.sqrt(v2[k]):.4g} m/s (bound {self.max_speed} m/s)"
                f" at step {self.n_steps}, t = {self.time:.6g} s: {state}",
                bid,
                self.n_steps,
                self.time,
            )

    # ----------------------------------------------------------------- user-order views
    def _in_user_order(self, arr):
        return to_user_order(arr, self.bodies.body_id)

    @property
    def n_original(self):
        """Number of bodies the run started with (present and removed)."""
        return self.removed_at.shape[0]

    def original_ids(self, user_ids=None):
        """Original ids of bodies given in the user order of the bodies present (all present
        bodies by default)."""
        present = np.flatnonzero(np.isnan(self.removed_at))
        return present if user_ids is None else present[np.asarray(user_ids, dtype=np.int64)]

    def snapshot(self):
        """Body state in original order: dict of position, velocity, quaternion,
        angular_velocity (world frame), each (N, k); rows of removed bodies are NaN."""
        b = self.bodies
        out = {
            "position": self._in_user_order(b.position),
            "velocity": self._in_user_order(b.velocity),
            "quaternion": self._in_user_order(b.quaternion),
            "angular_velocity": self._in_user_order(b.omega_world()),
        }
        if self.n_original == b.n:
            return out
        present = self.original_ids()
        for key, value in out.items():
            full = np.full((self.n_original, value.shape[1]), np.nan)
            full[present] = value
            out[key] = full
        return out

    def remove_bodies(self, user_ids):
        """Delete bodies from the simulation, keeping the contact history of the others.

        Parameters
        ----------
        user_ids : array_like of int
            Bodies to remove, in the user order of the bodies present (as
            :meth:`bodies_outside` returns them).

        Returns
        -------
        ndarray of bool, shape (B_old,)
            Which bodies were kept, in the internal order before the removal (per-body arrays
            of that order are filtered with it).
        """
        b, s, nl = self.bodies, self.spheres, self.neighbours
        user_ids = np.unique(np.asarray(user_ids, dtype=np.int64))
        keep = ~np.isin(b.body_id, user_ids)
        if keep.all():
            return keep
        if not keep.any():
            raise ValueError("cannot remove every body of a simulation")
        self.removed_at[self.original_ids(user_ids)] = self.time
        counts = np.diff(s.first)
        keep_s = np.repeat(keep, counts)
        b.permute(np.flatnonzero(keep))
        b.body_id = np.argsort(np.argsort(b.body_id, kind="stable")).astype(np.int64)
        new_counts = counts[keep]
        s.first = np.zeros(b.n + 1, dtype=np.int64)
        np.cumsum(new_counts, out=s.first[1:])
        s.body = np.repeat(np.arange(b.n, dtype=np.int32), new_counts)
        s.offset = np.ascontiguousarray(s.offset[keep_s])
        s.radius = np.ascontiguousarray(s.radius[keep_s])
        names = ("force", "torque", "ext_force", "ext_torque", "beta", "fluid_vel", "speed_sq")
        for name in names:
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[keep]))
        for name in ("wall_hist", "sph_pos", "sph_state"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[keep_s]))
        n_s = s.n
        self.sph_loads = np.zeros((n_s, 6))
        self.spill_loads = np.zeros((self.n_threads, n_s if self.n_threads > 1 else 0, 6))
        # the half list minus the pairs of removed spheres: renumbering keeps the order, so
        # rows stay sorted and i < j holds
        new_index = np.cumsum(keep_s) - 1
        rows = np.repeat(np.arange(keep_s.shape[0]), np.diff(nl.row_start))
        ok = keep_s[rows] & keep_s[nl.neighbours]
        start = np.zeros(n_s + 1, dtype=np.int64)
        np.cumsum(np.bincount(new_index[rows[ok]], minlength=n_s), out=start[1:])
        nl.neighbours = np.ascontiguousarray(new_index[nl.neighbours[ok]].astype(np.int32))
        nl.hist = np.ascontiguousarray(nl.hist[ok])
        nl.row_start = start
        nl.ref_pos = np.ascontiguousarray(nl.ref_pos[keep_s])
        self._derived_key = None
        self._refresh_derived()
        return keep

    def set_fluid_loads(self, force=None, torque=None, beta=None, fluid_velocity=None):
        """Set per-body fluid loads, arrays in user order.

        Parameters
        ----------
        force, torque : ndarray, shape (B, 3), optional
            Explicit force (N) and torque (N m).
        beta : ndarray, shape (B,), optional
            Implicit drag coefficient, kg/s: the drag ``beta (u - v)`` is integrated
            implicitly in every half kick.
        fluid_velocity : ndarray, shape (B, 3), optional
            u, m/s.
        """
        ids = self.bodies.body_id
        # the totals of the last force evaluation feed the next half kick: update them too
        if force is not None:
            new = np.asarray(force)[ids]
            self.force += new - self.ext_force
            self.ext_force[:] = new
        if torque is not None:
            new = np.asarray(torque)[ids]
            self.torque += new - self.ext_torque
            self.ext_torque[:] = new
        if beta is not None:
            self.beta[:] = np.asarray(beta)[ids]
        if fluid_velocity is not None:
            self.fluid_vel[:] = np.asarray(fluid_velocity)[ids]

    def bodies_outside(self, margin=0.0):
        """User ids (of the bodies present) of bodies whose centre is outside the domain
        (non-periodic axes), by more than ``margin`` (m)."""
        p = self.bodies.position
        out = np.any((p < self.lower - margin) | (p > self.upper + margin), axis=1)
        if self.period_y > 0.0:
            out = np.any(
                np.delete((p < self.lower - margin) | (p > self.upper + margin), 1, axis=1),
                axis=1,
            )
        return np.sort(self.bodies.body_id[out])

    def kinetic_energy(self):
        """Translational plus rotational kinetic energy of all bodies, J."""
        b = self.bodies
        trans = 0.5 * np.sum(b.mass * np.sum(b.velocity**2, axis=1))
        rot = 0.5 * np.sum(b.inertia * b.omega_body**2)
        return float(trans + rot)

    def elastic_energy(self):
        """Hertz normal elastic energy stored in all contacts (pairs and walls), J."""
        nl, s = self.neighbours, self.spheres
        e_star = self.material.effective_modulus
        total = pair_elastic_energy(
            nl.row_start, nl.neighbours, self.sph_pos, s.radius, e_star, self.period_y
        )
        if self.walls:
            total += wall_elastic_energy(
                self.wall_table, self.sph_pos, s.radius, np.ascontiguousarray(self.wall_law[:, 0])
            )
        return float(total)

    def potential_energy(self):
        """Gravitational potential energy relative to the origin, J."""
        return float(-np.sum(self.bodies.mass * (self.bodies.position @ self.gravity)))

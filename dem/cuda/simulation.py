"""``CudaSimulation``: a bed of plain spheres advanced on a CUDA device.

Same step as :class:`dem.simulation.Simulation` (velocity Verlet with the exact rotation of
an isotropic body)::

    kick(dt/2) + drift(dt) + placement + rebuild test      (dem.cuda.motion, one kernel)
    walls' removal times (host)
    read the flags (host; the one synchronisation of a step)
    rebuild the cell and neighbour lists if a sphere moved more than skin/2, with a spatial
    sort every ``sort_every`` rebuilds                      (dem.cuda.cells)
    contact loads (pairs and plane walls) + kick(dt/2)     (dem.cuda.forces, one kernel)

All per-sphere arrays stay on the device; the host reads four flags per step and copies
state only for :meth:`CudaSimulation.snapshot` and the energies. A speed above the bound
(or NaN) found by the force kernel of step k is reported when the flags are read next: in
step k + 1 (after its drift), or at the end of :meth:`CudaSimulation.step`.

Limits: plain spheres only (one sphere per body at its centre; clumps run on the CPU
``Simulation``), plane walls only (rectangles and the gate plate are not supported; a plane
with a removal time is, and so is a wall material: :func:`dem.walls.wall_laws`).
"""

import math

import numpy as np
from numba import cuda

from dem.cuda.cells import (
    FLAG_FAULT,
    FLAG_OVERFLOW,
    FLAG_REBUILD,
    CellGrid,
    find_neighbours,
)
from dem.cuda.forces import contact_loads
from dem.cuda.motion import copy_positions, kick_drift_place, place
from dem.cuda.target import DEFAULT_BLOCK, blocks, permute_last_axis, permute_rows
from dem.neighbours import VerletList
from dem.quaternion import rotate_vectors
from dem.simulation import ParticleFault
from dem.walls import wall_laws, wall_table


def _check_plain_spheres(bodies, spheres, walls):
    n = bodies.n
    if spheres.n != n or not np.array_equal(spheres.first, np.arange(n + 1)):
        raise ValueError(
            f"CudaSimulation runs plain spheres only (one sphere per body); got {spheres.n} "
            f"spheres in {n} bodies: run clumps with dem.simulation.Simulation"
        )
    # the sphere template's offset is round-off (~1e-17 d): anything below 1e-9 r is zero
    if np.any(np.abs(spheres.offset) > 1e-9 * spheres.radius[:, None]):
        raise ValueError("CudaSimulation: every sphere must sit at its body's centre of mass")
    for w in walls:
        if w.kind != "plane":
            raise ValueError(
                f"CudaSimulation supports plane walls only; wall {w.name!r} is a {w.kind}"
            )


class CudaSimulation:
    """A DEM run of plain spheres on a CUDA device (or the CUDA simulator).

    Parameters
    ----------
    bodies : dem.state.BodyState
        One body per sphere (copied to the device; this object is left as it is).
    spheres : dem.state.SphereTable
        One sphere per body, offset zero.
    material : dem.material.ContactMaterial
    dt : float
        Time step, s.
    domain_lower, domain_upper : array_like, shape (3,)
        Box of the cell grid and the periodic y bounds, m.
    walls : sequence of dem.walls.Wall
        Planes only (with their materials, as on the CPU path).
    gravity : array_like, shape (3,)
        m/s^2.
    periodic_y : bool
        Periodic boundaries along y between the domain's y bounds.
    skin : float, optional
        Verlet skin, m (default: 0.1 of the largest diameter, as the CPU path).
    sort_every : int
        Spatial sort (by cell) every this many neighbour-list rebuilds (0 = never).
    max_speed : float
        A sphere faster than this (m/s), or with a non-finite velocity, raises
        :class:`dem.simulation.ParticleFault`.
    max_neighbours : int
        Initial width of the neighbour rows; widened automatically when a row is longer.
    block : int
        Threads per block.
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
        max_neighbours=16,
        block=DEFAULT_BLOCK,
    ):
        walls = list(walls)
        _check_plain_spheres(bodies, spheres, walls)
        self.material = material
        self.dt = float(dt)
        self.lower = np.asarray(domain_lower, dtype=np.float64)
        self.upper = np.asarray(domain_upper, dtype=np.float64)
        self.walls = walls
        self.period_y = float(self.upper[1] - self.lower[1]) if periodic_y else 0.0
        max_d = 2.0 * float(spheres.radius.max())
        self.skin = 0.1 * max_d if skin is None else float(skin)
        self.sort_every = int(sort_every)
        self.max_speed = float(max_speed)
        self.block = int(block)
        self.time = 0.0
        self.n_steps = 0
        self.n_builds = 0
        self.n_sorts = 0
        self._builds_since_sort = 0
        n = bodies.n
        self.n = n
        self._cfg = blocks(n, self.block)
        h_width = 6 if material.rolling_friction > 0.0 else 3
        self.history_width = h_width
        # the CPU path's grid (its checks on the periodic width and the cell cap included)
        grid = VerletList(self.lower, self.upper, max_d, self.skin, self.period_y, h_width)
        self.grid = CellGrid(
            grid.lower, grid.cutoff_inv_cell, grid.cutoff_n_cells, self.period_y, n, self.block
        )

        self._wall_table = wall_table(walls)
        self._wall_active = np.ones(len(walls), dtype=bool)
        self.walls_dev = cuda.to_device(self._wall_table)
        self.wall_law = cuda.to_device(wall_laws(walls, material))
        self.law = cuda.to_device(material.law_parameters())
        self.gravity = cuda.to_device(np.asarray(gravity, dtype=np.float64))

        state = np.zeros((n, 12))
        state[:, 3] = spheres.radius
        state[:, 7] = bodies.mass
        body = np.concatenate(
            [bodies.position, bodies.velocity, bodies.quaternion, bodies.omega_body], axis=1
        )
        props = np.concatenate([bodies.mass[:, None], bodies.inertia], axis=1)
        self.state = cuda.to_device(state)
        self.body = cuda.to_device(np.ascontiguousarray(body))
        self.props = cuda.to_device(np.ascontiguousarray(props))
        self.loads = cuda.to_device(np.zeros((n, 6)))
        self.ext = cuda.to_device(np.zeros((n, 10)))
        self.ref = cuda.to_device(np.zeros((n, 3)))
        self._uid = np.ascontiguousarray(bodies.body_id, dtype=np.int64)
        self.uid = cuda.to_device(self._uid)
        self.wall_hist = cuda.to_device(np.zeros((len(walls), h_width, n)))
        self._zero_flags = np.zeros(4, dtype=np.int64)
        self.flags = cuda.to_device(self._zero_flags)

        self.width = max(1, int(max_neighbours))
        self.n_nbr = cuda.to_device(np.zeros(n, dtype=np.int32))
        self.key = cuda.to_device(np.full((self.width, n), -1, dtype=np.int64))
        self.hist = cuda.to_device(np.zeros((self.width, h_width, n)))
        self._alloc_spare()

        self._update_walls()
        place[self._cfg](self.body, self.state)
        self._build(sort=self.sort_every > 0)
        self._forces(0.0)

    # ----------------------------------------------------------------- stepping
    def step(self, n=1):
        """Advance ``n`` time steps."""
        half = 0.5 * self.dt
        limit_sq = (0.5 * self.skin) ** 2
        for _ in range(n):
            kick_drift_place[self._cfg](
                half, self.dt, self.body, self.props, self.loads, self.ext, self.gravity,
                self.period_y, self.lower[1], self.state, self.ref, limit_sq, self.flags,
            )  # fmt: skip
            self.n_steps += 1
            self.time = self.n_steps * self.dt
            self._update_walls()
            flags = self.flags.copy_to_host()
            if flags[FLAG_FAULT]:
                self._raise_fault(flags, self.n_steps - 1)
            if flags[FLAG_REBUILD]:
                self._rebuild()
            self._forces(half)
        flags = self.flags.copy_to_host()
        if flags[FLAG_FAULT]:
            self._raise_fault(flags, self.n_steps)

    def run_until(self, t_end):
        """Advance until ``time >= t_end`` (to within half a step)."""
        n = int(math.floor((t_end - self.time) / self.dt + 0.5))
        if n > 0:
            self.step(n)

    # ----------------------------------------------------------------- internals
    def _forces(self, half_dt):
        contact_loads[self._cfg](
            self.state, self.nbr, self.n_nbr, self.hist, self.walls_dev, self.wall_law,
            self.wall_hist, self.law, self.dt, self.period_y, half_dt, self.body, self.props,
            self.ext, self.gravity, self.loads, self.max_speed**2, self.flags,
        )  # fmt: skip

    def _update_walls(self):
        if not self.walls:
            return
        active = np.array([self.time < w.remove_at for w in self.walls])
        if not np.array_equal(active, self._wall_active):
            self._wall_active = active
            self._wall_table[:, 12] = active.astype(np.float64)
            self.walls_dev = cuda.to_device(self._wall_table)

    def _alloc_spare(self):
        n, w, h = self.n, self.width, self.history_width
        self.nbr = cuda.device_array((w, n), dtype=np.int32)
        self._spare_n = cuda.device_array(n, dtype=np.int32)
        self._spare_key = cuda.device_array((w, n), dtype=np.int64)
        self._spare_hist = cuda.device_array((w, h, n), dtype=np.float64)

    def _rebuild(self):
        self._builds_since_sort += 1
        sort = self.sort_every > 0 and self._builds_since_sort >= self.sort_every
        if sort:
            self._builds_since_sort = 0
        self._build(sort)

    def _build(self, sort):
        """Cell list, optional spatial sort, neighbour list with the history carried."""
        g = self.grid
        g.bin(self.state)
        if sort:
            self._permute(g.items)
            g.bin(self.state)
            self.n_sorts += 1
        while True:
            find_neighbours[self._cfg](
                self.state, g.lower, g.inv_cell, g.n_cells, g.period_y, self.skin,
                g.cell_start, g.items, self.uid, self.n_nbr, self.key, self.hist,
                self.nbr, self._spare_key, self._spare_n, self._spare_hist, self.flags,
            )  # fmt: skip
            flags = self.flags.copy_to_host()
            longest = int(flags[FLAG_OVERFLOW])
            if longest <= self.width:
                break
            self.width = longest + 4
            self._alloc_spare()
            self.flags.copy_to_device(self._zero_flags)
        self.key, self._spare_key = self._spare_key, self.key
        self.n_nbr, self._spare_n = self._spare_n, self.n_nbr
        self.hist, self._spare_hist = self._spare_hist, self.hist
        if self._spare_key.shape[0] != self.width:
            self._alloc_spare_lists()
        copy_positions[self._cfg](self.state, self.ref)
        self.flags.copy_to_device(self._zero_flags)
        self.n_builds += 1

    def _alloc_spare_lists(self):
        n, w, h = self.n, self.width, self.history_width
        self._spare_key = cuda.device_array((w, n), dtype=np.int64)
        self._spare_hist = cuda.device_array((w, h, n), dtype=np.float64)

    def _permute(self, order):
        """Reorder every per-sphere array: new row k is old row ``order[k]``."""
        for name in ("state", "body", "props", "loads", "ext", "uid", "n_nbr"):
            setattr(self, name, permute_rows(getattr(self, name), order, self.block))
        for name in ("key", "hist", "wall_hist"):
            setattr(self, name, permute_last_axis(getattr(self, name), order, self.block))
        self._uid = self.uid.copy_to_host()

    def _raise_fault(self, flags, step):
        s = int(flags[FLAG_FAULT]) - 1
        body = self.body.copy_to_host()
        loads = self.loads.copy_to_host()
        uid = int(self._uid[s])
        speed = float(np.sqrt(np.sum(body[s, 3:6] ** 2)))
        raise ParticleFault(
            f"body {uid} has speed {speed:.4g} m/s (bound {self.max_speed} m/s) after the "
            f"force evaluation of step {step} (reported at step {self.n_steps}): position "
            f"{body[s, 0:3]}, velocity {body[s, 3:6]}, force {loads[s, 0:3]}",
            uid,
            step,
            step * self.dt,
        )

    # ----------------------------------------------------------------- user-order views
    def _in_user_order(self, arr):
        out = np.empty_like(arr)
        out[self._uid] = arr
        return out

    def snapshot(self):
        """Body state in user order: dict of position, velocity, quaternion, angular_velocity
        (world frame), each (B, k) (as :meth:`dem.simulation.Simulation.snapshot`)."""
        body = self.body.copy_to_host()
        quat = np.ascontiguousarray(body[:, 6:10])
        omega = rotate_vectors(quat, np.ascontiguousarray(body[:, 10:13]))
        return {
            "position": self._in_user_order(body[:, 0:3]),
            "velocity": self._in_user_order(body[:, 3:6]),
            "quaternion": self._in_user_order(quat),
            "angular_velocity": self._in_user_order(omega),
        }

    def set_fluid_loads(self, force=None, torque=None, beta=None, fluid_velocity=None):
        """Set per-body fluid loads, arrays in user order (as
        :meth:`dem.simulation.Simulation.set_fluid_loads`).

        Parameters
        ----------
        force, torque : ndarray, shape (B, 3), optional
            Explicit force (N) and torque (N m).
        beta : ndarray, shape (B,), optional
            Implicit drag coefficient, kg/s.
        fluid_velocity : ndarray, shape (B, 3), optional
            u, m/s.
        """
        ids = self._uid
        ext = self.ext.copy_to_host()
        loads = self.loads.copy_to_host()
        # the totals of the last force evaluation feed the next half kick: update them too
        if force is not None:
            new = np.asarray(force, dtype=np.float64)[ids]
            loads[:, 0:3] += new - ext[:, 0:3]
            ext[:, 0:3] = new
        if torque is not None:
            new = np.asarray(torque, dtype=np.float64)[ids]
            loads[:, 3:6] += new - ext[:, 3:6]
            ext[:, 3:6] = new
        if beta is not None:
            ext[:, 6] = np.asarray(beta, dtype=np.float64)[ids]
        if fluid_velocity is not None:
            ext[:, 7:10] = np.asarray(fluid_velocity, dtype=np.float64)[ids]
        self.ext.copy_to_device(ext)
        self.loads.copy_to_device(loads)

    def kinetic_energy(self):
        """Translational plus rotational kinetic energy of all spheres, J."""
        body = self.body.copy_to_host()
        props = self.props.copy_to_host()
        trans = 0.5 * np.sum(props[:, 0] * np.sum(body[:, 3:6] ** 2, axis=1))
        rot = 0.5 * np.sum(props[:, 1:4] * body[:, 10:13] ** 2)
        return float(trans + rot)

    @property
    def n_pairs(self):
        """Number of listed pairs (each counted once; the device list holds both ways)."""
        return int(self.n_nbr.copy_to_host().sum()) // 2

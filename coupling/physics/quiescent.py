"""``fluid = "quiescent"``: still water below a level, air above, no CFD.

Per body, each DEM step or every ``every`` steps (:meth:`QuiescentFluid.apply`):

* buoyancy: the pressure-gradient force of hydrostatic water and air,
  ``-(rho_w V_sub + rho_a (V - V_sub)) g``; ``V_sub`` is the exact spherical-cap volume of
  each member sphere below the level ``z = water_level`` (z up, gravity along -z),
  ``pi s^2 (3 r - s) / 3`` for a submerged depth s. A cap's centroid lies on the vertical
  through its sphere centre, so a member's buoyancy exerts the torque ``(x_s - X_b) x F_s``
  about the body's centre (zero for a single sphere). Clump members are scaled by
  clump volume / sum of member volumes (overlaps counted once);
* drag against still fluid, ``beta (0 - v)``, from the chosen law of :mod:`coupling.physics.drag`,
  with density and viscosity mixed by the submerged volume fraction (a particle above the
  surface feels air) and the fluid fraction either 1 (``eps="one"``, default: isolated
  particles) or a cheap local estimate (``eps="local"``: the solid fraction of a coarse
  grid of cells of edge ``eps_cell`` (default 4 d_max) over the DEM domain, smoothed by the
  cell-integrated biweight kernel of :mod:`coupling.physics.void_fraction` with width 2 cells and
  read back with the same map, floored at ``eps_min``);
* optional added mass ``m_a = C_a rho V`` (rho the mixture density the body sees), folded
  implicitly into the loads by :func:`coupling.physics.drag.added_mass_loads` (contact forces still
  act on the bare mass).

The loads go through ``Simulation.set_fluid_loads`` in user order
(:meth:`QuiescentFluid.apply`; with :meth:`QuiescentFluid.steps_until` the model is a
:class:`coupling.runs.fluid_forces.FluidForces`); beta is integrated implicitly by the DEM
kick, so the drag is stable for any relaxation time. Between updates (``every > 1``) beta and
the buoyancy are held fixed (lagged by up to ``every - 1`` steps).
"""

from __future__ import annotations

import numpy as np

from coupling.physics.drag import added_mass_loads, drag_beta, mixture_properties
from dem.state import to_user_order


def submerged_cap_volume(z, radius, level):
    """Volume of spheres below the plane ``z = level``, m^3 (exact spherical caps).

    Parameters
    ----------
    z : array_like, shape (S,)
        Sphere centre heights, m.
    radius : array_like, shape (S,)
        m.
    level : float
        Water level, m.
    """
    z = np.asarray(z, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)
    s = np.clip(level - (z - r), 0.0, 2.0 * r)
    return np.pi * s * s * (3.0 * r - s) / 3.0


class QuiescentFluid:
    """Buoyancy, drag and added mass of still water below ``water_level`` (air above).

    Parameters
    ----------
    water_level : float
        m (z up).
    density, viscosity : float
        Water, kg/m^3 and Pa s.
    air_density, air_viscosity : float
        Air, kg/m^3 and Pa s.
    drag_law : str
        One of :data:`coupling.physics.drag.DRAG_LAWS`.
    added_mass : float
        Added-mass coefficient C_a (0 = off).
    eps : str
        ``"one"`` or ``"local"`` (see the module docstring).
    eps_min : float
        Floor of the local estimate.
    eps_cell : float, optional
        Cell edge of the local estimate, m (default 4 d_max).
    every : int
        Recompute the loads every this many DEM steps (:meth:`run`, :meth:`steps_until`).
    """

    def __init__(
        self,
        water_level,
        density=1000.0,
        viscosity=8.9e-4,
        air_density=1.2,
        air_viscosity=1.8e-5,
        drag_law="di_felice",
        added_mass=0.5,
        eps="one",
        eps_min=0.3,
        eps_cell=None,
        every=1,
    ):
        if eps not in ("one", "local"):
            raise ValueError(f"eps must be 'one' or 'local', got {eps!r}")
        if added_mass < 0.0:
            raise ValueError("added_mass must be >= 0")
        if int(every) < 1:
            raise ValueError("every must be >= 1")
        drag_beta(drag_law, 1.0, 0.0, 1.0, 1.0, 1.0)  # raises on an unknown law
        self.water_level = float(water_level)
        self.rho_w = float(density)
        self.mu_w = float(viscosity)
        self.rho_a = float(air_density)
        self.mu_a = float(air_viscosity)
        self.drag_law = drag_law
        self.c_a = float(added_mass)
        self.eps_mode = eps
        self.eps_min = float(eps_min)
        self.eps_cell = eps_cell
        self.every = int(every)
        self._grid = None

    # ----------------------------------------------------------------- loads
    def body_loads(self, sim):
        """Fluid loads of every body in the simulation's internal order.

        Returns
        -------
        dict
            ``force`` (B, 3) N and ``torque`` (B, 3) N m (explicit, added mass folded in),
            ``beta`` (B,) kg/s (folded), ``beta_drag`` (B,) the law's beta,
            ``submerged`` (B,) volume fraction below the level, ``eps`` (B,).
        """
        b, s = sim.bodies, sim.spheres
        n_b = b.n
        counts = np.diff(s.first)
        sph_body = np.repeat(np.arange(n_b), counts)
        r3 = s.radius**3
        volume = np.pi / 6.0 * b.diameter**3
        member_sum = np.bincount(sph_body, weights=r3, minlength=n_b)
        scale = (volume / (4.0 / 3.0 * np.pi * member_sum))[sph_body]
        v_sph = 4.0 / 3.0 * np.pi * r3 * scale
        v_sub = submerged_cap_volume(sim.sph_pos[:, 2], s.radius, self.water_level) * scale
        g = sim.gravity
        # hydrostatic grad p = rho(z) g: member force -(rho_w V_sub + rho_a V_air) g
        weight = self.rho_w * v_sub + self.rho_a * (v_sph - v_sub)
        f_sph = -weight[:, None] * g[None, :]
        force = np.zeros((n_b, 3))
        for k in range(3):
            force[:, k] = np.bincount(sph_body, weights=f_sph[:, k], minlength=n_b)
        torque = np.zeros((n_b, 3))
        if s.n != n_b:
            arm = sim.sph_pos - b.position[sph_body]
            if sim.period_y > 0.0:
                arm[:, 1] -= sim.period_y * np.round(arm[:, 1] / sim.period_y)
            t_sph = np.cross(arm, f_sph)
            for k in range(3):
                torque[:, k] = np.bincount(sph_body, weights=t_sph[:, k], minlength=n_b)
        submerged = np.bincount(sph_body, weights=v_sub, minlength=n_b) / volume
        rho, mu = mixture_properties(submerged, self.rho_w, self.mu_w, self.rho_a, self.mu_a)
        eps = self._eps(sim, volume) if self.eps_mode == "local" else np.ones(n_b)
        speed = np.sqrt(np.einsum("ij,ij->i", b.velocity, b.velocity))
        beta = drag_beta(self.drag_law, b.diameter, speed, eps, rho, mu)
        beta_folded = beta
        if self.c_a > 0.0:
            force, beta_folded = added_mass_loads(force, beta, b.mass, self.c_a * rho * volume, g)
        return {
            "force": force,
            "torque": torque,
            "beta": beta_folded,
            "beta_drag": beta,
            "submerged": submerged,
            "eps": eps,
        }

    def apply(self, sim):
        """Compute the loads and hand them to ``sim.set_fluid_loads`` (user order)."""
        loads = self.body_loads(sim)
        ids = sim.bodies.body_id
        sim.set_fluid_loads(
            force=to_user_order(loads["force"], ids),
            torque=to_user_order(loads["torque"], ids),
            beta=to_user_order(loads["beta"], ids),
            fluid_velocity=np.zeros((sim.bodies.n, 3)),
        )
        return loads

    def steps_until(self, sim, t_end):
        """DEM steps to take with the loads just applied towards ``t_end`` (s): ``every``, or
        the steps left (at least one while more than half a step is left); 0 once there.
        (:class:`coupling.runs.fluid_forces.FluidForces`.)"""
        if not sim.time < t_end - 0.5 * sim.dt:
            return 0
        return max(1, min(self.every, int(round((t_end - sim.time) / sim.dt))))

    def run(self, sim, n_steps):
        """Advance ``n_steps`` DEM steps, re-applying the loads every ``every`` steps."""
        done = 0
        while done < n_steps:
            self.apply(sim)
            k = min(self.every, n_steps - done)
            sim.step(k)
            done += k

    # ----------------------------------------------------------------- local eps
    def _eps(self, sim, volume):
        from coupling.physics.void_fraction import UniformGrid, VoidFraction

        if self._grid is None:
            h = self.eps_cell or 4.0 * float(sim.bodies.diameter.max())
            lo, hi = sim.lower, sim.upper
            shape = np.maximum(np.round((hi - lo) / h).astype(np.int64), 1)
            periodic = (False, sim.period_y > 0.0, False)
            self._grid = UniformGrid.box(lo, hi, shape, periodic)
            self._vf = VoidFraction(
                self._grid,
                "kernel",
                self.eps_min,
                kernel_width=2.0 * float(self._grid.spacing.max()),
            )
        cmap = self._vf.build(
            sim.bodies.position, 0.5 * sim.bodies.diameter, np.arange(sim.bodies.n + 1)
        )
        alpha = self._vf.alpha_solid(cmap, volume)
        eps_cell = np.maximum(1.0 - alpha, self.eps_min)
        return cmap.gather(eps_cell)

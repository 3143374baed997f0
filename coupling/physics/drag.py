"""Fluid forces on particles: drag laws as implicit coefficients, pressure gradient, added mass.

Every drag law here returns ``beta`` (kg/s) such that the drag force on one particle is
``F = beta (u - v)`` (u the fluid velocity seen by the particle, v its velocity), so that
the DEM can integrate it implicitly. Inputs broadcast as numpy arrays: ``d`` the
(volume-equivalent) diameter, m; ``w = |u - v|``, m/s; ``eps`` the fluid fraction; ``rho``
the fluid density, kg/m^3; ``mu`` its dynamic viscosity, Pa s. ``Re = eps rho d w / mu`` is
the particle Reynolds number on the superficial slip velocity (``Re = rho d w / mu`` at
``eps = 1``). Each law is written through ``Cd Re`` (finite at Re = 0), so ``w = 0`` gives the
creeping-flow limit, not a division by zero.

The forces are those of the CFD-DEM formulation with the fluid fraction in the fluid
momentum equation (CFDEM "model A", OpenFOAM's MPPICFoam family): the particle feels the
drag ``beta (u - v)`` *and* the pressure-gradient force ``-V_p grad p`` (which carries the
buoyancy: in hydrostatic water ``grad p = rho_f g``). Per-particle forms of the laws:

``schiller_naumann`` (1933)
    ``Cd = 24 / Re (1 + 0.15 Re^0.687)`` for Re < 1000, 0.44 above;
    ``beta = pi/8 d mu (Cd Re) eps^(1 - chi)``. ``chi=None`` ignores eps entirely
    (isolated-sphere drag, Re on ``w``); with ``chi = 3.65`` it is Wen & Yu (1966).
``di_felice`` (1994)
    ``Cd = (0.63 + 4.8 / sqrt(Re))^2``, ``chi = 3.7 - 0.65 exp(-(1.5 - log10 Re)^2 / 2)``,
    ``beta = pi/8 d mu (Cd Re) eps^(1 - chi)``. Its creeping limit is ``0.96 * 3 pi mu d``
    (``4.8^2 = 23.04`` instead of 24): Dallavalle's drag curve, not Stokes.
``ergun`` (1952) and ``wen_yu`` (1966), blended by ``gidaspow`` (1994)
    Ergun: ``beta = V_p (150 (1 - eps) mu / (eps d^2) + 1.75 rho w / d)`` (the Gidaspow
    two-fluid coefficient ``150 (1-eps)^2 mu / (eps d^2) + 1.75 (1-eps) rho w / d`` divided by
    the particle number density ``(1 - eps) / V_p``); Wen-Yu:
    ``beta = pi/8 d mu (Cd Re) eps^-2.65``. Gidaspow switches at ``eps = 0.8`` (Ergun below);
    the step there (Ergun / Wen-Yu - 1, :func:`gidaspow_jump`) is +15.3 % in the creeping
    limit, +6.1 % at Re = 1, +5.6 % at Re = 10, +73 % at Re = 100 and +273 % at Re = 1000
    (Ergun's 1.75 term dominates). ``blend="smooth"`` uses the arctan switch of Huilin &
    Gidaspow (2003) instead.
``beetstra`` (2007) and ``tang`` (2015)
    Lattice-Boltzmann fits of the normalised drag ``F(phi, Re)`` (``phi = 1 - eps``) for
    monodisperse arrays: ``beta = 3 pi mu d eps F``. Both give Stokes at phi = 0, Re = 0.

:func:`mixture_properties` gives the density and viscosity a particle sees from
``alpha.water`` (linear in both, as interFoam mixes them), so a particle above the surface
feels air. :func:`added_mass_loads` folds an added mass ``C_a rho_f V_p`` into the loads the
DEM accepts today (see its docstring for the discretisation and its limit).
"""

from __future__ import annotations

import numpy as np

#: Re above which the Schiller-Naumann (and Wen-Yu) Cd is constant.
SN_RE_MAX = 1000.0
#: Newton-regime drag coefficient above SN_RE_MAX.
SN_CD_NEWTON = 0.44
#: Wen-Yu voidage exponent of the per-particle force, eps^-(chi) with Re on eps w.
WEN_YU_CHI = 3.65
#: Fluid fraction where Gidaspow's blend switches from Ergun to Wen-Yu.
GIDASPOW_SWITCH = 0.8


def _arrays(*args):
    return [np.asarray(a, dtype=np.float64) for a in args]


def reynolds(d, w, eps, rho, mu):
    """Particle Reynolds number on the superficial slip velocity, ``eps rho d w / mu``."""
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    return eps * rho * d * np.abs(w) / mu


def schiller_naumann_cd_re(re):
    """``Cd Re`` of Schiller-Naumann: ``24 (1 + 0.15 Re^0.687)``, ``0.44 Re`` above 1000."""
    re = np.asarray(re, dtype=np.float64)
    return np.where(re < SN_RE_MAX, 24.0 * (1.0 + 0.15 * re**0.687), SN_CD_NEWTON * re)


def schiller_naumann_cd(re):
    """Schiller-Naumann drag coefficient Cd(Re) (Re > 0)."""
    re = np.asarray(re, dtype=np.float64)
    return schiller_naumann_cd_re(re) / re


def schiller_naumann(d, w, eps, rho, mu, chi=None):
    """Schiller-Naumann drag coefficient beta (kg/s).

    Parameters
    ----------
    d, w, eps, rho, mu : array_like
        Diameter (m), slip speed (m/s), fluid fraction, density (kg/m^3), viscosity (Pa s).
    chi : float or None
        Voidage exponent: None = isolated sphere (eps ignored); else
        ``beta = pi/8 d mu (Cd Re_eps) eps^(1 - chi)`` with ``Re_eps = eps rho d w / mu``.
    """
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    if chi is None:
        re = rho * d * np.abs(w) / mu
        return np.pi / 8.0 * d * mu * schiller_naumann_cd_re(re)
    re = eps * rho * d * np.abs(w) / mu
    return np.pi / 8.0 * d * mu * schiller_naumann_cd_re(re) * eps ** (1.0 - chi)


def di_felice_chi(re):
    """Di Felice's voidage exponent ``3.7 - 0.65 exp(-(1.5 - log10 Re)^2 / 2)``."""
    re = np.maximum(np.asarray(re, dtype=np.float64), 1e-300)
    return 3.7 - 0.65 * np.exp(-0.5 * (1.5 - np.log10(re)) ** 2)


def di_felice_cd_re(re):
    """``Cd Re`` of Di Felice's (Dallavalle's) curve: ``(0.63 sqrt(Re) + 4.8)^2``."""
    re = np.asarray(re, dtype=np.float64)
    return (0.63 * np.sqrt(re) + 4.8) ** 2


def di_felice(d, w, eps, rho, mu):
    """Di Felice (1994) drag coefficient beta (kg/s); see the module docstring."""
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    re = eps * rho * d * np.abs(w) / mu
    return np.pi / 8.0 * d * mu * di_felice_cd_re(re) * eps ** (1.0 - di_felice_chi(re))


def ergun(d, w, eps, rho, mu):
    """Ergun (1952) per-particle drag coefficient beta (kg/s), for dense beds."""
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    vp = np.pi / 6.0 * d**3
    return vp * (150.0 * (1.0 - eps) * mu / (eps * d**2) + 1.75 * rho * np.abs(w) / d)


def wen_yu(d, w, eps, rho, mu):
    """Wen & Yu (1966) per-particle drag coefficient beta (kg/s)."""
    return schiller_naumann(d, w, eps, rho, mu, chi=WEN_YU_CHI)


def gidaspow(d, w, eps, rho, mu, blend="step"):
    """Gidaspow (1994): Ergun below eps = 0.8, Wen-Yu above; beta in kg/s.

    Parameters
    ----------
    blend : str
        ``"step"`` (the original switch, discontinuous: :func:`gidaspow_jump`) or
        ``"smooth"`` (Huilin & Gidaspow 2003:
        ``phi = 1/2 + arctan(262.5 (eps - 0.8)) / pi``, ``beta = phi WY + (1 - phi) Ergun``).
    """
    eps_a = np.asarray(eps, dtype=np.float64)
    e = ergun(d, w, eps, rho, mu)
    y = wen_yu(d, w, eps, rho, mu)
    if blend == "step":
        return np.where(eps_a < GIDASPOW_SWITCH, e, y)
    if blend == "smooth":
        phi = 0.5 + np.arctan(262.5 * (eps_a - GIDASPOW_SWITCH)) / np.pi
        return phi * y + (1.0 - phi) * e
    raise ValueError(f"blend must be 'step' or 'smooth', got {blend!r}")


def gidaspow_jump(d, w, rho, mu):
    """Relative step of the Gidaspow blend at eps = 0.8: Ergun / Wen-Yu - 1 (at the switch)."""
    return ergun(d, w, GIDASPOW_SWITCH, rho, mu) / wen_yu(d, w, GIDASPOW_SWITCH, rho, mu) - 1.0


def beetstra_f(phi, re):
    """Beetstra et al. (2007) normalised drag F(phi, Re) of monodisperse arrays."""
    phi, re = _arrays(phi, re)
    re = np.maximum(re, 1e-12)
    one = 1.0 - phi
    f0 = 10.0 * phi / one**2 + one**2 * (1.0 + 1.5 * np.sqrt(phi))
    num = 1.0 / one + 3.0 * phi * one + 8.4 * re**-0.343
    den = 1.0 + 10.0 ** (3.0 * phi) * re ** (-0.5 * (1.0 + 4.0 * phi))
    return f0 + 0.413 * re / (24.0 * one**2) * num / den


def beetstra(d, w, eps, rho, mu):
    """Beetstra et al. (2007) drag coefficient ``beta = 3 pi mu d eps F`` (kg/s)."""
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    re = eps * rho * d * np.abs(w) / mu
    return 3.0 * np.pi * mu * d * eps * beetstra_f(1.0 - eps, re)


def tang_f(phi, re):
    """Tang et al. (2015) normalised drag F(phi, Re) of monodisperse arrays."""
    phi, re = _arrays(phi, re)
    one = 1.0 - phi
    f0 = 10.0 * phi / one**2 + one**2 * (1.0 + 1.5 * np.sqrt(phi))
    inertial = 0.11 * phi * (1.0 + phi) - 0.00456 / one**4
    inertial = inertial + (0.169 * one + 0.0644 / one**4) * np.maximum(re, 1e-300) ** -0.343
    return f0 + re * inertial


def tang(d, w, eps, rho, mu):
    """Tang et al. (2015) drag coefficient ``beta = 3 pi mu d eps F`` (kg/s)."""
    d, w, eps, rho, mu = _arrays(d, w, eps, rho, mu)
    re = eps * rho * d * np.abs(w) / mu
    return 3.0 * np.pi * mu * d * eps * tang_f(1.0 - eps, re)


#: The laws by scene name (``coupling.scene.schema.DRAG_LAWS``).
DRAG_LAWS = {
    "di_felice": di_felice,
    "schiller_naumann": schiller_naumann,
    "gidaspow": gidaspow,
    "beetstra": beetstra,
    "tang": tang,
}


def drag_beta(law, d, w, eps, rho, mu):
    """beta (kg/s) of the named law (one of :data:`DRAG_LAWS`)."""
    try:
        fn = DRAG_LAWS[law]
    except KeyError:
        raise ValueError(f"unknown drag law {law!r}; choose one of {tuple(DRAG_LAWS)}") from None
    return fn(d, w, eps, rho, mu)


def mixture_properties(alpha_water, rho_water, mu_water, rho_air, mu_air):
    """Density (kg/m^3) and dynamic viscosity (Pa s) of the water/air mixture.

    ``rho = alpha rho_w + (1 - alpha) rho_a`` and the same for mu (interFoam's mixing);
    alpha is clipped to [0, 1].
    """
    a = np.clip(np.asarray(alpha_water, dtype=np.float64), 0.0, 1.0)
    return a * rho_water + (1.0 - a) * rho_air, a * mu_water + (1.0 - a) * mu_air


def pressure_gradient_force(volume, grad_p):
    """``-V_p grad p`` per particle, N, shape (B, 3).

    Parameters
    ----------
    volume : array_like, shape (B,)
        m^3.
    grad_p : array_like, shape (B, 3)
        Pressure gradient at the particles (total pressure, with the hydrostatic part), Pa/m.
    """
    return -np.asarray(volume, dtype=np.float64)[:, None] * np.asarray(grad_p, dtype=np.float64)


def added_mass_loads(force, beta, mass, added_mass, gravity, fluid_acceleration=None):
    """Fold an added mass into the explicit force and implicit beta the DEM integrates.

    The particle equation with added mass ``m_a = C_a rho_f V_p``::

        (m + m_a) dv/dt = F_c + m g + F_f + beta (u - v) + m_a Du/Dt

    (F_c contacts, F_f the other fluid forces). Moving ``-m_a dv/dt`` to the left keeps it
    implicit: no explicit ``dv/dt`` is differenced, so it is stable for any ``m_a / m``
    (an explicit ``m_a (v^n - v^{n-1}) / dt`` is unstable once ``m_a > m``). The DEM kick
    integrates ``m dv/dt = F_c + F_ext + m g + beta' (u - v)``; with ``s = m / (m + m_a)``,
    ``beta' = s beta`` and ``F_ext = s (F_f + m_a Du/Dt) - s m_a g`` it integrates exactly
    the equation above except that contact forces act on ``m`` instead of ``m + m_a`` (the
    added mass is not felt during collisions). A DEM-side ``added_mass`` array (kg, per
    body) in the kick would remove that limit (see the report of this module's author).

    Parameters
    ----------
    force : ndarray, shape (B, 3)
        Explicit fluid force F_f, N.
    beta : ndarray, shape (B,)
        Drag coefficient, kg/s.
    mass : ndarray, shape (B,)
        Body mass, kg.
    added_mass : ndarray, shape (B,)
        m_a, kg.
    gravity : ndarray, shape (3,)
        m/s^2.
    fluid_acceleration : ndarray, shape (B, 3), optional
        Du/Dt at the particles, m/s^2 (zero in still water).

    Returns
    -------
    (ndarray (B, 3), ndarray (B,))
        The force and beta to hand to ``Simulation.set_fluid_loads``.
    """
    m = np.asarray(mass, dtype=np.float64)
    ma = np.asarray(added_mass, dtype=np.float64)
    s = m / (m + ma)
    f = np.asarray(force, dtype=np.float64) - ma[:, None] * np.asarray(gravity)[None, :]
    if fluid_acceleration is not None:
        f = f + ma[:, None] * np.asarray(fluid_acceleration, dtype=np.float64)
    return s[:, None] * f, s * np.asarray(beta, dtype=np.float64)


# --------------------------------------------------------------------------- coupling


def momentum_exchange(cell_map, beta, velocity, cell_volume):
    """Per-cell momentum-exchange coefficient and solid velocity from the particles' beta.

    ``Ksl_c = sum_b beta_b w_bc / V_c`` and ``Us_c = sum_b beta_b w_bc v_b / sum_b beta_b w_bc``
    with the weights of the void-fraction map, so that with ``u_b = cell_map.gather(U)``::

        sum_c Ksl_c V_c (u_c - Us_c) = sum_b beta_b (u_b - v_b)

    i.e. the fluid's reaction is minus the sum of the particle drag forces (to round-off).

    Parameters
    ----------
    cell_map : coupling.physics.void_fraction.CellMap
    beta : ndarray, shape (B,)
        kg/s (the drag law's beta, not the added-mass-folded one).
    velocity : ndarray, shape (B, 3)
        Body velocities, m/s.
    cell_volume : float or ndarray, shape (n_cells,)
        m^3.

    Returns
    -------
    (ndarray (n_cells,), ndarray (n_cells, 3))
        Ksl in kg m^-3 s^-1 and Us in m/s (0 where Ksl = 0).
    """
    beta = np.asarray(beta, dtype=np.float64)
    per_body = np.empty((beta.shape[0], 4))  # one pass over the map: beta and beta v
    per_body[:, 0] = beta
    per_body[:, 1:4] = beta[:, None] * np.asarray(velocity, dtype=np.float64)
    summed = cell_map.scatter(per_body)
    bw = summed[:, 0]
    bv = summed[:, 1:4]
    us = np.divide(bv, bw[:, None], out=np.zeros((bw.shape[0], 3)), where=bw[:, None] > 0.0)
    vol = np.asarray(cell_volume, dtype=np.float64)
    return bw / vol, us


class CoupledFluidForces:
    """Particle loads from the fluid fields of a coupled (unresolved) run, and the reaction.

    Per body (internal order), with the map of the void fraction (``u_b = sum_c w_bc u_c``):
    the fluid velocity, pressure gradient, ``alpha.water`` and eps seen by the body are the
    map's averages; rho and mu follow alpha.water; beta from the law; the explicit force is
    ``-V_p grad p`` (plus the added-mass terms when ``added_mass > 0``).

    Parameters
    ----------
    drag_law : str
        One of :data:`DRAG_LAWS`.
    density, viscosity, air_density, air_viscosity : float
        Water and air, kg/m^3 and Pa s.
    added_mass : float
        C_a (0 = off).
    """

    def __init__(
        self,
        drag_law="di_felice",
        density=1000.0,
        viscosity=8.9e-4,
        air_density=1.2,
        air_viscosity=1.8e-5,
        added_mass=0.0,
    ):
        drag_beta(drag_law, 1.0, 0.0, 1.0, 1.0, 1.0)
        self.drag_law = drag_law
        self.rho_w, self.mu_w = float(density), float(viscosity)
        self.rho_a, self.mu_a = float(air_density), float(air_viscosity)
        self.c_a = float(added_mass)

    def loads(self, sim, cell_map, u, grad_p, alpha_water, eps, fluid_acceleration=None):
        """Loads of every body (internal order) from cell fields.

        Parameters
        ----------
        sim : dem.simulation.Simulation
        cell_map : coupling.physics.void_fraction.CellMap
            Built for ``sim`` (same body order).
        u, grad_p : ndarray, shape (n_cells, 3)
            Fluid velocity (m/s) and total pressure gradient (Pa/m).
        alpha_water, eps : ndarray, shape (n_cells,)
        fluid_acceleration : ndarray, shape (n_cells, 3), optional
            Du/Dt for the added mass, m/s^2.

        Returns
        -------
        dict
            ``force`` (B, 3), ``beta`` (B,) to hand to the DEM, ``beta_drag`` (B,) the law's
            beta (for :func:`momentum_exchange`), ``fluid_velocity`` (B, 3), ``drag``
            (B, 3) = ``beta_drag (u_b - v_b)`` N.
        """
        b = sim.bodies
        # one pass over the map for all eight components (four gathers took 3.5 times as long)
        cells = np.empty((cell_map.n_cells, 8))
        cells[:, 0:3] = u
        cells[:, 3:6] = grad_p
        cells[:, 6] = alpha_water
        cells[:, 7] = eps
        seen = cell_map.gather(cells)
        u_b = np.ascontiguousarray(seen[:, 0:3])
        gp_b = np.ascontiguousarray(seen[:, 3:6])
        a_b = seen[:, 6]
        e_b = np.clip(seen[:, 7], 1e-6, 1.0)
        rho, mu = mixture_properties(a_b, self.rho_w, self.mu_w, self.rho_a, self.mu_a)
        slip = u_b - b.velocity
        speed = np.sqrt(np.einsum("ij,ij->i", slip, slip))
        beta = drag_beta(self.drag_law, b.diameter, speed, e_b, rho, mu)
        volume = np.pi / 6.0 * b.diameter**3
        force = pressure_gradient_force(volume, gp_b)
        beta_dem = beta
        if self.c_a > 0.0:
            acc = None if fluid_acceleration is None else cell_map.gather(fluid_acceleration)
            force, beta_dem = added_mass_loads(
                force, beta, b.mass, self.c_a * rho * volume, sim.gravity, acc
            )
        return {
            "force": force,
            "beta": beta_dem,
            "beta_drag": beta,
            "fluid_velocity": u_b,
            "drag": beta[:, None] * slip,
        }

    def apply(self, sim, cell_map, u, grad_p, alpha_water, eps, fluid_acceleration=None):
        """:meth:`loads`, handed to ``sim.set_fluid_loads`` in user order; returns them."""
        loads = self.loads(sim, cell_map, u, grad_p, alpha_water, eps, fluid_acceleration)
        # imported here: this module is part of the scene schema's (Numba-free) import graph
        from dem.state import to_user_order

        ids = sim.bodies.body_id
        sim.set_fluid_loads(
            force=to_user_order(loads["force"], ids),
            beta=to_user_order(loads["beta"], ids),
            fluid_velocity=to_user_order(loads["fluid_velocity"], ids),
        )
        return loads

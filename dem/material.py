"""Contact-law parameters (the paper's eqs. 14-18) and the safe DEM time step.

The normal law is Hertz: for an overlap ``delta`` between spheres of reduced radius ``R*``

    F_n = 4/3 E* sqrt(R* delta) delta,        E* = E / (2 (1 - nu^2))  (same material)

and its tangent stiffness ``S_n = dF_n/d delta = 2 E* sqrt(R* delta)`` plays the role of the
paper's k_n (eq. 14 gives k_n as a function of the current normal force, which is the same
tangent stiffness written with F_n instead of delta). The tangential spring is
``k_t = s0 S_n`` with ``s0 = 1 / (2 (1 + nu))`` (eq. 15); the dashpots are
``c_n = 2 h sqrt(m* S_n)`` and ``c_t = c_n sqrt(s0)`` (eqs. 16-17), m* from the two bodies'
masses.

Damping mappings ``h(e)``:

* ``"paper"``: eq. 18, ``h = -ln e / sqrt(pi^2 + ln^2 e)``, the damping ratio of a *linear*
  spring-dashpot. With Hertz springs the dashpot grows as delta^(1/4) and the restitution it
  actually produces differs from e (``restitution_from_damping`` computes it: requested
  0.3 / 0.5 / 0.7 / 0.9 give 0.370 / 0.523 / 0.697 / 0.893 with the tension-free contact of
  :mod:`dem.contact`; the paper's own case e = 0.7, h = 0.11 is off by only 0.003).
* ``"hertz"``: the h for which this Hertz law gives exactly the requested restitution, found by
  solving the dimensionless impact equation (it depends on h only, not on the impact speed).

Two bodies of different materials (a sphere against a wall of its own material, see
:mod:`dem.walls`) combine as in Hertz theory, ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2``
(:func:`hertz_modulus`; a rigid body adds nothing, so a rigid wall gives ``E1 / (1 - nu1^2)``,
twice the same-material value).
"""

import functools
import math
from dataclasses import dataclass

import numpy as np

DAMPING_MAPPINGS = ("paper", "hertz")


def damping_ratio_linear(restitution):
    """The paper's eq. 18: damping ratio of a linear oscillator with restitution ``e``."""
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if restitution == 1.0:
        return 0.0
    log_e = math.log(restitution)
    return -log_e / math.sqrt(math.pi**2 + log_e**2)


def restitution_from_damping(h, n_steps=20000):
    """Restitution of a head-on Hertz impact with the dashpot ``c_n = 2 h sqrt(m* S_n)``.

    The impact obeys, in scaled variables (s = delta / X, tau = t / T),
    ``s'' = -s^(3/2) - 2 sqrt(3/2) h s^(1/4) s'`` with s(0) = 0, s'(0) = 1; the restitution is
    ``-s'`` when s returns to 0. The force is clipped at zero (no tension), as in
    the kernel. Integrated with classical RK4 on a step fitted to the undamped contact time
    (3.218 in these units).

    Parameters
    ----------
    h : float
        Damping ratio (>= 0).
    n_steps : int
        RK4 steps per undamped contact duration.

    Returns
    -------
    float
        Coefficient of restitution (-).
    """
    if h < 0:
        raise ValueError("damping ratio must be >= 0")
    c = 2.0 * math.sqrt(1.5) * h
    dt = 3.2185 / n_steps

    def rhs(s, v):
        sp = max(s, 0.0)
        # the contact force never pulls (as in dem.contact)
        return v, -max(sp**1.5 + c * sp**0.25 * v, 0.0)

    s, v = 0.0, 1.0
    for _ in range(20 * n_steps):
        k1s, k1v = rhs(s, v)
        k2s, k2v = rhs(s + 0.5 * dt * k1s, v + 0.5 * dt * k1v)
        k3s, k3v = rhs(s + 0.5 * dt * k2s, v + 0.5 * dt * k2v)
        k4s, k4v = rhs(s + dt * k3s, v + dt * k3v)
        s_new = s + dt / 6.0 * (k1s + 2 * k2s + 2 * k3s + k4s)
        v_new = v + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if s_new <= 0.0 and v_new < 0.0:
            # linear interpolation of the exit velocity to s = 0
            frac = s / (s - s_new)
            return -(v + frac * (v_new - v))
        s, v = s_new, v_new
    return 0.0


@functools.lru_cache(maxsize=256)
def damping_ratio_hertz(restitution):
    """Damping ratio h for which the Hertz law gives exactly ``restitution`` (bisection)."""
    if not 0.0 < restitution <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {restitution}")
    if restitution == 1.0:
        return 0.0
    lo, hi = 0.0, 2.0
    while restitution_from_damping(hi, 4000) > restitution:
        hi *= 2.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if restitution_from_damping(mid, 4000) > restitution:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-7:
            break
    return 0.5 * (lo + hi)


def damping_ratio_for(restitution, mapping):
    """The dashpot coefficient h of eq. 16 for a restitution and a mapping.

    Parameters
    ----------
    restitution : float
        Target coefficient of restitution e, (0, 1].
    mapping : str
        ``"paper"`` (eq. 18) or ``"hertz"`` (exact restitution with Hertz springs).

    Returns
    -------
    float
        h, -.
    """
    if mapping == "paper":
        return damping_ratio_linear(restitution)
    if mapping == "hertz":
        return damping_ratio_hertz(restitution)
    raise ValueError(f"damping_mapping {mapping!r} not in {DAMPING_MAPPINGS}")


def hertz_modulus(e1, nu1, e2=math.inf, nu2=0.0):
    """Hertz effective modulus of two bodies, Pa: 1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2.

    Parameters
    ----------
    e1, nu1 : float
        Young's modulus (Pa) and Poisson ratio of the first body.
    e2, nu2 : float
        The same for the second body; ``e2 = inf`` is a rigid body (default).

    Returns
    -------
    float
        E*, Pa.
    """
    compliance = (1.0 - nu1**2) / e1
    if not math.isinf(e2):
        compliance += (1.0 - nu2**2) / e2
    return 1.0 / compliance


@dataclass(frozen=True)
class ContactMaterial:
    """One material for all bodies and walls (the paper's eqs. 13-18).

    This is also the scene's ``[material]`` section: :mod:`coupling.scene.schema` reads it into
    this class, with these defaults, and refuses a value outside the range given here.

    Attributes
    ----------
    density : float
        Solid density, kg m^-3, [10, 20000].
    youngs_modulus : float
        Young's modulus E, Pa, [1e4, 1e12].
    poisson_ratio : float
        Poisson's ratio nu, -, (0, 0.5).
    restitution : float
        Target coefficient of restitution e, -, (0, 1].
    friction : float
        Coulomb coefficient between particles, -, [0, 2].
    wall_friction : float
        Coulomb coefficient between particles and walls, -, [0, 2] (the default of a scene
        wall's ``friction``); a scene without it takes ``friction``.
    rolling_friction : float
        Rolling-resistance coefficient (elastic-plastic spring-dashpot, EPSD type), -, [0, 1];
        0 = off.
    damping_mapping : str
        How e maps to the dashpot: ``"paper"`` (eq. 18) or ``"hertz"`` (exact restitution for
        Hertz springs).

    Built directly (the DEM's tests and benchmarks), only ``damping_mapping`` and
    ``poisson_ratio`` in [0, 0.5) are checked.
    """

    density: float = 2650.0
    youngs_modulus: float = 5.0e10
    poisson_ratio: float = 0.33
    restitution: float = 0.7
    friction: float = 0.5
    wall_friction: float = 0.5
    rolling_friction: float = 0.0
    damping_mapping: str = "paper"

    def __post_init__(self):
        if self.damping_mapping not in DAMPING_MAPPINGS:
            raise ValueError(f"damping_mapping {self.damping_mapping!r} not in {DAMPING_MAPPINGS}")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise ValueError("poisson_ratio must be in [0, 0.5)")

    @property
    def effective_modulus(self):
        """E* = E / (2 (1 - nu^2)) for two bodies of this material, Pa."""
        return self.youngs_modulus / (2.0 * (1.0 - self.poisson_ratio**2))

    @property
    def shear_modulus(self):
        """G = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def stiffness_ratio(self):
        """s0 = k_t / k_n = 1 / (2 (1 + nu)) (eq. 15)."""
        return 1.0 / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def damping_ratio(self):
        """The dashpot coefficient h used in eq. 16 for the chosen mapping."""
        return damping_ratio_for(self.restitution, self.damping_mapping)

    def law_parameters(self):
        """Flat float64 array handed to the contact kernels (see ``dem.contact``)."""
        return np.array(
            [
                self.effective_modulus,
                self.stiffness_ratio,
                self.damping_ratio,
                self.friction,
                self.wall_friction,
                self.rolling_friction,
            ],
            dtype=np.float64,
        )


def rayleigh_time(radius, density, shear_modulus, poisson_ratio):
    """Rayleigh-wave time of a sphere, s: pi R sqrt(rho/G) / (0.1631 nu + 0.8766)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson_ratio + 0.8766)


def hertz_contact_duration(reduced_mass, reduced_radius, effective_modulus, impact_velocity):
    """Duration of an undamped Hertz impact, s: 2.87 (m*^2 / (R* E*^2 v))^(1/5)."""
    v = max(impact_velocity, 1e-12)
    return 2.87 * (reduced_mass**2 / (reduced_radius * effective_modulus**2 * v)) ** 0.2


@dataclass(frozen=True)
class TimeStepLimit:
    """The safe DEM time step and the two criteria it comes from (all in s).

    ``hertz_duration`` is the shorter of the sphere-sphere contact and the stiffest
    sphere-wall contact; ``hertz_wall`` names that wall when its contact is the shorter
    ("" when the sphere-sphere contact is).
    """

    dt_safe: float
    rayleigh_time: float
    rayleigh_limit: float
    hertz_duration: float
    hertz_limit: float
    hertz_wall: str = ""

    def describe(self):
        """One line with the numbers, for errors and logs."""
        which = f" (sphere-wall {self.hertz_wall!r})" if self.hertz_wall else ""
        return (
            f"safe dt = {self.dt_safe:.4g} s (Rayleigh time {self.rayleigh_time:.4g} s -> "
            f"{self.rayleigh_limit:.4g} s; Hertz contact{which} {self.hertz_duration:.4g} s -> "
            f"{self.hertz_limit:.4g} s)"
        )


def safe_time_step(
    material,
    min_sphere_radius,
    min_body_mass,
    impact_velocity,
    rayleigh_fraction=0.2,
    steps_per_contact=20,
    wall_moduli=None,
):
    """Safe time step from the Rayleigh time and the Hertz contact duration.

    The Hertz duration is that of the shorter of two contacts: two of the smallest bodies
    (m* = m / 2, R* = r / 2, the particles' E*), and one of them against the stiffest wall
    (m* = m, R* = r, that wall's E*). With walls of the particles' own material the first is
    the shorter (by 2^(1/5)); a rigid wall doubles E* and shortens its contact below the
    pair's by a factor 2^(-1/5) = 0.87. The Rayleigh time is the particles' (a wall is not
    integrated, so its own wave speed sets no limit).

    Parameters
    ----------
    material : ContactMaterial
    min_sphere_radius : float
        Smallest sphere radius (member sphere for clumps), m.
    min_body_mass : float
        Smallest body mass, kg (two such bodies colliding give m* = m / 2).
    impact_velocity : float
        Largest expected normal impact speed, m/s.
    rayleigh_fraction : float
        Allowed fraction of the Rayleigh time.
    steps_per_contact : int
        Minimum number of steps that resolve one Hertz contact.
    wall_moduli : mapping of str to float, optional
        Effective modulus E* (Pa) of the sphere-wall contact of each wall, by wall name
        (:meth:`dem.walls.Wall.contact_law`, entry 0); none: no walls.

    Returns
    -------
    TimeStepLimit
    """
    t_r = rayleigh_time(
        min_sphere_radius, material.density, material.shear_modulus, material.poisson_ratio
    )
    t_h = hertz_contact_duration(
        0.5 * min_body_mass, 0.5 * min_sphere_radius, material.effective_modulus, impact_velocity
    )
    limiting_wall = ""
    if wall_moduli:
        name, e_wall = max(wall_moduli.items(), key=lambda item: item[1])
        t_wall = hertz_contact_duration(min_body_mass, min_sphere_radius, e_wall, impact_velocity)
        if t_wall < t_h:
            t_h, limiting_wall = t_wall, name
    lim_r = rayleigh_fraction * t_r
    lim_h = t_h / steps_per_contact
    return TimeStepLimit(min(lim_r, lim_h), t_r, lim_r, t_h, lim_h, limiting_wall)

"""Wall factors of a sphere settling in a container; the reference of the resolved settling test.

A sphere of diameter ``d`` settling on the axis of a container falls slower than in an
unbounded liquid: ``w = f w_inf`` with the wall factor ``f < 1``. Three published pieces are
used, each within the range stated:

* :func:`haberman_sayre_factor`: creeping flow (Re << 1) on the axis of a long cylinder of
  diameter ``D`` (Haberman & Sayre 1958, David Taylor Model Basin report 1143; the form quoted
  by Clift, Grace & Weber 1978, "Bubbles, drops and particles", ch. 9), any ``d / D`` up to
  about 0.8.
* :func:`di_felice_factor`: any flow regime, cylinder (Di Felice 1996, Int. J. Multiphase
  Flow 22:527-533): ``f = ((1 - l) / (1 - 0.33 l))^a``, ``l = d / D``,
  ``(3.3 - a) / (a - 0.85) = 0.1 Re``, i.e. ``a = (3.3 + 0.085 Re) / (1 + 0.1 Re)``, with
  ``Re`` the particle Reynolds number at the unbounded terminal velocity. The paper fitted it
  to settling data in tubes at intermediate Reynolds numbers (roughly 0.1 < Re < 1000,
  0.1 < d / D < 0.7, as we read it). At Re -> 0 it agrees with Haberman & Sayre within
  0.4 % for d / D <= 1/6, 0.8 % at 0.2 and 3 % at 0.3 (tested), an independent check of the
  low-Re end.
* :func:`square_duct_equivalent_diameter`: a square box of side ``L`` is not a tube. In
  creeping flow both factors start as ``1 / f = 1 + k d / D`` with ``k = 2.10444`` for the
  tube (Faxen; Bohlin) and ``k = 1.903`` for the square duct, ``D`` its side (Happel &
  Brenner 1965, "Low Reynolds number hydrodynamics", sec. 7-4, table of the wall-effect
  coefficients). The tube with the same first-order retardation has
  ``D_eq = L 2.10444 / 1.903 = 1.1059 L``; that tube is then put into Di Felice's factor. This
  equivalence is exact to first order in ``d / L`` at Re -> 0 only; at the ``d / L = 1/6`` and
  ``Re ~ 5`` of the test it is an approximation whose error we estimate at a few per cent
  (the spread between using ``L`` and ``1.106 L`` is 3.2 % there).

:func:`settling_reference` combines them with the Schiller-Naumann terminal velocity
(:func:`coupling.physics.checks.terminal_velocity`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: First-order creeping-flow wall coefficients ``k`` in ``1 / f = 1 + k d / D``.
K_TUBE = 2.10444
K_SQUARE_DUCT = 1.903


def haberman_sayre_factor(d_over_D):
    """Creeping-flow wall factor ``w / w_inf`` on the axis of a cylinder (Haberman & Sayre).

    Parameters
    ----------
    d_over_D : float
        Sphere to tube diameter ratio, in [0, 1).

    Returns
    -------
    float
        ``(1 - 2.105 l + 2.0865 l^3 - 1.7068 l^5 + 0.72603 l^6) / (1 - 0.75857 l^5)``.
    """
    lam = float(d_over_D)
    if not 0.0 <= lam < 1.0:
        raise ValueError(f"d / D = {lam} outside [0, 1)")
    num = 1.0 - 2.105 * lam + 2.0865 * lam**3 - 1.7068 * lam**5 + 0.72603 * lam**6
    return num / (1.0 - 0.75857 * lam**5)


def di_felice_exponent(re):
    """Exponent ``a(Re) = (3.3 + 0.085 Re) / (1 + 0.1 Re)`` of Di Felice's wall factor."""
    re = float(re)
    if re < 0.0:
        raise ValueError(f"Re = {re} < 0")
    return (3.3 + 0.085 * re) / (1.0 + 0.1 * re)


def di_felice_factor(d_over_D, re):
    """Wall factor ``w / w_inf`` of a sphere in a cylinder at any Re (Di Felice 1996).

    Parameters
    ----------
    d_over_D : float
        Sphere to tube diameter ratio, in [0, 1).
    re : float
        Particle Reynolds number at the unbounded terminal velocity, >= 0.

    Returns
    -------
    float
        ``((1 - l) / (1 - 0.33 l)) ** a(Re)``.
    """
    lam = float(d_over_D)
    if not 0.0 <= lam < 1.0:
        raise ValueError(f"d / D = {lam} outside [0, 1)")
    return ((1.0 - lam) / (1.0 - 0.33 * lam)) ** di_felice_exponent(re)


def square_duct_equivalent_diameter(side):
    """Diameter of the tube whose creeping-flow wall effect matches a square duct, m.

    ``D_eq = side * K_TUBE / K_SQUARE_DUCT`` (= 1.1059 side): same first-order coefficient.
    """
    return float(side) * K_TUBE / K_SQUARE_DUCT


@dataclass(frozen=True)
class SettlingReference:
    """Terminal velocity of a sphere on the axis of a square box, and its parts.

    Attributes
    ----------
    w_unbounded : float
        Schiller-Naumann terminal velocity in an unbounded liquid, m/s.
    re_unbounded : float
        Its particle Reynolds number.
    d_over_D : float
        ``d / D_eq`` (equivalent tube of the square box).
    wall_factor : float
        Di Felice's factor at ``d / D_eq`` and ``re_unbounded``.
    w : float
        ``wall_factor * w_unbounded``, m/s: the reference.
    w_side_as_diameter : float
        The same with the box side taken as the tube diameter (a bound on the
        square-to-tube error), m/s.
    """

    w_unbounded: float
    re_unbounded: float
    d_over_D: float
    wall_factor: float
    w: float
    w_side_as_diameter: float


def settling_reference(d, rho_s, rho_f, mu, side, g=9.81):
    """Reference terminal velocity of a sphere on the axis of a square box of side ``side``.

    Parameters
    ----------
    d : float
        Sphere diameter, m.
    rho_s, rho_f : float
        Sphere and liquid densities, kg/m^3.
    mu : float
        Liquid viscosity, Pa s.
    side : float
        Box width (square cross-section), m.
    g : float
        Gravity magnitude, m/s^2.

    Returns
    -------
    SettlingReference
    """
    from coupling.physics.checks import terminal_velocity

    w_inf = terminal_velocity(d, rho_s, rho_f, mu, g)
    re = rho_f * d * w_inf / mu
    lam = d / square_duct_equivalent_diameter(side)
    f = di_felice_factor(lam, re)
    f_side = di_felice_factor(d / side, re)
    if not math.isfinite(f) or f <= 0.0:
        raise ValueError(f"wall factor {f} for d / D = {lam}, Re = {re}")
    return SettlingReference(w_inf, re, lam, f, f * w_inf, f_side * w_inf)

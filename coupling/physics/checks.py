"""Stability and validity checks of a coupled CFD-DEM scene, before it runs.

Three numbers are checked against the macro step ``dt_m = fluid_dt * fluid_steps_per_macro``
(the coupling interval) and the fluid cell size ``h``:

* the particle response time ``tau_p = rho_s d^2 / (18 mu f(Re))``, ``f = 1 + 0.15 Re^0.687``
  (Schiller-Naumann), ``Re`` at the isolated terminal slip velocity;
* the particle Courant number ``C = v_max dt_m / h``;
* the cell/particle size ratio ``h / d`` (unresolved: cells of at least about 3 d, so that the
  void fraction of a cell averages over particles, or grain-sized cells with a smoothing
  kernel of at least 2 d, below; resolved: at least 8 cells per d).

Grain-sized cells (unresolved)
------------------------------
A slope of 40-120 mm grains cannot afford cells of 3 d_max. With the ``kernel`` void fraction
the solid fraction, drag and interpolation are filtered over the kernel, not the cell, and
the cell only has to resolve the kernel. Measured against the coarse-cell reference of the
same cases (``tests/coupling/test_validation_grain_sized_cells.py``,
``docs/coupling_validation.md``): hindered settling of a suspension within 1.3 % of
Richardson-Zaki at cells of 0.46-1.16 d and kernels of 2.4-3.5 d (the reference, 5.5 d
cells: 1.1 %); a packed bed's whole-bed pressure drop within 3.5 % of Ergun at cells of
0.5-1 d and kernels of 2-3 d, its core gradient within 2 % (the reference: 0.9 %). A
kernel of 1.4-1.5 d is outside it (settling +6.8 %, bed drop +11 %, core +13 %: the
filtered field still resolves the grains), and so is the per-sphere ``divided`` map at cells
of one d (bed drop +48 %, core +125 %). The check therefore accepts, besides cells of
:data:`UNRESOLVED_CELLS_PER_D` d_max, a kernel of at least :data:`KERNEL_MIN_D` d_max on
cells no wider than half the kernel, and names the measured error otherwise.

Which case must be an error, and why
------------------------------------
The classical bound ``dt_m < 2 tau_p`` is the stability limit of an *explicit* drag
``F = beta (u - v^n)`` held over the interval (forward Euler on ``dv/dt = (u - v) / tau_p``).
This driver does not do that: the DEM integrates ``beta (u - v)`` implicitly in every half
kick with the current ``v`` (beta fixed over the macro step), and the fluid integrates
``-Ksl (U - Us)`` implicitly too, so the particle-fluid relaxation of one cell is stable for
any interval (the slip decays by ``a b`` per step with ``0 < a, b < 1``, ``a`` and ``b`` the
particle's and fluid's relaxation factors). ``dt_m > tau_p`` is therefore only a *warning*:
the particle then settles to the fluid velocity of ``t_n`` within one interval, which lags by
up to a macro step (an accuracy question).

What does diverge is the lagged *displacement* feedback of a dense bed. In a bed of fluid
fraction eps (a closed column: no net volume flux, ``eps u + (1 - eps) v = 0``) the fluid
velocity and the pressure gradient the particles see at ``t_n`` are set by the particles'
own velocity at ``t_n``: ``u_n = -r v_n`` and ``-grad p_n`` gives a force ``-r beta (v_n -
u_n)`` with ``r = (1 - eps) / eps``. Only the ``beta (u - v)`` part is implicit; over one
macro step the body velocity then obeys (``a`` the relaxation factor of the implicit drag over
the interval, ``a = (1 + dt / (2 tau_b))^(-2 m)`` for ``m`` DEM steps of ``dt``)::

    v_{n+1} = G v_n,   G = a - (1 - a) r (2 + r) = a - (1 - a) (1 / eps^2 - 1)

``|G| > 1`` (an oscillation that doubles the bed velocity every few steps) exactly when
``a < 1 - 2 eps^2``: impossible for ``eps >= 1 / sqrt(2)`` (dilute suspensions are always
stable), and for ``eps < 1 / sqrt(2)`` when ``dt_m > tau_b ln(1 / (1 - 2 eps^2))`` (exact
exponential relaxation; the implicit half kicks are slightly more stable). Here
``tau_b = m_p / beta(eps)`` is the relaxation time of a particle in the bed (beta from the
scene's drag law at the bed's fluid fraction and at the slip that carries the bed's buoyant
weight, so ``tau_b = rho_s w / ((rho_s - rho_f) g)``), which is small for light or fine
particles: that is the "light particle with a long coupling interval" case, and it is an
error. (40 mm gravel at eps = 0.38, Beetstra: tau_b = 0.12 s, limit 42 ms.)
:func:`lagged_bed_amplification` is the formula; the tests iterate the recurrence.

A particle Courant number above 1 is also an error: a particle then crosses more than a cell
per macro step, so the fluid fields it was given (interpolated where it was at ``t_n``) are
not the ones around it, and the solid fraction the fluid receives jumps by a whole particle
volume between cells in one interval (an ``O(alpha_s / dt_m)`` source in continuity). Above
0.5 it is a warning. Size ratios outside the ranges above are warnings (the model is
inaccurate there, not unstable).

Resolved mode: the lagged fluid force
-------------------------------------
Resolved coupling has no implicit drag: the whole fluid force on a body at ``t_n`` is the
fluid's answer to the rigid velocities sent before (:mod:`coupling.physics.resolved_forces`),
held over the next macro step. The fluid advances one backward-Euler step of ``dt_m`` per
macro step, so its force on a body whose velocity history is ``v̄`` is, in z-transform, the
Laplace-domain force of a sphere in unsteady Stokes flow (steady drag, Basset history term,
added mass) at ``s = (1 - 1/z) / dt_m``, one macro step late::

    dt_m F / m_s = -(a + b w + m w^2) v̄ / z,   w = sqrt(1 - 1/z)
    a = dt_m / tau_p,  b = 9 (rho_f / rho_s) sqrt(nu dt_m) / d,  m = C_a rho_f / rho_s

(``tau_p`` the Re- and wall-corrected response time, ``C_a = 1/2``). The DEM integrates
``m_s dV/dt = F`` over the step and sends the mean of its sub-steps' velocities,
``v̄_n = (1 - theta) V_n + theta V_{n+1}``, ``theta = (n_sub + 1) / (2 n_sub)``. With
``z = 1 / (1 - w^2)`` the characteristic equation is the polynomial ::

    w^2 + (1 - w^2) (1 - (1 - theta) w^2) (a + b w + m w^2) = 0

whose roots with ``Re w >= 0`` (the principal branch) give the modes; the largest ``|z|`` is
the growth factor ``|G|`` per macro step (:func:`resolved_feedback_amplification`). It grows
with ``dt_m`` (the explicit drag ``a`` and the history term ``b``, which for a long step is the
fluid entrained by the boundary layer ``sqrt(nu dt_m)``) and with ``rho_f / rho_s``; the
unstable mode oscillates with a period of 2-4 macro steps. Measured with demInterFoam on the
settling sphere of ``scenes/examples/resolved_settling_sphere.toml`` (the ``|G|`` and angle of
a third-order linear recurrence fitted to the velocity frames; ``docs/coupling_validation.md``):
density ratio 1.16, 4 cells per d, 41 ms: 1.77 at 0.70 pi (model 1.63 at 0.72 pi); 6 cells
per d, 27.5 ms: 1.46 at 0.68 pi (model 1.41 at 0.68 pi); 4 cells per d, 11.8 ms: 1.01 at
0.59 pi (model 1.07 at 0.61 pi); density ratio 2, 4 cells per d, 7.9 ms: 0.66 at 0.51 pi
(model 0.71 at 0.54 pi). A scene whose model ``|G|`` exceeds :data:`RESOLVED_FEEDBACK_LIMIT`
(the model's 8 % error below 1) is refused, with the longest macro step that passes
(:func:`resolved_interval_limit`). As ``dt_m -> 0`` only the added mass remains, stable for
bodies not much lighter than the fluid; where even that fails the density is named.
Unresolved mode has no such term: its drag is implicit and its added mass is folded into
the DEM's mass (:func:`coupling.physics.drag.added_mass_loads`), which is why the light
particle with a long interval of ``tests/coupling/test_stability_hard_cases.py`` runs.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from coupling.physics.drag import drag_beta
from coupling.scene.schema import SceneError

#: Particle Courant number above which a scene is refused / warned about.
COURANT_ERROR = 1.0
COURANT_WARN = 0.5
#: Unresolved coupling wants cells at least this many particle diameters wide.
UNRESOLVED_CELLS_PER_D = 3.0
#: Grain-sized cells: the kernel void fraction is validated for kernels at least this many
#: largest diameters wide ...
KERNEL_MIN_D = 2.0
#: ... on cells no wider than this fraction of the kernel.
KERNEL_MAX_CELL = 0.5
#: Resolved coupling wants at least this many cells per particle diameter.
RESOLVED_CELLS_PER_D = 8.0
#: Largest model growth factor per macro step of the resolved feedback that passes (the
#: model was within 8 % of the measured factors; module docstring).
RESOLVED_FEEDBACK_LIMIT = 0.92
#: Added-mass coefficient of a sphere in the resolved feedback model.
SPHERE_ADDED_MASS = 0.5


class CouplingStabilityError(SceneError):
    """The coupled scene would diverge with these settings (the message has the numbers).

    A :class:`coupling.scene.schema.SceneError`: an input error (``gravelfoam`` exit 2).
    """


class CouplingWarning(UserWarning):
    """A coupled scene outside the range where the coupling model is accurate."""


@dataclass(frozen=True)
class Finding:
    """One check result.

    Attributes
    ----------
    name : str
        ``"response_time"``, ``"dense_bed"``, ``"resolved_feedback"``, ``"courant"`` or
        ``"size_ratio"``.
    level : str
        ``"ok"``, ``"warning"`` or ``"error"``.
    value, limit : float
        The checked number and its bound.
    message : str
        One line with the numbers.
    """

    name: str
    level: str
    value: float
    limit: float
    message: str


def terminal_velocity(d, rho_s, rho_f, mu, g=9.81, n_iter=100):
    """Isolated-sphere terminal velocity with the Schiller-Naumann drag, m/s.

    Solves the force balance ``Cd Re w = 4/3 |rho_s - rho_f| g d^2 / mu`` with
    ``Re = rho_f d w / mu`` and Schiller-Naumann's ``Cd Re`` (``Cd = 0.44`` above Re = 1000,
    :func:`coupling.physics.drag.schiller_naumann_cd_re`), by bisection on w in (0, w_Stokes]
    (``Cd Re`` grows with Re, so the balance has one root).

    Parameters
    ----------
    d : float
        Diameter, m.
    rho_s, rho_f : float
        Particle and fluid densities, kg/m^3.
    mu : float
        Fluid dynamic viscosity, Pa s.
    g : float
        Gravity magnitude, m/s^2.
    n_iter : int
        Bisection steps.
    """
    from coupling.physics.drag import schiller_naumann_cd_re

    rhs = 4.0 / 3.0 * abs(rho_s - rho_f) * g * d * d / mu
    lo, hi = 0.0, rhs / 24.0  # the Stokes speed is an upper bound
    for _ in range(n_iter):
        w = 0.5 * (lo + hi)
        if float(schiller_naumann_cd_re(rho_f * d * w / mu)) * w < rhs:
            lo = w
        else:
            hi = w
    return 0.5 * (lo + hi)


def response_time(d, rho_s, rho_f, mu, slip=None, g=9.81):
    """Particle response time ``rho_s d^2 / (18 mu (1 + 0.15 Re^0.687))``, s.

    Parameters
    ----------
    d, rho_s, rho_f, mu : float
        m, kg/m^3, kg/m^3, Pa s.
    slip : float, optional
        Slip speed for Re, m/s; default the terminal velocity (:func:`terminal_velocity`).
    g : float
        m/s^2.
    """
    w = terminal_velocity(d, rho_s, rho_f, mu, g) if slip is None else float(slip)
    re = min(rho_f * d * w / mu, 1000.0)
    return rho_s * d * d / (18.0 * mu * (1.0 + 0.15 * re**0.687))


def relaxation_factor(dt_macro, tau, n_sub=None):
    """Factor by which the implicit drag reduces the slip over one macro step.

    ``(1 + dt / (2 tau))^(-2 n_sub)`` for ``n_sub`` DEM steps of ``dt = dt_macro / n_sub``
    (two implicit half kicks each); ``exp(-dt_macro / tau)`` when ``n_sub`` is None.
    """
    if n_sub is None:
        return math.exp(-dt_macro / tau)
    h = dt_macro / n_sub
    return (1.0 + 0.5 * h / tau) ** (-2 * int(n_sub))


def lagged_bed_amplification(dt_macro, tau_b, eps, n_sub=None):
    """Growth factor G of the bed velocity per macro step (see the module docstring).

    Parameters
    ----------
    dt_macro : float
        Coupling interval, s.
    tau_b : float
        Particle relaxation time in the bed, ``m_p / beta(eps)``, s.
    eps : float
        Fluid fraction of the bed, (0, 1].
    n_sub : int, optional
        DEM steps per macro step (implicit half kicks); None: exact relaxation.
    """
    a = relaxation_factor(dt_macro, tau_b, n_sub)
    return a - (1.0 - a) * (1.0 / (eps * eps) - 1.0)


def dense_bed_interval_limit(tau_b, eps):
    """Longest stable coupling interval of a bed, ``tau_b ln(1 / (1 - 2 eps^2))``, s.

    ``inf`` for ``eps >= 1 / sqrt(2)`` (exact-relaxation bound; see the module docstring).
    """
    q = 1.0 - 2.0 * eps * eps
    if q <= 0.0:
        return math.inf
    return tau_b * math.log(1.0 / q)


def bed_slip_velocity(d, rho_s, rho_f, mu, eps, drag_law, g=9.81):
    """Slip speed at which the drag in a bed carries the buoyant weight, m/s.

    Solves ``beta(w, eps) w = |rho_s - rho_f| g pi d^3 / 6`` by bisection on log w (the
    drag of every law grows with w); 0 for a neutrally buoyant particle.
    """
    weight = abs(rho_s - rho_f) * g * math.pi / 6.0 * d**3
    if weight == 0.0:
        return 0.0
    lo, hi = 1e-12, 1e3
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if float(drag_beta(drag_law, d, mid, eps, rho_f, mu)) * mid > weight:
            hi = mid
        else:
            lo = mid
        if hi / lo < 1.0 + 1e-12:
            break
    return math.sqrt(lo * hi)


def bed_relaxation_time(d, rho_s, rho_f, mu, eps, drag_law, slip=None, g=9.81):
    """``m_p / beta`` of a particle of diameter d in a bed of fluid fraction eps, s.

    ``slip`` (m/s) defaults to the bed's own slip (:func:`bed_slip_velocity`): the drag
    that carries the particles' buoyant weight, so that ``tau_b = rho_s w / ((rho_s -
    rho_f) g)``.
    """
    if slip is None:
        slip = bed_slip_velocity(d, rho_s, rho_f, mu, eps, drag_law, g)
    beta = float(drag_beta(drag_law, d, slip, eps, rho_f, mu))
    return rho_s * math.pi / 6.0 * d**3 / beta


def resolved_feedback_amplification(dt_macro, d, rho_s, rho_f, mu, tau, n_sub=None):
    """Growth factor ``|G|`` per macro step of a resolved body's velocity (module docstring).

    Parameters
    ----------
    dt_macro : float
        Coupling interval, s.
    d : float
        Body diameter, m.
    rho_s, rho_f : float
        Body and fluid densities, kg/m^3.
    mu : float
        Fluid viscosity, Pa s.
    tau : float
        Response time of the steady drag (Re- and wall-corrected), s.
    n_sub : int, optional
        DEM steps per macro step (the sent velocity is their mean); None: the midpoint.

    Returns
    -------
    float
        The largest ``|z|`` of the characteristic equation's modes.
    """
    theta = 0.5 if n_sub is None else (int(n_sub) + 1.0) / (2.0 * int(n_sub))
    a = dt_macro / tau
    b = 9.0 * rho_f / rho_s * math.sqrt(mu / rho_f * dt_macro) / d
    m = SPHERE_ADDED_MASS * rho_f / rho_s
    poly = np.polynomial.polynomial
    lhs = poly.polymul(poly.polymul([1.0, 0.0, -1.0], [1.0, 0.0, -(1.0 - theta)]), [a, b, m])
    lhs = poly.polyadd(lhs, [0.0, 0.0, 1.0])
    worst = 0.0
    for w in poly.polyroots(lhs):
        if w.real < -1e-12 or abs(1.0 - w * w) < 1e-14:
            continue  # the other branch of the square root, or z at infinity (not a root)
        worst = max(worst, abs(1.0 / (1.0 - w * w)))
    return float(worst)


def resolved_interval_limit(dt_macro, d, rho_s, rho_f, mu, tau_of, n_sub=None):
    """Longest macro step ``<= dt_macro`` whose resolved feedback passes, s (0 if none).

    Bisection on log dt over ``[1e-6 dt_macro, dt_macro]`` (``|G|`` grows with the step).

    Parameters
    ----------
    dt_macro, d, rho_s, rho_f, mu : float
        As :func:`resolved_feedback_amplification`.
    tau_of : float
        The response time, s (it does not depend on the step).
    n_sub : int, optional
        DEM steps per macro step at ``dt_macro`` (their length is kept for shorter steps).
    """

    def ok(dt):
        k = None if n_sub is None else max(1, round(n_sub * dt / dt_macro))
        amp = resolved_feedback_amplification(dt, d, rho_s, rho_f, mu, tau_of, k)
        return amp <= RESOLVED_FEEDBACK_LIMIT

    if ok(dt_macro):
        return dt_macro
    lo, hi = 1e-6 * dt_macro, dt_macro
    if not ok(lo):
        return 0.0
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        if hi / lo < 1.0 + 1e-4:
            break
    return lo


def check_coupling(
    *,
    d_min,
    d_max,
    rho_s,
    rho_f,
    mu,
    dt_macro,
    n_sub,
    cell_size,
    mode,
    v_max,
    eps_bed,
    drag_law,
    g=9.81,
    wall_factor=1.0,
    void_fraction=None,
    kernel_width=None,
):
    """All checks of a coupled scene; returns a list of :class:`Finding`.

    Parameters
    ----------
    d_min, d_max : float
        Smallest and largest particle diameters, m.
    rho_s, rho_f, mu : float
        Solid and water densities (kg/m^3), water viscosity (Pa s).
    dt_macro : float
        Coupling interval, s.
    n_sub : int
        DEM steps per macro step.
    cell_size : float
        Fluid cell edge, m.
    mode : str
        ``"unresolved"`` or ``"resolved"``.
    v_max : float
        Largest particle speed expected, m/s.
    eps_bed : float
        Smallest fluid fraction expected (the densest bed), (0, 1].
    drag_law : str
        The scene's drag law (for the bed relaxation time).
    g : float
        Gravity magnitude, m/s^2.
    wall_factor : float
        Resolved mode: terminal velocity in the scene's box over the unbounded one, (0, 1]
        (the walls' extra drag shortens the response time of the resolved feedback).
    void_fraction : str, optional
        Unresolved mode: the scene's ``coupled.void_fraction`` (``"kernel"`` with
        ``kernel_width`` makes grain-sized cells acceptable; module docstring).
    kernel_width : float, optional
        The kernel's support diameter, m.
    """
    out = []
    tau = response_time(d_min, rho_s, rho_f, mu, g=g)
    ratio = dt_macro / tau
    level = "warning" if ratio > 1.0 else "ok"
    out.append(
        Finding(
            "response_time",
            level,
            dt_macro,
            tau,
            f"coupling interval {dt_macro:.3g} s vs particle response time tau_p = {tau:.3g} s "
            f"(d = {d_min:.3g} m, Re-corrected): ratio {ratio:.3g}"
            + (
                (
                    "; resolved forcing is explicit: see the resolved_feedback check"
                    if mode == "resolved"
                    else "; the implicit drag keeps it stable, but the particles relax within "
                    "one interval to a fluid velocity lagged by up to a macro step"
                )
                if ratio > 1.0
                else ""
            ),
        )
    )

    if mode == "resolved":
        tau_w = tau * float(wall_factor)
        amp = resolved_feedback_amplification(dt_macro, d_min, rho_s, rho_f, mu, tau_w, n_sub)
        limit = resolved_interval_limit(dt_macro, d_min, rho_s, rho_f, mu, tau_w, n_sub)
        level = "error" if amp > RESOLVED_FEEDBACK_LIMIT else "ok"
        out.append(
            Finding(
                "resolved_feedback",
                level,
                dt_macro,
                limit,
                f"resolved forcing lagged by one macro step (density ratio rho_s / rho_f = "
                f"{rho_s / rho_f:.4g}, d = {d_min:.3g} m, tau_p = {tau_w:.3g} s with walls): the "
                f"body velocity grows by |G| = {amp:.3g} per macro step (limit "
                f"{RESOLVED_FEEDBACK_LIMIT:g}); stable coupling interval <= {limit:.4g} s, given "
                f"{dt_macro:.4g} s"
                + (
                    "; no step passes: the body is too light for the explicit resolved forcing"
                    if limit == 0.0
                    else ""
                ),
            )
        )

    # The bed feedback is that of the unresolved drag; resolved mode exchanges no Ksl.
    if mode != "resolved":
        eps = float(np.clip(eps_bed, 1e-3, 1.0))
        tau_b = bed_relaxation_time(d_min, rho_s, rho_f, mu, eps, drag_law, g=g)
        limit = dense_bed_interval_limit(tau_b, eps)
        amp = lagged_bed_amplification(dt_macro, tau_b, eps, n_sub)
        level = "error" if abs(amp) > 1.0 else "ok"
        out.append(
            Finding(
                "dense_bed",
                level,
                dt_macro,
                limit,
                f"dense bed (fluid fraction {eps:.3g}, tau_b = {tau_b:.3g} s): lagged "
                f"displacement feedback amplifies the bed velocity by |G| = {abs(amp):.3g} per "
                f"macro step; stable coupling interval <= {limit:.3g} s, given {dt_macro:.3g} s",
            )
        )

    courant = v_max * dt_macro / cell_size
    level = "error" if courant > COURANT_ERROR else ("warning" if courant > COURANT_WARN else "ok")
    out.append(
        Finding(
            "courant",
            level,
            courant,
            COURANT_ERROR,
            f"particle Courant number v_max dt_macro / dx = {v_max:.3g} * {dt_macro:.3g} / "
            f"{cell_size:.3g} = {courant:.3g} (warn > {COURANT_WARN}, error > {COURANT_ERROR})",
        )
    )

    if mode == "resolved":
        cells = d_min / cell_size
        level = "warning" if cells < RESOLVED_CELLS_PER_D else "ok"
        msg = (
            f"resolved coupling: {cells:.3g} cells per smallest diameter "
            f"(needs >= {RESOLVED_CELLS_PER_D:g})"
        )
        out.append(Finding("size_ratio", level, cells, RESOLVED_CELLS_PER_D, msg))
    else:
        out.append(_unresolved_size_finding(cell_size, d_max, void_fraction, kernel_width))
    return out


def _unresolved_size_finding(cell_size, d_max, void_fraction, kernel_width):
    """The size-ratio finding of unresolved coupling (module docstring: grain-sized cells)."""
    ratio = cell_size / d_max
    if ratio >= UNRESOLVED_CELLS_PER_D:
        msg = (
            f"unresolved coupling: cell / largest diameter = {ratio:.3g} "
            f"(>= {UNRESOLVED_CELLS_PER_D:g})"
        )
        return Finding("size_ratio", "ok", ratio, UNRESOLVED_CELLS_PER_D, msg)
    head = (
        f"unresolved coupling: cell / largest diameter = {ratio:.3g} (< {UNRESOLVED_CELLS_PER_D:g})"
    )
    if void_fraction != "kernel" or kernel_width is None:
        msg = (
            f"{head} with the {void_fraction!r} void fraction: measured at cells of one d, a "
            'packed bed\'s pressure drop 48 % above Ergun; use void_fraction = "kernel" with '
            f"kernel_width >= {KERNEL_MIN_D:g} d_max = {KERNEL_MIN_D * d_max:.3g} m"
        )
        return Finding("size_ratio", "warning", ratio, UNRESOLVED_CELLS_PER_D, msg)
    width = kernel_width / d_max
    if width < KERNEL_MIN_D:
        msg = (
            f"{head}; kernel_width {kernel_width:.3g} m = {width:.3g} d_max is below the "
            f"validated {KERNEL_MIN_D:g} d_max = {KERNEL_MIN_D * d_max:.3g} m (measured at 1.4-1.5 "
            "d: settling 7 % and a packed bed's drop 11 % off their coarse-cell values)"
        )
        return Finding("size_ratio", "warning", width, KERNEL_MIN_D, msg)
    if cell_size > KERNEL_MAX_CELL * kernel_width:
        msg = (
            f"{head}; cell_size {cell_size:.3g} m exceeds {KERNEL_MAX_CELL:g} x kernel_width = "
            f"{KERNEL_MAX_CELL * kernel_width:.3g} m: the kernel is not resolved by the mesh "
            "(validated: cells of at most half the kernel)"
        )
        return Finding("size_ratio", "warning", cell_size / kernel_width, KERNEL_MAX_CELL, msg)
    msg = (
        f"{head}, kernel_width {kernel_width:.3g} m = {width:.3g} d_max (>= {KERNEL_MIN_D:g}) on "
        f"cells of {cell_size / kernel_width:.3g} kernel (<= {KERNEL_MAX_CELL:g}): the validated "
        "grain-sized-cell regime (settling and packed-bed drop within 3.5 % of the coarse-cell "
        "reference)"
    )
    return Finding("size_ratio", "ok", width, KERNEL_MIN_D, msg)


def report_findings(findings, log=None):
    """Warn about (``CouplingWarning`` + a ``log`` line) and raise on the findings.

    Parameters
    ----------
    findings : list of Finding
    log : callable(str), optional
        Receives one line per warning or error (e.g. the run log).

    Raises
    ------
    CouplingStabilityError
        If any finding is an error (all errors in the message).
    """
    errors = []
    for f in findings:
        if f.level == "ok":
            continue
        line = f"coupling check {f.name}: {f.level}: {f.message}"
        if log is not None:
            log(line)
        if f.level == "warning":
            warnings.warn(line, CouplingWarning, stacklevel=2)
        else:
            errors.append(line)
    if errors:
        raise CouplingStabilityError("; ".join(errors))

"""When a deposit is at rest: one definition for the run drivers and the post-processing.

The paper calls the failure finished when the grains stop ("until stable condition of failure
process", 7 s for spheres and 9 s for gravel) without a number. The definition used here: a set
of bodies of total mass M is at rest when its translational kinetic energy is below that of M
moving at the rest speed

    v_rest = REST_SPEED_FRACTION * sqrt(g d_m)        (d_m the volume-weighted mean diameter)

i.e. its mass-weighted RMS speed is below 1 % of the speed a grain gains falling through its
own size; the time to rest is the first time after the gate from which it stays so. A run with
``time.until_rest`` stops once the whole deposit (every body) has been at rest for
``time.rest_hold`` seconds; the post-processing applies the same threshold to the failed mass
(the deposit's largest cluster).
"""

from __future__ import annotations

import numpy as np

#: v_rest / sqrt(g d_m).
REST_SPEED_FRACTION = 0.01


def rest_speed(d_m, g=9.81):
    """Rest speed v_rest (m/s) of grains of mean diameter ``d_m`` (m); gravity ``g`` (m/s^2)."""
    return REST_SPEED_FRACTION * float(np.sqrt(g * d_m))


def rest_threshold(mass, d_m, g=9.81):
    """Rest speed (m/s) and kinetic energy (J) of bodies of masses ``mass`` (kg, shape (N,))."""
    v = rest_speed(d_m, g)
    return v, float(0.5 * np.sum(mass) * v * v)


def volume_mean_diameter(diameter):
    """Volume-weighted mean diameter (m) of bodies of volume-equivalent ``diameter`` (m, (N,))."""
    d = np.asarray(diameter, dtype=np.float64)
    w = d**3
    return float(np.sum(w * d) / np.sum(w))


def kinetic_energy(mass, velocity):
    """Translational kinetic energy (J) of bodies (``mass`` (N,) kg, ``velocity`` (N, 3) m/s);
    bodies with a non-finite velocity (removed) are left out."""
    v = np.asarray(velocity, dtype=np.float64)
    ok = np.all(np.isfinite(v), axis=1)
    return float(0.5 * np.sum(np.asarray(mass)[ok] * np.einsum("ij,ij->i", v[ok], v[ok])))


class RestWatch:
    """Watches the whole deposit frame by frame and says when it has been at rest long enough.

    Parameters
    ----------
    mass : ndarray, shape (N,)
        kg.
    diameter : ndarray, shape (N,)
        m (for d_m).
    g : float
        |gravity|, m/s^2.
    t_start : float
        No rest before this time (the gate's removal), s.
    hold : float
        Seconds the deposit must stay at rest, s.
    """

    def __init__(self, mass, diameter, g, t_start, hold):
        self.mass = np.asarray(mass, dtype=np.float64)
        self.v_rest, self.threshold = rest_threshold(self.mass, volume_mean_diameter(diameter), g)
        self.t_start = float(t_start)
        self.hold = float(hold)
        #: time from which the deposit has stayed at rest, or None
        self.quiet_since = None

    def update(self, t, velocity):
        """Record the frame at time ``t`` (s); True when the deposit is at rest for ``hold``."""
        live = np.all(np.isfinite(velocity), axis=1)
        threshold = self.threshold * float(np.sum(self.mass[live]) / max(np.sum(self.mass), 1e-300))
        quiet = t > self.t_start and kinetic_energy(self.mass, velocity) < threshold
        if not quiet:
            self.quiet_since = None
            return False
        if self.quiet_since is None:
            self.quiet_since = t
        return t - self.quiet_since >= self.hold - 1e-9

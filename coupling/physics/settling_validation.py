"""The resolved settling case: its scene at a given resolution, its reference and its plateau.

One sphere (``scenes/examples/resolved_settling_sphere.toml``: d = 10 mm, density 2000 kg/m^3,
liquid 1000 kg/m^3 and 0.25 Pa s, closed box 6 d x 6 d x 9 d, no free surface) is released
from rest 2 d below the lid and falls about 4 d in 0.4 s (Re 5.8 unbounded, 4.4 in the
box). :func:`settling_scene` rescales the scene to ``n`` cells per diameter with the fluid
step at a fixed particle Courant number; :func:`reference` is the Schiller-Naumann terminal
velocity times the square-box wall factor (:mod:`coupling.physics.wall_factor`); :func:`plateau`
measures the terminal velocity from the particle file as the mean speed over a late time
window (from the positions at its ends) and how much the speed still changes across it.
Used by ``tests/coupling/test_validation_resolved_settling.py`` and
``bench/resolved_settling.py``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coupling.physics.wall_factor import settling_reference
from coupling.scene.schema import scene_from_dict

#: The scene file of the case (8 cells per diameter as written).
SCENE_PATH = (
    Path(__file__).resolve().parents[2] / "scenes" / "examples" / "resolved_settling_sphere.toml"
)
#: Particle Courant number ``w_ref dt / h`` of the fluid step (0.35, the unbounded speed's
#: Courant number below the coupling check's 0.5; between 0.2 and 0.4 the terminal velocity
#: changed by 0.2 % at 8 cells per d, by 1.3 % at 4).
COURANT = 0.35
#: Window of the plateau, s: the sphere has fallen 3-4 d (10-13 relaxation times
#: tau_p = 30 ms, 0.75-1 viscous times d^2 / nu = 0.4 s) and is 3.1-4.1 d above the floor.
#: In a 0.5 s run at 8 cells per d the speed over 0.45-0.5 s was 0.7 % above this window's.
WINDOW = (0.3, 0.4)


def _diameter(data):
    return float(data["particles"]["bodies"][0]["diameter"])


def settling_scene(cells_per_d, end=None, courant=COURANT, path=SCENE_PATH):
    """The scene at ``cells_per_d`` cells per diameter.

    Parameters
    ----------
    cells_per_d : float
        Cells per sphere diameter (4, 8, 12 in the bench).
    end : float, optional
        Simulated time, s; default the scene's.
    courant : float
        Particle Courant number ``w_ref dt / h`` of the fluid step.
    path : Path
        Scene file.

    Returns
    -------
    coupling.scene.schema.Scene
    """
    data = tomllib.loads(Path(path).read_text())
    d = _diameter(data)
    h = d / float(cells_per_d)
    ref = reference(scene_from_dict(data, path))
    data["coupled"]["cell_size"] = h
    data["coupled"]["fluid_dt"] = float(courant) * h / ref.w
    if end is not None:
        data["time"]["end"] = float(end)
    return scene_from_dict(data, path)


def reference(scene):
    """:class:`coupling.physics.wall_factor.SettlingReference` of the scene's sphere and box."""
    fp = scene.fluid_properties
    ext = np.asarray(scene.domain.extent, dtype=np.float64)
    side = float(min(ext[0], ext[1]))
    d = float(scene.particles.diameter[0])
    g = float(np.linalg.norm(scene.gravity))
    return settling_reference(d, scene.material.density, fp.density, fp.viscosity, side, g)


@dataclass(frozen=True)
class Plateau:
    """Terminal velocity measured over a window.

    Attributes
    ----------
    w : float
        Mean settling speed over the window, (z(t0) - z(t1)) / (t1 - t0), m/s.
    drift : float
        (speed over the second half - speed over the first half) / w: how far from a
        plateau the window still is.
    t0, t1 : float
        The output frames that bound the window, s.
    z0, z1 : float
        Centre heights there, m.
    """

    w: float
    drift: float
    t0: float
    t1: float
    z0: float
    z1: float


def plateau(time, z, window=WINDOW):
    """Terminal velocity from output frames of the sphere's height.

    Parameters
    ----------
    time : ndarray, shape (T,)
        Frame times, s.
    z : ndarray, shape (T,)
        Centre height, m.
    window : tuple of float
        (start, end), s; the frames nearest to them and to their midpoint are used.

    Returns
    -------
    Plateau
    """
    t = np.asarray(time, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    i0 = int(np.argmin(np.abs(t - window[0])))
    i1 = int(np.argmin(np.abs(t - window[1])))
    im = int(np.argmin(np.abs(t - 0.5 * (t[i0] + t[i1]))))
    if not i0 < im < i1:
        raise ValueError(f"window {window} s needs at least three frames, times {t}")
    w = (z[i0] - z[i1]) / (t[i1] - t[i0])
    w_a = (z[i0] - z[im]) / (t[im] - t[i0])
    w_b = (z[im] - z[i1]) / (t[i1] - t[im])
    return Plateau(float(w), float((w_b - w_a) / w), float(t[i0]), float(t[i1]), z[i0], z[i1])

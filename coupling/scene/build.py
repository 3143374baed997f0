"""Turn a checked :class:`coupling.scene.schema.Scene` into DEM objects (material, walls, shapes,
bodies, time step), before any computing.

Decisions: the automatic impact velocity for the Hertz criterion is the free-fall speed over
the domain height, ``sqrt(2 g H)``; the time-step criteria use the smallest member sphere and
the lightest body, and the Hertz one also the stiffest wall (a rigid wall's contact is
shorter than a sphere pair's). A requested ``time.dt`` above the safe step is an error that
prints the safe one, unless ``time.allow_unsafe_dt`` is set.
"""

import math
from dataclasses import dataclass

import numpy as np

from coupling.scene.schema import SceneError
from dem.material import safe_time_step
from dem.shapes import SHAPE_NAMES, make_template
from dem.walls import Wall


@dataclass(frozen=True)
class ShapeSet:
    """The shapes a scene uses: names and templates, index = body shape id."""

    names: tuple
    templates: tuple

    def index(self, name):
        """Shape id of ``name``."""
        return self.names.index(name)

    def as_output_dict(self):
        """{name: (offsets (k, 3), radii (k,))} for the particle file."""
        return {
            n: (t.sphere_offsets, t.sphere_radii)
            for n, t in zip(self.names, self.templates, strict=True)
        }


def contact_material(scene):
    """The scene's :class:`dem.material.ContactMaterial` (its ``[material]`` section as read)."""
    return scene.material


def walls_of(scene):
    """The scene's walls as :class:`dem.walls.Wall` objects (with their own materials)."""
    out = []
    for w in scene.walls:
        remove_at = math.inf if w.remove_at is None else float(w.remove_at)
        own = {
            "youngs_modulus": w.youngs_modulus,
            "poisson_ratio": w.poisson_ratio,
            "restitution": w.restitution,
            "rigid": w.rigid,
        }
        if w.kind == "plane":
            out.append(
                Wall(
                    w.name,
                    "plane",
                    tuple(w.point),
                    tuple(w.unit_normal),
                    friction=w.friction,
                    remove_at=remove_at,
                    **own,
                )
            )
        else:
            out.append(
                Wall(
                    w.name,
                    "rectangle",
                    tuple(w.origin),
                    edge_u=tuple(w.edge_u),
                    edge_v=tuple(w.edge_v),
                    friction=w.friction,
                    remove_at=remove_at,
                    **own,
                )
            )
    return out


def shape_set(scene):
    """Templates of the shapes the scene's particles use, in :data:`SHAPE_NAMES` order."""
    p = scene.particles
    used = set(p.shapes) if p.source == "generated" else set(p.shape)
    names = tuple(n for n in SHAPE_NAMES if n in used)
    k = p.spheres_per_clump
    return ShapeSet(names, tuple(make_template(n, k) for n in names))


def time_step(scene, shapes, min_diameter):
    """The DEM step of a scene and the limit it was checked against.

    Parameters
    ----------
    scene : coupling.scene.schema.Scene
    shapes : ShapeSet
    min_diameter : float
        Smallest body diameter, m.

    Returns
    -------
    (float, dem.material.TimeStepLimit)
    """
    mat = contact_material(scene)
    rel_r = min(float(np.min(t.sphere_radii)) for t in shapes.templates)
    rel_v = min(float(t.volume) for t in shapes.templates)
    min_r = rel_r * min_diameter
    min_mass = mat.density * rel_v * min_diameter**3
    v_imp = scene.time.impact_velocity
    if v_imp <= 0.0:
        g = float(np.linalg.norm(scene.gravity))
        height = scene.domain.upper[2] - scene.domain.lower[2]
        v_imp = max(math.sqrt(2.0 * g * height), 0.1)
    wall_moduli = {w.name: w.effective_modulus(mat) for w in walls_of(scene)}
    limit = safe_time_step(
        mat,
        min_r,
        min_mass,
        v_imp,
        scene.time.rayleigh_fraction,
        scene.time.steps_per_contact,
        wall_moduli=wall_moduli,
    )
    dt = scene.time.dt
    if dt is None:
        return limit.dt_safe, limit
    if dt > limit.dt_safe and not scene.time.allow_unsafe_dt:
        raise SceneError(
            f"{scene.source_path}: time.dt = {dt:.4g} s is above the stable limit: "
            f'{limit.describe()}; use time.dt <= {limit.dt_safe:.4g} (or "auto"), or set '
            "time.allow_unsafe_dt = true if you know better"
        )
    return dt, limit


def packing_of(scene, shapes):
    """The :class:`dem.packing.RainPacking` of a generated-particle scene."""
    from dem.packing import RainPacking

    p = scene.particles
    pk = p.packing
    return RainPacking(
        region_lower=tuple(pk.region_lower),
        region_upper=tuple(pk.region_upper),
        fill_height=pk.fill_height,
        diameters=tuple(p.diameters),
        volume_fractions=tuple(p.volume_fractions),
        shapes=tuple(shapes.index(n) for n in p.shapes),
        n_sets=pk.n_sets,
        solid_fraction_guess=pk.solid_fraction_guess,
        settle_kinetic_energy=pk.settle_kinetic_energy,
        max_settle_time=pk.max_settle_time,
        seed=p.seed,
        bed_height=pk.bed_height,
    )

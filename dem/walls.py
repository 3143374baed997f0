"""Static walls: infinite planes and bounded rectangles (plates), one of which may be a gate.

Walls are packed into one float64 table ``wall_table`` of shape (W, 13), one row per wall::

    [0]     kind: 0 = plane (one-sided half-space), 1 = rectangle (two-sided plate)
    [1:4]   plane: a point on it; rectangle: its origin corner, m
    [4:7]   plane: unit normal (into the allowed side); rectangle: edge u, m
    [7:10]  rectangle: edge v, m (unused for planes)
    [10]    Coulomb coefficient of this wall
    [11]    removal time (s), +inf when the wall stays (the gate has a finite one)
    [12]    1.0 while active (the Python side clears it at the removal time)

A sphere touches a plane when its signed distance is below its radius, and a rectangle when
the distance to the closest point of the rectangle is below its radius (faces, edges and
corners alike). The wall is fixed and infinitely massive: the reduced mass is the body's
mass and the reduced radius the sphere's radius.

Wall material. The law of each sphere-wall contact is one row of ``wall_law`` (W, 6), laid
out as :meth:`dem.material.ContactMaterial.law_parameters` (:func:`wall_laws`). By default a
wall is a half-space of the particles' own material: E* = E / (2 (1 - nu^2)) and the
particles' dashpot, exactly the particle law (bit for bit the behaviour before walls had a
material). A wall may instead be rigid (E* = E / (1 - nu^2)) or have its own Young's modulus
and Poisson ratio (1/E* = (1 - nu^2)/E + (1 - nu_w^2)/E_w, either one defaulting to the
particles'). Mixing rule for the pair's other coefficients: the wall's value where it has
one, else the particles': the Coulomb coefficient is the wall's ``friction`` (whose scene
default is ``material.wall_friction``), the restitution the wall's ``restitution`` (mapped to
the dashpot with the particles' damping mapping; the wall being infinitely massive, m* is
the body's mass). The tangential-to-normal stiffness ratio s0 (eq. 15) and the rolling
coefficient stay the particles'.
"""

import math
from dataclasses import dataclass

import numpy as np
from numba import prange

from dem.contact import contact_force, sliding_contact
from dem.jit import kernel, parallel_kernel
from dem.material import damping_ratio_for, hertz_modulus

PLANE = 0
RECTANGLE = 1


@dataclass(frozen=True)
class Wall:
    """One wall (see the module docstring for the geometry).

    Attributes
    ----------
    name : str
    kind : str
        ``"plane"`` or ``"rectangle"``.
    point : tuple of float
        Plane point or rectangle origin, m.
    normal : tuple of float
        Plane normal (pointing into the side the particles live on).
    edge_u, edge_v : tuple of float
        Rectangle edges, m.
    friction : float
        Coulomb coefficient against particles.
    remove_at : float
        Time at which the wall disappears (s); ``inf`` for a permanent wall.
    youngs_modulus : float or None
        Young's modulus of the wall, Pa (> 0); None: the particles'.
    poisson_ratio : float or None
        Poisson ratio of the wall, [0, 0.5); None: the particles'.
    restitution : float or None
        Coefficient of restitution of a sphere-wall impact, (0, 1]; None: the particles'.
    rigid : bool
        A rigid wall (no elastic constants may be given then).
    """

    name: str
    kind: str
    point: tuple
    normal: tuple = (0.0, 0.0, 1.0)
    edge_u: tuple = (0.0, 0.0, 0.0)
    edge_v: tuple = (0.0, 0.0, 0.0)
    friction: float = 0.5
    remove_at: float = math.inf
    youngs_modulus: float | None = None
    poisson_ratio: float | None = None
    restitution: float | None = None
    rigid: bool = False

    def __post_init__(self):
        if self.rigid and (self.youngs_modulus is not None or self.poisson_ratio is not None):
            raise ValueError(
                f"wall {self.name!r}: a rigid wall takes no youngs_modulus or poisson_ratio"
            )
        if self.youngs_modulus is not None and not self.youngs_modulus > 0.0:
            raise ValueError(f"wall {self.name!r}: youngs_modulus must be > 0")
        if self.poisson_ratio is not None and not 0.0 <= self.poisson_ratio < 0.5:
            raise ValueError(f"wall {self.name!r}: poisson_ratio must be in [0, 0.5)")
        if self.restitution is not None and not 0.0 < self.restitution <= 1.0:
            raise ValueError(f"wall {self.name!r}: restitution must be in (0, 1]")

    @property
    def has_own_material(self):
        """True when the wall is rigid or has its own elastic constants or restitution."""
        own = (self.youngs_modulus, self.poisson_ratio, self.restitution)
        return self.rigid or any(v is not None for v in own)

    def effective_modulus(self, material):
        """E* of a sphere of ``material`` against this wall, Pa (module docstring).

        Parameters
        ----------
        material : dem.material.ContactMaterial

        Returns
        -------
        float
        """
        e, nu = material.youngs_modulus, material.poisson_ratio
        if self.rigid:
            return hertz_modulus(e, nu)
        if self.youngs_modulus is None and self.poisson_ratio is None:
            return material.effective_modulus  # same material: exactly the particle law's E*
        e_w = e if self.youngs_modulus is None else self.youngs_modulus
        nu_w = nu if self.poisson_ratio is None else self.poisson_ratio
        return hertz_modulus(e, nu, e_w, nu_w)

    def contact_law(self, material):
        """Law parameters of a sphere of ``material`` against this wall, shape (6,).

        The layout of :meth:`dem.material.ContactMaterial.law_parameters`, with this wall's
        E* (entry 0) and dashpot coefficient (entry 2, from its restitution); entries 3 and 4
        (the particle and wall friction) are the material's: the wall kernels take the
        Coulomb coefficient from the wall table.
        """
        law = material.law_parameters()
        law[0] = self.effective_modulus(material)
        if self.restitution is not None:
            law[2] = damping_ratio_for(self.restitution, material.damping_mapping)
        return law

    def row(self):
        """This wall as a row of the wall table, shape (13,)."""
        r = np.zeros(13)
        if self.kind == "plane":
            n = np.asarray(self.normal, dtype=float)
            r[0] = PLANE
            r[4:7] = n / np.linalg.norm(n)
        elif self.kind == "rectangle":
            r[0] = RECTANGLE
            r[4:7] = self.edge_u
            r[7:10] = self.edge_v
        else:
            raise ValueError(f"wall {self.name!r}: kind {self.kind!r} not in (plane, rectangle)")
        r[1:4] = self.point
        r[10] = self.friction
        r[11] = self.remove_at
        r[12] = 1.0
        return r


def wall_table(walls):
    """Pack a sequence of :class:`Wall` into the (W, 13) table of the kernels."""
    if not walls:
        return np.zeros((0, 13))
    return np.array([w.row() for w in walls], dtype=np.float64)


def wall_laws(walls, material):
    """The contact law of each wall against the particles, shape (W, 6) (:meth:`Wall.contact_law`).

    Parameters
    ----------
    walls : sequence of Wall
    material : dem.material.ContactMaterial

    Returns
    -------
    ndarray, shape (W, 6), float64
    """
    if not walls:
        return np.zeros((0, 6))
    return np.array([w.contact_law(material) for w in walls], dtype=np.float64)


@kernel
def wall_candidates(walls, sph_pos, sph_radius, margin, wall_hist):
    """Sphere-wall pairs that can touch before the next neighbour-list rebuild.

    A sphere moves less than half the skin between rebuilds and the walls are fixed, so only
    pairs with a gap below ``radius + margin`` (margin = the skin) need testing until then.
    The history of every other pair is zeroed (they are apart).

    Parameters
    ----------
    walls : ndarray, shape (W, 13)
        Wall table.
    sph_pos : ndarray, shape (S, 3)
        Sphere positions at the rebuild, m.
    sph_radius : ndarray, shape (S,)
        Radii, m.
    margin : float
        Extra gap, m.
    wall_hist : ndarray, shape (S, W, H)
        Sphere-wall spring history (zeroed outside the candidates).

    Returns
    -------
    tuple of ndarray
        ``spheres`` (K,), int64, ascending: spheres near some wall; ``near`` (K, W), bool:
        which walls each of them may touch.
    """
    n = sph_radius.shape[0]
    n_walls = walls.shape[0]
    flags = np.zeros((n, n_walls), dtype=np.bool_)
    count = 0
    for s in range(n):
        any_near = False
        for w in range(n_walls):
            gap = wall_gap(walls[w], sph_pos[s, 0], sph_pos[s, 1], sph_pos[s, 2])
            if gap < sph_radius[s] + margin:
                flags[s, w] = True
                any_near = True
            else:
                for k in range(wall_hist.shape[2]):
                    wall_hist[s, w, k] = 0.0
        if any_near:
            count += 1
    spheres = np.empty(count, dtype=np.int64)
    near = np.zeros((count, n_walls), dtype=np.bool_)
    q = 0
    for s in range(n):
        hit = False
        for w in range(n_walls):
            if flags[s, w]:
                hit = True
                near[q, w] = True
        if hit:
            spheres[q] = s
            q += 1
    return spheres, near


@parallel_kernel
def wall_forces(
    walls,
    wall_law,
    wall_hist,
    candidates,
    near,
    sph_state,
    law,
    dt,
    loads,
):
    """Add the forces of all active walls on the candidate spheres into ``force``/``torque``.

    Parameters
    ----------
    walls : ndarray, shape (W, 13)
        Wall table.
    wall_law : ndarray, shape (W, 6)
        Contact law of each wall (:func:`wall_laws`).
    wall_hist : ndarray, shape (S, W, 3) or (S, W, 6)
        Tangential (and rolling) spring history of each sphere-wall pair.
    candidates : ndarray, shape (K,), int64
        Spheres that may touch a wall (distinct), from :func:`wall_candidates`.
    near : ndarray, shape (K, W), bool
        Walls each candidate may touch.
    sph_state : ndarray, shape (S, 12)
        Packed sphere data (see :func:`dem.contact.pair_forces`).
    law : ndarray, shape (6,)
        Particle law (only its rolling coefficient is read here).
    dt : float
    loads : ndarray, shape (S, 6)
        Accumulators: force (N) and torque about the sphere centre (N m); one sphere per
        iteration, so there is no race.
    """
    n_walls = walls.shape[0]
    rolling = law[5] > 0.0 and wall_hist.shape[2] >= 6
    for q in prange(candidates.shape[0]):
        s = candidates[q]
        x = sph_state[s, 0]
        y = sph_state[s, 1]
        z = sph_state[s, 2]
        r = sph_state[s, 3]
        m = sph_state[s, 7]
        for w in range(n_walls):
            if not near[q, w] or walls[w, 12] == 0.0:
                continue
            px = walls[w, 1]
            py = walls[w, 2]
            pz = walls[w, 3]
            if walls[w, 0] == 0.0:
                # plane: the normal points from the wall to the sphere
                nx = walls[w, 4]
                ny = walls[w, 5]
                nz = walls[w, 6]
                dist = (x - px) * nx + (y - py) * ny + (z - pz) * nz
                if dist >= r:
                    for k in range(wall_hist.shape[2]):
                        wall_hist[s, w, k] = 0.0
                    continue
            else:
                ux = walls[w, 4]
                uy = walls[w, 5]
                uz = walls[w, 6]
                vx = walls[w, 7]
                vy = walls[w, 8]
                vz = walls[w, 9]
                rx = x - px
                ry = y - py
                rz = z - pz
                su = (rx * ux + ry * uy + rz * uz) / (ux * ux + uy * uy + uz * uz)
                sv = (rx * vx + ry * vy + rz * vz) / (vx * vx + vy * vy + vz * vz)
                su = min(max(su, 0.0), 1.0)
                sv = min(max(sv, 0.0), 1.0)
                dx = rx - su * ux - sv * vx
                dy = ry - su * uy - sv * vy
                dz = rz - su * uz - sv * vz
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= r * r or d2 == 0.0:
                    for k in range(wall_hist.shape[2]):
                        wall_hist[s, w, k] = 0.0
                    continue
                dist = math.sqrt(d2)
                nx = dx / dist
                ny = dy / dist
                nz = dz / dist
            delta = r - dist
            a = r  # lever arm: the undeformed radius, as for pairs
            # the sphere is "i", the wall "j" sits at -n from the sphere centre:
            # law normal from i to j is -n
            wx = sph_state[s, 8]
            wy = sph_state[s, 9]
            wz = sph_state[s, 10]
            # contact point velocity of the sphere: v + w x (-a n)
            cvx = sph_state[s, 4] - a * (wy * nz - wz * ny)
            cvy = sph_state[s, 5] - a * (wz * nx - wx * nz)
            cvz = sph_state[s, 6] - a * (wx * ny - wy * nx)
            mx = 0.0
            my = 0.0
            mz = 0.0
            if rolling:
                fx, fy, fz, mx, my, mz = contact_force(
                    delta,
                    -nx,
                    -ny,
                    -nz,
                    -cvx,
                    -cvy,
                    -cvz,
                    wx,
                    wy,
                    wz,
                    r,
                    m,
                    1.4 * m * r * r,
                    walls[w, 10],
                    wall_law[w],
                    dt,
                    wall_hist[s],
                    w,
                )
            else:
                fx, fy, fz, sx, sy, sz = sliding_contact(
                    delta,
                    -nx,
                    -ny,
                    -nz,
                    -cvx,
                    -cvy,
                    -cvz,
                    r,
                    m,
                    walls[w, 10],
                    wall_law[w],
                    dt,
                    wall_hist[s, w, 0],
                    wall_hist[s, w, 1],
                    wall_hist[s, w, 2],
                )
                wall_hist[s, w, 0] = sx
                wall_hist[s, w, 1] = sy
                wall_hist[s, w, 2] = sz
            loads[s, 0] += fx
            loads[s, 1] += fy
            loads[s, 2] += fz
            # torque about the centre: (-a n) x F
            loads[s, 3] += -a * (ny * fz - nz * fy) + mx
            loads[s, 4] += -a * (nz * fx - nx * fz) + my
            loads[s, 5] += -a * (nx * fy - ny * fx) + mz


@kernel
def wall_gap(wall, x, y, z):
    """Distance from a point to one wall (signed for planes), m."""
    px = wall[1]
    py = wall[2]
    pz = wall[3]
    if wall[0] == 0.0:
        return (x - px) * wall[4] + (y - py) * wall[5] + (z - pz) * wall[6]
    ux, uy, uz = wall[4], wall[5], wall[6]
    vx, vy, vz = wall[7], wall[8], wall[9]
    rx, ry, rz = x - px, y - py, z - pz
    su = min(max((rx * ux + ry * uy + rz * uz) / (ux * ux + uy * uy + uz * uz), 0.0), 1.0)
    sv = min(max((rx * vx + ry * vy + rz * vz) / (vx * vx + vy * vy + vz * vz), 0.0), 1.0)
    dx = rx - su * ux - sv * vx
    dy = ry - su * uy - sv * vy
    dz = rz - su * uz - sv * vz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@kernel
def wall_elastic_energy(walls, sph_pos, sph_radius, e_star):
    """Hertz elastic energy stored in all active sphere-wall contacts, J.

    U = 8/15 E* sqrt(R) delta^(5/2) per contact (R = sphere radius).

    Parameters
    ----------
    walls : ndarray, shape (W, 13)
        Wall table.
    sph_pos : ndarray, shape (S, 3)
        Sphere centres, m.
    sph_radius : ndarray, shape (S,)
        Radii, m.
    e_star : ndarray, shape (W,)
        E* of each wall's contacts, Pa (column 0 of :func:`wall_laws`).
    """
    total = 0.0
    for s in range(sph_radius.shape[0]):
        r = sph_radius[s]
        for w in range(walls.shape[0]):
            if walls[w, 12] == 0.0:
                continue
            delta = r - wall_gap(walls[w], sph_pos[s, 0], sph_pos[s, 1], sph_pos[s, 2])
            if delta > 0.0:
                total += 8.0 / 15.0 * e_star[w] * math.sqrt(r) * delta**2.5
    return total

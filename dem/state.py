"""Structure-of-arrays state of bodies and their member spheres.

A plain sphere is a body with one member sphere at its centre of mass. Spheres of one body
are stored contiguously: body ``b`` owns spheres ``first[b]:first[b + 1]``. ``body_id`` is
each body's index in the order the user gave; the simulation may reorder bodies for memory
locality, and all user-facing arrays are returned in ``body_id`` order.
"""

from dataclasses import dataclass

import numpy as np

from dem.quaternion import rotate_vectors


@dataclass
class BodyState:
    """Arrays of B rigid bodies (all float64 unless said).

    Attributes
    ----------
    position : ndarray, shape (B, 3)
        Centre of mass, m.
    velocity : ndarray, shape (B, 3)
        m/s.
    quaternion : ndarray, shape (B, 4)
        Orientation (w, x, y, z), body to world.
    omega_body : ndarray, shape (B, 3)
        Angular velocity in the principal body frame, rad/s.
    mass : ndarray, shape (B,)
        kg.
    inertia : ndarray, shape (B, 3)
        Principal moments of inertia, kg m^2.
    diameter : ndarray, shape (B,)
        Volume-equivalent diameter, m.
    shape : ndarray, shape (B,), int32
        Index into the list of shape names.
    body_id : ndarray, shape (B,), int64
        Original index of each body.
    """

    position: np.ndarray
    velocity: np.ndarray
    quaternion: np.ndarray
    omega_body: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    diameter: np.ndarray
    shape: np.ndarray
    body_id: np.ndarray

    @property
    def n(self):
        """Number of bodies."""
        return self.position.shape[0]

    def omega_world(self):
        """Angular velocity in the world frame, shape (B, 3), rad/s."""
        return rotate_vectors(self.quaternion, self.omega_body)

    def permute(self, order):
        """Reorder every array by ``order`` (new[i] = old[order[i]])."""
        for name in self.__dataclass_fields__:
            arr = getattr(self, name)
            setattr(self, name, np.ascontiguousarray(arr[order]))


@dataclass
class SphereTable:
    """Member spheres of all bodies.

    Attributes
    ----------
    first : ndarray, shape (B + 1,), int64
        Spheres of body b are ``first[b]:first[b + 1]``.
    body : ndarray, shape (S,), int32
        Body of each sphere.
    offset : ndarray, shape (S, 3)
        Offset from the body's centre of mass in its principal frame, m.
    radius : ndarray, shape (S,)
        m.
    """

    first: np.ndarray
    body: np.ndarray
    offset: np.ndarray
    radius: np.ndarray

    @property
    def n(self):
        """Number of spheres."""
        return self.radius.shape[0]


def to_user_order(arr, body_id):
    """A per-body array in internal (sorted) order -> user order.

    Parameters
    ----------
    arr : ndarray, shape (B, ...)
        Row ``k`` belongs to the body of user id ``body_id[k]``.
    body_id : ndarray, shape (B,)
        :attr:`Bodies.body_id`.

    Returns
    -------
    ndarray, shape (B, ...)
        Row ``i`` belongs to user body ``i``.
    """
    out = np.empty_like(arr)
    out[body_id] = arr
    return out


def build_bodies(
    position,
    diameter,
    shape_index,
    templates,
    density,
    velocity=None,
    angular_velocity=None,
    quaternion=None,
):
    """Create bodies and spheres from per-body data and shape templates.

    Parameters
    ----------
    position : array_like, shape (B, 3)
        Centres of mass, m.
    diameter : array_like, shape (B,)
        Volume-equivalent diameters, m.
    shape_index : array_like, shape (B,)
        Index of each body's template in ``templates``.
    templates : sequence
        Objects with ``sphere_offsets`` (k, 3) and ``sphere_radii`` (k,) relative to d,
        ``volume`` (relative to d^3) and ``inertia`` (3,) (unit density, relative to d^5),
        in the principal frame (e.g. :class:`dem.shapes.ClumpTemplate`).
    density : float
        kg m^-3.
    velocity : array_like, shape (B, 3), optional
    angular_velocity : array_like, shape (B, 3), optional
        World frame, rad/s.
    quaternion : array_like, shape (B, 4), optional
        Default: identity.

    Returns
    -------
    (BodyState, SphereTable)
    """
    pos = np.ascontiguousarray(position, dtype=np.float64).reshape(-1, 3)
    n = pos.shape[0]
    d = np.ascontiguousarray(diameter, dtype=np.float64).reshape(n)
    shp = np.ascontiguousarray(shape_index, dtype=np.int32).reshape(n)
    if np.any(d <= 0):
        raise ValueError("diameters must be > 0")
    vol = np.array([templates[k].volume for k in shp]) * d**3
    inertia = (
        np.array([templates[k].inertia for k in shp]).reshape(n, 3) * density * d[:, None] ** 5
    )
    mass = density * vol
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    if quaternion is not None:
        q[:] = quaternion
        q /= np.linalg.norm(q, axis=1)[:, None]
    vel = np.zeros((n, 3)) if velocity is None else np.array(velocity, dtype=np.float64)
    w_world = np.zeros((n, 3)) if angular_velocity is None else np.asarray(angular_velocity, float)
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    omega_b = rotate_vectors(conj, w_world.reshape(n, 3))
    counts = np.array([templates[k].sphere_radii.shape[0] for k in shp], dtype=np.int64)
    first = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=first[1:])
    body = np.repeat(np.arange(n, dtype=np.int32), counts)
    offset = (
        np.concatenate([templates[k].sphere_offsets for k in shp]) * np.repeat(d, counts)[:, None]
    )
    radius = np.concatenate([templates[k].sphere_radii for k in shp]) * np.repeat(d, counts)
    bodies = BodyState(
        position=pos.copy(),
        velocity=vel.reshape(n, 3),
        quaternion=q,
        omega_body=np.ascontiguousarray(omega_b),
        mass=mass,
        inertia=np.ascontiguousarray(inertia),
        diameter=d.copy(),
        shape=shp.copy(),
        body_id=np.arange(n, dtype=np.int64),
    )
    spheres = SphereTable(
        first=first,
        body=body,
        offset=np.ascontiguousarray(offset, dtype=np.float64),
        radius=np.ascontiguousarray(radius, dtype=np.float64),
    )
    return bodies, spheres


def sphere_template():
    """The one-sphere template (d = 1), :func:`dem.shapes.make_template` of ``"sphere"``."""
    from dem.shapes import make_template

    return make_template("sphere", 1)

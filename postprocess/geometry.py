"""Channel and block geometry of a run, and the paper's measurement windows scaled to it.

Conventions: x along the channel (the block sits at small x behind a gate, flow towards +x),
y across, z up; the floor is the domain's lower z and the channel centre line is the domain's
mid-width.

The geometry comes from the resolved scene the run file records (its root attribute
``scene``, the text of :func:`coupling.scene.schema.scene_text`), read back through the scene
schema (:func:`coupling.scene.schema.scene_from_text`) into a
:class:`~coupling.scene.schema.Scene`: the domain box and ``periodic_y``, the packing region
and ``fill_height`` for the block, ``bed_height``, the size classes (``particles.diameters``),
the gate removal time (the smallest ``walls[].remove_at``; 0 without a gate) and gravity.

Files whose scene is not a schema scene. The rule (:func:`read_scene`):

* no scene at all (the attribute absent or blank: a run file written by other tools): the
  geometry is taken from the particles of the frame at t = 0, their bounding box for the domain
  and the block, their distinct diameters (rounded to 0.1 mm) for the classes; no gate, no
  bed, gravity (0, 0, -9.81) m/s^2;
* a scene that does not pass the schema (an old or foreign file): a
  :class:`~dem.particle_file.ParticleFileError` naming the run file and the first key that
  fails, with the schema's reason. Nothing is guessed from a scene that is there but not
  understood: a partly read scene would give other windows without saying so;
* a valid scene of explicit bodies (``particles.source = "explicit"``: no packing region):
  domain, gate, gravity and name from the scene, the block from the bodies' bounding box at
  the gate removal, the classes from the scene's body diameters (rounded to 0.1 mm).

Scaling rule. The paper's block is 2 m long (x), 1 m wide (y) and 2 m high (z); every window it
gives in metres is scaled by ``block_length / 2``, ``block_width / 1`` and ``block_height / 2``
along x, y and z, measured from the block's back face (x), the centre line (y) and the floor
(z). For the paper's own scene the scale factors are 1 and the windows are the paper's.

Movable bed (``particles.packing.bed_height`` > 0, the paper's section 3.3 variant): the block
stands on a layer of the same grains over the whole floor. Heights of the slope are then taken
from the bed's top (``base_z``), not from the floor: the repose fit's range, the block's top,
the moving layer's depth test and the paper's z windows (measured from the floor in the paper's
fixed-bed runs, from the block's base here). The bed's bodies (the run file's first
``n_bed_bodies``) are left out of the tip's cluster, so the tip is the failed block's front.
"""

from dataclasses import dataclass, field

import numpy as np

from coupling.scene.schema import GeneratedParticles, SceneError, scene_from_text
from dem.particle_file import ParticleFileError

__all__ = ["ChannelGeometry", "read_scene", "PAPER_BLOCK", "STANDARD_GRAVITY"]

PAPER_BLOCK = (2.0, 1.0, 2.0)  # length (x), width (y), height (z) of the paper's block, m
STANDARD_GRAVITY = (0.0, 0.0, -9.81)  # m/s^2, for a run file without a scene


def read_scene(run):
    """The run's scene, read through the scene schema; None when the file records none.

    Parameters
    ----------
    run : RunFile
        Its ``scene_text`` is the root attribute ``scene``.

    Returns
    -------
    coupling.scene.schema.Scene or None
        None when the attribute is absent or blank.

    Raises
    ------
    ParticleFileError
        The scene does not pass the schema (an old or foreign file); the message names the
        run file, the key and the reason.
    """
    text = run.scene_text
    if not text or not text.strip():
        return None
    try:
        return scene_from_text(text, f"{run.path} (attribute 'scene')")
    except SceneError as exc:
        raise ParticleFileError(
            f"{exc}; the run's scene does not pass the scene schema (a file of another "
            "version or program?), and post-processing reads the channel and the block from it"
        ) from None


def _block_from_particles(run, gate_time):
    """Bounding box (lower, upper), m, shape (3,) each, of the member spheres at the gate."""
    i0 = run.frame_at_time(gate_time) if run.n_frames else 0
    spheres = run.member_spheres(i0)
    lo = np.min(spheres.centres - spheres.radii[:, None], axis=0)
    hi = np.max(spheres.centres + spheres.radii[:, None], axis=0)
    return lo, hi


def _distinct_diameters(diameter):
    """Sorted distinct diameters rounded to 0.1 mm, m."""
    return np.unique(np.round(np.asarray(diameter, dtype=np.float64), 4))


@dataclass(frozen=True)
class ChannelGeometry:
    """Where the channel, the block and the paper's windows lie for one run.

    Attributes
    ----------
    domain_lower, domain_upper : ndarray, shape (3,)
        Domain box, m.
    periodic_y : bool
    block_x0, block_x1 : float
        Back face and front (gate) face of the initial block, m.
    block_width : float
        Block extent across the channel, m.
    block_height : float
        Initial block height above its base (the floor, or the bed's top), m.
    classes : ndarray, shape (C,)
        Size-class diameters, m, ascending.
    gate_time : float
        Gate removal time, s (0 without a gate).
    name : str
        Scene name ("" if unknown).
    bed_height : float
        Height of the movable bed over the floor, m (0: a fixed floor).
    n_bed_bodies : int
        The run file's first ``n_bed_bodies`` bodies form the bed.
    gravity : ndarray, shape (3,)
        Gravitational acceleration, m/s^2.
    """

    domain_lower: np.ndarray
    domain_upper: np.ndarray
    periodic_y: bool
    block_x0: float
    block_x1: float
    block_width: float
    block_height: float
    classes: np.ndarray
    gate_time: float
    name: str = ""
    bed_height: float = 0.0
    n_bed_bodies: int = 0
    gravity: np.ndarray = field(default_factory=lambda: np.array(STANDARD_GRAVITY))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_run(cls, run, scene=None):
        """Build the geometry of a :class:`~postprocess.runfile.RunFile` (module docstring).

        Parameters
        ----------
        run : RunFile
        scene : coupling.scene.schema.Scene, optional
            The run's scene; :func:`read_scene` of ``run`` when omitted.

        Raises
        ------
        ParticleFileError
            The run's scene does not pass the schema (``scene`` omitted).
        """
        scene = read_scene(run) if scene is None else scene
        if scene is None:
            lo_p, hi_p = _block_from_particles(run, 0.0)
            return cls(
                domain_lower=lo_p.copy(),
                domain_upper=hi_p.copy(),
                periodic_y=False,
                block_x0=float(lo_p[0]),
                block_x1=float(hi_p[0]),
                block_width=max(float(hi_p[1] - lo_p[1]), 1e-12),
                block_height=max(float(hi_p[2] - lo_p[2]), 1e-12),
                classes=_distinct_diameters(run.diameter),
                gate_time=0.0,
            )
        times = [w.remove_at for w in scene.walls if w.remove_at is not None]
        gate_time = float(min(times)) if times else 0.0
        lower = np.array(scene.domain.lower, dtype=np.float64)
        upper = np.array(scene.domain.upper, dtype=np.float64)
        particles = scene.particles
        if isinstance(particles, GeneratedParticles):
            packing = particles.packing
            x0, x1 = float(packing.region_lower[0]), float(packing.region_upper[0])
            width = float(packing.region_upper[1] - packing.region_lower[1])
            height = float(packing.fill_height)
            bed = float(packing.bed_height)
            classes = np.array(particles.diameters, dtype=np.float64)
        else:
            lo_p, hi_p = _block_from_particles(run, gate_time)
            x0, x1, width = float(lo_p[0]), float(hi_p[0]), float(hi_p[1] - lo_p[1])
            height = float(hi_p[2] - lower[2])
            bed = 0.0
            classes = _distinct_diameters(particles.diameter)
        return cls(
            domain_lower=lower,
            domain_upper=upper,
            periodic_y=bool(scene.domain.periodic_y),
            block_x0=x0,
            block_x1=x1,
            block_width=max(width, 1e-12),
            block_height=max(height, 1e-12),
            classes=classes,
            gate_time=gate_time,
            name=scene.name,
            bed_height=bed,
            n_bed_bodies=int(getattr(run, "n_bed_bodies", 0)) if bed > 0 else 0,
            gravity=np.array(scene.gravity, dtype=np.float64),
        )

    # ------------------------------------------------------------------ derived values
    @property
    def floor_z(self):
        """Floor height, m (the domain's lower z)."""
        return float(self.domain_lower[2])

    @property
    def base_z(self):
        """Base of the block and datum of the slope's heights, m (the bed's top, or the floor)."""
        return self.floor_z + self.bed_height

    @property
    def block_top_z(self):
        """Top of the initial block, m."""
        return self.base_z + self.block_height

    @property
    def centre_y(self):
        """Channel centre line, m (the domain's mid-width)."""
        return float(0.5 * (self.domain_lower[1] + self.domain_upper[1]))

    @property
    def channel_width(self):
        """Domain width across the channel, m."""
        return float(self.domain_upper[1] - self.domain_lower[1])

    @property
    def block_length(self):
        """Initial block length along x, m."""
        return self.block_x1 - self.block_x0

    @property
    def scale(self):
        """Scale factors (x, y, z) of this block against the paper's 2 m x 1 m x 2 m block."""
        return np.array(
            [self.block_length, self.block_width, self.block_height], dtype=np.float64
        ) / np.array(PAPER_BLOCK)

    def paper_x(self, x_paper):
        """Channel x of a paper x (m from the block's back face), scaled."""
        return self.block_x0 + np.asarray(x_paper, dtype=np.float64) * self.scale[0]

    def paper_y(self, y_paper):
        """Channel y of a paper y (m from the centre line), scaled."""
        return self.centre_y + np.asarray(y_paper, dtype=np.float64) * self.scale[1]

    def paper_z(self, z_paper):
        """Channel z of a paper z (m above the floor, i.e. the block's base), scaled."""
        return self.base_z + np.asarray(z_paper, dtype=np.float64) * self.scale[2]

    def class_of(self, diameter):
        """Index of the nearest size class of each diameter (ndarray of int, same shape)."""
        d = np.asarray(diameter, dtype=np.float64)
        return np.argmin(np.abs(d[..., None] - self.classes), axis=-1)

"""Run a scene whose fluid is ``"none"`` (dry DEM) or ``"quiescent"`` (still water, no CFD).

Steps: check the scene and what the run needs (:mod:`coupling.scene.budget`: DEM steps and
memory, refused in the constructor, before anything is written; the estimate is the first
progress line), prepare and lock the output folder, write ``scene.resolved.toml``,
build or pack the bodies (``packing.json`` reports the packing; a rain packing with the same
inputs as an earlier one on this machine is reused from the packing cache,
:mod:`dem.packing_cache`, bit for bit), then advance the DEM to ``time.end`` (or until the
deposit is at rest, ``time.until_rest``: :mod:`dem.rest`) writing ``particles.h5`` every
``time.output_interval`` (frame 0 = the start, when the gate is still in place), with
progress and an ETA on stderr. The time loop is :class:`coupling.runs.loop.TimeLoop`, with
the frame callbacks of :meth:`DemRun.frame_callbacks` (their order is documented there) and
the fluid's loads behind :class:`coupling.runs.fluid_forces.FluidForces` (none or
quiescent). ParaView files (``vtk/particles.pvd``) are written from the particle file at the
end.

Checkpoints (:mod:`coupling.runs.checkpoint`): with ``run.checkpoint_interval > 0`` the full DEM
state is saved to ``checkpoint.npz`` after the first output frame at or past each multiple of
the interval (checkpoints fall on output times, so the particle file and the checkpoint agree).
``resume=True`` continues a run folder from its last complete checkpoint: the particle file is
reopened and its frames after the checkpoint time are dropped, then the run goes on exactly as
if it had never stopped. SIGINT or SIGTERM during the time loop stops the run cleanly at the
next check (every few hundred steps): a final checkpoint is written, the marker says
``"interrupted"`` and :class:`RunInterrupted` is raised (the CLI exits with 128 + signal).

Bodies leaving the domain (centre outside it, non-periodic axes, by more than the largest
diameter), checked at every output frame, do what ``run.stop_on_leave`` says: ``"stop"``
raises :class:`DomainLeft` after writing the frame; ``"ignore"`` lets them fly;
``"remove"`` deletes them from the simulation before the frame is written, logging each
one's id, position and time: the particle file keeps all N bodies, with the removal time in
``/bodies/removed_at`` and NaN rows from then on (see :mod:`dem.output`). If every body
left, the run stops with :class:`DomainLeft`.
"""

import os
import signal
import time
from pathlib import Path

import numpy as np

from coupling.runs.checkpoint import (
    bodies_from_checkpoint,
    checkpoint_to_resume,
    restore_simulation,
    save_checkpoint,
)
from coupling.runs.fluid_forces import advance_to, fluid_forces
from coupling.runs.loop import CheckpointSchedule, TimeLoop
from coupling.runs.progress import Progress
from coupling.runs.run_folder import RunFolder, RunFolderError
from coupling.runs.signals import StopSignals
from coupling.scene.budget import check_run
from coupling.scene.build import (
    contact_material,
    packing_of,
    shape_set,
    time_step,
    walls_of,
)
from coupling.scene.schema import scene_digest, write_resolved_scene
from coupling.scene.schema import scene_text as scene_text_of
from dem.atomic_write import write_json_atomic
from dem.output import ParticleFileWriter, export_paraview, read_particle_file
from dem.rest import RestWatch
from dem.simulation import ParticleFault, Simulation
from dem.state import build_bodies


class RunInterrupted(RuntimeError):
    """The run was stopped by a signal after writing a final checkpoint.

    Attributes
    ----------
    signum : int
        The signal (``signal.SIGINT`` or ``signal.SIGTERM``).
    exit_code : int
        128 + signum (130 for SIGINT), the shell's convention.
    run_status : str
        ``"interrupted"`` (the run marker's status).
    """

    run_status = "interrupted"

    def __init__(self, message, signum):
        super().__init__(message)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum


#: Environment variable: the packing cache's folder, or "off" (:func:`packing_cache`).
PACKING_CACHE_VARIABLE = "GRAVELFOAM_PACKING_CACHE"
#: Removed bodies logged one per line at each check (the rest in one line).
MAX_REMOVAL_LINES = 50


class DomainLeft(ParticleFault):
    """Bodies left the domain and the scene says to stop."""


def packing_cache():
    """The packing cache of this machine (:class:`dem.packing_cache.PackingCache`), or None.

    ``$GRAVELFOAM_PACKING_CACHE`` names its folder, or is ``off``; default
    ``<build folder>/packings`` (:func:`coupling.foam.paths.build_dir`).
    """
    from coupling.foam.paths import build_dir
    from dem.packing_cache import PackingCache

    where = os.environ.get(PACKING_CACHE_VARIABLE, "")
    if where.strip().lower() == "off":
        return None
    return PackingCache(Path(where).expanduser() if where else build_dir() / "packings")


class DemRun:
    """A dry or quiescent-water DEM run of one scene.

    Parameters
    ----------
    scene : coupling.scene.schema.Scene
    out_dir : str or Path
    overwrite : bool
    resume : bool
        Continue the run in ``out_dir`` from its last complete checkpoint.
    vtk : bool
        Write ParaView files at the end.
    """

    def __init__(self, scene, out_dir, *, overwrite=False, resume=False, vtk=True):
        if overwrite and resume:
            raise RunFolderError("--overwrite and --resume exclude each other: choose one")
        self.scene = scene
        self.out = Path(out_dir)
        self.overwrite = overwrite
        self.resume = resume
        self.vtk = vtk
        self.signals = StopSignals()
        #: where messages go (progress line; the coupled driver adds its run.log)
        self.log = None
        self.material = contact_material(scene)
        self.walls = walls_of(scene)
        self.shapes = shape_set(scene)
        p = scene.particles
        d_min = min(p.diameters) if p.source == "generated" else float(np.min(p.diameter))
        self.dt, self.dt_limit = time_step(scene, self.shapes, d_min)
        #: the step the packing runs with: this scene's DEM step, even where a coupled run
        #: then shortens ``dt`` to divide its macro step (so a scene packs the same in every
        #: fluid mode)
        self.pack_dt = self.dt
        #: bodies, steps and memory of the run (:func:`coupling.scene.budget.check_run`); a
        #: coupled run sets it with its own step and fluid mesh
        self.estimate = None if scene.fluid == "coupled" else check_run(scene, self.shapes, self.dt)
        #: bodies of the movable bed (the first ones), from the packing or ``packing.json``
        self.n_bed_bodies = 0
        self.progress = Progress(scene.name, 0.0, scene.time.end)
        self.timings = {}
        #: with ``time.until_rest``: when the run stopped at rest (None: it ran to the end)
        self.stopped_at_rest = None
        #: a resumed run's time from which the deposit was at rest (its checkpoint's record)
        self.resumed_quiet_since = None

    # ------------------------------------------------------------------ bodies
    def bodies(self):
        """The bodies of the scene, as given (explicit) or packed (generated).

        A rain packing with the same inputs as one in the packing cache is reused from it;
        sets :attr:`n_bed_bodies` and ``timings["packing_s"]``.

        Returns
        -------
        ((dem.state.BodyState, dem.state.SphereTable), dict)
            The bodies and spheres, and the report that goes into ``packing.json``.
        """
        s = self.scene
        p = s.particles
        if p.source == "explicit":
            shape_idx = np.array([self.shapes.index(n) for n in p.shape])
            report = {"source": "explicit", "n_bodies": int(len(shape_idx))}
            return build_bodies(
                p.position,
                p.diameter,
                shape_idx,
                self.shapes.templates,
                self.material.density,
                velocity=p.velocity,
                angular_velocity=p.angular_velocity,
            ), report
        from dem.packing import RainPacker
        from dem.packing_cache import packing_key

        inputs = (
            packing_of(s, self.shapes),
            self.shapes.templates,
            self.material,
            self.pack_dt,
            s.domain.lower,
            s.domain.upper,
            self.walls,
        )
        options = {"gravity": s.gravity, "periodic_y": s.domain.periodic_y, "skin": self._skin()}
        t0 = time.monotonic()
        cache = packing_cache()
        key = packing_key(*inputs, **options) if cache is not None else None
        packed = cache.load(key) if cache is not None else None
        if packed is not None:
            self.progress.message(f"packing: reused {cache.path(key)} (same packing inputs)")
            cached = {"cache": "reused", "cache_file": str(cache.path(key))}
            cached["packing_wall_time_s"] = packed["report"].get("wall_time_s")
        else:
            packed = RainPacker(*inputs, **options, progress=self.progress.message).pack()
            packed["report"]["wall_time_s"] = time.monotonic() - t0
            cached = {"cache": "off"}
            if cache is not None:
                try:
                    cached = {"cache": "stored", "cache_file": str(cache.store(key, packed))}
                except OSError as exc:  # a cache that cannot be written only costs time
                    cached = {"cache": f"not stored: {exc.strerror or exc}"}
        self.n_bed_bodies = int(packed["n_bed"])
        self.timings["packing_s"] = time.monotonic() - t0
        report = {
            "source": "generated",
            **packed["report"],
            **cached,
            "wall_time_s": self.timings["packing_s"],
        }
        return build_bodies(
            packed["position"],
            packed["diameter"],
            packed["shape"],
            self.shapes.templates,
            self.material.density,
            quaternion=packed["quaternion"],
        ), report

    _bodies = bodies  # the name the tests use

    def use_step(self, dt):
        """Run with the DEM step ``dt`` (s) instead of the scene's: a coupled run divides its
        macro step into whole DEM steps. The packing keeps the scene's step (:attr:`pack_dt`)."""
        self.dt = float(dt)

    def file_attrs(self, scene_text, **extra):
        """Root attributes of ``particles.h5``: the scene's text, the DEM step (s), the units
        and ``n_bed_bodies`` (the first bodies, which form the movable bed; 0 without one);
        ``extra`` adds or replaces entries."""
        attrs = {"scene": scene_text, "dt": self.dt, "units": "SI"}
        attrs["n_bed_bodies"] = int(self.n_bed_bodies)
        return {**attrs, **extra}

    def _skin(self):
        p = self.scene.particles
        d_max = max(p.diameters) if p.source == "generated" else float(np.max(p.diameter))
        return self.scene.neighbours.skin * d_max

    def simulation(self, bodies, spheres, n_threads=None):
        """The :class:`dem.simulation.Simulation` of this scene for the given bodies
        (``n_threads``: Numba threads, default the Simulation's choice)."""
        s = self.scene
        return Simulation(
            bodies,
            spheres,
            self.material,
            self.dt,
            s.domain.lower,
            s.domain.upper,
            walls=self.walls,
            gravity=s.gravity,
            periodic_y=s.domain.periodic_y,
            skin=self._skin(),
            sort_every=s.neighbours.sort_every,
            max_speed=s.run.max_speed,
            n_threads=n_threads,
        )

    # ------------------------------------------------------------------ running
    def run(self):
        """Run the scene; returns the path of ``particles.h5``.

        Raises
        ------
        RunInterrupted
            After SIGINT/SIGTERM, once the final checkpoint is written.
        dem.simulation.ParticleFault
            At the first step with a non-finite or too fast body (the particle file keeps the
            frames before it).
        RunFolderError
            If the folder cannot be used, or ``resume`` finds no checkpoint fitting the scene.
        """
        s = self.scene
        with (
            self.signals,
            RunFolder(
                self.out,
                s.name,
                overwrite=self.overwrite,
                resume=self.resume,
                scene_digest=scene_digest(s),
            ) as folder,
        ):
            scene_text = scene_text_of(s)
            if self.estimate is not None:
                self._message(self.estimate.describe())
            if self.resume:
                sim, next_frame = self._resumed_simulation(scene_text)
                folder.mark_running()  # checked: from here on a failure is the run's
            else:
                write_resolved_scene(s, self.out)
                self.progress.message(f"DEM step {self.dt:.4g} s; {self.dt_limit.describe()}")
                (bodies, spheres), report = self.bodies()
                write_json_atomic(self.out / "packing.json", report)
                sim = self.simulation(bodies, spheres)
                next_frame = 0
            fluid = fluid_forces(s)
            h5 = self.out / "particles.h5"
            t_wall = time.monotonic()
            self.progress.restart(sim.time)
            with ParticleFileWriter(
                h5,
                diameter=sim.user_static["diameter"],
                mass=sim.user_static["mass"],
                shape_index=sim.user_static["shape"],
                shapes=self.shapes.as_output_dict(),
                attrs=self.file_attrs(scene_text),
                resume=self.resume,
                keep_until=sim.time if self.resume else None,
            ) as writer:
                if next_frame == 0:
                    write_frame(writer, sim)
                    next_frame = 1
                self._time_loop(sim, fluid, writer, next_frame, scene_text)
            self.timings["dem_s"] = time.monotonic() - t_wall
            self.progress.update(sim.time, force=True)
            if self.vtk:
                export_paraview(read_particle_file(h5), self.out / "vtk")
            rest = {} if self.stopped_at_rest is None else {"at_rest": self.stopped_at_rest}
            folder.write_marker("finished", timings=self.timings, n_steps=sim.n_steps, **rest)
        return h5

    def _resumed_simulation(self, scene_text):
        path, data = checkpoint_to_resume(self.out, scene_text, self.scene.source_path)
        meta = data["meta"]
        bodies, spheres = bodies_from_checkpoint(data)
        sim = self.simulation(bodies, spheres)
        restore_simulation(sim, data)
        self.progress.message(f"resuming from {path.name} at t = {sim.time:.6g} s")
        self.resumed_quiet_since = meta.get("rest_quiet_since")
        return sim, int(meta["next_frame"])

    def _message(self, text):
        (self.log or self.progress.message)(text)

    def check_domain(self, sim, policies=("stop", "remove")):
        """Apply ``run.stop_on_leave`` to bodies that left the domain.

        Parameters
        ----------
        sim : dem.simulation.Simulation
        policies : tuple of str
            Act only if the scene's policy is one of these.

        Returns
        -------
        ndarray of bool or None
            With ``"remove"``: which bodies were kept (internal order before the removal,
            see :meth:`dem.simulation.Simulation.remove_bodies`); None if none was removed.

        Raises
        ------
        DomainLeft
            With ``"stop"`` when a body is out, with ``"remove"`` when all are.
        """
        policy = self.scene.run.stop_on_leave
        if policy == "ignore" or policy not in policies:
            return None
        gone = sim.bodies_outside(margin=float(np.max(sim.bodies.diameter)))
        if not len(gone):
            return None
        ids = sim.original_ids(gone)
        if policy == "stop" or len(gone) == sim.bodies.n:
            what = "all bodies" if policy == "remove" else f"{len(gone)} bodies"
            raise DomainLeft(
                f"{what} left the domain by t = {sim.time:.6g} s (first ids "
                f"{ids[:10].tolist()}); the run stops as run.stop_on_leave = {policy!r} says "
                "(set 'ignore' to carry on; walls at the domain ends keep bodies in)",
                int(ids[0]),
                sim.n_steps,
                sim.time,
            )
        position = sim.snapshot()["position"]
        for k, i in enumerate(ids):
            if k == MAX_REMOVAL_LINES:
                self._message(f"... and {len(ids) - k} more bodies left: ids {ids[k:].tolist()}")
                break
            x, y, z = position[i]
            self._message(
                f"body {int(i)} left the domain at t = {sim.time:.6g} s, position "
                f"({x:.4g}, {y:.4g}, {z:.4g}) m: removed (run.stop_on_leave = 'remove')"
            )
        keep = sim.remove_bodies(gone)
        self._message(f"{sim.bodies.n} of {sim.n_original} bodies remain in the run")
        return keep

    def _checkpoint(self, sim, next_frame, scene_text, watch=None):
        meta = {"scene": scene_text, "next_frame": next_frame}
        if watch is not None and watch.quiet_since is not None:
            meta["rest_quiet_since"] = watch.quiet_since  # a resume goes on counting the hold
        save_checkpoint(sim, self.out, meta=meta)

    def _time_loop(self, sim, fluid, writer, first_frame, scene_text):
        s = self.scene
        n_out = int(round(s.time.end / s.time.output_interval))
        watch = self.rest_watch(sim)
        schedule = CheckpointSchedule(s.run.checkpoint_interval, sim.time)

        def advance(k):  # a pending signal: one chunk
            return self._advance(sim, min(k * s.time.output_interval, s.time.end), fluid)

        def on_signal(k):
            self._checkpoint(sim, k, scene_text, watch)
            name = signal.Signals(self.signals.signum).name
            raise RunInterrupted(
                f"{name}: run stopped at t = {sim.time:.6g} s (step {sim.n_steps}); "
                f"checkpoint written, continue with --resume",
                self.signals.signum,
            )

        callbacks = self.frame_callbacks(sim, writer, scene_text, watch, schedule)
        TimeLoop(advance, callbacks, self.signals, on_signal).run(first_frame, n_out)

    def frame_callbacks(self, sim, writer, scene_text, watch, schedule):
        """The callbacks of each output frame (:class:`coupling.runs.loop.TimeLoop`), in order.

        1. bodies out of the domain with ``run.stop_on_leave = "remove"`` are removed (NaN in
           the particle file from this frame on);
        2. the frame goes into ``particles.h5``;
        3. bodies out of the domain with ``"stop"``: :class:`DomainLeft` (the frame that shows
           them out is kept);
        4. the progress line;
        5. the rest watch (``time.until_rest``) looks at the frame's velocities;
        6. a checkpoint when one is due (``schedule``), at the last frame, or at rest;
        7. at rest: the run says so and the loop ends after this frame.

        Parameters
        ----------
        sim : dem.simulation.Simulation
        writer : dem.output.ParticleFileWriter
        scene_text : str
            The resolved scene (stored in each checkpoint).
        watch : dem.rest.RestWatch or None
        schedule : coupling.runs.loop.CheckpointSchedule

        Returns
        -------
        list of callable
            Each ``callback(frame)`` with a :class:`coupling.runs.loop.Frame`.
        """

        def remove_left(frame):
            self.check_domain(sim, ("remove",))

        def output(frame):
            write_frame(writer, sim)

        def stop_left(frame):
            self.check_domain(sim, ("stop",))

        def progress(frame):
            self.progress.update(
                sim.time, f"({sim.bodies.n} bodies, {sim.neighbours.n_builds} list builds)"
            )

        def rest(frame):
            frame.at_rest = watch is not None and watch.update(sim.time, sim.snapshot()["velocity"])

        def checkpoint(frame):
            if schedule.enabled and (schedule.due(sim.time) or frame.last or frame.at_rest):
                self._checkpoint(sim, frame.index + 1, scene_text, watch)
                schedule.taken(sim.time)

        def stop_at_rest(frame):
            if frame.at_rest:
                self.stopped_at_rest = self.rest_message(watch, sim.time)
                frame.stop = True

        return [remove_left, output, stop_left, progress, rest, checkpoint, stop_at_rest]

    def rest_watch(self, sim):
        """The :class:`dem.rest.RestWatch` of a ``time.until_rest`` run (None otherwise)."""
        s = self.scene
        if not s.time.until_rest:
            return None
        gate = max((w.remove_at for w in s.walls if w.remove_at is not None), default=0.0)
        g = float(np.linalg.norm(s.gravity)) or 9.81
        watch = RestWatch(
            sim.user_static["mass"], sim.user_static["diameter"], g, gate, s.time.rest_hold
        )
        watch.quiet_since = self.resumed_quiet_since
        return watch

    def rest_message(self, watch, t):
        """Say that the run stops at rest (progress line); returns the marker's record."""
        self._message(
            f"at rest since t = {watch.quiet_since:.4g} s (kinetic energy below "
            f"{watch.threshold:.3g} J, RMS speed < {watch.v_rest:.3g} m/s, for "
            f"{self.scene.time.rest_hold:.3g} s): stopping at t = {t:.4g} s of at most "
            f"{self.scene.time.end:.4g} s"
        )
        return {"at_rest_since": watch.quiet_since, "stopped_at": t}

    def _advance(self, sim, t_next, fluid):
        """Advance to ``t_next`` with ``fluid``'s loads; returns True if a stop signal came
        first (:func:`coupling.runs.fluid_forces.advance_to`)."""
        return advance_to(sim, fluid, t_next, self.signals)


def write_frame(writer, sim):
    """Append the bodies of ``sim`` as they are now to ``particles.h5`` (a
    :class:`dem.output.ParticleFileWriter`): time, positions, velocities, orientations, spins
    and the removal times."""
    snap = sim.snapshot()
    writer.append(
        sim.time,
        snap["position"],
        snap["velocity"],
        snap["quaternion"],
        snap["angular_velocity"],
        removed_at=sim.removed_at,
    )

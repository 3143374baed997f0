"""Run a scene whose fluid is ``"coupled"``: OpenFOAM (demInterFoam) and the DEM, file-coupled.

Before anything is written, the constructor checks what the run needs (the DEM step, the
fluid case's ranges, the mesh's memory on this machine, the number of steps,
:mod:`coupling.scene.budget`) and the coupling's stability with the scene's own numbers
(:meth:`CoupledRun.preflight`: the Courant number with the bodies' initial speeds and
terminal velocity, the dense-bed feedback with the packing's solid fraction guess, or, for
explicit bodies, with the void-fraction map of the bodies as given); a scene that fails is a
:class:`coupling.scene.schema.SceneError` (``gravelfoam`` exit 2) and no folder is made.

Steps of :meth:`CoupledRun.run`:

1. check the scene and lock the output folder (as the DEM driver does), write
   ``scene.resolved.toml``, build or pack the bodies;
2. generate the OpenFOAM case ``<out>/fluid`` (the ``slope`` kind: its box the scene domain,
   lower corner, length, width and depth, so that the mesh and the particles share one
   frame; still water level from ``fluid_properties.water_level``, periodic (cyclic) sides
   when ``domain.periodic_y``, cells of ``coupled.cell_size``, free surface from
   ``coupled.free_surface``; without a free surface the box is closed by a wall lid),
   with ``couplingProperties`` mode ``exchange``, the exchange folder ``<out>/fluid/exchange``,
   fields in binary, time folders every ``time.output_interval`` (asked for by the DEM) and
   ``case.foam`` for ParaView;
3. check the coupling (:mod:`coupling.physics.checks`: warnings and refused scenes);
4. start demInterFoam once (:class:`coupling.foam.runner.LongRunningSolver`) and step:

   macro step ``dt_m = fluid_dt * fluid_steps_per_macro`` = ``m`` DEM steps (the DEM step is
   lowered to ``dt_m / m``). For each n: read the fluid fields of ``t_n`` (U, gradp,
   alpha.water); map them to the bodies with the void-fraction map of the bodies at ``t_n``
   (:class:`coupling.physics.void_fraction.CellMap`, whose gather is the transpose of its scatter);
   per body the drag law's ``beta`` (density and viscosity mixed by alpha.water) and the
   pressure-gradient force ``-V grad p`` (buoyancy), handed to the DEM, which integrates
   ``beta (u_n - v)`` implicitly in every sub-step (beta fixed over the macro step, the
   relative velocity current); advance m DEM steps, averaging each body's velocity over the
   sub-steps; map the bodies at ``t_{n+1}``: ``alphaSolid`` (with the eps floor),
   ``Ksl = sum_b beta_b w_bc / V_c`` and ``Us`` = beta-weighted mean velocity, so that the
   fluid's reaction ``sum_c Ksl_c V_c (Us_c - u_c)`` is minus the particles' drag
   ``sum_b beta_b (u_b - v_b)`` (v the mean over the macro step, u_b the same map's gather of
   the U the particles saw) to round-off: checked every step, the worst relative error is in
   ``timings.json``; write ``to_fluid`` step n with ``end_time = t_{n+1}``. At the end: the
   ``stop`` command, and the solver must exit 0 within a timeout.

Checkpoints, resume, faults:

* with ``run.checkpoint_interval > 0`` a checkpoint is taken at the first output frame at or
  past each multiple of the interval and at the end: ``checkpoint.npz``
  (:mod:`coupling.runs.checkpoint`: the DEM state with contact history, and in its meta data the
  scene, the macro step n and the fluid time folder). The DEM asks the solver for a time
  folder at every output time (``"write": true`` in the ``to_fluid`` header); the solver
  writes it, with ``uniform/demExchange`` (step, exact time and time step), before its
  ``to_dem`` message of that time, so the checkpoint of macro step n is saved once that
  message arrived: the folder it names is complete.
* ``resume=True`` (``gravelfoam run ... --resume``) loads the newest complete checkpoint,
  restores the DEM, deletes the fluid time folders after its time and every exchange
  message, truncates ``particles.h5`` to its time and restarts demInterFoam, which starts
  from its latest time folder and takes its step number, time and time step from
  ``uniform/demExchange``; the macro steps go on from n. Fields are written in binary, so
  the restarted fluid starts from the same bits.
* SIGINT/SIGTERM: at the start of the next macro step the solver gets ``"stop"`` (it writes
  its time folder and exits 0), a final checkpoint is written, the marker says
  ``"interrupted"`` and :class:`coupling.runs.dem_driver.RunInterrupted` is raised.
* ``time.until_rest``: the rest watch of the DEM driver (:mod:`dem.rest`) sees every output
  frame; once the deposit has been at rest for ``time.rest_hold`` the solver gets ``"stop"``
  as the next message (a concurrent run sends no message ahead at that frame), the final
  checkpoint is written and the marker records when the deposit came to rest.
* the solver dying (killed, crashed) or not answering: :class:`coupling.foam.errors.FoamAppError`
  naming demInterFoam, its exit status and log tail, and the last checkpoint kept; the
  fields it sends are checked every step: a non-finite value or a speed above
  ``run.max_speed`` or a pressure gradient above the scene's bound
  (:func:`coupling.runs.divergence.gradp_bound`) raises :class:`FluidDiverged` naming the step,
  time, field and cell (the solver is then stopped, writing the diverged fields to its time
  folder for a look); bodies reversing at growing speeds or a macro step that cost the solver
  many times its usual CPU time (:class:`coupling.runs.divergence.DivergenceWatch`) raise
  :class:`CouplingDiverged` the same way, within a few macro steps of the divergence.
* ``run.stop_on_leave``: checked after every macro step's DEM advance ("remove" deletes the
  bodies before the void fraction of the step's end is mapped).

The solver is stopped (its whole process group) when anything fails. Outputs:
``particles.h5`` every output interval, the fluid time folders, ``vtk/particles.pvd``,
``run.log`` (the checks and progress lines), and ``timings.json`` with the wall time split
(DEM, fluid wait, exchange I/O, mapping, output) in total and per macro step, the solver's
CPU time, the coupling overhead (exchange I/O + mapping) as a fraction of the macro step's
wall time, and the coupling loss (:func:`coupling_loss`: the share of the loop's wall time
beyond the DEM's and the solver's own work); the same numbers go into the run marker.

The macro steps run on the one time loop of every driver (:class:`coupling.runs.loop.TimeLoop`:
a frame's advance does the macro steps up to the next output time, then the frame callbacks of
:meth:`CoupledRun.frame_callbacks`). The fluid forces are the mode's
(:mod:`coupling.runs.exchange_forces`) and the order of the DEM's advance and its message is
the run's order object (:mod:`coupling.runs.exchange_order`), so neither is a branch here.

Serial (default, :class:`coupling.runs.exchange_order.SerialOrder`): at macro step n the DEM
reads the fluid fields of t_n, advances to t_n+1 and sends the particle fields of t_n+1 (the
drag coefficients of the step and the bodies' mean velocity over it); the fluid then advances
while the DEM waits. Concurrent (``coupled.concurrent``, unresolved mode,
:class:`coupling.runs.exchange_order.ConcurrentOrder`): as soon as the DEM reaches t_n it sends
the particle fields of t_n (the bodies' solid fraction and velocity at t_n, Ksl from the drag
coefficients of the step just done), then reads the fluid's fields of t_n and advances, so
the fluid and the DEM advance over [t_n, t_n+1] at once, on two cores, and the fluid finds
its next message waiting instead of waiting for the mapping; it sees the particles one macro
step late and Ksl two (first-order lags in the coupling interval). A checkpoint keeps the
coefficients its step's message carries, so that a resumed run sends the same message. Both
orders keep Newton's third law for what is sent, checkpoint at the same points and resume bit
for bit. With ``coupled.n_procs = N > 1`` the case is decomposed (``decomposePar``, the
``simple`` split of :func:`coupling.foam.scene.decomposition_split`) after the initial solid
fraction is written, demInterFoam runs under ``mpirun -np N ... -parallel``, each rank
exchanges the fields of its own cells through ``processor<r>/exchange``
(:mod:`coupling.foam.decomposed_exchange`: split and assembled here by ``cellProcAddressing``),
checkpoints name the time folder every rank wrote, a resume trims every processor folder, and
a finished run reconstructs its new time folders (``reconstructPar -newTimes``). Resolved mode
(:class:`coupling.runs.exchange_forces.ResolvedExchange`,
:mod:`coupling.physics.resolved_forces`) sends the unfloored solid fraction of the ``"exact"``
map of the bodies grown by :data:`coupling.physics.resolved_forces.SURFACE_SHIFT` cells, their
rigid velocity and ``Ksl = 0``; the force on a body is the solver's direct-forcing reaction
(``solidForcing``) gathered over it, plus the inside fluid's momentum change and buoyancy;
the torque is the same integral of the lever arm times the forcing, plus the inside fluid's
angular momentum change, and the rigid velocity sent includes the bodies' spin.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import resource
import shutil
import signal
import socket
import time
from pathlib import Path

import numpy as np

from coupling.foam.case import (
    CaseFluid,
    CaseParameterError,
    CouplingSettings,
    Numerics,
    RunControl,
    SlopeCase,
    cell_count,
    generate_case,
    time_directories,
    time_roots,
)
from coupling.foam.decomposed_exchange import DecomposedEndpoints, decomposed_channel_folders
from coupling.foam.errors import ExchangePeerDied, ExchangeTimeout, FoamAppError, FoamError
from coupling.foam.exchange import dem_endpoints
from coupling.foam.fields import read_n_cells, write_internal_field
from coupling.foam.runner import LongRunningSolver, decompose, reconstruct
from coupling.foam.scene import decomposition_split
from coupling.physics.checks import (
    CouplingStabilityError,
    check_coupling,
    report_findings,
    terminal_velocity,
)
from coupling.physics.drag import CoupledFluidForces, momentum_exchange
from coupling.physics.resolved_forces import ResolvedForces
from coupling.physics.void_fraction import (
    UniformGrid,
    VoidFraction,
    apply_eps_floor,
    body_volumes,
)
from coupling.physics.wall_factor import settling_reference
from coupling.runs.checkpoint import (
    bodies_from_checkpoint,
    checkpoint_to_resume,
    restore_simulation,
    save_checkpoint,
)
from coupling.runs.dem_driver import DemRun, RunInterrupted, write_frame
from coupling.runs.divergence import DivergenceWatch, gradp_bound, process_tree_cpu_seconds
from coupling.runs.exchange_forces import Received, ResolvedExchange, UnresolvedExchange
from coupling.runs.exchange_order import ConcurrentOrder, SerialOrder
from coupling.runs.loop import CheckpointSchedule, TimeLoop
from coupling.runs.progress import Progress
from coupling.runs.run_folder import RunFolder, RunFolderError
from coupling.scene.budget import check_run
from coupling.scene.schema import SceneError, scene_digest, write_resolved_scene
from coupling.scene.schema import scene_text as scene_text_of
from dem.atomic_write import write_json_atomic
from dem.output import ParticleFileWriter, export_paraview, read_particle_file

#: Folder of the OpenFOAM case inside the run folder.
FLUID_DIR = "fluid"
#: Exchange folder inside the case.
EXCHANGE_DIR = "exchange"
#: Longest wait for one fluid macro step, s.
EXCHANGE_TIMEOUT_S = 600.0
#: Longest wait for the solver to exit after "stop", s.
STOP_TIMEOUT_S = 60.0
#: Longest run of decomposePar / reconstructPar on a coupled case, s.
FOAM_TOOL_TIMEOUT_S = 1800.0
#: Timing keys of the split, in the order reported.
TIMING_KEYS = ("dem_s", "fluid_wait_s", "exchange_io_s", "mapping_s", "output_s")
#: Fields from the fluid checked for divergence each macro step.
CHECKED_FIELDS = ("U", "p", "gradp", "alpha.water", "forceDensity", "solidForcing")
#: The restart state the solver writes into each time folder it writes.
FLUID_STATE = Path("uniform") / "demExchange"
_STATE_STEP = re.compile(r"^\s*step\s+(\d+)\s*;", re.MULTILINE)
#: The scene key behind each parameter of the fluid case (for its range errors).
_CASE_KEYS = (
    ("SlopeCase.length", "domain.upper[0] - domain.lower[0] (the fluid mesh's length)"),
    ("SlopeCase.width", "domain.upper[1] - domain.lower[1] (the fluid mesh's width)"),
    ("SlopeCase.depth", "domain.upper[2] - domain.lower[2] (the fluid mesh's depth)"),
    ("SlopeCase.water_depth", "fluid_properties.water_level - domain.lower[2]"),
    ("SlopeCase.origin", "domain.lower (the fluid mesh's lower corner)"),
    ("SlopeCase.cell_size", "coupled.cell_size"),
    ("SlopeCase:", "coupled.cell_size"),
    ("CaseFluid.rho_water", "fluid_properties.density"),
    ("CaseFluid.mu_water", "fluid_properties.viscosity"),
    ("CaseFluid.rho_air", "fluid_properties.air_density"),
    ("CaseFluid.mu_air", "fluid_properties.air_viscosity"),
    ("CaseFluid.gravity", "gravity"),
    ("RunControl.end_time", "time.end"),
    ("RunControl.delta_t", "coupled.fluid_dt"),
    ("RunControl.max_delta_t", "coupled.fluid_dt"),
    ("RunControl.write_interval", "time.output_interval"),
    ("CouplingSettings.eps_min", "coupled.eps_min"),
)


class FluidDiverged(FoamError):
    """The fields the fluid solver sent hold a non-finite value or an unphysical speed.

    Attributes
    ----------
    step : int
        Exchange (macro) step of the fields.
    time : float
        Their time, s.
    field : str
        The first bad field (``U``, ``p``, ``gradp``, ``alpha.water``, ``forceDensity``,
        ``solidForcing``).
    cell : int
        The first bad cell (mesh cell index).
    """

    def __init__(self, message, step, time, field, cell):
        super().__init__(message)
        self.step = step
        self.time = time
        self.field = field
        self.cell = cell


class CouplingDiverged(FluidDiverged):
    """The coupled run is diverging: bodies reversing at growing speeds, or the solver cutting
    its step inside the coupling step (:mod:`coupling.runs.divergence`).

    A :class:`FluidDiverged` (the solver is stopped the same way; ``gravelfoam`` exit 5) whose
    ``field`` says what was seen (``"body velocity"`` or ``"solver CPU time"``) and whose
    ``cell`` is -1.
    """


def dem_process_env():
    """The variables that let the solver see this (the DEM's) process die: its id and host
    (``GRAVELFOAM_DEM_PID``, ``GRAVELFOAM_DEM_HOST``; under ``mpirun`` the solver's parent is
    mpirun, which outlives a killed DEM; ranks on other hosts do not look)."""
    return {"GRAVELFOAM_DEM_PID": str(os.getpid()), "GRAVELFOAM_DEM_HOST": socket.gethostname()}


def _children_cpu():
    """User + system CPU time of this process's waited-for children, s."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def coupling_loss(loop_s, dem_s, fluid_cpu_s, concurrent, n_procs=1):
    """Share of a coupled loop's wall time beyond the DEM's and the solver's own work.

    ``1 - (DEM + F) / loop`` for a serial run, ``1 - max(DEM, F) / loop`` for a concurrent
    one (the two overlap), with ``F`` the solver's CPU time over its ``n_procs`` ranks (the
    wall time of a perfectly balanced solver): the exchange, the mapping, every wait for a
    message and, on several ranks, the ranks' imbalance and communication together. None
    without a loop time.
    """
    if not loop_s > 0.0:
        return None
    fluid = fluid_cpu_s / max(1, int(n_procs))
    ideal = max(dem_s, fluid) if concurrent else dem_s + fluid
    return 1.0 - ideal / loop_s


class CoupledRun:
    """A coupled CFD-DEM run of one scene (``fluid = "coupled"``).

    Parameters
    ----------
    scene : coupling.scene.schema.Scene
    out_dir : str or Path
        Run folder (the fluid case goes to ``out_dir/fluid``).
    overwrite : bool
        Replace a previous run in ``out_dir``.
    resume : bool
        Continue the run in ``out_dir`` from its last complete checkpoint.
    vtk : bool
        Write ParaView particle files at the end.
    exchange_timeout : float
        Longest wait for one fluid macro step (and the solver's wait for the DEM), s.

    Attributes
    ----------
    solver : LongRunningSolver or None
        The fluid process of the current or last run.
    history : list of dict
        Per macro step: time, wall times, Newton-third-law residual.
    """

    def __init__(
        self,
        scene,
        out_dir,
        *,
        overwrite=False,
        resume=False,
        vtk=True,
        exchange_timeout=EXCHANGE_TIMEOUT_S,
    ):
        if scene.fluid != "coupled" or scene.coupled is None:
            raise SceneError(f'{scene.name}: CoupledRun needs fluid = "coupled"')
        self.scene = scene
        self.cfg = scene.coupled
        self.out = Path(out_dir)
        self.overwrite = overwrite
        self.resume = resume
        self.vtk = vtk
        self.exchange_timeout = float(exchange_timeout)
        self.dem = DemRun(scene, out_dir, overwrite=overwrite, resume=resume, vtk=False)
        self.dem.log = self._log
        self.dt_macro = self.cfg.fluid_dt * self.cfg.fluid_steps_per_macro
        self.n_sub = max(1, math.ceil(self.dt_macro / self.dem.dt * (1.0 - 1e-12)))
        self.dt = self.dt_macro / self.n_sub
        self.dem.use_step(self.dt)
        self.n_macro = max(1, round(scene.time.end / self.dt_macro))
        self.out_every = max(1, round(scene.time.output_interval / self.dt_macro))
        self.progress = Progress(scene.name, 0.0, self.n_macro * self.dt_macro)
        self.forces = CoupledFluidForces(
            drag_law=scene.fluid_properties.drag_law,
            density=scene.fluid_properties.density,
            viscosity=scene.fluid_properties.viscosity,
            air_density=scene.fluid_properties.air_density,
            air_viscosity=scene.fluid_properties.air_viscosity,
            added_mass=scene.fluid_properties.added_mass,
        )
        self.resolved = None  # resolved mode: forcing map and body forces
        if self.cfg.mode == "resolved":
            self.resolved = ResolvedForces(
                scene.fluid_properties.density,
                scene.fluid_properties.air_density,
                scene.gravity,
                self.dt_macro,
            )
        #: the fluid forces of the mode (:mod:`coupling.runs.exchange_forces`)
        self.exchange_forces = (
            ResolvedExchange(self.resolved)
            if self.resolved is not None
            else UnresolvedExchange(self.forces)
        )
        #: serial or concurrent (:mod:`coupling.runs.exchange_order`)
        self.order = ConcurrentOrder() if self.cfg.concurrent else SerialOrder()
        self.timings = dict.fromkeys(TIMING_KEYS, 0.0)
        self.history = []
        self.findings = []
        self.solver = None
        self._log_lines = []
        self.first_step = 0
        self._waited = 0.0
        self._map_cache = None  # ((sim, n_steps, n_bodies), CellMap, EpsFloorResult)
        self._last_checkpoint = None  # (macro step, time) of the newest checkpoint written
        self._schedule = CheckpointSchedule(scene.run.checkpoint_interval, 0.0)
        self._next_step = 0  # the macro step the time loop does next
        self._pending = None  # macro step whose checkpoint waits for the fluid's fields
        self._case_dir = self._scene_text = None
        #: with ``time.until_rest``: the rest watch of the run (:meth:`_start_rest_watch`)
        self.rest = None
        #: with ``time.until_rest``: the macro step -> "at rest" answer of each frame
        self._rest_at = {}
        #: with ``time.until_rest``: when the run stopped at rest (None: it ran to the end)
        self.stopped_at_rest = None
        #: bodies, steps, cells and memory (:func:`coupling.scene.budget.check_run`)
        self.estimate = None
        #: the bodies' speed scale, m/s (:meth:`preflight`)
        self.speed_scale = None
        self.preflight()
        self._watch = DivergenceWatch(self.speed_scale)
        fp, g = scene.fluid_properties, float(np.linalg.norm(scene.gravity))
        #: largest |grad p| of a healthy run, Pa/m (:func:`coupling.runs.divergence.gradp_bound`)
        self.gradp_limit = gradp_bound(
            scene.material.density,
            fp.density,
            g,
            self._flow_speed_scale(),
            self.dt_macro,
            self.cfg.cell_size,
            fp.viscosity,
        )

    # ------------------------------------------------------------------ messages
    def _log(self, text):
        self.progress.message(text)
        self._log_lines.append(text)
        path = self.out / "run.log"
        if path.parent.is_dir():
            with open(path, "a") as fh:
                fh.write(text + "\n")

    # ------------------------------------------------------------------ fluid case
    def fluid_case(self):
        """The :class:`coupling.foam.case.SlopeCase` of this scene, its mesh box the DEM
        domain (``origin = domain.lower``: fluid and particles share one frame)."""
        s, c, fp = self.scene, self.cfg, self.scene.fluid_properties
        lo, ext = np.asarray(s.domain.lower), np.asarray(s.domain.extent)
        return SlopeCase(
            length=float(ext[0]),
            width=float(ext[1]),
            depth=float(ext[2]),
            origin=tuple(float(v) for v in lo),
            water_depth=float(np.clip(fp.water_level - lo[2], 0.0, ext[2])),
            cell_size=c.cell_size,
            sides="cyclic" if s.domain.periodic_y else "wall",
            free_surface=c.free_surface,
            top="wall",
            ends="wall" if c.inlet_velocity is None else "inflow",
            inlet_velocity=0.0 if c.inlet_velocity is None else c.inlet_velocity,
            fluid=CaseFluid(
                rho_water=fp.density,
                mu_water=fp.viscosity,
                rho_air=fp.air_density,
                mu_air=fp.air_viscosity,
                gravity=tuple(float(g) for g in s.gravity),
            ),
            run=RunControl(
                solver="demInterFoam",
                end_time=self.n_macro * self.dt_macro,
                delta_t=c.fluid_dt,
                write_interval=self.out_every * self.dt_macro,
                adjust_time_step=True,
                max_delta_t=c.fluid_dt,
                write_format="binary",  # a restart from a time folder starts from the same bits
                write_precision=10,
            ),
            # resolved mode solves the momentum predictor: without it the viscous coupling
            # of the forced cells is not converged in 3 correctors (the settling sphere fell
            # 9 % slower at 8 cells per d; coupling.physics.resolved_forces)
            numerics=Numerics(momentum_predictor=c.mode == "resolved"),
            coupling=CouplingSettings(
                mode="exchange",
                resolved=c.mode == "resolved",
                eps_min=c.eps_min,
                exchange_dir=EXCHANGE_DIR,
                exchange_timeout=self.exchange_timeout,
            ),
        )

    def _grid(self, case_dir):
        """The case's uniform grid, its origin the scene's exact ``domain.lower`` (the mesh's
        lower corner, up to the rounding of its points)."""
        g = UniformGrid.from_case(case_dir)
        return UniformGrid(
            np.asarray(self.scene.domain.lower, dtype=np.float64), g.spacing, g.shape, g.periodic
        )

    # ------------------------------------------------------------------ checks
    def _flow_speed_scale(self):
        """The flow's speed scale for the |grad p| bound, m/s: the bodies' speed scale, the
        fastest spin's surface speed and the inlet velocity, the largest."""
        p, speeds = self.scene.particles, [self.speed_scale]
        if p.source == "explicit" and len(p.diameter):
            spin = np.sqrt((np.asarray(p.angular_velocity) ** 2).sum(axis=1))
            speeds.append(float(np.max(spin * 0.5 * np.asarray(p.diameter))))
        inlet = getattr(self.cfg, "inlet_velocity", None)
        if inlet is not None:
            speeds.append(float(inlet))
        return max(speeds)

    def _v_max(self, diameter, velocity):
        """Largest particle speed expected, m/s, from the bodies' diameters (m, (B,)) and
        velocities (m/s, (B, 3)): the faster of the terminal velocity (at most the free fall
        over the domain height) and the fastest start, at most ``run.max_speed``."""
        s = self.scene
        g = float(np.linalg.norm(s.gravity))
        fp = s.fluid_properties
        d = np.asarray(diameter)
        w = terminal_velocity(float(d.max()), s.material.density, fp.density, fp.viscosity, g)
        fall = math.sqrt(2.0 * g * s.domain.extent[2])
        v0 = float(np.sqrt((np.asarray(velocity) ** 2).sum(axis=1)).max())
        return min(s.run.max_speed, max(min(w, fall), v0))

    def _findings(self, diameter, velocity, eps_bed):
        """The coupling checks (:func:`coupling.physics.checks.check_coupling`) for bodies
        of these diameters (m) and velocities (m/s) and a bed of fluid fraction ``eps_bed``
        (floored at ``coupled.eps_min``)."""
        s, fp = self.scene, self.scene.fluid_properties
        d = np.asarray(diameter)
        return check_coupling(
            d_min=float(d.min()),
            d_max=float(d.max()),
            rho_s=s.material.density,
            rho_f=fp.density,
            mu=fp.viscosity,
            dt_macro=self.dt_macro,
            n_sub=self.n_sub,
            cell_size=self.cfg.cell_size,
            mode=self.cfg.mode,
            v_max=self._v_max(d, velocity),
            eps_bed=max(eps_bed, self.cfg.eps_min),
            drag_law=fp.drag_law,
            g=float(np.linalg.norm(s.gravity)),
            wall_factor=self._wall_factor(float(d.min())),
            void_fraction=self.cfg.void_fraction,
            kernel_width=self.cfg.kernel_width,
        )

    def _wall_factor(self, d):
        """Resolved mode: the settling speed of a sphere of diameter ``d`` (m) in a square box
        of the domain's narrower horizontal side over the unbounded one (1 unresolved, or
        where the box is too narrow for the correlation)."""
        s = self.scene
        if self.cfg.mode != "resolved":
            return 1.0
        fp = s.fluid_properties
        side = float(min(s.domain.extent[0], s.domain.extent[1]))
        g = float(np.linalg.norm(s.gravity))
        if not d < 0.5 * side:
            return 1.0
        try:
            return settling_reference(
                d, s.material.density, fp.density, fp.viscosity, side, g
            ).wall_factor
        except (ValueError, ZeroDivisionError):
            return 1.0

    def preflight(self):
        """Refuse, before anything is written, a scene this run cannot carry out.

        In order: the run's size (:func:`coupling.scene.budget.check_run` with the coupled DEM
        step and the fluid mesh: steps, memory of this machine), the fluid case's ranges
        (:class:`coupling.foam.case.SlopeCase`), then the coupling's stability with the
        scene's own numbers: first with the packing's solid fraction guess (generated) or a
        dilute bed (explicit), then, for explicit bodies in unresolved mode, with the fluid
        fraction of their void-fraction map on the mesh the run will have (what
        :meth:`check` sees at the start, so it cannot refuse the scene later).

        Raises
        ------
        coupling.scene.schema.SceneError
            Naming the scene key, its value and the limit
            (:class:`coupling.physics.checks.CouplingStabilityError` for the stability).
        """
        s, c = self.scene, self.cfg
        counts = tuple(cell_count(e, c.cell_size) for e in s.domain.extent)
        #: the ranks per direction of a decomposed fluid, or None on one rank
        self.split = None
        if c.n_procs > 1:
            self.split = decomposition_split(c.n_procs, counts)
            if self.split is None:
                raise SceneError(
                    f"{s.source_path}: coupled.n_procs = {c.n_procs}: cannot split the "
                    f"{' x '.join(map(str, counts))} cells of coupled.cell_size = "
                    f"{c.cell_size:g} m into {c.n_procs} subdomains of whole cells (each "
                    "direction at most its cell count; a power of 2 up to the largest cell "
                    "count always fits)"
                )
        n_steps = self.n_macro * self.n_sub
        self.estimate = check_run(s, self.dem.shapes, self.dt, counts, n_steps=n_steps)
        self.dem.estimate = self.estimate
        try:
            self.fluid_case()
        except CaseParameterError as exc:
            text = str(exc)
            key = next((k for prefix, k in _CASE_KEYS if text.startswith(prefix)), "coupled")
            raise SceneError(
                f"{s.source_path}: {key}: out of range for the fluid case: {text}"
            ) from None
        p = s.particles
        if p.source == "generated":
            d, v = np.asarray(p.diameters), np.zeros((1, 3))
            eps_bed = 1.0 - p.packing.solid_fraction_guess
        else:
            d, v, eps_bed = p.diameter, p.velocity, 1.0
        self.speed_scale = max(self._v_max(d, v), 1e-6)
        self._refuse_unstable(self._findings(d, v, eps_bed))
        if p.source == "explicit" and c.mode != "resolved":
            eps = self._explicit_fluid_fraction(counts)
            self._refuse_unstable(self._findings(d, v, float(eps.min())))

    def _explicit_fluid_fraction(self, counts):
        """The floored fluid fraction per cell of the explicit bodies as given (the map the
        run builds at its start, on the grid its mesh will have)."""
        s, c, p = self.scene, self.cfg, self.scene.particles
        from dem.state import build_bodies

        shapes = self.dem.shapes
        bodies, spheres = build_bodies(
            p.position,
            p.diameter,
            np.array([shapes.index(n) for n in p.shape]),
            shapes.templates,
            s.material.density,
        )
        # identity orientations: the member offsets are the world offsets
        sph_pos = bodies.position[spheres.body] + spheres.offset
        grid = UniformGrid.box(
            s.domain.lower, s.domain.upper, counts, periodic=(False, s.domain.periodic_y, False)
        )
        vf = VoidFraction(
            grid, method=c.void_fraction, eps_min=c.eps_min, kernel_width=c.kernel_width
        )
        volume = body_volumes(bodies.diameter)
        cmap = vf.build(sph_pos, spheres.radius, spheres.first, volume)
        return vf.fluid_fraction(cmap, volume).eps

    def _refuse_unstable(self, findings):
        """Raise CouplingStabilityError naming ``coupled.fluid_dt`` for error findings."""
        errors = [f for f in findings if f.level == "error"]
        if not errors:
            return
        c = self.cfg
        parts = []
        for f in errors:
            if f.name == "courant":
                v = f.value * c.cell_size / self.dt_macro
                need = (
                    f"needs a macro step <= {c.cell_size / v:.4g} s (Courant {f.limit:g}) or "
                    f"coupled.cell_size >= {v * self.dt_macro / f.limit:.4g} m"
                )
            elif f.name == "resolved_feedback" and f.limit == 0.0:
                fp = self.scene.fluid_properties
                need = (
                    f"material.density = {self.scene.material.density:g} kg/m^3 is too light for "
                    f"resolved coupling in fluid_properties.density = {fp.density:g} kg/m^3"
                )
            elif f.name == "resolved_feedback":
                need = (
                    f"needs a macro step <= {f.limit:.4g} s (coupled.fluid_dt <= "
                    f"{f.limit / c.fluid_steps_per_macro:.4g} s)"
                )
            else:
                need = f"needs a macro step <= {f.limit:.4g} s"
            parts.append(f"coupling check {f.name}: {f.message}; {need}")
        raise CouplingStabilityError(
            f"{self.scene.source_path}: coupled.fluid_dt = {c.fluid_dt!r} s (macro step "
            f"{self.dt_macro:.4g} s = fluid_dt x fluid_steps_per_macro = "
            f"{c.fluid_steps_per_macro}): the coupled run would diverge: " + "; ".join(parts)
        )

    def check(self, sim, eps_field):
        """Run the coupling checks (warnings, and an error for a divergent scene)."""
        s = self.scene
        eps_bed = float(eps_field.min())
        if s.particles.source == "generated":
            eps_bed = min(eps_bed, 1.0 - s.particles.packing.solid_fraction_guess)
        self.findings = self._findings(sim.bodies.diameter, sim.bodies.velocity, eps_bed)
        for f in self.findings:
            if f.level == "ok":
                self._log(f"coupling check {f.name}: ok: {f.message}")
        report_findings(self.findings, log=self._log)

    # ------------------------------------------------------------------ running
    def run(self):
        """Run the scene (or, with ``resume``, continue it); returns the path of ``particles.h5``.

        Raises
        ------
        RunInterrupted
            After SIGINT/SIGTERM, once the solver stopped and the final checkpoint is written.
        coupling.foam.errors.FoamAppError
            The solver died, failed or stopped answering (the last checkpoint is kept).
        FluidDiverged
            The fluid fields of a step are not finite or too fast.
        dem.simulation.ParticleFault
            A DEM fault, or bodies left the domain with ``run.stop_on_leave = "stop"``.
        RunFolderError
            If the folder cannot be used, or ``resume`` finds no checkpoint fitting the scene.
        """
        s = self.scene
        with (
            self.dem.signals,
            RunFolder(
                self.out,
                s.name,
                overwrite=self.overwrite,
                resume=self.resume,
                scene_digest=scene_digest(s),
            ) as folder,
        ):
            scene_text = scene_text_of(s)
            self._log(self.estimate.describe())
            if self.resume:
                sim, self.first_step = self._resumed_simulation(scene_text)
                folder.mark_running()  # checked: from here on a failure is the run's
                case_dir = self.out / FLUID_DIR
            else:
                write_resolved_scene(s, self.out)
                self._log(
                    f"macro step {self.dt_macro:.4g} s = {self.n_sub} DEM steps of "
                    f"{self.dt:.4g} s ({self.dem.dt_limit.describe()}); "
                    f"{self.n_macro} macro steps"
                )
                (bodies, spheres), report = self.dem.bodies()
                write_json_atomic(self.out / "packing.json", report)
                sim = self.dem.simulation(bodies, spheres)
                t0 = time.monotonic()
                case_dir = generate_case(self.fluid_case(), self.out, FLUID_DIR)
                self.timings["case_s"] = time.monotonic() - t0
            grid = self._grid(case_dir)
            method = "exact" if self.cfg.mode == "resolved" else self.cfg.void_fraction
            vf = VoidFraction(
                grid, method=method, eps_min=self.cfg.eps_min, kernel_width=self.cfg.kernel_width
            )
            cmap = vf.build_for(sim)
            eps0 = vf.fluid_fraction(cmap, body_volumes(sim.bodies.diameter)).eps
            self.check(sim, eps0)
            if not self.resume:
                self._write_initial_solid_fraction(case_dir, vf, cmap, sim)
                if self.split is not None:
                    t0 = time.monotonic()
                    decompose(
                        case_dir,
                        self.cfg.n_procs,
                        "simple",
                        n=self.split,
                        timeout=FOAM_TOOL_TIMEOUT_S,
                    )
                    self.timings["case_s"] += time.monotonic() - t0
                    self._log(
                        f"fluid decomposed into {self.cfg.n_procs} ranks "
                        f"({' x '.join(map(str, self.split))}, decomposePar)"
                    )
            h5 = self._loop(sim, vf, case_dir, scene_text)
            if self.split is not None:
                t0 = time.monotonic()
                reconstruct(case_dir, ["-newTimes"], timeout=FOAM_TOOL_TIMEOUT_S)
                self.timings["reconstruct_s"] = time.monotonic() - t0
            if self.vtk:
                export_paraview(read_particle_file(h5), self.out / "vtk")
            summary = self.summary()
            write_json_atomic(self.out / "timings.json", summary)
            folder.write_marker(
                "finished",
                timings=summary["totals"],
                per_macro_step=summary["per_macro_step"],
                overhead_fraction=summary["overhead_fraction"],
                coupling_loss=summary["coupling_loss"],
                n_steps=sim.n_steps,
                **({} if self.stopped_at_rest is None else {"at_rest": self.stopped_at_rest}),
            )
        return h5

    # ------------------------------------------------------------------ checkpoints
    def _resumed_simulation(self, scene_text):
        """The simulation of the newest checkpoint, with the fluid case made ready for it."""
        path, data = checkpoint_to_resume(self.out, scene_text, self.scene.source_path)
        meta = data["meta"]
        if "macro_step" not in meta or "fluid_time" not in meta:
            raise RunFolderError(f"--resume: {path} is not the checkpoint of a coupled run")
        n = int(meta["macro_step"])
        sim = self.dem.simulation(*bodies_from_checkpoint(data))
        restore_simulation(sim, data)
        if abs(sim.time - n * self.dt_macro) > 1e-9 * max(1.0, self.dt_macro * n):
            raise RunFolderError(
                f"--resume: {path} is at t = {sim.time} s, not at macro step {n} of "
                f"{self.dt_macro} s"
            )
        self._prepare_fluid_restart(self.out / FLUID_DIR, n, str(meta["fluid_time"]))
        self.order.resumed(meta)
        self.exchange_forces.resumed(meta)
        self.dem.resumed_quiet_since = meta.get("rest_quiet_since")
        self._last_checkpoint = (n, sim.time)
        self._log(
            f"resuming from {path.name} at t = {sim.time:.6g} s (macro step {n}, fluid time "
            f"folder {meta['fluid_time']})"
        )
        return sim, n

    def _prepare_fluid_restart(self, case_dir, n, fluid_time):
        """Make the case restart at macro step ``n``: later time folders and every exchange
        message go (``startFrom latestTime`` then picks the checkpoint's folder)."""
        roots = self._time_roots(case_dir)
        for root in roots:
            folder = root / fluid_time
            step = self._fluid_state_step(folder)
            if step is None:
                raise RunFolderError(
                    f"--resume: the fluid time folder {folder} of the checkpoint is missing or "
                    f"has no {FLUID_STATE}; use --overwrite to start again"
                )
            if step != n:
                raise RunFolderError(
                    f"--resume: {folder / FLUID_STATE} is at exchange step {step}, the "
                    f"checkpoint at macro step {n}"
                )
        t_c = float(fluid_time)
        dropped = []
        for root in roots:
            for t, path in time_directories(root):
                if t > t_c * (1.0 + 1e-12) + 1e-15:
                    shutil.rmtree(path)
                    dropped.append(str(path.relative_to(case_dir)))
        if dropped:
            self._log(f"fluid time folders after the checkpoint removed: {', '.join(dropped)}")
        channels = (
            decomposed_channel_folders(case_dir, EXCHANGE_DIR)
            if self.split is not None
            else [case_dir / EXCHANGE_DIR / side for side in ("to_fluid", "to_dem")]
        )
        for channel in channels:
            if channel.is_dir():
                for entry in channel.iterdir():
                    if entry.is_file() and entry.suffix in (".json", ".bin", ".tmp"):
                        entry.unlink()

    def _time_roots(self, case_dir):
        """The folders holding the solver's time folders: every ``processor<r>`` of a
        decomposed case, else the case."""
        return time_roots(case_dir) if self.split is not None else [Path(case_dir)]

    @staticmethod
    def _fluid_state_step(folder):
        """The exchange step in ``folder/uniform/demExchange``, or None without one."""
        try:
            text = (folder / FLUID_STATE).read_text()
        except OSError:
            return None
        found = _STATE_STEP.search(text)
        return None if found is None else int(found.group(1))

    def _fluid_time_folder(self, case_dir, n):
        """The solver's time folder of macro step ``n`` (written, with its restart state)."""
        t_n = n * self.dt_macro
        roots = self._time_roots(case_dir)
        for t, path in time_directories(roots[0]):
            if abs(t - t_n) <= 1e-9 * max(self.dt_macro, abs(t_n)):
                if all(self._fluid_state_step(root / path.name) == n for root in roots):
                    return path
        raise FoamAppError(
            "demInterFoam",
            f"wrote no time folder with {FLUID_STATE} for macro step {n} (t = {t_n:.6g} s) "
            f"in {case_dir}; cannot checkpoint",
            self.solver.log_tail() if self.solver is not None else "",
        )

    def _checkpoint(self, sim, n, case_dir, scene_text):
        """Save the DEM state of macro step ``n`` (the fluid's time folder of it is complete)."""
        folder = self._fluid_time_folder(case_dir, n)
        meta = {
            "scene": scene_text,
            "driver": "coupled",
            "macro_step": n,
            "fluid_time": folder.name,
        }
        meta.update(self.order.checkpoint_meta())
        meta.update(self.exchange_forces.checkpoint_meta())
        if self.rest is not None and self.rest.quiet_since is not None:
            meta["rest_quiet_since"] = self.rest.quiet_since  # a resume goes on counting
        save_checkpoint(sim, self.out, meta=meta)
        self._last_checkpoint = (n, sim.time)
        self._schedule.taken(sim.time)
        self._log(
            f"checkpoint at t = {sim.time:.6g} s (macro step {n}, fluid time folder {folder.name})"
        )

    def _checkpoint_due(self, m):
        """True if a checkpoint falls on macro step ``m`` (an output frame)."""
        return self._schedule.due(m * self.dt_macro)

    def _is_output(self, m):
        """True if macro step ``m``'s start is an output time (a frame, a fluid time folder)."""
        return m % self.out_every == 0 or m == self.n_macro

    def _kept(self):
        """What the run folder keeps, for error messages."""
        if self._last_checkpoint is None:
            return (
                "no checkpoint was written (run.checkpoint_interval = "
                f"{self.scene.run.checkpoint_interval}), so --resume cannot continue this run"
            )
        n, t = self._last_checkpoint
        return (
            f"the last checkpoint (macro step {n}, t = {t:.6g} s) and the frames of "
            "particles.h5 are kept: continue with --resume"
        )

    @staticmethod
    def _write_initial_solid_fraction(case_dir, vf, cmap, sim):
        """Write the bodies' alphaSolid at t = 0 into the start folder ``0/alphaSolid``.

        The solver reads it at start-up as its initial (old-time) eps; without it eps starts
        at 1 and the first fluid step sees the whole bed appear at once: a continuity source
        ``-(1 - eps) / dt`` that drives a checkerboard pressure of MPa in a packed bed.
        """
        volume = body_volumes(sim.bodies.diameter)
        floor = apply_eps_floor(vf.alpha_solid(cmap, volume), vf.grid, vf.eps_min)
        write_internal_field(Path(case_dir) / "0" / "alphaSolid", floor.alpha_solid)

    def _loop(self, sim, vf, case_dir, scene_text):
        n_cells = read_n_cells(case_dir)
        if n_cells != vf.grid.n_cells:
            raise RuntimeError(f"mesh has {n_cells} cells, the grid {vf.grid.n_cells}")
        if self.split is not None:
            ends = DecomposedEndpoints(case_dir, EXCHANGE_DIR)
            if ends.n_procs != self.cfg.n_procs or ends.outgoing.n_cells != n_cells:
                raise RunFolderError(
                    f"{case_dir} is decomposed into {ends.n_procs} processor folders of "
                    f"{ends.outgoing.n_cells} cells, the scene asks for coupled.n_procs = "
                    f"{self.cfg.n_procs} on {n_cells} cells; use --overwrite to start again"
                )
        else:
            ends = dem_endpoints(case_dir / EXCHANGE_DIR, n_cells)
        try:
            return self._run_loop(sim, vf, case_dir, scene_text, ends)
        finally:  # the solver is gone by now: the pipes and data files go with the run
            ends.close(remove=True)

    def _run_loop(self, sim, vf, case_dir, scene_text, ends):
        h5 = self.out / "particles.h5"
        wall0 = time.monotonic()
        self._schedule = CheckpointSchedule(self.scene.run.checkpoint_interval, sim.time)
        self.rest = self.dem.rest_watch(sim)
        self.progress.restart(sim.time)
        with ParticleFileWriter(
            h5,
            diameter=sim.user_static["diameter"],
            mass=sim.user_static["mass"],
            shape_index=sim.user_static["shape"],
            shapes=self.dem.shapes.as_output_dict(),
            attrs=self.dem.file_attrs(scene_text, dt=self.dt, dt_macro=self.dt_macro),
            resume=self.resume,
            keep_until=sim.time if self.resume else None,
        ) as writer:
            if self.first_step == 0:
                write_frame(writer, sim)
            if self.first_step < self.n_macro:
                cpu0 = _children_cpu()
                self.solver = LongRunningSolver(
                    "demInterFoam",
                    case_dir,
                    n_procs=self.cfg.n_procs,
                    append_log=self.resume,
                    env=dem_process_env(),
                )
                try:
                    with self.solver as solver:
                        self._steps(sim, vf, case_dir, ends, solver, writer, scene_text)
                finally:  # the solver has been waited for: its CPU time is the children's
                    self.timings["fluid_cpu_s"] = _children_cpu() - cpu0
        self.timings["loop_s"] = time.monotonic() - wall0
        self.progress.update(sim.time, self._progress_extra(), force=True)
        return h5

    def _frame_steps(self):
        """The macro steps of the output frames: 0, every ``out_every``-th and the last."""
        return [m for m in range(self.n_macro + 1) if m == 0 or self._is_output(m)]

    def _steps(self, sim, vf, case_dir, ends, solver, writer, scene_text):
        """The macro steps from :attr:`first_step` to the end, then the solver's stop.

        On :class:`coupling.runs.loop.TimeLoop`: a frame's advance does the macro steps up to
        the frame (each inside :meth:`_fluid_guard`: wait for the fluid's message, stop there
        if a signal came and :attr:`order` allows it, else :meth:`_macro_step`, then a
        progress line), then the callbacks of :meth:`frame_callbacks`; after the last frame
        the solver gets "stop" and the final checkpoint is written.
        """
        signals = self.dem.signals
        self._case_dir, self._scene_text = case_dir, scene_text
        frames = self._frame_steps()
        self._next_step = self.first_step

        def advance(k):
            while self._next_step < frames[k]:
                n = self._next_step
                with self._fluid_guard(n, ends, solver):
                    t = time.monotonic()
                    ends.incoming.wait_for_step(n, self.exchange_timeout, peer=solver)
                    self._waited = time.monotonic() - t
                    if signals.signum is not None and self.order.may_stop(n):
                        return True
                    self._macro_step(n, sim, vf, ends, solver)
                self._next_step = n + 1
                if self._next_step < frames[k]:  # (a frame's line follows its callbacks)
                    self.progress.update(sim.time, self._progress_extra())
            return False

        def on_signal(k):
            n = self._next_step
            with self._fluid_guard(n, ends, solver):
                self._interrupt(n, sim, vf, case_dir, ends, solver, scene_text)

        def finish():
            end = self._next_step  # time.end, or the frame at which the deposit is at rest
            with self._fluid_guard(end, ends, solver):
                # the fluid reached the end (its time folder is written); its last message
                # is not used: dropped once the solver is gone
                ends.incoming.wait_for_step(end, self.exchange_timeout, peer=solver)
                self._stop_solver(end, ends, solver)
            ends.incoming.clear()
            if self._schedule.enabled or signals.signum is not None:
                self._checkpoint(sim, end, case_dir, scene_text)

        first = next(k for k, m in enumerate(frames) if m > self.first_step)
        callbacks = self.frame_callbacks(sim, writer, frames)
        TimeLoop(advance, callbacks, signals, on_signal, finish).run(first, len(frames) - 1)

    def frame_callbacks(self, sim, writer, frames):
        """The callbacks of each output frame (:class:`coupling.runs.loop.TimeLoop`), in order.

        1. the frame goes into ``particles.h5`` (its time is ``output_s``);
        2. with ``time.until_rest``, the rest watch (:meth:`at_rest`); at rest the run says
           so and the loop ends after this frame (``finish`` then stops the solver there and
           writes the final checkpoint);
        3. a checkpoint due at the frame's macro step (not the last: that one follows the
           solver's stop) is taken once the fluid's fields of that step arrived (the solver
           writes its time folder before them: :meth:`_received`);
        4. the progress line.

        (Bodies that left the domain are handled in every macro step, by :attr:`order`.)

        Parameters
        ----------
        sim : dem.simulation.Simulation
        writer : dem.output.ParticleFileWriter
        frames : list of int
            The macro step of each frame (:meth:`_frame_steps`).
        """

        def output(frame):
            t = time.monotonic()
            write_frame(writer, sim)
            self.timings["output_s"] += time.monotonic() - t

        def rest(frame):
            frame.at_rest = self.at_rest(frames[frame.index], sim)
            if frame.at_rest:
                self.stopped_at_rest = self.dem.rest_message(self.rest, sim.time)
                frame.stop = True

        def checkpoint(frame):
            m = frames[frame.index]
            if m < self.n_macro and not frame.stop and self._checkpoint_due(m):
                self._pending = m

        def progress(frame):
            self.progress.update(sim.time, self._progress_extra())

        return [output, rest, checkpoint, progress]

    def at_rest(self, m, sim):
        """True if ``time.until_rest`` stops the run at macro step ``m`` (``sim`` there).

        The rest watch (:class:`dem.rest.RestWatch`) sees each output frame once, whoever asks
        first: a concurrent run asks at the end of macro step ``m - 1``, before it would send
        message ``m`` ahead (a run that stops at ``m`` sends none, so that the solver's
        ``stop`` can be message ``m``); the frame's callback asks after it. Steps that are
        not output frames are never at rest.
        """
        if self.rest is None or not (m == 0 or self._is_output(m)):
            return False
        if m not in self._rest_at:
            self._rest_at[m] = self.rest.update(sim.time, sim.snapshot()["velocity"])
        return self._rest_at[m]

    def _received(self, n, sim):
        """After the fluid fields of step ``n`` were read and checked: the checkpoint of
        step ``n`` if one waits for them (the solver wrote its time folder before them)."""
        if self._pending == n:
            self._checkpoint(sim, n, self._case_dir, self._scene_text)
            self._pending = None

    def _interrupt(self, n, sim, vf, case_dir, ends, solver, scene_text):
        """Stop at the start of macro step ``n`` after a signal: solver, checkpoint, raise."""
        signals = self.dem.signals
        name = signal.Signals(signals.signum).name
        self._log(f"{name}: stopping at macro step {n} (t = {sim.time:.6g} s)")
        header, fields = ends.incoming.read_step(n, self.exchange_timeout, peer=solver)
        self._check_fluid(n, header.time, fields, vf.grid)
        self._stop_solver(n, ends, solver)
        self._checkpoint(sim, n, case_dir, scene_text)
        raise RunInterrupted(
            f"{name}: coupled run stopped at t = {sim.time:.6g} s (macro step {n}, DEM step "
            f"{sim.n_steps}); demInterFoam stopped after writing its time folder, checkpoint "
            "written; continue with --resume",
            signals.signum,
        )

    def _stop_solver(self, n, ends, solver):
        """Send "stop" as message ``n`` and wait for the solver to exit 0."""
        ends.outgoing.write_step(n, n * self.dt_macro, {}, command="stop")
        code = solver.wait(timeout=STOP_TIMEOUT_S)
        if code != 0:
            raise FoamAppError(
                "demInterFoam", f"exited with status {code} after stop", solver.log_tail(), code
            )

    @contextlib.contextmanager
    def _fluid_guard(self, n, ends, solver):
        """Turn a dead or silent solver into a FoamAppError naming it, and stop a diverged one.

        The fields of a diverged step stay in the solver's time folder of that step (it is
        sent "stop"); ``--resume`` removes that folder with the others after the checkpoint.
        """
        try:
            yield
        except (ExchangePeerDied, ExchangeTimeout) as exc:
            code = solver.poll()
            if code is None:
                how = f"sent nothing within {self.exchange_timeout:g} s (stopped)"
            elif code < 0:
                how = f"was killed by {signal.Signals(-code).name} (status {code})"
            else:
                how = f"exited with status {code}"
            solver.stop()
            raise FoamAppError(
                "demInterFoam",
                f"{how} while the DEM waited for exchange step {n} (t = "
                f"{n * self.dt_macro:.6g} s); {self._kept()}",
                solver.log_tail(),
                code,
            ) from exc
        except FluidDiverged:
            with contextlib.suppress(Exception):  # best effort: the error says what matters
                self._stop_solver(n, ends, solver)
            raise

    def _check_fluid(self, n, t, fields, grid):
        """Raise FluidDiverged at the first non-finite value or speed above the bound."""
        bad = None
        for name in CHECKED_FIELDS:
            if name not in fields:
                continue
            arr = fields[name]
            if np.isfinite(arr).all():  # the usual case: one pass, no per-cell reduction
                continue
            finite = np.isfinite(arr) if arr.ndim == 1 else np.isfinite(arr).all(axis=1)
            if not finite.all():
                cells = np.flatnonzero(~finite)
                value = arr[cells[0]]
                bad = (name, int(cells[0]), f"{name} = {value} ({cells.size} cells not finite)")
                break
        if bad is None:
            bound = self.scene.run.max_speed
            u = fields["U"]
            speed2 = np.einsum("ij,ij->i", u, u)
            cell = int(np.argmax(speed2))
            if speed2[cell] > bound * bound:
                speed = np.sqrt(speed2)
                n_fast = int((speed > bound).sum())
                bad = (
                    "U",
                    cell,
                    f"|U| = {speed[cell]:.4g} m/s, above run.max_speed = {bound:g} m/s "
                    f"({n_fast} cells; a Courant explosion)",
                )
        if bad is None and "gradp" in fields:
            gp = fields["gradp"]
            g2 = np.einsum("ij,ij->i", gp, gp)
            cell = int(np.argmax(g2))
            if not g2[cell] > self.gradp_limit**2:
                return
            n_bad = int((g2 > self.gradp_limit**2).sum())
            bad = (
                "gradp",
                cell,
                f"|grad p| = {math.sqrt(g2[cell]):.4g} Pa/m, above the scene's bound "
                f"{self.gradp_limit:.4g} Pa/m ({n_bad} cells; coupling.runs.divergence.gradp_bound"
                ": 20 x (rho_max g + rho_f v / dt_macro + rho_f v^2 / h), v = "
                f"{self.speed_scale:.3g} m/s)",
            )
        if bad is None:
            return
        name, cell, what = bad
        nx, ny, _ = (int(v) for v in grid.shape)
        ijk = np.array([cell % nx, (cell // nx) % ny, cell // (nx * ny)])
        x, y, z = grid.origin + (ijk + 0.5) * grid.spacing
        raise FluidDiverged(
            f"demInterFoam diverged: {what} in cell {cell} (centre {x:.4g}, {y:.4g}, {z:.4g} m) "
            f"at exchange step {n}, t = {t:.6g} s; the run stopped before the DEM used it "
            f"(the solver wrote these fields to its time folder {t:.6g} for a look); "
            f"{self._kept()}; see {FLUID_DIR}/log.demInterFoam (a smaller coupled.fluid_dt "
            "or a lower Courant limit usually helps)",
            n,
            t,
            name,
            cell,
        )

    def _check_divergence(self, n, t, sim, solver):
        """Raise CouplingDiverged at the start of macro step ``n`` (time ``t``, s) if the bodies
        reverse at growing speeds or the solver's last macro step cost many times the usual
        CPU time (:class:`coupling.runs.divergence.DivergenceWatch`)."""
        found = self._watch.solver_cpu(process_tree_cpu_seconds(solver.pid))
        what = "solver CPU time"
        if found is None:
            velocity = np.empty_like(sim.bodies.velocity)
            velocity[sim.bodies.body_id] = sim.bodies.velocity
            found, what = self._watch.bodies(velocity), "body velocity"
        if found is None:
            return
        raise CouplingDiverged(
            f"coupled run diverging at exchange step {n}, t = {t:.6g} s: {found}; the run "
            f"stopped before the DEM used the fields; {self._kept()}; see "
            f"{FLUID_DIR}/log.demInterFoam and the coupling checks in run.log (a smaller "
            "coupled.fluid_dt usually helps)",
            n,
            t,
            what,
            -1,
        )

    def _progress_extra(self):
        if not self.history:
            return ""
        h = self.history[-1]
        return (
            f"(macro step {h['step']}: DEM {1e3 * h['dem_s']:.1f} ms, fluid "
            f"{1e3 * h['fluid_wait_s']:.1f} ms, exchange+mapping "
            f"{1e3 * (h['exchange_io_s'] + h['mapping_s']):.1f} ms)"
        )

    def _macro_step(self, n, sim, vf, ends, solver):
        """One macro step [t_n, t_{n+1}]; appends its record to :attr:`history`."""
        rec = {"step": n, "time": n * self.dt_macro}
        clock = time.monotonic
        t = clock()
        ends.incoming.wait_for_step(n, self.exchange_timeout, peer=solver)
        rec["fluid_wait_s"] = self._waited + clock() - t
        self._waited = 0.0
        t = clock()
        header, fields = ends.incoming.read_step(n, self.exchange_timeout, peer=solver)
        if abs(header.time - n * self.dt_macro) > 1e-9 * max(1.0, self.dt_macro * n):
            raise RuntimeError(
                f"fluid step {n} is at t = {header.time}, expected {n * self.dt_macro}"
            )
        self._check_fluid(n, header.time, fields, vf.grid)
        self._check_divergence(n, header.time, sim, solver)
        rec["exchange_io_s"] = clock() - t  # reading and checking the fluid's message
        self._received(n, sim)

        t = clock()
        u = fields["U"]
        cmap, floor = self._mapped(sim, vf)
        beta_user, record = self.exchange_forces.apply(sim, Received(fields, vf, cmap, floor.eps))
        rec.update(record)
        rec["mapping_s"] = clock() - t
        self.order.dem_step(self, n, rec, sim, vf, beta_user, u, ends, solver)
        for key in TIMING_KEYS[:-1]:
            self.timings[key] += rec[key]
        self.history.append(rec)

    def _mapped(self, sim, vf):
        """The cell map of ``sim``'s bodies as they are now and its floored solid fraction.

        Built once per body state: the map a serial step sends at its end is the next step's
        start map, and a concurrent step sends the map it started with (the bodies have not
        moved in between), so each macro step builds one map, not two.
        """
        state = (sim, sim.n_steps, sim.bodies.n)
        cached = self._map_cache
        if cached is not None and cached[0][0] is sim and cached[0][1:] == state[1:]:
            return cached[1], cached[2]
        cmap = vf.build_for(sim)
        volume = body_volumes(sim.bodies.diameter)
        floor = apply_eps_floor(vf.alpha_solid(cmap, volume), vf.grid, vf.eps_min)
        self._map_cache = (state, cmap, floor)
        return cmap, floor

    def send(self, n, rec, sim, vf, beta, velocity, u, ends, angular_velocity=None):
        """Map the bodies of ``sim`` and send exchange message ``n`` (alphaSolid, Us, Ksl).

        ``beta`` (B,) and ``velocity`` (B, 3) are per body in ``sim``'s order: the drag
        coefficients the DEM used over the step (kg/s) and the body velocity the fluid's
        drag relaxes to (m/s); ``u`` (C, 3) the fluid velocity the step's drag saw (for the
        Newton-3 check); ``angular_velocity`` (B, 3), rad/s, the spin resolved forcing holds
        the fluid at.
        """
        clock = time.monotonic
        t = clock()
        cmap, floor = self._mapped(sim, vf)
        ksl, us = momentum_exchange(cmap, beta, velocity, vf.grid.cell_volume)
        floor, us = self.exchange_forces.solid_fields(
            sim, vf, floor, us, velocity, angular_velocity
        )
        rec["mapping_s"] += clock() - t

        t = clock()
        ends.outgoing.write_step(
            n,
            n * self.dt_macro,
            {"alphaSolid": floor.alpha_solid, "Us": us, "Ksl": ksl},
            end_time=(n + 1) * self.dt_macro,
            write=self._is_output(n + 1),  # a time folder at each output time
        )
        rec["exchange_io_s"] += clock() - t
        t = clock()  # the checks after the message: the fluid is already at work
        rec["newton3_rel_error"] = self._newton3(cmap, ksl, us, u, beta, velocity, vf)
        rec["max_alpha_solid"] = float(floor.alpha_solid.max())
        rec["mapping_s"] += clock() - t

    @staticmethod
    def _newton3(cmap, ksl, us, u, beta, v_mean, vf):
        """|fluid reaction + particle drag| / |particle drag| (0 when there is no drag)."""
        reaction = (ksl * vf.grid.cell_volume) @ (us - u)
        drag = beta @ (cmap.gather(u) - v_mean)
        scale = max(float(np.linalg.norm(drag)), float(np.abs(beta) @ np.abs(v_mean).sum(axis=1)))
        if scale == 0.0:
            return 0.0
        return float(np.linalg.norm(reaction + drag)) / scale

    def summary(self):
        """Timing split and coupling overhead (what ``timings.json`` holds)."""
        n = max(1, len(self.history))
        keys = (*TIMING_KEYS, "case_s", "loop_s", "fluid_cpu_s", "reconstruct_s")
        totals = {k: float(self.timings.get(k, 0.0)) for k in keys}
        step_wall = sum(totals[k] for k in TIMING_KEYS[:-1])
        per_step = {k: totals[k] / n for k in TIMING_KEYS}
        overhead = (totals["exchange_io_s"] + totals["mapping_s"]) / max(step_wall, 1e-300)
        waiting = (totals["exchange_io_s"] + totals["fluid_wait_s"]) / max(step_wall, 1e-300)
        # (the last step of a pipelined run sends nothing: no message, no residual)
        n3 = [h["newton3_rel_error"] for h in self.history if "newton3_rel_error" in h]
        return {
            "n_macro_steps": len(self.history),
            "first_macro_step": self.first_step,
            "dt_macro": self.dt_macro,
            "dem_steps_per_macro": self.n_sub,
            "totals": totals,
            "per_macro_step": per_step,
            "overhead_fraction": overhead,
            "exchange_and_wait_fraction": waiting,
            "coupling_loss": coupling_loss(
                totals["loop_s"],
                totals["dem_s"],
                totals["fluid_cpu_s"],
                self.order.overlapped,
                self.cfg.n_procs,
            ),
            "n_procs": self.cfg.n_procs,
            "newton3_max_rel_error": max(n3) if n3 else 0.0,
            "checks": [
                {
                    "name": f.name,
                    "level": f.level,
                    "value": f.value,
                    "limit": f.limit,
                    "message": f.message,
                }
                for f in self.findings
            ],
            "steps": self.history,
        }

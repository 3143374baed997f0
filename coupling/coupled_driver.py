"""Run a scene whose fluid is ``"coupled"``: OpenFOAM (demInterFoam) and the DEM, file-coupled.

Steps of :meth:`CoupledRun.run`:

1. check the scene and lock the output folder (as the DEM driver does), write
   ``scene.resolved.toml``, build or pack the bodies;
2. generate the OpenFOAM case ``<out>/fluid`` (the ``slope`` kind: length, width and depth
   from the scene domain, still water level from ``fluid_properties.water_level``, periodic
   (cyclic) sides when ``domain.periodic_y``, cells of ``coupled.cell_size``, free surface
   from ``coupled.free_surface``; without a free surface the box is closed by a wall lid),
   with ``couplingProperties`` mode ``exchange``, the exchange folder ``<out>/fluid/exchange``,
   time folders every ``time.output_interval`` and ``case.foam`` for ParaView;
3. check the coupling (:mod:`coupling.coupling_checks`: warnings and refused scenes);
4. start demInterFoam once (:class:`coupling.foam_runner.LongRunningSolver`) and step:

   macro step ``dt_m = fluid_dt * fluid_steps_per_macro`` = ``m`` DEM steps (the DEM step is
   lowered to ``dt_m / m``). For each n: read the fluid fields of ``t_n`` (U, gradp,
   alpha.water); map them to the bodies with the void-fraction map of the bodies at ``t_n``
   (:class:`coupling.void_fraction.CellMap`, whose gather is the transpose of its scatter);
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

The solver is stopped (its whole process group) when anything fails. Outputs:
``particles.h5`` every output interval, the fluid time folders, ``vtk/particles.pvd``,
``run.log`` (the checks and progress lines), and ``timings.json`` with the wall time split
(DEM, fluid wait, exchange I/O, mapping, output) in total and per macro step, and the
coupling overhead (exchange I/O + mapping) as a fraction of the macro step's wall time; the
same numbers go into the run marker.

The fluid and DEM run one after the other (``coupled.concurrent`` is not implemented: a
warning, then sequential), on one fluid rank (``coupled.n_procs > 1``: a warning). Resolved
mode uses the ``"exact"`` map and the solver's ``forceDensity``: the force on a body is
``V_b * gather(forceDensity)`` (no torque), with ``Ksl = 0``.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from pathlib import Path

import numpy as np

from coupling.config import SceneError, scene_to_dict, write_resolved_scene
from coupling.coupling_checks import check_coupling, report_findings, terminal_velocity
from coupling.dem_driver import DemRun
from coupling.drag import CoupledFluidForces, momentum_exchange
from coupling.errors import FoamAppError
from coupling.exchange import dem_endpoints
from coupling.foam_case import (
    CouplingSettings,
    FluidProperties,
    RunControl,
    SlopeCase,
    generate_case,
)
from coupling.foam_io import read_n_cells, write_internal_field
from coupling.foam_runner import LongRunningSolver
from coupling.progress import Progress
from coupling.run_folder import RunFolder
from coupling.toml_write import dumps_toml
from coupling.void_fraction import UniformGrid, VoidFraction, apply_eps_floor, body_volumes
from dem.output import ParticleFileWriter, export_paraview, read_particle_file

#: Folder of the OpenFOAM case inside the run folder.
FLUID_DIR = "fluid"
#: Exchange folder inside the case.
EXCHANGE_DIR = "exchange"
#: Longest wait for one fluid macro step, s.
EXCHANGE_TIMEOUT_S = 600.0
#: Longest wait for the solver to exit after "stop", s.
STOP_TIMEOUT_S = 60.0
#: Timing keys of the split, in the order reported.
TIMING_KEYS = ("dem_s", "fluid_wait_s", "exchange_io_s", "mapping_s", "output_s")


def _write_json_atomic(path, data):
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _user(arr, body_id):
    """Array in internal body order -> user order."""
    out = np.empty_like(arr)
    out[body_id] = arr
    return out


class CoupledRun:
    """A coupled CFD-DEM run of one scene (``fluid = "coupled"``).

    Parameters
    ----------
    scene : coupling.config.Scene
    out_dir : str or Path
        Run folder (the fluid case goes to ``out_dir/fluid``).
    overwrite : bool
        Replace a previous run in ``out_dir``.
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
        self, scene, out_dir, *, overwrite=False, vtk=True, exchange_timeout=EXCHANGE_TIMEOUT_S
    ):
        if scene.fluid != "coupled" or scene.coupled is None:
            raise SceneError(f'{scene.name}: CoupledRun needs fluid = "coupled"')
        self.scene = scene
        self.cfg = scene.coupled
        self.out = Path(out_dir)
        self.overwrite = overwrite
        self.vtk = vtk
        self.exchange_timeout = float(exchange_timeout)
        self.dem = DemRun(scene, out_dir, overwrite=overwrite, vtk=False)
        self.dt_macro = self.cfg.fluid_dt * self.cfg.fluid_steps_per_macro
        self.n_sub = max(1, math.ceil(self.dt_macro / self.dem.dt * (1.0 - 1e-12)))
        self.dt = self.dt_macro / self.n_sub
        self.dem.dt = self.dt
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
        self.timings = dict.fromkeys(TIMING_KEYS, 0.0)
        self.history = []
        self.findings = []
        self.solver = None
        self._log_lines = []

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
        """The :class:`coupling.foam_case.SlopeCase` of this scene (fluid coordinates)."""
        s, c, fp = self.scene, self.cfg, self.scene.fluid_properties
        lo, ext = np.asarray(s.domain.lower), np.asarray(s.domain.extent)
        return SlopeCase(
            length=float(ext[0]),
            width=float(ext[1]),
            depth=float(ext[2]),
            water_depth=float(np.clip(fp.water_level - lo[2], 0.0, ext[2])),
            cell_size=c.cell_size,
            sides="cyclic" if s.domain.periodic_y else "wall",
            free_surface=c.free_surface,
            top="wall",
            fluid=FluidProperties(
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
                write_precision=10,
            ),
            coupling=CouplingSettings(
                mode="exchange",
                resolved=c.mode == "resolved",
                eps_min=c.eps_min,
                exchange_dir=EXCHANGE_DIR,
                exchange_timeout=self.exchange_timeout,
            ),
        )

    def _grid(self, case_dir):
        """The case's uniform grid moved into DEM coordinates (domain.lower = mesh lower)."""
        g = UniformGrid.from_case(case_dir)
        return UniformGrid(
            np.asarray(self.scene.domain.lower, dtype=np.float64), g.spacing, g.shape, g.periodic
        )

    # ------------------------------------------------------------------ checks
    def _v_max(self, sim):
        s = self.scene
        g = float(np.linalg.norm(s.gravity))
        fp = s.fluid_properties
        d = sim.bodies.diameter
        w = terminal_velocity(float(d.max()), s.material.density, fp.density, fp.viscosity, g)
        fall = math.sqrt(2.0 * g * s.domain.extent[2])
        v0 = float(np.sqrt((sim.bodies.velocity**2).sum(axis=1)).max())
        return min(s.run.max_speed, max(min(w, fall), v0))

    def check(self, sim, eps_field):
        """Run the coupling checks (warnings, and an error for a divergent scene)."""
        s, fp = self.scene, self.scene.fluid_properties
        d = sim.bodies.diameter
        eps_bed = float(eps_field.min())
        if s.particles.source == "generated":
            eps_bed = min(eps_bed, 1.0 - s.particles.packing.solid_fraction_guess)
        eps_bed = max(eps_bed, self.cfg.eps_min)
        self.findings = check_coupling(
            d_min=float(d.min()),
            d_max=float(d.max()),
            rho_s=s.material.density,
            rho_f=fp.density,
            mu=fp.viscosity,
            dt_macro=self.dt_macro,
            n_sub=self.n_sub,
            cell_size=self.cfg.cell_size,
            mode=self.cfg.mode,
            v_max=self._v_max(sim),
            eps_bed=eps_bed,
            drag_law=fp.drag_law,
            g=float(np.linalg.norm(s.gravity)),
        )
        for f in self.findings:
            if f.level == "ok":
                self._log(f"coupling check {f.name}: ok: {f.message}")
        report_findings(self.findings, log=self._log)

    # ------------------------------------------------------------------ running
    def run(self):
        """Run the scene; returns the path of ``particles.h5``."""
        s = self.scene
        with RunFolder(self.out, s.name, overwrite=self.overwrite) as folder:
            write_resolved_scene(s, self.out)
            self._log(
                f"macro step {self.dt_macro:.4g} s = {self.n_sub} DEM steps of "
                f"{self.dt:.4g} s ({self.dem.dt_limit.describe()}); "
                f"{self.n_macro} macro steps"
            )
            if self.cfg.concurrent:
                warnings.warn(
                    "coupled.concurrent is not implemented; running sequentially", stacklevel=2
                )
            if self.cfg.n_procs > 1:
                warnings.warn(
                    "coupled.n_procs > 1 is not implemented; the fluid runs on one rank",
                    stacklevel=2,
                )
            (bodies, spheres), report = self.dem._bodies()
            _write_json_atomic(self.out / "packing.json", report)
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
            self._write_initial_solid_fraction(case_dir, vf, cmap, sim)
            h5 = self._loop(sim, vf, case_dir)
            if self.vtk:
                export_paraview(read_particle_file(h5), self.out / "vtk")
            summary = self.summary()
            _write_json_atomic(self.out / "timings.json", summary)
            folder.write_marker(
                "finished",
                timings=summary["totals"],
                per_macro_step=summary["per_macro_step"],
                overhead_fraction=summary["overhead_fraction"],
                n_steps=sim.n_steps,
            )
        return h5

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

    def _loop(self, sim, vf, case_dir):
        s = self.scene
        n_cells = read_n_cells(case_dir)
        if n_cells != vf.grid.n_cells:
            raise RuntimeError(f"mesh has {n_cells} cells, the grid {vf.grid.n_cells}")
        ends = dem_endpoints(case_dir / EXCHANGE_DIR, n_cells)
        h5 = self.out / "particles.h5"
        b = sim.bodies
        wall0 = time.monotonic()
        with ParticleFileWriter(
            h5,
            diameter=sim._in_user_order(b.diameter),
            mass=sim._in_user_order(b.mass),
            shape_index=sim._in_user_order(b.shape),
            shapes=self.dem.shapes.as_output_dict(),
            attrs={
                "scene": dumps_toml(scene_to_dict(s)),
                "dt": self.dt,
                "dt_macro": self.dt_macro,
                "units": "SI",
            },
        ) as writer:
            self._append(writer, sim)
            self.solver = LongRunningSolver("demInterFoam", case_dir)
            with self.solver as solver:
                for n in range(self.n_macro):
                    self._macro_step(n, sim, vf, ends, solver)
                    if (n + 1) % self.out_every == 0 or n + 1 == self.n_macro:
                        t = time.monotonic()
                        self._append(writer, sim)
                        self.timings["output_s"] += time.monotonic() - t
                    self.progress.update(sim.time, self._progress_extra())
                ends.outgoing.write_step(
                    self.n_macro, self.n_macro * self.dt_macro, {}, command="stop"
                )
                code = solver.wait(timeout=STOP_TIMEOUT_S)
                if code != 0:
                    raise FoamAppError(
                        "demInterFoam",
                        f"exited with status {code} after stop",
                        solver.log_tail(),
                        code,
                    )
        self.timings["loop_s"] = time.monotonic() - wall0
        self.progress.update(sim.time, self._progress_extra(), force=True)
        return h5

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
        rec["fluid_wait_s"] = clock() - t
        t = clock()
        header, fields = ends.incoming.read_step(n, self.exchange_timeout, peer=solver)
        rec["exchange_io_s"] = clock() - t
        if abs(header.time - n * self.dt_macro) > 1e-9 * max(1.0, self.dt_macro * n):
            raise RuntimeError(
                f"fluid step {n} is at t = {header.time}, expected {n * self.dt_macro}"
            )

        t = clock()
        u = fields["U"]
        volume = body_volumes(sim.bodies.diameter)
        cmap = vf.build_for(sim)
        eps = vf.fluid_fraction(cmap, volume).eps
        if self.cfg.mode == "resolved":
            force = volume[:, None] * cmap.gather(fields["forceDensity"])
            sim.set_fluid_loads(force=_user(force, sim.bodies.body_id), beta=np.zeros(sim.bodies.n))
            beta_user = np.zeros(sim.bodies.n)
        else:
            loads = self.forces.apply(sim, cmap, u, fields["gradp"], fields["alpha.water"], eps)
            beta_user = _user(loads["beta_drag"], sim.bodies.body_id)
        rec["mapping_s"] = clock() - t

        t = clock()
        v_sum = np.zeros((sim.bodies.n, 3))
        for _ in range(self.n_sub):
            sim.step(1)
            v_sum[sim.bodies.body_id] += sim.bodies.velocity
        rec["dem_s"] = clock() - t
        self.dem._check_domain(sim)  # run.stop_on_leave: the fluid mesh ends at the domain

        t = clock()
        ids = sim.bodies.body_id
        v_mean = v_sum[ids] / self.n_sub
        beta = beta_user[ids]
        volume = body_volumes(sim.bodies.diameter)
        cmap = vf.build_for(sim)
        floor = apply_eps_floor(vf.alpha_solid(cmap, volume), vf.grid, vf.eps_min)
        ksl, us = momentum_exchange(cmap, beta, v_mean, vf.grid.cell_volume)
        if self.cfg.mode == "resolved":
            us = cmap.scatter(volume[:, None] * v_mean)
            vs = cmap.scatter(volume)
            has = vs > 0.0
            us[has] /= vs[has, None]
            us[~has] = 0.0
        rec["newton3_rel_error"] = self._newton3(cmap, ksl, us, u, beta, v_mean, vf)
        rec["mapping_s"] += clock() - t
        rec["max_alpha_solid"] = float(floor.alpha_solid.max())

        t = clock()
        ends.outgoing.write_step(
            n,
            n * self.dt_macro,
            {"alphaSolid": floor.alpha_solid, "Us": us, "Ksl": ksl},
            end_time=(n + 1) * self.dt_macro,
        )
        rec["exchange_io_s"] += clock() - t
        for key in TIMING_KEYS[:-1]:
            self.timings[key] += rec[key]
        self.history.append(rec)

    @staticmethod
    def _newton3(cmap, ksl, us, u, beta, v_mean, vf):
        """|fluid reaction + particle drag| / |particle drag| (0 when there is no drag)."""
        reaction = ((ksl * vf.grid.cell_volume)[:, None] * (us - u)).sum(axis=0)
        drag = (beta[:, None] * (cmap.gather(u) - v_mean)).sum(axis=0)
        scale = max(float(np.linalg.norm(drag)), float(np.abs(beta[:, None] * v_mean).sum()))
        if scale == 0.0:
            return 0.0
        return float(np.linalg.norm(reaction + drag)) / scale

    def summary(self):
        """Timing split and coupling overhead (what ``timings.json`` holds)."""
        n = max(1, len(self.history))
        totals = {k: float(self.timings.get(k, 0.0)) for k in (*TIMING_KEYS, "case_s", "loop_s")}
        step_wall = sum(totals[k] for k in TIMING_KEYS[:-1])
        per_step = {k: totals[k] / n for k in TIMING_KEYS}
        overhead = (totals["exchange_io_s"] + totals["mapping_s"]) / max(step_wall, 1e-300)
        waiting = (totals["exchange_io_s"] + totals["fluid_wait_s"]) / max(step_wall, 1e-300)
        n3 = [h["newton3_rel_error"] for h in self.history]
        return {
            "n_macro_steps": len(self.history),
            "dt_macro": self.dt_macro,
            "dem_steps_per_macro": self.n_sub,
            "totals": totals,
            "per_macro_step": per_step,
            "overhead_fraction": overhead,
            "exchange_and_wait_fraction": waiting,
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

    @staticmethod
    def _append(writer, sim):
        snap = sim.snapshot()
        writer.append(
            sim.time,
            snap["position"],
            snap["velocity"],
            snap["quaternion"],
            snap["angular_velocity"],
        )

"""Run a fluid-only scene: generate its OpenFOAM case, mesh it, run the solver with progress.

Steps of :meth:`FoamRun.run` (``gravelfoam foam SCENE --out DIR``):

1. check that every application the scene needs is installed (``blockMesh``, ``setFields``,
   the solver; ``decomposePar``, ``mpirun``, ``reconstructPar`` for ``run.n_procs > 1``), so
   a missing OpenFOAM is reported before the output folder is touched;
2. prepare and lock ``DIR`` (:class:`coupling.runs.run_folder.RunFolder`: ``--overwrite``
   replaces an earlier run, ``--resume`` continues one) and write ``DIR/scene.resolved.toml``;
3. generate the case in ``DIR/fluid`` (:func:`coupling.foam.case.generate_case`: templates,
   ``caseParameters``, ``blockMesh``, ``setFields``), and for ``n_procs > 1`` decompose it
   (``simple`` method, :func:`coupling.foam.scene.decomposition_split`);
4. run the solver (``interFoam`` or ``demInterFoam``, ``mpirun -np N ... -parallel`` when
   parallel) in the background with its output in ``DIR/fluid/log.<solver>``, printing the
   solver's simulated time against the end time with an ETA to stderr;
5. for ``n_procs > 1`` reconstruct the new time folders (``reconstructPar -newTimes``), so
   ParaView opens ``DIR/fluid/case.foam`` as a serial case;
6. record the wall time, cells, time steps and cost per cell and step in the run marker
   ``DIR/gravelfoam-run.json``.

Every application logs to ``log.<app>`` in the case folder; a failure raises
:class:`coupling.foam.errors.FoamAppError` naming it and quoting its log tail. SIGINT or SIGTERM
stops the solver's whole process group and raises :class:`FoamRunInterrupted` (exit status
128 + signal; the marker says ``"interrupted"``). The case keeps its last written time
folder, and ``--resume`` continues from it (``controlDict`` says ``startFrom latestTime``);
the scene must then be the one the folder was made with. A time folder the solver was stopped
in the middle of writing (a file cut short, files missing:
:func:`coupling.foam.case.incomplete_times`) is renamed ``T.incomplete``, after the stop and
again before a resume, so the run continues from the newest complete one.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

from coupling.foam.case import (
    CASE_PARAMETERS,
    generate_case,
    set_aside_incomplete_times,
    time_directories,
    time_roots,
)
from coupling.foam.env import find_app, foam_environment
from coupling.foam.errors import FoamAppError
from coupling.foam.runner import LongRunningSolver, decompose, mpirun_prefix, reconstruct
from coupling.foam.scene import FoamScene, load_foam_scene, write_resolved_foam_scene
from coupling.runs.progress import Progress
from coupling.runs.run_folder import RunFolder, RunFolderError
from coupling.runs.signals import StopSignals
from coupling.scene.schema import RESOLVED_SCENE_NAME, SceneError

#: Name of the OpenFOAM case folder inside the run folder (as for coupled runs).
CASE_DIR_NAME = "fluid"
#: Wall seconds between two looks at the solver's log.
POLL_S = 0.2
#: Wall-clock limit of the one-shot applications (blockMesh, setFields, decomposePar, ...), s.
APP_TIMEOUT_S = 3600.0
_TIME_LINE = re.compile(rb"^Time = ([-+0-9.eE]+)\s*$", re.M)


class FoamRunInterrupted(RuntimeError):
    """The run was stopped by SIGINT or SIGTERM (the solver's process group was stopped).

    Attributes
    ----------
    signum : int
        The signal.
    exit_code : int
        128 + signum (130 for SIGINT).
    run_status : str
        ``"interrupted"`` (the run marker's status).
    """

    run_status = "interrupted"

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum


class _LogFollower:
    """Read the ``Time = t`` lines a solver appends to its log, incrementally.

    Parameters
    ----------
    path : Path
        The solver's log file.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._offset = 0
        self._rest = b""
        self.time: float | None = None
        self.n_steps = 0

    def poll(self) -> float | None:
        """Read what was appended; return the latest simulated time seen, s (None if none)."""
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except OSError:
            return self.time
        self._offset += len(data)
        text = self._rest + data
        cut = text.rfind(b"\n") + 1
        self._rest = text[cut:]
        for match in _TIME_LINE.finditer(text[:cut]):
            try:
                self.time = float(match.group(1))
            except ValueError:
                continue
            self.n_steps += 1
        return self.time


class FoamRun:
    """A fluid-only run of one scene (see the module docstring).

    Parameters
    ----------
    scene : coupling.foam.scene.FoamScene
        The checked scene.
    out_dir : str or Path
        Run folder; the case is ``out_dir/fluid``.
    overwrite : bool
        Replace an earlier run in ``out_dir``.
    resume : bool
        Continue the run in ``out_dir`` from its latest written time.
    progress_every : float
        Wall seconds between progress lines.
    stream : file or None
        Where progress goes (default stderr).

    Attributes
    ----------
    case_dir : Path
        The OpenFOAM case folder.
    n_steps : int
        Solver time steps of the last :meth:`run`.
    solver_wall_s : float
        Wall time of the solver in the last :meth:`run`, s.
    """

    def __init__(
        self,
        scene: FoamScene,
        out_dir,
        *,
        overwrite: bool = False,
        resume: bool = False,
        progress_every: float = 5.0,
        stream=None,
    ):
        if not isinstance(scene, FoamScene):
            raise TypeError(f"FoamRun needs a FoamScene, got {type(scene).__name__}")
        self.scene = scene
        self.out = Path(out_dir)
        self.case_dir = self.out / CASE_DIR_NAME
        self.overwrite = overwrite
        self.resume = resume
        self.progress = Progress(scene.name, 0.0, scene.case.run.end_time, progress_every, stream)
        self.n_steps = 0
        self.solver_wall_s = 0.0

    def applications(self) -> list[str]:
        """The OpenFOAM applications this run starts, in order."""
        apps = ["blockMesh", "setFields"]
        if self.scene.n_procs > 1:
            apps.append("decomposePar")
        apps.append(self.scene.solver)
        if self.scene.n_procs > 1:
            apps.append("reconstructPar")
        return apps

    def check_installed(self) -> None:
        """Raise :class:`coupling.foam.errors.FoamNotInstalledError` naming what is missing."""
        env = foam_environment()
        for app in self.applications():
            find_app(app, env)
        if self.scene.n_procs > 1:
            mpirun_prefix(self.scene.n_procs, env)

    def _check_resumable(self) -> None:
        """Raise RunFolderError unless ``out`` holds a case made from this same scene."""
        resolved = self.out / RESOLVED_SCENE_NAME
        if not (self.case_dir / CASE_PARAMETERS).is_file() or not resolved.is_file():
            raise RunFolderError(
                f"nothing to resume in {self.out}: no fluid-only run there "
                f"({CASE_DIR_NAME}/{CASE_PARAMETERS} or {RESOLVED_SCENE_NAME} missing)"
            )
        try:
            before = load_foam_scene(resolved)
        except SceneError as exc:
            raise RunFolderError(f"cannot resume {self.out}: {exc}") from None
        if before != self.scene:
            raise RunFolderError(
                f"cannot resume {self.out}: it was made from another scene (see "
                f"{resolved}); pass --overwrite to start it again"
            )

    def run(self) -> Path:
        """Generate (unless resuming) and run the case; return the case folder.

        Raises
        ------
        coupling.foam.errors.FoamNotInstalledError
            If OpenFOAM, the solver or MPI is missing (before anything is written).
        coupling.runs.run_folder.RunFolderError
            If ``out_dir`` cannot be used (another run, locked, nothing to resume).
        coupling.foam.errors.FoamAppError
            If an application fails (the message quotes its log).
        FoamRunInterrupted
            On SIGINT or SIGTERM.
        """
        self.check_installed()
        with StopSignals(
            lambda signum: FoamRunInterrupted(f"stopped by {signal.Signals(signum).name}", signum)
        ) as stop:
            if self.resume:
                self._check_resumable()
            with RunFolder(
                self.out, self.scene.name, overwrite=self.overwrite, resume=self.resume
            ) as folder:
                if self.resume:
                    folder.mark_running()  # _check_resumable passed
                    self._set_aside_incomplete()
                else:
                    write_resolved_foam_scene(self.scene, self.out)
                    self.progress.message(
                        f"{self.scene.kind} case, {self.scene.n_cells} cells "
                        f"({' x '.join(map(str, self.scene.cell_counts))}), "
                        f"{self.scene.solver} on {self.scene.n_procs} rank(s)"
                    )
                    generate_case(self.scene.case, self.out, CASE_DIR_NAME, timeout=APP_TIMEOUT_S)
                    if self.scene.n_procs > 1:
                        decompose(
                            self.case_dir,
                            self.scene.n_procs,
                            "simple",
                            n=self.scene.split,
                            timeout=APP_TIMEOUT_S,
                        )
                self._solve(stop)
                if self.scene.n_procs > 1:
                    reconstruct(self.case_dir, ["-newTimes"], timeout=APP_TIMEOUT_S)
                folder.write_marker("finished", **self.summary())
        return self.case_dir

    def _time_roots(self) -> list[Path]:
        """The folders holding the time folders: the case, or its ``processorN`` folders."""
        return time_roots(self.case_dir) if self.scene.n_procs > 1 else [self.case_dir]

    def _set_aside_incomplete(self) -> None:
        """Rename the time folders the solver did not finish writing (progress lines)."""
        for root in self._time_roots():
            for line in set_aside_incomplete_times(root):
                where = "" if root == self.case_dir else f" of {root.name}"
                self.progress.message(f"{line}{where}: set aside as .incomplete")

    def _start_time(self) -> float:
        """Latest time the solver starts from, s (``startFrom latestTime``)."""
        times = time_directories(self._time_roots()[0])
        return times[-1][0] if times else 0.0

    def _solve(self, stop: StopSignals) -> None:
        """Run the solver to its end time, with progress lines; raise on failure or signal."""
        app = self.scene.solver
        t0 = self._start_time()
        self.progress.restart(t0)
        self.progress.message(f"{app}: t = {t0:.4g} -> {self.scene.case.run.end_time:.4g} s")
        solver = LongRunningSolver(app, self.case_dir, n_procs=self.scene.n_procs)
        follow = _LogFollower(solver.log_path)
        wall0 = time.monotonic()
        with solver:
            stop.armed = True
            try:
                while solver.is_alive and stop.signum is None:
                    time.sleep(POLL_S)
                    t = follow.poll()
                    if t is not None:
                        self.progress.update(t, f"(step {follow.n_steps})")
            finally:
                stop.armed = False
            if stop.signum is not None:
                solver.stop()
                self._set_aside_incomplete()
                name = signal.Signals(stop.signum).name
                raise FoamRunInterrupted(
                    f"{app} stopped by {name} at t = {follow.time} s; the case keeps its last "
                    f"written time: continue with --resume",
                    stop.signum,
                )
            code = solver.wait()
        self.solver_wall_s = time.monotonic() - wall0
        t = follow.poll()
        self.n_steps = follow.n_steps
        if code != 0:
            raise FoamAppError(
                app,
                f"exited with status {code} (case {self.case_dir})",
                solver.log_tail(),
                code,
            )
        self.progress.message(
            f"{app} done: t = {t if t is not None else t0:.4g} s, {self.n_steps} time steps in "
            f"{self.solver_wall_s:.1f} s; open {self.case_dir / 'case.foam'} in ParaView"
        )

    def summary(self) -> dict[str, object]:
        """Numbers of the last run: cells, steps, solver wall time, s per cell and step."""
        n_cells = self.scene.n_cells
        per = self.solver_wall_s / (n_cells * self.n_steps) if self.n_steps else None
        return {
            "case": self.scene.kind,
            "solver": self.scene.solver,
            "n_procs": self.scene.n_procs,
            "n_cells": n_cells,
            "n_time_steps": self.n_steps,
            "solver_wall_s": round(self.solver_wall_s, 3),
            "s_per_cell_step": per,
        }

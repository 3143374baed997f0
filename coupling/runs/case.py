"""``gravelfoam case``: plan, run and post-process a set of scenes, like make.

Each scene runs into ``ROOT/<name>``. Before anything runs, every scene is loaded and checked
(names distinct, each run set up as far as it can be without writing), and each folder gets
one action (:func:`plan_job`):

* ``run``: the folder is missing or empty;
* ``done``: it holds a finished run of the same resolved scene (the run marker's
  ``scene_digest`` equals :func:`coupling.scene.schema.scene_digest`): nothing runs, the
  report's path is printed;
* ``resume``: it holds an unfinished run (interrupted, failed, or killed while running) of the
  same scene with a checkpoint that fits it: the run continues from that checkpoint;
* ``rerun``: the scene changed (another digest, or a marker written before digests), the run
  cannot be resumed (no checkpoint), or ``--overwrite``: the folder's run is replaced.

A folder that is not a run folder, or one another process runs in, is refused by
:class:`coupling.runs.run_folder.RunFolder` as for ``gravelfoam run``.

Ensembles (``--seeds N``): each scene is run N times with packing seeds ``seed, seed+1, ...``
under the names ``<name>_seed<k>``, so the realisation spread of every metric can be measured
(:mod:`postprocess.ensemble`).

Quiescent twins (default; ``--no-twin`` skips them): every coupled scene with generated
particles is also run as its twin :func:`quiescent_twin`, the same scene and packing in still
water (``fluid = "quiescent"``, no ``[coupled]`` section, the same end time), named
``<name>_quiescent_twin``. The coupled run's report then sets each metric beside the twin's
(:mod:`postprocess.twin`): the measured answer to "does this scene need the CFD?". Twins are
queued after every coupled scene, so each finds its packing in the packing cache
(:mod:`dem.packing_cache`) instead of packing again.

Side by side (``--jobs N``): up to N scenes run at once, each in its own process with
``NUMBA_NUM_THREADS = cores // N`` (at least 1) and its output in ``ROOT/logs/<name>.log``;
the parent prints each run's latest progress line (when it changed) every few seconds and,
for a run that fails, the tail of its log. SIGINT/SIGTERM reach every run, which each write a final
checkpoint; a second ``case`` then resumes them.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from coupling.runs.run_folder import MARKER, RunFolderError, read_marker
from coupling.scene.schema import Scene, SceneError, scene_digest, scene_text

#: Seconds between the parent's progress lines while runs go side by side.
PROGRESS_EVERY = 10.0

#: Most packing seeds of one ``--seeds`` ensemble.
MAX_SEEDS = 64


@dataclass(frozen=True)
class Job:
    """One scene of a case and what to do with its folder.

    Attributes
    ----------
    scene : Scene
    folder : Path
        ``ROOT/<scene name>``.
    action : str
        ``"run"``, ``"resume"``, ``"rerun"`` or ``"done"``.
    reason : str
        Why (printed).
    """

    scene: Scene
    folder: Path
    action: str
    reason: str

    @property
    def overwrite(self):
        return self.action == "rerun"

    @property
    def resume(self):
        return self.action == "resume"


def seeded_scenes(scenes, n_seeds):
    """The scenes of an ensemble: each scene with ``n_seeds`` packing seeds.

    Parameters
    ----------
    scenes : list of Scene
    n_seeds : int
        1 returns ``scenes`` unchanged.

    Returns
    -------
    list of Scene
        Grouped by scene: ``<name>_seed<s>`` for ``s = seed, seed + 1, ...``.

    Raises
    ------
    SceneError
        ``n_seeds`` outside [1, MAX_SEEDS], or a scene without generated particles (an explicit
        body list has no packing seed).
    """
    if not 1 <= n_seeds <= MAX_SEEDS:
        raise SceneError(f"--seeds = {n_seeds}: must be in [1, {MAX_SEEDS}]")
    if n_seeds == 1:
        return list(scenes)
    out = []
    for scene in scenes:
        p = scene.particles
        if not hasattr(p, "seed"):
            raise SceneError(
                f"{scene.source_path}: --seeds = {n_seeds}: particles.source = "
                f"{p.source!r} has no packing seed (only generated particles can be re-packed)"
            )
        for k in range(n_seeds):
            seed = p.seed + k
            out.append(
                dataclasses.replace(
                    scene,
                    name=f"{scene.name}_seed{seed}",
                    particles=dataclasses.replace(p, seed=seed),
                )
            )
    return out


#: Suffix of a coupled scene's quiescent twin.
TWIN_SUFFIX = "_quiescent_twin"


def quiescent_twin(scene):
    """The coupled ``scene`` in still water: its quiescent twin.

    Everything but the fluid is the scene's own (packing and seed, material, walls, end time,
    outputs), so the twin starts from the same packed state; the fluid is the quiescent-water
    model of :mod:`coupling.physics.quiescent` with the scene's water level, densities, drag
    law and added mass. The DEM step is the scene's: the coupled run shortens it to divide its
    macro step (to no less than ``(n - 1) / n`` of it, ``n`` DEM steps per macro step), the
    twin does not, so its frames' times differ by that much.

    Parameters
    ----------
    scene : Scene
        A scene with ``fluid = "coupled"``.

    Returns
    -------
    Scene
        Named ``<name>_quiescent_twin``.
    """
    if scene.fluid != "coupled":
        raise SceneError(f"{scene.name}: fluid = {scene.fluid!r} has no quiescent twin")
    return dataclasses.replace(
        scene,
        name=scene.name + TWIN_SUFFIX,
        description=f"quiescent-water twin of {scene.name}: {scene.description}",
        fluid="quiescent",
        coupled=None,
    )


def has_twin(scene):
    """Whether ``case`` runs a quiescent twin of ``scene`` (coupled, generated particles)."""
    return scene.fluid == "coupled" and scene.particles.source == "generated"


def with_twins(runs):
    """``runs`` followed by the quiescent twin of each of them that has one.

    Returns
    -------
    list of Scene
        The runs in their order, then the twins in the same order (so that, side by side, the
        coupled runs start first and store their packings for their twins).
    """
    return list(runs) + [quiescent_twin(s) for s in runs if has_twin(s)]


def twin_pairs(jobs):
    """{folder of a coupled run: folder of its twin} among ``jobs``."""
    by_name = {j.scene.name: j.folder for j in jobs}
    return {
        by_name[name[: -len(TWIN_SUFFIX)]]: folder
        for name, folder in by_name.items()
        if name.endswith(TWIN_SUFFIX) and name[: -len(TWIN_SUFFIX)] in by_name
    }


def plan_job(scene, folder, overwrite=False):
    """What ``case`` does with one scene's folder (see the module docstring).

    Parameters
    ----------
    scene : Scene
    folder : Path
    overwrite : bool

    Returns
    -------
    Job

    Raises
    ------
    RunFolderError
        The marker is unreadable (nothing is deleted).
    """
    folder = Path(folder)
    if not folder.is_dir() or not any(folder.iterdir()):
        return Job(scene, folder, "run", "new")
    if not (folder / MARKER).exists():
        # RunFolder refuses it with its own message
        return Job(scene, folder, "run", "not a run folder")
    info = read_marker(folder)
    if overwrite:
        return Job(scene, folder, "rerun", "--overwrite")
    if info.get("scene_digest") != scene_digest(scene) or info["scene"] != scene.name:
        why = "the scene changed" if "scene_digest" in info else "a run without a scene digest"
        return Job(scene, folder, "rerun", why)
    if info["status"] == "finished":
        return Job(scene, folder, "done", "finished, same scene")
    from coupling.runs.checkpoint import checkpoint_to_resume

    try:
        checkpoint_to_resume(folder, scene_text(scene), scene.source_path)
    except RunFolderError as exc:
        return Job(scene, folder, "rerun", f"{info['status']}, cannot resume: {exc}")
    return Job(scene, folder, "resume", f"{info['status']}, resuming from its checkpoint")


def report_path(folder):
    """Where ``gravelfoam post`` writes a run's report."""
    return Path(folder) / "results" / "report.md"


# --------------------------------------------------------------------------- side by side
def _child(job, log_path):
    """Body of one run's process: output to its log, exit with the run's status.

    The process leads its own process group, so a Ctrl-C at the terminal reaches the parent
    only, which passes it on once (:func:`run_side_by_side`).
    """
    os.setpgid(0, 0)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115 (the process's own)
    sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
    from coupling.runs.cli import run_and_report

    sys.exit(run_and_report(job.scene, job.folder, job.overwrite, job.resume))


def _last_line(path):
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode("utf-8", "replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _tail(path, n=20):
    try:
        lines = Path(path).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def run_side_by_side(jobs, root, n_jobs, stream=None):
    """Run ``jobs`` (none "done"), up to ``n_jobs`` at once, each in its own process.

    Parameters
    ----------
    jobs : list of Job
    root : Path
        Logs go to ``root/logs/<name>.log``.
    n_jobs : int
    stream : file, optional
        Progress lines (default stderr).

    Returns
    -------
    list of int
        Exit status of each job, in order (see ``gravelfoam --help``).
    """
    stream = stream or sys.stderr
    logs = Path(root) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    cores = os.cpu_count() or 1
    threads = max(1, cores // max(1, min(n_jobs, len(jobs))))
    ctx = multiprocessing.get_context("spawn")
    pending = list(range(len(jobs)))
    running = {}
    status = [None] * len(jobs)
    stop = []

    def forward(signum, _frame):
        stop.append(signum)
        for proc in running.values():
            if proc.is_alive():
                os.kill(proc.pid, signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    last_print = 0.0
    shown = {}  # the progress line last printed of each job
    try:
        while pending or running:
            while pending and len(running) < n_jobs and not stop:
                k = pending.pop(0)
                log = logs / f"{jobs[k].scene.name}.log"
                log.write_text(
                    f"gravelfoam case: {jobs[k].action} {jobs[k].folder} ({jobs[k].reason})\n",
                    encoding="utf-8",
                )
                proc = ctx.Process(target=_child, args=(jobs[k], log), daemon=False)
                # read by Numba when the child imports it (a spawned child copies the
                # environment at its start)
                before = os.environ.get("NUMBA_NUM_THREADS")
                os.environ["NUMBA_NUM_THREADS"] = str(threads)
                try:
                    proc.start()
                finally:
                    if before is None:
                        del os.environ["NUMBA_NUM_THREADS"]
                    else:
                        os.environ["NUMBA_NUM_THREADS"] = before
                running[k] = proc
                print(f"case: started {jobs[k].scene.name} (log {log})", file=stream, flush=True)
            if stop and pending:
                for k in pending:
                    status[k] = 128 + stop[0]
                pending = []
            for k, proc in list(running.items()):
                proc.join(timeout=0.2)
                if proc.exitcode is not None:
                    status[k] = proc.exitcode if proc.exitcode >= 0 else 128 - proc.exitcode
                    del running[k]
                    log = logs / f"{jobs[k].scene.name}.log"
                    word = "finished" if status[k] == 0 else f"stopped with status {status[k]}"
                    print(f"case: {jobs[k].scene.name} {word}", file=stream, flush=True)
                    if status[k] != 0:
                        print(_tail(log), file=stream, flush=True)
            now = time.monotonic()
            if running and now - last_print >= PROGRESS_EVERY:
                last_print = now
                for k in running:
                    line = _last_line(logs / f"{jobs[k].scene.name}.log")
                    if line and line != shown.get(k):
                        shown[k] = line
                        print(f"case: {line}", file=stream, flush=True)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    return status


def write_case_summary(root, jobs, statuses):
    """``ROOT/case.json``: each scene's folder, action and exit status (atomically)."""
    from dem.atomic_write import write_text_atomic

    data = [
        {
            "scene": j.scene.name,
            "folder": str(j.folder),
            "action": j.action,
            "reason": j.reason,
            "status": s,
        }
        for j, s in zip(jobs, statuses, strict=True)
    ]
    return write_text_atomic(Path(root) / "case.json", json.dumps(data, indent=1))


def post_groups(jobs, n_scenes, n_seeds):
    """The run folders ``gravelfoam post`` reads together.

    Jobs are grouped by scene, then by seed (:func:`seeded_scenes`). Two scenes (the spheres
    and the gravel run) are post-processed as pairs of the same seed offset, so each report
    shows the other run; any other number of scenes one folder at a time.

    Returns
    -------
    list of list of Path
    """
    folders = [j.folder for j in jobs]
    if n_scenes == 2:
        return [[folders[k], folders[n_seeds + k]] for k in range(n_seeds)]
    return [[f] for f in folders]


def ensemble_members(jobs, scenes, n_seeds):
    """Each scene's name and the folders of its seeds, in the order of the command line.

    Returns
    -------
    dict of str to list of Path
    """
    return {
        s.name: [j.folder for j in jobs[i * n_seeds : (i + 1) * n_seeds]]
        for i, s in enumerate(scenes)
    }

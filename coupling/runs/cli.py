"""The ``gravelfoam`` command.

``gravelfoam run SCENE.toml --out DIR [--overwrite | --resume]``
    Check the scene, then run it (dry or quiescent DEM; coupled CFD-DEM when the scene says
    ``fluid = "coupled"``), writing DIR/particles.h5 and ParaView files. ``--resume``
    continues the run in DIR from its last checkpoint (``run.checkpoint_interval``).
``gravelfoam run DIR --resume``
    The same, with the scene the run folder holds (``DIR/scene.resolved.toml``).
``gravelfoam post DIR [DIR2] [--reference TOML] [--twin TWIN [TWIN2]]``
    Post-process run folders (metrics.json, figures, report) into DIR/results; ``--twin``
    sets each run beside its quiescent-water twin (:mod:`postprocess.twin`).
``gravelfoam case SCENE... --out ROOT [--jobs N] [--seeds N] [--overwrite] [--no-twin]``
    Run each scene into ROOT/<name>, then post-process them side by side. Every scene
    is checked (names distinct, each run set up as far as it can be without writing) before
    the first one runs. Like make, a finished run of the same scene is kept, an unfinished
    one resumes and a changed scene runs again (:mod:`coupling.runs.case`); ``--jobs`` runs
    scenes in parallel processes, ``--seeds`` runs an ensemble of packings of each scene.
    Each coupled scene also runs as its quiescent-water twin from the same packing (unless
    ``--no-twin``), and its report says which metrics the fluid changes.
``gravelfoam foam SCENE.toml --out DIR [--overwrite | --resume]``
    Generate and run a fluid-only OpenFOAM scene (``[foam_case]``, :mod:`coupling.foam.scene`)
    in DIR/fluid: blockMesh, setFields, (decomposePar,) the solver with progress,
    (reconstructPar). ``gravelfoam run`` hands a fluid-only scene to the same code. An
    OpenFOAM application that fails exits with status 1, naming it and quoting its log.

Exit status: 0 done; 2 an error in the input (scene, output folder, missing OpenFOAM),
reported as one message before any computing; 3 a DEM fault (a body with a non-finite state
or above ``run.max_speed``: the message names the body, its state and the step); 4 an
operating-system error while writing (e.g. a full disk: what was written before stays
readable and the last checkpoint intact); 5 a fault of the coupled fluid solver (it died,
stopped answering, or its fields diverged: the message names demInterFoam, the macro step
and quotes its log; the last checkpoint is kept); 128 + signal after SIGINT/SIGTERM (130 for
Ctrl-C), with a final checkpoint written.
"""

import argparse
import errno
import os
import sys
from pathlib import Path

from coupling.foam.errors import FoamNotInstalledError
from coupling.foam.scene import is_foam_scene, load_foam_scene
from coupling.runs.run_folder import RunFolderError
from coupling.scene.schema import SceneError, load_scene

EXIT_STATUS = """exit status:
  0    done
  1    an OpenFOAM application of a fluid-only scene failed (named, with its log tail)
  2    bad input, before anything is written (scene, output folder, --resume, run size,
       OpenFOAM or the solver not installed)
  3    DEM fault (a body non-finite or faster than run.max_speed, bodies leaving the domain)
  4    operating-system error while writing (e.g. a full disk); the last checkpoint is kept
  5    the coupled fluid solver died, hung or diverged; the last checkpoint is kept
  128+ stopped by a signal (130 SIGINT, 143 SIGTERM) after a final checkpoint"""


def _version() -> str:
    """The installed distribution's version (the checkout's pyproject when not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("gravelfoam")
    except PackageNotFoundError:
        return "unknown (not installed)"


#: The scene a run folder holds (``gravelfoam run DIR --resume``).
RESOLVED_SCENE = "scene.resolved.toml"


def _make_run(scene, out_dir, overwrite, resume=False):
    """The driver of a loaded scene; its constructor checks the run (steps, memory, the
    coupled case and stability) before anything is written."""
    if scene.fluid == "coupled":
        from coupling.runs.coupled_driver import CoupledRun

        return CoupledRun(scene, out_dir, overwrite=overwrite, resume=resume)
    from coupling.runs.dem_driver import DemRun

    return DemRun(scene, out_dir, overwrite=overwrite, resume=resume)


def _exit_status(command):
    """Call ``command()``; return its exit status, or print an expected error as one
    ``gravelfoam: error:`` line and return the error's status (unexpected ones propagate)."""
    try:
        return command()
    except (SceneError, RunFolderError, FoamNotInstalledError) as exc:
        print(f"gravelfoam: error: {exc}", file=sys.stderr)
        return 2
    except (Exception, KeyboardInterrupt) as exc:
        handled = _run_error(exc)
        if handled is None:
            raise
        print(f"gravelfoam: error: {handled[1]}", file=sys.stderr)
        return handled[0]


def _run_loaded(scene, out_dir, overwrite, resume):
    print(f"particles: {_make_run(scene, out_dir, overwrite, resume).run()}")
    return 0


def run_and_report(scene, out_dir, overwrite=False, resume=False):
    """Run a loaded scene; print an error as ``gravelfoam run`` does and return the exit status
    (a run of ``gravelfoam case``, also in its own process with ``--jobs``)."""
    return _exit_status(lambda: _run_loaded(scene, out_dir, overwrite, resume))


def _refuse_shared_names(paths, scenes):
    """``gravelfoam case``: two scenes of one name would run into the same folder."""
    seen = {}
    for path, scene in zip(paths, scenes, strict=True):
        if scene.name in seen:
            raise SceneError(
                f"{path}: name = {scene.name!r}: the same as in {seen[scene.name]}; "
                "`gravelfoam case` runs each scene into ROOT/<name>, so names must differ"
            )
        seen[scene.name] = path


def _run_error(exc):
    """Exit status and message of an error raised by a run, or None to let it propagate."""
    fault = sys.modules.get("dem.simulation")
    if fault is not None and isinstance(exc, fault.ParticleFault):
        return 3, f"DEM fault: {exc}"
    exit_code = getattr(exc, "exit_code", None)
    if getattr(exc, "run_status", None) == "interrupted" and exit_code:
        return exit_code, f"interrupted: {exc}"
    if isinstance(exc, KeyboardInterrupt):
        return 130, "interrupted"
    errors = sys.modules.get("coupling.foam.errors")
    if errors is not None and isinstance(exc, errors.FoamError | errors.ExchangeError):
        return 5, f"fluid solver fault: {exc}"
    if isinstance(exc, OSError):
        what = exc.filename or "the output folder"
        text = exc.strerror or str(exc)
        hint = ""
        if exc.errno in (errno.ENOSPC, errno.EDQUOT) or "errno = 28" in str(exc):  # HDF5
            hint = (
                "; the frames written before stay readable and the last checkpoint (if any) "
                "is intact: free space, then continue with --resume"
            )
        return 4, f"cannot write {what}: {text}{hint}"
    return None


def _foam(scene_path, out_dir, overwrite, resume=False):
    """Run a fluid-only scene (``gravelfoam foam``); returns the exit status."""
    from coupling.foam.errors import FoamAppError
    from coupling.runs.fluid_only import FoamRun

    scene = load_foam_scene(scene_path)
    try:
        case_dir = FoamRun(scene, out_dir, overwrite=overwrite, resume=resume).run()
    except FoamAppError as exc:
        print(f"gravelfoam: error: {exc}", file=sys.stderr)
        return 1
    print(f"fluid case: {case_dir}")
    return 0


def _case(args):
    """``gravelfoam case``: plan every scene, run what is out of date, post-process."""
    from coupling.runs import case

    scenes = [load_scene(p) for p in args.scenes]  # check all before running any
    _refuse_shared_names(args.scenes, scenes)
    if args.jobs < 0:
        raise SceneError(f"--jobs = {args.jobs}: must be >= 0 (0 = one per core)")
    n_jobs = args.jobs or (os.cpu_count() or 1)
    runs = case.seeded_scenes(scenes, args.seeds)
    n_main = len(runs)
    if not args.no_twin:
        runs = case.with_twins(runs)
    _refuse_shared_names([s.source_path for s in runs], runs)
    jobs = [case.plan_job(s, args.out / s.name, args.overwrite) for s in runs]
    for job in jobs:
        if job.action != "done":
            _make_run(job.scene, job.folder, job.overwrite, job.resume)  # checks, writes nothing
    for job in jobs:
        if job.action == "done":
            print(f"case: {job.scene.name}: up to date ({job.reason}): {job.folder}")
        else:
            print(f"case: {job.scene.name}: {job.action} ({job.reason})")
    todo = [j for j in jobs if j.action != "done"]
    if n_jobs > 1 and len(todo) > 1:
        codes = case.run_side_by_side(todo, args.out, n_jobs)
    else:
        codes = []
        for job in todo:
            codes.append(run_and_report(job.scene, job.folder, job.overwrite, job.resume))
            if codes[-1] != 0:
                break
        codes += [None] * (len(todo) - len(codes))
    statuses = iter(codes)
    case.write_case_summary(
        args.out, jobs, [0 if j.action == "done" else next(statuses) for j in jobs]
    )
    failed = [c for c in codes if c not in (0, None)]
    if failed:
        return failed[0]
    main_jobs, twin_jobs = jobs[:n_main], jobs[n_main:]
    twin_of = case.twin_pairs(jobs)
    n_twin_scenes = len(twin_jobs) // args.seeds
    groups = case.post_groups(twin_jobs, n_twin_scenes, args.seeds) + case.post_groups(
        main_jobs, len(scenes), args.seeds
    )
    if todo or any(not case.report_path(j.folder).is_file() for j in jobs):
        for dirs in groups:
            status = _post(dirs, args.reference, [twin_of.get(d) for d in dirs])
            if status != 0:
                return status
    if args.seeds > 1:
        from postprocess.ensemble import write_ensemble

        members = case.ensemble_members(main_jobs, scenes, args.seeds)
        twin_members = {
            name + case.TWIN_SUFFIX: [twin_of[f] for f in folders]
            for name, folders in members.items()
            if all(f in twin_of for f in folders)
        }
        path = write_ensemble(
            args.out,
            {**members, **twin_members},
            args.reference,
            twins={name[: -len(case.TWIN_SUFFIX)]: name for name in twin_members},
        )
        print(f"case: ensemble report {path}")
    for job in jobs:
        print(f"case: report {case.report_path(job.folder)}")
    return 0


def _post(dirs, reference, twins=None):
    """``gravelfoam post`` on ``dirs``; ``twins`` holds each folder's twin or None."""
    from postprocess.cli import NO_TWIN
    from postprocess.cli import main as post_main

    argv = [str(d) for d in dirs]
    if reference:
        argv += ["--reference", str(reference)]
    if any(t is not None for t in twins or ()):
        argv += ["--twin", *[NO_TWIN if t is None else str(t) for t in twins]]
    return post_main(argv)


def main(argv=None):
    """Entry point of the console script; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="gravelfoam",
        description="CFD-DEM slope-failure runs: a Numba DEM of gravel clumps with OpenFOAM "
        "(demInterFoam) water and air.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"gravelfoam {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser(
        "run",
        help="check and run one scene (dry, quiescent water or coupled CFD-DEM)",
        description="Check the scene, then run it into --out: particles.h5, ParaView files, "
        "the resolved scene, the run marker and checkpoints.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_argument("scene", type=Path, help="scene file (TOML), or a run folder with --resume")
    run.add_argument("--out", type=Path, help="output folder (default with --resume: the folder)")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--overwrite", action="store_true", help="replace a run in --out")
    mode.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    post = sub.add_parser(
        "post",
        help="post-process run folders: metrics, figures, report",
        description="Read run folders (particles.h5 and the resolved scene) and write "
        "results/metrics.json, figures and report.md into the first one.",
    )
    post.add_argument("dirs", type=Path, nargs="+", help="run folders (one or two: compared)")
    post.add_argument("--reference", type=Path, help="TOML of the paper's numbers to compare with")
    post.add_argument(
        "--twin",
        type=Path,
        nargs="+",
        metavar="TWIN",
        help="the quiescent-water twin of each run folder, in the same order (its metrics are "
        "set beside the run's)",
    )
    case = sub.add_parser(
        "case",
        help="run several scenes into ROOT/<name>, then post-process them together",
        description="Check every scene first (distinct names, each run set up as far as it "
        "can be without writing), then run what is out of date (a finished run of the same "
        "scene is kept, an unfinished one resumes from its checkpoint, a changed scene runs "
        "again), one after the other or --jobs at once, and post-process.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    case.add_argument("scenes", type=Path, nargs="+", help="scene files (TOML)")
    case.add_argument("--out", type=Path, required=True, help="root folder of the runs")
    case.add_argument(
        "--overwrite", action="store_true", help="run every scene again, replacing its run"
    )
    case.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="run up to N scenes at once, each in its own process (default 1; 0 = one per core)",
    )
    case.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="run each scene with N packing seeds (seed, seed+1, ...) into ROOT/<name>_seed<s> "
        "and report each metric's mean and standard error over them (default 1)",
    )
    case.add_argument(
        "--no-twin",
        action="store_true",
        help="do not run the quiescent-water twin of each coupled scene (by default each "
        "coupled scene with generated particles also runs in still water from the same "
        "packing, into ROOT/<name>_quiescent_twin, and its report compares the two)",
    )
    case.add_argument("--reference", type=Path, help="TOML of the paper's numbers to compare with")
    foam = sub.add_parser(
        "foam",
        help="generate and run a fluid-only OpenFOAM scene",
        description="Write the case of a [foam_case] scene into DIR/fluid and run blockMesh, "
        "setFields, (decomposePar,) the solver and (reconstructPar), each with log.<app>.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    foam.add_argument("scene", type=Path, help="fluid-only scene file (TOML)")
    foam.add_argument("--out", type=Path, required=True, help="output folder")
    foam_mode = foam.add_mutually_exclusive_group()
    foam_mode.add_argument("--overwrite", action="store_true", help="replace a run in --out")
    foam_mode.add_argument(
        "--resume", action="store_true", help="continue the case in --out from its latest time"
    )
    args = parser.parse_args(argv)
    if args.command == "run" and args.out is None and not args.scene.is_dir():
        parser.error("run: --out is required with a scene file")
    return _exit_status(lambda: _command(args))


def _command(args):
    """Run the parsed command; returns its exit status (errors raise)."""
    if args.command == "foam" or (args.command == "run" and is_foam_scene(args.scene)):
        return _foam(args.scene, args.out, args.overwrite, args.resume)
    if args.command == "run":
        scene_path, out = args.scene, args.out
        if scene_path.is_dir():
            if not args.resume:
                raise RunFolderError(
                    f"{scene_path} is a folder: give a scene file, or --resume to continue "
                    "the run in that folder"
                )
            out = scene_path if out is None else out
            scene_path = scene_path / RESOLVED_SCENE
            if not scene_path.is_file():
                raise RunFolderError(f"--resume: {scene_path} not found (not a run folder?)")
        return _run_loaded(load_scene(scene_path), out, args.overwrite, args.resume)
    if args.command == "post":
        return _post(args.dirs, args.reference, args.twin)
    return _case(args)


if __name__ == "__main__":
    sys.exit(main())

"""Command line of the post-processing: ``gravelfoam post DIR [DIR2] [options]``.

:func:`main` takes the arguments after ``post``. Each run folder must hold ``particles.h5``;
its metrics (``metrics.json``), figures (PNG) and ``report.md`` go to ``DIR/results/``
(created); a run folder that holds a coupled run's fluid case (``fluid/case.foam``) also
gets the fluid figure of :mod:`postprocess.fluid`. With two folders (e.g. the spheres run
and the gravel run) each report also shows the other run's numbers. ``--twin TWIN [TWIN2]``
names the quiescent-water twin of each folder, in the same order, ``-`` for a folder without
one (:mod:`postprocess.twin`; its ``results/metrics.json`` if it has one, else it is
analysed), and the report of each folder with a twin gets the section that sets its metrics
beside its twin's. ``--reference`` names the paper's reference
TOML (default ``postprocess/paper_results.toml`` (shipped with the
package); a missing file leaves the paper column empty). Returns 0 on success, 2 on a usage
error or a run file that cannot be read (missing, empty, not HDF5, truncated, foreign, no
frame: one line ``gravelfoam: error: ...`` naming the file and the problem, and nothing is
written).
"""

import argparse
import sys
from pathlib import Path

from postprocess.metrics import PARTICLE_FILE, analyse_run
from postprocess.report import (
    DEFAULT_REFERENCE,
    load_reference,
    write_metrics_json,
    write_report,
)
from postprocess.runfile import ParticleFileError

__all__ = ["main", "build_parser", "RESULTS_DIR"]

RESULTS_DIR = "results"


def build_parser():
    """The argument parser of ``gravelfoam post``."""
    p = argparse.ArgumentParser(
        prog="gravelfoam post",
        description="Metrics, figures and a report of slope-failure runs, from their files.",
    )
    p.add_argument(
        "dirs",
        nargs="+",
        metavar="DIR",
        type=Path,
        help="run folder(s) holding particles.h5 (one or two)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help=f"reference TOML of the paper's numbers (default {DEFAULT_REFERENCE})",
    )
    p.add_argument(
        "--gap",
        type=float,
        default=None,
        help="contact gap of the clusters, m (default 0.1 x smallest diameter)",
    )
    p.add_argument(
        "--twin",
        nargs="+",
        metavar="TWIN",
        type=Path,
        default=None,
        help="the quiescent-water twin of each run folder, in the same order; - for a folder "
        "without one",
    )
    p.add_argument("--no-figures", action="store_true", help="write metrics and report only")
    return p


#: The ``--twin`` entry of a run folder that has no twin.
NO_TWIN = "-"


class _FolderError(ValueError):
    """A folder given to ``post`` that is not a run folder."""


def _check_dir(d):
    if not d.is_dir():
        raise _FolderError(f"{d} is not a folder")
    if not (d / PARTICLE_FILE).is_file():
        raise _FolderError(f"{d} holds no {PARTICLE_FILE}: not a run folder")
    out = d / RESULTS_DIR
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise _FolderError(f"{out} exists and is not a plain folder")
    return d


def _fluid_figure(a, out):
    """The fluid figure of a run with a fluid case (``postprocess.fluid``): its name in a
    list, or ``[]`` for a run without fluid or a case that cannot be drawn (a warning)."""
    from postprocess.fluid import FluidCaseError, find_fluid_case, write_fluid_figure

    case = find_fluid_case(a.folder)
    if case is None:
        return []
    print(f"post: drawing the fluid fields of {case}", flush=True)
    try:
        name, messages = write_fluid_figure(case, out, particles=a.run)
    except (FluidCaseError, KeyError) as exc:
        print(f"gravelfoam post: warning: {case}: fluid figure not drawn: {exc}", file=sys.stderr)
        return []
    for text in messages:
        print(f"gravelfoam post: warning: {case}: VTK reader: {text}", file=sys.stderr)
    return [name]


def _twin_metrics(folder, gap):
    """The ``metrics.json`` of a twin folder (analysed when it has none)."""
    import json

    path = folder / RESULTS_DIR / "metrics.json"
    if path.is_file():
        with path.open(encoding="utf-8") as f:
            return json.load(f)
    print(f"post: analysing the twin {folder / PARTICLE_FILE}", flush=True)
    a = analyse_run(folder, gap=gap)
    try:
        return dict(a.metrics)
    finally:
        a.close()


def main(argv=None):
    """Run the post-processing.

    Parameters
    ----------
    argv : list of str, optional
        Arguments after ``post`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    if len(args.dirs) > 2:
        parser.print_usage(sys.stderr)
        print("gravelfoam: error: post: give one or two run folders", file=sys.stderr)
        return 2
    if args.gap is not None and not args.gap > 0:
        print("gravelfoam: error: post: --gap must be positive", file=sys.stderr)
        return 2
    if args.twin is not None and len(args.twin) != len(args.dirs):
        print(
            f"gravelfoam: error: post: --twin names {len(args.twin)} folder(s) for "
            f"{len(args.dirs)} run folder(s): give one twin per run folder ({NO_TWIN} for none)",
            file=sys.stderr,
        )
        return 2
    try:
        dirs = [_check_dir(d) for d in args.dirs]
        twins = [None if str(d) == NO_TWIN else _check_dir(d) for d in args.twin or ()]
    except _FolderError as exc:
        print(f"gravelfoam: error: post: {exc}", file=sys.stderr)
        return 2
    reference = load_reference(args.reference)
    if args.reference is not None and not reference:
        print(
            f"gravelfoam post: warning: reference {args.reference} unreadable; "
            "the paper column stays empty",
            file=sys.stderr,
        )
    analyses = []
    try:
        twin_metrics = []
        for d in twins:
            try:
                twin_metrics.append(None if d is None else _twin_metrics(d, args.gap))
            except ParticleFileError as exc:
                print(f"gravelfoam: error: {exc}", file=sys.stderr)
                return 2
        for d in dirs:
            print(f"post: analysing {d / PARTICLE_FILE}", flush=True)
            try:
                analyses.append(analyse_run(d, gap=args.gap))
            except ParticleFileError as exc:
                print(f"gravelfoam: error: {exc}", file=sys.stderr)
                return 2
        figures = []
        for a in analyses:
            out = a.folder / RESULTS_DIR
            out.mkdir(exist_ok=True)
            names = []
            if not args.no_figures:
                from postprocess.figures import comparison_figure, write_all_figures

                paper_tan = reference.get("results", {}).get(a.metrics["kind"], {})
                names = write_all_figures(a, out, paper_tan.get("tan_repose"))
                if len(analyses) == 2:
                    other = analyses[1] if a is analyses[0] else analyses[0]
                    names.append(comparison_figure(a, other, out / "compare_surface.png"))
                names += _fluid_figure(a, out)
            figures.append(names)
        for k, a in enumerate(analyses):
            out = a.folder / RESULTS_DIR
            write_metrics_json(a, out, figures[k])
            other = other_figs = None
            if len(analyses) == 2:
                other = analyses[1 - k]
                other_figs = (other.folder / RESULTS_DIR, figures[1 - k])
            sections = ()
            if twin_metrics and twin_metrics[k] is not None:
                from postprocess.twin import pair_section

                sections = pair_section(a.metrics, twin_metrics[k], twins[k])
            write_report(a, out, reference, other, figures[k], other_figs, sections)
            print(f"post: wrote {out / 'metrics.json'} and {out / 'report.md'}", flush=True)
    finally:
        for a in analyses:
            a.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

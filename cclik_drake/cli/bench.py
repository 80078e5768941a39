"""``cclik-drake bench``: every clip x method x task set in parallel; results.json + REPORT.md."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from cclik_drake.cli.common import add_robot_option
from cclik_drake.exceptions import ConfigError

_DESCRIPTION = """\
Run every clip of a motions folder (.bvh and DeepMimic .txt, character files skipped)
through every method and task set, in parallel worker processes, and write
results.json (one record per run, software versions, machine) and REPORT.md with
tables and figures (penetration, RMS deviation by method for 8 and 4 tasks as in the
paper's Figs 10-11, joint limits, smoothness, step times, cost growth) and the targets.

The methods of one clip and task set run one after the other in one worker, together
with Drake's bare loop (DifferentialInverseKinematicsSystem stepped by hand: inputs
fixed, Eval, integrate), so the speed comparison is made against what a Drake user
runs, on the same machine state. The default method and hybrid also simulate the
servos (--servo). A retarget study times `cclik-drake retarget CLIP --end 20` in-process
and from the shell, and the interpreter start-up and imports.

results.json is rewritten atomically after every finished batch (a clip and task set):
Ctrl-C keeps the finished runs (and writes REPORT.md from them), and --resume skips runs
already finished with the same --duration (failed runs are retried). A failed run is
recorded with its error and does not stop the others.
"""


def _csv(kind):
    def parse(text: str):
        items = [item.strip() for item in text.split(",") if item.strip()]
        return tuple(kind(item) for item in items)

    return parse


def add_parser(subparsers) -> None:
    """Register the ``bench`` subcommand."""
    from cclik_drake.benchmark import BENCH_METHODS, BENCH_TASK_SETS, SERVO_METHODS

    parser = subparsers.add_parser(
        "bench", help="benchmark every clip x method x task set; write results.json + "
                      "REPORT.md",
        description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--motions", default=None, metavar="DIR",
                        help="motions folder (default: the shared folder, $CCLIK_MOTIONS_DIR)")
    parser.add_argument("--out", default="benchmarks", metavar="DIR",
                        help="output folder (default: benchmarks)")
    parser.add_argument("--workers", type=int, default=2, metavar="N",
                        help="worker processes (default 2)")
    parser.add_argument("--methods", type=_csv(str), default=None, metavar="A,B",
                        help="comma-separated methods (default: those of "
                             + ",".join(BENCH_METHODS) + " that this version has)")
    parser.add_argument("--tasks", type=_csv(int), default=BENCH_TASK_SETS, metavar="8,4",
                        help="comma-separated task set sizes (default 8,4)")
    parser.add_argument("--clips", default=None, metavar="GLOB",
                        help="only clips whose relative path or name matches, e.g. 'cmu/*'")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="simulate at most this long per clip [s] (quick runs)")
    parser.add_argument("--resume", action="store_true",
                        help="skip runs already finished in OUT/results.json")
    parser.add_argument("--cost-growth", dest="cost_growth", action="store_true",
                        default=True, help="time the step against pairs and descriptors "
                                           "(default)")
    parser.add_argument("--no-cost-growth", dest="cost_growth", action="store_false",
                        help="skip the cost-growth study")
    parser.add_argument("--no-retarget-timing", dest="retarget_timing",
                        action="store_false", default=True,
                        help="skip the retarget study (in-process and shell wall clock of "
                             "retarget on a 20 s slice, start-up and import times)")
    parser.add_argument("--no-bare-loop", dest="bare_loop", action="store_false",
                        default=True, help="do not time Drake's bare loop")
    parser.add_argument("--servo-methods", type=_csv(str), default=SERVO_METHODS,
                        metavar="A,B",
                        help="methods whose runs also simulate the servos, besides the "
                             "default method (default: " + ",".join(SERVO_METHODS) + ")")
    parser.add_argument("--set", dest="settings", action="append", default=[],
                        metavar="FIELD=VALUE",
                        help="override a scenario field in every run, e.g. "
                             "clik.method.weighting.rho=0.01 (repeatable; for ablations)")
    add_robot_option(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: rewrite OUT/REPORT.md and its figures from "
                             "OUT/results.json (and the per-robot sections from "
                             "OUT/robots/*/results.json)")
    parser.set_defaults(func=run)


def _command(args: argparse.Namespace) -> str:
    """The command line as typed, or its canonical equivalent when called in-process."""
    from cclik_drake.benchmark import SERVO_METHODS

    if Path(sys.argv[0]).name == "cclik-drake" and "bench" in sys.argv[1:]:
        return shlex.join(["cclik-drake", *sys.argv[1:]])
    parts = ["cclik-drake", "bench", "--out", str(args.out), "--workers", str(args.workers)]
    if args.motions:
        parts += ["--motions", str(args.motions)]
    if args.methods:
        parts += ["--methods", ",".join(args.methods)]
    parts += ["--tasks", ",".join(str(t) for t in args.tasks)]
    if args.clips:
        parts += ["--clips", args.clips]
    if args.duration is not None:
        parts += ["--duration", f"{args.duration:g}"]
    if args.resume:
        parts.append("--resume")
    if not args.cost_growth:
        parts.append("--no-cost-growth")
    if not args.retarget_timing:
        parts.append("--no-retarget-timing")
    if not args.bare_loop:
        parts.append("--no-bare-loop")
    if tuple(args.servo_methods) != SERVO_METHODS:
        parts += ["--servo-methods", ",".join(args.servo_methods)]
    for setting in args.settings:
        parts += ["--set", setting]
    if getattr(args, "robot", None):
        parts += ["--robot", str(args.robot)]
    return shlex.join(parts)


def _settings(args: argparse.Namespace) -> tuple[str, ...]:
    """``--set`` overrides, with ``--robot`` as the scenario field ``robot`` (first, so an
    explicit ``--set robot=...`` still wins)."""
    robot = (f"robot={args.robot}",) if getattr(args, "robot", None) else ()
    return robot + tuple(args.settings)


def _report_only(out: Path) -> int:
    """``--report-only``: REPORT.md and figures from ``out``/results.json, nothing run."""
    from cclik_drake.benchmark import RESULTS_FORMAT, write_report

    path = out / "results.json"
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the results ({exc.strerror}); run the "
                          "bench first or pass --out DIR") from None
    except ValueError as exc:
        raise ConfigError(f"{path}: unreadable results file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != RESULTS_FORMAT:
        raise ConfigError(f"{path}: not a {RESULTS_FORMAT} results file")
    report, figures = write_report(data, out)
    if report is None:
        print(f"{path}: no finished run; no report written")
    else:
        print(f"wrote {report} and {len(figures)} figures")
    return 0


def run(args: argparse.Namespace) -> int:
    """Execute ``bench``."""
    from cclik_drake.benchmark import BenchOptions, run_benchmark
    from cclik_drake.paths import motions_dir

    if args.report_only:
        return _report_only(Path(args.out))

    options = BenchOptions(
        motions=Path(args.motions) if args.motions else motions_dir(),
        out=Path(args.out), workers=args.workers,
        methods=tuple(args.methods) if args.methods else None,
        tasks=tuple(args.tasks), clips=args.clips, duration=args.duration,
        resume=args.resume, cost_growth=args.cost_growth,
        progress=not args.no_progress and sys.stderr.isatty(), command=_command(args),
        settings=_settings(args), retarget_timing=args.retarget_timing,
        bare_loop=args.bare_loop, servo_methods=tuple(args.servo_methods))
    result = run_benchmark(options)
    ok = len(result.runs) - len(result.failed)
    main_runs = sum(1 for r in result.runs if r.get("kind") == "main")
    print(f"{len(result.runs)} runs ({main_runs} benchmark, {len(result.runs) - main_runs} "
          f"bare-loop, cost-growth and retarget): {ok} finished, {len(result.failed)} "
          f"failed; results in {result.results_path}")
    for run_record in result.failed:
        print(f"  failed: {run_record['key']}: {run_record.get('error', '')}")
    if result.report_path is not None:
        print(f"wrote {result.report_path} and {len(result.figures)} figures")
    if result.interrupted:
        print(f"cclik-drake bench: interrupted; the {ok} finished runs are kept in "
              f"{result.results_path} (continue with --resume)", file=sys.stderr)
        return 130
    return 0

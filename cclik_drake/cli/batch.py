"""``cclik-drake batch INPUT... --out DIR``: retarget a motion library, resumably."""

from __future__ import annotations

import argparse
import shlex
import sys

from cclik_drake.cli.common import add_run_options, scenario_from_args

_DESCRIPTION = """\
Retarget every clip of the INPUTs (files, folders searched recursively for .bvh, .amc
and DeepMimic .txt, or globs) with the same options as `retarget`, writing each clip's
RUN.npz under DIR in the input tree's layout, DIR/manifest.json (one entry per clip,
rewritten atomically after every clip) and DIR/summary.md.

A rerun skips the clips whose input hash and settings are unchanged. A failing clip is
recorded and the batch goes on. Exit status: 0 all clips done, 1 some failed (listed in
summary.md), 2 usage error, 130 interrupted (finished clips are kept).
"""


def add_parser(subparsers) -> None:
    """Register the ``batch`` subcommand."""
    from cclik_drake.batch.exports import EXPORT_FORMATS
    from cclik_drake.batch.runner import DEFAULT_CLIPS_PER_WORKER

    parser = subparsers.add_parser(
        "batch", help="retarget a whole motion library (resumable; local or Ray)",
        description=_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="motion file, folder (recursive) or glob")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local worker processes (default: all cores)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS",
                        help="run one Ray task per clip on this cluster (auto, HOST:PORT, "
                             "ray://HOST:10001); needs pip install 'cclik-drake[ray]'")
    parser.add_argument("--gather", action="store_true",
                        help="with --ray: ship inputs with the tasks and return the outputs "
                             "to this machine (no shared folder needed)")
    parser.add_argument("--export", dest="exports", action="append", default=[],
                        choices=EXPORT_FORMATS,
                        help="also write <clip>.csv or <clip>.motion.npz (repeatable)")
    parser.add_argument("--clips-per-worker", type=int, default=DEFAULT_CLIPS_PER_WORKER,
                        metavar="N", help="replace a worker process after N clips "
                                          f"(default {DEFAULT_CLIPS_PER_WORKER})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_run_options(parser)
    parser.set_defaults(func=run)


# Options of add_run_options recorded in each manifest entry when given.
_RECORDED = ("method", "tasks", "rate", "start", "end", "duration", "joint_map", "character",
             "model", "robot", "servo", "feedback", "scenario", "scenario_name", "settings")


def _given(args: argparse.Namespace) -> dict:
    out = {}
    for name in _RECORDED:
        value = getattr(args, name, None)
        if value not in (None, [], False):
            out["set" if name == "settings" else name] = value
    return out


def _command(argv: list[str] | None) -> str:
    """The command line as typed (``sys.argv`` unless given)."""
    return shlex.join(["cclik-drake", *(sys.argv[1:] if argv is None else argv)])


def run(args: argparse.Namespace) -> int:
    """Execute ``batch``."""
    from pathlib import Path

    from cclik_drake.batch.runner import BatchOptions, run_batch

    scenario = scenario_from_args(args, motion=None)
    options = BatchOptions(
        inputs=list(args.inputs), out=Path(args.out), scenario=scenario,
        exports=tuple(dict.fromkeys(args.exports)), workers=args.workers, ray=args.ray,
        gather=args.gather, clips_per_worker=args.clips_per_worker,
        progress=not args.no_progress and sys.stderr.isatty(),
        command=_command(None), given=_given(args))
    result = run_batch(options)
    print(f"{result.clips} clips: {result.done} done, {result.failed} failed, "
          f"{result.skipped} already current, {result.redone} run now "
          f"({result.elapsed_s:.1f} s); manifest {result.manifest_path}, "
          f"summary {result.summary_path}")
    for key, error in result.failed_clips:
        print(f"  failed: {key}: {error}")
    if result.interrupted:
        print("cclik-drake batch: interrupted; finished clips are kept in the manifest "
              "(rerun the same command to continue)", file=sys.stderr)
        return 130
    return 1 if result.failed else 0

"""``cclik-drake retarget MOTION --out RUN.npz``: run a clip through the constrained CLIK."""

from __future__ import annotations

import argparse
import sys

from cclik_drake.cli.common import add_run_options, scenario_from_args


def add_parser(subparsers) -> None:
    """Register the ``retarget`` subcommand."""
    parser = subparsers.add_parser(
        "retarget", help="retarget a mocap clip to the robot and write RUN.npz",
        description="Retarget a motion clip (BVH, DeepMimic, ASF/AMC or 'default') through "
                    "the constrained CLIK and write the results as RUN.npz.")
    parser.add_argument("motion", metavar="MOTION",
                        help="motion file, or 'default' for the embedded synthetic motion")
    parser.add_argument("--out", required=True, metavar="RUN.npz", help="output file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_run_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``retarget``."""
    from cclik_drake.atomic_io import check_output_path
    from cclik_drake.motion.cleanup import cleanup_notices
    from cclik_drake.run_summary import format_summary, summarize
    from cclik_drake.runner import run_scenario

    check_output_path(args.out)  # before the run, not after it
    scenario = scenario_from_args(args, motion=args.motion)
    result = run_scenario(scenario, progress=not args.no_progress and sys.stderr.isatty())
    result.record.save(args.out)
    for line in cleanup_notices(result.record.params):
        print(line)
    print(format_summary(summarize(result.record)))
    print(f"wrote {args.out}")
    return 0

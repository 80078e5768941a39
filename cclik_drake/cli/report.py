"""``cclik-drake report RUN.npz [--out DIR]``: Markdown + PNG plots of one run."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    """Register the ``report`` subcommand."""
    parser = subparsers.add_parser(
        "report", help="write a Markdown report with plots for one RUN.npz",
        description="Write REPORT.md and PNG figures for one run: minimum distance per "
                    "frame (overall and closest pairs), joints against their limits, task "
                    "deviation over time and a summary table.")
    parser.add_argument("run", metavar="RUN.npz", help="a run written by 'retarget'")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="output folder (default: <RUN>_report next to RUN.npz)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``report``."""
    from cclik_drake.report import write_run_report

    report = write_run_report(args.run, args.out)
    print(f"wrote {report.markdown} and {len(report.figures)} figures")
    return 0

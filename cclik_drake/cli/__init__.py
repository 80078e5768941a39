"""Command line: ``cclik-drake {view,retarget,demo,...}``.

Each subcommand lives in its own module exposing ``add_parser(subparsers)`` (which
registers the subparser and sets ``func``) and is listed in ``_SUBCOMMANDS``. Errors
derived from :class:`cclik_drake.exceptions.CclikError` print one line and exit 2;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

# numpy's BLAS on one thread, unless the user says otherwise (before numpy is imported):
# a step's matrices are a few dozen rows, and idle OpenBLAS workers spin between calls,
# taking CPU from the control loop and from the other workers of `bench` and `batch`.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from cclik_drake.exceptions import CclikError  # noqa: E402 - after the BLAS setting

# Subcommands whose process ends without the interpreter's teardown once they are done
# (run_console): they leave no thread, worker or server behind and have closed their
# files, and the teardown of pydrake's modules takes about 0.15 s.
_FAST_EXIT = frozenset({"retarget", "report"})

# Subcommand modules, in the order shown by --help. A module that is not present yet
# is skipped, so the CLI grows one subcommand at a time.
_SUBCOMMANDS = ("view", "retarget", "demo", "scenario", "report", "bench", "batch", "stream",
                "send")


def _named_subcommand(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names (its first argument that is not an option), if any."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in _SUBCOMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Return the top-level argument parser with every available subcommand, or with
    ``only`` that one (its module alone is imported: a subcommand's parse and help do not
    depend on the others, and importing all of them costs about a second)."""
    parser = argparse.ArgumentParser(
        prog="cclik-drake",
        description="Constrained closed-loop inverse kinematics for humanoids, in Drake.",
    )
    parser.add_argument("--debug", action="store_true",
                        help="show full tracebacks instead of one-line errors")
    parser.add_argument("--verbose", "-v", action="store_true", help="log more detail")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in _SUBCOMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"cclik_drake.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"cclik_drake.cli.{name}":
                continue
            raise
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cclik-drake`` console script. Returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_named_subcommand(argv))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except CclikError as exc:
        if args.debug:
            raise
        print(f"cclik-drake {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cclik-drake {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # stdout closed early (e.g. piped into `head`): not an error of ours.
        sys.stderr.close()
        return 0


def run_console(argv: Sequence[str] | None = None) -> None:
    """The ``cclik-drake`` console script: :func:`main`, then the process exits with its
    code; for the subcommands of ``_FAST_EXIT`` without the interpreter's teardown (the
    streams and the logging handlers flushed first)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    code = main(argv)
    if _named_subcommand(argv) in _FAST_EXIT:
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # closed (e.g. a broken pipe)
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    run_console()

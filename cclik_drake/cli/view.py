"""``cclik-drake view``: show the robot model in Meshcat with joint sliders."""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

from pydrake.geometry import Meshcat
from pydrake.visualization import ModelVisualizer

from cclik_drake.exceptions import ModelError
from cclik_drake.model import resolve_model_path

__all__ = ["add_parser", "run"]

_logger = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``view`` subcommand on the dispatcher's ``subparsers``."""
    parser = subparsers.add_parser(
        "view",
        help="open the robot model in Meshcat with joint sliders",
        description="Open the robot model in Meshcat with a slider per joint. Runs until "
                    "'Stop Running' is clicked (or Esc / Ctrl-C); with --no-wait, or when "
                    "the CI environment variable is set, publishes one frame and exits.",
    )
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help="SDFormat/URDF model file (default: the bundled asimo.sdf)")
    parser.add_argument("--no-wait", action="store_true",
                        help="load, publish one frame and exit")
    parser.add_argument("--frames", action="store_true",
                        help="draw a triad at every body frame")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``cclik-drake view``.

    Args:
        args: Parsed arguments with ``model`` (path or None), ``no_wait`` and ``frames``.

    Joints without limits (``torso_x``, ``torso_y``, ``torso_yaw``) get Drake's default
    slider range, +-10 m or rad (``JointSliders`` clips the model's limits to it).

    Returns:
        0 on success, including when interrupted with Ctrl-C.

    Raises:
        ModelError: The model file is missing or cannot be parsed.
    """
    path = resolve_model_path(args.model)
    loop_once = bool(args.no_wait) or bool(os.environ.get("CI"))
    meshcat = Meshcat()
    visualizer = ModelVisualizer(meshcat=meshcat,
                                 visualize_frames=bool(getattr(args, "frames", False)))
    try:
        visualizer.AddModels(path)
        visualizer.Finalize()
    except RuntimeError as exc:
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "parse error")
        raise ModelError(f"cannot load robot model {path} (expected SDFormat or URDF): "
                         f"{first}") from exc
    # The URL is the command's output, so it goes to stdout rather than to the log.
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if not loop_once:
        _logger.info("viewing %s; click 'Stop Running' in Meshcat or press Ctrl-C to quit", path)
    try:
        visualizer.Run(loop_once=loop_once)
    except KeyboardInterrupt:
        pass
    return 0

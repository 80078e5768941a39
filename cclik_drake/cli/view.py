"""``cclik-drake view``: show the robot model in Meshcat with joint sliders."""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, Rgba
from pydrake.visualization import ModelVisualizer

from cclik_drake.cli.common import add_robot_option
from cclik_drake.exceptions import ModelError
from cclik_drake.model import model_description
from cclik_drake.robot_builder import PairDiscovery, add_described_robot, discover_pairs

__all__ = ["add_parser", "run"]

_logger = logging.getLogger(__name__)

_PAIR_RGBA = Rgba(0.9, 0.3, 0.1, 1.0)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``view`` subcommand on the dispatcher's ``subparsers``."""
    parser = subparsers.add_parser(
        "view",
        help="open the robot model in Meshcat with joint sliders",
        description="Open the robot model in Meshcat with a slider per joint. Runs until "
                    "'Stop Running' is clicked (or Esc / Ctrl-C); with --no-wait, or when "
                    "the CI environment variable is set, publishes one frame and exits.",
    )
    add_robot_option(parser)
    parser.add_argument("--model", type=Path, default=None, metavar="PATH",
                        help="model file (URDF/SDFormat/MJCF) instead of --robot; with "
                             "--robot, replaces the description's model file")
    parser.add_argument("--pairs", action="store_true",
                        help="list every checked collision pair with its distance at the "
                             "nominal pose (default: a summary)")
    parser.add_argument("--show-pairs", action="store_true",
                        help="draw each checked pair in Meshcat as a line between its "
                             "closest points at the nominal pose")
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
    description = _description(args)
    discovery = discover_pairs(description)
    _print_pairs(description.source or str(description.model_file()), discovery,
                 full=bool(getattr(args, "pairs", False)))
    path = description.model_file()
    loop_once = bool(args.no_wait) or bool(os.environ.get("CI"))
    meshcat = Meshcat()
    visualizer = ModelVisualizer(meshcat=meshcat,
                                 visualize_frames=bool(getattr(args, "frames", False)))
    try:
        add_described_robot(visualizer.parser().plant(), description,
                            parser=visualizer.parser())
        visualizer.Finalize()
    except RuntimeError as exc:
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "parse error")
        raise ModelError(f"cannot load robot model {path} (expected URDF, SDFormat or "
                         f"MJCF): {first}") from exc
    if getattr(args, "show_pairs", False):
        _draw_pairs(meshcat, discovery)
    # The URL is the command's output, so it goes to stdout rather than to the log.
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if not loop_once:
        _logger.info("viewing %s; click 'Stop Running' in Meshcat or press Ctrl-C to quit", path)
    try:
        visualizer.Run(loop_once=loop_once)
    except KeyboardInterrupt:
        pass
    return 0


def _description(args: argparse.Namespace):
    """The robot of ``--robot`` / ``--model`` (as ``retarget`` resolves them)."""
    from cclik_drake.scenario import Scenario, resolve_robot_model

    scenario = Scenario(robot=str(getattr(args, "robot", None) or ""),
                        model=str(args.model) if args.model else "")
    return model_description(resolve_robot_model(scenario))


def _print_pairs(where: str, discovery: PairDiscovery, *, full: bool) -> None:
    """The pair discovery's outcome on stdout: counts, then the pairs (all with ``full``)."""
    adjacent = discovery.num_filtered + len(discovery.adjacent)
    print(f"{where}: {len(discovery.checked)} checked collision pairs of "
          f"{discovery.num_all} geometry pairs (dropped: {adjacent} on adjacent or welded "
          f"bodies or filtered by the model, {len(discovery.touching)} touching at the "
          f"nominal pose, {len(discovery.removed)} removed by the description; "
          f"{len(discovery.added)} added)")
    shown = discovery.checked if full else discovery.checked[:10]
    for name in shown:
        print(f"  {name}  {discovery.nominal_distance[name] * 100:.1f} cm")
    if len(shown) < len(discovery.checked):
        print(f"  ... {len(discovery.checked) - len(shown)} more (--pairs lists all)")
    for name, distance in discovery.touching:
        print(f"  dropped (touching): {name}  {distance * 1000:.1f} mm")


def _draw_pairs(meshcat: Meshcat, discovery: PairDiscovery) -> None:
    """A line per checked pair between its nominal-pose closest points (under /pairs)."""
    for k, name in enumerate(discovery.checked):
        p_a, p_b = discovery.nominal_witness[name]
        meshcat.SetLine(f"/pairs/{k:03d}", np.column_stack([p_a, p_b]), 2.0,
                        _PAIR_RGBA)

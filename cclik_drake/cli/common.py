"""Options shared by the subcommands: the run options of ``retarget`` and ``demo``, and
the controller options (``--method``, ``--tasks``, ``--rate``) that ``stream`` uses too."""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

from cclik_drake.controller_config import DRAKE_DIFFIK, ConstrainedClikConfig, all_method_names
from cclik_drake.core.methods import DEFAULT_METHOD, select_method
from cclik_drake.exceptions import ConfigError
from cclik_drake.paths import resolve_data_path
from cclik_drake.scenario import (
    MultipleScenariosError,
    Scenario,
    apply_setting,
    load_scenario,
)

__all__ = [
    "add_controller_options",
    "add_robot_option",
    "add_run_options",
    "apply_controller_options",
    "scenario_from_args",
]


def add_controller_options(parser: argparse.ArgumentParser, *,
                           default_method: str = DEFAULT_METHOD,
                           methods: Sequence[str] | None = None) -> None:
    """Register ``--method``, ``--tasks`` and ``--rate`` (all default None: not given).

    Args:
        parser: The subcommand's parser.
        default_method: The method named as the default in ``--method``'s help.
        methods: The accepted ``--method`` choices (None: every registered method,
            :func:`all_method_names`); the help explains drake_diffik only when it is one
            of them.
    """
    methods = all_method_names() if methods is None else methods
    method_help = f"CLIK method (default {default_method})"
    if DRAKE_DIFFIK in methods:
        method_help += ("; drake_diffik is Drake's DifferentialInverseKinematicsSystem, "
                        "for comparison")
    parser.add_argument("--method", choices=tuple(methods), default=None, help=method_help)
    parser.add_argument("--tasks", type=int, choices=(4, 8), default=None,
                        help="task descriptors: 8 (over-constrained) or 4 (default 8)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="controller rate [Hz] (default 200)")


def add_robot_option(parser: argparse.ArgumentParser) -> None:
    """Register ``--robot NAME|FILE.yaml`` (default None: not given)."""
    parser.add_argument("--robot", default=None, metavar="NAME|FILE",
                        help="robot: a shipped description (asimo, unitree_h1, unitree_g1) "
                             "or a robot description YAML file (default asimo; "
                             "see docs/robots.md)")


def apply_controller_options(args: argparse.Namespace, clik: ConstrainedClikConfig) -> None:
    """Override ``clik`` with the options of :func:`add_controller_options` that were given.

    ``--tasks`` also clears ``clik.task_names`` so that the number selects the task set.
    """
    if args.method is not None:
        clik.method = select_method(clik.method, args.method)
    if args.tasks is not None:
        clik.num_tasks = args.tasks
        clik.task_names = []
    if args.rate is not None:
        clik.rate = args.rate


def add_run_options(parser: argparse.ArgumentParser, *,
                    default_method: str = DEFAULT_METHOD) -> None:
    """Register the options that select model, method, task set, rate, slice and servo."""
    add_controller_options(parser, default_method=default_method)
    parser.add_argument("--start", type=float, default=None, metavar="SECONDS",
                        help="clip start time [s]")
    parser.add_argument("--end", type=float, default=None, metavar="SECONDS",
                        help="clip end time [s]")
    parser.add_argument("--joint-map", default=None, metavar="FILE",
                        help="YAML joint map for a rig without a built-in map")
    parser.add_argument("--character", default=None, metavar="FILE",
                        help="DeepMimic character file (default: next to the clip)")
    add_robot_option(parser)
    parser.add_argument("--model", default=None, metavar="PATH",
                        help="model file (URDF/SDFormat/MJCF): alone, a bare model whose "
                             "descriptors are frames of those names; with --robot, "
                             "replaces the description's model file")
    parser.add_argument("--servo", action="store_true", default=None,
                        help="simulate the robot's joint servos (records q_measured)")
    parser.add_argument("--feedback", action="store_true", default=None,
                        help="close the CLIK loop on the measured servo state (with --servo)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="simulate at most this long [s]")
    parser.add_argument("--scenario", default=None, metavar="FILE",
                        help="start from a YAML scenario file (options above override it)")
    parser.add_argument("--scenario-name", default=None, metavar="NAME",
                        help="scenario key inside --scenario (default: the whole file)")
    parser.add_argument("--set", dest="settings", action="append", default=[],
                        metavar="FIELD=VALUE",
                        help="override any scenario field, e.g. "
                             "clik.method.weighting.rho=0.01 (repeatable; applied last)")
    parser.set_defaults(default_method=default_method)


def scenario_from_args(args: argparse.Namespace, *, motion: str | None) -> Scenario:
    """Build the scenario: the file given by --scenario (or defaults), then the flags."""
    if args.scenario:
        try:
            scenario = load_scenario(resolve_data_path(args.scenario), args.scenario_name)
        except MultipleScenariosError as exc:
            raise MultipleScenariosError(exc.path, exc.names,
                                         how="with --scenario-name NAME") from None
    else:
        scenario = Scenario()
        scenario.clik.method = select_method(scenario.clik.method, args.default_method)
    if motion is not None:
        scenario.motion = str(motion)
    clik = scenario.clik
    apply_controller_options(args, clik)
    ref = scenario.reference
    for name in ("start", "end"):
        value = getattr(args, name)
        if value is not None:
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"--{name} must be a finite number >= 0 seconds, got {value}")
            setattr(ref, name, value)
    if ref.start >= 0 and ref.end >= 0 and ref.end <= ref.start:
        raise ConfigError(f"--end ({ref.end}) must be after --start ({ref.start})")
    if args.joint_map:
        scenario.joint_map = str(Path(args.joint_map))
    if args.character:
        scenario.character = str(Path(args.character))
    if getattr(args, "robot", None):
        scenario.robot = str(args.robot)
    if args.model:
        scenario.model = str(Path(args.model))
    if args.servo:
        scenario.servo.enabled = True
    if args.feedback:
        if not scenario.servo.enabled:
            raise ConfigError("--feedback needs --servo (a measured state to close the loop on)")
        clik.feedback_from_measured = True
    if args.duration is not None:
        if not args.duration > 0:  # also rejects NaN
            raise ConfigError(f"--duration must be > 0 seconds, got {args.duration}")
        scenario.duration = args.duration
    for setting in getattr(args, "settings", ()):
        apply_setting(scenario, setting)
    scenario.validate()
    return dataclasses.replace(scenario)

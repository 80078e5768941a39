"""``cclik-drake demo``: the full system on one motion, with Meshcat, plots and a replay."""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

from cclik_drake.cli.common import add_run_options, scenario_from_args
from cclik_drake.exceptions import ConfigError
from cclik_drake.scenario import DEFAULT_MOTION

__all__ = ["add_parser", "run"]

_DEFAULT_OUT = "demo_output"
_COMPARISON_LABEL = "clik (no constraints)"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``demo`` subcommand on the dispatcher's ``subparsers``."""
    parser = subparsers.add_parser(
        "demo", help="run the full system on a motion: Meshcat, plots, HTML replay",
        description="Play a motion (default: the embedded synthetic motion) through the "
                    "full system: reference -> constrained CLIK -> joint servos -> "
                    "Meshcat. Also runs the unconstrained CLIK on the same motion for "
                    "comparison, and writes RUN.npz, RUN_clik.npz, plots and a "
                    "self-contained replay.html into --out.")
    parser.add_argument("--motion", default=DEFAULT_MOTION, metavar="PATH",
                        help="motion file (BVH, DeepMimic, AMC) or 'default' for the "
                             "embedded synthetic motion (default)")
    parser.add_argument("--out", default=_DEFAULT_OUT, metavar="DIR",
                        help=f"output folder (default {_DEFAULT_OUT})")
    parser.add_argument("--html", default=None, metavar="FILE",
                        help="HTML replay file (default DIR/replay.html)")
    parser.add_argument("--no-meshcat", action="store_true",
                        help="no Meshcat server and no HTML replay (e.g. for a quick check)")
    parser.add_argument("--no-servo", action="store_true",
                        help="do not simulate the joint servos (on by default in the demo, "
                             "unless a --scenario file says otherwise)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_run_options(parser)
    parser.set_defaults(func=run)


def _check_output_paths(out: Path, html: Path | None) -> None:
    from cclik_drake.atomic_io import check_output_path

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a folder")
    for ancestor in out.parents:
        if ancestor.exists():
            if not ancestor.is_dir():
                raise ConfigError(f"--out {out}: cannot create it, {ancestor} is not a folder")
            break
    if html is not None and html.is_dir():
        raise ConfigError(f"--html {html} is a folder; expected a file name")
    if html is not None:
        check_output_path(html)


def run(args: argparse.Namespace) -> int:
    """Run ``cclik-drake demo``.

    Args:
        args: Parsed arguments (see :func:`add_parser`).

    Returns:
        0 on success.

    Raises:
        CclikError: A bad option, motion file or model (printed as one line by the
            dispatcher). Nothing is written in that case.
    """
    from cclik_drake.core.methods import select_method
    from cclik_drake.model import load_robot_model
    from cclik_drake.motion.cleanup import cleanup_notices
    from cclik_drake.plots import write_run_plots
    from cclik_drake.run_summary import format_summary, summarize
    from cclik_drake.runner import load_motion_clip, make_scenario_reference, run_scenario
    from cclik_drake.scenario import resolve_robot_model

    started = time.perf_counter()
    args = argparse.Namespace(**vars(args))  # a copy: the servo default is set below
    if args.no_servo and args.servo:
        raise ConfigError("--servo and --no-servo contradict each other")
    if args.no_servo and args.feedback:
        raise ConfigError("--feedback needs the servos (drop --no-servo)")
    if not args.scenario and not args.no_servo:
        # The demo is the full system: servos on unless asked otherwise.
        args.servo = True
    scenario = scenario_from_args(args, motion=args.motion)
    if args.no_servo:
        scenario.servo.enabled = False
    out = Path(args.out)
    html = None if args.no_meshcat else Path(args.html) if args.html else out / "replay.html"
    _check_output_paths(out, html)

    # Read the motion and make the references before anything is created or written, so
    # a bad --motion fails at once and leaves no files behind.
    _, robot = load_robot_model(model_path=resolve_robot_model(scenario),
                                obstacles=scenario.obstacles)
    reference = make_scenario_reference(scenario, robot, load_motion_clip(scenario))
    method = scenario.clik.method.name
    progress = not args.no_progress and sys.stderr.isatty()

    meshcat = None
    if args.no_meshcat:
        scenario.visualization.meshcat = False
        print("Meshcat disabled (--no-meshcat): no live view, no HTML replay.", flush=True)
    else:
        from pydrake.geometry import Meshcat

        from cclik_drake.replay import (
            finish_recording,
            robot_camera_view,
            set_camera_view,
            start_recording,
        )

        meshcat = Meshcat()
        scenario.visualization.meshcat = True
        print(f"Meshcat: {meshcat.web_url()}", flush=True)

    servo = "with joint servos" if scenario.servo.enabled else "without servos"
    print(f"Running {method} on {args.motion} {servo} "
          f"({len(reference.task_names)} task descriptors)...", flush=True)
    on_simulator = None
    model_path = resolve_robot_model(scenario)  # a description or a model file
    if meshcat is not None:
        def on_simulator(simulator, handles):
            # The live view opens on the robot in its initial pose (Meshcat's own
            # default is a distant side view).
            clik_context = handles.controller.GetMyContextFromRoot(simulator.get_context())
            q0 = handles.controller.get_commanded_position_output_port().Eval(clik_context)
            set_camera_view(meshcat, robot_camera_view(
                q0, model_path=model_path, obstacles=scenario.obstacles))
            start_recording(handles, meshcat)
    result = run_scenario(scenario, meshcat=meshcat, reference=reference, progress=progress,
                          on_simulator=on_simulator)
    record = result.record
    view = None
    if meshcat is not None:
        finish_recording(meshcat)
        # Frame the whole recording (the camera of the replay follows the robot).
        view = robot_camera_view(record.q, model_path=model_path,
                                 obstacles=scenario.obstacles)
        set_camera_view(meshcat, view)

    if method == "clik":
        clik_record = record
    else:
        print(f"Running clik (no constraints) on {args.motion} for comparison...",
              flush=True)
        clik_scenario = copy.deepcopy(scenario)
        clik_scenario.clik.method = select_method(clik_scenario.clik.method, "clik")
        clik_scenario.visualization.meshcat = False
        clik_record = run_scenario(clik_scenario, reference=reference,
                                   progress=progress).record

    print()
    for line in cleanup_notices(record.params):
        print(line)
    print(format_summary(summarize(record)))
    print()
    print(f"For comparison, {_COMPARISON_LABEL}:")
    print(format_summary(summarize(clik_record)))
    print()

    written = [record.save(out / "RUN.npz"), clik_record.save(out / "RUN_clik.npz")]
    written += write_run_plots({_COMPARISON_LABEL: clik_record, f"{method}": record}, out)
    if meshcat is not None and html is not None:
        from cclik_drake.replay import save_html_replay

        written.append(save_html_replay(meshcat, html, publish_recording=False, view=view))
    print(f"Wrote {len(written)} files:")
    for path in written:
        print(f"  {path}")
    if html is not None:
        print(f"Open {html} in a browser to replay the run (no server needed; "
              "the live Meshcat URL closes when the demo exits).")
    print(f"Done in {time.perf_counter() - started:.1f} s.")
    return 0

"""``cclik-drake stream --listen HOST:PORT``: retarget a live pose stream in real time."""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import threading
from pathlib import Path

from cclik_drake.cli.common import (
    add_controller_options,
    add_robot_option,
    apply_controller_options,
)
from cclik_drake.core.methods import method_names
from cclik_drake.exceptions import ConfigError, InputFileError

__all__ = ["add_parser", "run"]

_TTY_STATUS_PERIOD = 0.25  # [s] between status refreshes on a terminal
_LOG_STATUS_PERIOD = 5.0  # [s] between status lines otherwise (logs, pipes)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``stream`` subcommand."""
    parser = subparsers.add_parser(
        "stream", help="retarget a live UDP pose stream to joint commands in real time",
        description="Receive human poses as UDP/JSON datagrams (docs/online_protocol.md), "
                    "retarget them through the constrained CLIK at the controller rate, "
                    "simulate the joint servos, and send one joint-command datagram per "
                    "step. Runs until Ctrl-C or --duration. A status line (input rate, "
                    "drops, latency, minimum distance) goes to stderr.")
    parser.add_argument("--listen", default=None, metavar="HOST:PORT",
                        help="where to receive pose datagrams (default 127.0.0.1:9870; "
                             "port 0 picks a free port, printed at start); an address "
                             "other than loopback needs --allow and/or --key-file")
    parser.add_argument("--allow", action="append", default=None, metavar="HOST[/PREFIX]",
                        help="accept pose datagrams only from this source address or "
                             "network (repeatable); others are dropped and counted")
    parser.add_argument("--key-file", default=None, metavar="PATH",
                        help="shared key (hex, >= 16 bytes, e.g. `openssl rand -hex 32`): "
                             "accept only HMAC-SHA256-authenticated v2 datagrams")
    parser.add_argument("--max-clock-skew", type=float, default=None, metavar="SECONDS",
                        help="with --key-file, drop datagrams stamped further than this "
                             "from the local clock (default 60; 0: no check)")
    parser.add_argument("--send", default=None, metavar="HOST:PORT",
                        help="where to send joint-command datagrams (default: not sent)")
    # The live diagram runs ConstrainedClik itself: the core methods only, no drake_diffik.
    add_controller_options(parser, methods=method_names())
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="stop after this long [s] (default: run until Ctrl-C)")
    parser.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                        help="silence after which the robot is brought to rest [s] "
                             "(default 0.5)")
    parser.add_argument("--rest-to-neutral", action="store_true", default=None,
                        help="at rest, also blend the robot back to its neutral pose")
    parser.add_argument("--rig", default=None, metavar="NAME",
                        help="joint map of the incoming joints: auto (default), cc, cmu, "
                             "deepmimic, asf or synthetic")
    parser.add_argument("--cutoff", type=float, default=None, metavar="HZ",
                        help="online low-pass cut-off [Hz] (default 6)")
    parser.add_argument("--no-servo", action="store_true",
                        help="do not simulate the joint servos")
    parser.add_argument("--meshcat", action="store_true", help="show the robot in Meshcat")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="YAML StreamConfig to start from (options above override it)")
    add_robot_option(parser)
    parser.add_argument("--summary", default=None, metavar="FILE.json",
                        help="write the final statistics (latency, drops, timing) as JSON")
    parser.set_defaults(func=run)


def _config_from_args(args: argparse.Namespace):
    from cclik_drake.online.streaming import StreamConfig

    if args.config:
        from pydrake.common.yaml import yaml_load_typed

        path = Path(args.config)
        if not path.is_file():
            raise InputFileError(path, "stream config file not found (expected YAML)")
        try:
            config = yaml_load_typed(schema=StreamConfig, filename=str(path),
                                     defaults=StreamConfig())
        except Exception as exc:  # noqa: BLE001 - Drake raises RuntimeError with details
            raise InputFileError(path, str(exc).splitlines()[0] if str(exc) else
                                 type(exc).__name__) from None
    else:
        config = StreamConfig()
    if args.listen is not None:
        config.listen = args.listen
    if args.send is not None:
        config.send = args.send
    if args.allow is not None:
        config.allow = list(args.allow)
    if args.key_file is not None:
        config.key_file = args.key_file
    if args.max_clock_skew is not None:
        config.max_clock_skew = args.max_clock_skew
    apply_controller_options(args, config.scenario.clik)
    if getattr(args, "robot", None):
        config.scenario.robot = str(args.robot)
    if args.timeout is not None:
        config.reference.silence_timeout = args.timeout
    if args.rest_to_neutral:
        config.reference.rest_to_neutral = True
    if args.rig is not None:
        config.reference.joint_map = args.rig
    if args.cutoff is not None:
        config.reference.cutoff_hz = args.cutoff
    if args.no_servo:
        config.scenario.servo.enabled = False
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be > 0 seconds, got {args.duration}")
    config.validate()
    return config


def _blocked_text(blocked: dict | None) -> str:
    if blocked is None:
        return ""
    return (f"; blocked: {blocked['refused']} from other sources, {blocked['unauthenticated']} "
            f"unauthenticated, {blocked['replayed']} replayed, {blocked['stale']} stale")


def run(args: argparse.Namespace) -> int:
    """Execute ``stream``; returns 0 after Ctrl-C / SIGTERM or ``--duration``."""
    from cclik_drake.online.streaming import format_status, stream

    config = _config_from_args(args)
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        from cclik_drake.model import load_robot_model, resolve_model_path
        from cclik_drake.replay import robot_camera_view, set_camera_view

        meshcat = Meshcat()
        # Open on the robot in its neutral pose (where streaming starts), not on
        # Meshcat's distant default view.
        model_path = resolve_model_path(config.scenario.model)
        _, robot = load_robot_model(model_path=model_path,
                                    obstacles=config.scenario.obstacles)
        set_camera_view(meshcat, robot_camera_view(robot.q_neutral, model_path=model_path,
                                                   obstacles=config.scenario.obstacles))
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr, flush=True)

    tty = sys.stderr.isatty()
    stop = threading.Event()

    def request_stop(signum, frame) -> None:
        stop.set()

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handlers[signum] = signal.signal(signum, request_stop)

    clik = config.scenario.clik
    sending = f"commands to {config.send}" if config.send else "commands not sent (no --send)"
    guard = []
    if config.allow:
        guard.append("from " + ", ".join(config.allow))
    guard.append("v2 HMAC only" if config.key_file else "v1, unauthenticated")

    def on_ready(endpoint) -> None:
        # Everything is built: keep the garbage collector away from the long-lived
        # objects so its pauses do not eat into the controller period.
        gc.collect()
        gc.freeze()
        print(f"cclik-drake stream: listening on udp://{endpoint} ({'; '.join(guard)}) | "
              f"{clik.method.name}, "
              f"{len(clik.resolved_task_names())} tasks, {clik.rate:g} Hz | {sending} | "
              "Ctrl-C stops", file=sys.stderr, flush=True)

    def on_status(status) -> None:
        line = format_status(status)
        if tty:
            print("\r" + line + "\x1b[K", end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    try:
        summary = stream(config, meshcat=meshcat, duration=args.duration, stop_event=stop,
                         on_ready=on_ready, on_status=on_status,
                         status_period=_TTY_STATUS_PERIOD if tty else _LOG_STATUS_PERIOD)
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        gc.unfreeze()
    if tty:
        print(file=sys.stderr)
    report = summary.to_dict()
    latency = report["latency_ms"]
    frames = report["frames"]
    how = "interrupted" if summary.interrupted else "finished"
    median = "-" if latency["median"] is None else f"{latency['median']:.1f}"
    p99 = "-" if latency["p99"] is None else f"{latency['p99']:.1f}"
    print(f"stream {how} after {report['sim_time_s']:.1f} s: {report['commands_sent']} "
          f"commands, {int(frames['accepted'])}/{int(frames['received'])} datagrams "
          f"accepted (late {int(frames['late'])}, duplicate {int(frames['duplicate'])}, "
          f"malformed {int(frames['malformed'])}, lost {int(frames['lost'])}), latency "
          f"median {median} ms p99 {p99} ms, real-time factor "
          f"{report['realtime_factor']:.3f}{_blocked_text(report['blocked'])}", flush=True)
    if args.summary:
        from cclik_drake.atomic_io import atomic_write_text

        atomic_write_text(args.summary, json.dumps(report, indent=2) + "\n")
    return 0

"""``cclik-drake send CLIP --to HOST:PORT``: play a mocap clip as a live pose stream."""

from __future__ import annotations

import argparse
import signal
import threading

from cclik_drake.exceptions import ConfigError

__all__ = ["add_parser", "run"]


def _silence(text: str) -> list[float]:
    start, sep, length = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return [float(start), float(length)]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected START:LENGTH in seconds (e.g. 3:1.5), got {text!r}") from None


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return value


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``send`` subcommand."""
    parser = subparsers.add_parser(
        "send", help="play a mocap clip as a live UDP pose stream (for `stream`)",
        description="Send a motion clip (BVH, DeepMimic, ASF/AMC or 'default') as pose "
                    "datagrams (docs/online_protocol.md), one per frame, paced by the wall "
                    "clock, with the joints of the clip's built-in joint map.")
    parser.add_argument("clip", metavar="CLIP",
                        help="motion file, or 'default' for the embedded synthetic motion")
    parser.add_argument("--to", required=True, metavar="HOST:PORT",
                        help="where `cclik-drake stream` listens")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="frames per second (default: the clip's frame rate; other rates "
                             "interpolate linearly)")
    parser.add_argument("--loop", action="store_true", help="repeat the clip")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="stop after this long [s] (default: one pass; with --loop, "
                             "until Ctrl-C)")
    parser.add_argument("--character", default=None, metavar="FILE",
                        help="DeepMimic character file (default: next to the clip)")
    parser.add_argument("--key-file", default=None, metavar="PATH",
                        help="shared key of the receiver (hex, >= 16 bytes): send "
                             "HMAC-SHA256-authenticated v2 datagrams")
    parser.add_argument("--start-delay", type=float, default=0.0, metavar="SECONDS",
                        help="wait this long before the first frame [s]")
    faults = parser.add_argument_group(
        "fault injection (testing aids)",
        "Degrade the stream to exercise the receiver's fault handling; reproducible with "
        "--seed.")
    faults.add_argument("--drop", type=_probability, default=0.0, metavar="P",
                        help="probability of not sending a frame")
    faults.add_argument("--duplicate", type=_probability, default=0.0, metavar="P",
                        help="probability of sending a frame twice")
    faults.add_argument("--reorder", type=_probability, default=0.0, metavar="P",
                        help="probability of sending a frame after its successor")
    faults.add_argument("--garbage", type=_probability, default=0.0, metavar="P",
                        help="probability of a malformed datagram after a frame")
    faults.add_argument("--silence", type=_silence, action="append", default=[],
                        metavar="START:LENGTH", help="send nothing in this interval [s] "
                        "(repeatable)")
    faults.add_argument("--up", choices=("z", "y"), default="z",
                        help="send y-up coordinates instead of z-up")
    faults.add_argument("--seed", type=int, default=0, help="fault random seed")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``send``; returns 0 at the end of the clip, after --duration or Ctrl-C."""
    from cclik_drake.online.authentication import ENVELOPE_VERSION, SealingSink, load_key
    from cclik_drake.online.protocol import PROTOCOL_VERSION
    from cclik_drake.online.sender import FaultInjection, play_clip
    from cclik_drake.online.transport import UdpSender, parse_endpoint
    from cclik_drake.runner import load_motion_clip
    from cclik_drake.scenario import Scenario

    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be > 0 seconds, got {args.duration}")
    if args.rate is not None and not args.rate > 0:
        raise ConfigError(f"--rate must be > 0 Hz, got {args.rate}")
    endpoint = parse_endpoint(args.to)
    key = load_key(args.key_file) if args.key_file else None
    clip = load_motion_clip(Scenario(motion=args.clip, character=args.character or ""))
    faults = FaultInjection(drop_probability=args.drop, duplicate_probability=args.duplicate,
                            reorder_probability=args.reorder,
                            garbage_probability=args.garbage, silences=args.silence,
                            seed=args.seed)
    faults.validate()
    stop = threading.Event()
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handlers[signum] = signal.signal(signum, lambda *_: stop.set())
    rate = args.rate or 1.0 / clip.frame_time
    length = "forever" if args.loop and args.duration is None else (
        f"{args.duration:g} s" if args.duration else f"{clip.duration:g} s")
    print(f"cclik-drake send: {clip.source} ({clip.rig}) to udp://{endpoint} at {rate:g} Hz, "
          f"{length}{' looping' if args.loop else ''}"
          f"{', v2 HMAC-SHA256' if key else ''} | Ctrl-C stops", flush=True)
    try:
        with UdpSender(endpoint) as udp:
            sink = SealingSink(udp, key) if key is not None else udp
            report = play_clip(clip, sink, rate=args.rate, loop=args.loop,
                               duration=args.duration, faults=faults, up=args.up,
                               stop_event=stop, start_delay=args.start_delay,
                               version=ENVELOPE_VERSION if key else PROTOCOL_VERSION)
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    sent = ", ".join(f"{kind} {count}" for kind, count in sorted(report.sent.items()))
    how = "interrupted" if report.interrupted else "done"
    print(f"send {how}: {sent or 'nothing'} sent, {report.dropped} frames withheld, "
          f"{report.wall_duration:.1f} s", flush=True)
    return 0

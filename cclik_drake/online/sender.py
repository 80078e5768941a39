"""Play a mocap clip as a live pose stream (``cclik-drake send``), with fault injection.

:func:`clip_frames` turns a clip into timestamped :class:`PoseFrame` objects at a chosen
rate (linear interpolation between clip frames, optionally looping), naming the joints
as the clip's built-in joint map does so that the receiver can map them (the ``rig``
hint is set too). :func:`schedule_datagrams` turns frames into a time-ordered list of
datagrams, injecting the faults of a :class:`FaultInjection` (testing aids: drops,
duplicates, reordering, garbage, silences), and :func:`send_schedule` sends it paced
by the wall clock. :func:`play_clip` does all three.
"""

import logging
import math
import random
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.joint_map import JointMap, detect_joint_map
from cclik_drake.online.protocol import (
    PROTOCOL_VERSION,
    Y_UP_TO_Z_UP,
    PoseFrame,
    encode_pose,
)
from cclik_drake.online.transport import DatagramSink, wall_clock

__all__ = [
    "FaultInjection",
    "ScheduledDatagram",
    "SendReport",
    "clip_frames",
    "play_clip",
    "schedule_datagrams",
    "send_schedule",
]

_log = logging.getLogger(__name__)

_REORDER_DELAY = 1e-4  # [s] a reordered frame is sent this long after its successor


@dataclass
class FaultInjection:
    """Faults to inject into a pose stream (testing aids; all off by default)."""

    # Probability that a frame is not sent [-].
    drop_probability: float = 0.0
    # Probability that a frame is sent twice in a row [-].
    duplicate_probability: float = 0.0
    # Probability that a frame is held back and sent just after the next one [-].
    reorder_probability: float = 0.0
    # Probability that a garbage datagram (not a valid pose) follows a frame [-].
    garbage_probability: float = 0.0
    # Silences as [start, length] in stream time [s]: no frame is sent meanwhile.
    silences: list[list[float]] = field(default_factory=list)
    # Seed of the fault random generator.
    seed: int = 0

    def validate(self) -> None:
        """Raise ConfigError on invalid values."""
        for name in ("drop_probability", "duplicate_probability", "reorder_probability",
                     "garbage_probability"):
            p = getattr(self, name)
            if not (math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ConfigError(f"{name} must be in [0, 1], got {p}")
        for silence in self.silences:
            if (len(silence) != 2 or not all(math.isfinite(x) for x in silence)
                    or silence[1] <= 0):
                raise ConfigError(f"a silence is [start, length > 0] seconds, got {silence}")

    def silent_at(self, t: float) -> bool:
        """Whether stream time ``t`` [s] lies in a silence."""
        return any(start <= t < start + length for start, length in self.silences)


class ScheduledDatagram(NamedTuple):
    """One datagram to send.

    Attributes:
        time: When to send it, in stream time [s].
        payload: The bytes.
        kind: ``frame``, ``duplicate``, ``reordered`` or ``garbage``.
        seq: The frame's seq (-1 for garbage).
        t: The frame's timestamp [s] (``nan`` for garbage).
    """

    time: float
    payload: bytes
    kind: str
    seq: int
    t: float


class SendReport(NamedTuple):
    """What :func:`send_schedule` sent.

    Attributes:
        sent: Datagrams sent, by kind.
        dropped: Frames dropped by fault injection or silences.
        send_times: Frame timestamp ``t`` -> wall time of its first send
            (:func:`~cclik_drake.online.transport.wall_clock`) [s].
        wall_duration: Wall time from the first to the last send [s].
        interrupted: Stopped by the stop event.
    """

    sent: dict[str, int]
    dropped: int
    send_times: dict[float, float]
    wall_duration: float
    interrupted: bool


def clip_frames(clip: MotionClip, *, rate: float | None = None, loop: bool = False,
                duration: float | None = None, joint_map: JointMap | None = None,
                up: str = "z", start_seq: int = 0) -> Iterator[PoseFrame]:
    """The clip as pose frames at ``rate``, timestamps ``k / rate`` [s].

    Args:
        clip: The motion (z up, metres).
        rate: Frames per second [Hz]; default the clip's own rate.
        loop: Wrap around at the clip's end (the stream time keeps increasing).
        duration: Stream length [s]; default one pass of the clip (required to be
            finite with ``loop`` unless the caller stops iterating).
        joint_map: Which joints to send; default the clip's built-in map.
        up: ``"z"`` or ``"y"`` (the frames are converted to y up, a testing aid).
        start_seq: ``seq`` of the first frame.

    Yields:
        Frames with the eight mapped joints, named as in the clip, in metres.

    Raises:
        ConfigError: Non-positive rate or duration, or a bad ``up``.
        JointMapError: No built-in joint map fits the clip.
    """
    rate = 1.0 / clip.frame_time if rate is None else float(rate)
    if not math.isfinite(rate) or rate <= 0:
        raise ConfigError(f"rate must be > 0 [Hz], got {rate}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be > 0 [s], got {duration}")
    if up not in ("z", "y"):
        raise ConfigError(f"up must be 'z' or 'y', got {up!r}")
    joint_map = joint_map or detect_joint_map(clip)
    names = [joint_map.joints[d] for d in joint_map.joints]
    indices = [clip.joint_index(name) for name in names]
    positions = clip.positions[:, indices, :]
    if up == "y":
        positions = positions @ Y_UP_TO_Z_UP  # inverse rotation: p_mocap = Mᵀ p_robot
    span = clip.duration
    end = span if duration is None and not loop else duration
    count = None if end is None else int(math.floor(end * rate + 1e-9)) + 1
    k = 0
    while count is None or k < count:
        t = k / rate
        clip_time = (t % span) if (loop and span > 0) else min(t, span)
        u = clip_time / clip.frame_time
        i = min(int(math.floor(u)), clip.num_frames - 1)
        j = min(i + 1, clip.num_frames - 1)
        a = u - i
        p = (1.0 - a) * positions[i] + a * positions[j]
        yield PoseFrame(seq=start_seq + k, t=t,
                        joints={name: tuple(p[m].tolist()) for m, name in enumerate(names)},
                        units="m", up=up, rig=joint_map.rig)
        k += 1


def _garbage(rng: random.Random, frame: PoseFrame, version: int) -> bytes:
    """A datagram that a strict receiver must reject."""
    good = encode_pose(frame, version=version)
    choice = rng.randrange(6)
    if choice == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
    if choice == 1:
        return good[: rng.randrange(1, len(good))]
    if choice == 2:
        return good.replace(f'"v":{version}'.encode(), b'"v":99', 1)
    if choice == 3:
        return b'{"v":1,"seq":1,"t":NaN,"units":"m","up":"z","joints":{"a":[0,0,0]}}'
    if choice == 4:
        return b"[1, 2, 3]"
    return good.replace(b'"units":"m"', b'"units":"furlong"', 1)


def schedule_datagrams(frames: Iterator[PoseFrame] | Sequence[PoseFrame],
                       faults: FaultInjection | None = None, *,
                       version: int = PROTOCOL_VERSION) -> Iterator[ScheduledDatagram]:
    """The datagrams to send for ``frames``, with faults injected, in send order.

    Each frame is due at its own timestamp ``t``. Faults are drawn per frame from a
    generator seeded with ``faults.seed`` (reproducible). With ``version`` 2 the
    payloads are pose objects to be sealed by the sink
    (:class:`~cclik_drake.online.authentication.SealingSink`).

    Raises:
        ConfigError: Invalid faults.
    """
    faults = faults or FaultInjection()
    faults.validate()
    rng = random.Random(faults.seed)

    def encode(frame: PoseFrame) -> bytes:
        return encode_pose(frame, version=version)

    held: PoseFrame | None = None  # a frame waiting to be sent after its successor
    for frame in frames:
        if faults.silent_at(frame.t):
            if held is not None:  # the held frame goes out late, at the silence start
                yield ScheduledDatagram(frame.t, encode(held), "reordered", held.seq,
                                        held.t)
                held = None
            yield ScheduledDatagram(frame.t, b"", "silenced", frame.seq, frame.t)
            continue
        if rng.random() < faults.drop_probability:
            yield ScheduledDatagram(frame.t, b"", "dropped", frame.seq, frame.t)
            continue
        if held is None and rng.random() < faults.reorder_probability:
            held = frame
            continue
        payload = encode(frame)
        yield ScheduledDatagram(frame.t, payload, "frame", frame.seq, frame.t)
        if held is not None:
            yield ScheduledDatagram(frame.t + _REORDER_DELAY, encode(held), "reordered",
                                    held.seq, held.t)
            held = None
        if rng.random() < faults.duplicate_probability:
            yield ScheduledDatagram(frame.t + _REORDER_DELAY, payload, "duplicate",
                                    frame.seq, frame.t)
        if rng.random() < faults.garbage_probability:
            yield ScheduledDatagram(frame.t + _REORDER_DELAY, _garbage(rng, frame, version),
                                    "garbage",
                                    -1, math.nan)
    if held is not None:
        yield ScheduledDatagram(held.t + _REORDER_DELAY, encode(held), "reordered",
                                held.seq, held.t)


def send_schedule(schedule: Iterator[ScheduledDatagram] | Sequence[ScheduledDatagram],
                  sink: DatagramSink, *, stop_event: threading.Event | None = None,
                  start_delay: float = 0.0) -> SendReport:
    """Send ``schedule`` through ``sink``, each datagram at its time after the start.

    Args:
        schedule: Datagrams in send order (``dropped`` / ``silenced`` entries are counted,
            not sent).
        sink: Where to send.
        stop_event: Set it to stop early.
        start_delay: Wall time before stream time 0 [s].

    Returns:
        What was sent.
    """
    stop_event = stop_event or threading.Event()
    sent: dict[str, int] = {}
    dropped = 0
    send_times: dict[float, float] = {}
    start = wall_clock() + max(0.0, start_delay)
    first = last = None
    interrupted = False
    for item in schedule:
        if stop_event.is_set():
            interrupted = True
            break
        if item.kind in ("dropped", "silenced"):
            dropped += 1
            continue
        wait = start + item.time - wall_clock()
        # Sleep in short slices so that a stop request is honoured quickly.
        while wait > 0 and not stop_event.is_set():
            time.sleep(min(wait, 0.05))
            wait = start + item.time - wall_clock()
        if stop_event.is_set():
            interrupted = True
            break
        sink.send(item.payload)
        now = wall_clock()
        first = now if first is None else first
        last = now
        sent[item.kind] = sent.get(item.kind, 0) + 1
        if item.kind in ("frame", "reordered") and item.t not in send_times:
            send_times[item.t] = now
    wall = 0.0 if first is None else last - first
    return SendReport(sent=sent, dropped=dropped, send_times=send_times, wall_duration=wall,
                      interrupted=interrupted)


def play_clip(clip: MotionClip, sink: DatagramSink, *, rate: float | None = None,
              loop: bool = False, duration: float | None = None,
              faults: FaultInjection | None = None, up: str = "z",
              stop_event: threading.Event | None = None,
              start_delay: float = 0.0, version: int = PROTOCOL_VERSION) -> SendReport:
    """Stream ``clip`` to ``sink`` in real time (see :func:`clip_frames` for the options).

    ``version`` 2 needs a sealing sink (see :func:`schedule_datagrams`).

    Raises:
        ConfigError: ``loop`` without ``duration`` and without ``stop_event`` (it would
            never end), or bad options.
    """
    if loop and duration is None and stop_event is None:
        raise ConfigError("loop needs a duration or a stop event")
    frames = clip_frames(clip, rate=rate, loop=loop, duration=duration, up=up)
    report = send_schedule(schedule_datagrams(frames, faults, version=version), sink,
                           stop_event=stop_event, start_delay=start_delay)
    _log.info("sent %s; %d frames dropped by fault injection", report.sent, report.dropped)
    return report

"""Live retargeting: UDP pose stream -> ConstrainedClik -> servo plant -> UDP joint commands.

    UdpReceiver thread -> DatagramQueue -> LiveReferenceSource -> ConstrainedClik
                                                  |  stats            |  q, q̇, distances
                                                  +-----> CommandSender <-+ -> UDP commands
                                                   ConstrainedClik -> servo MultibodyPlant
                                                                   -> Meshcat (optional)

The simulator is paced to wall-clock time (``realtime_rate`` 1). Per controller period
``h`` the source drains the queue ``source_lead`` before the controller's update, and
the sender publishes ``publish_lag`` after it, so a datagram that arrives is reflected
in a command within about ``h + source_lead + publish_lag`` plus the controller's
compute time. :func:`stream` runs it all; :func:`format_status` renders the live line.
"""

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

# The servo, monitor and Meshcat pieces of the offline diagram.
from cclik_drake.controller_config import DRAKE_DIFFIK
from cclik_drake.diagram_builder import add_meshcat, add_monitor, add_overlay, add_servo
from cclik_drake.exceptions import ConfigError, ModelError
from cclik_drake.model import RobotModel, model_description
from cclik_drake.online.authentication import (
    AllowList,
    ReceivePolicy,
    is_loopback,
    load_key,
)
from cclik_drake.online.command_sender import CommandSender, CommandSenderConfig
from cclik_drake.online.live_reference_source import LiveReferenceSource
from cclik_drake.online.online_reference import (
    MODES,
    OnlineReference,
    OnlineReferenceConfig,
    stats_dict,
)
from cclik_drake.online.transport import (
    DatagramQueue,
    DatagramSink,
    Endpoint,
    UdpReceiver,
    UdpSender,
    parse_endpoint,
    wall_clock,
)
from cclik_drake.runner import frozen_heap, robot_dimensions
from cclik_drake.scenario import Scenario, resolve_robot_model
from cclik_drake.systems.constrained_clik import ConstrainedClik
from cclik_drake.systems.controllers import load_controller_model, make_controller

__all__ = [
    "DEFAULT_LISTEN",
    "STREAM_SERVO_TIME_STEP",
    "StreamConfig",
    "StreamStatus",
    "StreamSummary",
    "StreamingDiagram",
    "build_streaming_diagram",
    "format_status",
    "stream",
]

_log = logging.getLogger(__name__)

DEFAULT_LISTEN = "127.0.0.1:9870"
"""Default address of ``cclik-drake stream --listen``."""


STREAM_SERVO_TIME_STEP = 0.0025
"""[s] Default servo-plant step of the live diagram (offline: 1 ms). At 1 ms the plant
alone takes ~40 % of the 5 ms controller period on a laptop core, leaving too little
headroom for real time; at 2.5 ms joint tracking stays within ~0.02 rad."""


def _stream_scenario() -> Scenario:
    scenario = Scenario()
    scenario.servo.enabled = True
    scenario.servo.time_step = STREAM_SERVO_TIME_STEP
    return scenario


@dataclass
class StreamConfig:
    """Everything the live diagram needs (YAML-loadable)."""

    # Model, controller (method, task set, rate), servo, visualisation and obstacles;
    # the motion and reference fields are unused online. Servos are on by default, with
    # a 2.5 ms step (STREAM_SERVO_TIME_STEP).
    scenario: Scenario = field(default_factory=_stream_scenario)
    # The online reference pipeline (filter, scaling, silence handling).
    reference: OnlineReferenceConfig = field(default_factory=OnlineReferenceConfig)
    # Command datagrams.
    command: CommandSenderConfig = field(default_factory=CommandSenderConfig)
    # Pose datagrams are received on this HOST:PORT (port 0: any free port). A
    # non-loopback address needs `allow` and/or `key_file` (docs/online_protocol.md).
    listen: str = DEFAULT_LISTEN
    # Source addresses allowed to send, HOST or ADDRESS/PREFIX; empty: any source.
    allow: list[str] = field(default_factory=list)
    # Shared key file (hex, >= 16 bytes): only HMAC-authenticated v2 datagrams are
    # accepted; empty: plain v1 datagrams.
    key_file: str = ""
    # Authenticated datagrams stamped further than this from the local clock are
    # dropped as stale [s]; 0 disables the check (replays are then only caught while
    # the receiver remembers the sender's session).
    max_clock_skew: float = 60.0
    # Command datagrams are sent to this HOST:PORT; empty: not sent (only logged).
    send: str = ""
    # The reference source drains the queue this long before each controller step [s].
    source_lead: float = 0.001
    # Simulator pacing [-]: 1 is real time; 0 runs as fast as possible.
    realtime_rate: float = 1.0

    def validate(self) -> None:
        """Raise ConfigError on invalid values."""
        self.scenario.validate()
        self.reference.validate()
        period = 1.0 / self.scenario.clik.rate
        self.command.validate(period)
        if not 0.0 < self.source_lead < period:
            raise ConfigError(f"source_lead must be in (0, {period}) s, got {self.source_lead}")
        if self.source_lead + self.command.publish_lag >= period:
            raise ConfigError("source_lead + command.publish_lag must be shorter than the "
                              f"controller period {period} s")
        if not math.isfinite(self.realtime_rate) or self.realtime_rate < 0:
            raise ConfigError(f"realtime_rate must be >= 0, got {self.realtime_rate}")
        listen = parse_endpoint(self.listen, allow_port_zero=True)
        if self.send:
            parse_endpoint(self.send)
        if not math.isfinite(self.max_clock_skew) or self.max_clock_skew < 0:
            raise ConfigError(f"max_clock_skew must be >= 0 s, got {self.max_clock_skew}")
        AllowList(self.allow)
        if not self.allow and not self.key_file and not is_loopback(listen.host):
            raise ConfigError(
                f"--listen {self.listen} is not a loopback address: any host that reaches "
                "it could move the robot; name the senders with --allow HOST[/PREFIX] "
                "and/or authenticate them with --key-file PATH (docs/online_protocol.md)")

    def receive_policy(self) -> ReceivePolicy:
        """The receiver's filter (reads the key file).

        Raises:
            ConfigError: A bad ``allow`` entry.
            InputFileError: The key file is unreadable, not hex, or too short.
        """
        return ReceivePolicy(allow=AllowList(self.allow) if self.allow else None,
                             key=load_key(self.key_file) if self.key_file else None,
                             max_clock_skew=self.max_clock_skew)


class StreamingDiagram(NamedTuple):
    """The built live diagram and its handles.

    Attributes:
        diagram: The diagram (name ``cclik_stream``).
        source: The live reference source.
        clik: The controller.
        sender: The command sender.
        clik_robot: The controller's robot handles.
        servo_robot: The servo plant's handles, or None without servos.
        meshcat_visualizer: The visualiser, or None.
    """

    diagram: Diagram
    source: LiveReferenceSource
    clik: ConstrainedClik
    sender: CommandSender
    clik_robot: RobotModel
    servo_robot: RobotModel | None
    meshcat_visualizer: MeshcatVisualizer | None


def build_streaming_diagram(*, config: StreamConfig, queue: DatagramQueue,
                            sink: DatagramSink | None,
                            meshcat: Meshcat | None = None) -> StreamingDiagram:
    """Build the live diagram.

    Args:
        config: The configuration (validated here).
        queue: Received pose datagrams (a UdpReceiver's, or an InMemoryPoseSource).
        sink: Where command datagrams go (None: not sent).
        meshcat: Meshcat instance; visualisation is added only when given.

    Raises:
        ConfigError: Invalid configuration.
        ModelError: The model cannot be loaded or lacks what the controller needs.
    """
    config.validate()
    scenario = config.scenario
    if scenario.clik.method.name == DRAKE_DIFFIK:
        raise ConfigError("stream runs the core methods (ConstrainedClik), not "
                          "'drake_diffik'")
    # As build_scenario_diagram: the model is loaded once, for the controller and the
    # monitor; the servo plant and display geometry get the loaded description.
    model_path = model_description(resolve_robot_model(scenario))
    builder = DiagramBuilder()
    model = load_controller_model(config=scenario.clik, model_path=model_path,
                                  obstacles=scenario.obstacles)
    robot_diagram, clik_robot = model.robot_diagram, model.robot
    clik = builder.AddSystem(make_controller(config=scenario.clik, model=model))
    clik.set_name("constrained_clik")
    period = clik.period
    reference = OnlineReference(robot_dimensions(clik_robot), task_names=clik.task_names,
                                config=config.reference)
    source = builder.AddSystem(LiveReferenceSource(
        reference=reference, queue=queue, period=period, offset=period - config.source_lead))
    source.set_name("live_reference_source")
    builder.Connect(source.get_reference_position_output_port(),
                    clik.get_reference_position_input_port())
    builder.Connect(source.get_reference_velocity_output_port(),
                    clik.get_reference_velocity_input_port())

    sender = builder.AddSystem(CommandSender(
        joint_names=clik_robot.joint_names, num_pairs=len(clik_robot.collision_pairs),
        period=period, sink=sink, config=config.command))
    sender.set_name("command_sender")
    builder.Connect(clik.get_commanded_position_output_port(),
                    sender.GetInputPort("commanded_position"))
    builder.Connect(clik.get_commanded_velocity_output_port(),
                    sender.GetInputPort("commanded_velocity"))
    builder.Connect(clik.GetOutputPort("pair_distance"), sender.GetInputPort("pair_distance"))
    builder.Connect(source.get_stats_output_port(), sender.GetInputPort("reference_stats"))
    builder.Connect(clik.GetOutputPort("counters"), sender.GetInputPort("controller_counters"))

    servo_robot = None
    illustration = None
    if scenario.servo.enabled:
        servo_robot = add_servo(builder, scenario=scenario, model_path=model_path,
                                controller=clik)
        illustration = servo_robot.scene_graph
    elif scenario.clik.feedback_from_measured:
        raise ModelError("clik.feedback_from_measured needs servo.enabled (a measured state)")

    visualizer = None
    if meshcat is not None:
        visualizer = add_meshcat(builder, scenario=scenario, meshcat=meshcat,
                                 model_path=model_path, controller=clik,
                                 scene_graph=illustration)
        monitor = add_monitor(builder, model_path=model_path, obstacles=scenario.obstacles,
                              task_names=clik.task_names, name="commanded_monitor",
                              input_port=clik.get_commanded_position_output_port(),
                              robot_model=(robot_diagram, clik_robot))
        add_overlay(builder, scenario=scenario, meshcat=meshcat, task_names=clik.task_names,
                    reference_position=source.get_reference_position_output_port(),
                    monitor=monitor)

    diagram = builder.Build()
    diagram.set_name("cclik_stream")
    return StreamingDiagram(diagram=diagram, source=source, clik=clik, sender=sender,
                            clik_robot=clik_robot, servo_robot=servo_robot,
                            meshcat_visualizer=visualizer)


@dataclass
class StreamStatus:
    """A snapshot of a running stream (what the status line shows).

    Attributes:
        sim_time: Controller time [s].
        wall_time: Wall time since the simulation started [s].
        input_rate_hz: Accepted pose frames per second over the last status interval [Hz].
        stats: The source's frame statistics (:func:`stats_dict`).
        queue_overflow: Datagrams discarded because the queue was full.
        commands_sent: Command datagrams sent.
        latency_median_ms: Median arrival-to-command latency of recent frames [ms].
        latency_p99_ms: Its 99th percentile [ms].
        min_distance_mm: Current smallest checked-pair distance [mm] (``nan``: unknown).
        lowest_distance_mm: Smallest distance sent so far [mm].
        mode: The reference mode.
        realtime_factor: Controller time / wall time since the start [-].
        step_time_ms: Median controller update time over recent steps [ms].
        step_budget_ms: The controller period [ms].
        blocked: Datagrams dropped by the receive policy, per
            :data:`~cclik_drake.online.authentication.BLOCKED_FIELDS` entry (None: no
            policy, e.g. loopback without ``allow`` or key).
    """

    sim_time: float
    wall_time: float
    input_rate_hz: float
    stats: dict[str, float]
    queue_overflow: int
    commands_sent: int
    latency_median_ms: float
    latency_p99_ms: float
    min_distance_mm: float
    lowest_distance_mm: float
    mode: str
    realtime_factor: float
    step_time_ms: float
    step_budget_ms: float
    blocked: dict[str, int] | None = None

    @property
    def drops(self) -> int:
        """Frames that never reached the reference: lost (seq gaps) + late."""
        return int(self.stats["lost"] + self.stats["late"])


class StreamSummary(NamedTuple):
    """The result of :func:`stream`.

    Attributes:
        status: The final status.
        latencies_s: Arrival-to-command latency of every reflected frame [s].
        step_times_s: Controller update wall time of every step [s].
        listen: The endpoint that was bound.
        interrupted: Stopped by the stop event (Ctrl-C) rather than by the duration.
    """

    status: StreamStatus
    latencies_s: np.ndarray
    step_times_s: np.ndarray
    listen: Endpoint
    interrupted: bool

    def to_dict(self) -> dict:
        """JSON-ready summary (latency / step-time percentiles in ms)."""
        def pct(values: np.ndarray, q: float) -> float | None:
            return float(np.percentile(values, q) * 1e3) if values.size else None

        s = self.status
        return {
            "listen": str(self.listen), "interrupted": self.interrupted,
            "sim_time_s": s.sim_time, "wall_time_s": s.wall_time,
            "realtime_factor": s.realtime_factor, "commands_sent": s.commands_sent,
            "frames": {k: v for k, v in s.stats.items() if k in _COUNT_FIELDS},
            "queue_overflow": s.queue_overflow,
            "latency_ms": {"median": pct(self.latencies_s, 50), "p99": pct(self.latencies_s, 99),
                           "max": pct(self.latencies_s, 100), "count": int(self.latencies_s.size)},
            "step_time_ms": {"median": pct(self.step_times_s, 50),
                             "p99": pct(self.step_times_s, 99),
                             "max": pct(self.step_times_s, 100),
                             "budget": s.step_budget_ms},
            "lowest_min_distance_mm": s.lowest_distance_mm, "final_mode": s.mode,
            "blocked": dict(s.blocked) if s.blocked is not None else None,
        }


_COUNT_FIELDS = ("received", "accepted", "late", "duplicate", "malformed", "missing_joint",
                 "rejected", "lost", "resumes")
_RECENT = 200  # recent samples behind the live latency and step-time figures


def _finite_or_nan(x: float) -> float:
    return x if math.isfinite(x) else math.nan


class _StatusProbe:
    """Reads a StreamStatus out of a running simulation (main thread only)."""

    def __init__(self, handles: StreamingDiagram, simulator: Simulator, queue: DatagramQueue,
                 start_wall: float, policy: ReceivePolicy | None = None) -> None:
        self._handles = handles
        self._policy = policy
        self._simulator = simulator
        self._queue = queue
        self._start = start_wall
        self._last_wall = start_wall
        self._last_accepted = 0.0

    def read(self) -> StreamStatus:
        h = self._handles
        context = self._simulator.get_context()
        source_context = h.source.GetMyContextFromRoot(context)
        stats = stats_dict(h.source.get_stats_output_port().Eval(source_context))
        now = wall_clock()
        interval = max(now - self._last_wall, 1e-9)
        rate = (stats["accepted"] - self._last_accepted) / interval
        self._last_wall, self._last_accepted = now, stats["accepted"]
        log = h.sender.log
        latencies = log.latencies()[-_RECENT:]
        steps = log.step_times()[-_RECENT:]
        wall = now - self._start
        sim_time = context.get_time()
        return StreamStatus(
            sim_time=sim_time, wall_time=wall, input_rate_hz=rate, stats=stats,
            queue_overflow=self._queue.overflowed, commands_sent=log.sent,
            latency_median_ms=float(np.median(latencies) * 1e3) if latencies.size else math.nan,
            latency_p99_ms=(float(np.percentile(latencies, 99) * 1e3) if latencies.size
                            else math.nan),
            min_distance_mm=_finite_or_nan(log.last_min_distance) * 1e3,
            lowest_distance_mm=_finite_or_nan(log.lowest_min_distance) * 1e3,
            mode=MODES[int(stats["mode"])],
            realtime_factor=sim_time / wall if wall > 0 else math.nan,
            step_time_ms=float(np.median(steps) * 1e3) if steps.size else math.nan,
            step_budget_ms=h.clik.period * 1e3,
            blocked=(dict(self._policy.counts) if self._policy is not None
                     and self._policy.active else None))


def format_status(status: StreamStatus) -> str:
    """One status line: input rate, drops, latency, minimum distance, mode, timing."""
    s = status.stats

    def ms(x: float) -> str:
        return "-" if not math.isfinite(x) else f"{x:.1f}"

    blocked = ""
    if status.blocked is not None:
        b = status.blocked
        blocked = (f"| blocked src {b['refused']} auth {b['unauthenticated']} "
                   f"replay {b['replayed']} stale {b['stale']} ")
    return (f"t {status.sim_time:7.1f} s | in {status.input_rate_hz:5.1f} Hz "
            f"({int(s['accepted'])} ok) | drops {status.drops} "
            f"dup {int(s['duplicate'])} bad {int(s['malformed'])} "
            f"miss {int(s['missing_joint'])} {blocked}| latency {ms(status.latency_median_ms)} ms "
            f"(p99 {ms(status.latency_p99_ms)}) | min dist {ms(status.min_distance_mm)} mm | "
            f"{status.mode} | rtf {status.realtime_factor:.2f} | "
            f"step {ms(status.step_time_ms)}/{status.step_budget_ms:.1f} ms")


def stream(config: StreamConfig, *, meshcat: Meshcat | None = None,
           duration: float | None = None, stop_event: threading.Event | None = None,
           on_ready: Callable[[Endpoint], None] | None = None,
           on_status: Callable[[StreamStatus], None] | None = None,
           status_period: float = 0.5, queue: DatagramQueue | None = None,
           sink: DatagramSink | None = None) -> StreamSummary:
    """Run the live diagram until ``duration`` or ``stop_event``.

    Args:
        config: What to run and where to listen / send.
        meshcat: Meshcat for live display (optional).
        duration: Controller time to run [s]; None runs until ``stop_event`` is set.
        stop_event: Set it (e.g. from a signal handler) to stop within ~20 ms.
        on_ready: Called with the bound endpoint once datagrams are being received.
        on_status: Called every ``status_period`` wall seconds with a snapshot.
        status_period: [s] between ``on_status`` calls.
        queue: Use this queue and do not open a UDP receiver (tests, in-memory input).
        sink: Send commands here instead of to ``config.send``.

    Returns:
        The summary (final status, latencies, step times).

    Raises:
        ConfigError: Bad configuration, or the listen address cannot be bound.
    """
    config.validate()
    if duration is not None and (not math.isfinite(duration) or duration <= 0):
        raise ConfigError(f"duration must be > 0 [s], got {duration}")
    stop_event = stop_event or threading.Event()
    own_queue = queue is None
    policy = config.receive_policy() if own_queue else None
    queue = queue if queue is not None else DatagramQueue()
    udp_sender = None
    if sink is None and config.send:
        udp_sender = UdpSender(parse_endpoint(config.send))
        sink = udp_sender
    receiver = None
    try:
        handles = build_streaming_diagram(config=config, queue=queue, sink=sink,
                                          meshcat=meshcat)
        simulator = Simulator(handles.diagram)
        context = simulator.get_mutable_context()
        if handles.servo_robot is not None:
            plant = handles.servo_robot.plant
            plant.SetPositions(plant.GetMyMutableContextFromRoot(context),
                               handles.servo_robot.q_neutral)
        simulator.set_target_realtime_rate(config.realtime_rate)
        if own_queue:
            receiver = UdpReceiver(parse_endpoint(config.listen, allow_port_zero=True), queue,
                                   policy=policy)
            receiver.start()
            bound = receiver.bound
        else:
            bound = Endpoint("in-memory", 0)
        if own_queue:
            queue.drain()  # nothing received before the controller runs counts
        simulator.Initialize()
        start = wall_clock()
        probe = _StatusProbe(handles, simulator, queue, start, policy)
        if on_ready is not None:
            on_ready(bound)
        chunk = 0.02  # [s] of controller time between checks of the stop event
        next_status = start + status_period
        interrupted = False
        with frozen_heap():  # no full scans of the setup's objects in the live loop
            while True:
                if stop_event.is_set():
                    interrupted = True
                    break
                t = context.get_time()
                if duration is not None and t >= duration - 1e-9:
                    break
                target = t + chunk if duration is None else min(duration, t + chunk)
                simulator.AdvanceTo(target)
                if on_status is not None and wall_clock() >= next_status:
                    next_status = wall_clock() + status_period
                    on_status(probe.read())
        status = probe.read()
        return StreamSummary(status=status, latencies_s=handles.sender.log.latencies(),
                             step_times_s=handles.sender.log.step_times(), listen=bound,
                             interrupted=interrupted)
    finally:
        if receiver is not None:
            receiver.stop()
        if udp_sender is not None:
            udp_sender.close()

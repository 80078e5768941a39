"""A Drake sink that sends one joint-command datagram per controller step."""

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, LeafSystem

from cclik_drake.exceptions import ConfigError
from cclik_drake.online.online_reference import MODES, STATS_FIELDS
from cclik_drake.online.protocol import CommandMessage, encode_command
from cclik_drake.online.transport import DatagramSink, wall_clock

__all__ = ["CommandLog", "CommandSender", "CommandSenderConfig"]

_T_FRAME = STATS_FIELDS.index("t_frame")
_ARRIVAL = STATS_FIELDS.index("arrival_time")
_MODE = STATS_FIELDS.index("mode")


@dataclass
class CommandSenderConfig:
    """Parameters of :class:`CommandSender` (YAML-loadable)."""

    # Include joint_names in the first datagram and then every names_every-th [-]
    # (1: in every datagram).
    names_every: int = 200
    # Delay of each send after the controller update it reports [s]; must be shorter
    # than the controller period (Drake publishes see the state *before* updates at the
    # same time, so a send at the update time would report the previous step).
    publish_lag: float = 0.001
    # Number of recent arrival-to-send latencies kept for statistics [-].
    latency_history: int = 100_000

    def validate(self, period: float) -> None:
        """Raise ConfigError on invalid values for a controller of ``period`` [s]."""
        if int(self.names_every) != self.names_every or self.names_every < 1:
            raise ConfigError(f"names_every must be a positive integer, got {self.names_every}")
        if not 0.0 < self.publish_lag < period:
            raise ConfigError(f"publish_lag must be in (0, {period}) s, got {self.publish_lag}")
        if self.latency_history < 1:
            raise ConfigError("latency_history must be >= 1")


class CommandLog:
    """What a :class:`CommandSender` sent: counts and latencies (thread-safe reads).

    Attributes:
        sent: Datagrams handed to the sink.
        reflected_frames: Distinct pose frames reflected in a command.
        last_min_distance: ``min_distance`` of the last command [m] (``nan`` if unknown).
        lowest_min_distance: Smallest ``min_distance`` sent so far [m].
        last_mode: ``mode`` of the last command.
    """

    def __init__(self, history: int) -> None:
        self._lock = threading.Lock()
        self._latencies: deque[float] = deque(maxlen=int(history))
        self._step_times: deque[float] = deque(maxlen=int(history))
        self._last_t_frame = math.nan
        self.sent = 0
        self.reflected_frames = 0
        self.last_min_distance = math.nan
        self.lowest_min_distance = math.inf
        self.last_mode = MODES[0]

    def record(self, t_frame: float, arrival: float, sent_at: float,
               min_distance: float | None, mode: str, step_time: float) -> None:
        """Account for one sent command (called by :class:`CommandSender`)."""
        with self._lock:
            self.sent += 1
            if math.isfinite(step_time) and step_time > 0:
                self._step_times.append(step_time)
            if math.isfinite(t_frame) and t_frame != self._last_t_frame:
                self._last_t_frame = t_frame
                self.reflected_frames += 1
                if math.isfinite(arrival):
                    self._latencies.append(sent_at - arrival)
            self.last_min_distance = math.nan if min_distance is None else min_distance
            if min_distance is not None:
                self.lowest_min_distance = min(self.lowest_min_distance, min_distance)
            self.last_mode = mode

    def latencies(self) -> np.ndarray:
        """Arrival-to-send latency of every reflected frame [s], oldest first.

        The time from a pose datagram's arrival (receiver thread) to the send of the
        first command that reflects it.
        """
        with self._lock:
            return np.array(self._latencies, dtype=float)

    def step_times(self) -> np.ndarray:
        """Wall time of the controller update behind each command [s], oldest first."""
        with self._lock:
            return np.array(self._step_times, dtype=float)


class CommandSender(LeafSystem):
    """Sends a :class:`~cclik_drake.online.protocol.CommandMessage` every controller step.

    A periodic publish ``publish_lag`` after each controller update reads the commanded
    joints, the controller's pair distances and the reference source's stats (whose
    ``t_frame`` is then exactly the frame the controller used, provided the source
    updates at least ``publish_lag`` before the controller's next step), encodes the
    datagram and hands it to the sink. Publishing has no effect on the context; what was
    sent is recorded in :attr:`log`.

    .. pydrake_system::

        name: CommandSender
        input_ports:
        - commanded_position
        - commanded_velocity
        - pair_distance
        - reference_stats
        - controller_counters

    ``commanded_position`` / ``commanded_velocity`` (n) from ``ConstrainedClik``;
    ``pair_distance`` (np) its checked-pair distances [m] (their minimum is sent);
    ``reference_stats`` the ``stats`` output of ``LiveReferenceSource``;
    ``controller_counters`` (4) the ``counters`` of ``ConstrainedClik`` (its step time is
    logged; may stay unconnected).

    Args:
        joint_names: Names of the n joints, in ``q`` order.
        num_pairs: np, the size of ``pair_distance``.
        period: Controller period [s]; one datagram per period.
        sink: Where datagrams go (e.g. :class:`~cclik_drake.online.transport.UdpSender`);
            None only records.
        config: Parameters.
    """

    def __init__(self, *, joint_names, num_pairs: int, period: float,
                 sink: DatagramSink | None, config: CommandSenderConfig | None = None) -> None:
        super().__init__()
        self._config = config or CommandSenderConfig()
        if not np.isfinite(period) or period <= 0:
            raise ConfigError(f"command period must be > 0 [s], got {period}")
        self._config.validate(period)
        self._joint_names = tuple(joint_names)
        n = len(self._joint_names)
        self._period = float(period)
        self._sink = sink
        self._log = CommandLog(self._config.latency_history)
        self.DeclareVectorInputPort("commanded_position", n)
        self.DeclareVectorInputPort("commanded_velocity", n)
        self.DeclareVectorInputPort("pair_distance", int(num_pairs))
        self.DeclareVectorInputPort("reference_stats", len(STATS_FIELDS))
        self.DeclareVectorInputPort("controller_counters", 4)
        self.DeclarePeriodicPublishEvent(self._period, self._config.publish_lag, self._publish)

    @property
    def log(self) -> CommandLog:
        """Counts and latencies of what was sent."""
        return self._log

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names in ``q`` order."""
        return self._joint_names

    def make_message(self, context: Context) -> CommandMessage:
        """The command for the current inputs (what the publish sends)."""
        t = context.get_time()
        seq = max(0, round((t - self._config.publish_lag) / self._period))
        q = self.get_input_port(0).Eval(context)
        qdot = self.get_input_port(1).Eval(context)
        distance = np.asarray(self.get_input_port(2).Eval(context), dtype=float)
        stats = self.get_input_port(3).Eval(context)
        finite = distance[np.isfinite(distance)]
        t_frame = float(stats[_T_FRAME])
        names = self._joint_names if seq % int(self._config.names_every) == 0 else None
        return CommandMessage(
            seq=int(seq), t=float(t), t_frame=t_frame if math.isfinite(t_frame) else None,
            q=q.tolist(), qdot=qdot.tolist(),
            min_distance=float(finite.min()) if finite.size else None,
            joint_names=names, mode=MODES[int(stats[_MODE])])

    def _publish(self, context: Context) -> None:
        message = self.make_message(context)
        if self._sink is not None:
            self._sink.send(encode_command(message))
        sent_at = wall_clock()
        stats = self.get_input_port(3).Eval(context)
        counters = self.get_input_port(4)
        step_time = (float(counters.Eval(context)[3]) if counters.HasValue(context)
                     else math.nan)
        self._log.record(math.nan if message.t_frame is None else message.t_frame,
                         float(stats[_ARRIVAL]), sent_at, message.min_distance,
                         message.mode or MODES[0], step_time)

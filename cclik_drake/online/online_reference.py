"""Causal task-space references from a live pose stream (the online twin of motion/reference.py).

The offline pipeline (:func:`cclik_drake.motion.reference.make_reference_trajectory`)
sees the whole clip: zero-phase filtering, a trunk scale from the median over all
frames, a C2 spline. Online, only the past is known, so :class:`OnlineReference` does,
once per controller step at controller time ``now``:

1. **Frames.** Parse every datagram received since the last step and classify it by its
   sender timestamp ``t`` and counter ``seq`` (rules below). The latest accepted frame,
   mapped to the eight descriptors (:data:`~cclik_drake.motion.descriptors.DESCRIPTORS`)
   with a built-in joint map and converted to metres / z up, becomes the filter input
   ``u``, held until the next accepted frame (zero-order hold at the controller rate).
   A frame taken at the update at ``τ_k`` drives the filter over ``(τ_{k−1}, τ_k]``
   already (it arrived during that interval): the output at ``τ_k`` reflects it, at
   the price of acting up to one period early.
2. **Filter.** Per coordinate, a continuous 2nd-order low-pass
   ``ẍ = ω² (u − x) − 2 ζ ω ẋ`` (``ω = 2π cutoff_hz``; ``ζ = 1/√2`` is the 2nd-order
   Butterworth, ``ζ = 1`` critically damped) is advanced over the *real* elapsed
   controller time with its exact zero-order-hold discretisation, so a dropped frame
   or an irregular rate simply means a longer hold. The state derivative ``ẋ`` is the
   velocity: no differencing of noisy samples. At DC the filter delays by
   ``2 ζ / ω`` (37.5 ms at 6 Hz, Butterworth); the hold adds about half a frame period.
3. **Scale.** The same per-segment scaling as offline
   (:func:`~cclik_drake.motion.scaling.scale_to_robot`, applied to the current filtered
   frame) with its free parameters fixed from the **first** accepted frame: the heading
   rotation (:func:`~cclik_drake.motion.scaling.heading_alignment`), the trunk scale
   (that frame's waist-neck length instead of the clip median,
   :func:`~cclik_drake.motion.scaling.trunk_scale`) and the waist anchor. The reference
   velocity is the scaling's directional derivative along ``ẋ`` (central difference).

Frame rules (counted in :class:`FrameCounters`):

* malformed (see :mod:`cclik_drake.online.protocol`): ignored;
* ``seq`` or ``t`` equal to the last accepted frame's: **duplicate**, ignored;
* ``t`` older than the last accepted frame's: **late** (or reordered), dropped;
* ``t`` more than ``max_time_jump`` after the last accepted frame while frames are
  flowing: **rejected** as implausible (a restarted sender is picked up after the
  silence timeout instead, see below);
* a frame lacking some of the joint map's joints: accepted, those descriptors **hold**
  their last value (**missing_joint**); before the first complete frame, **rejected**;
* a gap in ``seq`` between accepted frames adds to **lost**.

Silence and resumption (``mode``):

* ``waiting``: no frame yet; the reference is the robot's neutral descriptor pose.
* ``tracking``: the live reference. During silence the filter keeps running on the
  held last frame, i.e. the reference settles on the last pose (velocity -> 0).
* ``resting``: after ``silence_timeout`` without an accepted frame, the reference
  velocity ramps to 0 over ``rest_ramp_time`` (smooth quintic ramp; position
  integrates it) and, with ``rest_to_neutral``, blends to the neutral pose over
  ``neutral_blend_time``. Ordering resets: the next frame is accepted whatever its
  ``t`` (a restarted sender).
* ``resuming``: a frame arrived while waiting or resting: the filter restarts *at that
  frame* (no transient from stale state) and the output blends from the rest trajectory
  into the live one over ``resume_blend_time`` (quintic weight, velocity consistent),
  then ``tracking``. The calibration (heading, trunk scale, waist anchor) is kept.

Everything here is plain numpy; the update is a pure function of the state, the
datagrams and ``now`` (only the ``queue_latency_s`` statistic reads the wall clock
passed in).
"""

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.motion.joint_map import BUILTIN_JOINT_MAPS, JointMap
from cclik_drake.motion.scaling import (
    RobotDimensions,
    heading_alignment,
    scale_to_robot,
    trunk_scale,
)
from cclik_drake.online.protocol import MalformedDatagramError, PoseFrame, parse_pose
from cclik_drake.online.transport import ReceivedDatagram

__all__ = [
    "MODES",
    "STATS_FIELDS",
    "FrameCounters",
    "OnlineReference",
    "OnlineReferenceConfig",
    "OnlineReferenceState",
    "filter_transition",
    "stats_dict",
]

_log = logging.getLogger(__name__)

MODES: tuple[str, ...] = ("waiting", "tracking", "resuming", "resting")
"""Reference states, see the module docstring; ``stats`` reports the index."""

_WAIST = DESCRIPTORS.index("waist")
_NECK = DESCRIPTORS.index("neck")
_MIN_TRUNK = 1e-3  # [m] a frame whose waist-neck distance is below this cannot be scaled
_VELOCITY_STEP = 1e-4  # [s] step of the central difference along the filter velocity


@dataclass
class OnlineReferenceConfig:
    """Parameters of :class:`OnlineReference` (YAML-loadable)."""

    # Cut-off of the causal 2nd-order low-pass filter [Hz] (offline default: 6 Hz).
    cutoff_hz: float = 6.0
    # Damping ratio of the filter [-]: 0.7071 is the 2nd-order Butterworth, 1.0 is
    # critically damped (no overshoot, -6 dB at the cut-off).
    damping_ratio: float = 0.7071067811865476
    # Joint map: a built-in rig name (cc, cmu, deepmimic, asf, synthetic) or "auto"
    # (the datagram's rig hint, else the first built-in map whose joints it all has).
    joint_map: str = "auto"
    # Rotate the performer about z so its facing in the first frame is the robot's.
    align_heading: bool = True
    # Silence (no accepted frame) after which the robot is brought to rest [s].
    silence_timeout: float = 0.5
    # Time over which the reference velocity ramps to zero at rest [s].
    rest_ramp_time: float = 0.3
    # At rest, also blend the reference to the robot's neutral pose.
    rest_to_neutral: bool = False
    # Duration of that blend to the neutral pose [s].
    neutral_blend_time: float = 2.0
    # Blend from the rest (or start-up) reference into the live stream [s].
    resume_blend_time: float = 1.0
    # Largest plausible forward jump of the sender timestamp between frames while
    # streaming [s]; must exceed silence_timeout.
    max_time_jump: float = 5.0

    def validate(self) -> None:
        """Raise ConfigError on invalid values."""
        def positive(name: str, allow_zero: bool = False) -> None:
            value = getattr(self, name)
            ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
            if not ok:
                bound = ">= 0" if allow_zero else "> 0"
                raise ConfigError(f"online reference {name} must be {bound}, got {value}")

        positive("cutoff_hz")
        positive("damping_ratio")
        positive("silence_timeout")
        positive("rest_ramp_time", allow_zero=True)
        positive("neutral_blend_time", allow_zero=True)
        positive("resume_blend_time", allow_zero=True)
        positive("max_time_jump")
        if self.max_time_jump <= self.silence_timeout:
            raise ConfigError(f"max_time_jump ({self.max_time_jump} s) must exceed "
                              f"silence_timeout ({self.silence_timeout} s)")
        if self.joint_map != "auto" and self.joint_map not in BUILTIN_JOINT_MAPS:
            raise ConfigError(f"joint_map must be 'auto' or one of "
                              f"{sorted(BUILTIN_JOINT_MAPS)}, got {self.joint_map!r}")


@dataclass
class FrameCounters:
    """What happened to the received datagrams (cumulative counts)."""

    received: int = 0
    accepted: int = 0
    late: int = 0
    duplicate: int = 0
    malformed: int = 0
    missing_joint: int = 0
    rejected: int = 0
    lost: int = 0
    resumes: int = 0


@dataclass(eq=False)
class _Calibration:
    """Scaling parameters fixed from the first accepted frame."""

    joint_map: JointMap
    rotation: np.ndarray  # (3, 3) heading alignment about z
    scale: float  # trunk-length ratio s [-]
    waist_origin: np.ndarray  # (3,) rotated human waist at the first frame [m]


@dataclass(eq=False)
class _Rest:
    """The rest trajectory: velocity ramp from (position, velocity) at start_time."""

    start_time: float
    position: np.ndarray  # (8, 3) [m]
    velocity: np.ndarray  # (8, 3) [m/s]
    to_neutral: bool


@dataclass(eq=False)
class OnlineReferenceState:
    """Everything :class:`OnlineReference` carries between steps (copy with :meth:`copy`).

    Attributes:
        mode: One of :data:`MODES`.
        time: Controller time of the last update [s], None before the first.
        position: (8, 3) descriptor references at ``time`` [m], DESCRIPTORS order.
        velocity: (8, 3) their velocities [m/s].
        counters: Frame statistics.
        last_t: Sender time of the last accepted frame [s] (``nan`` before any).
        last_seq: Its ``seq`` (-1 before any).
        last_arrival: Its arrival time on the receiver's wall clock [s] (``nan``).
        last_accept_time: Controller time at which it was accepted [s] (``nan``).
        queue_latency_s: Wall time it waited in the queue [s] (``nan``).
    """

    mode: str
    time: float | None
    position: np.ndarray
    velocity: np.ndarray
    rest: _Rest
    counters: FrameCounters = field(default_factory=FrameCounters)
    calibration: _Calibration | None = None
    target: np.ndarray | None = None  # (8, 3) latest accepted human frame [m], z up
    x: np.ndarray | None = None  # (8, 3) filter state: filtered human positions [m]
    v: np.ndarray | None = None  # (8, 3) its derivative [m/s]
    blend_start: float = math.nan
    last_t: float = math.nan
    last_seq: int = -1
    last_arrival: float = math.nan
    last_accept_time: float = math.nan
    queue_latency_s: float = math.nan

    def copy(self) -> "OnlineReferenceState":
        """An independent copy (arrays copied; the calibration is immutable, shared)."""
        def arr(a):
            return None if a is None else a.copy()

        return OnlineReferenceState(
            mode=self.mode, time=self.time, position=self.position.copy(),
            velocity=self.velocity.copy(),
            rest=_Rest(self.rest.start_time, self.rest.position.copy(),
                       self.rest.velocity.copy(), self.rest.to_neutral),
            counters=FrameCounters(**{f.name: getattr(self.counters, f.name)
                                      for f in fields(FrameCounters)}),
            calibration=self.calibration, target=arr(self.target), x=arr(self.x),
            v=arr(self.v), blend_start=self.blend_start, last_t=self.last_t,
            last_seq=self.last_seq, last_arrival=self.last_arrival,
            last_accept_time=self.last_accept_time, queue_latency_s=self.queue_latency_s)

    def __deepcopy__(self, memo) -> "OnlineReferenceState":
        return self.copy()


STATS_FIELDS: tuple[str, ...] = (
    "received", "accepted", "late", "duplicate", "malformed", "missing_joint", "rejected",
    "lost", "resumes", "mode", "t_frame", "seq", "arrival_time", "queue_latency_s",
    "accept_time",
)
"""Entries of :meth:`OnlineReference.stats_vector`: the counters, the mode index into
:data:`MODES`, then for the last accepted frame its sender time ``t_frame`` [s], ``seq``,
``arrival_time`` (receiver wall clock) [s], ``queue_latency_s`` (arrival to the update
that took it) [s] and ``accept_time`` (controller time) [s]; ``nan``/-1 before any."""


def stats_dict(stats: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Name the entries of a stats vector (see :data:`STATS_FIELDS`)."""
    values = np.asarray(stats, dtype=float).reshape(-1)
    if values.size != len(STATS_FIELDS):
        raise ConfigError(f"stats vector must have {len(STATS_FIELDS)} entries, got "
                          f"{values.size}")
    return dict(zip(STATS_FIELDS, values.tolist(), strict=True))


def filter_transition(omega: float, zeta: float, dt: float) -> np.ndarray:
    """(2, 2) exact transition of ``[x − u, ẋ]`` of ``ẍ = ω²(u − x) − 2ζωẋ`` over ``dt``.

    ``expm(A dt)`` with ``A = [[0, 1], [−ω², −2ζω]]`` in closed form:
    ``e^{−ζω dt} [[C + ζω S, S], [−ω² S, C − ζω S]]`` with ``C = cosh(q dt)``,
    ``S = sinh(q dt)/q``, ``q² = ω²(ζ² − 1)`` (trigonometric when ``q² < 0``).

    Args:
        omega: Natural frequency ω [rad/s], > 0.
        zeta: Damping ratio ζ [-], > 0.
        dt: Time step [s], >= 0.
    """
    q2 = omega * omega * (zeta * zeta - 1.0)
    x = q2 * dt * dt
    if abs(x) < 1e-8:  # (near-)critical damping: series of cosh and sinh/q
        C = 1.0 + 0.5 * x
        S = dt * (1.0 + x / 6.0)
    elif q2 > 0:
        q = math.sqrt(q2)
        C, S = math.cosh(q * dt), math.sinh(q * dt) / q
    else:
        p = math.sqrt(-q2)
        C, S = math.cos(p * dt), math.sin(p * dt) / p
    a = zeta * omega
    decay = math.exp(-a * dt)
    return decay * np.array([[C + a * S, S], [-omega * omega * S, C - a * S]])


def _smoothstep(s: float) -> tuple[float, float, float]:
    """Quintic ``σ(s)``, ``σ'(s)`` and ``∫₀ˢ σ`` for s clipped to [0, 1] (C2 at the ends)."""
    s = min(max(s, 0.0), 1.0)
    sigma = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    dsigma = 30.0 * s * s * (1.0 - s) ** 2
    integral = s ** 4 * (2.5 - 3.0 * s + s * s)
    return sigma, dsigma, integral


class OnlineReference:
    """The online reference pipeline (see the module docstring).

    Args:
        robot: The robot's neutral descriptor positions (the scaling anchor and the rest /
            start-up pose).
        task_names: Descriptors of :meth:`task_output`, in stacking order.
        config: Parameters.

    Raises:
        ConfigError: Invalid configuration or task names.
    """

    def __init__(self, robot: RobotDimensions, *, task_names: Sequence[str] = DESCRIPTORS,
                 config: OnlineReferenceConfig | None = None) -> None:
        self._config = config or OnlineReferenceConfig()
        self._config.validate()
        names = tuple(task_names)
        unknown = [n for n in names if n not in DESCRIPTORS]
        if not names or unknown or len(set(names)) != len(names):
            raise ConfigError(f"task_names must be distinct names from {DESCRIPTORS}; "
                              f"got {names}")
        self._robot = robot
        self._task_names = names
        self._task_index = np.array([DESCRIPTORS.index(n) for n in names])
        self._neutral = np.array([robot.neutral_positions[d] for d in DESCRIPTORS])
        self._omega = 2.0 * math.pi * self._config.cutoff_hz
        self._fixed_map = (None if self._config.joint_map == "auto"
                           else BUILTIN_JOINT_MAPS[self._config.joint_map])
        self._warned_unmappable = False

    # -- accessors -------------------------------------------------------------------
    @property
    def config(self) -> OnlineReferenceConfig:
        """The parameters (do not mutate)."""
        return self._config

    @property
    def task_names(self) -> tuple[str, ...]:
        """Descriptors of :meth:`task_output`, in order."""
        return self._task_names

    @property
    def neutral_positions(self) -> np.ndarray:
        """(8, 3) the robot's neutral descriptor positions [m], DESCRIPTORS order."""
        return self._neutral.copy()

    @property
    def filter_delay(self) -> float:
        """Low-frequency delay of the filter, ``2ζ/ω`` [s]."""
        return 2.0 * self._config.damping_ratio / self._omega

    def initial_state(self) -> OnlineReferenceState:
        """The ``waiting`` state: neutral pose, zero velocity, no calibration."""
        rest = _Rest(0.0, self._neutral.copy(), np.zeros_like(self._neutral), False)
        return OnlineReferenceState(mode="waiting", time=None, position=self._neutral.copy(),
                                    velocity=np.zeros_like(self._neutral), rest=rest)

    # -- the step --------------------------------------------------------------------
    def update(self, state: OnlineReferenceState, datagrams: Iterable[ReceivedDatagram],
               now: float, *, wall_now: float | None = None) -> OnlineReferenceState:
        """Advance to controller time ``now`` after receiving ``datagrams``.

        Args:
            state: The state at the previous update (not modified).
            datagrams: Everything received since, oldest first.
            now: Controller time [s], not before ``state.time``.
            wall_now: Wall-clock time of this update (only for ``queue_latency_s``).

        Returns:
            The new state; its ``position``/``velocity`` are the references at ``now``.
        """
        s = state.copy()
        cfg = self._config
        dt = 0.0 if s.time is None else max(0.0, float(now) - s.time)
        accepted = self._take_frames(s, datagrams, now, wall_now)
        if accepted and (s.mode in ("waiting", "resting")):
            # (Re)start the filter at the new frame and blend in from the rest trajectory.
            s.x, s.v = s.target.copy(), np.zeros_like(s.target)
            s.blend_start = float(now)
            s.mode = "resuming"
            s.counters.resumes += 1
        if s.x is not None and s.mode in ("tracking", "resuming") and dt > 0:
            Phi = filter_transition(self._omega, cfg.damping_ratio, dt)
            e = s.x - s.target
            e_next = Phi[0, 0] * e + Phi[0, 1] * s.v
            s.v = Phi[1, 0] * e + Phi[1, 1] * s.v
            s.x = s.target + e_next
        if s.mode in ("tracking", "resuming") and now - s.last_accept_time > cfg.silence_timeout:
            p, v = self._output_at(s, now)
            s.rest = _Rest(float(now), p, v, cfg.rest_to_neutral)
            s.mode = "resting"
            _log.info("no pose for %.2f s at t=%.3f: bringing the reference to rest",
                      now - s.last_accept_time, now)
        if s.mode == "resuming" and now - s.blend_start >= cfg.resume_blend_time:
            s.mode = "tracking"
        s.position, s.velocity = self._output_at(s, now)
        s.time = float(now)
        return s

    def task_output(self, state: OnlineReferenceState) -> tuple[np.ndarray, np.ndarray]:
        """((3 nt,) positions [m], (3 nt,) velocities [m/s]) of the task descriptors."""
        return (state.position[self._task_index].reshape(-1),
                state.velocity[self._task_index].reshape(-1))

    def stats_vector(self, state: OnlineReferenceState) -> np.ndarray:
        """The statistics of ``state`` as a vector (entries: :data:`STATS_FIELDS`)."""
        c = state.counters
        counts = [getattr(c, f.name) for f in fields(FrameCounters)]
        return np.array(counts + [MODES.index(state.mode), state.last_t, state.last_seq,
                                  state.last_arrival, state.queue_latency_s,
                                  state.last_accept_time], dtype=float)

    # -- frames ----------------------------------------------------------------------
    def _take_frames(self, s: OnlineReferenceState, datagrams: Iterable[ReceivedDatagram],
                     now: float, wall_now: float | None) -> bool:
        """Classify the datagrams, updating ``s``; True if any frame was accepted."""
        c = s.counters
        # In rest the ordering is reset: the next frame starts a new stream.
        relaxed = s.mode in ("waiting", "resting")
        accepted = False
        for item in datagrams:
            c.received += 1
            payload = item.payload
            try:
                frame = payload if isinstance(payload, PoseFrame) else parse_pose(payload)
            except MalformedDatagramError as error:
                c.malformed += 1
                _log.debug("ignored %s", error)
                continue
            if s.last_seq >= 0:
                if frame.seq == s.last_seq or frame.t == s.last_t:
                    c.duplicate += 1
                    continue
                if not relaxed and frame.t < s.last_t:
                    c.late += 1
                    continue
                if not relaxed and frame.t - s.last_t > self._config.max_time_jump:
                    c.rejected += 1
                    _log.debug("rejected frame seq %d: t jumps %.3f s ahead", frame.seq,
                               frame.t - s.last_t)
                    continue
            human, missing = self._descriptor_frame(s, frame)
            if human is None:
                c.rejected += 1
                continue
            if np.linalg.norm(human[_NECK] - human[_WAIST]) < _MIN_TRUNK:
                c.rejected += 1
                continue
            if missing:
                c.missing_joint += 1
            if s.last_seq >= 0 and not relaxed and frame.seq > s.last_seq + 1:
                c.lost += frame.seq - s.last_seq - 1
            if s.calibration is None:
                s.calibration = self._calibrate(human, self._resolve_map(frame))
            s.target = human
            s.last_t, s.last_seq = frame.t, frame.seq
            s.last_arrival = float(item.arrival_time)
            s.last_accept_time = float(now)
            s.queue_latency_s = (math.nan if wall_now is None
                                 else float(wall_now) - float(item.arrival_time))
            c.accepted += 1
            accepted = True
            relaxed = False
        return accepted

    def _resolve_map(self, frame: PoseFrame) -> JointMap | None:
        """The joint map for a stream whose first frame is ``frame`` (None: no fit)."""
        if self._fixed_map is not None:
            return self._fixed_map
        names = set(frame.joints)
        candidates = []
        if frame.rig in BUILTIN_JOINT_MAPS:
            candidates.append(BUILTIN_JOINT_MAPS[frame.rig])
        candidates += [m for m in BUILTIN_JOINT_MAPS.values() if m not in candidates]
        for joint_map in candidates:
            if set(joint_map.joints.values()) <= names:
                return joint_map
        return None

    def _descriptor_frame(self, s: OnlineReferenceState, frame: PoseFrame
                          ) -> tuple[np.ndarray | None, bool]:
        """((8, 3) human descriptor positions [m, z up] or None, whether any were held)."""
        joint_map = (s.calibration.joint_map if s.calibration is not None
                     else self._resolve_map(frame))
        if joint_map is None:
            if not self._warned_unmappable:
                _log.warning("pose datagram joints %s fit no built-in joint map (%s); "
                             "frames are rejected", sorted(frame.joints)[:8],
                             ", ".join(BUILTIN_JOINT_MAPS))
                self._warned_unmappable = True
            return None, False
        positions = frame.positions_m_z_up()
        human = np.empty((len(DESCRIPTORS), 3))
        missing = False
        for i, descriptor in enumerate(DESCRIPTORS):
            p = positions.get(joint_map.joints[descriptor])
            if p is None:
                if s.target is None:
                    return None, False  # nothing to hold yet
                p = s.target[i]
                missing = True
            human[i] = p
        return human, missing

    def _calibrate(self, human: np.ndarray, joint_map: JointMap) -> _Calibration:
        rows = human[None]
        rotation = (heading_alignment(rows, self._robot) if self._config.align_heading
                    else np.eye(3))
        rotated = rows @ rotation.T
        scale = trunk_scale(rotated, self._robot)
        _log.info("online calibration: joint map %s, trunk scale %.3f", joint_map.rig, scale)
        return _Calibration(joint_map=joint_map, rotation=rotation, scale=scale,
                            waist_origin=rotated[0, _WAIST].copy())

    # -- outputs ---------------------------------------------------------------------
    def _live(self, s: OnlineReferenceState) -> tuple[np.ndarray, np.ndarray]:
        """Scaled filter state: ((8, 3) positions [m], (8, 3) velocities [m/s])."""
        cal = s.calibration
        h = _VELOCITY_STEP
        rows = np.stack([s.x, s.x + h * s.v, s.x - h * s.v]) @ cal.rotation.T
        chain = scale_to_robot(rows, self._robot, align_heading=False)
        # scale_to_robot anchors its waist at its own first row with its own trunk
        # scale; keep its chain (segment directions) and place the waist like offline.
        waist = (self._robot.neutral_positions["waist"]
                 + cal.scale * (rows[:, _WAIST] - cal.waist_origin))
        out = waist[:, None, :] + (chain - chain[:, _WAIST:_WAIST + 1])
        return out[0], (out[1] - out[2]) / (2.0 * h)

    def _rest_at(self, rest: _Rest, now: float) -> tuple[np.ndarray, np.ndarray]:
        """The rest trajectory at ``now``: ramped-out velocity, optional neutral blend."""
        elapsed = max(0.0, now - rest.start_time)
        T = self._config.rest_ramp_time
        if T > 0:
            sigma, _, integral = _smoothstep(elapsed / T)
            travelled = T * (min(elapsed / T, 1.0) - integral)  # ∫ (1 − σ) dt
            p = rest.position + rest.velocity * travelled
            v = rest.velocity * (1.0 - sigma)
        else:
            p, v = rest.position.copy(), np.zeros_like(rest.velocity)
        if rest.to_neutral:
            Tn = self._config.neutral_blend_time
            if Tn > 0:
                w, dw, _ = _smoothstep(elapsed / Tn)
                dw /= Tn
            else:
                w, dw = 1.0, 0.0
            v = (1.0 - w) * v + dw * (self._neutral - p)
            p = (1.0 - w) * p + w * self._neutral
        return p, v

    def _output_at(self, s: OnlineReferenceState, now: float) -> tuple[np.ndarray, np.ndarray]:
        if s.mode in ("waiting", "resting"):
            return self._rest_at(s.rest, now)
        p_live, v_live = self._live(s)
        if s.mode == "tracking":
            return p_live, v_live
        T = self._config.resume_blend_time
        if T <= 0:
            return p_live, v_live
        w, dw, _ = _smoothstep((now - s.blend_start) / T)
        dw /= T
        p_rest, v_rest = self._rest_at(s.rest, now)
        return ((1.0 - w) * p_rest + w * p_live,
                (1.0 - w) * v_rest + w * v_live + dw * (p_live - p_rest))

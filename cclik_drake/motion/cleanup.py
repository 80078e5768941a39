"""Motion no human performs: a leading bind pose, jumps in the middle of a clip.

Some exports begin with a bind pose at the origin while the motion starts on the next
frame, metres away; some clips teleport mid-way (a cut, a re-calibrated root). The
zero-phase low-pass filter turns such a step into a swoop that starts *before* it, and
the robot chases it. This module finds those frames and repairs the descriptor motion
before it is filtered (the mechanism and its numbers: ``docs/motion_cleanup.md``).

A **jump** is a frame-to-frame transition beyond human speed, in the human descriptor
positions (the waist is the root):

- the root moves faster than :data:`MAX_ROOT_SPEED` (15 m/s; the fastest human sprint
  peaks at 12.4 m/s), or
- a descriptor segment (waist-neck, neck-shoulders, upper arms, forearms) turns faster
  than :data:`MAX_SEGMENT_ANGULAR_SPEED` (50 rad/s; the fastest limb motions measured,
  the elbow extension of a baseball pitch, reach about 45 rad/s).

Frames before the first jump are **leading frames** and are dropped when they last less
than one period of the low-pass cutoff (1/6 s at the default 6 Hz): too short to hold any
motion the filter keeps, so they can only be a pose the clip does not move through (a bind
pose, a glitch). Longer lead-ins are kept and repaired like any other jump.

A **mid-clip jump** at frame ``k`` is repaired in two parts, then the clip is filtered as a
whole (no step is left for the filter to smear):

- re-base: every frame from ``k`` on is translated by the root's excess displacement (the
  jump minus the root's velocity across it, estimated from the neighbouring frames), so
  the root continues where it was, with its speed;
- blend: the pose relative to the root (every descriptor minus the waist) is offset at
  ``k`` to equal frame ``k - 1``'s, and the offset fades out with a smoothstep over
  :func:`blend_time`, so the robot turns into the new pose at a human speed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS

__all__ = [
    "MAX_ROOT_SPEED",
    "MAX_SEGMENT_ANGULAR_SPEED",
    "MIN_BLEND_TIME",
    "Jump",
    "MotionCleanup",
    "blend_time",
    "clean_descriptor_motion",
    "cleanup_notices",
    "find_jumps",
]

MAX_ROOT_SPEED = 15.0
"""[m/s] Root (waist) speed no human reaches: the sprint record peaks at 12.4 m/s."""

MAX_SEGMENT_ANGULAR_SPEED = 50.0
"""[rad/s] Direction change of a trunk or arm segment no human reaches: the fastest limb
motions measured (elbow extension in baseball pitching) peak near 45 rad/s."""

MIN_BLEND_TIME = 0.5
"""[s] Shortest fade of a mid-clip pose jump: about a deliberate arm movement."""

_DEGENERATE = 1e-3  # [m] segments shorter than this have no usable direction
_INDEX = {name: i for i, name in enumerate(DESCRIPTORS)}


@dataclass(frozen=True)
class Jump:
    """One transition beyond human speed, between frame ``frame - 1`` and ``frame``.

    Attributes:
        frame: Index of the first frame after the jump, in the frames examined.
        time: Time of that frame [s], on the examined frames' clock (see callers).
        root_distance: How far the root moved across the jump [m].
        rotation: Largest direction change of a segment across the jump [rad].
        segment: That segment, ``"parent-child"``.
    """

    frame: int
    time: float
    root_distance: float
    rotation: float
    segment: str

    def describe(self) -> str:
        """``"t=1.23 s: root 2.50 m, left_elbow-left_wrist 1.57 rad"``."""
        return (f"t={self.time:.3f} s: root {self.root_distance:.2f} m, "
                f"{self.segment} {self.rotation:.2f} rad")


@dataclass(frozen=True)
class MotionCleanup:
    """What :func:`clean_descriptor_motion` did.

    Attributes:
        leading_frames_dropped: Frames removed at the start.
        leading_time_dropped: Their duration, i.e. the clip time of the first kept frame [s].
        jumps: Mid-clip jumps that were re-based and blended (times on the clip's clock).
        dropped_jumps: The jumps that ended the dropped leading frames.
    """

    leading_frames_dropped: int = 0
    leading_time_dropped: float = 0.0
    jumps: tuple[Jump, ...] = field(default_factory=tuple)
    dropped_jumps: tuple[Jump, ...] = field(default_factory=tuple)

    @property
    def changed(self) -> bool:
        """Whether any frame was dropped or repaired."""
        return self.leading_frames_dropped > 0 or bool(self.jumps)

    def to_params(self) -> dict:
        """JSON-ready entries for ``RUN.npz``'s ``params``.

        ``leading_frames_dropped`` (int), ``leading_time_dropped_s`` (the clip time the run
        starts at), ``leading_jump`` (the jump that ended them, or None) and
        ``motion_jumps`` (the repaired mid-clip jumps), each jump as ``{time_s,
        root_distance_m, rotation_rad, segment}``.
        """
        return {
            "leading_frames_dropped": self.leading_frames_dropped,
            "leading_time_dropped_s": self.leading_time_dropped,
            "leading_jump": (_jump_to_dict(self.dropped_jumps[-1]) if self.dropped_jumps
                             else None),
            "motion_jumps": [_jump_to_dict(j) for j in self.jumps],
        }

    @classmethod
    def from_params(cls, params: Mapping) -> MotionCleanup | None:
        """Inverse of :meth:`to_params`.

        ``None`` if ``params`` has no cleanup entries (an older record, or the cleanup was
        off) or they are malformed: they are only reported, never needed.
        """
        if not isinstance(params, Mapping) or "leading_frames_dropped" not in params:
            return None
        try:
            lead = params.get("leading_jump")
            return cls(leading_frames_dropped=int(params["leading_frames_dropped"]),
                       leading_time_dropped=float(params.get("leading_time_dropped_s", 0.0)),
                       jumps=tuple(_jump_from_dict(j) for j in params.get("motion_jumps", [])),
                       dropped_jumps=(_jump_from_dict(lead),) if lead else ())
        except (KeyError, TypeError, ValueError):
            return None

    def notices(self, *, max_jumps: int = 5) -> list[str]:
        """One line for the dropped lead-in and one per repaired jump (at most ``max_jumps``)."""
        lines = []
        if self.leading_frames_dropped:
            cause = (f" (jump at {self.dropped_jumps[-1].describe()})"
                     if self.dropped_jumps else "")
            lines.append(
                f"Dropped {self.leading_frames_dropped} leading frame(s), "
                f"{self.leading_time_dropped:.3f} s, that no human motion connects to the "
                f"rest{cause}; t = 0 is the first kept frame.")
        for jump in self.jumps[:max_jumps]:
            lines.append(f"Mid-clip jump at {jump.describe()}: re-based and blended.")
        if len(self.jumps) > max_jumps:
            lines.append(f"... and {len(self.jumps) - max_jumps} more mid-clip jumps.")
        return lines


def cleanup_notices(params: Mapping) -> list[str]:
    """The cleanup lines for a run's summary, from ``RUN.npz``'s ``params`` (may be none)."""
    cleanup = MotionCleanup.from_params(params)
    return cleanup.notices() if cleanup is not None else []


def _jump_to_dict(jump: Jump) -> dict:
    return {"time_s": jump.time, "root_distance_m": jump.root_distance,
            "rotation_rad": jump.rotation, "segment": jump.segment}


def _jump_from_dict(entry: Mapping) -> Jump:
    return Jump(frame=-1, time=float(entry["time_s"]),
                root_distance=float(entry["root_distance_m"]),
                rotation=float(entry["rotation_rad"]), segment=str(entry["segment"]))


def _check(human: np.ndarray, frame_time: float) -> np.ndarray:
    human = np.asarray(human, dtype=np.float64)
    if human.ndim != 3 or human.shape[1:] != (len(DESCRIPTORS), 3) or human.shape[0] < 1:
        raise ConfigError(f"human positions must be (N, {len(DESCRIPTORS)}, 3) in "
                          f"DESCRIPTORS order, got {human.shape}")
    if not np.all(np.isfinite(human)):
        raise ConfigError("human positions must be finite")
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise ConfigError(f"frame_time must be > 0 [s], got {frame_time}")
    return human


def _segment_rotations(human: np.ndarray) -> np.ndarray:
    """(N - 1, n_segments) angle each segment's direction turns per transition [rad]."""
    out = np.zeros((human.shape[0] - 1, len(SEGMENTS)))
    for s, (parent, child) in enumerate(SEGMENTS):
        v = human[:, _INDEX[child]] - human[:, _INDEX[parent]]  # (N, 3)
        norm = np.linalg.norm(v, axis=1)
        ok = (norm[:-1] > _DEGENERATE) & (norm[1:] > _DEGENERATE)
        a, b = v[:-1], v[1:]
        # atan2(|a x b|, a . b): accurate for small and large angles alike.
        angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))
        out[:, s] = np.where(ok, angle, 0.0)
    return out


def find_jumps(human: np.ndarray, frame_time: float, *,
               max_root_speed: float = MAX_ROOT_SPEED,
               max_angular_speed: float = MAX_SEGMENT_ANGULAR_SPEED,
               time_origin: float = 0.0) -> list[Jump]:
    """Transitions beyond human speed (definitions in the module docstring).

    Args:
        human: (N, 8, 3) human descriptor positions [m], :data:`DESCRIPTORS` order.
        frame_time: Time between frames [s].
        max_root_speed: Root speed above which a transition is a jump [m/s].
        max_angular_speed: Segment angular speed above which it is a jump [rad/s].
        time_origin: Time of frame 0 [s], for :attr:`Jump.time`.

    Returns:
        The jumps, in time order.

    Raises:
        ConfigError: Wrong shape, non-finite values or a bad frame time.
    """
    human = _check(human, frame_time)
    if human.shape[0] < 2:
        return []
    root = np.linalg.norm(np.diff(human[:, _INDEX["waist"]], axis=0), axis=1)  # (N - 1,)
    rotation = _segment_rotations(human)  # (N - 1, n_segments)
    worst = rotation.argmax(axis=1)
    worst_angle = rotation[np.arange(len(worst)), worst]
    bad = (root > max_root_speed * frame_time) | (worst_angle > max_angular_speed * frame_time)
    return [Jump(frame=int(k) + 1, time=time_origin + (int(k) + 1) * frame_time,
                 root_distance=float(root[k]), rotation=float(worst_angle[k]),
                 segment="-".join(SEGMENTS[int(worst[k])]))
            for k in np.flatnonzero(bad)]


def blend_time(rotation: float, max_angular_speed: float = MAX_SEGMENT_ANGULAR_SPEED) -> float:
    """[s] Fade duration of a pose jump turning a segment by ``rotation`` [rad].

    At least :data:`MIN_BLEND_TIME`, and long enough that the smoothstep's peak rate,
    1.5 rotation / duration, stays below a tenth of the human limit (so the repaired motion
    is never itself a jump).
    """
    return max(MIN_BLEND_TIME, 1.5 * rotation / (0.1 * max_angular_speed))


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _repair(human: np.ndarray, jump: Jump, frame_time: float,
            max_angular_speed: float) -> None:
    """Re-base and blend ``human`` in place at ``jump`` (see the module docstring)."""
    k = jump.frame
    n = human.shape[0]
    waist = _INDEX["waist"]
    root = human[:, waist]
    steps = []
    if k >= 2:
        steps.append(root[k - 1] - root[k - 2])
    if k + 1 < n:
        steps.append(root[k + 1] - root[k])
    expected = np.mean(steps, axis=0) if steps else np.zeros(3)
    excess = root[k] - root[k - 1] - expected  # (3,)
    human[k:] -= excess
    relative_before = human[k - 1] - human[k - 1, waist]  # (8, 3)
    relative_after = human[k] - human[k, waist]
    offset = relative_before - relative_after  # (8, 3), 0 for the waist
    frames = max(1, math.ceil(blend_time(jump.rotation, max_angular_speed) / frame_time))
    u = np.arange(n - k, dtype=np.float64) / frames
    fade = 1.0 - _smoothstep(u)  # 1 at the jump, 0 from `frames` on
    human[k:] += fade[:, None, None] * offset[None]


def clean_descriptor_motion(
    human: np.ndarray, frame_time: float, *, min_lead_time: float,
    max_root_speed: float = MAX_ROOT_SPEED,
    max_angular_speed: float = MAX_SEGMENT_ANGULAR_SPEED,
    time_origin: float = 0.0,
) -> tuple[np.ndarray, MotionCleanup]:
    """Drop disconnected leading frames and repair mid-clip jumps.

    Args:
        human: (N, 8, 3) human descriptor positions [m], :data:`DESCRIPTORS` order.
        frame_time: Time between frames [s].
        min_lead_time: Frames before the first jump are dropped if they last less than
            this [s] (the caller passes one period of the low-pass cutoff).
        max_root_speed: See :func:`find_jumps` [m/s].
        max_angular_speed: See :func:`find_jumps` [rad/s].
        time_origin: Clip time of frame 0 [s], for the reported times.

    Returns:
        The repaired (N', 8, 3) positions (a new array, N' = N - dropped; frame 0 of it
        is the first kept frame) and what was done.

    Raises:
        ConfigError: Wrong shape, non-finite values or a bad frame time.
    """
    human = _check(human, frame_time).copy()
    jumps = find_jumps(human, frame_time, max_root_speed=max_root_speed,
                       max_angular_speed=max_angular_speed, time_origin=time_origin)
    dropped = 0
    dropped_jumps: list[Jump] = []
    # The last run (after the last jump) is never dropped: there is always a clip left.
    while jumps and (jumps[0].frame - dropped) * frame_time < min_lead_time - 1e-12:
        dropped_jumps.append(jumps[0])
        dropped = jumps.pop(0).frame
    human = human[dropped:]
    kept: list[Jump] = []
    for jump in jumps:
        local = Jump(frame=jump.frame - dropped, time=jump.time,
                     root_distance=jump.root_distance, rotation=jump.rotation,
                     segment=jump.segment)
        _repair(human, local, frame_time, max_angular_speed)
        kept.append(jump)
    return human, MotionCleanup(leading_frames_dropped=dropped,
                                leading_time_dropped=dropped * frame_time,
                                jumps=tuple(kept), dropped_jumps=tuple(dropped_jumps))

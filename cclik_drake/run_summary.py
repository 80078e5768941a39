"""Summaries of one run (:class:`~cclik_drake.run_record.RunRecord`): penetration, task
deviation, joint limits, speeds, step times and servo tracking, and the one-paragraph
text ``retarget`` prints. :mod:`cclik_drake.metrics` adds smoothness and per-pair detail.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from cclik_drake.run_record import RunRecord

__all__ = [
    "DistanceSummary",
    "RunSummary",
    "ServoTracking",
    "format_summary",
    "summarize",
]

# Tolerance above which a joint position counts as outside its limits [rad].
_LIMIT_TOLERANCE = 1e-9


class DistanceSummary(NamedTuple):
    """Penetration statistics of one set of pair distances.

    Attributes:
        penetrating_frames: Frames where any pair has a negative signed distance.
        penetrating_percent: The same as a percentage of all frames [%].
        min_distance: Smallest signed distance over all frames and pairs [m] (NaN when
            no pairs are checked).
        min_distance_pair: Name of the pair attaining it (``""`` when no pairs).
        min_distance_time: Time at which it occurs [s] (NaN when no pairs).
    """

    penetrating_frames: int
    penetrating_percent: float
    min_distance: float
    min_distance_pair: str
    min_distance_time: float


class RunSummary(NamedTuple):
    """Headline numbers of one run (see :func:`summarize`).

    Attributes:
        method: Method name of the run.
        frames: Number of frames.
        duration: Time from first to last frame [s].
        penetrating_frames: Frames where any commanded-pose pair distance is negative.
        penetrating_percent: ``penetrating_frames`` as a percentage of ``frames`` [%].
        min_distance: Minimum signed distance over frames and pairs [m] (NaN if no pairs).
        min_distance_pair: Pair attaining ``min_distance`` (``""`` if no pairs).
        min_distance_time: Time of ``min_distance`` [s] (NaN if no pairs).
        rms_deviation_by_task: RMS over frames of ``|x - x_ref|`` per descriptor [m].
        rms_deviation: RMS over frames and descriptors of ``|x - x_ref|`` [m].
        joint_limit_violations: Frames with some joint outside ``[q_lower, q_upper]`` by
            more than 1e-9 rad (``None`` when the record has no limits).
        max_limit_violation: Largest excursion beyond a limit [rad] (0 when none,
            ``None`` without limits).
        peak_qdot: Largest ``|dq/dt|`` from finite differences [rad/s].
        peak_qdot_joint: Joint attaining ``peak_qdot`` (``""`` for a single frame).
        step_time_median: Median CLIK step wall time [s].
        step_time_p99: 99th percentile of the step wall time [s] (linear interpolation).
        real_time_factor: ``duration / sum(step_time_s)`` (>1 is faster than real time;
            ``inf`` when no step time was recorded).
        measured: The penetration numbers of ``pair_distance_measured`` (servo runs), or
            ``None``.
        servo_tracking: Commanded vs measured tracking error (servo runs), or ``None``.
    """

    method: str
    frames: int
    duration: float
    penetrating_frames: int
    penetrating_percent: float
    min_distance: float
    min_distance_pair: str
    min_distance_time: float
    rms_deviation_by_task: dict[str, float]
    rms_deviation: float
    joint_limit_violations: int | None
    max_limit_violation: float | None
    peak_qdot: float
    peak_qdot_joint: str
    step_time_median: float
    step_time_p99: float
    real_time_factor: float
    measured: DistanceSummary | None
    servo_tracking: ServoTracking | None = None


class ServoTracking(NamedTuple):
    """How closely the simulated servos follow the commanded joints.

    Attributes:
        joint_rms: RMS over frames and joints of ``q_measured − q`` [rad].
        joint_max: Largest ``|q_measured − q|`` [rad].
        joint_max_name: Joint attaining ``joint_max``.
        cartesian_rms: RMS over frames and descriptors of ``|x_measured − x|`` [m]
            (NaN without ``x_measured``).
        cartesian_max: Largest ``|x_measured − x|`` [m] (NaN without ``x_measured``).
    """

    joint_rms: float
    joint_max: float
    joint_max_name: str
    cartesian_rms: float
    cartesian_max: float


def _servo_tracking(record: RunRecord) -> ServoTracking | None:
    if record.q_measured is None or record.num_frames == 0 or record.q.shape[1] == 0:
        return None
    err = np.abs(record.q_measured - record.q)  # (N, nq)
    flat = int(np.argmax(err))
    cart_rms = cart_max = math.nan
    if record.x_measured is not None and record.x.size:
        dev = np.linalg.norm(record.x_measured - record.x, axis=-1)  # (N, nt)
        cart_rms = float(np.sqrt(np.mean(dev ** 2)))
        cart_max = float(dev.max())
    return ServoTracking(joint_rms=float(np.sqrt(np.mean(err ** 2))),
                         joint_max=float(err.flat[flat]),
                         joint_max_name=str(record.joint_names[flat % err.shape[1]]),
                         cartesian_rms=cart_rms, cartesian_max=cart_max)


def _distance_summary(t: np.ndarray, d: np.ndarray, pair_names: np.ndarray) -> DistanceSummary:
    n = d.shape[0]
    if d.shape[1] == 0 or n == 0:
        return DistanceSummary(0, 0.0, math.nan, "", math.nan)
    finite = np.where(np.isnan(d), np.inf, d)
    penetrating = int(np.count_nonzero(np.any(finite < 0.0, axis=1)))
    flat = int(np.argmin(finite))
    frame, pair = np.unravel_index(flat, finite.shape)
    return DistanceSummary(
        penetrating_frames=penetrating,
        penetrating_percent=100.0 * penetrating / n,
        min_distance=float(finite[frame, pair]),
        min_distance_pair=str(pair_names[pair]),
        min_distance_time=float(t[frame]),
    )


def summarize(record: RunRecord) -> RunSummary:
    """Compute the headline numbers of a run.

    Args:
        record: The run.

    Returns:
        The summary; see :class:`RunSummary` for each number's definition.
    """
    t = record.t
    n = record.num_frames
    dist = _distance_summary(t, record.pair_distance, record.pair_names)

    # Task deviation e_k(i) = |x_k(i) - x_ref_k(i)|; RMS over frames (and descriptors).
    dev = np.linalg.norm(record.x - record.x_ref, axis=-1)  # (N, nt)
    rms_by_task = {str(name): float(np.sqrt(np.mean(dev[:, k] ** 2)))
                   for k, name in enumerate(record.task_names)}
    rms_all = float(np.sqrt(np.mean(dev ** 2))) if dev.size else math.nan

    violations: int | None = None
    max_violation: float | None = None
    if record.q_lower is not None and record.q_upper is not None:
        excess = np.maximum(record.q_lower - record.q, record.q - record.q_upper)  # (N, nq)
        excess = np.maximum(excess, 0.0)
        violations = int(np.count_nonzero(np.any(excess > _LIMIT_TOLERANCE, axis=1)))
        max_violation = float(excess.max()) if excess.size else 0.0

    peak_qdot, peak_joint = 0.0, ""
    if n > 1 and record.q.shape[1] > 0:
        qdot = np.abs(np.diff(record.q, axis=0) / np.diff(t)[:, None])
        flat = int(np.argmax(qdot))
        peak_qdot = float(qdot.flat[flat])
        peak_joint = str(record.joint_names[flat % qdot.shape[1]])

    steps = record.step_time_s
    total = float(np.sum(steps))
    duration = record.duration
    rtf = duration / total if total > 0 else math.inf

    measured = None
    if record.pair_distance_measured is not None:
        measured = _distance_summary(t, record.pair_distance_measured, record.pair_names)

    return RunSummary(
        method=record.method,
        frames=n,
        duration=duration,
        penetrating_frames=dist.penetrating_frames,
        penetrating_percent=dist.penetrating_percent,
        min_distance=dist.min_distance,
        min_distance_pair=dist.min_distance_pair,
        min_distance_time=dist.min_distance_time,
        rms_deviation_by_task=rms_by_task,
        rms_deviation=rms_all,
        joint_limit_violations=violations,
        max_limit_violation=max_violation,
        peak_qdot=peak_qdot,
        peak_qdot_joint=peak_joint,
        step_time_median=float(np.median(steps)),
        step_time_p99=float(np.percentile(steps, 99)),
        real_time_factor=rtf,
        measured=measured,
        servo_tracking=_servo_tracking(record),
    )


def _format_distance(prefix: str, d: DistanceSummary, frames: int) -> str:
    if not d.min_distance_pair:
        return f"{prefix}no collision pairs were checked."
    return (f"{prefix}{d.penetrating_frames} of {frames} frames penetrating "
            f"({d.penetrating_percent:.1f}%), minimum signed distance "
            f"{100.0 * d.min_distance:.2f} cm ({d.min_distance_pair} at "
            f"t = {d.min_distance_time:.2f} s).")


def format_summary(summary: RunSummary) -> str:
    """Render a summary as one readable paragraph (printed by the command line).

    Args:
        summary: From :func:`summarize`.

    Returns:
        The paragraph, without a trailing newline.
    """
    parts = [f"Method {summary.method!r}: {summary.frames} frames over "
             f"{summary.duration:.2f} s."]
    commanded = DistanceSummary(summary.penetrating_frames, summary.penetrating_percent,
                                summary.min_distance, summary.min_distance_pair,
                                summary.min_distance_time)
    parts.append(_format_distance("Commanded pose: ", commanded, summary.frames))
    if summary.measured is not None:
        parts.append(_format_distance("Measured pose: ", summary.measured, summary.frames))
    servo = summary.servo_tracking
    if servo is not None:
        text = (f"Servo tracking error: joints RMS {servo.joint_rms:.4f} rad, max "
                f"{servo.joint_max:.4f} rad ({servo.joint_max_name})")
        if math.isfinite(servo.cartesian_rms):
            text += (f"; descriptors RMS {100.0 * servo.cartesian_rms:.2f} cm, max "
                     f"{100.0 * servo.cartesian_max:.2f} cm")
        parts.append(text + ".")
    if summary.rms_deviation_by_task:
        worst = max(summary.rms_deviation_by_task.items(), key=lambda kv: kv[1])
        parts.append(f"RMS task deviation {100.0 * summary.rms_deviation:.2f} cm overall "
                     f"(worst {worst[0]} {100.0 * worst[1]:.2f} cm).")
    if summary.joint_limit_violations is None:
        parts.append("Joint limits not recorded.")
    else:
        count = summary.joint_limit_violations
        parts.append(f"Joint limits exceeded in {count} frame{'' if count == 1 else 's'} "
                     f"(max {summary.max_limit_violation:.3g} rad).")
    if summary.peak_qdot_joint:
        parts.append(f"Peak joint speed {summary.peak_qdot:.2f} rad/s "
                     f"({summary.peak_qdot_joint}).")
    parts.append(f"Step time median {1e3 * summary.step_time_median:.2f} ms, "
                 f"p99 {1e3 * summary.step_time_p99:.2f} ms, real-time factor "
                 f"{summary.real_time_factor:.1f}.")
    return " ".join(parts)

"""Evaluation metrics of one run: :func:`run_summary.summarize` plus smoothness and pairs.

Shared by ``cclik-drake report`` (one run) and ``cclik-drake bench`` (many runs), so both
judge a run by the same numbers. Plain JSON-ready values; lengths in metres, angles in
radians, times in seconds (the unit is in every key's name).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cclik_drake.run_record import RunRecord
from cclik_drake.run_summary import summarize

__all__ = [
    "CHATTER_SPEED",
    "METRIC_KEYS",
    "joint_speed_excess",
    "pair_statistics",
    "rms_joint_acceleration",
    "run_metrics",
    "velocity_chatter",
]

CHATTER_SPEED = 0.5
"""Joint speed both sides of a sign flip must exceed for it to count as chatter [rad/s]."""

METRIC_KEYS: tuple[str, ...] = (
    "frames",
    "duration_s",
    "penetrating_frames",
    "penetrating_percent",
    "min_distance_m",
    "min_distance_pair",
    "min_distance_time_s",
    "rms_deviation_m",
    "rms_deviation_by_task_m",
    "max_deviation_m",
    "joint_limit_violations",
    "max_limit_violation_rad",
    "peak_qdot_rad_s",
    "peak_qdot_joint",
    "rms_qddot_rad_s2",
    "velocity_flips",
    "velocity_joint_steps",
    "velocity_chatter_per_1000",
    "joint_speed_violations",
    "max_speed_ratio",
    "clamp_steps",
    "step_time_median_s",
    "step_time_p99_s",
    "real_time_factor",
    "measured",
)
"""Keys of :func:`run_metrics`, in a stable order."""


def _finite_or_none(x: float | None) -> float | None:
    """JSON has no inf/NaN: map them to None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def rms_joint_acceleration(record: RunRecord) -> float:
    """RMS over frames and joints of ``q̈`` from second differences [rad/s²].

    A smoothness measure (the three torso translations contribute m/s²). Uses the
    non-uniform-step second difference; 0 for fewer than three frames.
    """
    t, q = record.t, record.q
    if t.shape[0] < 3 or q.shape[1] == 0:
        return 0.0
    dt = np.diff(t)  # (N-1,)
    v = np.diff(q, axis=0) / dt[:, None]  # (N-1, nq)
    a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]  # (N-2, nq)
    return float(np.sqrt(np.mean(a ** 2)))


def velocity_chatter(t: np.ndarray, q: np.ndarray, threshold: float = CHATTER_SPEED
                     ) -> tuple[int, int]:
    """Sign flips of the finite-difference joint velocity with ``|q̇|`` above ``threshold``.

    ``q̇_k = (q_{k+1} − q_k)/(t_{k+1} − t_k)``; a joint-step ``k`` (one joint, two
    consecutive velocities) flips when ``q̇_k q̇_{k+1} < 0`` and both ``|q̇_k|`` and
    ``|q̇_{k+1}|`` exceed ``threshold`` (state units: rad/s, m/s for translations).

    Args:
        t: (N,) sample times [s].
        q: (N, nq) joint positions.
        threshold: Speed both sides must exceed [rad/s].

    Returns:
        ``(flips, joint_steps)`` with ``joint_steps = (N − 2) nq`` (0 for N < 3).
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.shape[0] < 3 or q.ndim != 2 or q.shape[1] == 0:
        return 0, 0
    v = np.diff(q, axis=0) / np.diff(t)[:, None]  # (N-1, nq)
    before, after = v[:-1], v[1:]
    flips = ((before * after < 0.0) & (np.abs(before) > threshold)
             & (np.abs(after) > threshold))
    return int(np.count_nonzero(flips)), int(flips.size)


def joint_speed_excess(t: np.ndarray, q: np.ndarray, v_limit: np.ndarray,
                       tolerance: float = 1e-6) -> tuple[int, float]:
    """Joint-steps whose finite-difference speed exceeds its limit, and the worst ratio.

    Args:
        t: (N,) sample times [s].
        q: (N, nq) joint positions.
        v_limit: (nq,) speed limits (> 0; inf: unlimited).
        tolerance: Relative excess not counted (rounding of the integration).

    Returns:
        ``(violations, max |q̇_j| / v_limit_j)``; ``(0, 0.0)`` for fewer than 2 frames.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    if t.shape[0] < 2 or q.shape[1] == 0:
        return 0, 0.0
    ratio = np.abs(np.diff(q, axis=0) / np.diff(t)[:, None]) / np.asarray(v_limit, dtype=float)
    return int(np.count_nonzero(ratio > 1.0 + tolerance)), float(ratio.max())


def pair_statistics(record: RunRecord, count: int | None = None) -> list[dict[str, Any]]:
    """Per checked pair: minimum distance, its time and penetrating frames, closest first.

    Args:
        record: The run.
        count: Keep the ``count`` closest pairs (None: all).

    Returns:
        Dicts with ``pair``, ``min_distance_m``, ``min_distance_time_s`` and
        ``penetrating_frames``.
    """
    d = record.pair_distance
    if d.shape[1] == 0 or d.shape[0] == 0:
        return []
    finite = np.where(np.isnan(d), np.inf, d)
    frame = np.argmin(finite, axis=0)
    rows = []
    for j, name in enumerate(record.pair_names.tolist()):
        rows.append({
            "pair": name,
            "min_distance_m": _finite_or_none(finite[frame[j], j]),
            "min_distance_time_s": float(record.t[frame[j]]),
            "penetrating_frames": int(np.count_nonzero(finite[:, j] < 0.0)),
        })
    rows.sort(key=lambda r: math.inf if r["min_distance_m"] is None else r["min_distance_m"])
    return rows if count is None else rows[:count]


def run_metrics(record: RunRecord, v_limit: np.ndarray | None = None) -> dict[str, Any]:
    """Every number the report and the benchmark show for one run (JSON-ready).

    Penetration, minimum distance, task deviation, joint limits, peak speed and step
    times are those of :func:`cclik_drake.run_summary.summarize`; added here are the
    largest deviation of any descriptor, the RMS joint acceleration (smoothness), and
    the velocity chatter (:func:`velocity_chatter`; ``velocity_flips`` of
    ``velocity_joint_steps``, and per 1,000 joint-steps), the joint speeds against
    ``v_limit`` (:func:`joint_speed_excess`), and the number of steps in which the
    controller had to clamp a joint to its limits.

    Args:
        record: The run.
        v_limit: (nq,) joint speed limits of the model; None: speed checks are None.

    Returns:
        A dict with the keys of :data:`METRIC_KEYS` (``measured`` is None unless the
        run simulated servos; non-finite numbers become None).
    """
    s = summarize(record)
    dev = np.linalg.norm(record.x - record.x_ref, axis=-1)  # (N, nt) [m]
    clamp_steps = None
    if record.clamp_count is not None and record.clamp_count.size:
        # The runner records the controller's cumulative clamp counter per frame.
        clamp_steps = int(np.max(record.clamp_count))
    measured = None
    if s.measured is not None:
        measured = {
            "penetrating_frames": s.measured.penetrating_frames,
            "penetrating_percent": s.measured.penetrating_percent,
            "min_distance_m": _finite_or_none(s.measured.min_distance),
            "min_distance_pair": s.measured.min_distance_pair,
        }
    flips, joint_steps = velocity_chatter(record.t, record.q)
    speed_violations, speed_ratio = None, None
    if v_limit is not None:
        speed_violations, speed_ratio = joint_speed_excess(record.t, record.q, v_limit)
    return {
        "frames": s.frames,
        "duration_s": s.duration,
        "penetrating_frames": s.penetrating_frames,
        "penetrating_percent": s.penetrating_percent,
        "min_distance_m": _finite_or_none(s.min_distance),
        "min_distance_pair": s.min_distance_pair,
        "min_distance_time_s": _finite_or_none(s.min_distance_time),
        "rms_deviation_m": _finite_or_none(s.rms_deviation),
        "rms_deviation_by_task_m": {k: _finite_or_none(v)
                                    for k, v in s.rms_deviation_by_task.items()},
        "max_deviation_m": float(dev.max()) if dev.size else None,
        "joint_limit_violations": s.joint_limit_violations,
        "max_limit_violation_rad": _finite_or_none(s.max_limit_violation),
        "peak_qdot_rad_s": _finite_or_none(s.peak_qdot),
        "peak_qdot_joint": s.peak_qdot_joint,
        "rms_qddot_rad_s2": rms_joint_acceleration(record),
        "velocity_flips": flips,
        "velocity_joint_steps": joint_steps,
        "velocity_chatter_per_1000": 1e3 * flips / joint_steps if joint_steps else 0.0,
        "joint_speed_violations": speed_violations,
        "max_speed_ratio": _finite_or_none(speed_ratio),
        "clamp_steps": clamp_steps,
        "step_time_median_s": _finite_or_none(s.step_time_median),
        "step_time_p99_s": _finite_or_none(s.step_time_p99),
        "real_time_factor": _finite_or_none(s.real_time_factor),
        "measured": measured,
    }

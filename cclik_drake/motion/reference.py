"""Human clip -> smooth robot task-space reference trajectories (Drake PiecewisePolynomial).

Pipeline (paper section IV: "low pass filtered, interpolated, and scaled"): slice the clip
in time -> descriptor positions of all eight descriptors (the scaling walks the whole
chain) -> drop leading frames no human motion connects to the rest and re-base / blend
mid-clip jumps (:mod:`cclik_drake.motion.cleanup`, not in the paper) -> zero-phase
low-pass filter -> scale to the robot -> keep the requested task descriptors ->
interpolate with a C2 cubic spline (not-a-knot ends), whose derivative is the reference
velocity, continuous everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.cleanup import MotionCleanup, clean_descriptor_motion
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.motion.filtering import DEFAULT_CUTOFF_HZ, lowpass_zero_phase
from cclik_drake.motion.joint_map import JointMap, descriptor_positions, detect_joint_map
from cclik_drake.motion.scaling import RobotDimensions, scale_to_robot

__all__ = ["ReferenceTrajectory", "make_reference_trajectory"]


@dataclass(frozen=True, eq=False)  # array fields: compare by identity
class ReferenceTrajectory:
    """Task-space reference positions and velocities of the robot descriptors.

    Outside ``[start_time, end_time]`` Drake holds the end values (position and velocity);
    :meth:`sample` returns zero velocity there.

    Attributes:
        task_names: Descriptors, in the stacking order of the trajectories.
        position: ``value(t)`` is (3 nt, 1): ``[x, y, z]`` [m] per task, stacked.
        velocity: ``position.derivative(1)`` [m/s].
        knot_times: (N,) times of the samples interpolated [s].
        knot_positions: (N, nt, 3) the filtered, scaled samples [m].
        cleanup: Leading frames dropped and mid-clip jumps repaired (``None``: not run).
    """

    task_names: tuple[str, ...]
    position: PiecewisePolynomial
    velocity: PiecewisePolynomial
    knot_times: np.ndarray | None = None
    knot_positions: np.ndarray | None = None
    cleanup: MotionCleanup | None = None

    @property
    def num_tasks(self) -> int:
        """Number of task descriptors nt."""
        return len(self.task_names)

    @property
    def start_time(self) -> float:
        """[s] First time of the trajectory."""
        return float(self.position.start_time())

    @property
    def end_time(self) -> float:
        """[s] Last time of the trajectory."""
        return float(self.position.end_time())

    def sample(self, times: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities at ``times``.

        Args:
            times: (N,) times [s]; outside the time span positions hold the end values and
                velocities are zero.

        Returns:
            ((N, nt, 3) positions [m], (N, nt, 3) velocities [m/s]).
        """
        t = np.atleast_1d(np.asarray(times, dtype=np.float64)).reshape(-1)
        n, nt = t.size, self.num_tasks
        if n == 0:
            return np.zeros((0, nt, 3)), np.zeros((0, nt, 3))
        clamped = np.clip(t, self.start_time, self.end_time)
        p = np.asarray(self.position.vector_values(clamped.tolist())).T.reshape(n, nt, 3)
        v = np.asarray(self.velocity.vector_values(clamped.tolist())).T.reshape(n, nt, 3)
        v[(t < self.start_time) | (t > self.end_time)] = 0.0
        return p, v


def _interpolate(times: np.ndarray, samples: np.ndarray, frame_time: float
                 ) -> PiecewisePolynomial:
    """C2 spline through (3 nt, N) samples; N = 1 constant, N = 2 straight line."""
    n = samples.shape[1]
    if n == 1:
        held = np.hstack([samples, samples])
        return PiecewisePolynomial.ZeroOrderHold([times[0], times[0] + frame_time], held)
    if n == 2:
        slope = (samples[:, 1:] - samples[:, :1]) / (times[1] - times[0])
        return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            times.tolist(), samples, slope, slope)
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times.tolist(), samples, periodic_end_condition=False)


def make_reference_trajectory(
    clip: MotionClip,
    robot: RobotDimensions,
    *,
    task_names: Sequence[str] = DESCRIPTORS,
    joint_map: JointMap | None = None,
    cutoff_hz: float | None = DEFAULT_CUTOFF_HZ,
    start: float | None = None,
    end: float | None = None,
    time_offset: float = 0.0,
    align_heading: bool = True,
    repair_jumps: bool = True,
) -> ReferenceTrajectory:
    """Turn a human clip into robot task-space reference trajectories.

    Args:
        clip: The human motion.
        robot: The robot's neutral descriptor positions.
        task_names: Descriptors to keep, in output order (subset of :data:`DESCRIPTORS`).
        joint_map: Descriptor -> clip joint; ``None`` detects a built-in map.
        cutoff_hz: Low-pass cutoff [Hz]; ``None`` skips filtering.
        start: First clip time to use [s] (``None``: the beginning).
        end: Last clip time to use [s] (``None``: the end).
        time_offset: Time [s] at which the trajectory starts (the first kept frame).
        align_heading: Turn the human about z so its initial facing is the robot's.
        repair_jumps: Drop leading frames that no human motion connects to the rest and
            re-base / blend mid-clip jumps (:mod:`cclik_drake.motion.cleanup`); the
            trajectory then starts (at ``time_offset``) on the first kept frame.

    Returns:
        The reference; a single-frame clip gives a constant one over one frame time.

    Raises:
        ConfigError: Bad task names, time slice, cutoff or offset.
        JointMapError: The joint map does not fit the clip.
    """
    names = tuple(task_names)
    unknown = [n for n in names if n not in DESCRIPTORS]
    if not names or unknown or len(set(names)) != len(names):
        raise ConfigError(f"task_names must be distinct names from {DESCRIPTORS}; got {names}")
    if not math.isfinite(time_offset):
        raise ConfigError(f"time_offset must be finite [s], got {time_offset}")
    # Clip time of the first frame kept by the slice, for the times cleanup reports.
    first = 0.0 if start is None else float(clip.times[np.argmax(clip.times >= start - 1e-9)])
    clip = clip.slice_time(start, end)
    if joint_map is None:
        joint_map = detect_joint_map(clip)
    human = descriptor_positions(clip, joint_map, DESCRIPTORS)
    cleanup = None
    if repair_jumps:
        # Leading frames shorter than one filter period hold no motion the filter keeps.
        human, cleanup = clean_descriptor_motion(
            human, clip.frame_time, min_lead_time=1.0 / (cutoff_hz or DEFAULT_CUTOFF_HZ),
            time_origin=first)
    if cutoff_hz is not None:
        human = lowpass_zero_phase(human, clip.frame_time, cutoff_hz)
    scaled = scale_to_robot(human, robot, align_heading=align_heading)
    kept = scaled[:, [DESCRIPTORS.index(n) for n in names], :]
    num_frames = kept.shape[0]
    times = time_offset + clip.frame_time * np.arange(num_frames, dtype=np.float64)
    samples = kept.reshape(num_frames, -1).T  # (3 nt, N)
    position = _interpolate(times, samples, clip.frame_time)
    kept.setflags(write=False)
    times.setflags(write=False)
    return ReferenceTrajectory(
        task_names=names,
        position=position,
        velocity=position.derivative(1),
        knot_times=times,
        knot_positions=kept,
        cleanup=cleanup,
    )

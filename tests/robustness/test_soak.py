"""Soak test: 10 minutes of simulated time at 200 Hz through the full diagram.

The reference is the embedded default motion concatenated with the shared mocap clips
(when present), each retargeted on its own, joined by 1 s cubic-Hermite blends (C^1:
positions and velocities match at both ends) and repeated until the 10 minutes are
filled. It runs through ``build_scenario_diagram`` with the servo plant on and the
``hybrid`` method, as ``retarget --servo`` does, and asserts for every logged step:
finite commanded and measured state, no joint outside its limits, no joint faster than
its velocity limit, and zero penetration of every checked pair, commanded and measured.

Memory: the diagram's ``VectorLogSink`` s are read and cleared every 10 s of simulated
time (they would otherwise hold 120 000 samples of every signal), and the resident set
size (``/proc/self/statm``) is sampled every simulated minute; its growth after the
first minute must stay below :data:`MAX_RSS_GROWTH_MB`.

Measured here (two cores, nothing else running): 600 s simulated in about 7.5 minutes
of wall time (real-time factor ~1.35 with the servo plant and both kinematics monitors),
resident set flat (+0.1 MB after the first minute), minimum distance 1.3 cm commanded
and 1.0 cm measured. The numbers are logged at INFO (``--log-cli-level=INFO``).
"""

from __future__ import annotations

import gc
import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial

from cclik_drake.diagram_builder import build_scenario_diagram, settle_initial_pose
from cclik_drake.model import load_robot_model
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.motion.reading import read_motion
from cclik_drake.motion.reference import ReferenceTrajectory, make_reference_trajectory
from cclik_drake.paths import motions_dir
from cclik_drake.runner import robot_dimensions
from cclik_drake.scenario import Scenario
from cclik_drake.systems.constrained_clik import make_constrained_clik

_log = logging.getLogger(__name__)

SOAK_SECONDS = float(os.environ.get("CCLIK_SOAK_SECONDS", "600"))
"""[s] Simulated time of the soak (``CCLIK_SOAK_SECONDS`` overrides it for a quick look)."""
MAX_RSS_GROWTH_MB = 50.0
"""[MB] Largest growth of the resident set size after the first simulated minute."""
SHARED_CLIPS = (
    "cmu/02_05_punch_strike.bvh",
    "deepmimic/humanoid3d_dance_a.txt",
    "cmu/05_04_dance_folding_arms_bending_back.bvh",
    "deepmimic/humanoid3d_punch.txt",
    "cmu/05_02_dance_expressive_arms_pirouette.bvh",
)
# Knots of the concatenated reference [1/s]: every knot holds 2 x 24 Drake polynomials
# (position, velocity), ~0.8 GB at 60 Hz over 10 min; the clips are low-passed at 6 Hz,
# so 30 Hz Hermite knots with exact velocities lose nothing that matters here.
_SAMPLE_HZ = 30.0
_BLEND_S = 1.0  # [s] join between two clips
_CHUNK_S = 10.0  # [s] simulated time between reading (and clearing) the logs
_MEMORY_EVERY_S = 60.0  # [s] simulated time between RSS samples


def _rss_mb() -> float:
    with open("/proc/self/statm") as statm:
        resident_pages = int(statm.read().split()[1])
    return resident_pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def _hermite(p0, v0, p1, v1, duration: float, s: np.ndarray):
    """Cubic Hermite positions and velocities at fractions ``s`` of ``duration``."""
    s = s[:, None, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    p = h00 * p0 + h10 * duration * v0 + h01 * p1 + h11 * duration * v1
    dh00, dh10 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1
    dh01, dh11 = -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    v = (dh00 * p0 + dh01 * p1) / duration + dh10 * v0 + dh11 * v1
    return p, v


def concatenated_reference(clips: Sequence[MotionClip], task_names: Sequence[str],
                           total_s: float) -> ReferenceTrajectory:
    """The clips' references one after the other, C^1-blended, repeated to ``total_s``."""
    _, robot = load_robot_model()
    dimensions = robot_dimensions(robot)
    segments = []
    for clip in clips:
        reference = make_reference_trajectory(clip, dimensions, task_names=task_names)
        t = np.arange(reference.start_time, reference.end_time, 1.0 / _SAMPLE_HZ)
        p, v = reference.sample(t)  # (N, nt, 3) each
        segments.append((t - t[0], p, v))
    times, positions, velocities = [], [], []
    t_now, k = 0.0, 0
    while t_now < total_s + 1.0:
        t, p, v = segments[k % len(segments)]
        if positions:
            inner = np.arange(1, round(_BLEND_S * _SAMPLE_HZ)) / round(_BLEND_S * _SAMPLE_HZ)
            p_join, v_join = _hermite(positions[-1][-1], velocities[-1][-1], p[0], v[0],
                                      _BLEND_S, inner)
            times.append(t_now + inner * _BLEND_S)
            positions.append(p_join)
            velocities.append(v_join)
            t_now += _BLEND_S
        times.append(t_now + t)
        positions.append(p)
        velocities.append(v)
        t_now += t[-1]
        k += 1
    t_all = np.concatenate(times)
    nt = len(task_names)
    position = PiecewisePolynomial.CubicHermite(
        t_all, np.concatenate(positions).reshape(-1, 3 * nt).T,
        np.concatenate(velocities).reshape(-1, 3 * nt).T)
    return ReferenceTrajectory(task_names=tuple(task_names), position=position,
                               velocity=position.derivative(1))


class SoakResult(NamedTuple):
    """What a soak run measured."""

    simulated_s: float
    wall_s: float
    steps: int
    clips: int
    min_distance_commanded: float  # [m]
    min_distance_measured: float  # [m]
    max_limit_violation_commanded: float  # [rad or m]
    max_limit_violation_measured: float  # [rad or m]
    max_speed_ratio: float  # largest |Δq/Δt| / velocity limit of the commanded joints
    non_finite_samples: int
    clamp_count: int
    rss_mb: tuple[float, ...]  # at 0 and after every simulated minute

    @property
    def rss_growth_after_first_minute_mb(self) -> float:
        """Growth of the resident set after the first sample past one minute [MB]."""
        return max(self.rss_mb[1:]) - self.rss_mb[1] if len(self.rss_mb) > 1 else 0.0


def run_soak(simulated_s: float = SOAK_SECONDS, *, shared: Path | None = None) -> SoakResult:
    """Simulate the full diagram (servos, hybrid) for ``simulated_s`` and measure it."""
    clips = [default_motion_clip()]
    if shared is not None:
        clips += [read_motion(shared / name) for name in SHARED_CLIPS]
    scenario = Scenario()
    scenario.clik.method.name = "hybrid"
    scenario.servo.enabled = True
    task_names = scenario.clik.resolved_task_names()
    reference = concatenated_reference(clips, task_names, simulated_s)
    q0 = settle_initial_pose(make_constrained_clik(config=scenario.clik), reference,
                             scenario.reference.settle_time)
    handles = build_scenario_diagram(scenario=scenario, reference=reference, q_initial=q0)
    simulator = Simulator(handles.diagram)
    context = simulator.get_mutable_context()
    plant = handles.servo_robot.plant
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), q0)
    simulator.Initialize()
    robot = handles.clik_robot
    n = robot.plant.num_positions()
    lower, upper, v_limit = robot.q_lower, robot.q_upper, robot.v_limit
    period = handles.controller.period

    stats = {"d_cmd": np.inf, "d_meas": np.inf, "viol_cmd": 0.0, "viol_meas": 0.0,
             "speed": 0.0, "bad": 0, "steps": 0, "clamps": 0}
    q_last = None

    def violation(q):
        return float(np.max(np.maximum(q - upper, lower - q), initial=0.0))

    def read_and_clear():
        nonlocal q_last
        data = {}
        for name, sink in handles.loggers.items():
            log = sink.FindMutableLog(context)
            data[name] = log.data().T.copy()  # (samples, size)
            log.Clear()
        q, q_meas = data["q"], data["state_measured"][:, :n]
        # What the monitors output at the logged positions (as run_scenario records).
        d_cmd = handles.commanded_monitor.outputs_at(q)[1]
        d_meas = handles.measured_monitor.outputs_at(q_meas)[1]
        stats["bad"] += int(sum(np.count_nonzero(~np.isfinite(a))
                                for a in (q, q_meas, d_cmd, d_meas)))
        stats["steps"] += len(q)
        stats["d_cmd"] = min(stats["d_cmd"], float(d_cmd.min(initial=np.inf)))
        stats["d_meas"] = min(stats["d_meas"], float(d_meas.min(initial=np.inf)))
        stats["viol_cmd"] = max(stats["viol_cmd"], violation(q))
        stats["viol_meas"] = max(stats["viol_meas"], violation(q_meas))
        if len(q):
            chained = q if q_last is None else np.vstack([q_last, q])
            speed = np.abs(np.diff(chained, axis=0)) / period / v_limit
            stats["speed"] = max(stats["speed"], float(speed.max(initial=0.0)))
            q_last = q[-1:]
            stats["clamps"] = int(data["counters"][-1, 1])

    gc.collect()
    rss = [_rss_mb()]
    started = time.perf_counter()
    t, next_memory = 0.0, _MEMORY_EVERY_S
    while t < simulated_s - 1e-9:
        t = min(simulated_s, t + _CHUNK_S)
        simulator.AdvanceTo(t)
        read_and_clear()
        if t >= next_memory - 1e-9:
            gc.collect()
            rss.append(_rss_mb())
            _log.info("soak t=%.0f s: wall %.0f s, RSS %.1f MB, min distance %.4f / %.4f m",
                      t, time.perf_counter() - started, rss[-1], stats["d_cmd"],
                      stats["d_meas"])
            next_memory += _MEMORY_EVERY_S
    return SoakResult(
        simulated_s=t, wall_s=time.perf_counter() - started, steps=stats["steps"],
        clips=len(clips), min_distance_commanded=stats["d_cmd"],
        min_distance_measured=stats["d_meas"], max_limit_violation_commanded=stats["viol_cmd"],
        max_limit_violation_measured=stats["viol_meas"], max_speed_ratio=stats["speed"],
        non_finite_samples=stats["bad"], clamp_count=stats["clamps"], rss_mb=tuple(rss))


@pytest.mark.slow
def test_ten_minute_soak_is_finite_within_limits_apart_and_flat_in_memory():
    folder = motions_dir()
    result = run_soak(SOAK_SECONDS, shared=folder if folder.is_dir() else None)
    _log.info("soak result: %s; RSS growth after the first minute %.1f MB", result,
              result.rss_growth_after_first_minute_mb)
    assert result.simulated_s == pytest.approx(SOAK_SECONDS)
    assert result.steps >= SOAK_SECONDS * 200  # every 5 ms update logged
    assert result.non_finite_samples == 0
    assert result.max_limit_violation_commanded == 0.0
    assert result.max_limit_violation_measured < 1e-3  # the servo plant's own limits
    assert result.max_speed_ratio <= 1.0 + 1e-6
    assert result.min_distance_commanded >= 0.0
    assert result.min_distance_measured >= 0.0
    assert result.rss_growth_after_first_minute_mb < MAX_RSS_GROWTH_MB, result.rss_mb

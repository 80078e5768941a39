"""The closed-loop simulation: the CLIK drives the simulated robot's PD joint servos.

Issue: "the closed-loop simulation of the embedded default with hybrid keeps the simulated
robot's checked distances >= 0 and its joints in limits". The servo plant is a discrete
MultibodyPlant whose PD gains come from ``drake:controller_gains`` in
models/sdf/asimo.sdf (see ``cclik_drake.diagram_builder``).
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from cclik_drake.model import load_robot_model
from cclik_drake.motion.reference import ReferenceTrajectory
from cclik_drake.run_summary import summarize
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario

# Largest excursion of a measured joint beyond its limit still counted as inside [rad]
# (the discrete plant's joint-limit constraint is met to solver precision, ~1e-7).
LIMIT_TOLERANCE = 1e-6
# Servo tracking on the default motion: commanded vs measured joint positions [rad].
# Measured with the SDF gains: RMS 0.0022 rad, max 0.026 rad (the left shoulder yaw
# during the 6 rad/s torso twist).
SERVO_RMS_TOLERANCE = 0.01
SERVO_MAX_TOLERANCE = 0.06
# Slow reference: the measured robot's task positions stay this close to it [m].
SLOW_TRACKING_TOLERANCE = 0.01


def _servo_scenario(**clik) -> Scenario:
    scenario = Scenario(motion="default")
    scenario.clik.method.name = "hybrid"
    scenario.servo.enabled = True
    for key, value in clik.items():
        setattr(scenario.clik, key, value)
    return scenario


@pytest.fixture(scope="module")
def default_servo_run():
    """The whole 12 s default motion, hybrid, with servos (about 20 s of wall time)."""
    return run_scenario(_servo_scenario())


def test_measured_distances_stay_non_negative(default_servo_run):
    record = default_servo_run.record
    d = record.pair_distance_measured
    assert d is not None and d.shape == record.pair_distance.shape
    assert record.duration == pytest.approx(12.0, abs=0.05)
    k = np.unravel_index(np.argmin(d), d.shape)
    assert d.min() >= 0.0, (f"measured penetration {100 * d.min():.2f} cm at "
                            f"t = {record.t[k[0]]:.2f} s ({record.pair_names[k[1]]})")
    summary = summarize(record)
    assert summary.measured is not None and summary.measured.penetrating_frames == 0


def test_measured_joints_stay_in_limits(default_servo_run):
    record = default_servo_run.record
    q = record.q_measured
    excess = np.maximum(record.q_lower - q, q - record.q_upper)  # (N, n), > 0 outside
    k = np.unravel_index(np.argmax(excess), excess.shape)
    assert excess.max() <= LIMIT_TOLERANCE, (
        f"{record.joint_names[k[1]]} {excess.max():.2e} rad beyond its limit at "
        f"t = {record.t[k[0]]:.2f} s")


def test_servo_tracking_error(default_servo_run, record_property, capsys):
    """Commanded vs measured joint positions (reported; loosely bounded)."""
    record = default_servo_run.record
    error = record.q - record.q_measured  # (N, n) [rad]
    rms = float(np.sqrt(np.mean(error ** 2)))
    per_joint = np.abs(error).max(axis=0)
    worst = int(np.argmax(per_joint))
    record_property("servo_rms_rad", rms)
    record_property("servo_max_rad", float(per_joint[worst]))
    with capsys.disabled():
        print(f"\nservo tracking on the default motion: RMS {rms:.4f} rad, max "
              f"{per_joint[worst]:.4f} rad ({record.joint_names[worst]}); minimum measured "
              f"distance {100 * record.pair_distance_measured.min():.2f} cm")
    assert rms < SERVO_RMS_TOLERANCE
    assert per_joint[worst] < SERVO_MAX_TOLERANCE


def _slow_wrist_reference(task_names, duration=6.0, rate=50.0) -> ReferenceTrajectory:
    """Task positions of a slow joint-space sinusoid (so the reference is reachable).

    The right arm swings forward and back (shoulder pitch 0 -> -0.6 -> 0 rad with the
    elbow bending to 0.6 rad) once in ``duration`` seconds; everything else is neutral.
    """
    _, robot = load_robot_model()
    plant = robot.plant
    context = plant.CreateDefaultContext()
    pitch = robot.position_index("right_shoulder_pitch")
    elbow = robot.position_index("right_elbow")
    lower, upper = robot.q_lower, robot.q_upper
    sign_pitch = -1.0 if lower[pitch] < -0.6 else 1.0
    sign_elbow = 1.0 if upper[elbow] > 0.6 else -1.0
    times = np.linspace(0.0, duration, int(duration * rate) + 1)
    samples = []
    for t in times:
        s = 0.5 * (1.0 - np.cos(2.0 * np.pi * t / duration))  # 0 -> 1 -> 0, smooth
        q = np.array(robot.q_neutral, dtype=float)
        q[pitch] = sign_pitch * 0.6 * s
        q[elbow] = sign_elbow * 0.6 * s
        plant.SetPositions(context, q)
        samples.append(robot.descriptor_positions(context, task_names).reshape(-1))
    position = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        times.tolist(), np.array(samples).T, periodic_end_condition=False)
    return ReferenceTrajectory(task_names=tuple(task_names), position=position,
                               velocity=position.derivative(1))


def _measured_task_positions(run) -> tuple[np.ndarray, np.ndarray]:
    """(times, (N, nt, 3)) task positions of the simulated (measured) robot, by the
    measured monitor's port at each logged state (what the record's x_measured holds)."""
    log = run.handles.loggers["state_measured"].FindLog(run.simulator.get_context())
    monitor = run.handles.measured_monitor
    context = monitor.CreateDefaultContext()
    x = []
    for state in log.data().T:
        monitor.get_input_port().FixValue(context, state)
        x.append(monitor.GetOutputPort("task_position").Eval(context).copy())
    x = np.array(x)
    np.testing.assert_array_equal(x.reshape(x.shape[0], -1, 3)[-1], run.record.x_measured[-1])
    return log.sample_times(), x.reshape(x.shape[0], -1, 3)


@pytest.mark.parametrize("feedback", [False, True], ids=["internal", "feedback"])
def test_slow_reference_is_tracked_by_the_simulated_robot(feedback):
    scenario = _servo_scenario(num_tasks=4, feedback_from_measured=feedback)
    reference = _slow_wrist_reference(scenario.clik.resolved_task_names())
    run = run_scenario(scenario, reference=reference)
    times, x_measured = _measured_task_positions(run)
    x_ref, _ = reference.sample(times)
    error = np.linalg.norm(x_measured - x_ref, axis=-1)  # (N, nt) [m]
    moving = times >= 0.2  # after the first steps from the settled pose
    worst = float(error[moving].max())
    assert worst < SLOW_TRACKING_TOLERANCE, (
        f"{'feedback' if feedback else 'internal'} mode: measured task error "
        f"{100 * worst:.2f} cm")
    # The right wrist really moves (about 30 cm), so the check is not trivial.
    right = list(reference.task_names).index("right_wrist")
    travel = np.ptp(x_ref[:, right, :], axis=0).max()
    assert travel > 0.15
    record = run.record
    assert np.sqrt(np.mean((record.q - record.q_measured) ** 2)) < 0.01

"""Hard references on the solver side, for every CLIK method.

Each case drives a ``ConstrainedClik`` in a ``Simulator`` with ``FixValue``'d reference
ports changed every control period (or, for the full diagram, ``run_scenario`` with a
hand-built ``ReferenceTrajectory``): unreachable targets, a target inside the torso, a
teleporting reference, a reference that stops, stretched (singular) arms, a start in
penetration, a start at the joint limits, NaN/inf references and single-frame clips.

Always checked: every output is finite, no joint leaves its limits, and no joint is
faster than ``joint_velocity_limit_scale`` × the model's velocity limit. Where a method
promises more (collision avoidance, recovery from penetration), that is checked too.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.trajectories import PiecewisePolynomial

from cclik_drake.core.methods import MethodConfig
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import load_robot_model
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.default_motion import default_motion_clip
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.motion.reference import ReferenceTrajectory, make_reference_trajectory
from cclik_drake.runner import make_scenario_reference, robot_dimensions, run_scenario
from cclik_drake.scenario import Scenario
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik

METHODS = ("clik", "weighting", "gradient_projection", "virtual_surface", "hybrid",
           "constrained_qp")
COLLISION_FREE = ("weighting", "virtual_surface", "hybrid")  # keep apart when starting apart
OUTPUTS = ("commanded_position", "commanded_velocity", "desired_state", "pair_distance",
           "weights", "task_error", "counters")

# A point inside the chest box (x -0.09..0.10, |y| < 0.108, z 0.85..1.09) [m].
INSIDE_CHEST = np.array([0.04, 0.0, 0.97])
# Left arm folded so the hand is 3.6 cm inside the chest (found by a grid search).
HAND_IN_CHEST = {"left_shoulder_pitch": -1.2, "left_shoulder_roll": 0.0,
                 "left_shoulder_yaw": -1.5, "left_elbow": -1.75}


@pytest.fixture(scope="module")
def cliks():
    """One controller per method (contexts are independent, so tests can share them)."""
    return {method: make_constrained_clik(
        config=ConstrainedClikConfig(method=MethodConfig(name=method))) for method in METHODS}


def _pose(clik, **joints) -> np.ndarray:
    q = clik.robot.q_neutral.copy()
    for name, value in joints.items():
        q[clik.robot.position_index(name)] = value
    return q


def _targets_at(clik, q) -> np.ndarray:
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return kin.task_positions(context)  # (nt, 3)


def _min_distance_at(clik, q) -> float:
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return float(kin.pair_distances(context, jacobian_distance=-np.inf).distance.min())


def _simulate(clik, reference, duration: float, q_initial=None) -> dict[str, np.ndarray]:
    """Run ``clik`` with ``reference(t) -> (x (nt, 3), xdot (nt, 3))`` fixed per period.

    Returns every output after every update, stacked: ``logs[name][k]`` is the output
    after the update at ``k · period``.
    """
    context = clik.CreateDefaultContext()
    if q_initial is not None:
        clik.set_initial_positions(context, q_initial)
    simulator = Simulator(clik, context)
    position, velocity = (clik.get_reference_position_input_port(),
                          clik.get_reference_velocity_input_port())
    dt = clik.period
    logs = {name: [] for name in OUTPUTS}
    for k in range(round(duration / dt)):
        x, x_dot = reference(k * dt)
        position.FixValue(context, np.asarray(x, dtype=float).reshape(-1))
        velocity.FixValue(context, np.asarray(x_dot, dtype=float).reshape(-1))
        simulator.AdvanceTo(k * dt + 0.5 * dt)  # exactly one update, at k · dt
        for name in OUTPUTS:
            logs[name].append(clik.GetOutputPort(name).Eval(context).copy())
    return {name: np.array(values) for name, values in logs.items()}


def _check_safe(clik, logs, *, speed_scale: float = 1.0) -> None:
    """Finite outputs, joints within limits, joint speeds within the configured limit."""
    robot = clik.robot
    for name in OUTPUTS:
        assert np.all(np.isfinite(logs[name])), f"non-finite {name}"
    q = logs["commanded_position"]
    assert np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper)
    speed = np.abs(logs["commanded_velocity"])
    assert np.all(speed <= speed_scale * robot.v_limit * (1 + 1e-9) + 1e-12)
    np.testing.assert_array_equal(logs["desired_state"][:, :q.shape[1]], q)


def _task_error(clik, logs, name: str, k: int = -1) -> float:
    return float(np.linalg.norm(logs["task_error"][k].reshape(-1, 3)[
        clik.task_names.index(name)]))


def _hold(x):
    return lambda t: (x, np.zeros_like(x))


@pytest.mark.parametrize("method", METHODS)
def test_unreachable_target_settles_stretched_with_bounded_speed(cliks, method):
    clik = cliks[method]
    x = _targets_at(clik, clik.robot.q_neutral)
    x[clik.task_names.index("left_wrist")] += [1.5, 0.5, 0.3]  # far beyond the arm's reach
    logs = _simulate(clik, _hold(x), 1.5)
    _check_safe(clik, logs)
    assert _task_error(clik, logs, "left_wrist") > 0.9  # it cannot get there ...
    assert _task_error(clik, logs, "right_wrist") < 0.05  # ... the rest is still tracked
    assert np.linalg.norm(logs["commanded_velocity"][-1]) < 0.05  # and it settles


@pytest.mark.parametrize("method", METHODS)
def test_target_inside_the_torso(cliks, method):
    clik = cliks[method]
    x = _targets_at(clik, clik.robot.q_neutral)
    x[clik.task_names.index("left_wrist")] = INSIDE_CHEST
    logs = _simulate(clik, _hold(x), 1.5)
    _check_safe(clik, logs)
    d_min = min(logs["pair_distance"].min(),
                _min_distance_at(clik, logs["commanded_position"][-1]))
    if method in COLLISION_FREE:
        assert d_min >= 0.0
    elif method == "clik":
        assert d_min < -0.05  # the unconstrained baseline goes right in


@pytest.mark.parametrize("method", METHODS)
def test_teleporting_reference(cliks, method):
    """Both wrists jump 1 m forward for 0.5 s (with a 200 m/s velocity spike), then back."""
    clik = cliks[method]
    x0 = _targets_at(clik, clik.robot.q_neutral)
    wrists = [clik.task_names.index("left_wrist"), clik.task_names.index("right_wrist")]

    def reference(t):
        x, x_dot = x0.copy(), np.zeros_like(x0)
        if 0.3 <= t < 0.8:
            x[wrists] += [1.0, 0.0, 0.0]
        if math.isclose(t, 0.3):
            x_dot[wrists] = [200.0, 0.0, 0.0]
        return x, x_dot

    logs = _simulate(clik, reference, 1.6)
    _check_safe(clik, logs)
    speed = np.abs(logs["commanded_velocity"]) / clik.robot.v_limit
    assert speed.max() > 0.99  # the jump did saturate the velocity limit
    if method in COLLISION_FREE:
        assert logs["pair_distance"][1:].min() >= 0.0
    assert _task_error(clik, logs, "left_wrist") < 0.01  # back on track after the jump


@pytest.mark.parametrize("method", METHODS)
def test_reference_that_stops(cliks, method):
    clik = cliks[method]
    x0 = _targets_at(clik, clik.robot.q_neutral)
    k = clik.task_names.index("left_wrist")
    speed = np.array([0.4, 0.0, 0.4])  # [m/s] for 0.5 s, then nothing

    def reference(t):
        x, x_dot = x0.copy(), np.zeros_like(x0)
        x[k] += speed * min(t, 0.5)
        if t < 0.5:
            x_dot[k] = speed
        return x, x_dot

    logs = _simulate(clik, reference, 1.5)
    _check_safe(clik, logs)
    assert np.linalg.norm(logs["commanded_velocity"][-1]) < 0.05
    assert _task_error(clik, logs, "left_wrist") < 0.05


@pytest.mark.parametrize("method", METHODS)
def test_singular_stretched_arms(cliks, method):
    """Left arm pulled straight down past its reach, right arm stretched out sideways."""
    clik = cliks[method]
    x = _targets_at(clik, clik.robot.q_neutral)
    x[clik.task_names.index("left_wrist")] += [0.0, 0.0, -0.5]
    x[clik.task_names.index("right_wrist")] += [0.0, -0.8, 0.35]
    logs = _simulate(clik, _hold(x), 2.0)
    _check_safe(clik, logs)
    speed = np.linalg.norm(logs["commanded_velocity"], axis=1)
    window = round(0.25 / clik.period)
    # Decaying, not chattering: the last quarter second is slower than the one before.
    assert speed[-window:].mean() < speed[-2 * window:-window].mean()
    assert speed[-1] < 1.0


@pytest.mark.parametrize("reference", ["stay", "deeper"])
@pytest.mark.parametrize("method", METHODS)
def test_start_in_penetration(cliks, method, reference):
    """The hand starts 3.6 cm inside the chest; the reference keeps it there or deeper.

    The virtual surface (alone or in the hybrid) pushes it out within 0.5 s and keeps
    it out; the weighting cannot push, but must not let it get deeper (before the C^1
    extension of the collision slope below the distance floor it was dragged to -10 cm).
    """
    clik = cliks[method]
    q0 = _pose(clik, **HAND_IN_CHEST)
    d0 = _min_distance_at(clik, q0)
    assert d0 < -0.03
    x = _targets_at(clik, q0)
    if reference == "deeper":
        x[clik.task_names.index("left_wrist")] = INSIDE_CHEST
    logs = _simulate(clik, _hold(x), 1.0, q_initial=q0)
    _check_safe(clik, logs)
    d = np.array([_min_distance_at(clik, q) for q in logs["commanded_position"]])
    if method in ("virtual_surface", "hybrid"):
        resolved = np.flatnonzero(d >= 0.0)
        assert resolved.size and resolved[0] * clik.period <= 0.5
        assert d[resolved[0]:].min() >= -1e-4
    elif method == "weighting":
        assert d.min() >= d0 - 1e-3


@pytest.mark.parametrize("method", METHODS)
def test_start_at_joint_limits(cliks, method):
    """Three joints start exactly at a limit and the reference pulls them further out."""
    clik = cliks[method]
    robot = clik.robot
    q0 = robot.q_neutral.copy()
    for name in ("left_shoulder_pitch", "left_elbow"):
        q0[robot.position_index(name)] = robot.q_upper[robot.position_index(name)]
    q0[robot.position_index("right_elbow")] = robot.q_lower[robot.position_index("right_elbow")]
    x = _targets_at(clik, q0)
    x[clik.task_names.index("left_wrist")] += [-0.2, 0.0, 0.0]
    logs = _simulate(clik, _hold(x), 1.5, q_initial=q0)
    _check_safe(clik, logs)
    clamps = logs["counters"][-1, 1]
    if method in ("weighting", "hybrid"):
        # The joint-limit weighting holds them: no last-resort clamp (creeping by
        # ~1e-10 rad against the limit is not counted).
        assert clamps == 0
    elif method == "clik":
        assert clamps > 0  # the unweighted baseline leans on the clamp


@pytest.mark.parametrize("method", METHODS)
def test_non_finite_reference_holds_that_descriptor(cliks, method, caplog):
    """NaN for one descriptor, inf velocities, then -inf everywhere, then good again."""
    clik = cliks[method]
    x0 = _targets_at(clik, clik.robot.q_neutral)
    left, right = clik.task_names.index("left_wrist"), clik.task_names.index("right_wrist")
    x_good = x0.copy()
    x_good[right] += [0.1, 0.0, 0.1]

    def reference(t):
        x, x_dot = x_good.copy(), np.zeros_like(x0)
        if 0.2 <= t < 0.4:
            x[left] = np.nan
        if 0.5 <= t < 0.6:
            x_dot[:] = np.inf
        if 0.7 <= t < 0.8:
            x[:] = -np.inf
        return x, x_dot

    with caplog.at_level(logging.WARNING, logger="cclik_drake.systems.constrained_clik"):
        logs = _simulate(clik, reference, 1.5)
    _check_safe(clik, logs)  # task_error included: it reads 0 for a held descriptor
    k_start, k_end = round(0.2 / clik.period), round(0.4 / clik.period)
    held = [_targets_at(clik, q)[left] for q in logs["commanded_position"][k_start:k_end]]
    assert np.ptp(np.array(held), axis=0).max() < 0.01  # the NaN descriptor stays put
    assert _task_error(clik, logs, "right_wrist", k_end) < 0.02  # the other one tracks
    # Afterwards it is as if nothing had happened.
    clean = _simulate(clik, lambda t: (x_good, np.zeros_like(x0)), 1.5)
    np.testing.assert_allclose(logs["task_error"][-1], clean["task_error"][-1], atol=1e-3)
    warnings = [r for r in caplog.records if "non-finite reference" in r.getMessage()]
    assert 1 <= len(warnings) <= 2  # at most one per second, not one per step


@pytest.mark.parametrize("method", ["weighting", "hybrid"])
def test_velocity_limit_acts_after_the_weighting(method):
    """The limit leaves W alone, bounds every joint, and tracks at least as well as
    scaling the weighted q̇ down uniformly (see ConstrainedClikConfig's field comment)."""
    logs = {}
    for scale in (0.0, 0.2):
        clik = make_constrained_clik(config=ConstrainedClikConfig(
            method=MethodConfig(name=method), joint_velocity_limit_scale=scale))
        x = _targets_at(clik, clik.robot.q_neutral)
        x[clik.task_names.index("left_wrist")] += [0.3, 0.1, 0.3]
        logs[scale] = _simulate(clik, _hold(x), 0.3)
        if scale:
            _check_safe(clik, logs[scale], speed_scale=scale)
    free, limited = (logs[s]["commanded_velocity"][0] for s in (0.0, 0.2))
    np.testing.assert_array_equal(logs[0.2]["weights"][0], logs[0.0]["weights"][0])
    assert np.any(logs[0.2]["weights"][0] != 1.0)  # the weighting is shaping q̇
    v_limit = 0.2 * clik.robot.v_limit
    assert np.any(np.abs(free) > v_limit)  # the limit is active
    # Task residual ||J q̇ - v|| at the first step (q neutral, v = K e).
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, clik.robot.q_neutral)
    tasks = kin.task_kinematics(context)
    v = clik.config.method.clik.gains * (x.reshape(-1) - tasks.p_W.reshape(-1))
    uniform = free * np.min(v_limit / np.abs(free))
    assert (np.linalg.norm(tasks.J @ limited - v)
            <= np.linalg.norm(tasks.J @ uniform - v) + 1e-9)


def _reference(times, samples, names=DESCRIPTORS) -> ReferenceTrajectory:
    """A first-order-hold reference through (N, nt, 3) samples (a teleport between two)."""
    position = PiecewisePolynomial.FirstOrderHold(
        list(times), np.asarray(samples).reshape(len(times), -1).T)
    return ReferenceTrajectory(task_names=tuple(names), position=position,
                               velocity=position.derivative(1))


def _scenario(method: str, *, servo: bool) -> Scenario:
    scenario = Scenario()
    scenario.clik.method.name = method
    scenario.servo.enabled = servo
    scenario.reference.settle_time = 0.0
    return scenario


@pytest.mark.parametrize("method", METHODS)
def test_full_diagram_with_a_teleporting_hand_built_reference(method):
    """run_scenario with servos on a reference whose wrists teleport 1 m in 5 ms."""
    scenario = _scenario(method, servo=True)
    clik = make_constrained_clik(config=scenario.clik)
    x0 = _targets_at(clik, clik.robot.q_neutral)
    x1 = x0.copy()
    x1[[DESCRIPTORS.index("left_wrist"), DESCRIPTORS.index("right_wrist")]] += [1.0, 0.0, 0.0]
    reference = _reference([0.0, 0.3, 0.305, 0.8], [x0, x0, x1, x1])
    record = run_scenario(scenario, reference=reference).record
    assert record.t[-1] == pytest.approx(0.8)
    for key in ("q", "q_measured", "x", "pair_distance", "pair_distance_measured"):
        assert np.all(np.isfinite(getattr(record, key))), key
    assert np.all(record.q >= record.q_lower) and np.all(record.q <= record.q_upper)
    speed = np.abs(np.diff(record.q, axis=0)) / np.diff(record.t)[:, None]
    assert np.all(speed <= clik.robot.v_limit * (1 + 1e-6))
    if method in COLLISION_FREE:
        assert record.pair_distance.min() >= 0.0


@pytest.mark.parametrize("method", METHODS)
def test_single_frame_clip(method):
    """A one-frame clip: a constant reference over one frame time, run end to end."""
    scenario = _scenario(method, servo=False)
    _, robot = load_robot_model()
    clip = MotionClip(joint_names=DESCRIPTORS, parents=(-1, 0, 1, 1, 2, 3, 4, 5),
                      positions=_targets_at(make_constrained_clik(), robot.q_neutral)[None],
                      frame_time=1 / 30, rig="synthetic")
    reference = make_scenario_reference(scenario, robot, clip)
    assert reference.end_time - reference.start_time == pytest.approx(1 / 30)
    record = run_scenario(scenario, reference=reference).record
    assert record.num_frames >= 2
    assert np.all(np.isfinite(record.q)) and np.all(np.isfinite(record.x))
    assert np.all(record.q >= record.q_lower) and np.all(record.q <= record.q_upper)


def test_zero_length_slice_is_a_clear_error():
    """A slice with end == start (a zero-length clip) is rejected, not simulated."""
    scenario = _scenario("hybrid", servo=False)
    scenario.reference.start = scenario.reference.end = 1.0
    with pytest.raises(ConfigError, match="after"):
        scenario.validate()
    _, robot = load_robot_model()
    clip = default_motion_clip()
    one = make_reference_trajectory(clip, robot_dimensions(robot), start=1.0, end=1.0)
    assert one.knot_times.size == 1  # a slice holding one frame is a single-frame clip
    with pytest.raises(ConfigError, match="holds no frame"):
        make_reference_trajectory(clip, robot_dimensions(robot), start=100.0, end=101.0)

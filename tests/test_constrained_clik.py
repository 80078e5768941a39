"""ConstrainedClik through its ports, in built diagrams and simulators."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from cclik_drake.core.methods import MethodConfig
from cclik_drake.model import Obstacle
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik

# A point inside the chest box (x -0.09..0.10, |y| < 0.108, z 0.85..1.09) [m].
INSIDE_CHEST = np.array([0.04, 0.0, 0.97])


def _clik(method: str, num_tasks: int = 4, **kwargs):
    config = ConstrainedClikConfig(num_tasks=num_tasks, method=MethodConfig(name=method),
                                   **kwargs.pop("config", {}))
    return make_constrained_clik(config=config, **kwargs)


def _neutral_targets(clik) -> np.ndarray:
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, clik.robot.q_neutral)
    return kin.task_positions(context)


def _targets_at(clik, q) -> np.ndarray:
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return kin.task_positions(context)


def _run_static(clik, targets: np.ndarray, duration: float):
    """Simulate the controller in a diagram with constant references; log its outputs."""
    builder = DiagramBuilder()
    builder.AddSystem(clik)
    position = builder.AddSystem(ConstantVectorSource(targets.reshape(-1)))
    velocity = builder.AddSystem(ConstantVectorSource(np.zeros(targets.size)))
    builder.Connect(position.get_output_port(), clik.get_reference_position_input_port())
    builder.Connect(velocity.get_output_port(), clik.get_reference_velocity_input_port())
    logs = {}
    for name in ("pair_distance", "weights", "commanded_position", "task_error", "counters"):
        port = clik.GetOutputPort(name)
        sink = builder.AddSystem(VectorLogSink(port.size(), clik.period))
        builder.Connect(port, sink.get_input_port())
        logs[name] = sink
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    data = {name: sink.FindLog(context).data().T
            for name, sink in logs.items()}
    clik_context = clik.GetMyContextFromRoot(context)
    q_final = clik.get_commanded_position_output_port().Eval(clik_context)
    return data, q_final


def _final_distances(clik, q):
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return kin.pair_distances(context, jacobian_distance=-np.inf).distance


@pytest.mark.parametrize("num_tasks", [8, 4])
@pytest.mark.parametrize("method", ["clik", "hybrid", "constrained_qp"])
def test_reachable_static_target_is_tracked(method, num_tasks):
    """Over- (24 rows) and under-constrained (12 rows) stacks converge to < 1 mm."""
    clik = _clik(method, num_tasks)
    robot = clik.robot
    q_goal = robot.q_neutral.copy()
    for name, value in {"torso_x": 0.05, "torso_yaw": 0.4, "left_shoulder_pitch": -0.6,
                        "left_elbow": -0.8, "right_shoulder_roll": -0.3,
                        "right_elbow": -0.5, "torso_pitch": 0.1}.items():
        q_goal[robot.position_index(name)] = value
    targets = _targets_at(clik, q_goal)
    assert np.min(_final_distances(clik, q_goal)) > 0.03  # goal far from any collision
    data, q_final = _run_static(clik, targets, 4.0)
    error = np.linalg.norm(data["task_error"][-1].reshape(-1, 3), axis=1)
    assert error.max() < 1e-3, error
    assert data["counters"][-1, 1] == 0  # no last-resort clamp


def test_plain_clik_drives_the_hand_into_the_torso():
    clik = _clik("clik")
    targets = _neutral_targets(clik)
    targets[clik.task_names.index("left_wrist")] = INSIDE_CHEST
    data, q_final = _run_static(clik, targets, 2.0)
    pair = clik.robot.collision_pairs.index(
        clik.robot.pair_by_name("left_forearm/hand|torso/chest"))
    assert data["pair_distance"][:, pair].min() < -0.01


@pytest.mark.parametrize("method", ["weighting", "hybrid", "constrained_qp"])
def test_constrained_methods_keep_every_pair_apart(method):
    clik = _clik(method)
    targets = _neutral_targets(clik)
    k_left = clik.task_names.index("left_wrist")
    targets[k_left] = INSIDE_CHEST
    k_right = clik.task_names.index("right_wrist")
    targets[k_right] += np.array([0.15, 0.0, 0.15])  # a free reach with the other hand
    data, q_final = _run_static(clik, targets, 2.0)
    assert data["pair_distance"].min() >= 0.0
    assert _final_distances(clik, q_final).min() >= 0.0
    error = np.linalg.norm(data["task_error"][-1].reshape(-1, 3), axis=1)
    # The rest is still tracked, to a few cm: the unreachable left-hand target pulls on
    # the torso shared by both arms, and the damped solution settles in a compromise.
    assert error[k_right] < 0.03
    assert data["counters"][-1, 1] == 0


def test_joint_limit_stops_short_with_rising_weight():
    """A wrist reference far behind the back needs shoulder pitch beyond its +60° limit.

    Collision pairs are culled (tiny influence distance) so ``W`` holds the joint-limit
    term alone: ``w_i = a·w_JL,i + (1 − a)`` with ``a = 1/(N_c + 1)`` (eqs 22-23).
    """
    method = MethodConfig(name="weighting")
    method.weighting.influence_distance = 1e-6
    clik = make_constrained_clik(config=ConstrainedClikConfig(num_tasks=4, method=method))
    robot = clik.robot
    targets = _neutral_targets(clik)
    k = clik.task_names.index("left_wrist")
    kin = clik.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    p_shoulder = robot.task_frames["left_shoulder"].CalcPoseInWorld(
        kin.plant_context(context)).translation()
    targets[k] = p_shoulder + 0.4 * np.array([-0.95, 0.0, -0.3]) / np.hypot(0.95, 0.3)
    data, q_final = _run_static(clik, targets, 3.0)
    i = robot.position_index("left_shoulder_pitch")
    q_path = data["commanded_position"][:, i]
    assert q_path.max() < robot.q_upper[i]
    assert q_path.max() > robot.q_upper[i] - 0.1  # it did go toward the limit
    w = data["weights"][:, i]
    assert w[1] < 1.1
    assert w.max() > 3.0  # w_JL rises as the joint nears its limit
    assert np.all(np.diff(w[1:]) >= -1e-9)  # and only rises while it approaches
    assert data["counters"][-1, 1] == 0  # never needed the clamp


def test_two_contexts_evolve_independently():
    clik = _clik("hybrid")
    targets_a = _neutral_targets(clik)
    targets_b = targets_a.copy()
    targets_b[clik.task_names.index("right_wrist")] += [0.2, 0.0, 0.2]
    contexts = [clik.CreateDefaultContext() for _ in range(2)]
    for context, targets in zip(contexts, (targets_a, targets_b), strict=True):
        clik.get_reference_position_input_port().FixValue(context, targets.reshape(-1))
        clik.get_reference_velocity_input_port().FixValue(context, np.zeros(targets.size))
    simulators = [Simulator(clik, context) for context in contexts]
    for t in np.arange(1, 11) * 0.05:  # interleave the two
        for simulator in simulators:
            simulator.AdvanceTo(t)
    q_a, q_b = (clik.get_commanded_position_output_port().Eval(c) for c in contexts)
    assert not np.allclose(q_a, q_b)
    # Context A alone gives the same result as interleaved with B.
    context = clik.CreateDefaultContext()
    clik.get_reference_position_input_port().FixValue(context, targets_a.reshape(-1))
    clik.get_reference_velocity_input_port().FixValue(context, np.zeros(targets_a.size))
    Simulator(clik, context).AdvanceTo(0.5)
    np.testing.assert_allclose(clik.get_commanded_position_output_port().Eval(context), q_a)
    # A cloned context carries its own copy of the per-pair history.
    clone = contexts[0].Clone()
    Simulator(clik, clone).AdvanceTo(0.6)
    np.testing.assert_allclose(clik.get_commanded_position_output_port().Eval(contexts[0]),
                               q_a)


@pytest.mark.parametrize("method,stops", [("clik", False), ("hybrid", True),
                                          ("weighting", True)])
def test_arm_reaching_through_a_fixed_box(method, stops):
    """Eq 14: a box in front of the robot stops the hand; plain CLIK goes through it."""
    box = Obstacle(name="box", shape="box", size=[0.06, 0.4, 0.4], position=[0.42, 0.2, 0.95])
    clik = _clik(method, obstacles=[box])
    env = [i for i, pair in enumerate(clik.robot.collision_pairs) if pair.is_environment]
    assert env
    targets = _neutral_targets(clik)
    targets[clik.task_names.index("left_wrist")] = [0.55, 0.2, 0.95]  # beyond the box
    data, q_final = _run_static(clik, targets, 2.5)
    d_env = data["pair_distance"][:, env].min()
    if stops:
        assert d_env >= 0.0
    else:
        assert d_env < -0.01


def test_constrained_qp_keeps_its_safety_distance_and_limits():
    """The QP step holds every pair beyond d_s (less the linearisation's sub-millimetre
    slack) against a reference inside the chest, and commands within the speed limits."""
    clik = _clik("constrained_qp")
    cfg = clik.config.method.constrained_qp
    targets = _neutral_targets(clik)
    targets[clik.task_names.index("left_wrist")] = INSIDE_CHEST
    targets[clik.task_names.index("right_wrist")] = INSIDE_CHEST + [0.0, -0.05, 0.0]
    data, q_final = _run_static(clik, targets, 2.0)
    assert data["pair_distance"].min() > cfg.safety_distance - 1e-3
    assert np.all(data["weights"] == 1.0)
    q = data["commanded_position"]
    speed = np.abs(np.diff(q, axis=0)) / clik.period
    assert np.all(speed <= clik.robot.v_limit * (1 + 1e-9))
    assert data["counters"][-1, 2] == 0  # the QP never failed


def test_bad_config_is_rejected():
    from cclik_drake.exceptions import ConfigError

    with pytest.raises(ConfigError, match="rate"):
        _clik("hybrid", config={"rate": -5.0})
    with pytest.raises(ConfigError):
        _clik("no_such_method")
    with pytest.raises(ConfigError, match="task_gains"):
        _clik("hybrid", config={"task_gains": {"left_knee": 3.0}})

"""DrakeDiffIk: Drake's DifferentialInverseKinematicsSystem behind ConstrainedClik's ports."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from cclik_drake.core.methods import MethodConfig
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import Obstacle, load_robot_model
from cclik_drake.scenario import Scenario
from cclik_drake.systems.constrained_clik import (
    ALL_METHOD_NAMES,
    ConstrainedClik,
    ConstrainedClikConfig,
)
from cclik_drake.systems.controllers import make_controller
from cclik_drake.systems.drake_diffik import DrakeDiffIk, DrakeDiffIkConfig

# A point inside the chest box (x -0.09..0.10, |y| < 0.108, z 0.85..1.09) [m].
INSIDE_CHEST = np.array([0.04, 0.0, 0.97])
PORTS_IN = ("reference_position", "reference_velocity")
PORTS_OUT = ("commanded_position", "commanded_velocity", "desired_state", "pair_distance",
             "weights", "task_error", "counters")


def _config(method: str, num_tasks: int = 4) -> ConstrainedClikConfig:
    return ConstrainedClikConfig(num_tasks=num_tasks, method=MethodConfig(name=method))


def _targets_at(controller, q) -> np.ndarray:
    kin = controller.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return kin.task_positions(context)


def _distances_at(controller, q) -> np.ndarray:
    kin = controller.kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    kin.set_positions(context, q)
    return kin.pair_distances(context, jacobian_distance=-np.inf).distance


def _run_static(controller, targets: np.ndarray, duration: float):
    """Simulate with constant references; log q, pair distance (at q) and counters."""
    builder = DiagramBuilder()
    builder.AddSystem(controller)
    position = builder.AddSystem(ConstantVectorSource(targets.reshape(-1)))
    velocity = builder.AddSystem(ConstantVectorSource(np.zeros(targets.size)))
    builder.Connect(position.get_output_port(), controller.get_reference_position_input_port())
    builder.Connect(velocity.get_output_port(), controller.get_reference_velocity_input_port())
    logs = {}
    for name in ("commanded_position", "task_error", "counters"):
        port = controller.GetOutputPort(name)
        sink = builder.AddSystem(VectorLogSink(port.size(), controller.period))
        builder.Connect(port, sink.get_input_port())
        logs[name] = sink
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    data = {name: sink.FindLog(context).data().T for name, sink in logs.items()}
    data["pair_distance"] = np.array([_distances_at(controller, q)
                                      for q in data["commanded_position"]])
    return data


def test_same_ports_and_pairs_as_constrained_clik():
    diffik = make_controller(config=_config("drake_diffik", 8))
    clik = make_controller(config=_config("hybrid", 8))
    assert isinstance(diffik, DrakeDiffIk) and isinstance(clik, ConstrainedClik)
    for name in PORTS_IN:
        assert diffik.GetInputPort(name).size() == clik.GetInputPort(name).size()
    for name in PORTS_OUT:
        assert diffik.GetOutputPort(name).size() == clik.GetOutputPort(name).size()
    _, reference_robot = load_robot_model()
    assert [p.name for p in diffik.robot.collision_pairs] == \
        [p.name for p in reference_robot.collision_pairs]
    assert diffik.robot.joint_names == reference_robot.joint_names
    # The collision checker reports exactly the checked geometry pairs.
    clearance = diffik.collision_checker.CalcRobotClearance(reference_robot.q_neutral, 10.0)
    assert clearance.size() == len(reference_robot.collision_pairs)
    context = diffik.CreateDefaultContext()
    np.testing.assert_array_equal(diffik.GetOutputPort("weights").Eval(context), np.ones(14))


@pytest.mark.parametrize("num_tasks", [8, 4])
def test_reachable_static_target_is_tracked(num_tasks):
    controller = make_controller(config=_config("drake_diffik", num_tasks))
    robot = controller.robot
    q_goal = robot.q_neutral.copy()
    for name, value in {"torso_x": 0.05, "torso_yaw": 0.4, "left_shoulder_pitch": -0.6,
                        "left_elbow": -0.8, "right_shoulder_roll": -0.3,
                        "right_elbow": -0.5, "torso_pitch": 0.1}.items():
        q_goal[robot.position_index(name)] = value
    assert _distances_at(controller, q_goal).min() > 0.03
    data = _run_static(controller, _targets_at(controller, q_goal), 3.0)
    error = np.linalg.norm(data["task_error"][-1].reshape(-1, 3), axis=1)
    assert error.max() < 2e-3, error
    counters = data["counters"][-1]
    assert counters[0] == pytest.approx(3.0 * 200, abs=1)  # one step per period
    assert counters[1] == 0 and counters[2] == 0  # no clamp, no failed QP
    assert 0 < counters[3] < 0.05  # a step time was measured [s]


def test_keeps_the_hand_out_of_the_torso_where_clik_penetrates():
    pair_name = "left_forearm/hand|torso/chest"
    results = {}
    for method in ("clik", "drake_diffik"):
        controller = make_controller(config=_config(method))
        targets = _targets_at(controller, controller.robot.q_neutral)
        targets[controller.task_names.index("left_wrist")] = INSIDE_CHEST
        data = _run_static(controller, targets, 2.0)
        pair = controller.robot.collision_pairs.index(controller.robot.pair_by_name(pair_name))
        results[method] = data["pair_distance"][:, pair].min(), data["pair_distance"].min()
    assert results["clik"][0] < -0.01
    safety = DrakeDiffIkConfig().safety_distance
    assert results["drake_diffik"][1] >= 0.0
    assert results["drake_diffik"][0] == pytest.approx(safety, abs=2e-3)  # it reached it


def test_box_obstacle_stops_the_hand():
    box = Obstacle(name="box", shape="box", size=[0.06, 0.4, 0.4], position=[0.42, 0.2, 0.95])
    controller = make_controller(config=_config("drake_diffik"), obstacles=[box])
    env = [i for i, pair in enumerate(controller.robot.collision_pairs) if pair.is_environment]
    assert env
    targets = _targets_at(controller, controller.robot.q_neutral)
    targets[controller.task_names.index("left_wrist")] = [0.55, 0.2, 0.95]
    data = _run_static(controller, targets, 2.0)
    assert data["pair_distance"][:, env].min() >= 0.0


def test_config_validation_and_yaml():
    assert "drake_diffik" in ALL_METHOD_NAMES
    _config("drake_diffik").validate()  # accepted at the config level
    robot_diagram, robot = load_robot_model()
    with pytest.raises(ConfigError, match="DrakeDiffIk"):  # but not by ConstrainedClik
        ConstrainedClik(robot_diagram=robot_diagram, robot=robot,
                        config=_config("drake_diffik"))
    for field, value in (("nominal_posture", "sideways"), ("command", "force"),
                         ("influence_distance", 0.0), ("cartesian_qp_weight", -1.0)):
        config = _config("drake_diffik")
        setattr(config.drake_diffik, field, value)
        with pytest.raises(ConfigError, match=field):
            config.validate()
    with pytest.raises(ConfigError, match="drake_diffik"):
        _config("no_such_method").validate()  # the message lists every valid name
    scenario = yaml_load_typed(schema=Scenario, data="""
clik:
  num_tasks: 4
  method: {name: drake_diffik}
  drake_diffik: {safety_distance: 0.004, nominal_posture: neutral}
""", defaults=Scenario())
    scenario.validate()
    assert scenario.clik.method.name == "drake_diffik"
    assert scenario.clik.drake_diffik.safety_distance == 0.004
    assert scenario.clik.drake_diffik.nominal_posture == "neutral"


@pytest.mark.parametrize("command,posture", [("pose", "current"), ("velocity", "neutral")])
def test_other_recipes_run(command, posture):
    config = _config("drake_diffik", 8)
    config.drake_diffik.command = command
    config.drake_diffik.nominal_posture = posture
    controller = make_controller(config=config)
    q_goal = controller.robot.q_neutral.copy()
    q_goal[controller.robot.position_index("left_elbow")] = -0.6
    data = _run_static(controller, _targets_at(controller, q_goal), 1.0)
    assert np.linalg.norm(data["task_error"][-1].reshape(-1, 3), axis=1).max() < 5e-3


def test_non_finite_reference_holds_that_descriptor_only():
    controller = make_controller(config=_config("drake_diffik"))
    context = controller.CreateDefaultContext()
    targets = _targets_at(controller, controller.robot.q_neutral)
    k_right = controller.task_names.index("right_wrist")
    k_left = controller.task_names.index("left_wrist")
    targets[k_right] += [0.1, 0.0, 0.1]
    targets[k_left] = np.nan
    controller.get_reference_position_input_port().FixValue(context, targets.reshape(-1))
    controller.get_reference_velocity_input_port().FixValue(context, np.zeros(targets.size))
    Simulator(controller, context).AdvanceTo(1.0)
    q = controller.get_commanded_position_output_port().Eval(context)
    assert np.all(np.isfinite(q))
    achieved = _targets_at(controller, q)
    assert np.linalg.norm(achieved[k_right] - targets[k_right]) < 0.01
    error = controller.GetOutputPort("task_error").Eval(context).reshape(-1, 3)
    np.testing.assert_array_equal(error[k_left], 0.0)


def test_osqp_output_does_not_reach_stdout():
    """OSQP prints on solves without an active set; the controller must keep stdout clean."""
    code = (
        "import numpy as np\n"
        "from pydrake.systems.analysis import Simulator\n"
        "from cclik_drake.systems.constrained_clik import ConstrainedClikConfig\n"
        "from cclik_drake.core.methods import MethodConfig\n"
        "from cclik_drake.systems.controllers import make_controller\n"
        "c = make_controller(config=ConstrainedClikConfig(num_tasks=4, "
        "method=MethodConfig(name='drake_diffik')))\n"
        "ctx = c.CreateDefaultContext()\n"
        "k = c.kinematics; rc = k.robot_diagram.CreateDefaultContext()\n"
        "k.set_positions(rc, c.robot.q_neutral); x = k.task_positions(rc).reshape(-1)\n"
        "c.get_reference_position_input_port().FixValue(ctx, x)\n"
        "c.get_reference_velocity_input_port().FixValue(ctx, 0 * x)\n"
        "Simulator(c, ctx).AdvanceTo(0.1)\n"
        "print('done')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == "done", out.stdout[:300]


def test_runs_a_slice_via_run_scenario():
    from cclik_drake.run_summary import summarize
    from cclik_drake.runner import run_scenario

    scenario = Scenario()
    scenario.clik.method.name = "drake_diffik"
    scenario.clik.num_tasks = 4
    scenario.duration = 0.3
    scenario.reference.settle_time = 0.2
    result = run_scenario(scenario)
    record = result.record
    assert record.method == "drake_diffik"
    assert record.num_frames == pytest.approx(0.3 * 200 + 1, abs=2)
    assert np.all(record.w_diag == 1.0)
    summary = summarize(record)
    assert summary.penetrating_frames == 0
    assert summary.step_time_median > 0
    assert result.handles.controller.GetInputPort("reference_position").size() == 12


def test_runs_a_real_clip_slice(shared_motions):
    from cclik_drake.run_summary import summarize
    from cclik_drake.runner import run_scenario

    scenario = Scenario()
    scenario.motion = str(shared_motions / "cmu" / "02_05_punch_strike.bvh")
    scenario.clik.method.name = "drake_diffik"
    scenario.reference.start = 6.0
    scenario.duration = 1.5
    summary = summarize(run_scenario(scenario).record)
    assert summary.penetrating_frames == 0
    assert summary.rms_deviation < 0.05

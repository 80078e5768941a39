"""Turn a :class:`~cclik_drake.scenario.Scenario` into a Drake ``Diagram``.

    reference TrajectorySources -> ConstrainedClik -> (servo MultibodyPlant) -> Meshcat
                                        |                    |
                              KinematicsMonitor     KinematicsMonitor (measured)
                                        |                    |
                                  VectorLogSinks       VectorLogSinks
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    MatrixGain,
    TrajectorySource,
    VectorLogSink,
)
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from cclik_drake.controller_config import DRAKE_DIFFIK
from cclik_drake.exceptions import ConfigError, ModelError
from cclik_drake.model import (
    RobotModel,
    add_robot_model,
    load_robot_model,
    model_description,
)
from cclik_drake.motion.reference import ReferenceTrajectory
from cclik_drake.robot_builder import add_described_robot
from cclik_drake.scenario import Scenario, resolve_robot_model
from cclik_drake.systems.controller_base import JointPositionController
from cclik_drake.systems.controllers import make_controller
from cclik_drake.systems.kinematics_monitor import KinematicsMonitor

__all__ = [
    "ScenarioDiagram",
    "actuator_selector",
    "add_display_geometry",
    "build_scenario_diagram",
    "scale_controller_gains",
    "settle_initial_pose",
]


class ScenarioDiagram(NamedTuple):
    """A built scenario diagram and the handles a caller needs.

    Attributes:
        diagram: The built diagram (name ``cclik_scenario``).
        controller: The controller: ConstrainedClik, or DrakeDiffIk for method
            ``drake_diffik`` (same ports; system name ``constrained_clik`` or
            ``drake_diffik``).
        clik_robot: Handles of the controller's own plant and scene graph.
        servo_robot: Handles of the simulated servo plant, or None without servos.
        loggers: VectorLogSinks by name: ``q``, ``x_ref``, ``x``, ``pair_distance``,
            ``weights``, ``counters`` and, with servos, ``state_measured``,
            ``pair_distance_measured``, ``x_measured``.
        reference: The reference trajectory played by the sources.
        meshcat_visualizer: The illustration visualiser, or None.
    """

    diagram: Diagram
    controller: JointPositionController
    clik_robot: RobotModel
    servo_robot: RobotModel | None
    loggers: dict[str, VectorLogSink]
    reference: ReferenceTrajectory
    meshcat_visualizer: MeshcatVisualizer | None

    @property
    def clik(self) -> JointPositionController:
        """The former name of :attr:`controller`."""
        return self.controller


def settle_initial_pose(clik: JointPositionController, reference: ReferenceTrajectory,
                        settle_time: float) -> np.ndarray:
    """Run the controller on the reference's first frame (zero velocity) for a while.

    Returns the settled joint positions, used as the initial pose so a clip does not
    start with a large transient from the neutral pose.

    Args:
        clik: The controller (its default context's q is the starting point).
        reference: The reference; only its value at ``start_time`` is used.
        settle_time: Simulated settling time [s]; 0 returns the starting q.
    """
    from pydrake.systems.analysis import Simulator

    context = clik.CreateDefaultContext()
    q0 = context.get_discrete_state(0).get_value().copy()
    if settle_time <= 0:
        return q0
    x0 = reference.position.value(reference.start_time).reshape(-1)
    clik.get_reference_position_input_port().FixValue(context, x0)
    clik.get_reference_velocity_input_port().FixValue(context, np.zeros_like(x0))
    if clik.config.feedback_from_measured:
        # Settle on the internal state: feed the commanded state back as "measured".
        raise ModelError("settle_initial_pose needs feedback_from_measured=False")
    simulator = Simulator(clik, context)
    simulator.AdvanceTo(settle_time)
    return context.get_discrete_state(0).get_value().copy()


def actuator_selector(plant: MultibodyPlant) -> np.ndarray:
    """The (2 nu, 2 n) map from ``[q; v]`` (generalized order) to the PD desired state.

    Used as a ``MatrixGain`` between a controller's desired-state output and the servo
    plant's ``desired_state`` input port.

    Args:
        plant: The (finalized) servo plant; n = positions (= velocities), nu = actuators.
    """
    B = plant.MakeActuationMatrix()  # (nv, nu); a permutation for 1-DOF actuated joints
    nu = B.shape[1]
    n = plant.num_positions()
    S = np.zeros((2 * nu, 2 * n))
    S[:nu, :n] = B.T
    S[nu:, n:] = B.T
    return S


def scale_controller_gains(plant: MultibodyPlant, scale: float) -> None:
    """Multiply the PD gains (p and d) of every actuator with a controller by ``scale``.

    Must run before ``plant.Finalize()``; the gains come from the model's
    ``drake:controller_gains``. A ``scale`` of 1 leaves the plant untouched.

    Raises:
        ConfigError: ``scale`` is not a positive finite number.
    """
    if not np.isfinite(scale) or scale <= 0:
        raise ConfigError(f"servo.gain_scale must be a positive number, got {scale}")
    if scale == 1.0:
        return
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        if actuator.has_controller():
            gains = actuator.get_controller_gains()
            actuator.set_controller_gains(PdControllerGains(p=scale * gains.p,
                                                            d=scale * gains.d))


def add_display_geometry(
    builder: DiagramBuilder,
    model_path: str | os.PathLike[str],
) -> tuple[SceneGraph, MultibodyPositionToGeometryPose]:
    """Add a scene graph posed from the commanded q (no dynamics) for visualisation.

    Used when there is no servo plant whose scene graph could be shown instead; only
    the robot is drawn (not the scenario's obstacles).

    Args:
        builder: Receives the systems ``display_scene_graph`` and ``display_pose``.
        model_path: The robot (description or model file, see ``add_robot_model``).

    Returns:
        The scene graph and the pose converter; the caller connects the commanded
        positions to ``to_pose.get_input_port()``.
    """
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("display_scene_graph")
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_described_robot(plant, model_description(model_path))
    plant.Finalize()
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("display_pose")
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(plant.get_source_id()))
    return scene_graph, to_pose


def build_scenario_diagram(*, scenario: Scenario, reference: ReferenceTrajectory,
                           q_initial: np.ndarray | None = None,
                           meshcat: Meshcat | None = None) -> ScenarioDiagram:
    """Build the retargeting diagram of ``scenario`` playing ``reference``.

    Args:
        scenario: The scenario (model, method, task set, rate, servo, visualisation).
        reference: Task-descriptor references, in the scenario's task order.
        q_initial: Initial joint positions of controller and servo plant; default the
            model's neutral pose.
        meshcat: Meshcat instance; visualisation is added only when given and enabled.
    """
    scenario.validate()
    model_path = resolve_robot_model(scenario)
    builder = DiagramBuilder()
    # ConstrainedClik, or DrakeDiffIk for method "drake_diffik" (same ports).
    clik = builder.AddSystem(make_controller(config=scenario.clik, model_path=model_path,
                                             obstacles=scenario.obstacles,
                                             q_initial=q_initial))
    clik_robot = clik.robot
    clik.set_name(DRAKE_DIFFIK if scenario.clik.method.name == DRAKE_DIFFIK
                  else "constrained_clik")
    if tuple(reference.task_names) != clik.task_names:
        raise ModelError(f"reference descriptors {list(reference.task_names)} differ from "
                         f"the controller's task set {list(clik.task_names)}")
    period = clik.period
    n = clik_robot.plant.num_positions()

    position_source = builder.AddSystem(TrajectorySource(reference.position))
    position_source.set_name("reference_position")
    velocity_source = builder.AddSystem(TrajectorySource(reference.velocity))
    velocity_source.set_name("reference_velocity")
    builder.Connect(position_source.get_output_port(),
                    clik.get_reference_position_input_port())
    builder.Connect(velocity_source.get_output_port(),
                    clik.get_reference_velocity_input_port())

    monitor_diagram, monitor_robot = load_robot_model(model_path=model_path,
                                                      obstacles=scenario.obstacles)
    monitor = builder.AddSystem(KinematicsMonitor(robot_diagram=monitor_diagram,
                                                  robot=monitor_robot,
                                                  task_names=clik.task_names))
    monitor.set_name("commanded_monitor")
    builder.Connect(clik.get_commanded_position_output_port(), monitor.get_input_port())

    loggers: dict[str, VectorLogSink] = {}

    def log(name, port):
        sink = builder.AddSystem(VectorLogSink(port.size(), period))
        sink.set_name(f"log_{name}")
        builder.Connect(port, sink.get_input_port())
        loggers[name] = sink

    log("q", clik.get_commanded_position_output_port())
    log("x_ref", position_source.get_output_port())
    log("x", monitor.GetOutputPort("task_position"))
    log("pair_distance", monitor.GetOutputPort("pair_distance"))
    log("weights", clik.GetOutputPort("weights"))
    log("counters", clik.GetOutputPort("counters"))

    servo_robot = None
    illustration_scene_graph = None
    if scenario.servo.enabled:
        servo_robot = add_robot_model(builder, model_path=model_path,
                                      time_step=scenario.servo.time_step,
                                      obstacles=scenario.obstacles, finalize=False)
        plant = servo_robot.plant
        scale_controller_gains(plant, scenario.servo.gain_scale)
        plant.Finalize()
        servo_robot.validate()
        plant.set_name("servo_plant")
        if servo_robot.joint_names != clik_robot.joint_names:
            raise ModelError("servo plant joint order differs from the controller's")
        selector = builder.AddSystem(MatrixGain(actuator_selector(plant)))
        selector.set_name("desired_state_to_actuators")
        builder.Connect(clik.get_desired_state_output_port(), selector.get_input_port())
        builder.Connect(selector.get_output_port(),
                        plant.get_desired_state_input_port(servo_robot.model_instance))
        zero_feedforward = builder.AddSystem(ConstantVectorSource(
            np.zeros(plant.num_actuated_dofs())))
        zero_feedforward.set_name("zero_feedforward")
        builder.Connect(zero_feedforward.get_output_port(), plant.get_actuation_input_port())
        if scenario.clik.feedback_from_measured:
            builder.Connect(plant.get_state_output_port(),
                            clik.get_measured_state_input_port())
        measured_diagram, measured_robot = load_robot_model(model_path=model_path,
                                                            obstacles=scenario.obstacles)
        measured = builder.AddSystem(KinematicsMonitor(
            robot_diagram=measured_diagram, robot=measured_robot,
            task_names=clik.task_names, input_size=2 * n))
        measured.set_name("measured_monitor")
        builder.Connect(plant.get_state_output_port(), measured.get_input_port())
        log("state_measured", plant.get_state_output_port())
        log("pair_distance_measured", measured.GetOutputPort("pair_distance"))
        log("x_measured", measured.GetOutputPort("task_position"))
        illustration_scene_graph = servo_robot.scene_graph
    elif scenario.clik.feedback_from_measured:
        raise ModelError("clik.feedback_from_measured needs servo.enabled (a measured state)")

    visualizer = None
    if meshcat is not None and scenario.visualization.meshcat:
        if illustration_scene_graph is None:
            illustration_scene_graph, to_pose = add_display_geometry(builder, model_path)
            builder.Connect(clik.get_commanded_position_output_port(),
                            to_pose.get_input_port())
        params = MeshcatVisualizerParams(role=Role.kIllustration, prefix="illustration",
                                         publish_period=scenario.visualization.publish_period)
        visualizer = MeshcatVisualizer.AddToBuilder(builder, illustration_scene_graph,
                                                    meshcat, params)
        if scenario.visualization.show_collision:
            collision = MeshcatVisualizerParams(
                role=Role.kProximity, prefix="collision", visible_by_default=False,
                publish_period=scenario.visualization.publish_period)
            MeshcatVisualizer.AddToBuilder(builder, illustration_scene_graph, meshcat,
                                           collision)
        _add_overlay(builder, scenario, clik, position_source, monitor, meshcat)

    diagram = builder.Build()
    diagram.set_name("cclik_scenario")
    return ScenarioDiagram(diagram=diagram, controller=clik, clik_robot=clik_robot,
                           servo_robot=servo_robot, loggers=loggers, reference=reference,
                           meshcat_visualizer=visualizer)


def _add_overlay(builder, scenario, clik, position_source, monitor, meshcat) -> None:
    """Reference/achieved descriptor spheres and the closest-pair line, if available."""
    try:
        from cclik_drake.systems.meshcat_overlay import MeshcatOverlay
    except ModuleNotFoundError:
        return
    overlay = builder.AddSystem(MeshcatOverlay(
        meshcat=meshcat, task_names=clik.task_names,
        publish_period=scenario.visualization.publish_period))
    overlay.set_name("meshcat_overlay")
    builder.Connect(position_source.get_output_port(),
                    overlay.GetInputPort("reference_position"))
    builder.Connect(monitor.GetOutputPort("task_position"),
                    overlay.GetInputPort("achieved_position"))
    builder.Connect(monitor.GetOutputPort("closest_pair"),
                    overlay.GetInputPort("closest_pair"))

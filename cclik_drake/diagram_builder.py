"""Turn a :class:`~cclik_drake.scenario.Scenario` into a Drake ``Diagram``.

    reference TrajectorySources -> ConstrainedClik -> (servo MultibodyPlant) -> Meshcat
                                        |                    |
                              VectorLogSinks         VectorLogSinks
                              KinematicsMonitor     KinematicsMonitor (measured)

The monitors feed the Meshcat overlay; a run records their outputs at the logged
positions after the simulation (``KinematicsMonitor.outputs_at``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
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
    Obstacle,
    RobotModel,
    add_robot_model,
    load_robot_model,
    model_description,
)
from cclik_drake.motion.reference import ReferenceTrajectory
from cclik_drake.robot_builder import add_described_robot
from cclik_drake.scenario import Scenario, resolve_robot_model
from cclik_drake.systems.controller_base import JointPositionController
from cclik_drake.systems.controllers import (
    ControllerModel,
    load_controller_model,
    make_controller,
)
from cclik_drake.systems.kinematics_monitor import KinematicsMonitor

__all__ = [
    "ScenarioDiagram",
    "actuator_selector",
    "add_display_geometry",
    "add_meshcat",
    "add_monitor",
    "add_overlay",
    "add_servo",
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
        loggers: VectorLogSinks by name: ``q``, ``x_ref``, ``weights``, ``counters`` and,
            with servos, ``state_measured``. A run records ``x`` and ``pair_distance``
            (and ``x_measured``, ``pair_distance_measured``) from the monitors' outputs at
            the logged positions (``KinematicsMonitor.outputs_at``), not by loggers.
        reference: The reference trajectory played by the sources.
        meshcat_visualizer: The illustration visualiser, or None.
        commanded_monitor: The KinematicsMonitor of the commanded positions.
        measured_monitor: The KinematicsMonitor of the simulated robot, or None.
    """

    diagram: Diagram
    controller: JointPositionController
    clik_robot: RobotModel
    servo_robot: RobotModel | None
    loggers: dict[str, VectorLogSink]
    reference: ReferenceTrajectory
    meshcat_visualizer: MeshcatVisualizer | None
    commanded_monitor: KinematicsMonitor | None = None
    measured_monitor: KinematicsMonitor | None = None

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
    the robot is drawn (not the scenario's obstacles). It needs a plant of its own: the
    visualiser draws a SceneGraph of this diagram, and the controller's plant and scene
    graph belong to the controller's robot diagram (a Drake system is in one diagram
    only). Pass the run's loaded :class:`RobotDescription` as ``model_path`` so that
    only the model file is parsed again.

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
                           meshcat: Meshcat | None = None,
                           controller_model: ControllerModel | None = None
                           ) -> ScenarioDiagram:
    """Build the retargeting diagram of ``scenario`` playing ``reference``.

    The robot model is loaded once: the controller and the kinematics monitors share
    ``controller_model``. The servo plant and the display geometry are plants of this
    diagram and parse the model file again (a Drake system belongs to one diagram, and
    the controller's plant is in its own robot diagram, which is evaluated outside this
    one); they get the already loaded robot description.

    Args:
        scenario: The scenario (model, method, task set, rate, servo, visualisation).
        reference: Task-descriptor references, in the scenario's task order.
        q_initial: Initial joint positions of controller and servo plant; default the
            model's neutral pose.
        meshcat: Meshcat instance; visualisation is added only when given and enabled.
        controller_model: The run's controller robot model
            (:func:`~cclik_drake.systems.controllers.load_controller_model` of this
            scenario); None loads it.
    """
    scenario.validate()
    if controller_model is None:
        model_path = model_description(resolve_robot_model(scenario))
        controller_model = load_controller_model(config=scenario.clik, model_path=model_path,
                                                 obstacles=scenario.obstacles)
    else:
        model_path = controller_model.robot.description or resolve_robot_model(scenario)
    builder = DiagramBuilder()
    # ConstrainedClik, or DrakeDiffIk for method "drake_diffik" (same ports).
    clik = builder.AddSystem(make_controller(config=scenario.clik, q_initial=q_initial,
                                             model=controller_model))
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

    # The monitors share the controller's robot model (for DrakeDiffIk, its collision
    # checker's RobotDiagram; each system keeps its own contexts).
    shared_model = (controller_model.robot_diagram, controller_model.robot)
    monitor = add_monitor(builder, model_path=model_path, obstacles=scenario.obstacles,
                          task_names=clik.task_names, name="commanded_monitor",
                          input_port=clik.get_commanded_position_output_port(),
                          robot_model=shared_model)

    loggers: dict[str, VectorLogSink] = {}

    def log(name, port):
        sink = builder.AddSystem(VectorLogSink(port.size(), period))
        sink.set_name(f"log_{name}")
        builder.Connect(port, sink.get_input_port())
        loggers[name] = sink

    # The monitors' outputs are recorded after the run, from the logged positions
    # (KinematicsMonitor.outputs_at: the same numbers without a logger or a port
    # evaluation per step).
    log("q", clik.get_commanded_position_output_port())
    log("x_ref", position_source.get_output_port())
    log("weights", clik.GetOutputPort("weights"))
    log("counters", clik.GetOutputPort("counters"))

    servo_robot = None
    measured = None
    illustration_scene_graph = None
    if scenario.servo.enabled:
        servo_robot = add_servo(builder, scenario=scenario, model_path=model_path,
                                controller=clik)
        plant = servo_robot.plant
        measured = add_monitor(builder, model_path=model_path, obstacles=scenario.obstacles,
                               task_names=clik.task_names, name="measured_monitor",
                               input_port=plant.get_state_output_port(), input_size=2 * n,
                               robot_model=shared_model)
        log("state_measured", plant.get_state_output_port())
        illustration_scene_graph = servo_robot.scene_graph
    elif scenario.clik.feedback_from_measured:
        raise ModelError("clik.feedback_from_measured needs servo.enabled (a measured state)")

    visualizer = None
    if meshcat is not None and scenario.visualization.meshcat:
        visualizer = add_meshcat(builder, scenario=scenario, meshcat=meshcat,
                                 model_path=model_path, controller=clik,
                                 scene_graph=illustration_scene_graph)
        add_overlay(builder, scenario=scenario, meshcat=meshcat, task_names=clik.task_names,
                    reference_position=position_source.get_output_port(), monitor=monitor)

    diagram = builder.Build()
    diagram.set_name("cclik_scenario")
    return ScenarioDiagram(diagram=diagram, controller=clik, clik_robot=clik_robot,
                           commanded_monitor=monitor, measured_monitor=measured,
                           servo_robot=servo_robot, loggers=loggers, reference=reference,
                           meshcat_visualizer=visualizer)


def add_monitor(builder: DiagramBuilder, *, model_path, obstacles: Sequence[Obstacle],
                task_names: Sequence[str], name: str, input_port: OutputPort,
                input_size: int | None = None,
                robot_model: tuple[Diagram, RobotModel] | None = None) -> KinematicsMonitor:
    """Add a :class:`KinematicsMonitor` fed by ``input_port``.

    Args:
        builder: Receives the monitor, named ``name``.
        model_path: The robot (description or model file, see ``add_robot_model``).
        obstacles: The scenario's obstacles.
        task_names: Descriptors whose positions it outputs.
        name: System name (``commanded_monitor``, ``measured_monitor``).
        input_port: Joint positions (n) or, with ``input_size`` 2n, the state ``[q; v]``.
        input_size: Size of its input; default the number of positions.
        robot_model: An already loaded ``(robot diagram, robot)`` of the same model and
            obstacles to share (each system keeps its own contexts); None loads one.
    """
    robot_diagram, robot = robot_model or load_robot_model(model_path=model_path,
                                                           obstacles=obstacles)
    kwargs = {} if input_size is None else {"input_size": input_size}
    monitor = builder.AddSystem(KinematicsMonitor(robot_diagram=robot_diagram, robot=robot,
                                                  task_names=task_names, **kwargs))
    monitor.set_name(name)
    builder.Connect(input_port, monitor.get_input_port())
    return monitor


def add_servo(builder: DiagramBuilder, *, scenario: Scenario, model_path,
              controller: JointPositionController) -> RobotModel:
    """Add the simulated servo plant tracking the controller's ``desired_state``.

    Its PD gains are scaled by ``scenario.servo.gain_scale``, its feed-forward torque is
    zero, and with ``clik.feedback_from_measured`` its state closes the controller's loop.

    The servo plant is a plant of its own, parsed from the model file again: it is a
    discrete plant with PD servos that must be in ``builder``'s diagram, while the
    controller's (continuous) plant belongs to the controller's robot diagram, and a
    Drake system belongs to one diagram only. Pass the run's loaded
    :class:`RobotDescription` as ``model_path`` so the description is not read again.

    Returns:
        The servo plant's handles (plant named ``servo_plant``).

    Raises:
        ModelError: The servo plant's joint order differs from the controller's.
    """
    servo_robot = add_robot_model(builder, model_path=model_path,
                                  time_step=scenario.servo.time_step,
                                  obstacles=scenario.obstacles, finalize=False)
    plant = servo_robot.plant
    scale_controller_gains(plant, scenario.servo.gain_scale)
    plant.Finalize()
    servo_robot.validate()
    plant.set_name("servo_plant")
    if servo_robot.joint_names != controller.robot.joint_names:
        raise ModelError("servo plant joint order differs from the controller's")
    selector = builder.AddSystem(MatrixGain(actuator_selector(plant)))
    selector.set_name("desired_state_to_actuators")
    builder.Connect(controller.get_desired_state_output_port(), selector.get_input_port())
    builder.Connect(selector.get_output_port(),
                    plant.get_desired_state_input_port(servo_robot.model_instance))
    zero_feedforward = builder.AddSystem(ConstantVectorSource(
        np.zeros(plant.num_actuated_dofs())))
    zero_feedforward.set_name("zero_feedforward")
    builder.Connect(zero_feedforward.get_output_port(), plant.get_actuation_input_port())
    if scenario.clik.feedback_from_measured:
        builder.Connect(plant.get_state_output_port(),
                        controller.get_measured_state_input_port())
    return servo_robot


def add_meshcat(builder: DiagramBuilder, *, scenario: Scenario, meshcat: Meshcat, model_path,
                controller: JointPositionController,
                scene_graph: SceneGraph | None) -> MeshcatVisualizer:
    """Add the Meshcat visualisers: illustration and, with
    ``visualization.show_collision``, the (hidden) proximity geometry.

    Args:
        scene_graph: The servo plant's scene graph, or None: the robot is then drawn
            posed from the commanded positions (:func:`add_display_geometry`).

    Returns:
        The illustration visualiser.
    """
    if scene_graph is None:
        scene_graph, to_pose = add_display_geometry(builder, model_path)
        builder.Connect(controller.get_commanded_position_output_port(),
                        to_pose.get_input_port())
    params = MeshcatVisualizerParams(role=Role.kIllustration, prefix="illustration",
                                     publish_period=scenario.visualization.publish_period)
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    if scenario.visualization.show_collision:
        collision = MeshcatVisualizerParams(
            role=Role.kProximity, prefix="collision", visible_by_default=False,
            publish_period=scenario.visualization.publish_period)
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, collision)
    return visualizer


def add_overlay(builder: DiagramBuilder, *, scenario: Scenario, meshcat: Meshcat,
                task_names: Sequence[str], reference_position: OutputPort,
                monitor: KinematicsMonitor) -> None:
    """Reference/achieved descriptor spheres and the closest-pair line, if available.

    Args:
        reference_position: The stacked reference positions (3 nt).
        monitor: The commanded-pose monitor (achieved positions, closest pair).
    """
    try:
        from cclik_drake.systems.meshcat_overlay import MeshcatOverlay
    except ModuleNotFoundError:
        return
    overlay = builder.AddSystem(MeshcatOverlay(
        meshcat=meshcat, task_names=task_names,
        publish_period=scenario.visualization.publish_period))
    overlay.set_name("meshcat_overlay")
    builder.Connect(reference_position, overlay.GetInputPort("reference_position"))
    builder.Connect(monitor.GetOutputPort("task_position"),
                    overlay.GetInputPort("achieved_position"))
    builder.Connect(monitor.GetOutputPort("closest_pair"),
                    overlay.GetInputPort("closest_pair"))

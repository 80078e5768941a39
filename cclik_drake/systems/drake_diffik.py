"""Drake's own ``DifferentialInverseKinematicsSystem`` as a drop-in for ConstrainedClik
(``docs/method.md`` (M36)).

The ``drake_diffik`` method: the same model, task frames, references, checked pairs,
controller rate and joint-state integration as :class:`ConstrainedClik`, but the joint
velocity comes from Drake's QP-based differential IK (OSQP) with hard constraints
instead of the paper's weighted pseudo-inverse:

.. math::

    \\min_{v} \\; G \\lVert S (V_d - J v) \\rVert^2
      + \\lVert P (v - k_p (q_{nom} - q)) \\rVert^2
    \\quad \\text{s.t.} \\quad
    \\underline{v}(q) \\le v \\le \\overline{v}(q), \\quad
    \\phi_j + \\frac{\\partial \\phi_j}{\\partial q} v \\, \\Delta t \\ge \\phi_s
    \\;\\; \\forall j: \\phi_j < d_{infl}

(``LeastSquaresCost`` with position-only axis masks ``S``, ``JointCenteringCost`` in the
null space ``P`` of ``S J``, ``JointVelocityLimitConstraint`` and ``CollisionConstraint``
through a ``SceneGraphCollisionChecker`` restricted to the checked pairs).
"""

# No ``from __future__ import annotations`` here: ``yaml_load_typed`` reads the field
# types of :class:`DrakeDiffIkConfig` at run time and needs real types, not strings.

import contextlib
import ctypes
import logging
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from pydrake.common import Parallelism
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsSystem
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.tree import BodyIndex
from pydrake.planning import (
    DofMask,
    JointLimits,
    RobotDiagram,
    RobotDiagramBuilder,
    SceneGraphCollisionChecker,
)
from pydrake.systems.framework import (
    BasicVector,
    BusValue,
    Context,
    State,
    ValueProducer,
)

from cclik_drake.controller_config import (
    COMMAND_MODES,
    DRAKE_DIFFIK,
    NOMINAL_POSTURES,
    ConstrainedClikConfig,
    DrakeDiffIkConfig,
)
from cclik_drake.exceptions import ModelError

# The helpers below are what add_robot_model does to a plant around Finalize.
# RobotDiagramBuilder owns its plant, so add_robot_model itself cannot be used; sharing
# its helpers keeps this controller's robot identical to everyone else's.
from cclik_drake.model import (
    Obstacle,
    RobotModel,
    add_obstacles,
    finish_robot_model,
    model_description,
)
from cclik_drake.robot_builder import add_described_robot
from cclik_drake.robot_description import RobotDescription
from cclik_drake.systems.controller_base import JointPositionController

__all__ = [
    "COMMAND_MODES",
    "DRAKE_DIFFIK",
    "NOMINAL_POSTURES",
    "DrakeDiffIk",
    "DrakeDiffIkConfig",
    "load_collision_checker_model",
    "make_diffik_collision_checker",
    "make_diffik_system",
]

_log = logging.getLogger(__name__)

# Position-only axis mask of a goal frame: [wx, wy, wz, vx, vy, vz].
_POSITION_MASK = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
# Stand-in for "no limit" where Drake needs a finite number [m/s or rad/s].
_UNLIMITED_SPEED = 1e3


@contextlib.contextmanager
def _quiet_drake_info() -> Iterator[None]:
    """Hide Drake's INFO messages (e.g. the checker's context allocation) for a moment."""
    drake_logger = logging.getLogger("drake")
    level = drake_logger.level
    drake_logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        drake_logger.setLevel(level)


class _CStdoutSilencer:
    """Discards what C code prints to the process's stdout while active.

    OSQP 1.0 prints "Polishing not needed - no active set detected at optimal point" on
    every solve without an active constraint, regardless of its ``verbose`` setting
    (osqp/osqp#785), and Drake's differential IK gives no way to turn polishing off.
    Around each solve, file descriptor 1 is pointed at ``/dev/null`` and the C stdio
    buffer flushed before it is restored, so only that output is dropped.
    """

    def __init__(self) -> None:
        try:
            self._libc = ctypes.CDLL(None)
            self._devnull = os.open(os.devnull, os.O_WRONLY)
        except OSError:  # pragma: no cover - no libc / no /dev/null: print instead
            self._libc = None
            self._devnull = -1

    @contextlib.contextmanager
    def active(self) -> Iterator[None]:
        """Context manager: C-level stdout is discarded inside."""
        if self._libc is None:
            yield
            return
        try:
            sys.stdout.flush()
        except (AttributeError, ValueError):
            pass
        saved = os.dup(1)
        os.dup2(self._devnull, 1)
        try:
            yield
        finally:
            self._libc.fflush(None)
            os.dup2(saved, 1)
            os.close(saved)


_silencer: _CStdoutSilencer | None = None


def _stdout_silencer() -> _CStdoutSilencer:
    """The process's one silencer (one ``/dev/null`` descriptor, however many systems)."""
    global _silencer
    if _silencer is None:
        _silencer = _CStdoutSilencer()
    return _silencer


def load_collision_checker_model(
    *, model_path: str | Path | RobotDescription | None = None, obstacles: Sequence[Obstacle] = ()
) -> tuple[RobotDiagram, RobotModel]:
    """Build a ``RobotDiagram`` (plant + scene graph) of the robot for a collision checker.

    The same model, obstacles and descriptor frames as
    :func:`cclik_drake.model.load_robot_model`, built with ``RobotDiagramBuilder``
    because ``SceneGraphCollisionChecker`` requires a ``RobotDiagram``.

    Args:
        model_path: SDFormat/URDF file; ``None`` for the bundled ``asimo.sdf``.
        obstacles: Environment geometry welded to the world.

    Returns:
        ``(robot_diagram, robot_model)``.

    Raises:
        ModelError: Missing or unparsable model, or a model lacking a task frame.
        ConfigError: An invalid obstacle.
    """
    description = model_description(model_path)
    builder = RobotDiagramBuilder(time_step=0.0)
    plant = builder.plant()
    instance, frame_names = add_described_robot(plant, description, parser=builder.parser())
    add_obstacles(plant, obstacles)
    plant.Finalize()
    robot = RobotModel(plant=plant, scene_graph=builder.scene_graph(), model_instance=instance,
                       model_path=description.model_file(), description=description,
                       frame_names=frame_names)
    finish_robot_model(robot)
    diagram = builder.Build()
    diagram.set_name("drake_diffik_robot")
    return diagram, robot


def _restrict_to_checked_pairs(checker: SceneGraphCollisionChecker, robot: RobotModel) -> None:
    """Filter every body pair of the checker except those of the robot's checked pairs.

    The checker works on body pairs; SceneGraph's own geometry filters still apply
    inside them, so the geometry pairs it reports are exactly ``robot.collision_pairs``.

    Raises:
        ModelError: A checked pair is one the checker always filters (e.g. welded bodies).
    """
    plant = robot.plant
    nb = plant.num_bodies()
    wanted = set()

    def body(name: str) -> int:
        if name == "world":
            return int(plant.world_body().index())
        return int(plant.GetBodyByName(name, robot.model_instance).index())

    for pair in robot.collision_pairs:
        a, b = body(pair.body_a), body(pair.body_b)
        wanted.add((min(a, b), max(a, b)))
    matrix = np.ones((nb, nb), dtype=int)
    np.fill_diagonal(matrix, -1)
    for a, b in wanted:
        matrix[a, b] = matrix[b, a] = 0
    nominal = checker.GetNominalFilteredCollisionMatrix()
    forced = [(a, b) for a, b in wanted if nominal[a, b] != 0]
    if forced:
        names = [f"{plant.get_body(BodyIndex(a)).name()}-{plant.get_body(BodyIndex(b)).name()}"
                 for a, b in forced]
        raise ModelError(f"the collision checker always filters checked body pairs {names}")
    # Entries the checker filters nominally (welds, adjacency) must stay filtered.
    matrix = np.where(nominal != 0, nominal, matrix)
    checker.SetCollisionFilterMatrix(matrix)


def make_diffik_collision_checker(
    *, model_path: str | Path | None = None, obstacles: Sequence[Obstacle] = ()
) -> tuple[SceneGraphCollisionChecker, RobotModel]:
    """The ``SceneGraphCollisionChecker`` of ``drake_diffik``, restricted to the checked pairs.

    Its ``model()`` is the robot's ``RobotDiagram`` (:func:`load_collision_checker_model`)
    and ``robot`` holds that diagram's plant.

    Raises:
        ModelError: As :func:`load_collision_checker_model`, or a checked pair that the
            checker always filters.
    """
    robot_diagram, robot = load_collision_checker_model(model_path=model_path,
                                                        obstacles=obstacles)
    with _quiet_drake_info():
        checker = SceneGraphCollisionChecker(
            model=robot_diagram, robot_model_instances=[robot.model_instance],
            edge_step_size=0.05, env_collision_padding=0.0, self_collision_padding=0.0,
            implicit_context_parallelism=Parallelism(False))
    _restrict_to_checked_pairs(checker, robot)
    return checker, robot


def make_diffik_system(cfg: DrakeDiffIkConfig, *, checker: SceneGraphCollisionChecker,
                       robot: RobotModel, frame_names: Sequence[str], time_step: float,
                       joint_velocity_limit_scale: float
                       ) -> DifferentialInverseKinematicsSystem:
    """Drake's ``DifferentialInverseKinematicsSystem`` with the ``drake_diffik`` recipe
    (``docs/method.md`` (M36)).

    Args:
        cfg: The recipe.
        checker: From :func:`make_diffik_collision_checker`.
        robot: The checker's robot handles.
        frame_names: Scoped names of the goal (task) frames, in the task order.
        time_step: Controller period [s].
        joint_velocity_limit_scale: Multiplier on the model's velocity limits (0: none).
    """
    DiffIk = DifferentialInverseKinematicsSystem
    masks = {name: _POSITION_MASK for name in frame_names}
    recipe = DiffIk.Recipe()
    recipe.AddIngredient(DiffIk.LeastSquaresCost(DiffIk.LeastSquaresCost.Config(
        cartesian_qp_weight=cfg.cartesian_qp_weight, cartesian_axis_masks=masks)))
    recipe.AddIngredient(DiffIk.JointCenteringCost(DiffIk.JointCenteringCost.Config(
        posture_gain=cfg.posture_gain, cartesian_axis_masks=masks)))
    plant = robot.plant
    limits = JointLimits(plant)
    scale = joint_velocity_limit_scale
    v_upper = np.asarray(limits.velocity_upper(), dtype=float)
    v_lower = np.asarray(limits.velocity_lower(), dtype=float)
    if scale > 0:
        v_upper, v_lower = scale * v_upper, scale * v_lower
    else:  # 0 disables the limit (as in ConstrainedClik); Drake needs finite numbers
        v_upper = np.full_like(v_upper, _UNLIMITED_SPEED)
        v_lower = -v_upper
    limits = JointLimits(limits.position_lower(), limits.position_upper(), v_lower,
                         v_upper, limits.acceleration_lower(),
                         limits.acceleration_upper())
    recipe.AddIngredient(DiffIk.JointVelocityLimitConstraint(
        DiffIk.JointVelocityLimitConstraint.Config(
            min_margin=cfg.joint_limit_min_margin,
            influence_margin=cfg.joint_limit_influence_margin), limits))
    recipe.AddIngredient(DiffIk.CollisionConstraint(DiffIk.CollisionConstraint.Config(
        safety_distance=cfg.safety_distance, influence_distance=cfg.influence_distance)))
    limit = np.concatenate([np.full(3, _UNLIMITED_SPEED), np.full(3, cfg.pose_speed_limit)])
    return DiffIk(recipe=recipe, task_frame=plant.world_frame().scoped_name().to_string(),
                  collision_checker=checker, active_dof=DofMask(plant.num_positions(), True),
                  time_step=time_step, K_VX=cfg.pose_gain,
                  Vd_TG_limit=SpatialVelocity(limit))


class DrakeDiffIk(JointPositionController):
    """Drake's ``DifferentialInverseKinematicsSystem`` with the ports of ConstrainedClik
    (``docs/method.md`` (M36)).

    Every ``1/rate`` seconds it forms the task command of every descriptor frame
    (``V_d = ẋ_r + K (x_r − x)``, translation only, the same command and gains
    ``K`` as :class:`ConstrainedClik`), solves Drake's differential-IK QP for the joint
    velocity at its joint state ``q``, limits the velocity uniformly to the model's
    limits (as ConstrainedClik does; the QP already respects them up to OSQP's
    tolerance), integrates ``q ← q + q̇/rate`` and clamps ``q`` to the joint limits
    (counted in ``clamp_count``). A failed QP makes Drake command zero velocity; such
    steps are counted in ``fallback_count``. A descriptor whose reference is NaN/inf is
    held where it is for that step, as in ConstrainedClik.

    The recipe (:class:`DrakeDiffIkConfig`) is a ``LeastSquaresCost`` on the task frames
    with position-only axis masks (weight ``cartesian_qp_weight``), a
    ``JointCenteringCost`` towards ``nominal_posture`` in the null space (needed in the
    under-constrained 4-task case), a ``JointVelocityLimitConstraint`` on the model's
    velocity limits times ``joint_velocity_limit_scale`` and a ``CollisionConstraint``
    (``safety_distance``, ``influence_distance``) through a ``SceneGraphCollisionChecker``
    whose body pairs are restricted to the checked pairs of :class:`RobotModel`.

    Tuning, as a user would do it (each choice checked on the six shared clips, 8 and 4
    tasks): the command reuses the CLIK gains (20 1/s) with the reference velocity as
    feed-forward, so the comparison isolates the solver (Drake's own "pose" command,
    K_VX (x_r − x)/Δt without feed-forward, tracked worse: up to 26 cm RMS instead of
    8 cm on the DeepMimic dance); Drake's recommended 100:1 primary:secondary cost
    ratio (1:1 let the posture term cost up to 3 cm RMS in the 4-task case); the
    JointCenteringCost pulls towards the settled initial pose ("current", i.e. a
    minimum-norm null-space velocity, drifted: 9.6 vs 5.9 cm on a 4-task dance;
    "neutral" was within 0.5 cm of "initial"); the influence distance equals the
    weighting method's 0.15 m; a 2 mm safety distance (0 leaves sub-millimetre
    penetrations from the linearisation and OSQP's tolerance).

    The internal DiffIK system has its own context, kept in a scratch cache entry of
    this system's context (never a Python attribute), so contexts do not share state.

    .. pydrake_system::

        name: DrakeDiffIk
        input_ports:
        - reference_position
        - reference_velocity
        - measured_state (only with feedback_from_measured)
        output_ports:
        - commanded_position
        - commanded_velocity
        - desired_state
        - pair_distance
        - weights
        - task_error
        - counters

    Ports are those of :class:`ConstrainedClik`, except: ``pair_distance`` is the signed
    distance of every checked pair at the commanded ``q`` (computed on demand, outside
    the timed step), and ``weights`` is all ones (there is no weighting matrix).
    ``counters`` is ``[steps, clamp_count, fallback_count, step_time_s]`` with
    ``fallback_count`` the steps where the QP failed.

    Args:
        config: Controller parameters (rate, task set, gains, velocity-limit scale,
            ``drake_diffik`` recipe); ``config.method.name`` should be ``drake_diffik``.
        model_path: Robot model; default the bundled model.
        obstacles: Environment obstacles welded to the world.
        q_initial: (n,) initial joint positions; default the model's neutral pose.
        checker_model: A checker and its robot from :func:`make_diffik_collision_checker`
            to share (e.g. with the run's settling controller; each system keeps its own
            contexts); None makes one from ``model_path`` and ``obstacles``.
    """

    # The shared warnings and debug messages keep this module's logger name.
    _log = _log

    def __init__(self, *, config: ConstrainedClikConfig | None = None,
                 model_path: str | Path | RobotDescription | None = None,
                 obstacles: Sequence[Obstacle] = (),
                 q_initial: np.ndarray | None = None,
                 checker_model: tuple[SceneGraphCollisionChecker, RobotModel] | None = None
                 ) -> None:
        if config is None:
            config = ConstrainedClikConfig()
            config.method.name = DRAKE_DIFFIK
        config.validate()

        checker, robot = checker_model or make_diffik_collision_checker(
            model_path=model_path, obstacles=obstacles)
        robot_diagram = checker.model()
        super().__init__(config=config, robot_diagram=robot_diagram, robot=robot,
                         q_initial=q_initial)
        self._diffik_config = config.drake_diffik
        self._checker = checker  # keeps the checker (and its RobotDiagram) alive
        self._robot_diagram = robot_diagram
        self._gains = self._descriptor_gains()  # (nt,) [1/s]
        self._q_neutral = np.asarray(robot.q_neutral, dtype=float)

        self._frame_names = [robot.task_frames[name].scoped_name().to_string()
                             for name in self._task_names]
        self._diffik = self._make_diffik_system(checker, robot)
        self._silencer = _stdout_silencer()

        self._declare_joint_state()  # q (state 0: settle_initial_pose reads it), q̇
        self._nominal_index = self.DeclareDiscreteState(self._q_initial)
        self._declare_task_state()  # task error, counters

        self._declare_inputs_and_robot_contexts(robot_diagram)
        # Scratch storage (no inputs, never invalidated): the DiffIK system's context,
        # whose input ports are fixed anew at every update.
        self._diffik_context_scratch = self.DeclareCacheEntry(
            description="DifferentialInverseKinematicsSystem context (scratch)",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(self._diffik.CreateDefaultContext()),
                calc=lambda context, value: None),
            prerequisites_of_calc={self.nothing_ticket()},
        )

        self._declare_joint_outputs()  # commanded_position, commanded_velocity, desired_state
        self.DeclareVectorOutputPort(
            "pair_distance", self._np, self._calc_pair_distance,
            prerequisites_of_calc={self.discrete_state_ticket(self._q_index)})
        self.DeclareVectorOutputPort("weights", self._n, self._calc_weights,
                                     prerequisites_of_calc={self.nothing_ticket()})
        self._declare_task_outputs()  # task_error, counters

        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)

    def _make_diffik_system(self, checker: SceneGraphCollisionChecker,
                            robot: RobotModel) -> DifferentialInverseKinematicsSystem:
        return make_diffik_system(
            self._diffik_config, checker=checker, robot=robot, frame_names=self._frame_names,
            time_step=self._dt,
            joint_velocity_limit_scale=self._config.joint_velocity_limit_scale)

    # -- accessors (the shared ones are in JointPositionController) ------------------
    @property
    def robot(self) -> RobotModel:
        """The controller's robot handles (plant of the collision checker's RobotDiagram)."""
        return self._robot

    @property
    def collision_checker(self) -> SceneGraphCollisionChecker:
        """The checker used by the CollisionConstraint."""
        return self._checker

    @property
    def diffik_system(self) -> DifferentialInverseKinematicsSystem:
        """The wrapped Drake system (evaluated in this system's own scratch context)."""
        return self._diffik

    def set_initial_positions(self, context: Context, q: np.ndarray) -> None:
        """Set the joint state ``q`` (n,) in ``context``; it is also the "initial" posture."""
        super().set_initial_positions(context, q)  # clamps q to the joint limits
        q = context.get_discrete_state(self._q_index).get_value()
        context.get_mutable_discrete_state(self._nominal_index).SetFromVector(q)

    # -- calculations ----------------------------------------------------------------
    def _calc_pair_distance(self, context: Context, output: BasicVector) -> None:
        robot_context = self._robot_context_cache.Eval(context)
        pairs = self._kin.pair_distances(robot_context, jacobian_distance=-np.inf,
                                         jacobians=False)
        output.SetFromVector(pairs.distance)

    def _calc_weights(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(np.ones(self._n))

    def _task_command(self, x: np.ndarray, x_ref: np.ndarray,
                      x_dot_ref: np.ndarray) -> BusValue:
        """BusValue of desired velocities ("velocity") or poses ("pose") per goal frame."""
        bus = BusValue()
        if self._diffik_config.command == "pose":
            for k, frame_name in enumerate(self._frame_names):
                bus.Set(frame_name, AbstractValue.Make(RigidTransform(x_ref[k])))
            return bus
        v = x_dot_ref + self._gains[:, None] * (x_ref - x)  # (nt, 3) [m/s]
        zero = np.zeros(3)
        for k, frame_name in enumerate(self._frame_names):
            bus.Set(frame_name, AbstractValue.Make(SpatialVelocity(zero, v[k])))
        return bus

    def _update(self, context: Context, state: State) -> None:
        started = time.perf_counter()
        q, robot_context, x_ref, x_dot_ref = self._read_step_inputs(context)
        x = self._kin.task_positions(robot_context)  # (nt, 3)
        # As in ConstrainedClik: a descriptor with a non-finite reference position is held
        # where it is (no error, no feed-forward); a non-finite velocity alone drops the
        # feed-forward; the other descriptors and the constraints keep acting.
        x_ref = x_ref.reshape(-1, 3)
        x_dot_ref = x_dot_ref.reshape(-1, 3)
        finite = self._check_references(context.get_time(), x_ref, x_dot_ref)
        if finite is not None:
            position_ok, ok = finite  # (nt,) each
            x_ref = np.where(position_ok[:, None], x_ref, x)
            x_dot_ref = np.where(ok[:, None], x_dot_ref, 0.0)
        error = (x_ref - x).reshape(-1)
        bus = self._task_command(x, x_ref, x_dot_ref)
        qdot = self._solve(context, q, bus)
        fallback = False
        if not np.any(qdot) and np.any(error):
            fallback = True  # Drake returns exactly zero when the QP fails
            _log.debug("drake_diffik QP failed at t=%.4f", context.get_time())
        self._finish_step(context, state, started=started, q=q, qdot=qdot, error=error,
                          fallback=fallback)

    def _solve(self, context: Context, q: np.ndarray, bus: BusValue) -> np.ndarray:
        """Evaluate the wrapped DiffIK system at ``q`` for the command ``bus``."""
        diffik = self._diffik
        diffik_context = self._diffik_context_scratch.Eval(context)
        posture = self._diffik_config.nominal_posture
        if posture == "current":
            nominal = q
        elif posture == "neutral":
            nominal = self._q_neutral
        else:
            nominal = context.get_discrete_state(self._nominal_index).get_value()
        diffik.get_input_port_position().FixValue(diffik_context, q)
        diffik.get_input_port_nominal_posture().FixValue(diffik_context, nominal)
        if self._diffik_config.command == "pose":
            diffik.get_input_port_desired_cartesian_poses().FixValue(diffik_context, bus)
        else:
            diffik.get_input_port_desired_cartesian_velocities().FixValue(diffik_context, bus)
        with self._silencer.active():
            v = diffik.get_output_port_commanded_velocity().Eval(diffik_context)
        v = np.asarray(v, dtype=float).copy()
        return v if np.all(np.isfinite(v)) else np.zeros(self._n)

"""The part of the two fixed-rate IK controllers (:class:`ConstrainedClik`,
:class:`DrakeDiffIk`) that does not depend on how the joint velocity is computed."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    InputPort,
    LeafSystem,
    OutputPort,
    State,
    ValueProducer,
)

from cclik_drake.controller_config import ConstrainedClikConfig
from cclik_drake.core.clik import limit_joint_velocity
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import RobotModel
from cclik_drake.systems.robot_kinematics import RobotKinematics

__all__ = ["JointPositionController"]

# Overshoot beyond a joint limit that counts as a last-resort clamp [rad or m]. Smaller
# ones are still clamped but not counted: a weighted joint resting at its limit creeps
# by ~1e-10 per step (its weight is capped, not infinite), which is rounding, not a
# constraint violation (the same tolerance as RUN.npz's limit check).
_CLAMP_COUNT_TOLERANCE = 1e-9


class JointPositionController(LeafSystem):
    """Base of the controllers that integrate joint positions ``q`` at a fixed rate.

    It holds what :class:`~cclik_drake.systems.constrained_clik.ConstrainedClik` and
    :class:`~cclik_drake.systems.drake_diffik.DrakeDiffIk` share: the discrete state
    ``q`` (state 0), ``q̇``, the task error and the counters; the input ports
    ``reference_position``, ``reference_velocity`` and (with ``feedback_from_measured``)
    ``measured_state``; the cache entries of the controller's robot context at ``q`` and
    at the measured ``q``; the output ports ``commanded_position``,
    ``commanded_velocity``, ``desired_state``, ``task_error`` and ``counters``; the
    accessors; the rate-limited warning about non-finite references; and the end of
    every update (:meth:`_finish_step`: uniform joint-velocity limit, explicit Euler
    step ``q ← q + q̇/rate``, clamp to the joint limits, counters).

    A subclass validates its config, calls ``__init__``, then declares its state and
    ports through the ``_declare_*`` helpers, its own declarations in between, so each
    controller keeps its own port and state order; its ``_update`` computes ``q̇`` from
    :meth:`_read_step_inputs` and hands it to :meth:`_finish_step`.

    Args:
        config: The validated controller parameters.
        robot_diagram: Built diagram of the controller's plant + scene graph.
        robot: Handles of that diagram's robot.
        q_initial: (n,) initial joint positions; default the model's neutral pose.

    Raises:
        ConfigError: ``q_initial`` is not n finite numbers.
    """

    #: Logger of the subclass's module (the warnings keep their logger name).
    _log: logging.Logger = logging.getLogger(__name__)

    def __init__(self, *, config: ConstrainedClikConfig, robot_diagram: Diagram,
                 robot: RobotModel, q_initial: np.ndarray | None) -> None:
        super().__init__()
        self._config = config
        self._robot = robot
        self._task_names = config.resolved_task_names()
        self._kin = RobotKinematics(robot_diagram, robot, self._task_names)
        n = robot.plant.num_positions()
        nt = len(self._task_names)
        self._n, self._nt, self._np = n, nt, len(robot.collision_pairs)
        self._dt = 1.0 / config.rate
        self._last_reference_warning = -np.inf  # [s] see _warn_non_finite_reference
        scale = config.joint_velocity_limit_scale
        self._qdot_max = robot.v_limit * scale if scale > 0 else None
        self._q_lower = np.asarray(robot.q_lower, dtype=float)
        self._q_upper = np.asarray(robot.q_upper, dtype=float)
        q0 = np.asarray(robot.q_neutral if q_initial is None else q_initial, dtype=float)
        if q0.shape != (n,) or not np.all(np.isfinite(q0)):
            raise ConfigError(f"q_initial must be {n} finite joint positions, got {q0}")
        self._q_initial = np.clip(q0, self._q_lower, self._q_upper)
        self._measured_state: InputPort | None = None

    # -- declarations (called by the subclass, in its port and state order) ----------
    def _descriptor_gains(self) -> np.ndarray:
        """(nt,) feedback gain of every descriptor [1/s] (``task_gains`` or the default)."""
        default = self._config.method.clik.gains
        return np.array([self._config.task_gains.get(name, default)
                         for name in self._task_names])

    def _declare_joint_state(self) -> None:
        """Discrete state ``q`` (index 0: ``settle_initial_pose`` reads it) and ``q̇``."""
        self._q_index = self.DeclareDiscreteState(self._q_initial)
        self._qdot_index = self.DeclareDiscreteState(self._n)

    def _declare_task_state(self) -> None:
        """Discrete state: the task error (3 nt) and the four counters."""
        self._error_index = self.DeclareDiscreteState(3 * self._nt)
        self._counters_index = self.DeclareDiscreteState(4)

    def _declare_inputs_and_robot_contexts(self, robot_diagram: Diagram) -> None:
        """The input ports and the robot-context cache entries (at ``q``, at measured ``q``)."""
        nt, n = self._nt, self._n
        self._reference_position = self.DeclareVectorInputPort("reference_position", 3 * nt)
        self._reference_velocity = self.DeclareVectorInputPort("reference_velocity", 3 * nt)
        if self._config.feedback_from_measured:
            self._measured_state = self.DeclareVectorInputPort("measured_state", 2 * n)

        self._robot_context_cache = self.DeclareCacheEntry(
            description="controller robot context at q",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(robot_diagram.CreateDefaultContext()),
                calc=self._calc_robot_context),
            prerequisites_of_calc={self.discrete_state_ticket(self._q_index)},
        )
        if self._measured_state is not None:
            self._measured_context_cache = self.DeclareCacheEntry(
                description="controller robot context at the measured q",
                value_producer=ValueProducer(
                    allocate=lambda: AbstractValue.Make(robot_diagram.CreateDefaultContext()),
                    calc=self._calc_measured_context),
                prerequisites_of_calc={self._measured_state.ticket()},
            )

    def _declare_joint_outputs(self) -> None:
        """Output ports ``commanded_position``, ``commanded_velocity``, ``desired_state``."""
        self.DeclareStateOutputPort("commanded_position", self._q_index)
        self.DeclareStateOutputPort("commanded_velocity", self._qdot_index)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * self._n, self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._q_index),
                                   self.discrete_state_ticket(self._qdot_index)})

    def _declare_task_outputs(self) -> None:
        """Output ports ``task_error`` and ``counters``."""
        self.DeclareStateOutputPort("task_error", self._error_index)
        self.DeclareStateOutputPort("counters", self._counters_index)

    # -- accessors -------------------------------------------------------------------
    @property
    def config(self) -> ConstrainedClikConfig:
        """The configuration (do not mutate)."""
        return self._config

    @property
    def task_names(self) -> tuple[str, ...]:
        """Descriptor names in the order of the stacked ports."""
        return self._task_names

    @property
    def robot(self) -> RobotModel:
        """The controller's robot handles."""
        return self._robot

    @property
    def kinematics(self) -> RobotKinematics:
        """The kinematics/distance evaluator of the controller's robot diagram."""
        return self._kin

    @property
    def period(self) -> float:
        """Controller period [s]."""
        return self._dt

    def get_reference_position_input_port(self) -> InputPort:
        """Input (3 nt): reference descriptor positions [m]."""
        return self._reference_position

    def get_reference_velocity_input_port(self) -> InputPort:
        """Input (3 nt): reference descriptor velocities [m/s]."""
        return self._reference_velocity

    def get_measured_state_input_port(self) -> InputPort:
        """Input (2n) ``[q; v]``; exists only with ``feedback_from_measured``."""
        if self._measured_state is None:
            raise ConfigError("measured_state input exists only with feedback_from_measured")
        return self._measured_state

    def get_commanded_position_output_port(self) -> OutputPort:
        """Output (n): commanded joint positions."""
        return self.GetOutputPort("commanded_position")

    def get_commanded_velocity_output_port(self) -> OutputPort:
        """Output (n): commanded joint velocities."""
        return self.GetOutputPort("commanded_velocity")

    def get_desired_state_output_port(self) -> OutputPort:
        """Output (2n): ``[q; q̇]`` for a servo plant."""
        return self.GetOutputPort("desired_state")

    def set_initial_positions(self, context: Context, q: np.ndarray) -> None:
        """Set the joint state ``q`` (n,) in ``context`` (e.g. a pre-settled start)."""
        q = np.clip(np.asarray(q, dtype=float), self._q_lower, self._q_upper)
        context.get_mutable_discrete_state(self._q_index).SetFromVector(q)

    # -- calculations ----------------------------------------------------------------
    def _calc_robot_context(self, context: Context, value: AbstractValue) -> None:
        q = context.get_discrete_state(self._q_index).get_value()
        self._kin.set_positions(value.get_mutable_value(), q)

    def _calc_measured_context(self, context: Context, value: AbstractValue) -> None:
        q = self._measured_state.Eval(context)[:self._n]
        self._kin.set_positions(value.get_mutable_value(), q)

    def _calc_desired_state(self, context: Context, output: BasicVector) -> None:
        q = context.get_discrete_state(self._q_index).get_value()
        qdot = context.get_discrete_state(self._qdot_index).get_value()
        output.SetFromVector(np.concatenate([q, qdot]))

    def _warn_non_finite_reference(self, t: float, ok: np.ndarray) -> None:
        # Logging only, not state: at most one warning per second of simulated time, so a
        # stream of bad samples does not flood the log at the controller rate (a new
        # simulation starting at an earlier time warns again). ``ok`` is per descriptor.
        last = self._last_reference_warning
        if last <= t < last + 1.0:
            return
        self._last_reference_warning = t
        held = [name for k, name in enumerate(self._task_names) if not ok[k]]
        self._log.warning("non-finite reference for %s at t=%.4f s; holding those "
                          "descriptors (warning at most once per second)", ", ".join(held), t)

    def _check_references(self, t: float, x_ref: np.ndarray,
                          x_dot_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Which descriptors have a finite reference; warns (rate-limited) if any has not.

        Returns:
            ``None`` when every reference is finite, else per descriptor (nt,) whether
            its reference position is finite and whether position and velocity both are.
        """
        if math.isfinite(x_ref.sum() + x_dot_ref.sum()):
            return None  # every entry finite (an overflow to inf takes the full check)
        position_ok = np.isfinite(x_ref.reshape(-1, 3)).all(axis=1)
        velocity_ok = np.isfinite(x_dot_ref.reshape(-1, 3)).all(axis=1)
        if position_ok.all() and velocity_ok.all():
            return None
        ok = position_ok & velocity_ok
        self._warn_non_finite_reference(t, ok)
        return position_ok, ok

    def _read_step_inputs(
            self, context: Context) -> tuple[np.ndarray, Context, np.ndarray, np.ndarray]:
        """``(q, robot_context, x_ref, x_dot_ref)`` of an update.

        ``q`` (a copy) and ``robot_context`` are at the state ``q``, or at the measured
        ``q`` when the loop is closed on ``measured_state`` and that is finite.
        """
        q = context.get_discrete_state(self._q_index).get_value().copy()
        robot_context = self._robot_context_cache.Eval(context)
        if self._measured_state is not None:
            q_feedback = np.asarray(self._measured_state.Eval(context)[:self._n], dtype=float)
            if np.all(np.isfinite(q_feedback)):
                # Close the loop on the measured configuration.
                robot_context = self._measured_context_cache.Eval(context)
                q = q_feedback.copy()
        x_ref = np.asarray(self._reference_position.Eval(context), dtype=float)
        x_dot_ref = np.asarray(self._reference_velocity.Eval(context), dtype=float)
        return q, robot_context, x_ref, x_dot_ref

    def _finish_bounded_step(self, context: Context, state: State, *, started: float,
                             q: np.ndarray, qdot: np.ndarray, error: np.ndarray,
                             fallback: bool) -> None:
        """:meth:`_finish_step` for a ``q̇`` that already respects the speed and position
        limits up to a solver tolerance (a QP step): ``q̇`` is clipped to the speed limit
        instead of scaled, and ``q`` clamped (counted) as there (``docs/method.md`` (M34))."""
        discrete = context.get_discrete_state(self._counters_index).get_value()
        # np.minimum/np.maximum: the same as np.clip, with less call overhead per step.
        if self._qdot_max is not None:
            qdot = np.minimum(np.maximum(qdot, -self._qdot_max), self._qdot_max)
        q_next = q + self._dt * qdot
        q_clamped = np.minimum(np.maximum(q_next, self._q_lower), self._q_upper)
        moved = q_clamped - q_next
        clamped = bool(moved.max() > _CLAMP_COUNT_TOLERANCE
                       or moved.min() < -_CLAMP_COUNT_TOLERANCE)
        if clamped:
            self._log.debug("joint clamp at t=%.4f", context.get_time())
        counters = (discrete[0] + 1.0, discrete[1] + clamped, discrete[2] + fallback,
                    time.perf_counter() - started)
        mutable = state.get_mutable_discrete_state
        mutable(self._q_index).SetFromVector(q_clamped)
        mutable(self._qdot_index).SetFromVector((q_clamped - q) / self._dt)
        mutable(self._error_index).SetFromVector(error)
        mutable(self._counters_index).SetFromVector(np.array(counters))

    def _finish_step(self, context: Context, state: State, *, started: float,
                     q: np.ndarray, qdot: np.ndarray, error: np.ndarray,
                     fallback: bool) -> None:
        """Limit, integrate and clamp ``q̇``; write ``q``, ``q̇``, the error and counters
        (``docs/method.md`` (M34)).

        The joint velocity is scaled down uniformly to the limit, ``q ← q + Δt q̇``, and
        ``q`` is clamped to the joint limits (counted when it overshoots by more than
        1e-9). ``counters`` is ``[steps, clamp_count, fallback_count, step_time_s]``,
        the last the wall time since ``started`` (``time.perf_counter()``).
        """
        counters = context.get_discrete_state(self._counters_index).get_value().copy()
        if self._qdot_max is not None:
            qdot, _ = limit_joint_velocity(qdot, self._qdot_max)
        q_next = q + self._dt * qdot
        q_clamped = np.clip(q_next, self._q_lower, self._q_upper)
        if np.any(np.abs(q_clamped - q_next) > _CLAMP_COUNT_TOLERANCE):
            counters[1] += 1
            self._log.debug("joint clamp at t=%.4f", context.get_time())
        counters[0] += 1
        counters[2] += int(fallback)
        counters[3] = time.perf_counter() - started
        state.get_mutable_discrete_state(self._q_index).SetFromVector(q_clamped)
        state.get_mutable_discrete_state(self._qdot_index).SetFromVector(
            (q_clamped - q) / self._dt)
        state.get_mutable_discrete_state(self._error_index).SetFromVector(error)
        state.get_mutable_discrete_state(self._counters_index).SetFromVector(counters)

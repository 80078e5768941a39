"""The constrained CLIK as a Drake ``LeafSystem`` (eqs 7-8 with the weighting of eqs 9-23,
the virtual surface of eq 24, and the baselines)."""


import dataclasses
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    LeafSystem,
    State,
    ValueProducer,
)

from cclik_drake.core.clik import limit_joint_velocity
from cclik_drake.core.methods import (
    METHOD_NAMES,
    MethodConfig,
    StepHistory,
    StepInput,
    clik_step,
)
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import RobotModel, load_robot_model, task_set
from cclik_drake.systems.drake_diffik import DRAKE_DIFFIK, DrakeDiffIkConfig
from cclik_drake.systems.robot_kinematics import RobotKinematics

__all__ = [
    "ALL_METHOD_NAMES",
    "ConstrainedClik",
    "ConstrainedClikConfig",
    "make_constrained_clik",
]

#: Every valid ``clik.method.name``: the core methods (:data:`METHOD_NAMES`, run by
#: :class:`ConstrainedClik`) and ``"drake_diffik"`` (Drake's differential IK, run by
#: :class:`cclik_drake.systems.drake_diffik.DrakeDiffIk`).
ALL_METHOD_NAMES: tuple[str, ...] = (*METHOD_NAMES, DRAKE_DIFFIK)

_log = logging.getLogger(__name__)

# Overshoot beyond a joint limit that counts as a last-resort clamp [rad or m]. Smaller
# ones are still clamped but not counted: a weighted joint resting at its limit creeps
# by ~1e-10 per step (its weight is capped, not infinite), which is rounding, not a
# constraint violation (the same tolerance as RUN.npz's limit check).
_CLAMP_COUNT_TOLERANCE = 1e-9


@dataclass
class ConstrainedClikConfig:
    """Parameters of the :class:`ConstrainedClik` system (YAML-loadable)."""

    # Controller rate [Hz]; q is advanced by explicit integration every 1/rate seconds.
    rate: float = 200.0
    # Number of task descriptors: 8 (over-constrained) or 4 (waist, neck, wrists).
    num_tasks: int = 8
    # Explicit descriptor names; overrides num_tasks when non-empty.
    task_names: list[str] = field(default_factory=list)
    # The method and its parameters (clik, weighting, gradient_projection,
    # virtual_surface, hybrid, or drake_diffik: Drake's differential IK, which uses
    # method.clik.gains and the drake_diffik recipe below).
    method: MethodConfig = field(default_factory=MethodConfig)
    # Recipe of Drake's DifferentialInverseKinematicsSystem (method "drake_diffik" only).
    drake_diffik: DrakeDiffIkConfig = field(default_factory=DrakeDiffIkConfig)
    # Per-descriptor feedback gain overrides [1/s], descriptor name -> gain; the default
    # gain is method.clik.gains.
    task_gains: dict[str, float] = field(default_factory=dict)
    # Joint-velocity limit as a fraction of the model's velocity limits [-]; 0 disables
    # it. It acts after the method has shaped q̇ with W (eq 8): joints over their limit
    # are saturated and the task is re-solved with the remaining joints and the same W
    # (core.clik.saturate_joint_velocity), so joints the weighting slowed stay slow and
    # the others keep tracking. Where saturation would let a pair inside the virtual
    # surface's critical distance approach faster, and for gradient projection, the
    # velocity is instead scaled down uniformly (direction kept), which preserves the
    # collision guarantees. A final uniform scaling enforces the limit in every case.
    joint_velocity_limit_scale: float = 1.0
    # Close the loop on the measured joint state (input port measured_state) instead of
    # the internal integrated state.
    feedback_from_measured: bool = False

    def resolved_task_names(self) -> tuple[str, ...]:
        """The descriptor names in stacking order."""
        return task_set(self.task_names if self.task_names else self.num_tasks)

    def validate(self) -> None:
        """Raise ConfigError on invalid values."""
        if not np.isfinite(self.rate) or self.rate <= 0:
            raise ConfigError(f"clik.rate must be a positive number of Hz, got {self.rate}")
        if self.joint_velocity_limit_scale < 0:
            raise ConfigError("clik.joint_velocity_limit_scale must be >= 0, got "
                              f"{self.joint_velocity_limit_scale}")
        names = self.resolved_task_names()
        unknown = sorted(set(self.task_gains) - set(names))
        if unknown:
            raise ConfigError(f"clik.task_gains names descriptors not in the task set: "
                              f"{unknown}; task set is {list(names)}")
        for name, gain in self.task_gains.items():
            if not np.isfinite(gain) or gain < 0:
                raise ConfigError(f"clik.task_gains[{name}] must be >= 0, got {gain}")
        if self.method.name not in ALL_METHOD_NAMES:
            raise ConfigError(f"unknown method name {self.method.name!r}; expected one of "
                              f"{', '.join(ALL_METHOD_NAMES)}")
        if self.method.name == DRAKE_DIFFIK:
            # Its gains come from method.clik; validate the shared parameters as well.
            dataclasses.replace(self.method, name=METHOD_NAMES[0]).validate()
            self.drake_diffik.validate()
        else:
            self.method.validate()


def _redirect_targets(robot: RobotModel, task_names: Sequence[str]) -> list[list[tuple]]:
    """Which descriptors can move each checked pair apart (for the virtual surface).

    For each side of a pair, the side's body is followed down its chain (towards the
    hand) to the nearest descriptor of the task set that lies distal to the body — the
    elbow for an upper arm, the wrist for a forearm or hand (shoulder descriptors sit at
    the proximal joint and cannot move the segment). The root body (torso) is redirected
    only when the other side has no target (e.g. a torso-obstacle pair), through the neck
    (or the waist). Side A gets sign +1 (moving along the normal from B to A increases
    ``d``), side B gets -1.
    """
    plant = robot.plant
    parent_of: dict[int, int] = {}
    for joint_index in plant.GetJointIndices(robot.model_instance):
        joint = plant.get_joint(joint_index)
        parent_of[int(joint.child_body().index())] = int(joint.parent_body().index())

    def depth(body_index: int) -> int:
        d = 0
        while body_index in parent_of:
            body_index = parent_of[body_index]
            d += 1
        return d

    def ancestors(body_index: int) -> set[int]:
        out = {body_index}
        while body_index in parent_of:
            body_index = parent_of[body_index]
            out.add(body_index)
        return out

    waist_body = int(robot.task_frames["waist"].body().index())
    descriptor_bodies = {name: int(robot.task_frames[name].body().index())
                         for name in task_names}
    priority = {"wrist": 0, "elbow": 1}

    def side_targets(body_name: str) -> list[int]:
        if body_name == "world":
            return []
        body_index = int(plant.GetBodyByName(body_name, robot.model_instance).index())
        if body_index == waist_body:
            return []
        best: tuple | None = None
        for k, name in enumerate(task_names):
            kind = name.split("_")[-1]
            if kind not in priority:
                continue
            if body_index not in ancestors(descriptor_bodies[name]):
                continue
            key = (depth(descriptor_bodies[name]) - depth(body_index), priority[kind])
            if best is None or key < best[0]:
                best = (key, k)
        return [] if best is None else [best[1]]

    def root_targets() -> list[int]:
        for name in ("neck", "waist"):
            if name in task_names:
                return [list(task_names).index(name)]
        return []

    targets: list[list[tuple]] = []
    for pair in robot.collision_pairs:
        a = side_targets(pair.body_a)
        b = side_targets(pair.body_b)
        if not a and not b:
            if pair.body_b == "world" or pair.body_a != "world":
                a = root_targets()
            else:
                b = root_targets()
        targets.append([(k, +1) for k in a] + [(k, -1) for k in b])
    return targets


class ConstrainedClik(LeafSystem):
    """Constrained closed-loop inverse kinematics controller.

    Every ``1/rate`` seconds it evaluates the task Jacobians (MultibodyPlant) and the
    signed distances of the checked pairs (SceneGraph) at its joint state ``q``, computes
    ``q̇ = J*(ẋ_r + K e)`` with the configured method (``cclik_drake.core.clik_step``),
    limits the joint velocity, integrates ``q ← q + q̇/rate`` and, as a last resort,
    clamps ``q`` to the joint limits (counted in ``clamp_count`` when a joint overshoots
    by more than 1e-9). All outputs depend on state only, so a servo loop closed around
    it creates no algebraic loop.

    Velocity limit and weighting: ``W`` (eqs 9-23) shapes ``q̇`` first; the limit
    ``joint_velocity_limit_scale × v_limit`` acts afterwards and never changes ``W``: it
    saturates the joints that would exceed it and re-solves the task on the others
    with the same ``W``, or scales ``q̇`` down uniformly where that is needed to keep
    the collision guarantees (see the field comment of
    :attr:`ConstrainedClikConfig.joint_velocity_limit_scale`). Either way
    ``|q̇_i| ≤ scale · v_limit,i`` holds for every joint at every step.

    Every output is finite whatever the inputs: a descriptor whose reference position or
    velocity is NaN/inf is held where it is (its error and feed-forward are zeroed for
    that step, and its ``task_error`` reads 0) while the other descriptors and the
    collision constraints keep acting; a warning is logged at most once per second.

    The controller's own plant and scene graph live in a separate robot diagram; their
    context is a cache entry of this system's context (refreshed from ``q``), so two
    contexts of one system never share mutable state.

    .. pydrake_system::

        name: ConstrainedClik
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

    Ports: ``reference_position``/``reference_velocity`` are (3 nt) stacked descriptor
    positions [m] and velocities [m/s] in task order; ``measured_state`` is ``[q; v]``
    (2n). ``commanded_position`` (n) [rad or m], ``commanded_velocity`` (n), and
    ``desired_state`` ``[q; q̇]`` (2n) for a servo plant. ``pair_distance`` (np) signed
    distance of every checked pair at the last update [m] (``inf`` if not computed),
    ``weights`` (n) the diagonal of ``W`` used, ``task_error`` (3 nt) ``x_r − x`` at the
    last update, ``counters`` ``[steps, clamp_count, fallback_count, step_time_s]`` (the
    last entry is the wall time of the last update [s], for benchmarks).

    Args:
        robot_diagram: Built diagram of the controller's plant + scene graph
            (``cclik_drake.model.load_robot_model``); must not be shared with a
            simulated plant.
        robot: Handles of that diagram's robot.
        config: The controller parameters.
        q_initial: (n,) initial joint positions; default the model's neutral pose.
    """

    def __init__(self, *, robot_diagram: Diagram, robot: RobotModel,
                 config: ConstrainedClikConfig | None = None,
                 q_initial: np.ndarray | None = None) -> None:
        super().__init__()
        self._config = config or ConstrainedClikConfig()
        self._config.validate()
        if self._config.method.name == DRAKE_DIFFIK:
            raise ConfigError("method 'drake_diffik' runs in cclik_drake.systems.drake_diffik."
                              "DrakeDiffIk, not ConstrainedClik (make_controller picks it)")
        self._robot = robot
        self._task_names = self._config.resolved_task_names()
        self._kin = RobotKinematics(robot_diagram, robot, self._task_names)
        n = robot.plant.num_positions()
        nt = len(self._task_names)
        self._n, self._nt, self._np = n, nt, len(robot.collision_pairs)
        self._dt = 1.0 / self._config.rate
        self._last_reference_warning = -np.inf  # [s] see _warn_non_finite_reference
        self._method = self._config.method
        gains = np.array([self._config.task_gains.get(name, self._method.clik.gains)
                          for name in self._task_names])
        self._gains = np.repeat(gains, 3)
        scale = self._config.joint_velocity_limit_scale
        self._qdot_max = robot.v_limit * scale if scale > 0 else None
        self._q_lower = np.asarray(robot.q_lower, dtype=float)
        self._q_upper = np.asarray(robot.q_upper, dtype=float)
        self._targets = _redirect_targets(robot, self._task_names)
        self._pair_keys = tuple(pair.name for pair in robot.collision_pairs)
        self._pair_index = {key: j for j, key in enumerate(self._pair_keys)}
        self._jacobian_distance = self._influence_distance()
        q0 = np.asarray(robot.q_neutral if q_initial is None else q_initial, dtype=float)
        if q0.shape != (n,) or not np.all(np.isfinite(q0)):
            raise ConfigError(f"q_initial must be {n} finite joint positions, got {q0}")
        q0 = np.clip(q0, self._q_lower, self._q_upper)

        self._q_index = self.DeclareDiscreteState(q0)
        self._qdot_index = self.DeclareDiscreteState(n)
        self._distance_index = self.DeclareDiscreteState(np.full(self._np, np.inf))
        self._weights_index = self.DeclareDiscreteState(np.ones(n))
        self._error_index = self.DeclareDiscreteState(3 * nt)
        self._counters_index = self.DeclareDiscreteState(4)
        # The Δ-rule history of eqs 10 and 16 as discrete state (cheap to copy, unlike an
        # abstract Python value): [valid flag, |∂H/∂q| (n)] and, per checked pair,
        # [valid flag, |∂P_j/∂q| (n)].
        self._history_H_index = self.DeclareDiscreteState(1 + n)
        self._history_P_index = self.DeclareDiscreteState(self._np * (1 + n))

        self._reference_position = self.DeclareVectorInputPort("reference_position", 3 * nt)
        self._reference_velocity = self.DeclareVectorInputPort("reference_velocity", 3 * nt)
        self._measured_state = None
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

        self.DeclareStateOutputPort("commanded_position", self._q_index)
        self.DeclareStateOutputPort("commanded_velocity", self._qdot_index)
        self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._q_index),
                                   self.discrete_state_ticket(self._qdot_index)})
        self.DeclareStateOutputPort("pair_distance", self._distance_index)
        self.DeclareStateOutputPort("weights", self._weights_index)
        self.DeclareStateOutputPort("task_error", self._error_index)
        self.DeclareStateOutputPort("counters", self._counters_index)

        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)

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
    def redirect_targets(self) -> list[list[tuple]]:
        """Per checked pair, the (descriptor index, sign) the virtual surface may shift."""
        return self._targets

    @property
    def period(self) -> float:
        """Controller period [s]."""
        return self._dt

    def get_reference_position_input_port(self):
        """Input (3 nt): reference descriptor positions [m]."""
        return self._reference_position

    def get_reference_velocity_input_port(self):
        """Input (3 nt): reference descriptor velocities [m/s]."""
        return self._reference_velocity

    def get_measured_state_input_port(self):
        """Input (2n) ``[q; v]``; exists only with ``feedback_from_measured``."""
        if self._measured_state is None:
            raise ConfigError("measured_state input exists only with feedback_from_measured")
        return self._measured_state

    def get_commanded_position_output_port(self):
        """Output (n): commanded joint positions."""
        return self.GetOutputPort("commanded_position")

    def get_commanded_velocity_output_port(self):
        """Output (n): commanded joint velocities."""
        return self.GetOutputPort("commanded_velocity")

    def get_desired_state_output_port(self):
        """Output (2n): ``[q; q̇]`` for a servo plant."""
        return self.GetOutputPort("desired_state")

    def set_initial_positions(self, context: Context, q: np.ndarray) -> None:
        """Set the joint state ``q`` (n,) in ``context`` (e.g. a pre-settled start)."""
        q = np.clip(np.asarray(q, dtype=float), self._q_lower, self._q_upper)
        context.get_mutable_discrete_state(self._q_index).SetFromVector(q)

    # -- calculations ----------------------------------------------------------------
    def _influence_distance(self) -> float:
        """Distance below which pairs enter the constraint terms of the method [m]."""
        m = self._method
        if m.name == "clik":
            return -np.inf
        if m.name == "weighting":
            return m.weighting.influence_distance
        if m.name == "gradient_projection":
            return m.gradient_projection.influence_distance
        if m.name == "virtual_surface":
            return m.virtual_surface.critical_distance
        return max(m.weighting.influence_distance, m.hybrid_critical_distance)

    def _calc_robot_context(self, context: Context, value: AbstractValue) -> None:
        robot_context = value.get_mutable_value()
        q = context.get_discrete_state(self._q_index).get_value()
        self._kin.set_positions(robot_context, q)

    def _read_history(self, context: Context) -> StepHistory:
        """The per-pair Δ-rule history (keyed by pair name) from the discrete state."""
        n = self._n
        h = context.get_discrete_state(self._history_H_index).get_value()
        P = context.get_discrete_state(self._history_P_index).get_value().reshape(-1, 1 + n)
        return StepHistory(
            prev_abs_grad_H=h[1:].copy() if h[0] > 0 else None,
            prev_abs_grad_P={self._pair_keys[j]: P[j, 1:].copy()
                             for j in np.flatnonzero(P[:, 0] > 0)})

    def _write_history(self, state: State, history: StepHistory) -> None:
        n = self._n
        h = np.zeros(1 + n)
        if history.prev_abs_grad_H is not None:
            h[0], h[1:] = 1.0, history.prev_abs_grad_H
        P = np.zeros((self._np, 1 + n))
        for key, grad in history.prev_abs_grad_P.items():
            j = self._pair_index[key]
            P[j, 0], P[j, 1:] = 1.0, grad
        state.get_mutable_discrete_state(self._history_H_index).SetFromVector(h)
        state.get_mutable_discrete_state(self._history_P_index).SetFromVector(P.reshape(-1))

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
        # simulation starting at an earlier time warns again).
        last = self._last_reference_warning
        if last <= t < last + 1.0:
            return
        self._last_reference_warning = t
        held = [name for k, name in enumerate(self._task_names) if not ok[3 * k]]
        _log.warning("non-finite reference for %s at t=%.4f s; holding those descriptors "
                     "(warning at most once per second)", ", ".join(held), t)

    def _update(self, context: Context, state: State) -> None:
        started = time.perf_counter()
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
        counters = context.get_discrete_state(self._counters_index).get_value().copy()
        history = self._read_history(context)

        tasks = self._kin.task_kinematics(robot_context)
        error = x_ref - tasks.p_W.reshape(-1)
        # Per descriptor (3 rows): a non-finite reference position holds the descriptor
        # where it is (no error, no feed-forward); a non-finite velocity alone drops the
        # feed-forward. The other descriptors and the constraints keep acting.
        position_ok = np.repeat(np.isfinite(x_ref.reshape(-1, 3)).all(axis=1), 3)
        velocity_ok = np.repeat(np.isfinite(x_dot_ref.reshape(-1, 3)).all(axis=1), 3)
        if not (position_ok.all() and velocity_ok.all()):
            self._warn_non_finite_reference(context.get_time(), position_ok & velocity_ok)
            error = np.where(position_ok, error, 0.0)
            x_dot_ref = np.where(position_ok & velocity_ok, x_dot_ref, 0.0)
        pairs = self._kin.pair_distances(robot_context,
                                         jacobian_distance=self._jacobian_distance)
        step_input = StepInput(
            q=q, q_min=self._q_lower, q_max=self._q_upper, J=tasks.J,
            x_dot_ref=x_dot_ref, error=error, gains=self._gains,
            pair_keys=tuple(self._pair_keys[i] for i in pairs.active),
            pair_distance=pairs.distance[pairs.active],
            pair_gradient=pairs.gradient, pair_normal=pairs.nhat_BA_W,
            pair_targets=[self._targets[i] for i in pairs.active],
            num_checked_pairs=self._np, dt=self._dt, qdot_max=self._qdot_max)
        result = clik_step(self._method, step_input, history)
        qdot, w, new_history = result.qdot, result.w, result.history
        fallback = bool(result.fallback_used)
        if self._qdot_max is not None:
            qdot, _ = limit_joint_velocity(qdot, self._qdot_max)
        q_next = q + self._dt * qdot
        q_clamped = np.clip(q_next, self._q_lower, self._q_upper)
        if np.any(np.abs(q_clamped - q_next) > _CLAMP_COUNT_TOLERANCE):
            counters[1] += 1
            _log.debug("joint clamp at t=%.4f", context.get_time())
        counters[0] += 1
        counters[2] += int(fallback)
        counters[3] = time.perf_counter() - started
        state.get_mutable_discrete_state(self._q_index).SetFromVector(q_clamped)
        state.get_mutable_discrete_state(self._qdot_index).SetFromVector(
            (q_clamped - q) / self._dt)
        state.get_mutable_discrete_state(self._distance_index).SetFromVector(pairs.distance)
        state.get_mutable_discrete_state(self._weights_index).SetFromVector(w)
        state.get_mutable_discrete_state(self._error_index).SetFromVector(error)
        state.get_mutable_discrete_state(self._counters_index).SetFromVector(counters)
        self._write_history(state, new_history)


def make_constrained_clik(*, model_path=None, obstacles=(), config=None,
                          q_initial=None) -> ConstrainedClik:
    """Build a :class:`ConstrainedClik` with its own robot diagram (plant + scene graph).

    Args:
        model_path: SDFormat model; default the bundled ASIMO-proportioned humanoid.
        obstacles: Environment obstacles (``cclik_drake.model.Obstacle``) to avoid (eq 14).
        config: Controller parameters.
        q_initial: Initial joint positions (n,).
    """
    robot_diagram, robot = load_robot_model(model_path=model_path, obstacles=obstacles)
    return ConstrainedClik(robot_diagram=robot_diagram, robot=robot, config=config,
                           q_initial=q_initial)

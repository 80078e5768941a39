"""The constrained CLIK as a Drake ``LeafSystem`` (eqs 7-8 with the weighting of eqs 9-23,
the virtual surface of eq 24, and the baselines; ``docs/method.md`` (M30), (M34))."""


import logging
import time
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, Diagram, State, ValueProducer

from cclik_drake.controller_config import (
    ALL_METHOD_NAMES,
    DRAKE_DIFFIK,
    ConstrainedClikConfig,
)
from cclik_drake.core import kernels
from cclik_drake.core.constrained_qp import QpStep, build_qp, solve_qp
from cclik_drake.core.methods import (
    StepHistory,
    StepInput,
    clik_step,
    get_method,
    method_params,
)
from cclik_drake.core.methods.clik import Clik
from cclik_drake.core.methods.hybrid import Hybrid
from cclik_drake.core.methods.virtual_surface import VirtualSurface
from cclik_drake.core.methods.weighting import Weighting
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import RobotModel, load_robot_model
from cclik_drake.systems.controller_base import _CLAMP_COUNT_TOLERANCE, JointPositionController

__all__ = [
    "ALL_METHOD_NAMES",
    "ConstrainedClik",
    "ConstrainedClikConfig",
    "make_constrained_clik",
]

def _redirect_targets(robot: RobotModel, task_names: Sequence[str]) -> list[list[tuple]]:
    """Which descriptors can move each checked pair apart (for the virtual surface;
    ``docs/method.md`` (M30)).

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


class ConstrainedClik(JointPositionController):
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

    Compiled update: with the compiled kernels (``core/_kernels.cpp``), the whole update
    after Drake's distance query runs in one C++ call for ``constrained_qp``
    (``QpControllerStep``) and for the paper's ``hybrid``, ``weighting``,
    ``virtual_surface`` and ``clik`` (``PaperControllerStep``), with the numpy update as
    the reference it equals to rounding (``tests/test_native_hybrid_step.py``). The
    paper's methods use it at every config but these, which run the numpy update:
    ``clik.max_damping > 0`` (the SVD damping schedule), ``clik.damping == 0`` (SVD
    pseudo-inverse) and ``weighting.delta_rule = "predicted_motion"``; and a method
    registered under one of those names by another class (decided here, at
    construction). A step on a rare branch the kernel does not have (non-finite values, a
    negligible damping, an infeasible least-distance program of the virtual surface and
    its least-squares fallbacks, a zero distance gradient in need of correction) or whose
    numpy answer hangs on numpy's own rounding (a least-distance decision at its
    threshold, a badly scaled program) is recomputed by the numpy update
    (:attr:`native_deferrals` counts them).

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
    distance of every checked pair at the last update [m] (``inf`` before the first
    update; a pair beyond the method's influence distance, whose distance is culled in
    the broad phase, reads as that distance: it is at least that far),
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

    # The shared warnings and debug messages keep this module's logger name.
    _log = logging.getLogger(__name__)

    def __init__(self, *, robot_diagram: Diagram, robot: RobotModel,
                 config: ConstrainedClikConfig | None = None,
                 q_initial: np.ndarray | None = None) -> None:
        config = config or ConstrainedClikConfig()
        config.validate()
        if config.method.name == DRAKE_DIFFIK:
            raise ConfigError("method 'drake_diffik' runs in cclik_drake.systems.drake_diffik."
                              "DrakeDiffIk, not ConstrainedClik (make_controller picks it)")
        super().__init__(config=config, robot_diagram=robot_diagram, robot=robot,
                         q_initial=q_initial)
        n = self._n
        self._method = method_params(self._config.method)  # the method's own config
        method = get_method(self._method.name)
        self._gains = np.repeat(self._descriptor_gains(), 3)
        self._targets = _redirect_targets(robot, self._task_names)
        self._pair_keys = tuple(pair.name for pair in robot.collision_pairs)
        self._pair_index = {key: j for j, key in enumerate(self._pair_keys)}
        self._jacobian_distance = method.influence_distance(self._method)
        # Broad-phase culling: pairs beyond the influence distance take no part in the
        # method, so their distances are not computed; pair_distance reports them as the
        # influence distance (a lower bound, kept finite). The unconstrained clik still
        # reports every distance.
        self._query_distance = (self._jacobian_distance
                                if np.isfinite(self._jacobian_distance) else np.inf)

        self._declare_joint_state()  # q (state 0), q̇
        self._distance_index = self.DeclareDiscreteState(np.full(self._np, np.inf))
        self._weights_index = self.DeclareDiscreteState(np.ones(n))
        self._declare_task_state()  # task error, counters
        # The Δ-rule history of eqs 10 and 16 as discrete state (cheap to copy, unlike an
        # abstract Python value): [valid flag, |∂H/∂q| (n)] and, per checked pair,
        # [valid flag, |∂P_j/∂q| (n)]. The QP step has no Δ rule, so no history to copy
        # at every update.
        if not method.qp_update:
            self._history_H_index = self.DeclareDiscreteState(1 + n)
            self._history_P_index = self.DeclareDiscreteState(self._np * (1 + n))

        self._declare_inputs_and_robot_contexts(robot_diagram)

        self._declare_joint_outputs()  # commanded_position, commanded_velocity, desired_state
        self.DeclareStateOutputPort("pair_distance", self._distance_index)
        self.DeclareStateOutputPort("weights", self._weights_index)
        self._declare_task_outputs()  # task_error, counters

        # The QP step as one compiled call when the kernels are built (the numpy path
        # below, _update_qp, is its reference and the fallback).
        self._plant = robot.plant
        self._scratch_views = None  # (scratch robot context, its plant context, QueryObject)
        # The close pairs' query of the compiled steps (None without them): a pair its
        # bounding capsules do not rule out is computed in closed form where its shapes
        # allow (config.closed_form_distances), else by one narrow-phase query of Drake's.
        # One query per pair was faster than Drake's broad phase at every count measured
        # (ASIMO, all 33 pairs: 150 against 209 µs; G1, 107 of 232 mesh pairs: 850 against
        # 1008 µs), so the broad phase (PairQueries' other path) is left to the tests, as
        # the reference.
        self._pair_queries = self._kin.pair_queries(max_single_queries=self._np)
        if self._pair_queries is not None:
            self._pair_queries.closed_forms = bool(self._config.closed_form_distances)
        self._native_step = self._make_native_step() if method.qp_update else None
        self._native_paper_step = (None if method.qp_update
                                   else self._make_native_paper_step(method))
        #: Updates the compiled paper-method step handed to the numpy update (diagnostic).
        self.native_deferrals = 0
        if self._native_step is not None or self._native_paper_step is not None:
            update = (self._update_qp_native if self._native_step is not None
                      else self._update_native)
            # The compiled update writes q into this robot context itself (a scratch
            # entry, no prerequisites), which saves the robot-context cache's Python calc.
            self._scratch_robot_context = self.DeclareCacheEntry(
                description="controller robot context (scratch of the compiled update)",
                value_producer=ValueProducer(
                    allocate=lambda: AbstractValue.Make(robot_diagram.CreateDefaultContext()),
                    calc=lambda context, value: None),
                prerequisites_of_calc={self.nothing_ticket()})
        else:
            update = self._update_qp if method.qp_update else self._update
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, update)

    # -- accessors (the shared ones are in JointPositionController) ------------------
    @property
    def redirect_targets(self) -> list[list[tuple]]:
        """Per checked pair, the (descriptor index, sign) the virtual surface may shift."""
        return self._targets

    # -- calculations ----------------------------------------------------------------
    def _read_history(self, context: Context) -> StepHistory:
        """The per-pair Δ-rule history (keyed by pair name) from the discrete state.

        The arrays are read-only views of the state (``clik_step`` does not modify its
        history; the update writes the next one into the new state).
        """
        n = self._n
        h = context.get_discrete_state(self._history_H_index).get_value()
        P = context.get_discrete_state(self._history_P_index).get_value().reshape(-1, 1 + n)
        keys = self._pair_keys
        return StepHistory(
            prev_abs_grad_H=h[1:] if h[0] > 0 else None,
            prev_abs_grad_P={keys[j]: P[j, 1:] for j in np.flatnonzero(P[:, 0] > 0)})

    def _write_history(self, state: State, history: StepHistory) -> None:
        n = self._n
        h = np.zeros(1 + n)
        if history.prev_abs_grad_H is not None:
            h[0], h[1:] = 1.0, history.prev_abs_grad_H
        P = np.zeros((self._np, 1 + n))
        if history.prev_abs_grad_P:
            rows = [self._pair_index[key] for key in history.prev_abs_grad_P]
            P[rows, 0] = 1.0
            P[rows, 1:] = list(history.prev_abs_grad_P.values())
        state.get_mutable_discrete_state(self._history_H_index).SetFromVector(h)
        state.get_mutable_discrete_state(self._history_P_index).SetFromVector(P.reshape(-1))

    def _step_kinematics(self, context: Context) -> tuple:
        """``(q, tasks, pairs, error, x_dot_ref)`` of an update.

        Per descriptor (3 rows): a non-finite reference position holds the descriptor
        where it is (no error, no feed-forward); a non-finite velocity alone drops the
        feed-forward. The other descriptors and the constraints keep acting.
        """
        q, robot_context, x_ref, x_dot_ref = self._read_step_inputs(context)
        tasks, pairs = self._kin.evaluate(robot_context,
                                          jacobian_distance=self._jacobian_distance,
                                          max_distance=self._query_distance)
        error = x_ref - tasks.p_W.reshape(-1)
        finite = self._check_references(context.get_time(), x_ref, x_dot_ref)
        if finite is not None:
            position_ok, ok = finite
            error = np.where(np.repeat(position_ok, 3), error, 0.0)
            x_dot_ref = np.where(np.repeat(ok, 3), x_dot_ref, 0.0)
        return q, tasks, pairs, error, x_dot_ref

    def _make_native_step(self):
        """The compiled ``constrained_qp`` update (``core/_kernels.cpp``:
        ``QpControllerStep``), or None without the kernels (or for a joint type they do
        not cover)."""
        tables = self._kin.native_tables()
        if tables is None or self._pair_queries is None:
            return None
        tree, axes = tables
        c = self._method.constrained_qp
        no_limit = np.empty(0)
        return kernels.native.QpControllerStep(
            *tree, *axes, self._q_lower, self._q_upper, self._q_initial,
            no_limit if self._qdot_max is None else self._qdot_max, self._gains,
            c.damping, c.smoothing, c.null_space_smoothing, c.posture_gain, c.posture_weight,
            c.null_space_threshold,
            c.joint_limit_rate, c.safety_distance, c.influence_distance, c.collision_rate,
            c.collision_deceleration, self._dt, _CLAMP_COUNT_TOLERANCE)

    def _read_native_inputs(self, context: Context, discrete) -> tuple:
        """``(q, query, x_ref, x_dot_ref)`` of a compiled update: ``q`` a read-only view of
        the state (or the measured positions) and ``query`` the scene graph's
        ``QueryObject`` at ``q``, or a callable that returns it.

        Without measured feedback ``query`` calls :meth:`_scratch_query`: most steps need no
        Drake call (the closed-form pairs), so ``q`` is written into the scratch robot
        context only when the compiled step asks for the ``QueryObject``. The scratch
        context's plant context and ``QueryObject`` are looked up once per system context
        (pydrake returns the same objects while they are held; Drake's ``QueryObject``
        stays valid for its context and updates poses when queried)."""
        if self._measured_state is not None:
            q, robot_context, x_ref, x_dot_ref = self._read_step_inputs(context)
            return q, self._kin.query_object(robot_context), x_ref, x_dot_ref
        q = discrete.value(self._q_index)
        robot_context = self._scratch_robot_context.get_mutable_cache_entry_value(
            context).GetMutableValueOrThrow()
        held = self._scratch_views
        if held is None or held[0] is not robot_context:
            self._scratch_views = (robot_context, self._kin.plant_context(robot_context),
                                   self._kin.query_object(robot_context))
        return (q, lambda: self._scratch_query(q), self._reference_position.Eval(context),
                self._reference_velocity.Eval(context))

    def _scratch_query(self, q: np.ndarray):
        """The scratch robot context's ``QueryObject``, with ``q`` written into that context
        first (called by the compiled step when a pair needs Drake)."""
        _, plant_context, query = self._scratch_views
        self._plant.SetPositions(plant_context, q)
        return query

    def _finish_native_step(self, context: Context, out, flags: int, failed: int,
                            x_ref: np.ndarray, x_dot_ref: np.ndarray, started: float) -> None:
        """What a compiled step's ``flags`` report (the warnings of the numpy updates) and
        the next state's counters: one more step, a clamp and a failure (``failed``, the
        flag that counts as one) when ``flags`` has them, and the step's wall time."""
        native = kernels.native
        if flags & native.NON_FINITE_REFERENCE:
            self._check_references(context.get_time(), x_ref, x_dot_ref)  # warns
        if flags & native.NON_FINITE_STEP:
            self._log.warning("%s: non-finite step at t=%.4f; commanding zero joint "
                              "velocity", self._method.name, context.get_time())
        if flags & native.CLAMPED:
            self._log.debug("joint clamp at t=%.4f", context.get_time())
        counters = out.get_mutable_value(self._counters_index)  # the current ones, copied
        counters[0] += 1.0
        if flags & kernels.native.CLAMPED:
            counters[1] += 1.0
        if flags & failed:
            counters[2] += 1.0
        counters[3] = time.perf_counter() - started

    def _update_qp_native(self, context: Context, state: State) -> None:
        """:meth:`_update_qp` as one compiled call after Drake's query (same results up
        to rounding; the tests compare the two)."""
        started = time.perf_counter()
        discrete = context.get_discrete_state()  # the groups by index: fewer pybind calls
        q, query_object, x_ref, x_dot_ref = self._read_native_inputs(context, discrete)
        # Drake's query made, read and used in one call that writes the next state in place.
        out = state.get_mutable_discrete_state()
        flags = self._native_step.step_query(
            q, discrete.value(self._qdot_index), x_ref, x_dot_ref, query_object,
            self._pair_queries,
            self._jacobian_distance, self._query_distance,
            out.get_mutable_value(self._q_index), out.get_mutable_value(self._qdot_index),
            out.get_mutable_value(self._error_index),
            out.get_mutable_value(self._distance_index))
        self._finish_native_step(context, out, flags, kernels.native.FAILED, x_ref, x_dot_ref,
                                 started)

    def _make_native_paper_step(self, method):
        """The compiled update of ``hybrid``, ``weighting``, ``virtual_surface`` or
        ``clik`` (``core/_kernels.cpp``: ``PaperControllerStep``), or None: without the
        kernels, for another method, or for a config it does not cover (see the class
        docstring)."""
        tables = self._kin.native_tables()
        kind = type(method)
        if (tables is None or self._pair_queries is None
                or kind not in (Hybrid, Weighting, VirtualSurface, Clik)):
            return None
        p = self._method
        if not (p.clik.max_damping == 0 and p.clik.damping > 0):
            return None
        weighted = kind in (Hybrid, Weighting)
        if weighted and p.weighting.delta_rule != "gradient_change":
            return None
        weighting = p.weighting if weighted else None
        vs = p.virtual_surface if kind in (Hybrid, VirtualSurface) else None
        d_c = (p.hybrid_critical_distance if kind is Hybrid
               else vs.critical_distance if vs is not None else np.inf)
        guard = method.guard_distance(p)
        params = {
            "weighted": weighted,
            "use_joint_limits": bool(weighting and weighting.use_joint_limits),
            "redirect": vs is not None,
            "rho": weighting.rho if weighting else 1.0,
            "alpha": weighting.alpha if weighting else 1.0,
            "beta": weighting.beta if weighting else 1.0,
            "distance_floor": weighting.distance_floor if weighting else 1.0,
            "influence_distance": weighting.influence_distance if weighting else 0.0,
            "max_weight": weighting.max_weight if weighting else 1.0,
            "damping": p.clik.damping,
            "critical_distance": d_c,
            "restoring_rate": vs.restoring_rate if vs else 0.0,
            "max_redirect_speed": vs.max_redirect_speed if vs else 0.0,
            "min_redirect_effect": vs.min_redirect_effect if vs else 0.0,
            "guard_distance": -np.inf if guard is None else guard,
            "dt": self._dt,
            "clamp_tolerance": _CLAMP_COUNT_TOLERANCE,
        }
        counts = [len(t) for t in self._targets]
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        flat = [target for targets in self._targets for target in targets]
        descriptor = np.array([t[0] for t in flat], dtype=np.int64)
        sign = np.array([t[1] for t in flat], dtype=np.int64)
        tree, axes = tables
        return kernels.native.PaperControllerStep(
            *tree, *axes, self._q_lower, self._q_upper,
            np.empty(0) if self._qdot_max is None else self._qdot_max, self._gains,
            start, descriptor, sign, params)

    def _update_native(self, context: Context, state: State) -> None:
        """:meth:`_update` as one compiled call after Drake's query (same results up to
        rounding; the tests compare the two). A step the kernel defers runs
        :meth:`_update`."""
        started = time.perf_counter()
        discrete = context.get_discrete_state()
        q, query_object, x_ref, x_dot_ref = self._read_native_inputs(context, discrete)
        # Drake's query made, read and used in one call that writes the next state in place.
        out = state.get_mutable_discrete_state()
        view = out.get_mutable_value
        flags = self._native_paper_step.step_query(
            q, x_ref, x_dot_ref, query_object, self._pair_queries, self._jacobian_distance,
            self._query_distance, discrete.value(self._history_H_index),
            discrete.value(self._history_P_index), view(self._q_index),
            view(self._qdot_index), view(self._error_index), view(self._distance_index),
            view(self._weights_index), view(self._history_H_index),
            view(self._history_P_index))
        native = kernels.native
        if flags & native.DEFER:
            self.native_deferrals += 1
            self._log.debug("compiled step deferred to numpy at t=%.4f: %s", context.get_time(),
                            native.PaperControllerStep.last_deferral())
            self._update_numpy(context, state, started)
            return
        self._finish_native_step(context, out, flags, native.FALLBACK, x_ref, x_dot_ref,
                                 started)

    def _update_qp(self, context: Context, state: State) -> None:
        """The ``constrained_qp`` step (``core.constrained_qp``), without the Δ-rule
        history and weights of the paper's methods (``weights`` stays all ones)."""
        started = time.perf_counter()
        q, tasks, pairs, error, x_dot_ref = self._step_kinematics(context)
        try:
            problem = build_qp(
                self._method.constrained_qp, J=tasks.J, v=x_dot_ref + self._gains * error,
                q=q, q_min=self._q_lower, q_max=self._q_upper, q_nominal=self._q_initial,
                qdot_prev=context.get_discrete_state(self._qdot_index).get_value(),
                qdot_max=self._qdot_max, pair_distance=pairs.distance[pairs.active],
                pair_gradient=pairs.gradient, dt=self._dt)
            step = solve_qp(problem)
        except np.linalg.LinAlgError:  # only from non-finite kinematics
            step = QpStep(qdot=np.full(self._n, np.nan), softened=False, failed=True)
        qdot = step.qdot
        if not np.isfinite(qdot).all():
            self._log.warning("constrained_qp: non-finite step at t=%.4f; commanding zero "
                              "joint velocity", context.get_time())
            qdot = np.zeros(self._n)
        self._finish_bounded_step(context, state, started=started, q=q, qdot=qdot,
                                  error=error, fallback=step.failed)
        state.get_mutable_discrete_state(self._distance_index).SetFromVector(
            np.minimum(pairs.distance, self._query_distance))

    def _update(self, context: Context, state: State) -> None:
        """The paper's methods' update in numpy (``clik_step``; the reference of
        :meth:`_update_native`)."""
        self._update_numpy(context, state, time.perf_counter())

    def _update_numpy(self, context: Context, state: State, started: float) -> None:
        history = self._read_history(context)
        q, tasks, pairs, error, x_dot_ref = self._step_kinematics(context)
        step_input = StepInput(
            q=q, q_min=self._q_lower, q_max=self._q_upper, J=tasks.J,
            x_dot_ref=x_dot_ref, error=error, gains=self._gains,
            pair_keys=tuple(self._pair_keys[i] for i in pairs.active),
            pair_distance=pairs.distance[pairs.active],
            pair_gradient=pairs.gradient, pair_normal=pairs.nhat_BA_W,
            pair_targets=[self._targets[i] for i in pairs.active],
            num_checked_pairs=self._np, dt=self._dt, qdot_max=self._qdot_max,
            q_nominal=self._q_initial,
            qdot_prev=context.get_discrete_state(self._qdot_index).get_value())
        result = clik_step(self._method, step_input, history, config_validated=True)
        self._finish_step(context, state, started=started, q=q, qdot=result.qdot,
                          error=error, fallback=bool(result.fallback_used))
        state.get_mutable_discrete_state(self._distance_index).SetFromVector(
            np.minimum(pairs.distance, self._query_distance))
        state.get_mutable_discrete_state(self._weights_index).SetFromVector(result.w)
        self._write_history(state, result.history)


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

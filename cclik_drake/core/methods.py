"""Method configurations and the stateless per-step solve of every CLIK variant."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

import logging
import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from cclik_drake.core.clik import (
    limit_joint_velocity,
    saturate_joint_velocity,
    stack_task_command,
)
from cclik_drake.core.collision_weighting import (
    DEFAULT_DISTANCE_FLOOR,
    MAX_WEIGHT,
    collision_gradient,
    collision_potential_derivative,
    collision_weights,
    composite_weights,
)
from cclik_drake.core.constrained_qp import ConstrainedQpConfig, build_qp, solve_qp
from cclik_drake.core.gradient_projection import gradient_projection_velocity
from cclik_drake.core.joint_limit_weighting import joint_limit_gradient, joint_limit_weights
from cclik_drake.core.pseudo_inverse import (
    damping_schedule,
    solve_weighted_damped,
    weighted_damped_pinv,
)
from cclik_drake.core.virtual_surface import VirtualSurfacePairs, virtual_surface_velocity
from cclik_drake.exceptions import ConfigError

__all__ = [
    "METHOD_NAMES",
    "ClikConfig",
    "GradientProjectionConfig",
    "MethodConfig",
    "StepHistory",
    "StepInput",
    "StepResult",
    "VirtualSurfaceConfig",
    "WeightingConfig",
    "clik_step",
]

_logger = logging.getLogger(__name__)

#: Valid values of :attr:`MethodConfig.name`.
DELTA_RULES = ("gradient_change", "predicted_motion")
"""Valid ``WeightingConfig.delta_rule`` values (see the field's comment)."""

METHOD_NAMES = ("clik", "weighting", "gradient_projection", "virtual_surface", "hybrid",
                "constrained_qp")

DEFAULT_METHOD = "constrained_qp"
"""The method of every command and scenario that names none (``docs/constrained_qp.md``)."""


def _require(ok: bool, what: str, value: object) -> None:
    if not ok:
        raise ConfigError(f"expected {what}, got {value!r}")


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


@dataclass
class ClikConfig:
    """Parameters of the CLIK core shared by every method (eqs 7-8)."""

    # Damping lambda of eq 8 [m/rad for position rows; same units as the singular values
    # of J W^-1/2].
    damping: float = 0.05
    # Default per-descriptor feedback gain K_k of eq 7, expanded by the caller into
    # StepInput.gains [1/s].
    gains: float = 20.0
    # Extra damping at a singularity for the variable-damping schedule; 0 turns it off
    # [same units as damping].
    max_damping: float = 0.0
    # Smallest singular value of J W^-1/2 below which the extra damping starts
    # [same units as damping].
    singular_threshold: float = 0.05

    def validate(self) -> None:
        """Raises ConfigError when a field is out of range."""
        _require(_finite(self.damping) and self.damping >= 0, "clik.damping >= 0", self.damping)
        _require(_finite(self.gains) and self.gains >= 0, "clik.gains >= 0 [1/s]", self.gains)
        _require(
            _finite(self.max_damping) and self.max_damping >= 0,
            "clik.max_damping >= 0",
            self.max_damping,
        )
        _require(
            _finite(self.singular_threshold) and self.singular_threshold > 0,
            "clik.singular_threshold > 0",
            self.singular_threshold,
        )


def _validate_potential(prefix: str, rho: float, alpha: float, beta: float, floor: float) -> None:
    for name, value in (("rho", rho), ("alpha", alpha), ("beta", beta), ("distance_floor", floor)):
        _require(_finite(value) and value > 0, f"{prefix}.{name} > 0", value)


@dataclass
class WeightingConfig:
    """Joint-limit and collision weighting matrix W (eqs 9-23)."""

    # Amplitude rho of the collision potential, eq 17 [-].
    rho: float = 1.0
    # Exponential decay rate alpha of eq 17 [1/m].
    alpha: float = 50.0
    # Power-law exponent beta of eq 17 [-].
    beta: float = 2.0
    # Distances below this are evaluated at it in eqs 17-18 [m].
    distance_floor: float = DEFAULT_DISTANCE_FLOOR
    # Pairs farther than this contribute W_COL_j = I in eq 21 [m].
    influence_distance: float = 0.15
    # Whether the joint-limit weighting W_JL (eq 10) is used; off means W_JL = I.
    use_joint_limits: bool = True
    # Cap on every diagonal entry of the composite W (eq 22) [-].
    max_weight: float = MAX_WEIGHT
    # How "moving toward the constraint" is decided in eqs 10 and 16:
    # "gradient_change" (the paper: Delta|dH/dq_i|, Delta|dP/dq_i| >= 0 against the
    # previous step) or "predicted_motion" (a deviation: joint i is weighted when its
    # motion in the unweighted solution J+ (x_dot_r + K e) increases H or P_j, i.e.
    # sign(dP/dq_i * qdot_i) > 0; no history, no flicker while a pair is held at a
    # constant distance).
    delta_rule: str = "gradient_change"

    def validate(self) -> None:
        """Raises ConfigError when a field is out of range."""
        _validate_potential("weighting", self.rho, self.alpha, self.beta, self.distance_floor)
        _require(
            _finite(self.influence_distance) and self.influence_distance > 0,
            "weighting.influence_distance > 0 [m]",
            self.influence_distance,
        )
        _require(
            isinstance(self.use_joint_limits, bool),
            "weighting.use_joint_limits true or false",
            self.use_joint_limits,
        )
        _require(
            _finite(self.max_weight) and self.max_weight >= 1,
            "weighting.max_weight >= 1",
            self.max_weight,
        )
        _require(
            self.delta_rule in DELTA_RULES,
            f"weighting.delta_rule one of {', '.join(DELTA_RULES)}",
            self.delta_rule,
        )


@dataclass
class GradientProjectionConfig:
    """Gradient projection baseline: null-space descent of the collision potential."""

    # Step size k of the null-space descent -k grad(P_total) [rad^2/s per unit of P].
    gain: float = 1e-4
    # Amplitude rho of the collision potential, eq 17 [-].
    rho: float = 1.0
    # Exponential decay rate alpha of eq 17 [1/m].
    alpha: float = 50.0
    # Power-law exponent beta of eq 17 [-].
    beta: float = 2.0
    # Distances below this are evaluated at it in eqs 17-18 [m].
    distance_floor: float = DEFAULT_DISTANCE_FLOOR
    # Pairs farther than this are left out of grad(P_total) [m].
    influence_distance: float = 0.15

    def validate(self) -> None:
        """Raises ConfigError when a field is out of range."""
        _require(
            _finite(self.influence_distance) and self.influence_distance > 0,
            "gradient_projection.influence_distance > 0 [m]",
            self.influence_distance,
        )
        _require(
            _finite(self.gain) and self.gain >= 0,
            "gradient_projection.gain >= 0",
            self.gain,
        )
        _validate_potential(
            "gradient_projection", self.rho, self.alpha, self.beta, self.distance_floor
        )


@dataclass
class VirtualSurfaceConfig:
    """Virtual-surface redirection (section V; see ``core.virtual_surface``)."""

    # Critical distance d_c of the virtual surface used alone [m].
    critical_distance: float = 0.05
    # Rate kappa at which a pair inside d_c/2 is pushed back out [1/s] (capped at 1/dt).
    restoring_rate: float = 10.0
    # Cap on the redirect speed of each pair [m/s].
    max_redirect_speed: float = 2.0
    # Smallest effect A_jj of a redirect on its pair's normal velocity for the pair to be
    # served by redirection instead of the joint-space fallback [-].
    min_redirect_effect: float = 1e-3

    def validate(self) -> None:
        """Raises ConfigError when a field is out of range."""
        _require(
            _finite(self.critical_distance) and self.critical_distance > 0,
            "virtual_surface.critical_distance > 0 [m]",
            self.critical_distance,
        )
        _require(
            _finite(self.restoring_rate) and self.restoring_rate >= 0,
            "virtual_surface.restoring_rate >= 0 [1/s]",
            self.restoring_rate,
        )
        _require(
            _finite(self.max_redirect_speed) and self.max_redirect_speed >= 0,
            "virtual_surface.max_redirect_speed >= 0 [m/s]",
            self.max_redirect_speed,
        )
        _require(
            _finite(self.min_redirect_effect) and self.min_redirect_effect >= 0,
            "virtual_surface.min_redirect_effect >= 0",
            self.min_redirect_effect,
        )


@dataclass
class MethodConfig:
    """Which constrained-CLIK method runs, with the parameters of every method."""

    # One of METHOD_NAMES: "clik" (eq 7, W = I), "weighting" (eqs 10-23 -> eq 7),
    # "gradient_projection" (section III baseline), "virtual_surface" (eq 24, W = I),
    # "hybrid" (weighted J* in eq 24) or "constrained_qp" (beyond the paper: eq 7 as a
    # QP with joint limits, speeds and eq 24's normal velocity as inequalities; default).
    name: str = DEFAULT_METHOD
    # Damping and default gains of eqs 7-8 (all methods).
    clik: ClikConfig = field(default_factory=ClikConfig)
    # Weighting matrix W (methods "weighting" and "hybrid").
    weighting: WeightingConfig = field(default_factory=WeightingConfig)
    # Null-space gradient descent (method "gradient_projection").
    gradient_projection: GradientProjectionConfig = field(default_factory=GradientProjectionConfig)
    # Virtual surface ("virtual_surface"; "hybrid" uses it with hybrid_critical_distance).
    virtual_surface: VirtualSurfaceConfig = field(default_factory=VirtualSurfaceConfig)
    # Critical distance d_c of the hybrid method (the paper's 2.5 cm) [m].
    hybrid_critical_distance: float = 0.025
    # The QP step (method "constrained_qp"; it uses clik.gains for K).
    constrained_qp: ConstrainedQpConfig = field(default_factory=ConstrainedQpConfig)

    def validate(self) -> None:
        """Raises ConfigError naming the valid choices when a field is invalid."""
        if self.name not in METHOD_NAMES:
            raise ConfigError(
                f"unknown method name {self.name!r}; expected one of {', '.join(METHOD_NAMES)}"
            )
        for sub, cls in (
            (self.clik, ClikConfig),
            (self.weighting, WeightingConfig),
            (self.gradient_projection, GradientProjectionConfig),
            (self.virtual_surface, VirtualSurfaceConfig),
            (self.constrained_qp, ConstrainedQpConfig),
        ):
            if not isinstance(sub, cls):
                raise ConfigError(f"expected a {cls.__name__}, got {type(sub).__name__}")
            sub.validate()
        _require(
            _finite(self.hybrid_critical_distance) and self.hybrid_critical_distance > 0,
            "hybrid_critical_distance > 0 [m]",
            self.hybrid_critical_distance,
        )


class StepInput(NamedTuple):
    """Everything one control step needs (m task rows, n joints, k near pairs)."""

    #: Joint positions, shape (n,) [rad].
    q: NDArray[np.float64]
    #: Lower joint limits, shape (n,) [rad] (-inf allowed).
    q_min: NDArray[np.float64]
    #: Upper joint limits, shape (n,) [rad] (inf allowed).
    q_max: NDArray[np.float64]
    #: Task Jacobian, shape (m, n).
    J: NDArray[np.float64]
    #: Reference task velocity, shape (m,) [m/s, rad/s].
    x_dot_ref: NDArray[np.float64]
    #: Task error, shape (m,) [m, rad].
    error: NDArray[np.float64]
    #: Diagonal of K, shape (m,) [1/s].
    gains: NDArray[np.float64]
    #: Stable identities of the k pairs within the influence distance.
    pair_keys: tuple[Hashable, ...]
    #: Signed distances, shape (k,) [m].
    pair_distance: NDArray[np.float64]
    #: Distance gradients d(d_j)/dq, shape (k, n) [m/rad].
    pair_gradient: NDArray[np.float64]
    #: Unit normals from B to A, shape (k, 3).
    pair_normal: NDArray[np.float64]
    #: Redirect targets of each pair: lists of (descriptor index, sign +1 A / -1 B).
    pair_targets: Sequence[Sequence[tuple[int, int]]]
    #: N_c of eqs 21 and 23: every pair checked for collision (>= k).
    num_checked_pairs: int
    #: Control period [s] (caps the virtual surface's restoring rate at 1/dt).
    dt: float
    #: Task rows per descriptor, 3 (positions) or 6 ([omega; p] per eq 2).
    rows_per_descriptor: int = 3
    #: Joint speed limits, shape (n,) [rad/s or m/s] (inf = unlimited), or None (no limit);
    #: see :func:`_apply_velocity_limit`.
    qdot_max: NDArray[np.float64] | None = None
    #: Posture the constrained_qp regularisation pulls towards, shape (n,); None: q.
    q_nominal: NDArray[np.float64] | None = None
    #: Joint velocity of the previous step (constrained_qp smoothing), shape (n,); None: 0.
    qdot_prev: NDArray[np.float64] | None = None


class StepHistory(NamedTuple):
    """What the Delta rules of eqs 10 and 16 remember between steps."""

    #: |dH/dq| of the previous step, shape (n,), or None (first step).
    prev_abs_grad_H: NDArray[np.float64] | None
    #: |dP_j/dq| of the previous step, shape (n,), keyed by the pair's stable identity.
    prev_abs_grad_P: dict[Hashable, NDArray[np.float64]]


class StepResult(NamedTuple):
    """Output of :func:`clik_step` (always finite)."""

    #: Joint velocity, shape (n,) [rad/s].
    qdot: NDArray[np.float64]
    #: Diagonal of the W used, shape (n,) (ones for unweighted methods) [-].
    w: NDArray[np.float64]
    #: History to pass to the next step.
    history: StepHistory
    #: Reference task velocity actually used (redirected by the virtual surface),
    #: shape (m,) [m/s, rad/s].
    x_dot_ref_used: NDArray[np.float64]
    #: Per-row factor of K (eq 24's K'), shape (m,) (ones without virtual surface).
    gain_scale: NDArray[np.float64]
    #: Pairs inside the virtual surface's critical distance, shape (k,).
    vs_active: NDArray[np.bool_]
    #: Whether the virtual surface needed its joint-space fallback this step.
    fallback_used: bool
    #: Damping lambda used in eq 8.
    damping: float


_EMPTY_HISTORY = StepHistory(prev_abs_grad_H=None, prev_abs_grad_P={})


class _Checked(NamedTuple):
    q: NDArray[np.float64]
    q_min: NDArray[np.float64]
    q_max: NDArray[np.float64]
    J: NDArray[np.float64]
    x_dot_ref: NDArray[np.float64]
    error: NDArray[np.float64]
    gains: NDArray[np.float64]
    keys: tuple[Hashable, ...]
    d: NDArray[np.float64]
    G: NDArray[np.float64]
    normals: NDArray[np.float64]
    targets: list[list[tuple[int, int]]]


def _check_input(inp: StepInput) -> _Checked:
    """Validates shapes of a StepInput (ConfigError) and converts to arrays."""
    J = np.asarray(inp.J, dtype=float)
    if J.ndim != 2:
        raise ConfigError(f"expected StepInput.J of shape (m, n), got {J.shape}")
    m, n = J.shape
    arrays = {}
    for name, size in (("q", n), ("q_min", n), ("q_max", n)):
        arrays[name] = np.asarray(getattr(inp, name), dtype=float)
        if arrays[name].shape != (size,):
            raise ConfigError(
                f"expected StepInput.{name} of shape ({size},), got {arrays[name].shape}"
            )
    for name in ("x_dot_ref", "error", "gains"):
        arrays[name] = np.asarray(getattr(inp, name), dtype=float)
        if arrays[name].shape != (m,):
            raise ConfigError(
                f"expected StepInput.{name} of shape ({m},), got {arrays[name].shape}"
            )
    keys = tuple(inp.pair_keys)
    k = len(keys)
    if len(set(keys)) != k:
        raise ConfigError("expected unique StepInput.pair_keys (one stable identity per pair)")
    d = np.asarray(inp.pair_distance, dtype=float).reshape(-1)
    G = np.asarray(inp.pair_gradient, dtype=float)
    normals = np.asarray(inp.pair_normal, dtype=float)
    if k == 0:
        G = G.reshape(0, n) if G.size == 0 else G
        normals = normals.reshape(0, 3) if normals.size == 0 else normals
    targets = [list(t) for t in inp.pair_targets]
    if d.shape != (k,) or G.shape != (k, n) or normals.shape != (k, 3) or len(targets) != k:
        raise ConfigError(
            f"expected {k} pairs (one per key): pair_distance ({k},), pair_gradient ({k}, {n}), "
            f"pair_normal ({k}, 3), {k} target lists; got {d.shape}, {G.shape}, "
            f"{normals.shape}, {len(targets)}"
        )
    if not (isinstance(inp.num_checked_pairs, int | np.integer) and inp.num_checked_pairs >= k):
        raise ConfigError(
            f"expected StepInput.num_checked_pairs an integer >= {k} (the given pairs), got "
            f"{inp.num_checked_pairs!r}"
        )
    _require(_finite(float(inp.dt)) and inp.dt >= 0, "StepInput.dt >= 0 [s]", inp.dt)
    return _Checked(
        q=arrays["q"],
        q_min=arrays["q_min"],
        q_max=arrays["q_max"],
        J=J,
        x_dot_ref=arrays["x_dot_ref"],
        error=arrays["error"],
        gains=arrays["gains"],
        keys=keys,
        d=d,
        G=G,
        normals=normals,
        targets=targets,
    )


def _predicted_weights(grad: NDArray[np.float64], qdot0: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """``delta_rule="predicted_motion"``: 1 + |g_i| where q̇0_i increases the potential."""
    return np.where(grad * qdot0 > 0.0, 1.0 + np.abs(grad), 1.0)


def _weights(
    cfg: WeightingConfig, x: _Checked, num_checked_pairs: int, history: StepHistory,
    damping: float = 0.0,
) -> tuple[NDArray[np.float64], StepHistory]:
    """Composite W of eqs 10, 16, 21-23 and the history for the next step.

    Vectorised over the k pairs: row j of the (k, n) arrays is pair ``x.keys[j]``
    (eq 20's chain rule row by row, then eq 16's rule against that pair's own history).
    """
    n = x.q.shape[0]
    predicted = cfg.delta_rule == "predicted_motion"
    if predicted:
        v0 = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
        qdot0 = solve_weighted_damped(x.J, None, damping, v0)  # (n,) unweighted intent
    if cfg.use_joint_limits:
        grad_H = joint_limit_gradient(x.q, x.q_min, x.q_max)  # (n,)
        w_jl = (_predicted_weights(grad_H, qdot0) if predicted
                else joint_limit_weights(grad_H, history.prev_abs_grad_H))  # (n,)
        prev_H = np.abs(grad_H)
    else:
        w_jl = np.ones(n)
        prev_H = None
    k = len(x.keys)
    dP_dd = collision_potential_derivative(x.d, cfg.rho, cfg.alpha, cfg.beta,
                                           cfg.distance_floor)  # (k,) eq 18
    grad_P = np.reshape(dP_dd, (k, 1)) * x.G  # (k, n) eq 20 per pair
    abs_P = np.abs(grad_P)
    if predicted:
        W_pairs = np.where(grad_P * qdot0 > 0.0, 1.0 + abs_P, 1.0)
    else:
        # eq 16 per pair; a pair without history has prev = 0, i.e. counts as approaching.
        prev = np.zeros((k, n))
        previous = history.prev_abs_grad_P
        for j, key in enumerate(x.keys):
            p = previous.get(key)
            if p is not None:
                prev[j] = p
        W_pairs = collision_weights(grad_P, prev)
    W_pairs = W_pairs[x.d <= cfg.influence_distance]  # (k_near, n) W_COL_j diagonals
    w = composite_weights(w_jl, W_pairs, num_checked_pairs, max_weight=cfg.max_weight)
    prev_P = dict(zip(x.keys, abs_P, strict=True))
    return w, StepHistory(prev_abs_grad_H=prev_H, prev_abs_grad_P=prev_P)


def _zero_result(x: StepInput, history: StepHistory | None, damping: float) -> StepResult:
    J = np.asarray(x.J, dtype=float)
    m, n = J.shape
    x_dot_ref = np.asarray(x.x_dot_ref, dtype=float)
    x_dot_ref = np.where(np.isfinite(x_dot_ref), x_dot_ref, 0.0)
    return StepResult(
        qdot=np.zeros(n),
        w=np.ones(n),
        history=_EMPTY_HISTORY if history is None else history,
        x_dot_ref_used=x_dot_ref,
        gain_scale=np.ones(m),
        vs_active=np.zeros(len(x.pair_keys), dtype=bool),
        fallback_used=False,
        damping=damping if math.isfinite(damping) else 0.0,
    )


def clik_step(
    config: MethodConfig, inp: StepInput, history: StepHistory | None = None, *,
    config_validated: bool = False,
) -> StepResult:
    """One stateless step of the configured method (eqs 7-8, 10, 16, 21-24).

    .. math::

        \\dot q =
        \\begin{cases}
            J^*_{W=I} (\\dot x_r + K e) & \\text{clik (eqs 7-8)}\\\\
            J^*_W (\\dot x_r + K e) & \\text{weighting, W from eqs 10, 16, 21-23}\\\\
            J^+ v + (I - J^+ J)(-k \\nabla P_{total}) & \\text{gradient projection}\\\\
            J^*_{W=I} (\\dot x_r' + K' e) + \\delta & \\text{virtual surface (eq 24)}\\\\
            J^*_W (\\dot x_r' + K' e) + \\delta & \\text{hybrid (eq 24, weighted)}
        \\end{cases}

    The joint-limit weighting belongs to "weighting" and "hybrid" only. The Delta rules
    of eqs 10 and 16 compare with ``history``; the per-pair history is keyed by
    ``inp.pair_keys``, so a pair keeps its own history when others appear, vanish or
    change order, and a pair absent from the previous step has none (weighted). Pairs
    absent this step are dropped from the returned history. The damping follows
    :func:`~cclik_drake.core.pseudo_inverse.damping_schedule` (constant unless
    ``config.clik.max_damping > 0``). The virtual surface's restoring rate is capped at
    ``1/inp.dt`` so one step never pushes a pair beyond :math:`d_c/2`.

    The output is always finite: non-finite inputs or intermediates give a zero
    ``qdot`` (and the unchanged history) with a logged warning.

    Args:
        config: Method and parameters; validated here.
        inp: The step's inputs (shapes validated here).
        history: The previous step's ``result.history``, or None on the first step.
        config_validated: True skips ``config.validate()`` when the caller has validated
            this (unchanged) config already, e.g. a controller at construction; it runs
            at the control rate, where re-validating every field each step is waste.

    Returns:
        A :class:`StepResult`.

    Raises:
        ConfigError: On an invalid config or inconsistent input shapes.
    """
    if not config_validated:
        config.validate()
    x = _check_input(inp)
    history = _EMPTY_HISTORY if history is None else history
    lam0 = float(config.clik.damping)
    values = (x.q, x.J.ravel(), x.x_dot_ref, x.error, x.gains, x.d, x.G.ravel(),
              x.normals.ravel())
    if not np.isfinite(np.concatenate(values)).all():
        _logger.warning("clik_step: non-finite input; commanding zero joint velocity")
        return _zero_result(inp, history, lam0)
    try:
        with np.errstate(all="ignore"):
            result = _solve(config, x, inp, history)
            result = _apply_velocity_limit(config, x, inp, result)
    except (np.linalg.LinAlgError, FloatingPointError, RuntimeError) as err:
        _logger.warning(
            "clik_step: %s failed (%s); commanding zero joint velocity", config.name, err
        )
        return _zero_result(inp, history, lam0)
    finite = (result.qdot, result.w, result.x_dot_ref_used, result.gain_scale)
    if not np.isfinite(np.concatenate(finite)).all() or not math.isfinite(result.damping):
        _logger.warning(
            "clik_step: non-finite %s result; commanding zero joint velocity", config.name
        )
        return _zero_result(inp, history, lam0)
    return result


def _apply_velocity_limit(
    config: MethodConfig, x: _Checked, inp: StepInput, result: StepResult
) -> StepResult:
    """Joint-velocity limits (not in the paper) that keep the constraint guarantees.

    For clik, weighting, virtual_surface and hybrid the over-limit joints are saturated
    and the task is re-solved with the others (:func:`saturate_joint_velocity`, same W and
    λ, with the task command the method used, including the virtual surface's redirected
    reference and reduced gains). The virtual surface's guarantee is kept: if the
    saturated velocity would let any pair below d_c approach faster than the uniformly
    scaled solution does, the uniformly scaled one (:func:`limit_joint_velocity`, which
    preserves every pair's sign of approach) is used instead; it is also used for
    gradient projection and when the joint-space fallback was needed.
    """
    if inp.qdot_max is None or config.name == "constrained_qp":
        return result  # the QP's bounds hold the limit already
    qdot_max = np.asarray(inp.qdot_max, dtype=float)
    if (np.abs(result.qdot) <= qdot_max).all():
        return result
    uniform, _ = limit_joint_velocity(result.qdot, qdot_max)
    if config.name == "gradient_projection" or result.fallback_used:
        return result._replace(qdot=uniform)
    v = result.x_dot_ref_used + result.gain_scale * x.gains * x.error  # (m,)
    saturated, _ = saturate_joint_velocity(x.J, result.w, result.damping, v, result.qdot,
                                           qdot_max)
    if config.name in ("virtual_surface", "hybrid") and x.d.size:
        d_c = (config.virtual_surface.critical_distance if config.name == "virtual_surface"
               else config.hybrid_critical_distance)
        G = x.G[x.d < d_c]  # (k_active, n)
        if G.size and (G @ saturated < np.minimum(0.0, G @ uniform) - 1e-12).any():
            return result._replace(qdot=uniform)
    return result._replace(qdot=saturated)


def _solve(config: MethodConfig, x: _Checked, inp: StepInput, history: StepHistory) -> StepResult:
    """Dispatches on ``config.name``; see :func:`clik_step`."""
    name = config.name
    c = config.clik
    m, n = x.J.shape
    k = len(x.keys)
    new_history = _EMPTY_HISTORY
    if name in ("weighting", "hybrid"):
        w, new_history = _weights(config.weighting, x, int(inp.num_checked_pairs), history,
                                  damping=c.damping)
    else:
        w = np.ones(n)
    lam = damping_schedule(
        x.J,
        w,
        damping=c.damping,
        max_damping=c.max_damping,
        singular_threshold=c.singular_threshold,
    )
    no_vs = {
        "x_dot_ref_used": x.x_dot_ref.copy(),
        "gain_scale": np.ones(m),
        "vs_active": np.zeros(k, dtype=bool),
        "fallback_used": False,
    }
    if name in ("clik", "weighting"):
        v = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
        qdot = solve_weighted_damped(x.J, w, lam, v)
        return StepResult(qdot=qdot, w=w, history=new_history, damping=lam, **no_vs)
    if name == "constrained_qp":
        v = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
        problem = build_qp(
            config.constrained_qp, J=x.J, v=v, q=x.q, q_min=x.q_min, q_max=x.q_max,
            q_nominal=x.q if inp.q_nominal is None else np.asarray(inp.q_nominal, float),
            qdot_prev=np.zeros(n) if inp.qdot_prev is None else np.asarray(inp.qdot_prev,
                                                                           float),
            qdot_max=None if inp.qdot_max is None else np.asarray(inp.qdot_max, float),
            pair_distance=x.d, pair_gradient=x.G, dt=float(inp.dt))
        step = solve_qp(problem)
        return StepResult(qdot=step.qdot, w=w, history=new_history,
                          damping=config.constrained_qp.damping,
                          **{**no_vs, "fallback_used": step.failed})
    if name == "gradient_projection":
        gp = config.gradient_projection
        grad_total = np.zeros(n)
        for d_j, g_j in zip(x.d, x.G, strict=True):
            grad_total += collision_gradient(d_j, g_j, gp.rho, gp.alpha, gp.beta, gp.distance_floor)
        qdot = gradient_projection_velocity(
            x.J, x.x_dot_ref, x.error, x.gains, grad_total, gp.gain, lam
        )
        return StepResult(qdot=qdot, w=w, history=new_history, damping=lam, **no_vs)
    # "virtual_surface" and "hybrid": eq 24 with the (weighted) J*.
    vs = config.virtual_surface
    d_c = vs.critical_distance if name == "virtual_surface" else config.hybrid_critical_distance
    if not (x.d < d_c).any():
        # No pair inside d_c: eq 24 reduces to eq 7 (virtual_surface_velocity would return
        # J* (x_dot_r + K e)); one solve instead of forming J*.
        v = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
        qdot = solve_weighted_damped(x.J, w, lam, v)
        return StepResult(qdot=qdot, w=w, history=new_history, damping=lam, **no_vs)
    kappa = vs.restoring_rate if inp.dt <= 0 else min(vs.restoring_rate, 1.0 / float(inp.dt))
    J_star = weighted_damped_pinv(x.J, w, lam)  # (n, m)
    res = virtual_surface_velocity(
        J_star,
        x.x_dot_ref,
        x.error,
        x.gains,
        VirtualSurfacePairs(d=x.d, G=x.G, normals=x.normals, targets=x.targets),
        d_c,
        restoring_rate=kappa,
        max_redirect_speed=vs.max_redirect_speed,
        rows_per_descriptor=int(inp.rows_per_descriptor),
        min_redirect_effect=vs.min_redirect_effect,
        joint_weights=w,
    )
    return StepResult(
        qdot=res.qdot,
        w=w,
        history=new_history,
        x_dot_ref_used=res.x_dot_ref_modified,
        gain_scale=res.gain_scale,
        vs_active=res.active,
        fallback_used=bool(res.used_fallback.any()),
        damping=lam,
    )

"""Method ``weighting``: the joint-limit and collision weighting matrix W (eqs 9-23)
in the weighted CLIK of eqs 7-8 (the paper's proposed method; ``docs/method.md``
(M10)-(M20))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cclik_drake.core.clik import stack_task_command
from cclik_drake.core.collision_weighting import (
    DEFAULT_DISTANCE_FLOOR,
    MAX_WEIGHT,
    collision_potential_derivative,
    collision_weights,
    composite_weights,
)
from cclik_drake.core.joint_limit_weighting import joint_limit_gradient, joint_limit_weights
from cclik_drake.core.methods.base import (
    CheckedInput,
    Method,
    MethodParams,
    StepHistory,
    StepInput,
    StepResult,
    damping,
    finite,
    require,
    weighted_step,
)
from cclik_drake.core.pseudo_inverse import solve_weighted_damped

__all__ = ["DELTA_RULES", "Weighting", "WeightingConfig", "WeightingMethod", "joint_weights",
           "validate_potential"]

DELTA_RULES = ("gradient_change", "predicted_motion")
"""Valid ``WeightingConfig.delta_rule`` values (see the field's comment)."""


def validate_potential(prefix: str, rho: float, alpha: float, beta: float,
                       floor: float) -> None:
    """Raises ConfigError unless the parameters of eq 17 are all > 0."""
    for name, value in (("rho", rho), ("alpha", alpha), ("beta", beta), ("distance_floor", floor)):
        require(finite(value) and value > 0, f"{prefix}.{name} > 0", value)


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
        validate_potential("weighting", self.rho, self.alpha, self.beta, self.distance_floor)
        require(
            finite(self.influence_distance) and self.influence_distance > 0,
            "weighting.influence_distance > 0 [m]",
            self.influence_distance,
        )
        require(
            isinstance(self.use_joint_limits, bool),
            "weighting.use_joint_limits true or false",
            self.use_joint_limits,
        )
        require(
            finite(self.max_weight) and self.max_weight >= 1,
            "weighting.max_weight >= 1",
            self.max_weight,
        )
        require(
            self.delta_rule in DELTA_RULES,
            f"weighting.delta_rule one of {', '.join(DELTA_RULES)}",
            self.delta_rule,
        )


@dataclass
class WeightingMethod(MethodParams):
    """Method ``weighting``'s config (YAML ``!WeightingMethod``)."""

    # Weighting matrix W.
    weighting: WeightingConfig = field(default_factory=WeightingConfig)


def _predicted_weights(grad: NDArray[np.float64], qdot0: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """``delta_rule="predicted_motion"``: 1 + |g_i| where q̇0_i increases the potential
    (``docs/method.md`` (M13))."""
    return np.where(grad * qdot0 > 0.0, 1.0 + np.abs(grad), 1.0)


def joint_weights(
    cfg: WeightingConfig, x: CheckedInput, num_checked_pairs: int, history: StepHistory,
    damping: float = 0.0,
) -> tuple[NDArray[np.float64], StepHistory]:
    """Composite W of eqs 10, 16, 21-23 and the history for the next step
    (``docs/method.md`` (M11)-(M20)).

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


class Weighting(Method):
    """q̇ = J*_W (ẋ_r + K e) with W of eqs 10, 16, 21-23."""

    name = "weighting"
    config_class = WeightingMethod

    def influence_distance(self, config: WeightingMethod) -> float:
        """Pairs beyond ``weighting.influence_distance`` contribute W_COL_j = I (eq 21)."""
        return config.weighting.influence_distance

    def solve(self, config: WeightingMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Eq 7 with the weighted damped pseudo-inverse of eq 8."""
        w, new_history = joint_weights(config.weighting, x, int(inp.num_checked_pairs),
                                       history, damping=config.clik.damping)
        return weighted_step(x, w, damping(config.clik, x, w), new_history)

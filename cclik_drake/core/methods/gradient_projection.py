"""Method ``gradient_projection``: the section III baseline, null-space descent of the
collision potential of eq 17 (``docs/method.md`` (M22))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

import numpy as np

from cclik_drake.core.collision_weighting import DEFAULT_DISTANCE_FLOOR, collision_gradient
from cclik_drake.core.gradient_projection import gradient_projection_velocity
from cclik_drake.core.methods.base import (
    EMPTY_HISTORY,
    CheckedInput,
    Method,
    MethodParams,
    StepHistory,
    StepInput,
    StepResult,
    damping,
    finite,
    require,
    scale_uniformly,
    unredirected,
)
from cclik_drake.core.methods.weighting import validate_potential

__all__ = ["GradientProjection", "GradientProjectionConfig", "GradientProjectionMethod"]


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
        require(
            finite(self.influence_distance) and self.influence_distance > 0,
            "gradient_projection.influence_distance > 0 [m]",
            self.influence_distance,
        )
        require(
            finite(self.gain) and self.gain >= 0,
            "gradient_projection.gain >= 0",
            self.gain,
        )
        validate_potential(
            "gradient_projection", self.rho, self.alpha, self.beta, self.distance_floor
        )


@dataclass
class GradientProjectionMethod(MethodParams):
    """Method ``gradient_projection``'s config (YAML ``!GradientProjectionMethod``)."""

    # Null-space gradient descent.
    gradient_projection: GradientProjectionConfig = field(
        default_factory=GradientProjectionConfig)


class GradientProjection(Method):
    """q̇ = J+ v + (I - J+ J)(-k ∇P_total) (section III)."""

    name = "gradient_projection"
    config_class = GradientProjectionMethod

    def influence_distance(self, config: GradientProjectionMethod) -> float:
        """Pairs beyond ``gradient_projection.influence_distance`` are left out of ∇P."""
        return config.gradient_projection.influence_distance

    def solve(self, config: GradientProjectionMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """The task solve plus the projected descent of eq 17's summed potential."""
        gp = config.gradient_projection
        n = x.J.shape[1]
        w = np.ones(n)
        lam = damping(config.clik, x, w)
        grad_total = np.zeros(n)
        for d_j, g_j in zip(x.d, x.G, strict=True):
            grad_total += collision_gradient(d_j, g_j, gp.rho, gp.alpha, gp.beta, gp.distance_floor)
        qdot = gradient_projection_velocity(
            x.J, x.x_dot_ref, x.error, x.gains, grad_total, gp.gain, lam
        )
        return StepResult(qdot=qdot, w=w, history=EMPTY_HISTORY, damping=lam,
                          **unredirected(x))

    def limit_velocity(self, config: GradientProjectionMethod, x: CheckedInput, inp: StepInput,
                       result: StepResult) -> StepResult:
        """Uniform scaling only (saturation would undo the null-space descent)."""
        return scale_uniformly(inp, result)

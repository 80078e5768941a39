"""Method ``hybrid``: eq 24 with the weighted J*_W of eqs 9-23 (section V's combination;
``docs/method.md`` (M23))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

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
)
from cclik_drake.core.methods.virtual_surface import VirtualSurfaceConfig, redirected_step
from cclik_drake.core.methods.weighting import WeightingConfig, joint_weights

__all__ = ["HYBRID_CRITICAL_DISTANCE", "Hybrid", "HybridMethod"]

HYBRID_CRITICAL_DISTANCE = 0.025
"""Default critical distance d_c of the hybrid method (the paper's 2.5 cm) [m]."""


@dataclass
class HybridMethod(MethodParams):
    """Method ``hybrid``'s config (YAML ``!HybridMethod``)."""

    # Weighting matrix W.
    weighting: WeightingConfig = field(default_factory=WeightingConfig)
    # Virtual surface (all but its critical_distance, replaced by the one below).
    virtual_surface: VirtualSurfaceConfig = field(default_factory=VirtualSurfaceConfig)
    # Critical distance d_c of the hybrid method [m].
    hybrid_critical_distance: float = HYBRID_CRITICAL_DISTANCE

    def validate(self) -> None:
        """Raises ConfigError when a field is invalid."""
        super().validate()
        require(
            finite(self.hybrid_critical_distance) and self.hybrid_critical_distance > 0,
            "hybrid_critical_distance > 0 [m]",
            self.hybrid_critical_distance,
        )


class Hybrid(Method):
    """Eq 24 with J*_W (W from ``weighting``) and d_c = ``hybrid_critical_distance``."""

    name = "hybrid"
    config_class = HybridMethod

    def influence_distance(self, config: HybridMethod) -> float:
        """The larger of the weighting's influence distance and d_c."""
        return max(config.weighting.influence_distance, config.hybrid_critical_distance)

    def guard_distance(self, config: HybridMethod) -> float:
        """The velocity limit must not let a pair inside d_c approach faster."""
        return config.hybrid_critical_distance

    def solve(self, config: HybridMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Eq 24, weighted."""
        w, new_history = joint_weights(config.weighting, x, int(inp.num_checked_pairs),
                                       history, damping=config.clik.damping)
        lam = damping(config.clik, x, w)
        return redirected_step(config.virtual_surface, config.hybrid_critical_distance,
                               x, inp, w, lam, new_history)

"""Method ``hybrid``: eq 24 with the weighted J*_W of eqs 9-23 (section V's combination;
``docs/method.md`` (M23))."""

from cclik_drake.core.methods.base import (
    CheckedInput,
    Method,
    StepHistory,
    StepInput,
    StepResult,
    damping,
)
from cclik_drake.core.methods.virtual_surface import redirected_step
from cclik_drake.core.methods.weighting import joint_weights

__all__ = ["Hybrid"]


class Hybrid(Method):
    """Eq 24 with J*_W (W from ``weighting``) and d_c = ``hybrid_critical_distance``.

    Parameters: ``MethodConfig.weighting``, ``MethodConfig.virtual_surface`` (all but its
    critical distance) and ``MethodConfig.hybrid_critical_distance``.
    """

    name = "hybrid"

    def influence_distance(self, config) -> float:
        """The larger of the weighting's influence distance and d_c."""
        return max(config.weighting.influence_distance, config.hybrid_critical_distance)

    def guard_distance(self, config) -> float:
        """The velocity limit must not let a pair inside d_c approach faster."""
        return config.hybrid_critical_distance

    def solve(self, config, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Eq 24, weighted."""
        w, new_history = joint_weights(config.weighting, x, int(inp.num_checked_pairs),
                                       history, damping=config.clik.damping)
        lam = damping(config.clik, x, w)
        return redirected_step(config.virtual_surface, config.hybrid_critical_distance,
                               x, inp, w, lam, new_history)

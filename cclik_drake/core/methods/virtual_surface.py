"""Method ``virtual_surface``: the redirection of eq 24 with W = I (section V;
``docs/method.md`` (M23))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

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
    weighted_step,
)
from cclik_drake.core.pseudo_inverse import weighted_damped_pinv
from cclik_drake.core.virtual_surface import VirtualSurfacePairs, virtual_surface_velocity

__all__ = ["VirtualSurface", "VirtualSurfaceConfig", "VirtualSurfaceMethod", "redirected_step"]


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
        require(
            finite(self.critical_distance) and self.critical_distance > 0,
            "virtual_surface.critical_distance > 0 [m]",
            self.critical_distance,
        )
        require(
            finite(self.restoring_rate) and self.restoring_rate >= 0,
            "virtual_surface.restoring_rate >= 0 [1/s]",
            self.restoring_rate,
        )
        require(
            finite(self.max_redirect_speed) and self.max_redirect_speed >= 0,
            "virtual_surface.max_redirect_speed >= 0 [m/s]",
            self.max_redirect_speed,
        )
        require(
            finite(self.min_redirect_effect) and self.min_redirect_effect >= 0,
            "virtual_surface.min_redirect_effect >= 0",
            self.min_redirect_effect,
        )


@dataclass
class VirtualSurfaceMethod(MethodParams):
    """Method ``virtual_surface``'s config (YAML ``!VirtualSurfaceMethod``)."""

    # Virtual surface.
    virtual_surface: VirtualSurfaceConfig = field(default_factory=VirtualSurfaceConfig)


def redirected_step(vs: VirtualSurfaceConfig, d_c: float, x: CheckedInput, inp: StepInput,
                    w: NDArray[np.float64], lam: float, history: StepHistory) -> StepResult:
    """Eq 24, q̇ = J*_W (ẋ_r' + K' e) + δ, with critical distance ``d_c``
    (``docs/method.md`` (M23)).

    Without a pair inside d_c eq 24 reduces to eq 7: one solve instead of forming J*.
    The restoring rate is capped at ``1/inp.dt`` so one step never pushes a pair beyond
    d_c/2.
    """
    if not (x.d < d_c).any():
        return weighted_step(x, w, lam, history)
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
        history=history,
        x_dot_ref_used=res.x_dot_ref_modified,
        gain_scale=res.gain_scale,
        vs_active=res.active,
        fallback_used=bool(res.used_fallback.any()),
        damping=lam,
    )


class VirtualSurface(Method):
    """Eq 24 with J*_{W=I} and d_c = ``virtual_surface.critical_distance``."""

    name = "virtual_surface"
    config_class = VirtualSurfaceMethod

    def influence_distance(self, config: VirtualSurfaceMethod) -> float:
        """Only pairs inside d_c are redirected."""
        return config.virtual_surface.critical_distance

    def guard_distance(self, config: VirtualSurfaceMethod) -> float:
        """The velocity limit must not let a pair inside d_c approach faster."""
        return config.virtual_surface.critical_distance

    def solve(self, config: VirtualSurfaceMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Eq 24, unweighted."""
        w = np.ones(x.J.shape[1])
        lam = damping(config.clik, x, w)
        return redirected_step(config.virtual_surface, config.virtual_surface.critical_distance,
                               x, inp, w, lam, EMPTY_HISTORY)

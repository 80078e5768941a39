"""Pure-numpy core of the constrained CLIK (never imports pydrake).

Modules: ``pseudo_inverse`` (eq 8), ``clik`` (eqs 1-7), ``joint_limit_weighting``
(eqs 9-10), ``collision_weighting`` (eqs 11-23), ``gradient_projection`` (section III
baseline), ``virtual_surface`` (section V, eq 24), ``constrained_qp`` (the default method)
and ``methods`` (configs and the per-step solve of every method); ``kernels`` loads the
compiled arithmetic, with the numpy functions as reference. The equations as implemented,
with the paper's numbers: ``docs/method.md`` (M1)-(M36).
"""

from cclik_drake.core.clik import (
    clik_joint_velocity,
    expand_gains,
    limit_joint_velocity,
    orientation_error,
    position_error,
    saturate_joint_velocity,
    stack_task_command,
)
from cclik_drake.core.collision_weighting import (
    DEFAULT_DISTANCE_FLOOR,
    MAX_WEIGHT,
    collision_gradient,
    collision_potential,
    collision_potential_derivative,
    collision_weights,
    composite_weights,
)
from cclik_drake.core.gradient_projection import gradient_projection_velocity
from cclik_drake.core.joint_limit_weighting import (
    GRADIENT_CAP,
    LIMIT_MARGIN,
    gradient_weights,
    joint_limit_gradient,
    joint_limit_potential,
    joint_limit_weights,
)
from cclik_drake.core.methods import (
    METHOD_NAMES,
    ClikConfig,
    GradientProjectionConfig,
    MethodConfig,
    StepHistory,
    StepInput,
    StepResult,
    VirtualSurfaceConfig,
    WeightingConfig,
    clik_step,
)
from cclik_drake.core.pseudo_inverse import (
    damping_schedule,
    solve_weighted_damped,
    weighted_damped_pinv,
)
from cclik_drake.core.virtual_surface import (
    VirtualSurfacePairs,
    VirtualSurfaceResult,
    descriptor_gain_scale,
    modified_reference_position,
    smoothstep_blend,
    virtual_surface_velocity,
)

__all__ = [
    "DEFAULT_DISTANCE_FLOOR",
    "GRADIENT_CAP",
    "LIMIT_MARGIN",
    "MAX_WEIGHT",
    "METHOD_NAMES",
    "ClikConfig",
    "GradientProjectionConfig",
    "MethodConfig",
    "StepHistory",
    "StepInput",
    "StepResult",
    "VirtualSurfaceConfig",
    "VirtualSurfacePairs",
    "VirtualSurfaceResult",
    "WeightingConfig",
    "clik_joint_velocity",
    "clik_step",
    "collision_gradient",
    "collision_potential",
    "collision_potential_derivative",
    "collision_weights",
    "composite_weights",
    "damping_schedule",
    "descriptor_gain_scale",
    "expand_gains",
    "gradient_projection_velocity",
    "gradient_weights",
    "joint_limit_gradient",
    "joint_limit_potential",
    "joint_limit_weights",
    "limit_joint_velocity",
    "saturate_joint_velocity",
    "modified_reference_position",
    "orientation_error",
    "position_error",
    "smoothstep_blend",
    "solve_weighted_damped",
    "stack_task_command",
    "virtual_surface_velocity",
    "weighted_damped_pinv",
]

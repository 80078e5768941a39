"""The CLIK methods: one module per method behind :class:`~.base.Method`, each with its own
config dataclass (:class:`~.base.MethodParams`), a registry by name and config class, the
by-name form :class:`MethodConfig` and the guarded per-step solve :func:`clik_step`.

Adding a method: one module with a :class:`~.base.MethodParams` config and a
:class:`~.base.Method` subclass, one :func:`register_method` line below (or in your own
code), its tests (README, "Adding a method").
"""

from cclik_drake.core.methods.base import (
    CheckedInput,
    ClikConfig,
    Method,
    MethodParams,
    StepHistory,
    StepInput,
    StepResult,
)
from cclik_drake.core.methods.clik import Clik, ClikMethod
from cclik_drake.core.methods.config import (
    DEFAULT_METHOD,
    MethodConfig,
    MethodSpec,
    method_params,
    method_to_dict,
    select_method,
)
from cclik_drake.core.methods.constrained_qp import ConstrainedQp, ConstrainedQpMethod
from cclik_drake.core.methods.gradient_projection import (
    GradientProjection,
    GradientProjectionConfig,
    GradientProjectionMethod,
)
from cclik_drake.core.methods.hybrid import Hybrid, HybridMethod
from cclik_drake.core.methods.registry import (
    add_registry_listener,
    get_method,
    method_config_class,
    method_config_classes,
    method_names,
    register_method,
    register_method_config,
    selectable_method_names,
    unregister_method,
)
from cclik_drake.core.methods.step import clik_step
from cclik_drake.core.methods.virtual_surface import (
    VirtualSurface,
    VirtualSurfaceConfig,
    VirtualSurfaceMethod,
)
from cclik_drake.core.methods.weighting import (
    DELTA_RULES,
    Weighting,
    WeightingConfig,
    WeightingMethod,
)

__all__ = [
    "DEFAULT_METHOD",
    "DELTA_RULES",
    "METHOD_NAMES",
    "PAPER_METHOD_NAMES",
    "CheckedInput",
    "ClikConfig",
    "ClikMethod",
    "ConstrainedQpMethod",
    "GradientProjectionConfig",
    "GradientProjectionMethod",
    "HybridMethod",
    "Method",
    "MethodConfig",
    "MethodParams",
    "MethodSpec",
    "StepHistory",
    "StepInput",
    "StepResult",
    "VirtualSurfaceConfig",
    "VirtualSurfaceMethod",
    "WeightingConfig",
    "WeightingMethod",
    "add_registry_listener",
    "clik_step",
    "get_method",
    "method_config_class",
    "method_config_classes",
    "method_names",
    "method_params",
    "method_to_dict",
    "register_method",
    "register_method_config",
    "select_method",
    "selectable_method_names",
    "unregister_method",
]

# The built-in methods, in the order of ``--method`` choices.
register_method(Clik())
register_method(Weighting())
register_method(GradientProjection())
register_method(VirtualSurface())
register_method(Hybrid())
register_method(ConstrainedQp())

PAPER_METHOD_NAMES = ("clik", "weighting", "gradient_projection", "virtual_surface", "hybrid")
"""The paper's methods (and baselines), reproduced under their names."""

METHOD_NAMES = method_names()
"""The built-in method names (:func:`method_names` also lists methods registered later)."""

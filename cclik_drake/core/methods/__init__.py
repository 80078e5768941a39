"""The CLIK methods: one module per method behind :class:`~.base.Method`, a registry by
name, :class:`MethodConfig` and the guarded per-step solve :func:`clik_step`.

Adding a method: one module with a :class:`~.base.Method` subclass, one
:func:`register_method` line below (or in your own code), its tests (README, "Adding a
method").
"""

from cclik_drake.core.methods.base import (
    CheckedInput,
    ClikConfig,
    Method,
    StepHistory,
    StepInput,
    StepResult,
)
from cclik_drake.core.methods.clik import Clik
from cclik_drake.core.methods.config import DEFAULT_METHOD, MethodConfig
from cclik_drake.core.methods.constrained_qp import ConstrainedQp
from cclik_drake.core.methods.gradient_projection import (
    GradientProjection,
    GradientProjectionConfig,
)
from cclik_drake.core.methods.hybrid import Hybrid
from cclik_drake.core.methods.registry import (
    get_method,
    method_names,
    register_method,
    unregister_method,
)
from cclik_drake.core.methods.step import clik_step
from cclik_drake.core.methods.virtual_surface import VirtualSurface, VirtualSurfaceConfig
from cclik_drake.core.methods.weighting import DELTA_RULES, Weighting, WeightingConfig

__all__ = [
    "DEFAULT_METHOD",
    "DELTA_RULES",
    "METHOD_NAMES",
    "PAPER_METHOD_NAMES",
    "CheckedInput",
    "ClikConfig",
    "GradientProjectionConfig",
    "Method",
    "MethodConfig",
    "StepHistory",
    "StepInput",
    "StepResult",
    "VirtualSurfaceConfig",
    "WeightingConfig",
    "clik_step",
    "get_method",
    "method_names",
    "register_method",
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

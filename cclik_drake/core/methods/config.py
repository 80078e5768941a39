"""``MethodConfig``: which method runs (``name``) and the parameters of the built-in ones."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

from cclik_drake.core.constrained_qp import ConstrainedQpConfig
from cclik_drake.core.methods.base import ClikConfig, finite, require
from cclik_drake.core.methods.gradient_projection import GradientProjectionConfig
from cclik_drake.core.methods.registry import get_method, method_names
from cclik_drake.core.methods.virtual_surface import VirtualSurfaceConfig
from cclik_drake.core.methods.weighting import WeightingConfig
from cclik_drake.exceptions import ConfigError

__all__ = ["DEFAULT_METHOD", "MethodConfig"]

DEFAULT_METHOD = "constrained_qp"
"""The method of every command and scenario that names none (``docs/constrained_qp.md``)."""


@dataclass
class MethodConfig:
    """Which constrained-CLIK method runs, and the built-in methods' parameters.

    The YAML form is ``{name: hybrid, weighting: {rho: 1}, ...}``; every field keeps
    its default unless given, and only the fields of the named method are used.
    """

    # A registered method name ("clik" (eq 7, W = I), "weighting" (eqs 10-23 -> eq 7),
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
        if self.name not in method_names():
            raise ConfigError(
                f"unknown method name {self.name!r}; expected one of {', '.join(method_names())}"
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
        require(
            finite(self.hybrid_critical_distance) and self.hybrid_critical_distance > 0,
            "hybrid_critical_distance > 0 [m]",
            self.hybrid_critical_distance,
        )
        get_method(self.name).validate(self)

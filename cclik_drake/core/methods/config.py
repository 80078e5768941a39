"""How ``clik.method`` is written: a method's own config (a :class:`MethodParams`
subclass, YAML-tagged by its class name, e.g. ``!HybridMethod``) or the by-name form
:class:`MethodConfig` (``{name: hybrid, weighting: {rho: 1}}``), and the functions that
turn one into the other."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

from cclik_drake.core.constrained_qp import ConstrainedQpConfig
from cclik_drake.core.methods.base import ClikConfig, MethodParams, finite, require
from cclik_drake.core.methods.gradient_projection import GradientProjectionConfig
from cclik_drake.core.methods.hybrid import HYBRID_CRITICAL_DISTANCE
from cclik_drake.core.methods.registry import method_config_class, selectable_method_names
from cclik_drake.core.methods.virtual_surface import VirtualSurfaceConfig
from cclik_drake.core.methods.weighting import WeightingConfig
from cclik_drake.exceptions import ConfigError

__all__ = ["DEFAULT_METHOD", "MethodConfig", "MethodSpec", "method_params", "method_to_dict",
           "select_method"]

DEFAULT_METHOD = "constrained_qp"
"""The method of every command and scenario that names none (``docs/constrained_qp.md``)."""


@dataclass
class MethodConfig:
    """The by-name form of ``clik.method``: a method name and the built-in methods'
    parameters.

    The YAML form is ``{name: hybrid, weighting: {rho: 1}, ...}`` (an untagged mapping);
    every field keeps its default unless given, and only the fields the named method's
    own config has are used (:meth:`resolve`). The fields are fixed: a method added later
    is chosen here by ``name`` with its config's defaults, and given parameters by its tag
    (``!ToyMethod {gain: 2}``) or ``--set`` (:func:`select_method`).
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
    hybrid_critical_distance: float = HYBRID_CRITICAL_DISTANCE
    # The QP step (method "constrained_qp"; it uses clik.gains for K).
    constrained_qp: ConstrainedQpConfig = field(default_factory=ConstrainedQpConfig)

    def validate(self) -> None:
        """Raises ConfigError naming the valid choices when a field is invalid."""
        if self.name not in selectable_method_names():
            raise ConfigError(
                f"unknown method name {self.name!r}; expected one of "
                f"{', '.join(selectable_method_names())}"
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
        self.resolve().validate()

    def resolve(self) -> MethodParams:
        """The named method's own config, with the fields of this one it has (copies)."""
        return _carry(method_config_class(self.name), self)


MethodSpec = MethodConfig | MethodParams
"""What ``clik.method`` holds: the by-name form or a method's own config."""

_BY_NAME_FIELDS = {f.name: f.type for f in dataclasses.fields(MethodConfig)}


def _carry(config_class: type[MethodParams], source: Any) -> MethodParams:
    """A ``config_class`` with the same-named, same-typed fields of ``source`` (copies)."""
    values = {}
    for f in dataclasses.fields(config_class):
        value = getattr(source, f.name, dataclasses.MISSING)
        if f.init and value is not dataclasses.MISSING and (
                not isinstance(f.type, type) or isinstance(value, f.type)):
            values[f.name] = copy.deepcopy(value)
    return config_class(**values)


def _by_name_holds(config_class: type[MethodParams]) -> bool:
    """Whether :class:`MethodConfig` has every field of ``config_class`` (same type)."""
    return all(_BY_NAME_FIELDS.get(f.name) == f.type
               for f in dataclasses.fields(config_class))


def method_params(spec: MethodSpec) -> MethodParams:
    """The selected method's own config: ``spec`` itself, or the by-name form resolved.

    Raises:
        ConfigError: An unknown method name, or ``spec`` is neither form.
    """
    if isinstance(spec, MethodParams):
        return spec
    if isinstance(spec, MethodConfig):
        return spec.resolve()
    raise ConfigError(f"expected a method config (MethodConfig or a method's own config), "
                      f"got {type(spec).__name__}")


def select_method(spec: MethodSpec, name: str) -> MethodSpec:
    """``spec`` switched to the method ``name``, keeping the parameters it can.

    The by-name form stays one (only its ``name`` changes, every parameter is kept) when
    it holds the new method's fields, and an unknown name is kept for ``validate()`` to
    report, as a YAML ``name:`` is. Otherwise the result is the new method's own config
    with the same-named fields of ``spec`` (e.g. ``clik``).

    Raises:
        ConfigError: ``spec`` is a method's own config and ``name`` is unknown.
    """
    if isinstance(spec, MethodConfig):
        if name not in selectable_method_names() or _by_name_holds(method_config_class(name)):
            return dataclasses.replace(spec, name=name)
    config_class = method_config_class(name)
    if type(spec) is config_class:
        return spec
    return _carry(config_class, spec)


def method_to_dict(spec: MethodSpec) -> dict[str, Any]:
    """Plain-dict form of ``clik.method`` (the by-name form as it is; a method's own
    config with its ``name`` first)."""
    if isinstance(spec, MethodParams):
        return {"name": spec.name, **dataclasses.asdict(spec)}
    return dataclasses.asdict(spec)

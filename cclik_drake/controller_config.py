"""Controller configurations, loadable from YAML without importing a LeafSystem:
:class:`ConstrainedClikConfig` (``clik:`` of a scenario), :class:`DrakeDiffIkConfig`
(its ``drake_diffik`` recipe) and :class:`DrakeDiffIkMethod` (method ``drake_diffik``'s
own config)."""

# No ``from __future__ import annotations`` here: ``yaml_load_typed`` reads the field
# types of the dataclasses below.

import functools
import math
import operator
from dataclasses import dataclass, field

import numpy as np

from cclik_drake.core.methods import (
    MethodConfig,
    MethodParams,
    MethodSpec,
    add_registry_listener,
    method_config_classes,
    register_method_config,
    selectable_method_names,
)
from cclik_drake.exceptions import ConfigError
from cclik_drake.model import task_set

__all__ = [
    "ALL_METHOD_NAMES",
    "COMMAND_MODES",
    "DRAKE_DIFFIK",
    "NOMINAL_POSTURES",
    "ConstrainedClikConfig",
    "DrakeDiffIkConfig",
    "DrakeDiffIkMethod",
    "all_method_names",
]

DRAKE_DIFFIK = "drake_diffik"
"""Method name (``clik.method.name``) that selects :class:`DrakeDiffIk`."""

NOMINAL_POSTURES = ("initial", "current", "neutral")
"""Valid :attr:`DrakeDiffIkConfig.nominal_posture` values."""

COMMAND_MODES = ("velocity", "pose")
"""Valid :attr:`DrakeDiffIkConfig.command` values."""


@dataclass
class DrakeDiffIkConfig:
    """Recipe of Drake's ``DifferentialInverseKinematicsSystem`` (method ``drake_diffik``).

    The defaults are the tuning a user would arrive at for this retargeting problem
    (see :class:`DrakeDiffIk`): the task command is the paper's CLIK command
    ``ẋ_r + K e`` (same gains as every other method), the influence distance is the
    weighting method's 0.15 m and the safety distance a 2 mm margin.
    """

    # Weight G of the LeastSquaresCost on the task-frame velocities [s²/m²]; Drake advises
    # ~100x the (unit-weight) JointCenteringCost so the posture term cannot fight the task.
    cartesian_qp_weight: float = 100.0
    # Gain k_p of the JointCenteringCost pulling the null space towards the nominal
    # posture [1/s]; 0 leaves only a minimum-norm null-space velocity.
    posture_gain: float = 1.0
    # Nominal posture of the JointCenteringCost: "initial" (the controller's initial,
    # normally settled, pose), "current" (q itself: a minimum-norm null-space velocity,
    # like a pseudo-inverse) or "neutral" (the model's default pose).
    nominal_posture: str = "initial"
    # Signed distance phi_s every checked pair must keep after a step [m]. A small
    # positive margin absorbs OSQP's tolerance: with 0 the linearised constraint holds
    # pairs at contact and the solver's residual leaves them 0.01-0.2 mm inside.
    safety_distance: float = 0.002
    # Pairs farther apart than this get no collision constraint row [m] (the weighting
    # method's influence distance).
    influence_distance: float = 0.15
    # JointVelocityLimitConstraint: distance to a position limit at which the velocity
    # towards it is zero [rad or m].
    joint_limit_min_margin: float = 0.0025
    # ... and from which on the full velocity limit applies [rad or m].
    joint_limit_influence_margin: float = 0.1
    # Task command: "velocity" feeds V_d = ẋ_r + K (x_r - x) with the controller's gains
    # K (the CLIK command of eq 7); "pose" feeds the reference positions and lets Drake
    # infer V_d = K_VX (x_r - x) / dt (no feed-forward).
    command: str = "velocity"
    # K_VX of the "pose" command [-] (1: reach the reference in one step).
    pose_gain: float = 1.0
    # Clamp on each component of the inferred V_d of the "pose" command [m/s].
    pose_speed_limit: float = 3.0

    def validate(self) -> None:
        """Raise ConfigError naming the field when a value is out of range."""

        def require(ok: bool, what: str, value: object) -> None:
            if not ok:
                raise ConfigError(f"expected clik.drake_diffik.{what}, got {value!r}")

        def finite(x: object) -> bool:
            return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

        require(finite(self.cartesian_qp_weight) and self.cartesian_qp_weight > 0,
                "cartesian_qp_weight > 0", self.cartesian_qp_weight)
        require(finite(self.posture_gain) and self.posture_gain >= 0,
                "posture_gain >= 0 [1/s]", self.posture_gain)
        require(self.nominal_posture in NOMINAL_POSTURES,
                f"nominal_posture one of {', '.join(NOMINAL_POSTURES)}", self.nominal_posture)
        require(finite(self.safety_distance), "safety_distance finite [m]",
                self.safety_distance)
        require(finite(self.influence_distance)
                and self.influence_distance > max(self.safety_distance, 0.0),
                "influence_distance > max(safety_distance, 0) [m]", self.influence_distance)
        require(finite(self.joint_limit_min_margin) and self.joint_limit_min_margin >= 0,
                "joint_limit_min_margin >= 0", self.joint_limit_min_margin)
        require(finite(self.joint_limit_influence_margin)
                and self.joint_limit_influence_margin > self.joint_limit_min_margin,
                "joint_limit_influence_margin > joint_limit_min_margin",
                self.joint_limit_influence_margin)
        require(self.command in COMMAND_MODES,
                f"command one of {', '.join(COMMAND_MODES)}", self.command)
        require(finite(self.pose_gain) and self.pose_gain > 0, "pose_gain > 0",
                self.pose_gain)
        require(finite(self.pose_speed_limit) and self.pose_speed_limit > 0,
                "pose_speed_limit > 0 [m/s]", self.pose_speed_limit)


@dataclass
class DrakeDiffIkMethod(MethodParams):
    """Method ``drake_diffik``'s config (YAML ``!DrakeDiffIkMethod``): the shared
    ``clik.gains``; Drake's recipe is :attr:`ConstrainedClikConfig.drake_diffik`."""


register_method_config(DRAKE_DIFFIK, DrakeDiffIkMethod)


def all_method_names() -> tuple[str, ...]:
    """Every valid ``clik.method.name``: the core methods (run by :class:`ConstrainedClik`),
    ``"drake_diffik"`` (run by :class:`cclik_drake.systems.drake_diffik.DrakeDiffIk`) and
    any registered since, in registration order."""
    return selectable_method_names()


#: The valid ``clik.method.name`` values at import: the built-in core methods and
#: ``"drake_diffik"`` (:func:`all_method_names` also lists methods registered later).
ALL_METHOD_NAMES: tuple[str, ...] = all_method_names()


@dataclass
class ConstrainedClikConfig:
    """Parameters of the :class:`ConstrainedClik` system (YAML-loadable)."""

    # Controller rate [Hz]; q is advanced by explicit integration every 1/rate seconds.
    rate: float = 200.0
    # Number of task descriptors: 8 (over-constrained) or 4 (waist, neck, wrists).
    num_tasks: int = 8
    # Explicit descriptor names; overrides num_tasks when non-empty.
    task_names: list[str] = field(default_factory=list)
    # The method and its parameters (constrained_qp, the default; clik, weighting,
    # gradient_projection, virtual_surface, hybrid; or drake_diffik: Drake's differential
    # IK, which uses method.clik.gains and the drake_diffik recipe below): by name,
    # {name: hybrid, weighting: {rho: 1}} (MethodConfig), or the method's own config by
    # its YAML tag, !HybridMethod {weighting: {rho: 1}} (the choices: method_config_classes).
    method: MethodSpec = field(default_factory=MethodConfig)
    # Recipe of Drake's DifferentialInverseKinematicsSystem (method "drake_diffik" only).
    drake_diffik: DrakeDiffIkConfig = field(default_factory=DrakeDiffIkConfig)
    # Per-descriptor feedback gain overrides [1/s], descriptor name -> gain; the default
    # gain is method.clik.gains.
    task_gains: dict[str, float] = field(default_factory=dict)
    # Joint-velocity limit as a fraction of the model's velocity limits [-]; 0 disables
    # it. It acts after the method has shaped q̇ with W (eq 8): joints over their limit
    # are saturated and the task is re-solved with the remaining joints and the same W
    # (core.clik.saturate_joint_velocity), so joints the weighting slowed stay slow and
    # the others keep tracking. Where saturation would let a pair inside the virtual
    # surface's critical distance approach faster, and for gradient projection, the
    # velocity is instead scaled down uniformly (direction kept), which preserves the
    # collision guarantees. A final uniform scaling enforces the limit in every case.
    # constrained_qp bounds q̇ in its QP instead (docs/method.md (M31)-(M33)).
    joint_velocity_limit_scale: float = 1.0
    # Close the loop on the measured joint state (input port measured_state) instead of
    # the internal integrated state.
    feedback_from_measured: bool = False
    # Pair distances, witness points and normals of the compiled steps in closed form
    # where the shapes allow (two spheres or capsules; a sphere or capsule clear of a box
    # or an ellipsoid), Drake's narrow phase for the others. False asks Drake for every
    # pair, whose GJK overstates capsule, box and ellipsoid distances by up to about
    # 1 mm near contact (docs/constrained_qp.md, "Compiled kernels"). The
    # numpy updates (no compiled kernels) always read Drake's numbers.
    closed_form_distances: bool = True

    def resolved_task_names(self) -> tuple[str, ...]:
        """The descriptor names in stacking order."""
        return task_set(self.task_names if self.task_names else self.num_tasks)

    def validate(self) -> None:
        """Raise ConfigError on invalid values."""
        if not np.isfinite(self.rate) or self.rate <= 0:
            raise ConfigError(f"clik.rate must be a positive number of Hz, got {self.rate}")
        if self.joint_velocity_limit_scale < 0:
            raise ConfigError("clik.joint_velocity_limit_scale must be >= 0, got "
                              f"{self.joint_velocity_limit_scale}")
        names = self.resolved_task_names()
        unknown = sorted(set(self.task_gains) - set(names))
        if unknown:
            raise ConfigError(f"clik.task_gains names descriptors not in the task set: "
                              f"{unknown}; task set is {list(names)}")
        for name, gain in self.task_gains.items():
            if not np.isfinite(gain) or gain < 0:
                raise ConfigError(f"clik.task_gains[{name}] must be >= 0, got {gain}")
        if not isinstance(self.method, MethodConfig | MethodParams):
            raise ConfigError(f"expected clik.method a method config, got "
                              f"{type(self.method).__name__}")
        self.method.validate()
        if self.method.name == DRAKE_DIFFIK:
            self.drake_diffik.validate()


def _refresh_method_choices() -> None:
    """Make ``clik.method``'s YAML type the Union Drake's ``yaml_load_typed`` picks from:
    the by-name form first (an untagged mapping), then every registered method's config
    (chosen by its tag, the class name); run again whenever a method is registered."""
    choices = (MethodConfig, *method_config_classes())
    ConstrainedClikConfig.__dataclass_fields__["method"].type = functools.reduce(
        operator.or_, choices)


add_registry_listener(_refresh_method_choices)

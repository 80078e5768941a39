"""Robot descriptions: one YAML file that turns a user's humanoid model into a CLIK robot.

A :class:`RobotDescription` names the model file (URDF, SDFormat or MJCF, read with
Drake's ``Parser``), which of its frames are the paper's task descriptors, which joints
the controller moves and which are held (welded) at a nominal pose, the nominal pose,
servo gains for joints whose model has none, virtual joint limits, how a floating base is
replaced by a 6-DOF chain, and how the checked collision pairs are discovered. See
``docs/robots.md`` for the full story and ``models/robots/*.yaml`` for the shipped ones.

This module holds only the dataclasses and the name/path resolution (no pydrake model
building; that is :mod:`cclik_drake.robot_builder`).
"""

# No ``from __future__ import annotations``: ``yaml_load_typed`` reads the field types at
# run time and needs real types, not strings.

import fnmatch
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from cclik_drake.exceptions import ModelError
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.paths import ROBOT_DESCRIPTIONS_DIR, resolve_data_path, robots_dir
from cclik_drake.typed_yaml import load_typed_yaml

__all__ = [
    "DEFAULT_ROBOT",
    "CollisionPairsConfig",
    "DescriptorFrame",
    "FloatingBaseConfig",
    "JointGains",
    "JointRange",
    "RobotDescription",
    "description_for",
    "for_model_file",
    "is_description_path",
    "load_robot_description",
    "resolve_robot",
    "shipped_robots",
]

DEFAULT_ROBOT = "asimo"
"""The shipped description used when neither a robot nor a model is given."""

_ROBOTS_PREFIX = "robots:"
_WHAT = "robot description YAML file"


@dataclass
class DescriptorFrame:
    """Where one task descriptor sits on the robot."""

    # A frame of the model: a body (URDF link) name, an SDFormat <frame> name, or a joint
    # name (its child-side frame). Must be moved by the model's kinematic tree.
    frame: str = ""
    # Position of the descriptor point in that frame [m].
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class JointGains:
    """PD servo gains for the joints matching a pattern (used where the model has none)."""

    # fnmatch pattern over joint names ("*_elbow_joint", "*"); the first matching entry wins.
    joints: str = "*"
    # Proportional gain [N/m or N m/rad].
    p: float = 0.0
    # Derivative gain [N s/m or N m s/rad].
    d: float = 0.0
    # Actuator effort limit [N or N m]; inf: unlimited.
    effort: float = math.inf


@dataclass
class JointRange:
    """A position range [m or rad]; ``.inf`` / ``-.inf`` for unbounded."""

    lower: float = -math.inf
    upper: float = math.inf


@dataclass
class FloatingBaseConfig:
    """How a free (floating) base body is replaced by a 6-DOF chain, so that q̇ = v.

    The chain is world -> prismatic ``torso_x``, ``torso_y``, ``torso_z`` (world axes) ->
    revolute ``torso_roll`` (x), ``torso_pitch`` (y), ``torso_yaw`` (z) -> base body,
    through five 1 g intermediate bodies, like the ASIMO model's virtual chain.
    """

    # Replace a free base body by the chain (a model already welded/jointed to the world
    # is left alone).
    enabled: bool = True
    # The base body; empty: the model's only body without an inboard joint.
    body: str = ""
    # Position limits of the six chain joints (x, y, z, roll, pitch, yaw) [m, rad]; x, y
    # and yaw unbounded by default (as ASIMO's: clips that travel or turn are followed).
    lower: list[float] = field(default_factory=lambda: [-math.inf, -math.inf, -0.3, -0.785398,
                                                        -0.785398, -math.inf])
    upper: list[float] = field(default_factory=lambda: [math.inf, math.inf, 0.3, 0.785398,
                                                        0.785398, math.inf])
    # Velocity limits of the six chain joints [m/s, rad/s].
    velocity: list[float] = field(default_factory=lambda: [2.0, 2.0, 1.0, 3.0, 3.0, 8.0])


@dataclass
class CollisionPairsConfig:
    """How the checked self-collision pairs are discovered.

    Start from every pair of collision geometries that the model's own collision filters
    (e.g. SDFormat ``drake:collision_filter_group``) and Drake's adjacency filter leave;
    drop pairs on the same body, on a joint's parent and child, on bodies welded together,
    and pairs closer than ``drop_within`` at the nominal pose; then apply ``remove`` and
    ``add`` (names ``body/geometry|body/geometry``, either order; ``*`` patterns allowed
    in ``remove``).
    """

    # Pairs whose distance at the nominal pose is below this are dropped [m] (they touch
    # by design); negative: keep them (a pair in collision at the nominal pose is then an
    # error naming the pairs).
    drop_within: float = 0.005
    # Pair names (fnmatch patterns) to drop after discovery.
    remove: list[str] = field(default_factory=list)
    # Pair names to check even though discovery dropped them (must be clear of each
    # other at the nominal pose).
    add: list[str] = field(default_factory=list)


@dataclass
class RobotDescription:
    """A humanoid for the constrained CLIK (see the module docstring and docs/robots.md)."""

    # Display name.
    name: str = ""
    # Model file (URDF, SDFormat, MJCF); relative to this YAML file's folder, or
    # "robots:REL" relative to the shared robots folder ($CCLIK_ROBOTS_DIR or
    # <project>/../shared/robots).
    model: str = ""
    # Extra folders for package:// URIs (relative to this file); the model's folder and
    # the nearest ancestor holding a package.xml are always searched.
    package_paths: list[str] = field(default_factory=list)
    # Task descriptor -> frame: waist, neck, left/right_shoulder, left/right_elbow,
    # left/right_wrist. Empty: each descriptor is the model's frame or joint of its name.
    frames: dict[str, DescriptorFrame] = field(default_factory=dict)
    # Joints (fnmatch patterns) welded at their nominal position: not moved by the
    # controller, not in q (e.g. the legs for upper-body retargeting).
    held_joints: list[str] = field(default_factory=list)
    # Nominal pose: joint name -> position [m or rad] (missing joints: 0). The initial
    # pose of the controlled joints, the welded position of the held ones, and the pose
    # at which segment lengths (scaling) and pair clearances are measured.
    nominal_pose: dict[str, float] = field(default_factory=dict)
    # Servo gains for controlled joints that have no actuator in the model.
    servo_gains: list[JointGains] = field(default_factory=list)
    # Virtual joint limits: joint name -> range, replacing the model's limits.
    joint_limits: dict[str, JointRange] = field(default_factory=dict)
    # Floating-base replacement.
    floating_base: FloatingBaseConfig = field(default_factory=FloatingBaseConfig)
    # Collision-pair discovery.
    collision_pairs: CollisionPairsConfig = field(default_factory=CollisionPairsConfig)

    # Set by the loader (not YAML fields): where the description came from.
    source: str = ""

    def model_file(self) -> Path:
        """The model file, resolved (see :attr:`model`); not checked for existence."""
        base = Path(self.source).parent if self.source else Path.cwd()
        if self.model.startswith(_ROBOTS_PREFIX):
            return robots_dir() / self.model[len(_ROBOTS_PREFIX):]
        path = Path(self.model).expanduser()
        return path if path.is_absolute() else (base / path).resolve()

    def extra_package_paths(self) -> list[Path]:
        """Resolved :attr:`package_paths`."""
        base = Path(self.source).parent if self.source else Path.cwd()
        return [(base / Path(p).expanduser()).resolve() for p in self.package_paths]

    def is_held(self, joint_name: str) -> bool:
        """Whether ``joint_name`` matches one of :attr:`held_joints`."""
        return any(fnmatch.fnmatchcase(joint_name, p) for p in self.held_joints)

    def gains_for(self, joint_name: str) -> JointGains | None:
        """The first :attr:`servo_gains` entry matching ``joint_name``, or None."""
        for gains in self.servo_gains:
            if fnmatch.fnmatchcase(joint_name, gains.joints):
                return gains
        return None

    def descriptor_frame(self, descriptor: str) -> DescriptorFrame:
        """The frame of ``descriptor`` (default: the model's frame/joint of its name)."""
        return self.frames.get(descriptor, DescriptorFrame(frame=descriptor))

    def error(self, field_name: str, message: str) -> ModelError:
        """A one-line error naming this description's file and ``field_name``."""
        where = self.source or self.model or "robot description"
        return ModelError(f"{where} [{field_name}]: {message}")


def for_model_file(model_path: str | os.PathLike[str]) -> RobotDescription:
    """A description for a bare model file: descriptors by name, every joint controlled."""
    return RobotDescription(name=Path(model_path).stem, model=str(Path(model_path).resolve()),
                            floating_base=FloatingBaseConfig(enabled=False),
                            collision_pairs=CollisionPairsConfig(drop_within=-1.0))


def shipped_robots() -> dict[str, Path]:
    """Shipped description name -> YAML file (``models/robots/*.yaml``)."""
    return {p.stem: p for p in sorted(ROBOT_DESCRIPTIONS_DIR.glob("*.yaml"))}


def resolve_robot(spec: str | os.PathLike[str]) -> Path:
    """The description file of a shipped robot name or a YAML path.

    Raises:
        ModelError: Neither a shipped name nor an existing file; lists the shipped names.
    """
    text = str(spec)
    shipped = shipped_robots()
    if text in shipped:
        return shipped[text]
    path = resolve_data_path(text)  # a relative path also finds the shipped file
    if path.is_file():
        return path.resolve()
    raise ModelError(f"unknown robot {text!r}: not a shipped robot ({', '.join(shipped)}) "
                     "and no such description file")


def is_description_path(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a robot description (a .yaml/.yml file), not a model file."""
    return Path(path).suffix.lower() in (".yaml", ".yml")


@lru_cache(maxsize=32)
def _load_cached(path: str, mtime_ns: int) -> RobotDescription:
    del mtime_ns  # part of the cache key only
    description = load_typed_yaml(path, schema=RobotDescription, what=_WHAT)
    description.source = path
    _check_fields(description)
    return description


def load_robot_description(path: str | os.PathLike[str]) -> RobotDescription:
    """Load and check (without building the model) a robot description YAML file.

    Raises:
        InputFileError: Unreadable file, invalid YAML or a field of the wrong type.
        ModelError: A field with an invalid value, naming the file and field.
    """
    path = Path(path).resolve()
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = 0
    return _load_cached(str(path), mtime)


def _check_fields(description: RobotDescription) -> None:
    """Value checks that need no model (names are checked when the model is built)."""
    if not description.model:
        raise description.error("model", "no model file given (URDF, SDFormat or MJCF)")
    model = description.model_file()
    if not model.is_file():
        hint = (" (set $CCLIK_ROBOTS_DIR to the folder holding the robots)"
                if description.model.startswith(_ROBOTS_PREFIX) else "")
        raise description.error("model", f"model file not found: {model}{hint}")
    unknown = [name for name in description.frames if name not in DESCRIPTORS]
    if unknown:
        raise description.error(f"frames.{unknown[0]}", f"unknown descriptor; valid: "
                                f"{', '.join(DESCRIPTORS)}")
    for name, frame in description.frames.items():
        if len(frame.offset) != 3 or not all(math.isfinite(v) for v in frame.offset):
            raise description.error(f"frames.{name}.offset", "expected 3 finite numbers [m]")
        if not frame.frame:
            raise description.error(f"frames.{name}.frame", "empty frame name")
    for k, gains in enumerate(description.servo_gains):
        if not (gains.p >= 0 and gains.d >= 0 and math.isfinite(gains.p)
                and math.isfinite(gains.d)) or not gains.effort > 0:
            raise description.error(f"servo_gains[{k}]", "p and d must be finite >= 0 and "
                                    "effort > 0")
    for name, value in description.nominal_pose.items():
        if not math.isfinite(value):
            raise description.error(f"nominal_pose.{name}", f"expected a finite number, "
                                    f"got {value}")
    for name, limit in description.joint_limits.items():
        if not limit.lower <= limit.upper:
            raise description.error(f"joint_limits.{name}", f"lower {limit.lower} must be "
                                    f"<= upper {limit.upper}")
    base = description.floating_base
    for label, values in (("lower", base.lower), ("upper", base.upper),
                          ("velocity", base.velocity)):
        if len(values) != 6:
            raise description.error(f"floating_base.{label}", "expected 6 numbers "
                                    "(x, y, z, roll, pitch, yaw)")
    if not all(v > 0 for v in base.velocity):
        raise description.error("floating_base.velocity", "velocity limits must be > 0")


def description_for(spec: str | os.PathLike[str] | RobotDescription | None
                    ) -> RobotDescription:
    """The description of a model argument: a description, a YAML file, a shipped robot
    name, a bare model file (descriptors by name), or None (the default robot).

    Raises:
        ModelError / InputFileError: Unknown robot or invalid description.
    """
    if isinstance(spec, RobotDescription):
        return spec
    if spec is None or str(spec) == "":
        return load_robot_description(resolve_robot(DEFAULT_ROBOT))
    text = str(spec)
    if text in shipped_robots() or is_description_path(text):
        return load_robot_description(resolve_robot(text))
    return for_model_file(text)


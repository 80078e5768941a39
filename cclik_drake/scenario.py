"""Scenario dataclasses: everything a diagram needs, loadable from YAML with pydrake."""


import dataclasses
import difflib
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from cclik_drake.controller_config import ConstrainedClikConfig
from cclik_drake.core.methods import (
    MethodConfig,
    method_params,
    method_to_dict,
    select_method,
)
from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.model import Obstacle, resolve_model_path
from cclik_drake.paths import motions_dir
from cclik_drake.robot_description import (
    DEFAULT_ROBOT,
    RobotDescription,
    load_robot_description,
    resolve_robot,
)
from cclik_drake.typed_yaml import load_typed_yaml, read_yaml_mapping

__all__ = [
    "DEFAULT_MOTION",
    "MultipleScenariosError",
    "ReferenceConfig",
    "Scenario",
    "ServoConfig",
    "VisualizationConfig",
    "apply_setting",
    "load_scenarios",
    "load_scenario",
    "resolve_model_path",
    "resolve_motion_path",
    "resolve_robot_model",
]

DEFAULT_MOTION = "default"
"""Motion name of the embedded synthetic default motion."""

_MOTIONS_PREFIX = "motions:"
_WHAT = "scenario YAML file"


@dataclass
class ReferenceConfig:
    """How a mocap clip becomes task-descriptor references."""

    # Zero-phase low-pass cut-off applied to the mocap positions [Hz].
    cutoff_hz: float = 6.0
    # Rotate the clip about the vertical so the performer initially faces the robot's +x.
    align_heading: bool = True
    # Clip start time [s]; negative means the clip's beginning.
    start: float = -1.0
    # Clip end time [s]; negative means the clip's end.
    end: float = -1.0
    # Drop leading frames no human motion connects to the rest (a bind pose) and re-base /
    # blend jumps in the middle of the clip (docs/motion_cleanup.md).
    repair_jumps: bool = True
    # Time the CLIK may settle on the first reference frame before the clip plays [s]
    # (the settled pose is the initial pose; 0 starts from the model's neutral pose).
    settle_time: float = 1.0


@dataclass
class ServoConfig:
    """The simulated robot: a discrete MultibodyPlant whose joints track the CLIK output."""

    # Simulate the servo plant (False: the CLIK's commanded positions are the result).
    enabled: bool = False
    # Time step of the discrete servo plant [s].
    time_step: float = 0.001
    # Multiplier on the SDF's drake:controller_gains (p and d) [-].
    gain_scale: float = 1.0


@dataclass
class VisualizationConfig:
    """Drake Meshcat visualisation."""

    # Show the diagram in Meshcat (a Meshcat instance must be passed to the builder).
    meshcat: bool = False
    # Also show the collision geometry (togglable in the Meshcat panel).
    show_collision: bool = True
    # Publish period of the visualiser and overlays [s].
    publish_period: float = 1.0 / 30.0


@dataclass
class Scenario:
    """One retargeting experiment: model, motion, method, task set, rate, servo, display."""

    # Robot description: a shipped name (asimo, unitree_h1, unitree_g1; see
    # models/robots/) or a robot description YAML file; empty: ASIMO (or `model`).
    robot: str = ""
    # Model file (URDF, SDFormat, MJCF). Alone: a bare model whose descriptors are its
    # frames/joints of those names; with `robot`: replaces the description's model file.
    # Both empty: the bundled ASIMO.
    model: str = ""
    # Motion file (BVH, DeepMimic .txt, AMC) or "default" (embedded synthetic motion).
    # "motions:cmu/x.bvh" is relative to the shared motions folder ($CCLIK_MOTIONS_DIR).
    motion: str = DEFAULT_MOTION
    # DeepMimic character file; empty: humanoid3d_character.txt next to the clip.
    character: str = ""
    # YAML joint map for rigs without a built-in map; empty: auto-detect.
    joint_map: str = ""
    # Simulated duration [s]; negative: the whole (sliced) clip.
    duration: float = -1.0
    # Reference generation.
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    # The constrained CLIK controller (method, task set, rate, gains).
    clik: ConstrainedClikConfig = field(default_factory=ConstrainedClikConfig)
    # The simulated joint servos.
    servo: ServoConfig = field(default_factory=ServoConfig)
    # Visualisation.
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)
    # Environment obstacles welded to the world (avoided through eq 14).
    obstacles: list[Obstacle] = field(default_factory=list)

    def validate(self) -> None:
        """Raise ConfigError for inconsistent values."""
        self.clik.validate()
        if self.servo.time_step <= 0:
            raise ConfigError(f"servo.time_step must be > 0, got {self.servo.time_step}")
        if self.reference.cutoff_hz <= 0:
            raise ConfigError(f"reference.cutoff_hz must be > 0, got {self.reference.cutoff_hz}")
        if self.reference.settle_time < 0:
            raise ConfigError("reference.settle_time must be >= 0")
        if self.visualization.publish_period <= 0:
            raise ConfigError("visualization.publish_period must be > 0")
        if math.isnan(self.duration):
            raise ConfigError("duration must be a number of seconds (negative: whole clip)")
        ref = self.reference
        if ref.start >= 0 and ref.end >= 0 and ref.end <= ref.start:
            raise ConfigError(f"reference.end ({ref.end}) must be after reference.start "
                              f"({ref.start})")
        for obstacle in self.obstacles:
            obstacle.make_shape()
            obstacle.pose()


def resolve_robot_model(scenario: "Scenario") -> "Path | RobotDescription":
    """What the model loaders get for ``scenario``: a description file or object, or a
    bare model file (see :attr:`Scenario.robot` and :attr:`Scenario.model`).

    Raises:
        ModelError / InputFileError: Unknown robot or invalid description.
    """
    if not scenario.robot:
        return resolve_robot(DEFAULT_ROBOT) if not scenario.model else \
            resolve_model_path(scenario.model)
    path = resolve_robot(scenario.robot)
    if not scenario.model:
        return path
    description = load_robot_description(path)
    return dataclasses.replace(description, model=str(resolve_model_path(scenario.model)
                                                      .resolve()))


def resolve_motion_path(motion: str) -> str | Path:
    """``"default"`` stays as is; ``motions:REL`` resolves under the shared motions folder."""
    if motion == DEFAULT_MOTION:
        return motion
    if motion.startswith(_MOTIONS_PREFIX):
        return motions_dir() / motion[len(_MOTIONS_PREFIX):]
    return Path(motion).expanduser()


def load_scenarios(path: str | Path) -> dict[str, Scenario]:
    """Load every named scenario of a YAML file (top-level keys are names).

    Raises:
        InputFileError: unreadable file, unknown keys or wrong types (one line).
    """
    path = Path(path)
    _, root = read_yaml_mapping(path, _WHAT, allow_empty=False)
    return {str(key.value): load_scenario(path, str(key.value)) for key, _ in root.value}


class MultipleScenariosError(InputFileError):
    """A file of several named scenarios was loaded as one scenario (no name given).

    Attributes:
        names: The scenario names in the file.
    """

    def __init__(self, path: str | Path, names: list[str], *, how: str = "by name") -> None:
        self.names = list(names)
        super().__init__(path, f"holds {len(names)} named scenario(s), {', '.join(names)}; "
                               f"choose one {how}")


def load_scenario(path: str | Path, name: str | None = None, *,
                  overrides: str | None = None) -> Scenario:
    """Load one scenario (``name`` of a multi-scenario file, or the whole file).

    Args:
        path: YAML file.
        name: Top-level key of the scenario; None loads the file's root as a scenario.
        overrides: Optional YAML text applied on top (like Drake's ``--scenario_text``).

    Raises:
        InputFileError: Missing, unreadable, empty or binary file, invalid YAML, unknown
            keys, wrong types or invalid values; one line naming the file and, where
            known, the line and the dotted field.
    """
    path = Path(path)
    if name is None:
        _, root = read_yaml_mapping(path, _WHAT)
        names = [str(key.value) for key, _ in root.value]
        fields = {f.name for f in dataclasses.fields(Scenario)}
        if names and not set(names) & fields and all(
                isinstance(value, yaml.MappingNode) or value.tag.endswith(":null")
                for _, value in root.value):
            raise MultipleScenariosError(path, names)
    scenario = load_typed_yaml(path, schema=Scenario, what=_WHAT, child_name=name,
                               defaults=Scenario())
    if overrides:
        try:
            scenario = yaml_load_typed(schema=Scenario, data=overrides, defaults=scenario)
        except Exception as exc:  # noqa: BLE001 - Drake raises RuntimeError with details
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputFileError(path, f"overrides: {message}", field=name) from None
    try:
        scenario.validate()
    except ConfigError as exc:
        raise InputFileError(path, str(exc), field=name) from None
    return scenario


def scenario_to_dict(scenario: Scenario) -> dict:
    """Plain-dict form of a scenario (for ``params`` in RUN.npz); ``clik.method`` as
    :func:`~cclik_drake.core.methods.method_to_dict` gives it (with its ``name``)."""
    plain = dataclasses.asdict(scenario)
    plain["clik"]["method"] = method_to_dict(scenario.clik.method)
    return plain


def _is_group(kind: object) -> bool:
    """Whether a field of type ``kind`` is a group of settings (a dataclass, or a Union of
    them such as ``clik.method``)."""
    origin = typing.get_origin(kind) or kind
    if origin in (typing.Union, types.UnionType):
        return any(dataclasses.is_dataclass(arg) for arg in typing.get_args(kind))
    return dataclasses.is_dataclass(origin)


def _method_step(clik: ConstrainedClikConfig, rest: list[str], value: object, path: str
                 ) -> bool:
    """The ``clik.method`` part of :func:`apply_setting`: switch ``clik.method`` where the
    setting needs it. True when the setting is done.

    ``name=X`` selects the method X (:func:`select_method`: the by-name form just renames
    while it can hold X's parameters; otherwise X's own config, keeping the shared
    ``clik`` parameters). A field the by-name form lacks but the named method's own config
    has (a method registered later) turns ``clik.method`` into that config first.
    """
    spec = clik.method
    if rest == ["name"] and not isinstance(value, str) and not isinstance(spec, MethodConfig):
        raise ConfigError(f"--set {path}: expected str, got {value!r}")
    if rest == ["name"] and isinstance(value, str):
        switched = select_method(spec, value)
        if isinstance(spec, MethodConfig) and isinstance(switched, MethodConfig):
            return False  # the plain field assignment (and its type check) below
        clik.method = switched
        return True
    if isinstance(spec, MethodConfig) and rest[0] not in MethodConfig.__dataclass_fields__:
        params = method_params(spec)
        if rest[0] in type(params).__dataclass_fields__:
            clik.method = params
    return False


def apply_setting(scenario: Scenario, setting: str) -> None:
    """Set one scenario field from ``"dotted.path=value"`` (the ``--set`` option).

    The path names nested dataclass fields, e.g. ``clik.method.weighting.rho=0.01`` or
    ``clik.method.hybrid_critical_distance=0.015``; ``clik.method.name=X`` selects a
    method (see :func:`_method_step` for how ``clik.method`` follows); the value is
    parsed as YAML and must
    match the field's type (an integer, or a number YAML reads as text such as ``1e-7``, is
    accepted for a float field). Checked again by
    :meth:`Scenario.validate` when the scenario runs.

    Raises:
        ConfigError: On a malformed setting, an unknown field (with close matches) or a
            value of the wrong type.
    """
    path, sep, text = setting.partition("=")
    path = path.strip()
    if not sep or not path:
        raise ConfigError(f"--set expects FIELD=VALUE (e.g. clik.method.weighting.rho=0.01), "
                          f"got {setting!r}")
    try:
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"--set {path}: cannot parse value {text!r}") from None
    obj = scenario
    parts = path.split(".")
    for depth, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) \
            else {}
        where = ".".join(parts[:depth]) or "scenario"
        if name not in fields:
            close = difflib.get_close_matches(name, list(fields), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else \
                f"; fields of {where}: {', '.join(fields)}" if fields else ""
            raise ConfigError(f"--set {path}: {where} has no field {name!r}{hint}")
        if depth < len(parts) - 1:
            if isinstance(obj, ConstrainedClikConfig) and name == "method" and \
                    _method_step(obj, parts[depth + 1:], value, path):
                return
            obj = getattr(obj, name)
            continue
        kind = fields[name].type
        origin = typing.get_origin(kind) or kind
        if _is_group(kind):
            raise ConfigError(f"--set {path}: is a group of settings; set one of its fields")
        if origin is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif origin is float and isinstance(value, str):
            # YAML 1.1 reads "1e-7" (no decimal point) as a string; Python's float does not.
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(origin, type) and not isinstance(value, origin) or \
                (origin is int and isinstance(value, bool)):
            raise ConfigError(f"--set {path}: expected {getattr(origin, '__name__', origin)}, "
                              f"got {value!r}")
        setattr(obj, name, value)

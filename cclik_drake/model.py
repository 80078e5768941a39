"""The humanoid model: loading it into Drake, its task-descriptor frames and collision pairs.

A robot is a description (``models/robots/*.yaml``, :mod:`cclik_drake.robot_description`,
built by :mod:`cclik_drake.robot_builder`; see docs/robots.md); the default is
``asimo``, the bundled ``models/sdf/asimo.sdf`` (see the comment at its top for every
dimension, limit and source). A bare model file is also accepted: its descriptors are
then its frames or joints of the descriptors' names. Two entry points:

* :func:`add_robot_model` adds a plant + scene graph holding the robot (and optional
  environment :class:`Obstacle` s) to a caller's ``DiagramBuilder``;
* :func:`load_robot_model` builds a diagram of just those two systems, which is what a
  controller needs for kinematics and distance queries.

Both return a :class:`RobotModel`: the handles of one loaded instance plus what the CLIK
needs from it (joint order and limits, the neutral pose, the eight task frames of the
paper's Fig. 2, and the collision pairs that are actually checked).

Task-descriptor frames are looked up by name in the model instance: an SDFormat
``<frame>`` of that name or, failing that, the *joint* of that name (SDFormat makes every
joint a frame and forbids a sibling ``<frame>`` with the joint's name, so the elbow
descriptors of ``asimo.sdf`` are the ``left_elbow`` / ``right_elbow`` joint frames). For a
joint, :func:`add_robot_model` adds a plant frame of the descriptor's name coinciding with
the joint's child-side frame, so ``plant.GetFrameByName(name)`` works for all eight.
"""

# No ``from __future__ import annotations`` here: ``yaml_load_typed`` reads the field
# types of :class:`Obstacle` at run time and needs real types, not strings.

import difflib
import logging
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    Cylinder,
    GeometryId,
    SceneGraph,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import (
    AddMultibodyPlantSceneGraph,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import FixedOffsetFrame, Frame, ModelInstanceIndex
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from cclik_drake.exceptions import ConfigError, ModelError
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.paths import DEFAULT_MODEL_PATH, resolve_data_path
from cclik_drake.robot_builder import add_described_robot, apply_collision_pairs
from cclik_drake.robot_description import (
    RobotDescription,
    description_for,
    is_description_path,
    shipped_robots,
)

__all__ = [
    "NUM_POSITIONS",
    "OBSTACLE_SHAPES",
    "TASK_SETS",
    "CollisionPair",
    "Obstacle",
    "RobotModel",
    "add_joint_descriptor_frames",
    "add_obstacles",
    "add_robot_model",
    "finish_robot_model",
    "model_description",
    "load_robot_model",
    "resolve_model_path",
    "task_set",
]

_logger = logging.getLogger(__name__)

TASK_SETS: dict[int, tuple[str, ...]] = {
    8: DESCRIPTORS,
    4: ("waist", "neck", "left_wrist", "right_wrist"),
}
"""Named task sets: the over-constrained 8-descriptor case and the under-constrained 4."""

NUM_POSITIONS = 14
"""Generalized positions of the bundled ASIMO model: 6 virtual torso DOF + 2 arms x 4
(other robots have their own count, ``len(RobotModel.joint_names)``)."""

OBSTACLE_SHAPES: tuple[str, ...] = ("box", "sphere", "capsule", "cylinder")
"""Shapes an :class:`Obstacle` may have."""

_OBSTACLE_SIZE_LENGTHS = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}
_OBSTACLE_RGBA = np.array([0.85, 0.45, 0.2, 0.6])
_WORLD_BODY_NAME = "world"


def task_set(n_or_names: int | str | Sequence[str]) -> tuple[str, ...]:
    """Return the task-descriptor names of a task set.

    Args:
        n_or_names: ``4`` or ``8`` (a key of :data:`TASK_SETS`), the same as a string
            (``"4"``), or explicit descriptor names, either as a sequence or as one
            comma-separated string (``"waist,left_wrist"``). Order is kept.

    Returns:
        The descriptor names, each one of :data:`DESCRIPTORS`.

    Raises:
        ConfigError: Unknown set size, unknown or repeated name, or an empty set; the
            message lists the valid choices.
    """
    valid_sets = ", ".join(str(k) for k in sorted(TASK_SETS))
    if isinstance(n_or_names, str):
        text = n_or_names.strip()
        n_or_names = int(text) if text.isdigit() else [s.strip() for s in text.split(",")]
    if isinstance(n_or_names, bool):
        raise ConfigError(f"task set must be one of {valid_sets} or descriptor names, "
                          f"got {n_or_names!r}")
    if isinstance(n_or_names, numbers.Integral):
        n_or_names = int(n_or_names)
        if n_or_names not in TASK_SETS:
            raise ConfigError(f"unknown task set size {n_or_names}; valid sizes: {valid_sets} "
                              f"(or explicit names from {', '.join(DESCRIPTORS)})")
        return TASK_SETS[n_or_names]
    names = tuple(n_or_names)
    if not names:
        raise ConfigError(f"empty task set; choose sizes {valid_sets} or names from "
                          f"{', '.join(DESCRIPTORS)}")
    unknown = [n for n in names if n not in DESCRIPTORS]
    if unknown:
        raise ConfigError(f"unknown task descriptor(s) {', '.join(map(repr, unknown))}; "
                          f"valid names: {', '.join(DESCRIPTORS)}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"task descriptor(s) repeated: {', '.join(repeated)}")
    return names


@dataclass
class Obstacle:
    """An environment obstacle welded to the world (collision + illustration geometry).

    Loadable with ``pydrake.common.yaml.yaml_load_typed(schema=Obstacle, data=...)``.
    Validated when added to a plant (:meth:`make_shape`, :meth:`pose`).
    """

    # Geometry name, unique among the obstacles of one plant; pairs are named
    # "<robot body>/<robot geometry>|world/<name>".
    name: str = "obstacle"
    # One of "box", "sphere", "capsule", "cylinder" (capsule/cylinder axis = local z).
    shape: str = "box"
    # Dimensions [m]: box [x, y, z] side lengths; sphere [radius];
    # capsule / cylinder [radius, length] (length of the cylindrical part).
    size: list[float] = field(default_factory=lambda: [0.1, 0.1, 0.1])
    # Position of the shape's centre in the world frame [m].
    position: list[float] = field(default_factory=lambda: [0.5, 0.0, 1.0])
    # Orientation of the shape in the world frame as roll, pitch, yaw [rad].
    rpy: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def make_shape(self) -> Shape:
        """Return the Drake shape described by :attr:`shape` and :attr:`size`.

        Raises:
            ConfigError: Unknown shape, wrong number of sizes, or a size that is not a
                positive finite number.
        """
        if self.shape not in _OBSTACLE_SIZE_LENGTHS:
            raise ConfigError(f"obstacle {self.name!r}: unknown shape {self.shape!r}; "
                              f"valid shapes: {', '.join(OBSTACLE_SHAPES)}")
        expected = _OBSTACLE_SIZE_LENGTHS[self.shape]
        size = [float(s) for s in self.size]
        if len(size) != expected or not all(math.isfinite(s) and s > 0 for s in size):
            what = {"box": "[x, y, z]", "sphere": "[radius]"}.get(self.shape, "[radius, length]")
            raise ConfigError(f"obstacle {self.name!r}: a {self.shape} needs size {what} of "
                              f"positive numbers [m], got {self.size!r}")
        if self.shape == "box":
            return Box(*size)
        if self.shape == "sphere":
            return Sphere(size[0])
        if self.shape == "capsule":
            return Capsule(*size)
        return Cylinder(*size)

    def pose(self) -> RigidTransform:
        """Return ``X_WG``, the pose of the shape in the world.

        Raises:
            ConfigError: ``position`` or ``rpy`` is not three finite numbers.
        """
        for label, values in (("position", self.position), ("rpy", self.rpy)):
            if len(values) != 3 or not all(math.isfinite(float(v)) for v in values):
                raise ConfigError(f"obstacle {self.name!r}: {label} must be three finite "
                                  f"numbers, got {values!r}")
        return RigidTransform(RollPitchYaw(np.asarray(self.rpy, dtype=float)),
                              np.asarray(self.position, dtype=float))


@dataclass(frozen=True)
class CollisionPair:
    """One checked pair of collision geometries.

    For a self-collision pair, side ``a`` is the one whose ``"body/geometry"`` sorts
    first; for an environment pair, ``a`` is on the robot and ``b`` in the environment.
    """

    # SceneGraph ids, stable for the plant this pair came from.
    geometry_id_a: GeometryId
    geometry_id_b: GeometryId
    # Body names; body_b is "world" for an obstacle welded to the world.
    body_a: str
    body_b: str
    # Collision geometry names as in the model file (model-instance scope stripped).
    geometry_a: str
    geometry_b: str
    # True when side b is not part of the robot model instance.
    environment: bool = False

    @property
    def name(self) -> str:
        """``"body_a/geometry_a|body_b/geometry_b"``, e.g. ``"left_forearm/hand|torso/chest"``."""
        return f"{self.body_a}/{self.geometry_a}|{self.body_b}/{self.geometry_b}"

    @property
    def is_environment(self) -> bool:
        """Whether one side (``b``) is not part of the robot model instance."""
        return self.environment


@dataclass(frozen=True, eq=False)
class RobotModel:
    """Handles of ONE loaded robot instance and what the CLIK needs from it.

    The derived attributes (joint names, limits, task frames, collision pairs) are read
    from the plant on first use and cached; they require a finalized plant. Arrays are
    read-only and indexed like ``plant.GetPositions(context, model_instance)``.
    """

    plant: MultibodyPlant
    scene_graph: SceneGraph
    model_instance: ModelInstanceIndex
    model_path: Path
    # The robot description this instance was built from (None: a bare model file whose
    # descriptors are its frames/joints of those names).
    description: RobotDescription | None = None
    # Descriptor -> plant frame name (missing: the descriptor's own name).
    frame_names: dict[str, str] | None = None

    def _require_finalized(self, what: str) -> None:
        if not self.plant.is_finalized():
            raise ModelError(f"RobotModel.{what} needs a finalized plant: call "
                             f"plant.Finalize() first")

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the controlled 1-DOF joints in generalized-position order."""
        self._require_finalized("joint_names")
        plant = self.plant
        joints = [plant.get_joint(i) for i in plant.GetJointIndices(self.model_instance)]
        joints = [j for j in joints if j.num_positions() > 0]
        multi = [j.name() for j in joints if j.num_positions() != 1]
        n = plant.num_positions(self.model_instance)
        if multi or n != len(joints) or n != plant.num_positions():
            detail = f"; multi-DOF joints: {', '.join(multi)}" if multi else ""
            raise ModelError(f"{self.model_path}: the model has {n} generalized positions, "
                             f"expected one-DOF joints only (a floating base must be "
                             f"replaced by the 6-DOF chain, see docs/robots.md){detail}")
        joints.sort(key=lambda j: j.position_start())
        return tuple(j.name() for j in joints)

    def _instance_array(self, full: np.ndarray) -> np.ndarray:
        out = np.array(self.plant.GetPositionsFromArray(self.model_instance, full), dtype=float)
        out.setflags(write=False)
        return out

    @cached_property
    def q_lower(self) -> np.ndarray:
        """Lower position limits, shape (n,) [m or rad]; ``-inf`` for unbounded joints
        (``torso_x``, ``torso_y`` and ``torso_yaw`` of the shipped models)."""
        self._require_finalized("q_lower")
        return self._instance_array(self.plant.GetPositionLowerLimits())

    @cached_property
    def q_upper(self) -> np.ndarray:
        """Upper position limits, shape (n,) [m or rad]; ``+inf`` for unbounded joints
        (``torso_x``, ``torso_y`` and ``torso_yaw`` of the shipped models)."""
        self._require_finalized("q_upper")
        return self._instance_array(self.plant.GetPositionUpperLimits())

    @cached_property
    def v_limit(self) -> np.ndarray:
        """Velocity limits (positive), shape (n,) [m/s or rad/s]."""
        self._require_finalized("v_limit")
        v = np.array(self.plant.GetVelocitiesFromArray(
            self.model_instance, self.plant.GetVelocityUpperLimits()), dtype=float)
        v.setflags(write=False)
        return v

    @cached_property
    def q_neutral(self) -> np.ndarray:
        """The neutral pose, shape (n,): the default positions (the nominal pose; ASIMO: zeros)."""
        self._require_finalized("q_neutral")
        return self._instance_array(self.plant.GetDefaultPositions())

    @cached_property
    def task_frames(self) -> dict[str, Frame]:
        """Descriptor name -> plant frame, for all of :data:`DESCRIPTORS`."""
        frames = {}
        missing = []
        for name in DESCRIPTORS:
            frame_name = (self.frame_names or {}).get(name, name)
            if self.plant.HasFrameNamed(frame_name, self.model_instance):
                frames[name] = self.plant.GetFrameByName(frame_name, self.model_instance)
            elif self.plant.HasJointNamed(name, self.model_instance):
                frames[name] = self.plant.GetJointByName(name, self.model_instance).frame_on_child()
            else:
                missing.append(name)
        if missing:
            raise ModelError(f"{self.model_path}: the model lacks task-descriptor frame(s) "
                             f"{', '.join(missing)} (need a <frame> or joint of each name)")
        return frames

    @cached_property
    def collision_pairs(self) -> tuple[CollisionPair, ...]:
        """The unfiltered geometry pairs involving the robot, sorted by name."""
        self._require_finalized("collision_pairs")
        inspector = self.scene_graph.model_inspector()
        pairs = []
        for id_1, id_2 in inspector.GetCollisionCandidates():
            side_1 = self._describe_geometry(id_1)
            side_2 = self._describe_geometry(id_2)
            if not (side_1[2] or side_2[2]):
                continue  # neither geometry is on the robot
            if side_1[2] and side_2[2]:
                first, second = sorted((side_1, side_2), key=lambda s: (s[0], s[1]))
            else:
                first, second = (side_1, side_2) if side_1[2] else (side_2, side_1)
            pairs.append(CollisionPair(
                geometry_id_a=first[3], geometry_id_b=second[3],
                body_a=first[0], body_b=second[0],
                geometry_a=first[1], geometry_b=second[1],
                environment=not second[2]))
        pairs.sort(key=lambda p: p.name)
        return tuple(pairs)

    def _describe_geometry(self, geometry_id: GeometryId) -> tuple[str, str, bool, GeometryId]:
        """Return (body name, geometry name, on robot?, id) of a geometry."""
        inspector = self.scene_graph.model_inspector()
        frame_id = inspector.GetFrameId(geometry_id)
        body = self.plant.GetBodyFromFrameId(frame_id)
        geometry_name = inspector.GetName(geometry_id).rsplit("::", 1)[-1]
        if body is None:  # geometry registered directly with SceneGraph by another source
            return inspector.GetName(frame_id), geometry_name, False, geometry_id
        on_robot = body.model_instance() == self.model_instance
        return body.name(), geometry_name, on_robot, geometry_id

    @cached_property
    def _pairs_by_name(self) -> dict[str, CollisionPair]:
        return {p.name: p for p in self.collision_pairs}

    def pair_by_name(self, name: str) -> CollisionPair:
        """Return the checked pair called ``name`` (either side order is accepted).

        Args:
            name: ``"body_a/geometry_a|body_b/geometry_b"``, see :attr:`CollisionPair.name`.

        Raises:
            ModelError: No checked pair has that name; the message lists close matches.
        """
        by_name = self._pairs_by_name
        if name in by_name:
            return by_name[name]
        swapped = "|".join(reversed(name.split("|", 1)))
        if swapped in by_name:
            return by_name[swapped]
        close = difflib.get_close_matches(name, list(by_name), n=4, cutoff=0.5)
        hint = f"close matches: {', '.join(close)}" if close else (
            f"{len(by_name)} pairs exist, e.g. {', '.join(list(by_name)[:3])}")
        raise ModelError(f"no checked collision pair named {name!r}; {hint}")

    def descriptor_positions(self, plant_context: Context,
                             names: Sequence[str] = DESCRIPTORS) -> np.ndarray:
        """World positions of task-descriptor frame origins.

        Args:
            plant_context: The plant's (not the diagram's) context.
            names: Descriptor names, validated by :func:`task_set`.

        Returns:
            ``p_WD``, shape (len(names), 3) [m].
        """
        frames = self.task_frames
        names = task_set(names)
        return np.array([frames[n].CalcPoseInWorld(plant_context).translation() for n in names])

    def position_index(self, joint_name: str) -> int:
        """Index of ``joint_name`` in this model's ``q``.

        Raises:
            ModelError: Unknown joint; the message lists the joint names.
        """
        try:
            return self.joint_names.index(joint_name)
        except ValueError:
            raise ModelError(f"unknown joint {joint_name!r}; joints: "
                             f"{', '.join(self.joint_names)}") from None

    def validate(self) -> None:
        """Check one-DOF positions only, all task frames and a non-empty pair set.

        Raises:
            ModelError: What is missing, naming the model file.
        """
        _ = self.joint_names, self.task_frames
        if not self.collision_pairs:
            raise ModelError(f"{self.model_path}: the model has no checked collision pairs")


def resolve_model_path(model_path: str | Path | None = None) -> Path:
    """Return the model file to load: ``model_path`` or the bundled ``asimo.sdf``.

    ``None`` or ``""`` (a scenario's empty ``model`` field) is the bundled model; a
    relative path absent from the working folder is the shipped file of that name
    (:func:`~cclik_drake.paths.resolve_data_path`).

    Raises:
        ModelError: The file does not exist or is not a regular file.
    """
    if model_path is None or not str(model_path):
        path = DEFAULT_MODEL_PATH
    else:
        path = resolve_data_path(model_path)
    if path.is_dir():
        raise ModelError(f"robot model {path} is a directory; expected an SDFormat (.sdf) or "
                         "URDF file")
    if not path.is_file():
        raise ModelError(f"robot model file not found: {path}; expected an SDFormat (.sdf) "
                         "or URDF file")
    return path.resolve()


def _first_line(exc: BaseException) -> str:
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def add_obstacles(plant: MultibodyPlant, obstacles: Sequence[Obstacle]) -> None:
    """Weld each obstacle's collision and visual geometry to the world of ``plant``.

    Must run before ``plant.Finalize()`` (as :func:`add_robot_model` does), so that
    robot-vs-obstacle pairs are checked too.

    Raises:
        ConfigError: Two obstacles share a name, or an obstacle is invalid.
    """
    names = [o.name for o in obstacles]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"obstacle names must be unique; repeated: {', '.join(repeated)}")
    for obstacle in obstacles:
        shape = obstacle.make_shape()
        X_WG = obstacle.pose()
        plant.RegisterCollisionGeometry(plant.world_body(), X_WG, shape, obstacle.name,
                                        CoulombFriction(0.5, 0.5))
        plant.RegisterVisualGeometry(plant.world_body(), X_WG, shape, obstacle.name,
                                     _OBSTACLE_RGBA)


def add_joint_descriptor_frames(plant: MultibodyPlant, instance: ModelInstanceIndex) -> None:
    """Give descriptors that are joints (not SDF frames) a plant frame of their name.

    The added frame coincides with the joint's child-side frame; descriptors that
    already are frames of ``instance`` (or are neither frame nor joint) are left alone.
    Must run before ``plant.Finalize()``.
    """
    for name in DESCRIPTORS:
        if plant.HasFrameNamed(name, instance) or not plant.HasJointNamed(name, instance):
            continue
        joint_frame = plant.GetJointByName(name, instance).frame_on_child()
        plant.AddFrame(FixedOffsetFrame(name, joint_frame, RigidTransform(), instance))


def add_robot_model(
    builder: DiagramBuilder,
    *,
    model_path: str | Path | RobotDescription | None = None,
    time_step: float = 0.0,
    gravity: bool = True,
    obstacles: Sequence[Obstacle] = (),
    finalize: bool = True,
) -> RobotModel:
    """Add a plant + scene graph holding the robot (and obstacles) to ``builder``.

    Args:
        builder: Receives the systems ``plant`` and ``scene_graph``.
        model_path: A robot description (YAML file, shipped name or loaded
            :class:`RobotDescription`) or a bare URDF/SDFormat/MJCF file; ``None`` for the
            bundled ASIMO (``models/robots/asimo.yaml``).
        time_step: Plant period [s]; 0 for a continuous plant. A discrete plant runs the
            model's PD joint servos (``desired_state`` input port).
        gravity: Keep Drake's default gravity (-9.81 m/s^2 along z) or switch it off.
        obstacles: Environment geometry welded to the world, registered before
            ``Finalize`` so that robot-vs-obstacle pairs are checked too.
        finalize: Finalize the plant. With ``False`` the caller finalizes; the
            returned model's derived attributes are then usable afterwards.

    Returns:
        The loaded instance's :class:`RobotModel` (validated when finalized).

    Raises:
        ModelError: Missing or unparsable model file, or a model lacking one of the
            task frames or having a joint that is not one-DOF.
        ConfigError: An invalid obstacle.
    """
    description = model_description(model_path)
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step)
    instance, frame_names = add_described_robot(plant, description)
    if not gravity:
        plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    add_obstacles(plant, obstacles)
    model = RobotModel(plant=plant, scene_graph=scene_graph, model_instance=instance,
                       model_path=description.model_file(), description=description,
                       frame_names=frame_names)
    _ = model.task_frames  # fail early on a missing descriptor, even before Finalize
    if finalize:
        plant.Finalize()
        finish_robot_model(model)
        _logger.debug("loaded %s: %d positions, %d collision pairs", model.model_path,
                      plant.num_positions(), len(model.collision_pairs))
    return model


def model_description(model_path: str | Path | RobotDescription | None) -> RobotDescription:
    """The description of a ``model_path`` argument (a bare model file is checked first)."""
    if isinstance(model_path, RobotDescription):
        return model_path
    if model_path is not None and str(model_path) and not (
            str(model_path) in shipped_robots() or is_description_path(model_path)):
        return description_for(resolve_model_path(model_path))
    return description_for(model_path)


def finish_robot_model(model: RobotModel) -> None:
    """After ``plant.Finalize()``: restrict the scene graph to the checked pairs, validate.

    Raises:
        ModelError: See :meth:`RobotModel.validate` and
            :func:`cclik_drake.robot_builder.discover_pairs`.
    """
    if model.description is not None:
        apply_collision_pairs(model.plant, model.scene_graph, model.model_instance,
                              model.description)
    model.validate()


def load_robot_model(
    *,
    model_path: str | Path | RobotDescription | None = None,
    obstacles: Sequence[Obstacle] = (),
    time_step: float = 0.0,
) -> tuple[Diagram, RobotModel]:
    """Build a diagram of just the robot's plant and scene graph.

    This is the model a controller keeps for kinematics and signed-distance queries.

    Args:
        model_path: SDFormat/URDF file; ``None`` for the bundled ``asimo.sdf``.
        obstacles: Environment geometry welded to the world.
        time_step: Plant period [s]; 0 for a continuous plant.

    Returns:
        ``(diagram, robot_model)``; the diagram is named ``"robot_model"``.

    Raises:
        ModelError: See :func:`add_robot_model`.
        ConfigError: An invalid obstacle.
    """
    builder = DiagramBuilder()
    model = add_robot_model(builder, model_path=model_path, obstacles=obstacles,
                            time_step=time_step)
    diagram = builder.Build()
    diagram.set_name("robot_model")
    return diagram, model

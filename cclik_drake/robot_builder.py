"""Build a :class:`~cclik_drake.robot_description.RobotDescription` into a MultibodyPlant.

:func:`add_described_robot` runs between ``Parser`` and ``Finalize``: it parses the model
(URDF with STL collision meshes via :mod:`cclik_drake.mesh_conversion`), replaces a free
base by the 6-DOF chain, welds the held joints at their nominal position, applies the
virtual limits, the nominal pose and servo gains, and adds the descriptor frames.
:func:`apply_collision_pairs` runs after ``Finalize``: it filters, in the scene graph,
every self-collision pair that :func:`discover_pairs` did not keep, so that the scene
graph's collision candidates *are* the checked pairs (and the broad phase skips the rest).
"""

from __future__ import annotations

import difflib
import fnmatch
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    Joint,
    ModelInstanceIndex,
    PdControllerGains,
    PrismaticJoint,
    RevoluteJoint,
    SpatialInertia,
    WeldJoint,
)
from pydrake.systems.framework import DiagramBuilder

from cclik_drake.exceptions import ModelError
from cclik_drake.mesh_conversion import sdformat_for_drake, urdf_for_drake
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.robot_description import RobotDescription

__all__ = [
    "BASE_JOINT_NAMES",
    "PairDiscovery",
    "add_described_robot",
    "apply_collision_pairs",
    "discover_pairs",
]

_logger = logging.getLogger(__name__)

BASE_JOINT_NAMES: tuple[str, ...] = ("torso_x", "torso_y", "torso_z",
                                     "torso_roll", "torso_pitch", "torso_yaw")
"""The joints of the chain that replaces a floating base (ASIMO's names)."""

_BASE_AXES = np.eye(3)
_LINK_MASS = 0.001  # [kg] intermediate chain bodies, like asimo.sdf's virtual links
_LINK_RADIUS = 0.01  # [m] their (sphere) inertia radius


def _first_line(exc: BaseException) -> str:
    return next((line.strip() for line in str(exc).splitlines() if line.strip()),
                type(exc).__name__)


def _populate_packages(parser: Parser, description: RobotDescription, model: Path) -> None:
    """package:// from the model's folder, the nearest ancestor with a package.xml, extras."""
    package_map = parser.package_map()
    folders = [model.parent]
    for ancestor in model.parents:
        if (ancestor / "package.xml").is_file():
            folders.append(ancestor)
            break
    folders.extend(description.extra_package_paths())
    for folder in folders:
        if folder.is_dir():
            package_map.PopulateFromFolder(str(folder))


def _parse(plant: MultibodyPlant, description: RobotDescription,
           parser: Parser | None) -> ModelInstanceIndex:
    model = description.model_file()
    if not model.is_file():
        raise description.error("model", f"model file not found: {model}")
    parser = Parser(plant) if parser is None else parser
    _populate_packages(parser, description, model)
    try:
        text = None
        kind = model.suffix.lower().lstrip(".")
        package_map = parser.package_map()

        def package_path(name: str) -> Path | None:
            # Only packages the model names are looked up (GetPath of a remote
            # package such as drake_models would download it).
            return Path(package_map.GetPath(name)) if package_map.Contains(name) else None

        if kind == "urdf":
            text = urdf_for_drake(model, package_path)
        elif kind == "sdf":
            text = sdformat_for_drake(model, package_path)
        if text is not None:
            instances = parser.AddModelsFromString(text, kind)
        else:
            instances = parser.AddModels(str(model))
    except ModelError as exc:
        raise description.error("model", str(exc)) from None
    except RuntimeError as exc:
        raise description.error("model", f"cannot load robot model {model} (expected URDF, "
                                f"SDFormat or MJCF): {_first_line(exc)}") from exc
    if len(instances) != 1:
        raise description.error("model", f"{model}: expected exactly one model, found "
                                f"{len(instances)}")
    return instances[0]


def _joints(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list[Joint]:
    return [plant.get_joint(i) for i in plant.GetJointIndices(instance)]


def _actuators(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list:
    """The joint actuators of ``instance`` (e.g. the SDFormat parser's, for joints with an
    effort limit). ``GetJointActuatorIndices(instance)`` lists none before the plant is
    finalized, so every actuator is filtered here."""
    return [actuator for actuator in map(plant.get_joint_actuator,
                                         plant.GetJointActuatorIndices())
            if actuator.model_instance() == instance]


def _root_bodies(plant: MultibodyPlant, instance: ModelInstanceIndex) -> list:
    children = {int(plant.get_joint(i).child_body().index()) for i in plant.GetJointIndices()}
    return [plant.get_body(i) for i in plant.GetBodyIndices(instance)
            if int(i) not in children]


def _add_base_chain(plant: MultibodyPlant, description: RobotDescription,
                    instance: ModelInstanceIndex) -> None:
    """Replaces the free base by the 6-DOF chain, when enabled (section IV;
    ``docs/method.md`` (M4))."""
    config = description.floating_base
    roots = _root_bodies(plant, instance)
    if not config.enabled or not roots:
        return
    if config.body:
        if not plant.HasBodyNamed(config.body, instance):
            raise description.error("floating_base.body", f"no body {config.body!r} in the "
                                    "model")
        base = plant.GetBodyByName(config.body, instance)
        if int(base.index()) not in {int(b.index()) for b in roots}:
            raise description.error("floating_base.body", f"{config.body!r} already has an "
                                    "inboard joint")
    elif len(roots) == 1:
        base = roots[0]
    else:
        raise description.error("floating_base.body", "the model has several free bodies ("
                                f"{', '.join(b.name() for b in roots)}); name the base")
    for name in BASE_JOINT_NAMES:
        if plant.HasJointNamed(name, instance):
            raise description.error("floating_base", f"the model already has a joint "
                                    f"{name!r}; the base chain needs that name")
    inertia = SpatialInertia.SolidSphereWithMass(_LINK_MASS, _LINK_RADIUS)
    parent = plant.world_frame()
    for k, name in enumerate(BASE_JOINT_NAMES):
        if k < 5:
            child_body = plant.AddRigidBody(f"{name}_link", instance, inertia)
            child = child_body.body_frame()
        else:
            child = base.body_frame()
        axis = _BASE_AXES[k % 3]
        if k < 3:
            joint = PrismaticJoint(name, parent, child, axis)
        else:
            joint = RevoluteJoint(name, parent, child, axis)
        joint = plant.AddJoint(joint)
        joint.set_position_limits([config.lower[k]], [config.upper[k]])
        joint.set_velocity_limits([-config.velocity[k]], [config.velocity[k]])
        parent = child


def _one_dof(joint: Joint) -> bool:
    return isinstance(joint, (RevoluteJoint, PrismaticJoint))


def _joint_pose(joint: Joint, q: float) -> RigidTransform:
    """``X_FM`` of a revolute or prismatic joint at position ``q``."""
    if isinstance(joint, RevoluteJoint):
        return RigidTransform(AngleAxis(q, joint.revolute_axis()), np.zeros(3))
    return RigidTransform(q * joint.translation_axis())


def _hold_joints(plant: MultibodyPlant, description: RobotDescription,
                 instance: ModelInstanceIndex) -> None:
    names = [j.name() for j in _joints(plant, instance)]
    for k, pattern in enumerate(description.held_joints):
        if not fnmatch.filter(names, pattern):
            raise description.error(f"held_joints[{k}]", f"{pattern!r} matches no joint of "
                                    f"the model{_close(pattern, names)}")
    actuators = _actuators(plant, instance)
    for joint in _joints(plant, instance):
        if not description.is_held(joint.name()) or joint.num_positions() == 0:
            continue
        if not _one_dof(joint):
            raise description.error("held_joints", f"joint {joint.name()!r} is a "
                                    f"{joint.type_name()} joint; only revolute and "
                                    "prismatic joints can be held")
        q = float(description.nominal_pose.get(joint.name(), 0.0))
        X_FM = _joint_pose(joint, q)
        frame_on_parent, frame_on_child = joint.frame_on_parent(), joint.frame_on_child()
        for actuator in actuators:
            if actuator.joint().index() == joint.index():
                plant.RemoveJointActuator(actuator)
        name = joint.name()
        plant.RemoveJoint(joint)
        plant.AddJoint(WeldJoint(name, frame_on_parent, frame_on_child, X_FM))


def _close(name: str, names: list[str]) -> str:
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    return f"; close matches: {', '.join(close)}" if close else ""


def _apply_joint_settings(plant: MultibodyPlant, description: RobotDescription,
                          instance: ModelInstanceIndex) -> None:
    joints = {j.name(): j for j in _joints(plant, instance)}
    moving = {n: j for n, j in joints.items() if j.num_positions() > 0}
    for label, mapping in (("nominal_pose", description.nominal_pose),
                           ("joint_limits", description.joint_limits)):
        for name in mapping:
            if name not in joints:
                raise description.error(f"{label}.{name}", f"no joint {name!r} in the "
                                        f"model{_close(name, list(joints))}")
    for name, limit in description.joint_limits.items():
        if name in moving:
            moving[name].set_position_limits([limit.lower], [limit.upper])
    for name, joint in moving.items():
        if not _one_dof(joint):
            continue
        q = float(description.nominal_pose.get(name, 0.0))
        lower = joint.position_lower_limits()[0]
        upper = joint.position_upper_limits()[0]
        if not lower <= q <= upper:
            raise description.error(f"nominal_pose.{name}", f"{q} is outside the joint's "
                                    f"limits [{lower}, {upper}]")
        joint.set_default_positions([q])
    actuated = {int(actuator.joint().index()): actuator
                for actuator in _actuators(plant, instance)}
    for name, joint in moving.items():
        if not _one_dof(joint):
            continue
        gains = description.gains_for(name)
        if gains is None:
            continue
        actuator = actuated.get(int(joint.index()))
        if actuator is None:
            actuator = plant.AddJointActuator(name, joint, gains.effort)
        elif actuator.has_controller():
            continue  # the model's own gains (drake:controller_gains)
        actuator.set_controller_gains(PdControllerGains(p=gains.p, d=gains.d))


def _resolve_descriptor_frames(plant: MultibodyPlant, description: RobotDescription,
                               instance: ModelInstanceIndex) -> dict[str, str]:
    """Add the descriptor frames; return descriptor -> plant frame name."""
    parent_of = {int(plant.get_joint(i).child_body().index()):
                 int(plant.get_joint(i).parent_body().index()) for i in plant.GetJointIndices()}
    world = int(plant.world_body().index())
    frame_names = {}
    for name in DESCRIPTORS:
        entry = description.descriptor_frame(name)
        target = entry.frame
        if plant.HasFrameNamed(target, instance):
            frame = plant.GetFrameByName(target, instance)
        elif plant.HasJointNamed(target, instance):
            frame = plant.GetJointByName(target, instance).frame_on_child()
        else:
            known = ([plant.get_body(i).name() for i in plant.GetBodyIndices(instance)]
                     + [plant.get_joint(i).name() for i in plant.GetJointIndices(instance)])
            raise description.error(f"frames.{name}.frame", f"no frame, body or joint named "
                                    f"{target!r} in the model{_close(target, known)}")
        body = int(frame.body().index())
        seen = set()
        while body in parent_of and body not in seen:
            seen.add(body)
            body = parent_of[body]
        if body != world:
            raise description.error(f"frames.{name}.frame", f"{target!r} (body "
                                    f"{frame.body().name()!r}) has no path to the base: "
                                    "no chain of joints connects it to the robot's root")
        offset = np.asarray(entry.offset, dtype=float)
        if frame.name() == name and not offset.any():
            frame_names[name] = name
            continue
        own = name if not plant.HasFrameNamed(name, instance) else f"cclik_{name}"
        plant.AddFrame(FixedOffsetFrame(own, frame, RigidTransform(offset), instance))
        frame_names[name] = own
    return frame_names


def add_described_robot(plant: MultibodyPlant, description: RobotDescription, *,
                        parser: Parser | None = None) -> tuple[ModelInstanceIndex, dict]:
    """Parse and prepare ``description``'s robot in an unfinalized ``plant``.

    Args:
        plant: Not yet finalized.
        description: The robot.
        parser: The parser to use (e.g. ``RobotDiagramBuilder.parser()``); default a new one.

    Returns:
        ``(model instance, descriptor -> plant frame name)``.

    Raises:
        ModelError: One line naming the description file and field.
    """
    instance = _parse(plant, description, parser)
    _add_base_chain(plant, description, instance)
    _hold_joints(plant, description, instance)
    _apply_joint_settings(plant, description, instance)
    frame_names = _resolve_descriptor_frames(plant, description, instance)
    return instance, frame_names


@dataclass(frozen=True)
class PairDiscovery:
    """The outcome of :func:`discover_pairs` (self-collision pairs only, by name)."""

    # Number of pairs of robot collision geometries on different bodies.
    num_all: int
    # Of those, filtered by the model's collision filter groups or by Drake (parent-child
    # bodies, bodies welded together): the complement of the candidates.
    num_filtered: int
    # Candidate pairs after the model's own filters and Drake's adjacency filter.
    candidates: tuple[str, ...]
    # Dropped: parent-child of a joint or on bodies welded together.
    adjacent: tuple[str, ...]
    # Dropped: closer than drop_within at the nominal pose (name, distance [m]).
    touching: tuple[tuple[str, float], ...]
    # Dropped by the description's remove patterns.
    removed: tuple[str, ...]
    # Added by the description.
    added: tuple[str, ...]
    # The checked pairs, sorted.
    checked: tuple[str, ...]
    # Distance [m] of every checked pair at the nominal pose.
    nominal_distance: dict
    # Witness points (p_WCa, p_WCb) [m] of every checked pair at the nominal pose.
    nominal_witness: dict


def _geometry_name(plant, inspector, geometry_id) -> tuple[str, object]:
    body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
    name = inspector.GetName(geometry_id).rsplit("::", 1)[-1]
    return (f"{body.name()}/{name}" if body is not None else name), body


def _pair_name(plant, inspector, instance, id_1, id_2):
    """(name, body_1, body_2) of a robot self pair, or None for another pair."""
    (n1, b1), (n2, b2) = (_geometry_name(plant, inspector, i) for i in (id_1, id_2))
    if b1 is None or b2 is None or b1.model_instance() != instance \
            or b2.model_instance() != instance:
        return None
    if n2 < n1:
        n1, n2, b1, b2 = n2, n1, b2, b1
    return f"{n1}|{n2}", b1, b2


def _robot_geometries(plant, inspector, instance) -> dict[str, object]:
    """``body/geometry`` -> GeometryId of every collision geometry of the robot."""
    out = {}
    for body_index in plant.GetBodyIndices(instance):
        body = plant.get_body(body_index)
        for geometry_id in plant.GetCollisionGeometriesForBody(body):
            out[_geometry_name(plant, inspector, geometry_id)[0]] = geometry_id
    return out


def _split_pair(description: RobotDescription, label: str, name: str,
                geometries: dict) -> tuple:
    sides = name.split("|")
    if len(sides) != 2 or not all(s in geometries for s in sides):
        missing = [s for s in sides if s not in geometries] if len(sides) == 2 else [name]
        hint = _close(missing[0], list(geometries))
        raise description.error(label, f"no collision geometry {missing[0]!r} (pairs are "
                                f"named body/geometry|body/geometry){hint}")
    return geometries[sides[0]], geometries[sides[1]]


def _structural_candidates(plant, scene_graph, instance) -> tuple[dict, list]:
    """Robot self pairs left by the filters, minus adjacent/welded ones: (kept, adjacent)."""
    inspector = scene_graph.model_inspector()
    adjacent_bodies = set()
    for joint_index in plant.GetJointIndices():
        joint = plant.get_joint(joint_index)
        adjacent_bodies.add(frozenset((int(joint.parent_body().index()),
                                       int(joint.child_body().index()))))
    kept, adjacent = {}, []
    for id_1, id_2 in inspector.GetCollisionCandidates():
        named = _pair_name(plant, inspector, instance, id_1, id_2)
        if named is None:
            continue
        name, b1, b2 = named
        welded = {int(b.index()) for b in plant.GetBodiesWeldedTo(b1)}
        if (frozenset((int(b1.index()), int(b2.index()))) in adjacent_bodies
                or int(b2.index()) in welded):
            adjacent.append(name)
        else:
            kept[name] = (id_1, id_2)
    return kept, adjacent


_DISCOVERY_CACHE: dict[str, PairDiscovery] = {}


def discover_pairs(description: RobotDescription) -> PairDiscovery:
    """Discover the checked self-collision pairs of ``description`` (cached per description).

    Builds the robot alone, measures every candidate (and added) pair at the nominal pose.

    Raises:
        ModelError: A remove/add name that is no geometry, or a checked pair in collision
            at the nominal pose (naming the pairs).
    """
    key = repr(description)
    if key in _DISCOVERY_CACHE:
        return _DISCOVERY_CACHE[key]
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    instance, _ = add_described_robot(plant, description)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(context))
    inspector = scene_graph.model_inspector()
    config = description.collision_pairs
    kept, adjacent = _structural_candidates(plant, scene_graph, instance)
    candidates = sorted(set(kept) | set(adjacent))
    geometries = _robot_geometries(plant, inspector, instance)

    witness = {}

    def distance(name: str, ids) -> float:
        result = query.ComputeSignedDistancePairClosestPoints(*ids)
        p_a = query.GetPoseInWorld(result.id_A) @ result.p_ACa
        p_b = query.GetPoseInWorld(result.id_B) @ result.p_BCb
        witness[name] = (p_a, p_b)
        return float(result.distance)

    distances = {name: distance(name, ids) for name, ids in kept.items()}
    touching = sorted((n, d) for n, d in distances.items() if d < config.drop_within)
    checked = {n for n in kept if distances[n] >= config.drop_within}
    removed = []
    for k, pattern in enumerate(config.remove):
        matches = [n for n in sorted(checked | set(kept) | set(adjacent))
                   if fnmatch.fnmatchcase(n, pattern)
                   or fnmatch.fnmatchcase("|".join(reversed(n.split("|"))), pattern)]
        if not matches:
            raise description.error(f"collision_pairs.remove[{k}]", f"{pattern!r} matches no "
                                    "candidate pair")
        removed.extend(m for m in matches if m in checked)
        checked -= set(matches)
    added = []
    for k, name in enumerate(config.add):
        ids = _split_pair(description, f"collision_pairs.add[{k}]", name, geometries)
        canonical = _pair_name(plant, inspector, instance, *ids)[0]
        distances[canonical] = distance(canonical, ids)
        if canonical not in checked:
            added.append(canonical)
            checked.add(canonical)
    colliding = sorted(n for n in checked if distances[n] < 0)
    if colliding:
        shown = ", ".join(f"{n} ({distances[n] * 1000:.1f} mm)" for n in colliding[:4])
        more = f" and {len(colliding) - 4} more" if len(colliding) > 4 else ""
        raise description.error("nominal_pose", f"the nominal pose is in collision: {shown}"
                                f"{more} (change the pose, or remove the pairs in "
                                "collision_pairs.remove)")
    bodies = [plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index()
              for g in geometries.values()]
    num_all = sum(1 for i in range(len(bodies)) for j in range(i + 1, len(bodies))
                  if bodies[i] != bodies[j])
    result = PairDiscovery(
        num_all=num_all, num_filtered=num_all - len(candidates),
        candidates=tuple(candidates), adjacent=tuple(sorted(adjacent)),
        touching=tuple(touching), removed=tuple(sorted(removed)), added=tuple(sorted(added)),
        checked=tuple(sorted(checked)),
        nominal_distance={n: distances[n] for n in sorted(checked)},
        nominal_witness={n: witness[n] for n in sorted(checked)})
    _DISCOVERY_CACHE[key] = result
    _logger.debug("%s: %d candidate pairs, %d checked", description.source or
                  description.model, len(candidates), len(result.checked))
    return result


def apply_collision_pairs(plant: MultibodyPlant, scene_graph: SceneGraph,
                          instance: ModelInstanceIndex, description: RobotDescription) -> None:
    """Make the scene graph's robot self-collision candidates exactly the checked pairs.

    Must run after ``plant.Finalize()`` and before any context is created.
    """
    discovery = discover_pairs(description)
    checked = set(discovery.checked)
    inspector = scene_graph.model_inspector()
    manager = scene_graph.collision_filter_manager()
    declaration = CollisionFilterDeclaration()
    for id_1, id_2 in inspector.GetCollisionCandidates():
        named = _pair_name(plant, inspector, instance, id_1, id_2)
        if named is not None and named[0] not in checked:
            declaration.ExcludeBetween(GeometrySet(id_1), GeometrySet(id_2))
    geometries = _robot_geometries(plant, inspector, instance)
    for name in discovery.added:
        a, b = name.split("|")
        declaration.AllowBetween(GeometrySet(geometries[a]), GeometrySet(geometries[b]))
    manager.Apply(declaration)

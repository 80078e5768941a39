"""Tests of cclik_drake.model and the bundled models/sdf/asimo.sdf."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import Role
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from cclik_drake.exceptions import ConfigError, ModelError
from cclik_drake.model import (
    NUM_POSITIONS,
    TASK_SETS,
    CollisionPair,
    Obstacle,
    RobotModel,
    add_robot_model,
    load_robot_model,
    task_set,
)
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.paths import DEFAULT_MODEL_PATH

EXPECTED_JOINTS = (
    "torso_x", "torso_y", "torso_z", "torso_roll", "torso_pitch", "torso_yaw",
    "left_shoulder_pitch", "left_shoulder_roll", "left_shoulder_yaw", "left_elbow",
    "right_shoulder_pitch", "right_shoulder_roll", "right_shoulder_yaw", "right_elbow",
)
TORSO_GEOMETRIES = ("chest", "pelvis", "backpack", "head", "left_thigh", "right_thigh")
ARM_GEOMETRIES = {"upper_arm": ("upper_arm",), "forearm": ("forearm", "hand")}

# A configuration that drives the left hand into the chest (and its mirror image):
# shoulder pitched forward, rolled inward to the adduction limit, rotated internally,
# elbow flexed.
LEFT_HAND_IN_CHEST = {"left_shoulder_pitch": -0.5, "left_shoulder_roll": -0.1,
                      "left_shoulder_yaw": -1.2, "left_elbow": -1.9}
RIGHT_HAND_IN_CHEST = {"right_shoulder_pitch": -0.5, "right_shoulder_roll": 0.1,
                       "right_shoulder_yaw": 1.2, "right_elbow": -1.9}


@pytest.fixture(scope="module")
def loaded():
    """The bundled model as a controller would load it: (diagram, model, context)."""
    diagram, model = load_robot_model()
    return diagram, model, diagram.CreateDefaultContext()


def _set_q(model: RobotModel, diagram, context, overrides: dict[str, float] | None = None):
    q = np.array(model.q_neutral)
    for name, value in (overrides or {}).items():
        q[model.position_index(name)] = value
    plant_context = model.plant.GetMyMutableContextFromRoot(context)
    model.plant.SetPositions(plant_context, model.model_instance, q)
    return plant_context


def _query(model: RobotModel, context):
    sg_context = model.scene_graph.GetMyContextFromRoot(context)
    return model.scene_graph.get_query_output_port().Eval(sg_context)


def _distances_by_name(model: RobotModel, context) -> dict[str, float]:
    inspector = model.scene_graph.model_inspector()
    results = _query(model, context).ComputeSignedDistancePairwiseClosestPoints()
    by_ids = {frozenset((p.geometry_id_a, p.geometry_id_b)): p.name
              for p in model.collision_pairs}
    out = {}
    for r in results:
        key = frozenset((r.id_A, r.id_B))
        assert key in by_ids, (inspector.GetName(r.id_A), inspector.GetName(r.id_B))
        out[by_ids[key]] = r.distance
    return out


def _geometry_id(model: RobotModel, body: str, name: str):
    plant = model.plant
    inspector = model.scene_graph.model_inspector()
    frame_id = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(body, model.model_instance).index())
    for gid in inspector.GetGeometries(frame_id, Role.kProximity):
        if inspector.GetName(gid).rsplit("::", 1)[-1] == name:
            return gid
    raise AssertionError(f"no collision geometry {body}/{name}")


# ----------------------------------------------------------------------------- structure


def test_model_parses_with_fourteen_named_joints(loaded):
    _, model, _ = loaded
    assert model.model_path == DEFAULT_MODEL_PATH.resolve()
    assert model.plant.num_positions() == NUM_POSITIONS == 14
    assert model.plant.num_velocities() == 14
    assert model.joint_names == EXPECTED_JOINTS
    for k, name in enumerate(model.joint_names):
        joint = model.plant.GetJointByName(name, model.model_instance)
        assert joint.position_start() == k
        expected_type = "prismatic" if name in ("torso_x", "torso_y", "torso_z") else "revolute"
        assert joint.type_name() == expected_type
    body_names = {model.plant.get_body(i).name()
                  for i in model.plant.GetBodyIndices(model.model_instance)}
    assert {"torso", "left_upper_arm", "left_forearm",
            "right_upper_arm", "right_forearm"} <= body_names


def test_joint_axes_point_where_documented(loaded):
    """Virtual chain along world x, y, z, x, y, z; arm axes y, x, long axis, y."""
    _, model, _ = loaded
    axes = {"torso_x": [1, 0, 0], "torso_y": [0, 1, 0], "torso_z": [0, 0, 1],
            "torso_roll": [1, 0, 0], "torso_pitch": [0, 1, 0], "torso_yaw": [0, 0, 1]}
    for name, axis in axes.items():
        np.testing.assert_allclose(_joint_axis_in_world(model, name), axis, atol=1e-12)
    for side in ("left", "right"):
        np.testing.assert_allclose(_joint_axis_in_world(model, f"{side}_shoulder_pitch"),
                                   [0, 1, 0], atol=1e-12)
        # The elbow axis is the upper arm's y: perpendicular to both arm segments.
        elbow = _joint_axis_in_world(model, f"{side}_elbow")
        p = model.descriptor_positions(model.plant.CreateDefaultContext(),
                                       [f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"])
        assert abs(elbow @ (p[0] - p[1])) < 1e-12 and abs(elbow @ (p[2] - p[1])) < 1e-12
        assert elbow[1] > 0.99
        roll = _joint_axis_in_world(model, f"{side}_shoulder_roll")
        np.testing.assert_allclose(roll, [1, 0, 0], atol=1e-12)


def _joint_axis_in_world(model: RobotModel, name: str) -> np.ndarray:
    plant_context = model.plant.CreateDefaultContext()
    joint = model.plant.GetJointByName(name, model.model_instance)
    R_WJ = joint.frame_on_child().CalcPoseInWorld(plant_context).rotation().matrix()
    return R_WJ @ np.asarray(joint.revolute_axis() if joint.type_name() == "revolute"
                             else joint.translation_axis())


def test_shoulder_yaw_turns_about_the_upper_arm_axis(loaded):
    _, model, _ = loaded
    plant_context = model.plant.CreateDefaultContext()
    for side in ("left", "right"):
        axis_W = _joint_axis_in_world(model, f"{side}_shoulder_yaw")
        p_S = model.task_frames[f"{side}_shoulder"].CalcPoseInWorld(plant_context).translation()
        p_E = model.task_frames[f"{side}_elbow"].CalcPoseInWorld(plant_context).translation()
        u = (p_S - p_E) / np.linalg.norm(p_S - p_E)
        np.testing.assert_allclose(axis_W, u, atol=1e-9)


def test_limits_finite_except_ground_plane_and_yaw(loaded):
    """torso_x/y (clips that travel) and torso_yaw (full turns) are unbounded."""
    _, model, _ = loaded
    unbounded = {model.position_index(n) for n in ("torso_x", "torso_y", "torso_yaw")}
    for k, name in enumerate(model.joint_names):
        if k in unbounded:
            assert model.q_lower[k] == -math.inf and model.q_upper[k] == math.inf, name
            continue
        assert np.isfinite(model.q_lower[k]) and np.isfinite(model.q_upper[k]), name
        assert model.q_lower[k] < model.q_neutral[k] < model.q_upper[k], name
    assert np.all(np.isfinite(model.v_limit)) and np.all(model.v_limit > 0)
    np.testing.assert_array_equal(model.q_neutral, np.zeros(14))
    with pytest.raises(ValueError):
        model.q_lower[0] = 0.0  # read-only


def test_joint_limits_are_mirrored_and_plausible(loaded):
    _, model, _ = loaded
    lo, hi = model.q_lower, model.q_upper
    idx = model.position_index
    for joint in ("shoulder_pitch", "shoulder_yaw", "elbow"):
        assert lo[idx(f"left_{joint}")] == lo[idx(f"right_{joint}")]
        assert hi[idx(f"left_{joint}")] == hi[idx(f"right_{joint}")]
    assert lo[idx("left_shoulder_roll")] == -hi[idx("right_shoulder_roll")]
    assert hi[idx("left_shoulder_roll")] == -lo[idx("right_shoulder_roll")]
    # Adduction past neutral is a small virtual limit; the elbow flexes ~130 deg.
    assert -math.radians(12) < lo[idx("left_shoulder_roll")] < 0
    assert math.radians(110) < -lo[idx("left_elbow")] + hi[idx("left_elbow")] < math.radians(150)
    assert lo[idx("left_shoulder_pitch")] <= -math.radians(170)


def test_actuators_and_pd_gains_on_all_joints(loaded):
    _, model, _ = loaded
    plant = model.plant
    assert plant.num_actuators() == 14
    effort = {}
    for i in plant.GetJointActuatorIndices(model.model_instance):
        actuator = plant.get_joint_actuator(i)
        assert actuator.effort_limit() > 0 and np.isfinite(actuator.effort_limit())
        assert actuator.has_controller()
        assert actuator.get_controller_gains().p > 0
        effort[actuator.joint().name()] = actuator.effort_limit()
    assert set(effort) == set(EXPECTED_JOINTS)
    # The prismatic z carries the whole robot with margin.
    assert effort["torso_z"] > 2 * 9.81 * 48


def test_mass_and_dimensions_match_asimo(loaded):
    diagram, model, context = loaded
    plant_context = _set_q(model, diagram, context)
    assert 46.0 < model.plant.CalcTotalMass(plant_context) < 54.0
    query = _query(model, context)

    def inside(p) -> bool:
        return min(d.distance for d in query.ComputeSignedDistanceToPoint(np.asarray(p, float))) < 0

    assert inside([0, 0, 1.29]) and not inside([0, 0, 1.31])              # height 1.30
    assert inside([0.095, 0, 1.0]) and not inside([0.105, 0, 1.0])        # chest front
    assert inside([-0.235, 0, 1.0]) and not inside([-0.245, 0, 1.0])      # backpack: depth 0.34
    assert inside([0, 0.21, 1.02]) and not inside([0, 0.23, 1.02])        # shoulders: ~0.44
    waist = model.descriptor_positions(plant_context, ["waist"])[0]
    assert 0.75 <= waist[2] <= 0.80


# ----------------------------------------------------------------------------- task frames


def test_task_sets():
    assert task_set(8) == DESCRIPTORS and len(DESCRIPTORS) == 8
    assert task_set(4) == ("waist", "neck", "left_wrist", "right_wrist") == TASK_SETS[4]
    assert task_set("4") == TASK_SETS[4]
    assert task_set(["left_wrist", "waist"]) == ("left_wrist", "waist")
    assert task_set("waist, neck") == ("waist", "neck")
    with pytest.raises(ConfigError, match="valid sizes: 4, 8"):
        task_set(5)
    with pytest.raises(ConfigError, match="valid names: waist, neck"):
        task_set(["waist", "left_hand"])
    with pytest.raises(ConfigError, match="repeated"):
        task_set(["waist", "waist"])
    with pytest.raises(ConfigError):
        task_set([])
    with pytest.raises(ConfigError):
        task_set(True)


def test_all_eight_task_frames_sit_where_documented(loaded):
    diagram, model, context = loaded
    assert set(model.task_frames) == set(DESCRIPTORS)
    plant = model.plant
    bodies = {"waist": "torso", "neck": "torso",
              "left_shoulder": "left_upper_arm", "right_shoulder": "right_upper_arm",
              "left_elbow": "left_forearm", "right_elbow": "right_forearm",
              "left_wrist": "left_forearm", "right_wrist": "right_forearm"}
    for name, frame in model.task_frames.items():
        assert frame.body().name() == bodies[name]
        assert plant.GetFrameByName(name, model.model_instance).index() == frame.index()
    plant_context = _set_q(model, diagram, context)
    p = dict(zip(DESCRIPTORS, model.descriptor_positions(plant_context, DESCRIPTORS),
                 strict=True))
    np.testing.assert_allclose(p["waist"], [0, 0, 0.78], atol=1e-12)
    assert p["neck"][2] > p["left_shoulder"][2] > p["left_elbow"][2] > p["left_wrist"][2]
    for part in ("shoulder", "elbow", "wrist"):
        left, right = p[f"left_{part}"], p[f"right_{part}"]
        np.testing.assert_allclose(left * [1, -1, 1], right, atol=1e-12)
        assert left[1] > 0.15
    # Shoulder and elbow descriptors are the joint centres: they do not move when
    # their own joint turns.
    for joint, descriptor in (("left_shoulder_pitch", "left_shoulder"),
                              ("left_elbow", "left_elbow")):
        moved = _set_q(model, diagram, context, {joint: -1.0})
        np.testing.assert_allclose(model.descriptor_positions(moved, [descriptor])[0],
                                   p[descriptor], atol=1e-12)
    moved = _set_q(model, diagram, context, {"left_elbow": -1.0})
    assert np.linalg.norm(model.descriptor_positions(moved, ["left_wrist"])[0]
                          - p["left_wrist"]) > 0.1
    _set_q(model, diagram, context)
    upper = np.linalg.norm(p["left_shoulder"] - p["left_elbow"])
    fore = np.linalg.norm(p["left_elbow"] - p["left_wrist"])
    assert upper == pytest.approx(0.20) and fore == pytest.approx(0.19)


def test_descriptor_positions_validates_names(loaded):
    diagram, model, context = loaded
    plant_context = _set_q(model, diagram, context)
    assert model.descriptor_positions(plant_context, TASK_SETS[4]).shape == (4, 3)
    with pytest.raises(ConfigError):
        model.descriptor_positions(plant_context, ["nose"])


# ----------------------------------------------------------------------------- collisions


def _parent_map(model: RobotModel) -> dict[str, str]:
    plant = model.plant
    parents = {}
    for i in plant.GetJointIndices(model.model_instance):
        joint = plant.get_joint(i)
        parents[joint.child_body().name()] = joint.parent_body().name()
    return parents


def _bodies_between(parents: dict[str, str], a: str, b: str) -> list[str]:
    """Bodies strictly between a and b on the kinematic tree path."""
    def chain(x):
        out = [x]
        while out[-1] in parents:
            out.append(parents[out[-1]])
        return out
    ca, cb = chain(a), chain(b)
    common = next(x for x in ca if x in cb)
    path = ca[:ca.index(common) + 1] + list(reversed(cb[:cb.index(common)]))
    return path[1:-1]


def test_collision_pairs_are_exactly_the_unconnected_segments(loaded):
    _, model, _ = loaded
    pairs = model.collision_pairs
    assert pairs and all(isinstance(p, CollisionPair) for p in pairs)
    names = [p.name for p in pairs]
    assert names == sorted(names) and len(set(names)) == len(names)
    assert not any(p.is_environment for p in pairs)
    expected = set()
    for side in ("left", "right"):
        for geometry in ARM_GEOMETRIES["forearm"]:
            for torso_geometry in TORSO_GEOMETRIES:
                expected.add(f"{side}_forearm/{geometry}|torso/{torso_geometry}")
    left = [(f"left_{b}", g) for b, gs in ARM_GEOMETRIES.items() for g in gs]
    right = [(f"right_{b}", g) for b, gs in ARM_GEOMETRIES.items() for g in gs]
    for lb, lg in left:
        for rb, rg in right:
            expected.add(f"{lb}/{lg}|{rb}/{rg}")
    assert set(names) == expected
    assert len(pairs) == 33
    assert len(model.scene_graph.model_inspector().GetCollisionCandidates()) == len(pairs)


def test_no_pair_between_connected_segments(loaded):
    _, model, _ = loaded
    plant = model.plant
    inspector = model.scene_graph.model_inspector()
    parents = _parent_map(model)

    def has_geometry(body: str) -> bool:
        frame_id = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(body).index())
        return bool(inspector.GetGeometries(frame_id, Role.kProximity))

    for pair in model.collision_pairs:
        assert pair.body_a != pair.body_b
        between = _bodies_between(parents, pair.body_a, pair.body_b)
        assert any(has_geometry(b) for b in between), (pair.name, between)
    bodies = {(p.body_a, p.body_b) for p in model.collision_pairs}
    for side in ("left", "right"):
        assert (f"{side}_upper_arm", "torso") not in bodies
        assert (f"{side}_forearm", f"{side}_upper_arm") not in bodies
        assert (f"{side}_forearm", "torso") in bodies


def test_every_pair_has_a_signed_distance(loaded):
    diagram, model, context = loaded
    _set_q(model, diagram, context)
    results = _query(model, context).ComputeSignedDistancePairwiseClosestPoints()
    assert len(results) == len(model.collision_pairs)
    assert {frozenset((r.id_A, r.id_B)) for r in results} == {
        frozenset((p.geometry_id_a, p.geometry_id_b)) for p in model.collision_pairs}


def test_neutral_pose_has_clearance(loaded):
    diagram, model, context = loaded
    _set_q(model, diagram, context)
    distances = _distances_by_name(model, context)
    assert min(distances.values()) >= 0.01, min(distances.items(), key=lambda kv: kv[1])


@pytest.mark.parametrize(("pair_name", "config"), [
    ("left_forearm/hand|torso/chest", LEFT_HAND_IN_CHEST),
    ("right_forearm/hand|torso/chest", RIGHT_HAND_IN_CHEST),
])
def test_hand_into_chest_gives_negative_distance(loaded, pair_name, config):
    diagram, model, context = loaded
    for name, value in config.items():
        k = model.position_index(name)
        assert model.q_lower[k] <= value <= model.q_upper[k], name
    pair = model.pair_by_name(pair_name)
    assert pair.name == pair_name
    assert (pair.body_a, pair.geometry_a, pair.body_b, pair.geometry_b) == (
        pair_name.split("|")[0].split("/")[0], "hand", "torso", "chest")
    _set_q(model, diagram, context, config)
    try:
        distances = _distances_by_name(model, context)
        assert distances[pair.name] < -0.02
        direct = _query(model, context).ComputeSignedDistancePairClosestPoints(
            pair.geometry_id_a, pair.geometry_id_b)
        assert direct.distance == pytest.approx(distances[pair.name])
    finally:
        _set_q(model, diagram, context)


def test_pair_by_name_errors_list_close_matches(loaded):
    _, model, _ = loaded
    assert model.pair_by_name("torso/chest|left_forearm/hand").name == (
        "left_forearm/hand|torso/chest")
    with pytest.raises(ModelError, match="left_forearm/hand|torso/chest"):
        model.pair_by_name("left_forearm/hnd|torso/chest")
    with pytest.raises(ModelError, match="left_upper_arm/upper_arm"):
        model.pair_by_name("left_upper_arm/upper_arm|torso/chest")  # filtered out


def test_virtual_limits_keep_connected_segments_apart(loaded):
    """Paper III-B: within the joint limits the filtered pairs cannot collide.

    Samples the arm joints (and the adduction limit itself) and checks each upper arm
    against every torso geometry, and each hand against its own upper arm, with the
    pair query (which ignores collision filters).
    """
    diagram, model, context = loaded
    rng = np.random.default_rng(7)
    lo, hi = model.q_lower, model.q_upper
    idx = model.position_index
    checks = []
    for side in ("left", "right"):
        upper = _geometry_id(model, f"{side}_upper_arm", "upper_arm")
        hand = _geometry_id(model, f"{side}_forearm", "hand")
        checks += [(upper, _geometry_id(model, "torso", g)) for g in TORSO_GEOMETRIES]
        checks.append((hand, upper))
    adduction = {"left": lo[idx("left_shoulder_roll")], "right": hi[idx("right_shoulder_roll")]}
    worst = math.inf
    try:
        for k in range(400):
            config = {}
            for side in ("left", "right"):
                for joint in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow"):
                    name = f"{side}_{joint}"
                    config[name] = rng.uniform(lo[idx(name)], hi[idx(name)])
                if k % 2 == 0:
                    config[f"{side}_shoulder_roll"] = adduction[side]
                if k % 4 == 0:
                    config[f"{side}_elbow"] = lo[idx(f"{side}_elbow")]
            _set_q(model, diagram, context, config)
            query = _query(model, context)
            for a, b in checks:
                worst = min(worst, query.ComputeSignedDistancePairClosestPoints(a, b).distance)
    finally:
        _set_q(model, diagram, context)
    assert worst > 0.005


# ----------------------------------------------------------------------------- dynamics


def test_pd_servos_hold_neutral_pose_under_gravity():
    builder = DiagramBuilder()
    model = add_robot_model(builder, time_step=0.001, gravity=True)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant = model.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    assert plant.gravity_field().gravity_vector()[2] == pytest.approx(-9.81)
    x_desired = np.concatenate([model.q_neutral, np.zeros(14)])
    plant.get_desired_state_input_port(model.model_instance).FixValue(plant_context, x_desired)
    Simulator(diagram, context).AdvanceTo(1.0)
    q = plant.GetPositions(plant_context, model.model_instance)
    v = plant.GetVelocities(plant_context, model.model_instance)
    assert np.max(np.abs(q - model.q_neutral)) < 3e-3, dict(zip(model.joint_names, q,
                                                                strict=True))
    assert np.max(np.abs(v)) < 1e-2
    # Gravity really loads the servos: the prismatic z sags a little.
    assert q[model.position_index("torso_z")] < -1e-5


def test_without_gravity_the_pose_is_exact():
    builder = DiagramBuilder()
    model = add_robot_model(builder, time_step=0.001, gravity=False)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = model.plant.GetMyMutableContextFromRoot(context)
    model.plant.get_desired_state_input_port(model.model_instance).FixValue(
        plant_context, np.zeros(28))
    Simulator(diagram, context).AdvanceTo(0.2)
    assert np.max(np.abs(model.plant.GetPositions(plant_context))) < 1e-9


# ----------------------------------------------------------------------------- obstacles


def test_obstacle_adds_environment_pairs():
    wall = Obstacle(name="wall", shape="box", size=[0.05, 1.0, 1.0], position=[0.45, 0, 1.0])
    ball = Obstacle(name="ball", shape="sphere", size=[0.06], position=[0.0, 0.45, 0.8])
    diagram, model = load_robot_model(obstacles=[wall, ball])
    env = [p for p in model.collision_pairs if p.is_environment]
    self_pairs = [p for p in model.collision_pairs if not p.is_environment]
    assert len(self_pairs) == 33
    robot_geometries = len(TORSO_GEOMETRIES) + 2 * 3
    assert len(env) == 2 * robot_geometries
    assert all(p.body_b == "world" and p.geometry_b in ("wall", "ball") for p in env)
    assert {p.body_a for p in env} == {"torso", "left_upper_arm", "left_forearm",
                                       "right_upper_arm", "right_forearm"}
    pair = model.pair_by_name("left_forearm/hand|world/wall")
    assert pair.is_environment
    context = diagram.CreateDefaultContext()
    distances = _distances_by_name(model, context)
    assert len(distances) == len(model.collision_pairs)
    assert distances["torso/chest|world/wall"] == pytest.approx(0.45 - 0.025 - 0.10, abs=1e-9)
    # Reach forward into the wall: the hand penetrates it.
    _set_q(model, diagram, context, {"left_shoulder_pitch": -1.57, "left_elbow": 0.0})
    assert _distances_by_name(model, context)[pair.name] < 0


@pytest.mark.parametrize("shape,size", [("capsule", [0.05, 0.3]), ("cylinder", [0.05, 0.3])])
def test_other_obstacle_shapes(shape, size):
    _, model = load_robot_model(obstacles=[Obstacle(name="post", shape=shape, size=size,
                                                    position=[0.6, 0, 1], rpy=[0.3, 0, 0])])
    assert sum(p.is_environment for p in model.collision_pairs) == 12


def test_obstacle_loads_from_yaml():
    obstacle = yaml_load_typed(schema=Obstacle, data="""
name: table
shape: box
size: [0.8, 1.2, 0.05]
position: [0.6, 0.0, 0.7]
rpy: [0.0, 0.0, 0.5]
""")
    assert obstacle == Obstacle(name="table", shape="box", size=[0.8, 1.2, 0.05],
                                position=[0.6, 0.0, 0.7], rpy=[0.0, 0.0, 0.5])
    defaults = yaml_load_typed(schema=Obstacle, data="{}")
    assert defaults == Obstacle()


@pytest.mark.parametrize("obstacle,match", [
    (Obstacle(shape="cone"), "valid shapes: box, sphere, capsule, cylinder"),
    (Obstacle(shape="sphere", size=[0.1, 0.2]), r"\[radius\]"),
    (Obstacle(shape="box", size=[0.1, -0.1, 0.1]), "positive"),
    (Obstacle(position=[0.0, 1.0]), "position"),
])
def test_bad_obstacles_raise_config_error(obstacle, match):
    with pytest.raises(ConfigError, match=match):
        load_robot_model(obstacles=[obstacle])


def test_duplicate_obstacle_names_raise():
    with pytest.raises(ConfigError, match="repeated: a"):
        load_robot_model(obstacles=[Obstacle(name="a"), Obstacle(name="a")])


# ----------------------------------------------------------------------------- loading


def test_add_robot_model_without_finalize():
    builder = DiagramBuilder()
    model = add_robot_model(builder, finalize=False)
    assert not model.plant.is_finalized()
    assert set(model.task_frames) == set(DESCRIPTORS)
    with pytest.raises(ModelError, match="Finalize"):
        _ = model.collision_pairs
    model.plant.Finalize()
    assert len(model.collision_pairs) == 33 and model.joint_names == EXPECTED_JOINTS


def test_missing_model_raises_model_error(tmp_path):
    missing = tmp_path / "nope.sdf"
    with pytest.raises(ModelError, match="nope.sdf") as info:
        load_robot_model(model_path=missing)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("filename,text", [
    ("garbage.sdf", "this is not xml"),
    ("model.txt", "<sdf version='1.9'/>"),
    ("empty.urdf", ""),
])
def test_unparsable_model_raises_one_line_model_error(tmp_path, filename, text):
    path = tmp_path / filename
    path.write_text(text)
    with pytest.raises(ModelError, match=filename) as info:
        load_robot_model(model_path=path)
    assert "\n" not in str(info.value)


def test_model_without_a_descriptor_frame_raises(tmp_path):
    text = DEFAULT_MODEL_PATH.read_text()
    line = next(ln for ln in text.splitlines() if '<frame name="neck"' in ln)
    path = tmp_path / "no_neck.sdf"
    path.write_text(text.replace(line, ""))
    with pytest.raises(ModelError, match="neck"):
        load_robot_model(model_path=path)


def test_model_with_a_free_body_raises(tmp_path):
    # Any number of one-DOF joints is fine (other robots); a free (quaternion) body left
    # in a bare model file is not: q̇ ≠ v. A robot description replaces it (test_robots.py).
    frames = "\n".join(f'<frame name="{n}" attached_to="b"/>' for n in DESCRIPTORS)
    path = tmp_path / "tiny.sdf"
    path.write_text(f"""<?xml version="1.0"?>
<sdf version="1.9"><model name="tiny">
  <link name="b"><inertial><mass>1</mass></inertial>
    <collision name="c"><geometry><sphere><radius>0.1</radius></sphere></geometry></collision>
  </link>
  <link name="free"><inertial><mass>1</mass></inertial>
    <collision name="c"><geometry><sphere><radius>0.1</radius></sphere></geometry></collision>
    <pose>1 0 0 0 0 0</pose>
  </link>
  <joint name="j" type="revolute"><parent>world</parent><child>b</child>
    <axis><xyz>0 0 1</xyz><limit><lower>-1</lower><upper>1</upper></limit></axis></joint>
  {frames}
</model></sdf>""")
    with pytest.raises(ModelError, match="8 generalized positions, expected one-DOF joints"):
        load_robot_model(model_path=path)


def test_model_path_accepts_str_and_path():
    _, model = load_robot_model(model_path=str(DEFAULT_MODEL_PATH))
    assert isinstance(model.model_path, Path) and model.model_path.is_file()

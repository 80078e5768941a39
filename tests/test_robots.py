"""Robot descriptions: ASIMO as a description, floating base chain, held joints,
STL collision meshes, pair discovery, H1/G1, and one-line errors for bad descriptions."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.cli import main
from cclik_drake.exceptions import ModelError
from cclik_drake.model import load_robot_model
from cclik_drake.motion.descriptors import DESCRIPTORS
from cclik_drake.paths import DEFAULT_MODEL_PATH, robots_dir
from cclik_drake.robot_builder import BASE_JOINT_NAMES, discover_pairs

H1 = "h1_description/urdf/h1.urdf"
G1 = "g1_description/g1_29dof_rev_1_0.urdf"

# A two-link URDF: a free base box with a child arm (sphere) on a revolute joint; no
# world joint, so Drake would give the base a quaternion floating joint.
TINY_URDF = """<?xml version="1.0"?>
<robot name="tiny">
  <link name="base">
    <inertial><mass value="5"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <collision><geometry><box size="0.2 0.2 0.4"/></geometry></collision>
  </link>
  <link name="arm">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0"
      iyz="0"/></inertial>
    <collision><origin xyz="0 0 -0.3"/><geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0.25 0.15"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="10" velocity="5"/>
  </joint>
  <link name="far"><collision><origin xyz="0 -0.6 0"/><geometry><sphere radius="0.05"/>
  </geometry></collision></link>
  <joint name="far_weld" type="fixed"><parent link="base"/><child link="far"/></joint>
  {extra}
</robot>
"""

TINY_DESCRIPTION = """\
model: tiny.urdf
frames:
  waist: {{frame: base}}
  neck: {{frame: base, offset: [0, 0, 0.2]}}
  left_shoulder: {{frame: arm}}
  right_shoulder: {{frame: base, offset: [0, -0.25, 0.15]}}
  left_elbow: {{frame: arm, offset: [0, 0, -0.15]}}
  right_elbow: {{frame: base, offset: [0, -0.25, 0.0]}}
  left_wrist: {{frame: arm, offset: [0, 0, -0.3]}}
  right_wrist: {{frame: base, offset: [0, -0.25, -0.15]}}
nominal_pose: {nominal}
floating_base:
  {base}lower: [-2, -2, 0.5, -0.7, -0.7, -.inf]
  upper: [2, 2, 1.5, 0.7, 0.7, .inf]
servo_gains:
  - {{joints: "*", p: 100.0, d: 10.0}}
{more}
"""


def _tiny(tmp_path, *, more: str = "", urdf_extra: str = "",
          nominal: str = "{torso_z: 1.0}", base: str = ""):
    (tmp_path / "tiny.urdf").write_text(TINY_URDF.replace("{extra}", urdf_extra))
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_DESCRIPTION.format(more=more, nominal=nominal, base=base))
    return path


def _shared_robot(relative: str):
    path = robots_dir() / relative
    if not path.is_file():
        pytest.skip(f"shared robots not found at {robots_dir()} (set CCLIK_ROBOTS_DIR)")
    return path


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return [np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])][axis]


def test_asimo_description_equals_the_bare_model():
    """models/robots/asimo.yaml (the default) loads the same robot as asimo.sdf alone."""
    _, described = load_robot_model()
    _, bare = load_robot_model(model_path=DEFAULT_MODEL_PATH)
    assert described.joint_names == bare.joint_names
    names = [p.name for p in described.collision_pairs]
    assert len(names) == 33
    assert names == [p.name for p in bare.collision_pairs]
    np.testing.assert_array_equal(described.q_lower, bare.q_lower)
    np.testing.assert_array_equal(described.q_neutral, bare.q_neutral)
    c1, c2 = described.plant.CreateDefaultContext(), bare.plant.CreateDefaultContext()
    np.testing.assert_array_equal(described.descriptor_positions(c1),
                                  bare.descriptor_positions(c2))


def test_floating_base_becomes_the_six_dof_chain(tmp_path):
    _, robot = load_robot_model(model_path=_tiny(tmp_path))
    plant = robot.plant
    assert robot.joint_names == (*BASE_JOINT_NAMES, "shoulder")
    assert plant.num_positions() == plant.num_velocities() == 7  # q̇ = v
    q = np.array([0.3, -0.2, 1.1, 0.4, -0.3, 2.5, 0.7])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WB = plant.GetBodyByName("base").EvalPoseInWorld(context)
    # Independent: translation, then R = Rx(roll) Ry(pitch) Rz(yaw) as in asimo.sdf.
    R = _rot(0, q[3]) @ _rot(1, q[4]) @ _rot(2, q[5])
    np.testing.assert_allclose(X_WB.translation(), q[:3], atol=1e-12)
    np.testing.assert_allclose(X_WB.rotation().matrix(), R, atol=1e-12)
    # The nominal pose is the default (neutral) pose; the chain has actuators with gains.
    np.testing.assert_allclose(robot.q_neutral, [0, 0, 1.0, 0, 0, 0, 0])
    assert plant.num_actuators() == 7
    assert robot.q_lower[2] == 0.5 and robot.q_upper[5] == np.inf


def test_held_joint_is_welded_at_its_nominal_position(tmp_path):
    other = """<link name="arm2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01"
      izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial><collision><origin xyz="0 0 -0.3"/>
      <geometry><sphere radius="0.05"/></geometry></collision></link>
      <joint name="shoulder2" type="revolute"><parent link="base"/><child link="arm2"/>
      <origin xyz="0 -0.25 0.15"/><axis xyz="1 0 0"/>
      <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>"""
    path = _tiny(tmp_path, more="held_joints: [shoulder]\n", urdf_extra=other,
                 nominal="{torso_z: 1.0, shoulder: 0.5}")
    _, robot = load_robot_model(model_path=path)
    assert robot.joint_names == (*BASE_JOINT_NAMES, "shoulder2")
    context = robot.plant.CreateDefaultContext()
    X_BA = robot.plant.CalcRelativeTransform(context, robot.plant.GetFrameByName("base"),
                                             robot.plant.GetFrameByName("arm"))
    np.testing.assert_allclose(X_BA.rotation().matrix(), _rot(0, 0.5), atol=1e-12)
    np.testing.assert_allclose(X_BA.translation(), [0, 0.25, 0.15], atol=1e-12)


def test_pair_discovery_drops_touching_pairs_and_applies_add_remove(tmp_path):
    # A link welded to base, touching the arm's sphere at the nominal pose.
    touching = """
  <link name="pad"><collision><origin xyz="0 0.25 -0.2"/><geometry><sphere radius="0.06"/>
  </geometry></collision></link>
  <joint name="pad_weld" type="fixed"><parent link="base"/><child link="pad"/></joint>"""
    path = _tiny(tmp_path, urdf_extra=touching)
    _, robot = load_robot_model(model_path=path)
    discovery = discover_pairs(robot.description)
    # base/pad/far are welded together: no pairs among them; arm-base is parent-child.
    # The arm sphere (z -0.15 at q=0, radius 0.05) overlaps the pad: dropped as touching.
    assert [n for n, _ in discovery.touching] == ["arm/Sphere|pad/Sphere"]
    assert discovery.checked == ("arm/Sphere|far/Sphere",)
    assert [p.name for p in robot.collision_pairs] == list(discovery.checked)
    assert discovery.nominal_distance["arm/Sphere|far/Sphere"] == pytest.approx(
        np.hypot(0.85, 0.3 - 0.15) - 0.1, abs=1e-6)
    path.write_text(path.read_text() + "collision_pairs:\n  remove: ['*far*']\n"
                    "  add: ['base/Box|arm/Sphere']\n")
    _, robot = load_robot_model(model_path=path)
    assert [p.name for p in robot.collision_pairs] == ["arm/Sphere|base/Box"]


def _cli_error(capsys, description) -> str:
    assert main(["retarget", "default", "--robot", str(description), "--duration", "0.1",
                 "--out", str(description.parent / "out.npz"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert not (description.parent / "out.npz").exists()
    return err


def test_bad_descriptions_are_one_line_errors_naming_file_and_field(tmp_path, capsys):
    cases = {
        "missing_model": ("model: nope.urdf\n", "[model]", "nope.urdf"),
        "unknown_frame": (None, "[frames.waist.frame]", "'bodyy'"),
        "unknown_joint": (None, "[nominal_pose.elbow]", "no joint 'elbow'"),
        "unknown_held": (None, "[held_joints[0]]", "matches no joint"),
    }
    for name, (text, field, what) in cases.items():
        folder = tmp_path / name
        folder.mkdir()
        path = _tiny(folder)
        if name == "missing_model":
            path.write_text(text)
        elif name == "unknown_frame":
            path.write_text(path.read_text().replace("waist: {frame: base}",
                                                     "waist: {frame: bodyy}"))
        elif name == "unknown_joint":
            path.write_text(path.read_text().replace("{torso_z: 1.0}",
                                                     "{torso_z: 1.0, elbow: 0.1}"))
        else:
            path.write_text(path.read_text() + "held_joints: ['knee_*']\n")
        err = _cli_error(capsys, path)
        assert str(path) in err and field in err and what in err, err


def test_unreadable_mesh_is_an_error(tmp_path, capsys):
    (tmp_path / "broken.stl").write_bytes(b"solid x\nthis is not a mesh\n")
    mesh = """<link name="m"><collision><geometry><mesh filename="broken.stl"/></geometry>
      </collision></link><joint name="mw" type="fixed"><parent link="base"/><child link="m"/>
      </joint>"""
    err = _cli_error(capsys, _tiny(tmp_path, urdf_extra=mesh))
    assert "[model]" in err and "broken.stl" in err, err


def test_descriptor_without_path_to_the_base_is_an_error(tmp_path, capsys):
    loose = """<link name="loose"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01"
      izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>"""
    path = _tiny(tmp_path, urdf_extra=loose, base="body: base\n  ")
    path.write_text(path.read_text().replace("left_wrist: {frame: arm, offset: [0, 0, -0.3]}",
                                             "left_wrist: {frame: loose}"))
    err = _cli_error(capsys, path)
    assert "[frames.left_wrist.frame]" in err and "no path to the base" in err, err


def test_nominal_pose_in_collision_names_the_pairs(tmp_path, capsys):
    pad = """<link name="pad"><collision><origin xyz="0 0.25 -0.2"/><geometry>
      <sphere radius="0.06"/></geometry></collision></link>
      <joint name="pad_weld" type="fixed"><parent link="base"/><child link="pad"/></joint>"""
    path = _tiny(tmp_path, urdf_extra=pad, more="collision_pairs: {drop_within: -1.0}\n")
    err = _cli_error(capsys, path)
    assert "[nominal_pose]" in err and "arm/Sphere|pad/Sphere" in err, err
    with pytest.raises(ModelError, match="in collision"):
        load_robot_model(model_path=path)


def test_stl_collision_mesh_is_converted_into_the_cache(tmp_path, monkeypatch):
    trimesh = pytest.importorskip("trimesh")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    user = tmp_path / "user"
    user.mkdir()
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(user / "cube.STL")
    mesh = """<link name="m"><collision><origin xyz="0 -0.6 0.2"/><geometry>
      <mesh filename="cube.STL"/></geometry></collision></link>
      <joint name="mw" type="fixed"><parent link="base"/><child link="m"/></joint>"""
    path = _tiny(user, urdf_extra=mesh)
    before = sorted(p.name for p in user.iterdir())
    _, robot = load_robot_model(model_path=path)
    assert sorted(p.name for p in user.iterdir()) == before  # nothing written there
    objs = list((tmp_path / "cache" / "cclik_drake" / "meshes").glob("*.obj"))
    assert len(objs) == 1
    discovery = discover_pairs(robot.description)
    # The arm sphere (centre (0, 0.25, 0.85), r 0.05) to the cube (centre (0, -0.6, 1.2),
    # half-size 0.05): independent point-box distance.
    centre, box = np.array([0, 0.25, 0.85]), np.array([0, -0.6, 1.2])
    gap = np.maximum(np.abs(centre - box) - 0.05, 0.0)
    assert discovery.nominal_distance["arm/Sphere|m/Mesh"] == pytest.approx(
        np.linalg.norm(gap) - 0.05, abs=1e-6)


def test_h1_loads_with_legs_held():
    _shared_robot(H1)
    _, robot = load_robot_model(model_path="unitree_h1")
    assert robot.joint_names[:6] == BASE_JOINT_NAMES
    assert not any("hip" in n or "knee" in n or "ankle" in n for n in robot.joint_names)
    assert len(robot.joint_names) == 15
    assert robot.plant.num_positions() == robot.plant.num_velocities()
    assert len(robot.collision_pairs) > 100
    context = robot.plant.CreateDefaultContext()
    p = robot.descriptor_positions(context)
    assert p[DESCRIPTORS.index("waist"), 2] == pytest.approx(1.036)


@pytest.mark.parametrize("name, relative", [("unitree_h1", H1), ("unitree_g1", G1)])
def test_removed_knee_and_foot_pairs_are_out_of_reach(name, relative):
    """Over random poses of the controlled joints, no removed pair comes within 5 cm."""
    _shared_robot(relative)
    from pydrake.systems.framework import DiagramBuilder

    from cclik_drake.model import add_robot_model

    builder = DiagramBuilder()
    model = add_robot_model(builder, model_path=name)
    discovery = discover_pairs(model.description)
    assert discovery.removed
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = model.plant.GetMyContextFromRoot(context)
    sg_context = model.scene_graph.GetMyContextFromRoot(context)
    inspector = model.scene_graph.model_inspector()
    ids = {}
    for body_index in model.plant.GetBodyIndices(model.model_instance):
        body = model.plant.get_body(body_index)
        for g in model.plant.GetCollisionGeometriesForBody(body):
            ids[f"{body.name()}/{inspector.GetName(g).rsplit('::', 1)[-1]}"] = g
    pairs = [tuple(ids[s] for s in n.split("|")) for n in discovery.removed]
    lower, upper = np.array(model.q_lower), np.array(model.q_upper)
    rng = np.random.default_rng(14)
    closest = np.inf
    for _ in range(40 if name == "unitree_g1" else 150):
        q = np.array(model.q_neutral)
        q[6:] = rng.uniform(lower[6:], upper[6:])  # the base chain moves the robot rigidly
        model.plant.SetPositions(plant_context, q)
        query = model.scene_graph.get_query_output_port().Eval(sg_context)
        closest = min(closest, min(query.ComputeSignedDistancePairClosestPoints(a, b).distance
                                   for a, b in pairs))
    assert closest > 0.05


def test_retarget_shared_clip_onto_h1(tmp_path, shared_motions):
    _shared_robot(H1)
    out = tmp_path / "h1.npz"
    assert main(["retarget", str(shared_motions / "cmu/02_05_punch_strike.bvh"),
                 "--robot", "unitree_h1", "--start", "2", "--end", "3", "--out", str(out),
                 "--no-progress"]) == 0
    with np.load(out, allow_pickle=False) as run:
        _, robot = load_robot_model(model_path="unitree_h1")
        assert tuple(run["joint_names"]) == robot.joint_names
        assert list(run["pair_names"]) == [p.name for p in robot.collision_pairs]
        assert run["pair_distance"].min() > 0
        assert np.all(np.isfinite(run["q"]))


def test_virtual_joint_limits_replace_the_model_limits(tmp_path, capsys):
    path = _tiny(tmp_path, more="joint_limits: {shoulder: {lower: -0.5, upper: 1.25}}\n")
    _, robot = load_robot_model(model_path=path)
    k = robot.position_index("shoulder")
    assert (robot.q_lower[k], robot.q_upper[k]) == (-0.5, 1.25)
    path.write_text(path.read_text().replace("{torso_z: 1.0}", "{torso_z: 1.0, shoulder: 2}"))
    err = _cli_error(capsys, path)
    assert "[nominal_pose.shoulder]" in err and "outside the joint's limits" in err, err


def test_simplified_hull_is_an_outer_approximation_within_tolerance():
    """A fine sphere's hull (2,562 vertices) becomes a polytope of far fewer vertices that
    contains it and sticks out of it by at most the tolerance."""
    trimesh = pytest.importorskip("trimesh")
    from cclik_drake.mesh_conversion import simplified_hull

    radius, tolerance = 0.1, 0.001
    hull = trimesh.creation.icosphere(subdivisions=4, radius=radius).convex_hull
    approximation = simplified_hull(hull, tolerance)
    assert len(approximation.vertices) < len(hull.vertices) / 2
    normals = approximation.face_normals
    offsets = np.einsum("ij,ij->i", normals, approximation.triangles[:, 0])
    assert np.max(hull.vertices @ normals.T - offsets) < 1e-9  # contains the hull
    # The hull's faces are within 0.3 mm of the sphere at this resolution.
    excess = np.linalg.norm(approximation.vertices, axis=1) - radius
    assert excess.max() <= tolerance + 1e-9
    assert excess.min() > -5e-4
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    assert simplified_hull(box, tolerance) is box  # already as few vertices as it gets


def test_g1_collision_meshes_are_simplified_hulls(tmp_path, monkeypatch):
    _shared_robot(G1)
    trimesh = pytest.importorskip("trimesh")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    _, robot = load_robot_model(model_path="unitree_g1")
    objs = list((tmp_path / "cache" / "cclik_drake" / "meshes").glob("*-hull-1000um.obj"))
    assert len(objs) >= 20
    assert max(len(trimesh.load_mesh(p).vertices) for p in objs) < 600  # exact: up to 5,583
    assert len(robot.collision_pairs) == 232


@pytest.mark.parametrize("robot", ["unitree_h1", "unitree_g1"])
def test_shipped_unitree_bases_travel_unbounded(robot):
    _shared_robot(H1 if robot == "unitree_h1" else G1)
    _, model = load_robot_model(model_path=robot)
    for name in ("torso_x", "torso_y", "torso_yaw"):
        k = model.position_index(name)
        assert (model.q_lower[k], model.q_upper[k]) == (-np.inf, np.inf)
    k = model.position_index("torso_z")
    assert np.isfinite([model.q_lower[k], model.q_upper[k]]).all()


def test_bench_references_and_bare_loop_use_the_scenario_robot(shared_motions):
    """A bench run with --robot scales the clip to that robot (not the bundled model),
    and Drake's bare loop steps that robot."""
    _shared_robot(H1)
    from cclik_drake.bench.jobs import _reference, _scenario
    from cclik_drake.drake_bare_loop import run_bare_diffik_scenario
    from cclik_drake.runner import make_scenario_reference

    job = {"clip_path": str(shared_motions / "cmu/02_05_punch_strike.bvh"),
           "method": "drake_diffik", "tasks": 8, "duration": 0.1,
           "settings": ["robot=unitree_h1"]}
    scenario = _scenario(job)
    _, h1 = load_robot_model(model_path="unitree_h1")
    expected = make_scenario_reference(scenario, h1)
    reference = _reference(scenario)
    t = expected.start_time + 0.5
    np.testing.assert_array_equal(reference.position.value(t), expected.position.value(t))
    result = run_bare_diffik_scenario(scenario, reference=reference)
    assert result.q.shape == (21, len(h1.joint_names))


TINY_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="tiny">
  <link name="base">
    <inertial><mass>5</mass><inertia><ixx>0.1</ixx><iyy>0.1</iyy><izz>0.1</izz></inertia>
    </inertial>
    <collision name="body"><geometry><box><size>0.2 0.2 0.4</size></box></geometry>
    </collision>
  </link>
  <link name="arm"><pose>0 0.25 0.15 0 0 0</pose>
    <inertial><mass>1</mass><inertia><ixx>0.01</ixx><iyy>0.01</iyy><izz>0.01</izz>
    </inertia></inertial>
    <collision name="ball"><pose>0 0 -0.3 0 0 0</pose>
      <geometry><sphere><radius>0.05</radius></sphere></geometry></collision>
  </link>
  <joint name="shoulder" type="revolute"><parent>base</parent><child>arm</child>
    <axis><xyz>1 0 0</xyz><limit><lower>-3</lower><upper>3</upper><effort>10</effort>
    <velocity>5</velocity></limit></axis></joint>
  <link name="m"><pose>0 -0.6 0.2 0 0 0</pose>
    <collision name="cube"><geometry><mesh><uri>meshes/cube.STL</uri></mesh></geometry>
    </collision>
  </link>
  <joint name="mw" type="fixed"><parent>base</parent><child>m</child></joint>
</model></sdf>
"""


def test_stl_collision_mesh_of_an_sdformat_model_is_converted(tmp_path, monkeypatch):
    """An SDFormat model's STL collision mesh (relative <uri>) loads through the cache,
    and its distance to a sphere matches the point-box distance worked out by hand."""
    trimesh = pytest.importorskip("trimesh")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    user = tmp_path / "user"
    (user / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(user / "meshes" / "cube.STL")
    (user / "tiny.sdf").write_text(TINY_SDF)
    description = user / "tiny.yaml"
    description.write_text(TINY_DESCRIPTION.format(more="", nominal="{torso_z: 1.0}", base="")
                           .replace("model: tiny.urdf", "model: tiny.sdf"))
    before = sorted(p.name for p in user.rglob("*"))
    _, robot = load_robot_model(model_path=description)
    assert sorted(p.name for p in user.rglob("*")) == before  # nothing written there
    assert len(list((tmp_path / "cache" / "cclik_drake" / "meshes").glob("*.obj"))) == 1
    discovery = discover_pairs(robot.description)
    name = next(n for n in discovery.nominal_distance if n.startswith("arm/") and "|m/" in n)
    centre, box = np.array([0, 0.25, 0.85]), np.array([0, -0.6, 1.2])
    gap = np.maximum(np.abs(centre - box) - 0.05, 0.0)
    assert discovery.nominal_distance[name] == pytest.approx(np.linalg.norm(gap) - 0.05,
                                                             abs=1e-6)
    # The SDFormat parser's own actuator (the joint's effort limit) gets the description's
    # servo gains, as the model has none.
    plant = robot.plant
    actuator = next(plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices()
                    if plant.get_joint_actuator(i).joint().name() == "shoulder")
    assert actuator.has_controller() and actuator.get_controller_gains().p == 100.0

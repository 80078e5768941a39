"""The monitors' pair distances in closed form (core/_kernels.cpp: segment_box_distance,
segment_ellipsoid_distance, PairQueries.exact / distances_at; RobotKinematics.
exact_distances) against hand cases, dense sampling of the shapes and Drake's query."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box, Ellipsoid
from pydrake.systems.framework import DiagramBuilder

from cclik_drake.core import kernels
from cclik_drake.model import load_robot_model
from cclik_drake.systems.kinematics_monitor import KinematicsMonitor
from cclik_drake.systems.robot_kinematics import RobotKinematics, closed_form_shape

pytestmark = pytest.mark.skipif(not kernels.available,
                                reason="the compiled kernels are off or missing")

_T = np.linspace(0.0, 1.0, 2001)


def _sphere_directions(count: int, seed: int) -> np.ndarray:
    u = np.random.default_rng(seed).normal(size=(count, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _segment_box_sampled(p0, p1, half):
    P = p0 + _T[:, None] * (p1 - p0)
    return np.linalg.norm(np.maximum(np.abs(P) - half, 0.0), axis=1).min()


def test_segment_box_distance_equals_hand_cases_and_dense_sampling():
    distance = kernels.native.segment_box_distance
    half = np.array([0.1, 0.2, 0.3])
    x, y, z = np.eye(3)
    assert distance(0.5 * x, 0.5 * x, half) == pytest.approx(0.4)  # a point off a face
    assert distance(0.4 * x + 0.5 * y, 0.4 * x + 0.5 * y, half) == pytest.approx(0.3 * np.sqrt(2.0))
    assert distance(-0.4 * y + 0.5 * x, 0.4 * y + 0.5 * x, half) == pytest.approx(0.4)
    assert distance(-x, x, half) == 0.0  # through the box
    assert distance(0.05 * x, 0.05 * x, half) == 0.0  # inside
    # A segment past a corner: its closest point is inside the segment, not an end.
    corner = half + 0.1 * np.array([1.0, 1.0, 0.0])
    p0, p1 = corner - np.array([0.0, 0.0, 1.0]), corner + np.array([0.0, 0.0, 1.0])
    assert distance(p0, p1, half) == pytest.approx(0.1 * np.sqrt(2.0))
    rng = np.random.default_rng(3)
    for trial in range(200):
        p0, p1 = rng.normal(scale=0.4, size=(2, 3))
        if trial % 7 == 0:
            p1 = p0.copy()
        d = distance(p0, p1, half)
        sampled = _segment_box_sampled(p0, p1, half)
        assert d <= sampled + 1e-12
        assert d >= sampled - 1e-3 * np.linalg.norm(p1 - p0) - 1e-12


def test_segment_ellipsoid_distance_equals_hand_cases_and_dense_sampling():
    distance = kernels.native.segment_ellipsoid_distance
    radii = np.array([0.11, 0.1, 0.05])
    x, y, z = np.eye(3)
    assert distance(0.3 * x, 0.3 * x, radii) == pytest.approx(0.19, abs=1e-14)  # on an axis
    assert distance(0.3 * z, 0.3 * z, radii) == pytest.approx(0.25, abs=1e-14)
    assert distance(0.2 * z - x, 0.2 * z + x, radii) == pytest.approx(0.15, abs=1e-12)
    assert distance(-x, x, radii) == -1.0  # through it
    assert distance(0.01 * y, 0.01 * y, radii) == -1.0  # inside
    surface = _sphere_directions(100_000, 4) * radii
    rng = np.random.default_rng(6)
    for trial in range(30):
        p0, p1 = rng.normal(scale=0.25, size=(2, 3))
        if trial % 5 == 0:
            p1 = p0.copy()
        d = distance(p0, p1, radii)
        P = p0 + np.linspace(0.0, 1.0, 51)[:, None] * (p1 - p0)
        inside = ((P / radii) ** 2).sum(axis=1) <= 1.0
        if inside.any():
            assert d == -1.0
            continue
        sampled = min(np.linalg.norm(surface - p, axis=1).min() for p in P)
        assert d <= sampled + 1e-12
        assert d >= sampled - 0.02 * np.linalg.norm(p1 - p0) - 2e-3


def _asimo():
    diagram, robot = load_robot_model()
    kin = RobotKinematics(diagram, robot, ["left_wrist"])
    context = diagram.CreateDefaultContext()
    inspector = robot.scene_graph.model_inspector()
    kinds = [sorted((closed_form_shape(inspector.GetShape(p.geometry_id_a))[0],
                     closed_form_shape(inspector.GetShape(p.geometry_id_b))[0]))
             for p in robot.collision_pairs]
    lower = np.where(np.isfinite(robot.q_lower), robot.q_lower, -1.0)
    upper = np.where(np.isfinite(robot.q_upper), robot.q_upper, 1.0)
    return kin, context, kinds, lower, upper


def test_closed_forms_agree_with_drake_and_never_exceed_it():
    """At random poses: the sphere pairs' closed forms equal Drake's to rounding (Drake
    uses closed forms there too); those of capsules, boxes and ellipsoids are never above
    Drake's GJK results, which overstate a distance by up to about a millimetre near
    contact (checked against sampling below). Pairs the closed forms leave (a shape into
    a box or ellipsoid) read Drake's number exactly."""
    kin, context, kinds, lower, upper = _asimo()
    inspector = kin.robot.scene_graph.model_inspector()
    # Drake's own closed forms: a sphere with a sphere, capsule or box.
    sphere = []
    for pair in kin.robot.collision_pairs:
        names = sorted(type(inspector.GetShape(g)).__name__
                       for g in (pair.geometry_id_a, pair.geometry_id_b))
        sphere.append("Sphere" in names and set(names) <= {"Sphere", "Capsule", "Box"})
    rng = np.random.default_rng(12)
    fell_back = near = 0
    for _ in range(300):
        q = rng.uniform(lower, upper)
        kin.set_positions(context, q)
        drake = kin.all_distances(context)
        ours = kin.exact_distances(q, lambda: context)
        closed = kin._monitor_queries.exact_distances(kernels.native.body_poses(q, *kin._tree))
        by_drake = np.isnan(closed)
        np.testing.assert_array_equal(ours[by_drake], drake[by_drake])
        np.testing.assert_allclose(ours[~by_drake], closed[~by_drake], rtol=0, atol=1e-12)
        assert np.all(ours[~by_drake] <= drake[~by_drake] + 1e-12)
        np.testing.assert_allclose(ours[~by_drake], drake[~by_drake], rtol=0, atol=0.06)
        exact_drake = np.array(sphere) & ~by_drake
        np.testing.assert_allclose(ours[exact_drake], drake[exact_drake], rtol=0, atol=1e-12)
        fell_back += int(by_drake.sum())
        near += int(((ours < 0.05) & ~by_drake).sum())
    ellipsoid_pairs = sum(1 for k in kinds if k[1] == 3 and k[0] == 1)
    assert ellipsoid_pairs > 0 and any(k == [1, 2] for k in kinds)
    assert fell_back > 0  # poses where a shape goes into a box or ellipsoid
    assert near > 50


def test_closed_forms_equal_sampling_where_drake_is_off():
    """Where Drake's number and the closed form differ most near contact, sampling the
    shapes finds the closed form (Drake's GJK result is the one that is off)."""
    kin, context, kinds, lower, upper = _asimo()
    inspector = kin.robot.scene_graph.model_inspector()
    rng = np.random.default_rng(13)
    worst = []
    for _ in range(400):
        q = rng.uniform(lower, upper)
        kin.set_positions(context, q)
        drake, ours = kin.all_distances(context), kin.exact_distances(q, lambda: context)
        for j in np.flatnonzero((ours < 0.05) & (drake - ours > 2e-5)):
            worst.append((drake[j] - ours[j], j, q))
    if not worst:
        pytest.skip("Drake's distances equal the closed forms at every pose here")
    worst.sort(key=lambda item: -item[0])
    surface = _sphere_directions(400_000, 7)
    for gap, j, q in worst[:4]:
        kin.set_positions(context, q)
        query = kin.query_object(context)
        pair = kin.robot.collision_pairs[j]
        ids = [pair.geometry_id_a, pair.geometry_id_b]
        shapes = [inspector.GetShape(g) for g in ids]
        k = 0 if isinstance(shapes[1], Box | Ellipsoid) or not isinstance(
            shapes[0], Box | Ellipsoid) else 1
        swept, other = ids[k], ids[1 - k]
        X_WS, X_WO = query.GetPoseInWorld(swept), query.GetPoseInWorld(other)
        shape = inspector.GetShape(swept)
        half = shape.length() / 2.0 if hasattr(shape, "length") else 0.0
        ends = [X_WO.inverse().multiply(X_WS.multiply(np.array([0.0, 0.0, s * half])))
                for s in (-1.0, 1.0)]
        P = ends[0] + _T[:, None] * (ends[1] - ends[0])
        target = inspector.GetShape(other)
        if isinstance(target, Box):
            b = np.array([target.width(), target.depth(), target.height()]) / 2.0
            sampled = np.linalg.norm(np.maximum(np.abs(P) - b, 0.0), axis=1).min()
        elif isinstance(target, Ellipsoid):
            points = surface * [target.a(), target.b(), target.c()]
            sampled = min(np.linalg.norm(points - p, axis=1).min() for p in P[::20])
        else:  # capsule-capsule
            shape_o = target
            h = shape_o.length() / 2.0
            Q = np.array([0.0, 0.0, -h]) + _T[:, None] * np.array([0.0, 0.0, 2 * h])
            sampled = np.linalg.norm(P[::4, None] - Q[None, ::4], axis=2).min()
            sampled -= shape_o.radius()
        sampled -= shape.radius()
        ours = kin.exact_distances(q, lambda: context)[j]
        assert ours <= sampled + 1e-9
        assert sampled - ours < 0.25 * gap, (gap, sampled - ours)


def test_monitor_reports_the_closed_forms_through_its_port():
    """KinematicsMonitor's pair_distance in a built diagram is exact_distances at its
    input, and asks its robot context only for the pairs that need Drake."""
    diagram_robot, robot = load_robot_model()
    builder = DiagramBuilder()
    monitor = builder.AddSystem(KinematicsMonitor(robot_diagram=diagram_robot, robot=robot,
                                                  task_names=["left_wrist", "neck"]))
    builder.ExportInput(monitor.get_input_port(), "q")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    kin = RobotKinematics(diagram_robot, robot, ["left_wrist"])
    scratch = diagram_robot.CreateDefaultContext()
    rng = np.random.default_rng(14)
    lower = np.where(np.isfinite(robot.q_lower), robot.q_lower, -1.0)
    upper = np.where(np.isfinite(robot.q_upper), robot.q_upper, 1.0)
    for _ in range(20):
        q = rng.uniform(lower, upper)
        diagram.get_input_port(0).FixValue(context, q)
        monitor_context = monitor.GetMyContextFromRoot(context)
        reported = monitor.GetOutputPort("pair_distance").Eval(monitor_context)
        kin.set_positions(scratch, q)
        np.testing.assert_allclose(reported, kin.exact_distances(q, lambda: scratch),
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(reported, kin.all_distances(scratch), rtol=0, atol=0.06)
        closest = monitor.GetOutputPort("closest_pair").Eval(monitor_context)
        assert closest[0] == reported.min()
        # Its witness points, on the model's A then B side, are that far apart (to
        # Drake's GJK error; not the origin when Drake's number is above the closed form).
        gap = np.linalg.norm(closest[1:4] - closest[4:7])
        assert gap == pytest.approx(abs(closest[0]), abs=3e-3)
        assert np.linalg.norm(closest[1:4]) > 0.05
        pairs = kin.pair_distances(scratch, jacobian_distance=np.inf, max_distance=np.inf,
                                   jacobians=False)
        row = int(np.flatnonzero(pairs.active == int(np.argmin(reported)))[0])
        np.testing.assert_allclose(closest[1:], np.concatenate(
            [pairs.p_WCa[row], pairs.p_WCb[row]]), rtol=0, atol=1e-12)


def test_meshes_fall_back_to_drake():
    """A robot of meshes (Unitree G1) has no closed forms: exact_distances is Drake's."""
    from cclik_drake.paths import robots_dir
    from cclik_drake.systems.constrained_clik import make_constrained_clik

    if not robots_dir().is_dir():
        pytest.skip(f"shared robots not found at {robots_dir()} (set CCLIK_ROBOTS_DIR)")
    kin = make_constrained_clik(model_path="unitree_g1").kinematics
    context = kin.robot_diagram.CreateDefaultContext()
    rng = np.random.default_rng(15)
    lower = np.where(np.isfinite(kin.robot.q_lower), kin.robot.q_lower, -1.0)
    upper = np.where(np.isfinite(kin.robot.q_upper), kin.robot.q_upper, 1.0)
    for _ in range(3):
        q = rng.uniform(lower, upper)
        kin.set_positions(context, q)
        ours = kin.exact_distances(q, lambda: context)
        drake = kin.all_distances(context)
        mesh = np.isnan(kin._monitor_queries.exact_distances(
            kernels.native.body_poses(q, *kin._tree)))
        assert mesh.sum() > 0.5 * mesh.size
        np.testing.assert_array_equal(ours[mesh], drake[mesh])


def test_a_run_records_what_its_monitors_output():
    """run_scenario records x and pair_distance (and their measured twins) as the
    monitors' ports give them at the logged positions."""
    from cclik_drake.runner import run_scenario
    from cclik_drake.scenario import Scenario

    scenario = Scenario()
    scenario.duration = 0.5
    scenario.servo.enabled = True
    run = run_scenario(scenario)
    record = run.record
    for monitor, q, x, d in (
            (run.handles.commanded_monitor, record.q, record.x, record.pair_distance),
            (run.handles.measured_monitor, record.q_measured, record.x_measured,
             record.pair_distance_measured)):
        context = monitor.CreateDefaultContext()
        size = monitor.get_input_port().size()
        for k in (0, len(q) // 2, len(q) - 1):
            monitor.get_input_port().FixValue(context, np.concatenate(
                [q[k], np.zeros(size - len(q[k]))]))
            np.testing.assert_array_equal(
                monitor.GetOutputPort("task_position").Eval(context), x[k].reshape(-1))
            np.testing.assert_array_equal(
                monitor.GetOutputPort("pair_distance").Eval(context), d[k])

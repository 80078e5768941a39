"""Drake kinematics/distance glue vs independent computation (finite differences, eq 13)."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.model import TASK_SETS, load_robot_model
from cclik_drake.systems.robot_kinematics import RobotKinematics

# Collision geometries of the model that are spheres.
_SPHERE_GEOMETRIES = {"hand"}


@pytest.fixture(scope="module")
def kin():
    diagram, robot = load_robot_model()
    return RobotKinematics(diagram, robot, TASK_SETS[8])


def _random_q(kin, rng):
    robot = kin.robot
    lo = np.where(np.isfinite(robot.q_lower), robot.q_lower, -np.pi)
    hi = np.where(np.isfinite(robot.q_upper), robot.q_upper, np.pi)
    q = robot.q_neutral + 0.3 * rng.uniform(-1, 1, lo.size) * (hi - lo) / 2
    return np.clip(q, lo, hi)


def test_task_jacobian_matches_finite_differences(kin):
    rng = np.random.default_rng(3)
    context = kin.robot_diagram.CreateDefaultContext()
    for _ in range(3):
        q = _random_q(kin, rng)
        kin.set_positions(context, q)
        J = kin.task_kinematics(context).J
        h = 1e-6
        J_fd = np.empty_like(J)
        for i in range(q.size):
            dq = np.zeros_like(q)
            dq[i] = h
            kin.set_positions(context, q + dq)
            plus = kin.task_positions(context).reshape(-1)
            kin.set_positions(context, q - dq)
            minus = kin.task_positions(context).reshape(-1)
            J_fd[:, i] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_pair_distances_cover_every_checked_pair(kin):
    context = kin.robot_diagram.CreateDefaultContext()
    pairs = kin.pair_distances(context, jacobian_distance=np.inf)
    assert pairs.distance.shape == (len(kin.robot.collision_pairs),)
    assert np.all(np.isfinite(pairs.distance))
    assert pairs.active.size == pairs.distance.size
    # Witness points are separated by exactly the distance along Drake's normal.
    gap = np.einsum("ki,ki->k", pairs.p_WCa - pairs.p_WCb, pairs.nhat_BA_W)
    np.testing.assert_allclose(gap, pairs.distance[pairs.active], atol=1e-6)


def test_distance_gradient_normal_form_equals_eq13_and_finite_differences(kin):
    """∂d/∂q from Drake's normal equals eq 13's (p_a − p_b)/d form and FD of d(q)."""
    rng = np.random.default_rng(7)
    context = kin.robot_diagram.CreateDefaultContext()
    checked = exact = 0
    for _ in range(6):
        q = _random_q(kin, rng)
        kin.set_positions(context, q)
        pairs = kin.pair_distances(context, jacobian_distance=0.25)
        for row, index in enumerate(pairs.active):
            d = pairs.distance[index]
            if d < 0.01:
                continue  # eq 13 is defined for separated pairs
            # Eq 13: (1/d) [J_aᵀ(p_a − p_b) + J_bᵀ(p_b − p_a)]
            diff = pairs.p_WCa[row] - pairs.p_WCb[row]
            eq13 = (pairs.J_a[row].T @ diff - pairs.J_b[row].T @ diff) / d
            np.testing.assert_allclose(pairs.gradient[row], eq13, atol=1e-6)
            # Sphere (hand) pairs have a unique witness point computed in closed form:
            # tight check. Box/capsule/ellipsoid pairs are solved iteratively (FCL's GJK,
            # ~2e-6 m distance noise) and may be near-parallel (non-unique witness set,
            # where d(q) has a kink and FD averages one-sided slopes): a larger step and
            # 5 % of the gradient norm.
            pair = kin.robot.collision_pairs[index]
            iterative = not {pair.geometry_a, pair.geometry_b} & _SPHERE_GEOMETRIES
            h = 1e-3 if iterative else 1e-5
            fd = np.empty(q.size)
            for i in range(q.size):
                dq = np.zeros_like(q)
                dq[i] = h
                kin.set_positions(context, q + dq)
                plus = kin.pair_distances(context, jacobian_distance=-np.inf).distance[index]
                kin.set_positions(context, q - dq)
                minus = kin.pair_distances(context, jacobian_distance=-np.inf).distance[index]
                fd[i] = (plus - minus) / (2 * h)
            kin.set_positions(context, q)
            tolerance = 5e-2 * np.linalg.norm(fd) + 5e-3 if iterative else 1e-6
            np.testing.assert_allclose(pairs.gradient[row], fd, atol=tolerance,
                                       err_msg=pair.name)
            checked += 1
            exact += not iterative
    assert checked >= 3
    assert exact >= 3


def test_witness_jacobians_equal_drakes_point_jacobians(kin):
    """J_a, J_b (from one spatial Jacobian per body) equal Drake's Jacobian of each point."""
    from pydrake.multibody.tree import JacobianWrtVariable

    plant = kin.robot.plant
    inspector = kin.robot.scene_graph.model_inspector()
    world = plant.world_frame()
    rng = np.random.default_rng(11)
    context = kin.robot_diagram.CreateDefaultContext()
    compared = 0
    for _ in range(3):
        kin.set_positions(context, _random_q(kin, rng))
        pairs = kin.pair_distances(context, jacobian_distance=np.inf)
        plant_context = kin.plant_context(context)
        for row, index in enumerate(pairs.active):
            pair = kin.robot.collision_pairs[index]
            for geometry_id, p_WC, J in ((pair.geometry_id_a, pairs.p_WCa[row], pairs.J_a[row]),
                                         (pair.geometry_id_b, pairs.p_WCb[row], pairs.J_b[row])):
                body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
                X_WB = body.body_frame().CalcPoseInWorld(plant_context)
                expected = plant.CalcJacobianTranslationalVelocity(
                    plant_context, JacobianWrtVariable.kV, body.body_frame(),
                    X_WB.inverse() @ p_WC, world, world)
                np.testing.assert_allclose(J, expected, atol=1e-12, err_msg=pair.name)
                compared += 1
    assert compared == 6 * len(kin.robot.collision_pairs)


def test_max_distance_culls_far_pairs_and_keeps_near_ones(kin):
    context = kin.robot_diagram.CreateDefaultContext()
    full = kin.pair_distances(context, jacobian_distance=0.1)
    culled = kin.pair_distances(context, jacobian_distance=0.1, max_distance=0.1)
    near = full.distance < 0.1
    assert 0 < near.sum() < near.size
    np.testing.assert_array_equal(culled.distance[near], full.distance[near])
    assert np.all(np.isinf(culled.distance[~near]))
    np.testing.assert_array_equal(culled.active, full.active)
    np.testing.assert_allclose(culled.gradient, full.gradient, atol=1e-15)


def _drake_path(kin):
    """A copy of the evaluator that uses Drake's per-point/per-body Jacobians."""
    import copy

    other = copy.copy(kin)
    other._axes = None
    return other


def test_joint_axis_jacobians_equal_drakes(kin):
    """The joint-axis fast path (core.joint_axes) equals Drake's Jacobians to rounding."""
    from pydrake.multibody.tree import JacobianWrtVariable

    assert kin.uses_joint_axes
    drake = _drake_path(kin)
    plant = kin.robot.plant
    rng = np.random.default_rng(11)
    context = kin.robot_diagram.CreateDefaultContext()
    for _ in range(20):
        kin.set_positions(context, _random_q(kin, rng))
        tasks, pairs = kin.evaluate(context, jacobian_distance=0.3, max_distance=0.3)
        plant_context = kin.plant_context(context)
        for k, name in enumerate(kin.task_names):
            frame = kin.robot.task_frames[name]
            J = plant.CalcJacobianTranslationalVelocity(
                plant_context, JacobianWrtVariable.kV, frame, np.zeros(3),
                plant.world_frame(), plant.world_frame())
            np.testing.assert_allclose(tasks.J[3 * k:3 * k + 3], J, atol=1e-12)
            np.testing.assert_allclose(tasks.p_W[k],
                                       frame.CalcPoseInWorld(plant_context).translation(),
                                       atol=1e-12)
        reference = drake.pair_distances(context, jacobian_distance=0.3, max_distance=0.3)
        np.testing.assert_array_equal(pairs.active, reference.active)
        for name in ("p_WCa", "p_WCb", "nhat_BA_W", "J_a", "J_b", "gradient"):
            np.testing.assert_allclose(getattr(pairs, name), getattr(reference, name),
                                       atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(pairs.distance, reference.distance)


def test_unculled_query_order_is_fixed(kin):
    """all_distances (Drake's sorted order, read once) equals an id-matched query."""
    drake = _drake_path(kin)
    rng = np.random.default_rng(12)
    context = kin.robot_diagram.CreateDefaultContext()
    for _ in range(20):
        kin.set_positions(context, _random_q(kin, rng))
        by_id = drake.pair_distances(context, jacobian_distance=-np.inf, max_distance=1e9)
        np.testing.assert_array_equal(kin.all_distances(context), by_id.distance)
        assert np.isfinite(by_id.distance).all()


def test_compiled_kernels_equal_the_numpy_path(kin, monkeypatch):
    """core.kernels' forward kinematics equals Drake's body poses, and evaluate() with the
    kernels equals the numpy path (core.joint_axes), pairs, witness points and all."""
    from cclik_drake.core import kernels

    if not kernels.available:
        pytest.skip("the compiled kernels are off (CCLIK_DRAKE_PURE_PYTHON) or missing")
    assert kin._tree is not None
    rng = np.random.default_rng(13)
    context = kin.robot_diagram.CreateDefaultContext()
    checked_pairs = 0
    for _ in range(20):
        q = _random_q(kin, rng)
        kin.set_positions(context, q)
        np.testing.assert_allclose(kernels.native.body_poses(q, *kin._tree),
                                   kin.body_poses(kin.plant_context(context)), atol=1e-13)
        native = kin.evaluate(context, jacobian_distance=0.3, max_distance=0.3)
        native_tasks = kin.task_positions(context)
        monkeypatch.setattr(kernels, "native", None)
        reference = kin.evaluate(context, jacobian_distance=0.3, max_distance=0.3)
        np.testing.assert_allclose(native_tasks, kin.task_positions(context), atol=1e-13)
        monkeypatch.undo()
        for a, b in zip(native[0], reference[0], strict=True):
            np.testing.assert_allclose(a, b, atol=1e-13)
        np.testing.assert_array_equal(native[1].active, reference[1].active)
        np.testing.assert_array_equal(native[1].distance, reference[1].distance)
        for name in ("p_WCa", "p_WCb", "nhat_BA_W", "J_a", "J_b", "gradient"):
            np.testing.assert_allclose(getattr(native[1], name), getattr(reference[1], name),
                                       atol=1e-13, err_msg=name)
        checked_pairs += native[1].active.size
    assert checked_pairs > 20  # the poses do bring pairs within 0.3 m

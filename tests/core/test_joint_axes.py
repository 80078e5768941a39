"""core.joint_axes against Jacobians worked out by hand."""

import numpy as np

from cclik_drake.core.joint_axes import (
    JointAxes,
    joint_axes_in_world,
    local_vectors,
    point_jacobians,
    world_axes,
)


def _planar_arm(theta1: float, theta2: float, slide: float):
    """World -> slider along x (body 1) -> revolute z at the slider (body 2) -> revolute z
    1 m further along body 2's x axis (body 3). Returns the table and body poses."""
    axes = JointAxes(
        slot=np.array([1, 2, 3]), axis_B=np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0, 1.0]]),
        origin_B=np.zeros((3, 3)), prismatic=np.array([True, False, False]),
        support=np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1.0]]))

    def rot(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    R = np.stack([np.eye(3), np.eye(3), rot(theta1), rot(theta1 + theta2)])
    p = np.array([[0, 0, 0], [slide, 0, 0], [slide, 0, 0],
                  [slide + np.cos(theta1), np.sin(theta1), 0]])
    return axes, R, p


def test_planar_arm_tip_jacobian_by_hand():
    t1, t2, x = 0.4, -1.1, 0.3
    axes, R, p = _planar_arm(t1, t2, x)
    # The tip is 0.5 m along body 3's x axis.
    tip = p[3] + R[3] @ np.array([0.5, 0, 0])
    J = point_jacobians(joint_axes_in_world(axes, R, p), tip[None], np.array([3]))[0]
    s1, c1, s12, c12 = np.sin(t1), np.cos(t1), np.sin(t1 + t2), np.cos(t1 + t2)
    expected = np.array([[1.0, -s1 - 0.5 * s12, -0.5 * s12],
                         [0.0, c1 + 0.5 * c12, 0.5 * c12],
                         [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(J, expected, atol=1e-14)


def test_unsupported_joints_give_zero_columns_and_homogeneous_path_agrees():
    axes, R, p = _planar_arm(0.2, 0.7, -0.5)
    point = np.array([[0.1, 0.2, 0.3]])
    J = point_jacobians(joint_axes_in_world(axes, R, p), point, np.array([2]))[0]
    np.testing.assert_array_equal(J[:, 2], 0.0)  # joint 3 does not move body 2
    np.testing.assert_allclose(J[:, 0], [1, 0, 0])  # the slider
    local, body = local_vectors(axes)
    X = np.zeros((4, 4, 4))
    X[:, :3, :3], X[:, :3, 3], X[:, 3, 3] = R, p, 1.0
    V = (X[body] @ local[:, :, None])[:, :3, 0]
    J_h = point_jacobians(world_axes(axes, V[:3], V[3:]), point, np.array([2]))[0]
    np.testing.assert_allclose(J_h, J, atol=1e-15)


def test_against_finite_differences_of_forward_kinematics():
    rng = np.random.default_rng(0)
    for _ in range(5):
        t1, t2, x = rng.uniform(-2, 2, 3)
        axes, R, p = _planar_arm(t1, t2, x)
        tip_local = np.array([0.5, 0.2, 0])
        J = point_jacobians(joint_axes_in_world(axes, R, p), (p[3] + R[3] @ tip_local)[None],
                            np.array([3]))[0]
        h = 1e-7
        for j, dq in enumerate(np.eye(3) * h):
            plus = _planar_arm(t1 + dq[1], t2 + dq[2], x + dq[0])
            minus = _planar_arm(t1 - dq[1], t2 - dq[2], x - dq[0])
            fd = ((plus[2][3] + plus[1][3] @ tip_local)
                  - (minus[2][3] + minus[1][3] @ tip_local)) / (2 * h)
            np.testing.assert_allclose(J[:, j], fd, atol=1e-7)

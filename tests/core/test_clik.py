"""Tests of cclik_drake.core.clik (eq 7 and its task errors)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cclik_drake.core.clik import (
    clik_joint_velocity,
    expand_gains,
    limit_joint_velocity,
    orientation_error,
    position_error,
    stack_task_command,
)
from cclik_drake.exceptions import ConfigError

L1, L2 = 0.5, 0.4  # link lengths of the planar test arm [m]


def planar_fk(q):
    """Tip position (2,) and Jacobian (2, 2) of a planar 2-link arm."""
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    p = np.array([L1 * c1 + L2 * c12, L1 * s1 + L2 * s12])
    J = np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])
    return p, J


def test_position_error_stacks_descriptors():
    p_ref = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    p = np.array([[0.5, 2.0, 3.0], [0.0, 1.0, 1.0]])
    np.testing.assert_array_equal(position_error(p_ref, p), [0.5, 0, 0, 0, -1, 0])
    with pytest.raises(ConfigError, match="equal shape"):
        position_error(p_ref, p[:1])


@pytest.mark.parametrize("theta", [0.0, 1e-9, 1e-4, 0.7, 2.0, 3.1, np.pi - 1e-6])
def test_orientation_error_is_the_rotation_vector_of_r_ref_r_transpose(theta):
    rng = np.random.default_rng(0)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = Rotation.random(random_state=1).as_matrix()
    R_ref = Rotation.from_rotvec(theta * axis).as_matrix() @ R
    e_o = orientation_error(R_ref, R)
    np.testing.assert_allclose(e_o, theta * axis, atol=1e-9)
    expected = Rotation.from_matrix(R_ref @ R.T).as_rotvec()
    np.testing.assert_allclose(e_o, expected, atol=1e-9)


def test_orientation_feedback_converges():
    """Integrating omega = K e_o rotates R onto R_ref; |e_o| strictly decreases."""
    R = np.eye(3)
    R_ref = Rotation.from_rotvec([0.3, -2.5, 1.0]).as_matrix()
    norms = []
    for _ in range(200):
        e_o = orientation_error(R_ref, R)
        norms.append(np.linalg.norm(e_o))
        if norms[-1] < 1e-9:
            break
        R = Rotation.from_rotvec(0.2 * e_o).as_matrix() @ R
    assert all(a > b for a, b in zip(norms[:-1], norms[1:], strict=True))
    assert norms[-1] < 1e-9


def test_expand_gains_and_task_command():
    np.testing.assert_array_equal(expand_gains([1.0, 2.0], 3), [1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(expand_gains([1.0, 2.0], [6, 3]), [1] * 6 + [2] * 3)
    with pytest.raises(ConfigError, match="3 or 6"):
        expand_gains([1.0], 4)
    with pytest.raises(ConfigError, match=">= 0"):
        expand_gains([-1.0], 3)
    v = stack_task_command([1.0, 2.0], [0.1, -0.2], [10.0, 5.0])
    np.testing.assert_allclose(v, [2.0, 1.0])
    with pytest.raises(ConfigError, match="equal shape"):
        stack_task_command([1.0, 2.0], [0.1], [10.0, 5.0])


def test_clik_converges_on_a_planar_two_link_arm():
    """Eq 7 with a fixed target: the task error strictly decreases below 1e-6 m."""
    q = np.array([0.3, 0.8])
    p_ref, _ = planar_fk(np.array([1.2, -0.9]))
    dt, gain = 0.01, 20.0
    errors = []
    for _ in range(500):
        p, J = planar_fk(q)
        e = p_ref - p
        errors.append(np.linalg.norm(e))
        if errors[-1] < 1e-6:
            break
        q = q + dt * clik_joint_velocity(J, np.zeros(2), e, np.full(2, gain), None, 0.05)
    assert all(a > b for a, b in zip(errors[:-1], errors[1:], strict=True))
    assert errors[-1] < 1e-6


def test_limit_joint_velocity_scales_uniformly():
    qdot = np.array([2.0, -0.5, 0.1])
    qdot_max = np.array([1.0, 1.0, np.inf])
    scaled, scale = limit_joint_velocity(qdot, qdot_max)
    assert scale == pytest.approx(0.5)
    np.testing.assert_allclose(scaled, 0.5 * qdot)
    assert np.all(np.abs(scaled) <= qdot_max + 1e-15)
    unchanged, scale = limit_joint_velocity(0.1 * qdot, qdot_max)
    assert scale == 1.0
    np.testing.assert_array_equal(unchanged, 0.1 * qdot)
    zeros, scale = limit_joint_velocity(np.array([np.nan, 1.0, 0.0]), qdot_max)
    assert scale == 0.0
    np.testing.assert_array_equal(zeros, 0.0)
    with pytest.raises(ConfigError, match="qdot_max"):
        limit_joint_velocity(qdot, np.array([1.0, 0.0, 1.0]))

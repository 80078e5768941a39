"""Tests of cclik_drake.core.joint_limit_weighting (eqs 9-10)."""

import numpy as np
import pytest

from cclik_drake.core.joint_limit_weighting import (
    joint_limit_gradient,
    joint_limit_potential,
    joint_limit_weights,
)
from cclik_drake.exceptions import ConfigError


def _H(q, q_min, q_max):
    """Chan & Dubey's criterion, written independently of the implementation."""
    return np.sum((q_max - q_min) ** 2 / (4.0 * (q_max - q) * (q - q_min)))


def test_gradient_matches_central_finite_differences():
    rng = np.random.default_rng(0)
    n = 7
    q_min = rng.uniform(-2.0, -0.5, n)
    q_max = rng.uniform(0.5, 2.0, n)
    for _ in range(10):
        q = q_min + (q_max - q_min) * rng.uniform(0.05, 0.95, n)
        grad = joint_limit_gradient(q, q_min, q_max)
        h = 1e-6
        fd = np.array(
            [
                (_H(q + h * e, q_min, q_max) - _H(q - h * e, q_min, q_max)) / (2 * h)
                for e in np.eye(n)
            ]
        )
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6)
        assert joint_limit_potential(q, q_min, q_max) == pytest.approx(_H(q, q_min, q_max))


def test_gradient_special_cases_are_finite():
    q_min = np.array([-1.0, -1.0, -1.0, -1.0, -np.inf, -1.0])
    q_max = np.array([1.0, 1.0, 1.0, 1.0, np.inf, np.inf])
    q = np.array([0.0, 1.0, -1.5, 1.0 - 1e-300, 123.0, 0.9])
    grad = joint_limit_gradient(q, q_min, q_max)
    assert np.all(np.isfinite(grad))
    assert grad[0] == 0.0  # mid-range
    assert grad[1] > 1e11  # at the upper limit: large, positive
    assert grad[2] < -1e11  # beyond the lower limit: large, negative
    assert grad[3] == pytest.approx(grad[1])  # a hair inside: as at the limit
    assert grad[4] == 0.0  # continuous joint
    assert grad[5] == 0.0  # one infinite limit
    assert np.all(np.isfinite(joint_limit_gradient([np.inf, -np.inf], [-1.0, -1.0], [1, 1])))


def test_gradient_is_strictly_monotone_through_and_beyond_the_limits():
    """No plateau: the Delta rule of eq 10 keeps telling 'toward' from 'away'."""
    q_min, q_max = np.array([-1.0]), np.array([2.0])
    for qs in (np.linspace(1.5, 2.5, 2001), np.linspace(1.999998, 2.000002, 401)):
        grads = np.array([joint_limit_gradient([x], q_min, q_max)[0] for x in qs])
        assert np.all(np.diff(grads) > 0.0)
    grads_low = np.array(
        [joint_limit_gradient([x], q_min, q_max)[0] for x in np.linspace(-0.5, -1.5, 2001)]
    )
    assert np.all(np.diff(grads_low) < 0.0)
    # A joint beyond its limit that moves back in is free (w = 1), not frozen.
    prev = np.abs(joint_limit_gradient([2.2], q_min, q_max))
    assert joint_limit_weights(joint_limit_gradient([2.1], q_min, q_max), prev)[0] == 1.0
    assert joint_limit_weights(joint_limit_gradient([2.3], q_min, q_max), prev)[0] > 1e11


def test_weights_are_at_least_one_and_grow_toward_a_limit():
    q_min, q_max = np.array([-1.0]), np.array([2.0])
    qs = np.linspace(0.5, 1.999, 50)  # from mid-range toward the upper limit
    weights = [joint_limit_weights(joint_limit_gradient([q], q_min, q_max), None)[0] for q in qs]
    assert min(weights) >= 1.0
    assert all(a < b for a, b in zip(weights[:-1], weights[1:], strict=True))
    qs_low = np.linspace(0.5, -0.999, 50)  # toward the lower limit
    weights_low = [
        joint_limit_weights(joint_limit_gradient([q], q_min, q_max), None)[0] for q in qs_low
    ]
    assert all(a < b for a, b in zip(weights_low[:-1], weights_low[1:], strict=True))


def test_delta_rule_of_eq_10():
    q_min, q_max = -np.ones(3), np.ones(3)
    q_prev = np.array([0.5, 0.5, 0.5])
    q_now = np.array([0.6, 0.4, 0.5])  # toward, away, still
    prev_abs = np.abs(joint_limit_gradient(q_prev, q_min, q_max))
    grad = joint_limit_gradient(q_now, q_min, q_max)
    w = joint_limit_weights(grad, prev_abs)
    assert w[0] == pytest.approx(1.0 + abs(grad[0]))  # moving toward: weighted
    assert w[1] == 1.0  # moving away: free
    assert w[2] == pytest.approx(1.0 + abs(grad[2]))  # Delta = 0 counts as toward
    np.testing.assert_allclose(joint_limit_weights(grad, None), 1.0 + np.abs(grad))
    with pytest.raises(ConfigError, match="previous"):
        joint_limit_weights(grad, prev_abs[:2])


def test_rejects_inverted_limits():
    with pytest.raises(ConfigError, match="q_min < q_max"):
        joint_limit_gradient([0.0], [1.0], [-1.0])
    with pytest.raises(ConfigError, match="shape"):
        joint_limit_gradient([0.0, 0.0], [-1.0], [1.0])


def test_unbounded_joints_get_no_gradient_no_weight_and_no_nan():
    """Eqs 9-10 with unbounded joints (torso_x/y, yaw): H gets 0 from them, so w = 1.

    Mixed finite / unbounded limits: the finite entries match central finite differences
    of H summed over the finite joints only (the hand formula of [14]); the unbounded
    ones are exactly 0, the limit of the two-sided formula as the range grows
    (dH/dq = R^2 (2q - hi - lo) / (4 (hi - q)^2 (q - lo)^2) = 2q L^2 / (L^2 - q^2)^2 for
    +-L limits, about 2q / L^2),
    even far from the origin (a robot that walked 1 km).
    """
    q_min = np.array([-1.0, -np.inf, -0.3, -np.inf, -2.0])
    q_max = np.array([1.5, np.inf, 0.3, np.inf, 0.5])
    finite = np.isfinite(q_min)
    q = np.array([0.7, 1000.0, -0.1, -1e12, -1.2])
    grad = joint_limit_gradient(q, q_min, q_max)
    assert np.all(np.isfinite(grad))
    assert grad[1] == 0.0 and grad[3] == 0.0
    h = 1e-6
    for i in np.flatnonzero(finite):
        e = np.zeros(5)
        e[i] = h
        fd = (_H((q + e)[finite], q_min[finite], q_max[finite])
              - _H((q - e)[finite], q_min[finite], q_max[finite])) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-6)
    assert joint_limit_potential(q, q_min, q_max) == pytest.approx(
        _H(q[finite], q_min[finite], q_max[finite]))
    # Hand computation for +-L limits: the gradient tends to the 0 used for inf.
    for L in (1e2, 1e4, 1e6):
        g = joint_limit_gradient([3.0], [-L], [L])[0]
        assert g == pytest.approx(2 * 3.0 * L**2 / (L**2 - 9.0) ** 2, rel=1e-9)
        assert 0.0 < g < 2.1 * 3.0 / L**2
    # Eq 10: |dH/dq| = 0 never changes, so "moving toward" (>= 0) gives 1 + 0 = 1, with or
    # without history, whatever the previous |gradient| was recorded as.
    for prev in (None, np.abs(grad), np.zeros(5)):
        w = joint_limit_weights(grad, prev)
        assert w[1] == 1.0 and w[3] == 1.0
        assert np.all(np.isfinite(w)) and np.all(w >= 1.0)
    moved = q + np.array([0.05, 2.0, 0.0, 5.0, 0.0])
    w = joint_limit_weights(joint_limit_gradient(moved, q_min, q_max), np.abs(grad))
    assert w[1] == 1.0 and w[3] == 1.0
    assert w[0] > 1.0  # the bounded joint moving toward its upper limit is weighted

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

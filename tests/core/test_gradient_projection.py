"""Tests of cclik_drake.core.gradient_projection (section III baseline)."""

import numpy as np
import pytest

from cclik_drake.core.gradient_projection import gradient_projection_velocity
from cclik_drake.exceptions import ConfigError


def _problem(seed, m=12, n=14):
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(m, n))
    return J, rng.normal(size=m), rng.normal(size=m), np.full(m, 10.0), rng.normal(size=n)


def test_null_space_term_does_not_change_the_task_velocity():
    J, x_dot_ref, e, K, grad = _problem(0)
    qdot = gradient_projection_velocity(J, x_dot_ref, e, K, grad, k=0.5, damping=0.0)
    np.testing.assert_allclose(J @ qdot, x_dot_ref + K * e, atol=1e-9)
    plain = np.linalg.pinv(J) @ (x_dot_ref + K * e)
    assert np.linalg.norm(qdot - plain) > 1e-3  # the null-space term is really there
    # First-order descent of P inside the null space.
    assert grad @ (qdot - plain) < 0.0


def test_zero_gain_is_plain_clik():
    J, x_dot_ref, e, K, grad = _problem(1)
    qdot = gradient_projection_velocity(J, x_dot_ref, e, K, grad, k=0.0, damping=0.0)
    np.testing.assert_allclose(qdot, np.linalg.pinv(J) @ (x_dot_ref + K * e), atol=1e-10)


def test_rejects_bad_parameters():
    J, x_dot_ref, e, K, grad = _problem(2)
    with pytest.raises(ConfigError, match="k"):
        gradient_projection_velocity(J, x_dot_ref, e, K, grad, k=-1.0, damping=0.0)
    with pytest.raises(ConfigError, match="grad_P_total"):
        gradient_projection_velocity(J, x_dot_ref, e, K, grad[:3], k=1.0, damping=0.0)

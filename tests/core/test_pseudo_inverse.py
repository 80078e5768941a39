"""Tests of cclik_drake.core.pseudo_inverse (eq 8)."""

import numpy as np
import pytest

from cclik_drake.core.pseudo_inverse import (
    damping_schedule,
    solve_weighted_damped,
    weighted_damped_pinv,
)
from cclik_drake.exceptions import ConfigError

# Over-constrained (the paper's 8 descriptors x 3 rows on 14 DOF) and under-constrained
# (4 descriptors) task shapes.
SHAPES = [(24, 14), (12, 14)]


def _explicit(J, w, lam):
    """Eq 8 with explicit inverses (independent of the implementation)."""
    W_inv = np.linalg.inv(np.diag(w))
    return W_inv @ J.T @ np.linalg.inv(J @ W_inv @ J.T + lam**2 * np.eye(J.shape[0]))


@pytest.mark.parametrize("shape", SHAPES)
def test_equals_numpy_pinv_at_identity_weight_and_zero_damping(shape):
    rng = np.random.default_rng(0)
    J = rng.normal(size=shape)
    np.testing.assert_allclose(
        weighted_damped_pinv(J, np.ones(shape[1]), 0.0), np.linalg.pinv(J), atol=1e-10
    )
    np.testing.assert_allclose(weighted_damped_pinv(J, None, 0.0), np.linalg.pinv(J), atol=1e-10)


@pytest.mark.parametrize("shape", SHAPES)
def test_equals_explicit_inverse_formula_at_random_weights_and_damping(shape):
    rng = np.random.default_rng(1)
    for _ in range(5):
        J = rng.normal(size=shape)
        w = rng.uniform(1.0, 50.0, shape[1])
        lam = rng.uniform(0.01, 0.5)
        expected = _explicit(J, w, lam)
        np.testing.assert_allclose(weighted_damped_pinv(J, w, lam), expected, rtol=1e-8, atol=1e-11)
        rhs = rng.normal(size=shape[0])
        np.testing.assert_allclose(
            solve_weighted_damped(J, w, lam, rhs), expected @ rhs, rtol=1e-8, atol=1e-11
        )


@pytest.mark.parametrize("shape", SHAPES)
def test_the_two_equivalent_forms_agree(shape):
    rng = np.random.default_rng(2)
    J = rng.normal(size=shape)
    w = rng.uniform(1.0, 10.0, shape[1])
    lam = 0.1
    m_form = _explicit(J, w, lam)
    n_form = np.linalg.inv(J.T @ J + lam**2 * np.diag(w)) @ J.T
    np.testing.assert_allclose(m_form, n_form, rtol=1e-9, atol=1e-12)


def test_task_is_reproduced_as_damping_vanishes_for_under_constrained():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(12, 14))
    w = rng.uniform(1.0, 10.0, 14)
    residuals = [
        np.linalg.norm(J @ weighted_damped_pinv(J, w, lam) - np.eye(12))
        for lam in (1e-1, 1e-2, 1e-3, 1e-4, 0.0)
    ]
    assert all(a > b for a, b in zip(residuals[:-1], residuals[1:], strict=True))
    assert residuals[-2] < 1e-5
    assert residuals[-1] < 1e-10


def test_rank_deficient_undamped_is_finite_and_a_pseudo_inverse():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(12, 3)) @ rng.normal(size=(3, 14))  # rank 3
    w = rng.uniform(1.0, 10.0, 14)
    for weights in (None, w):
        J_star = weighted_damped_pinv(J, weights, 0.0)
        assert np.all(np.isfinite(J_star))
        np.testing.assert_allclose(J @ J_star @ J, J, atol=1e-9)
        qdot = solve_weighted_damped(J, weights, 0.0, rng.normal(size=12))
        assert np.all(np.isfinite(qdot))
    np.testing.assert_allclose(weighted_damped_pinv(J, None, 0.0), np.linalg.pinv(J), atol=1e-9)


def test_huge_weight_freezes_that_joint_and_stays_finite():
    rng = np.random.default_rng(5)
    J = rng.normal(size=(12, 14))
    w = np.ones(14)
    w[3] = 1e10
    qdot = solve_weighted_damped(J, w, 0.05, rng.normal(size=12))
    assert np.all(np.isfinite(qdot))
    assert abs(qdot[3]) < 1e-8 * np.max(np.abs(qdot))


def test_rejects_bad_parameters():
    J = np.ones((3, 4))
    with pytest.raises(ConfigError, match="w"):
        weighted_damped_pinv(J, np.array([1.0, 0.0, 1.0, 1.0]), 0.1)
    with pytest.raises(ConfigError, match="shape"):
        weighted_damped_pinv(J, np.ones(3), 0.1)
    with pytest.raises(ConfigError, match="damping"):
        weighted_damped_pinv(J, None, -0.1)
    with pytest.raises(ConfigError, match="rhs"):
        solve_weighted_damped(J, None, 0.1, np.ones(4))


def test_damping_schedule():
    rng = np.random.default_rng(6)
    J = rng.normal(size=(12, 14))
    sigma_min = np.linalg.svd(J, compute_uv=False)[-1]
    kwargs = {"damping": 0.05, "max_damping": 0.3}
    # Off, or far from a singularity: constant damping.
    assert damping_schedule(J, None, damping=0.05, max_damping=0.0, singular_threshold=1.0) == 0.05
    assert damping_schedule(J, None, singular_threshold=0.5 * sigma_min, **kwargs) == 0.05
    # Continuous at the threshold, growing toward a singularity.
    at_threshold = damping_schedule(J, None, singular_threshold=sigma_min * (1 + 1e-9), **kwargs)
    assert at_threshold == pytest.approx(0.05, abs=1e-6)
    J_singular = J.copy()
    J_singular[-1] = J_singular[0]
    lam = damping_schedule(J_singular, None, singular_threshold=0.1, **kwargs)
    assert lam == pytest.approx(np.hypot(0.05, 0.3), rel=1e-6)
    values = [
        damping_schedule(J, None, singular_threshold=eps, **kwargs)
        for eps in sigma_min * np.array([1.1, 2.0, 4.0, 8.0])
    ]
    assert all(a < b for a, b in zip(values[:-1], values[1:], strict=True))
    # The scaled matrix J W^-1/2 decides.
    w = np.full(14, 4.0)
    lam_w = damping_schedule(J, w, singular_threshold=sigma_min, **kwargs)
    expected = np.sqrt(0.05**2 + 0.3**2 * (1 - 0.5**2))
    assert lam_w == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ConfigError, match="singular_threshold"):
        damping_schedule(J, None, damping=0.05, max_damping=0.3, singular_threshold=0.0)

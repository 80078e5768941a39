"""Tests of cclik_drake.core.collision_weighting (eqs 11-23)."""

import numpy as np
import pytest

from cclik_drake.core.collision_weighting import (
    MAX_WEIGHT,
    collision_gradient,
    collision_potential,
    collision_potential_derivative,
    collision_weights,
    composite_weights,
)
from cclik_drake.exceptions import ConfigError

N = 6  # joints of the synthetic kinematic maps


class Sphere:
    """A sphere of radius r whose center moves as c(q) = c0 + A q + 0.05 sin(B q)."""

    def __init__(self, rng, radius, offset):
        self.r = radius
        self.c0 = offset + rng.normal(scale=0.05, size=3)
        self.A = rng.normal(scale=0.1, size=(3, N))
        self.B = rng.normal(size=(3, N))

    def center(self, q):
        return self.c0 + self.A @ q + 0.05 * np.sin(self.B @ q)

    def jacobian(self, q):
        """Analytic d(center)/dq, shape (3, N): every point of a translating sphere."""
        return self.A + 0.05 * np.cos(self.B @ q)[:, None] * self.B


def _witness(sa, sb, q):
    """Signed distance, witness points and unit normal (B to A) of two spheres."""
    ca, cb = sa.center(q), sb.center(q)
    n_hat = (ca - cb) / np.linalg.norm(ca - cb)
    d = np.linalg.norm(ca - cb) - sa.r - sb.r
    return d, ca - sa.r * n_hat, cb + sb.r * n_hat, n_hat


def _fd(f, q, h=1e-6):
    return np.array([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(q.size)])


def test_potential_derivative_matches_finite_differences():
    d = np.linspace(0.005, 0.3, 40)
    h = 1e-7
    fd = (collision_potential(d + h) - collision_potential(d - h)) / (2 * h)
    np.testing.assert_allclose(collision_potential_derivative(d), fd, rtol=1e-6)
    params = {"rho": 2.0, "alpha": 30.0, "beta": 1.5}
    fd = (collision_potential(d + h, **params) - collision_potential(d - h, **params)) / (2 * h)
    np.testing.assert_allclose(collision_potential_derivative(d, **params), fd, rtol=1e-6)


def test_potential_values_floor_and_validation():
    assert collision_potential(0.1) == pytest.approx(np.exp(-5.0) / 0.01)
    assert isinstance(collision_potential(0.1), float)
    at_floor = collision_potential(1e-3)
    np.testing.assert_array_equal(collision_potential(np.array([0.0, -0.01, 1e-4])), at_floor)
    # Below the floor the slope is the C1 extension from the floor: continuous there,
    # finite, and steeper the deeper the penetration (see test_hard_references.py).
    at = collision_potential_derivative(1e-3)
    assert collision_potential_derivative(1e-3 - 1e-12) == pytest.approx(at, rel=1e-6)
    assert collision_potential_derivative(-0.02) < collision_potential_derivative(0.0) < at
    assert np.isfinite(collision_potential_derivative(-1.0))
    h = 1e-7
    fd = (collision_potential_derivative(1e-3 + h) - collision_potential_derivative(1e-3 - h))
    curvature_above = (collision_potential_derivative(1e-3 + 2 * h) - at) / (2 * h)
    assert fd / (2 * h) == pytest.approx(curvature_above, rel=1e-3)  # C1 at the floor
    values = collision_potential(np.linspace(0.001, 0.3, 30))
    assert np.all(np.diff(values) < 0)  # decays with distance
    for bad in ({"rho": 0.0}, {"alpha": -1.0}, {"beta": 0.0}, {"d_floor": 0.0}):
        with pytest.raises(ConfigError, match="> 0"):
            collision_potential(0.1, **bad)


def test_collision_gradient_matches_finite_differences():
    """Eqs 12 and 20: dP/dq = dP/dd dd/dq vs differences of P(d(q))."""
    rng = np.random.default_rng(9)
    sa = Sphere(rng, 0.1, np.array([0.28, 0.0, 0.0]))
    sb = Sphere(rng, 0.1, np.zeros(3))
    for _ in range(5):
        q = rng.normal(scale=0.1, size=N)
        d, p_a, p_b, _n = _witness(sa, sb, q)
        assert d > 0.01
        grad_d = (p_a - p_b) / d @ (sa.jacobian(q) - sb.jacobian(q))  # eq 13
        grad_P = collision_gradient(d, grad_d, 1.0, 50.0, 2.0)
        fd = _fd(lambda x: collision_potential(_witness(sa, sb, x)[0]), q)
        np.testing.assert_allclose(grad_P, fd, rtol=1e-5, atol=1e-6)


def test_collision_weights_grow_as_distance_decreases_and_follow_delta_rule():
    rng = np.random.default_rng(10)
    grad_d = rng.normal(size=N)
    distances = np.linspace(0.2, 0.002, 30)
    weights = np.array([collision_weights(collision_gradient(d, grad_d), None) for d in distances])
    assert np.all(weights >= 1.0)
    assert np.all(np.diff(weights, axis=0) > 0)
    # Approaching (|grad P| grows): weighted; separating (|grad P| shrinks): identity.
    near, far = collision_gradient(0.05, grad_d), collision_gradient(0.06, grad_d)
    np.testing.assert_allclose(collision_weights(near, np.abs(far)), 1.0 + np.abs(near))
    np.testing.assert_array_equal(collision_weights(far, np.abs(near)), np.ones(N))


def test_composite_weights_eqs_21_to_23():
    rng = np.random.default_rng(11)
    w_jl = 1.0 + rng.uniform(0, 5, N)
    W_pairs = 1.0 + rng.uniform(0, 50, (3, N))
    N_c = 5
    a = 1.0 / (N_c + 1)
    w_col = (W_pairs[0] + W_pairs[1] + W_pairs[2] + 1.0 + 1.0) / N_c  # two culled pairs = I
    np.testing.assert_allclose(
        composite_weights(w_jl, W_pairs, N_c), a * w_jl + (1 - a) * w_col, rtol=1e-14
    )
    # All checked pairs given: the plain average of eq 21.
    np.testing.assert_allclose(
        composite_weights(w_jl, W_pairs, 3), 0.25 * w_jl + 0.75 * W_pairs.mean(axis=0)
    )
    np.testing.assert_array_equal(composite_weights(w_jl, np.zeros((0, N)), 0), w_jl)
    # Nothing near: W = a W_JL + (1 - a) I.
    np.testing.assert_allclose(composite_weights(w_jl, np.zeros((0, N)), 4), 0.2 * w_jl + 0.8)
    huge = composite_weights(np.full(N, 1e13), W_pairs, 3)
    assert np.all(huge == MAX_WEIGHT)
    with pytest.raises(ConfigError, match="num_checked_pairs"):
        composite_weights(w_jl, W_pairs, 2)


def test_collision_weights_of_several_pairs_equal_the_pairwise_rule():
    """The (k, n) form used per step equals eq 16 applied pair by pair."""
    rng = np.random.default_rng(5)
    grad = rng.normal(size=(4, 6)) * 10.0
    prev = np.abs(grad) + rng.normal(size=(4, 6))
    stacked = collision_weights(grad, prev)
    for j in range(4):
        np.testing.assert_array_equal(stacked[j], collision_weights(grad[j], prev[j]))
    # A pair without history (prev = 0) is weighted on every joint, as with None.
    np.testing.assert_array_equal(collision_weights(grad, np.zeros_like(grad)),
                                  collision_weights(grad, None))

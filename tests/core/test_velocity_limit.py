"""Joint-velocity limits: saturation + re-solve vs uniform scaling (core.clik, methods)."""

import numpy as np

from cclik_drake.core.clik import limit_joint_velocity, saturate_joint_velocity
from cclik_drake.core.methods import MethodConfig, StepInput, clik_step
from cclik_drake.core.pseudo_inverse import solve_weighted_damped


def _instance(seed: int, m: int = 12, n: int = 14):
    rng = np.random.default_rng(seed)
    J = rng.standard_normal((m, n))
    w = 1.0 + rng.uniform(0, 3, n)
    v = 3.0 * rng.standard_normal(m)
    qdot = solve_weighted_damped(J, w, 0.05, v)
    qdot_max = np.full(n, 0.6 * np.abs(qdot).max())
    return J, w, v, qdot, qdot_max


def test_saturation_respects_limits_and_tracks_better_than_uniform_scaling():
    better = 0
    for seed in range(20):
        J, w, v, qdot, qdot_max = _instance(seed)
        sat, saturated = saturate_joint_velocity(J, w, 0.05, v, qdot, qdot_max)
        assert np.all(np.abs(sat) <= qdot_max + 1e-12)
        uniform, _ = limit_joint_velocity(qdot, qdot_max)
        residual_sat = np.linalg.norm(J @ sat - v)
        residual_uniform = np.linalg.norm(J @ uniform - v)
        assert residual_sat <= residual_uniform + 1e-9
        better += residual_sat < 0.99 * residual_uniform
    assert better >= 10


def test_saturation_is_identity_within_limits():
    J, w, v, qdot, _ = _instance(3)
    out, saturated = saturate_joint_velocity(J, w, 0.05, v, qdot, np.full(14, np.inf))
    np.testing.assert_array_equal(out, qdot)
    assert not saturated.any()


def test_clik_step_with_limit_keeps_virtual_surface_guarantee():
    """A pair below d_c/2 must not approach, with the joint-velocity limit active."""
    rng = np.random.default_rng(11)
    n, m = 14, 12
    for trial in range(20):
        J = rng.standard_normal((m, n))
        g = rng.standard_normal(n)
        inp = StepInput(
            q=np.zeros(n), q_min=-np.ones(n) * 3, q_max=np.ones(n) * 3, J=J,
            x_dot_ref=2.0 * rng.standard_normal(m), error=np.zeros(m), gains=np.ones(m),
            pair_keys=("p",), pair_distance=np.array([0.005]), pair_gradient=g[None, :],
            pair_normal=np.array([[0.0, 0.0, 1.0]]), pair_targets=[[(trial % 4, 1)]],
            num_checked_pairs=5, dt=0.005, qdot_max=np.full(n, 0.5))
        result = clik_step(MethodConfig(name="hybrid"), inp)
        assert np.all(np.abs(result.qdot) <= 0.5 + 1e-12)
        assert g @ result.qdot >= -1e-9


def test_predicted_motion_delta_rule_weights_only_joints_moving_toward_the_pair():
    """delta_rule='predicted_motion': w_i > 1 exactly where q̇0_i · ∂P/∂q_i > 0."""
    from cclik_drake.core.collision_weighting import collision_gradient
    from cclik_drake.core.pseudo_inverse import solve_weighted_damped

    rng = np.random.default_rng(5)
    n, m = 6, 3
    J = rng.standard_normal((m, n))
    g = rng.standard_normal(n)
    x_dot_ref = rng.standard_normal(m)
    config = MethodConfig(name="weighting")
    config.weighting.delta_rule = "predicted_motion"
    config.weighting.use_joint_limits = False
    inp = StepInput(
        q=np.zeros(n), q_min=-np.ones(n), q_max=np.ones(n), J=J, x_dot_ref=x_dot_ref,
        error=np.zeros(m), gains=np.ones(m), pair_keys=("p",),
        pair_distance=np.array([0.03]), pair_gradient=g[None, :],
        pair_normal=np.array([[1.0, 0.0, 0.0]]), pair_targets=[[]], num_checked_pairs=1,
        dt=0.005)
    w = clik_step(config, inp).w
    qdot0 = solve_weighted_damped(J, None, config.clik.damping, x_dot_ref)
    grad_P = collision_gradient(0.03, g, 1.0, 50.0, 2.0, 1e-3)
    toward = grad_P * qdot0 > 0
    assert toward.any() and (~toward).any()
    # N_c = 1: W = (W_JL + W_COL)/2 with W_JL = I.
    np.testing.assert_allclose(w[~toward], 1.0)
    np.testing.assert_allclose(w[toward], 1.0 + np.abs(grad_P[toward]) / 2)

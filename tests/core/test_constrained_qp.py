"""core.constrained_qp: the QP's terms by hand, its solution against scipy, the dampers."""

import numpy as np
import pytest
from scipy.optimize import minimize

from cclik_drake.core.constrained_qp import (
    ConstrainedQpConfig,
    build_qp,
    joint_velocity_bounds,
    solve_qp,
)
from cclik_drake.core.methods import MethodConfig, StepInput, clik_step
from cclik_drake.exceptions import ConfigError


def _problem(rng, n=7, m=9, k=3, dt=0.005, **overrides):
    J = rng.normal(size=(m, n)) * 0.4
    q = rng.uniform(-0.5, 0.5, n)
    inputs = dict(J=J, v=rng.normal(size=m), q=q, q_min=np.full(n, -1.0),
                  q_max=np.full(n, 1.0), q_nominal=q + rng.normal(size=n) * 0.1,
                  qdot_prev=rng.normal(size=n), qdot_max=np.full(n, 3.0),
                  pair_distance=rng.uniform(0.0, 0.08, k),
                  pair_gradient=rng.normal(size=(k, n)) * 0.3, dt=dt)
    inputs.update(overrides)
    return inputs


def test_cost_terms_match_the_formula():
    rng = np.random.default_rng(0)
    cfg = ConstrainedQpConfig()
    x = _problem(rng)
    p = build_qp(cfg, **x)
    lam2, mu, kp = cfg.damping ** 2, cfg.smoothing, cfg.posture_gain
    beta, eps = cfg.posture_weight, cfg.null_space_threshold
    n = x["q"].size
    JtJ = x["J"].T @ x["J"]
    # The damped null-space projector from an eigendecomposition (independent of the
    # code's inverse): eps / (sigma² + eps) per eigen-direction.
    s2, V = np.linalg.eigh(JtJ)
    N = V @ np.diag(eps / (s2 + eps)) @ V.T
    np.testing.assert_allclose(p.H, JtJ + (lam2 + mu) * np.eye(n) + beta * N @ N, atol=1e-12)
    expected_f = -(x["J"].T @ x["v"] + mu * x["qdot_prev"]
                   + beta * N @ N @ (kp * (x["q_nominal"] - x["q"])))
    np.testing.assert_allclose(p.f, expected_f, atol=1e-12)
    # Rows: n joint bounds, then the pairs below the influence distance.
    near = x["pair_distance"] < cfg.influence_distance
    np.testing.assert_array_equal(p.A, x["pair_gradient"][near])
    b = -cfg.collision_rate * (x["pair_distance"][near] - cfg.safety_distance)
    np.testing.assert_allclose(p.lower[n:], b)
    assert np.isinf(p.upper[n:]).all()


def test_joint_limit_damper_and_unbounded_joints():
    q = np.array([0.9, -0.99, 0.0, 5.0, 1.2])
    lo = np.array([-1.0, -1.0, -np.inf, -np.inf, -1.0])
    hi = np.array([1.0, 1.0, np.inf, np.inf, 1.0])
    lower, upper = joint_velocity_bounds(q, lo, hi, np.full(5, 2.0), 50.0)
    np.testing.assert_allclose(upper[:2], [min(2.0, 50 * 0.1), min(2.0, 50 * 1.99)])
    np.testing.assert_allclose(lower[:2], [-2.0, -50 * 0.01])
    np.testing.assert_array_equal(lower[2:4], -2.0)  # unbounded: speed limit only
    np.testing.assert_array_equal(upper[2:4], 2.0)
    # Past its upper limit: pushed back at the speed limit, never an empty interval.
    assert lower[4] == -2.0 and upper[4] == -2.0
    lower, upper = joint_velocity_bounds(q, lo, hi, None, 50.0)
    assert np.isinf(lower[2:4]).all() and np.isinf(upper[2:4]).all()
    assert np.isfinite(np.concatenate([lower, upper])).sum() == 6
    assert not np.isnan(np.concatenate([lower, upper])).any()


def _reference_solution(p, n):
    """The QP solved by scipy's SLSQP (a general NLP solver)."""
    H, f, A, lower = p.H, p.f, p.A, p.lower
    cons = [{"type": "ineq", "fun": lambda z, i=i: A[i] @ z - lower[n + i],
             "jac": lambda z, i=i: A[i]} for i in range(A.shape[0])]
    return minimize(lambda z: 0.5 * z @ H @ z + f @ z, np.zeros(n),
                    jac=lambda z: H @ z + f, method="SLSQP",
                    bounds=list(zip(lower[:n], p.upper[:n], strict=True)),
                    constraints=cons, options={"ftol": 1e-14, "maxiter": 500})


def test_solution_equals_a_general_solver_with_active_constraints():
    rng = np.random.default_rng(1)
    cfg = ConstrainedQpConfig()
    for _ in range(8):
        x = _problem(rng)
        p = build_qp(cfg, **x)
        step = solve_qp(p)
        assert not step.failed and not step.softened
        n = x["q"].size
        ref = _reference_solution(p, n)
        np.testing.assert_allclose(step.qdot, ref.x, atol=1e-5)
        # The constraints hold.
        assert (step.qdot >= p.lower[:n] - 1e-8).all() and (step.qdot <= p.upper[:n] + 1e-8).all()
        assert (p.A @ step.qdot >= p.lower[n:] - 1e-8).all()


def _free_problem(rng, n, m):
    """(J, problem) with more joints than task rows, no joint limits and no pair near."""
    J = rng.normal(size=(m, n))
    return J, _problem(rng, n=n, m=m, k=1, J=J, qdot_max=None, q_min=np.full(n, -np.inf),
                       q_max=np.full(n, np.inf), pair_distance=np.array([1.0]),
                       pair_gradient=np.zeros((1, n)))


def test_posture_acts_in_the_free_directions_only():
    """With more joints than task rows the posture term moves the free directions towards
    k_p (q_nom - q) and leaves the task rows' solution (almost) alone."""
    rng = np.random.default_rng(6)
    n, m = 8, 5
    cfg = ConstrainedQpConfig(damping=0.0, smoothing=0.0, null_space_smoothing=0.0,
                              posture_weight=1.0, null_space_threshold=0.01)
    J, x = _free_problem(rng, n, m)
    step = solve_qp(build_qp(cfg, **x))
    np.testing.assert_allclose(J @ step.qdot, x["v"], atol=1e-3)  # tasks still met
    null = np.linalg.svd(J)[2][m:]  # (n - m, n) basis of J's null space
    target = cfg.posture_gain * (x["q_nominal"] - x["q"])
    np.testing.assert_allclose(null @ step.qdot, null @ target, atol=1e-6)


@pytest.mark.parametrize("posture_weight", [0.0, 0.5])
def test_null_space_smoothing_acts_in_the_free_directions_only(posture_weight):
    """mu_N ||N (q̇ - q̇_prev)||² pulls the free directions towards the previous velocity
    (with the posture term: towards the weighted mean of the two) and leaves the task
    rows' solution (almost) alone, where the isotropic smoothing would lag them."""
    rng = np.random.default_rng(8)
    n, m = 8, 5
    cfg = ConstrainedQpConfig(damping=0.0, smoothing=0.0, null_space_smoothing=1.0,
                              posture_weight=posture_weight, null_space_threshold=0.01)
    J, x = _free_problem(rng, n, m)
    step = solve_qp(build_qp(cfg, **x))
    np.testing.assert_allclose(J @ step.qdot, x["v"], atol=1e-3)  # tasks still met
    null = np.linalg.svd(J)[2][m:]
    posture = cfg.posture_gain * (x["q_nominal"] - x["q"])
    target = (posture_weight * posture + x["qdot_prev"]) / (posture_weight + 1.0)
    np.testing.assert_allclose(null @ step.qdot, null @ target, atol=1e-6)
    lagging = solve_qp(build_qp(ConstrainedQpConfig(
        damping=0.0, smoothing=1.0, null_space_smoothing=0.0, posture_weight=posture_weight,
        null_space_threshold=0.01), **x))
    assert np.linalg.norm(J @ lagging.qdot - x["v"]) > 0.1  # the isotropic one does lag


def test_unconstrained_solution_is_the_regularised_least_squares():
    rng = np.random.default_rng(2)
    cfg = ConstrainedQpConfig()
    x = _problem(rng, qdot_max=None, q_min=np.full(7, -np.inf), q_max=np.full(7, np.inf),
                 pair_distance=np.array([1.0]), pair_gradient=np.ones((1, 7)))
    p = build_qp(cfg, **x)
    assert p.A.shape == (0, 7)
    step = solve_qp(p)
    np.testing.assert_allclose(step.qdot, np.linalg.solve(p.H, -p.f), atol=1e-10)


def test_pair_inside_the_safety_distance_is_pushed_out():
    rng = np.random.default_rng(3)
    cfg = ConstrainedQpConfig()
    g = rng.normal(size=(1, 7))
    x = _problem(rng, pair_distance=np.array([0.002]), pair_gradient=g,
                 v=np.zeros(9), qdot_prev=np.zeros(7))
    step = solve_qp(build_qp(cfg, **x))
    d_dot = float(g[0] @ step.qdot)
    assert d_dot == pytest.approx(cfg.collision_rate * (cfg.safety_distance - 0.002), rel=1e-5)


def test_braking_curve_bounds_the_approach_speed_far_out_and_the_damper_near():
    """With a deceleration a_C, a pair's approach speed is at most
    min(ξ_C (d − d_s), sqrt(2 a_C (d − d_s))) beyond d_s; inside d_s it is pushed out as
    without it (the damper's rate)."""
    cfg = ConstrainedQpConfig(collision_deceleration=20.0)
    rng = np.random.default_rng(8)
    d = np.array([0.0, cfg.safety_distance + 0.002, cfg.safety_distance + 0.03, 0.05])
    x = _problem(rng, k=4, pair_distance=d)
    p = build_qp(cfg, **x)
    gap = d - cfg.safety_distance
    speed = np.where(gap > 0, np.minimum(cfg.collision_rate * gap,
                                         np.sqrt(2 * 20.0 * np.maximum(gap, 0))),
                     cfg.collision_rate * gap)
    np.testing.assert_allclose(p.lower[7:], -speed, rtol=1e-12)
    # Far out the braking curve binds (sqrt(2 a gap) < ξ gap), near d_s the damper does.
    assert np.sqrt(2 * 20.0 * gap[2]) < cfg.collision_rate * gap[2]
    assert np.sqrt(2 * 20.0 * gap[1]) > cfg.collision_rate * gap[1]
    # And a pair approaching at the allowed speed from gap g stops at d_s: v² = 2 a g.
    off = build_qp(ConstrainedQpConfig(collision_deceleration=np.inf), **x)
    np.testing.assert_allclose(off.lower[7:], -cfg.collision_rate * gap, rtol=1e-12)


def test_infeasible_collision_rows_are_softened_not_failed():
    rng = np.random.default_rng(4)
    cfg = ConstrainedQpConfig()
    g = np.zeros((2, 7))
    g[0, 0], g[1, 0] = 1.0, -1.0  # both demand opposite motion of joint 0
    x = _problem(rng, pair_distance=np.array([0.0, 0.0]), pair_gradient=g)
    step = solve_qp(build_qp(cfg, **x))
    assert step.softened and not step.failed and np.isfinite(step.qdot).all()


def test_clik_step_runs_the_qp_and_keeps_speeds_within_limits():
    rng = np.random.default_rng(5)
    n, m = 6, 9
    J = rng.normal(size=(m, n))
    inp = StepInput(q=np.zeros(n), q_min=-np.ones(n), q_max=np.ones(n), J=J,
                    x_dot_ref=rng.normal(size=m) * 10, error=rng.normal(size=m),
                    gains=np.full(m, 20.0), pair_keys=("p",), pair_distance=np.array([0.03]),
                    pair_gradient=rng.normal(size=(1, n)), pair_normal=np.array([[0, 0, 1.0]]),
                    pair_targets=[[]], num_checked_pairs=1, dt=0.005,
                    qdot_max=np.full(n, 0.5), q_nominal=np.zeros(n), qdot_prev=np.zeros(n))
    result = clik_step(MethodConfig(name="constrained_qp"), inp)
    assert (np.abs(result.qdot) <= 0.5 + 1e-9).all()
    cfg = ConstrainedQpConfig()
    bound = -cfg.collision_rate * (0.03 - cfg.safety_distance)
    assert inp.pair_gradient[0] @ result.qdot >= bound - 1e-8


def test_config_errors_name_the_field():
    for field, value in (("damping", -1.0), ("collision_rate", 0.0),
                         ("influence_distance", 0.005), ("smoothing", float("nan")),
                         ("collision_deceleration", 0.0),
                         ("collision_deceleration", float("nan"))):
        cfg = ConstrainedQpConfig(**{field: value})
        with pytest.raises(ConfigError, match=f"constrained_qp.{field}"):
            cfg.validate()

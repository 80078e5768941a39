"""Tests of cclik_drake.core.methods (configs and the per-step solve)."""

import dataclasses
import logging

import numpy as np
import pytest

from cclik_drake.core.clik import clik_joint_velocity
from cclik_drake.core.collision_weighting import collision_gradient
from cclik_drake.core.joint_limit_weighting import joint_limit_gradient, joint_limit_weights
from cclik_drake.core.methods import (
    METHOD_NAMES,
    MethodConfig,
    StepHistory,
    StepInput,
    clik_step,
)
from cclik_drake.core.pseudo_inverse import weighted_damped_pinv
from cclik_drake.core.virtual_surface import VirtualSurfacePairs, virtual_surface_velocity
from cclik_drake.exceptions import ConfigError

L1, L2 = 0.5, 0.4  # link lengths of the planar test arm [m]


def planar_fk(q):
    """Tip position (2,) and Jacobian (2, 2) of a planar 2-link arm."""
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    p = np.array([L1 * c1 + L2 * c12, L1 * s1 + L2 * s12])
    J = np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])
    return p, J


def _random_input(seed, m=12, n=14, distances=(0.01, 0.04, 0.1), keys=None, num_checked=10):
    rng = np.random.default_rng(seed)
    k = len(distances)
    J = rng.normal(size=(m, n))
    normals = rng.normal(size=(k, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    G = np.array([normals[j] @ J[3 * j : 3 * j + 3] for j in range(k)])
    return StepInput(
        q=rng.uniform(-0.5, 0.5, n),
        q_min=np.full(n, -1.0),
        q_max=np.full(n, 1.0),
        J=J,
        x_dot_ref=rng.normal(size=m),
        error=0.01 * rng.normal(size=m),
        gains=np.full(m, 20.0),
        pair_keys=tuple(keys if keys is not None else (f"pair{j}" for j in range(k))),
        pair_distance=np.array(distances, dtype=float),
        pair_gradient=G,
        pair_normal=normals,
        pair_targets=[[(j, 1)] for j in range(k)],
        num_checked_pairs=num_checked,
        dt=0.01,
    )


def test_default_config_validates_and_names_are_checked():
    config = MethodConfig()
    config.validate()
    assert config.name == "constrained_qp"  # the default step (docs/constrained_qp.md)
    assert config.hybrid_critical_distance == 0.025
    assert config.virtual_surface.critical_distance == 0.05
    with pytest.raises(ConfigError, match="expected one of clik, weighting"):
        MethodConfig(name="nope").validate()
    bad = MethodConfig()
    bad.weighting.alpha = -1.0
    with pytest.raises(ConfigError, match=r"weighting\.alpha > 0"):
        bad.validate()
    bad = MethodConfig()
    bad.clik.damping = -0.1
    with pytest.raises(ConfigError, match="clik.damping"):
        bad.validate()


def test_configs_load_with_drakes_yaml_loader():
    yaml = pytest.importorskip("pydrake.common.yaml")
    text = """
    name: weighting
    clik: {damping: 0.1, gains: 5.0}
    weighting: {alpha: 30.0, use_joint_limits: false}
    virtual_surface: {critical_distance: 0.04}
    hybrid_critical_distance: 0.02
    """
    config = yaml.yaml_load_typed(schema=MethodConfig, data=text)
    assert config.name == "weighting"
    assert config.clik.damping == 0.1 and config.clik.gains == 5.0
    assert config.weighting.alpha == 30.0 and config.weighting.use_joint_limits is False
    assert config.weighting.beta == 2.0  # default kept
    assert config.virtual_surface.critical_distance == 0.04
    assert config.hybrid_critical_distance == 0.02
    config.validate()
    defaults = yaml.yaml_load_typed(schema=MethodConfig, data="{}")
    assert defaults == MethodConfig()
    assert yaml.yaml_load_typed(schema=MethodConfig, data=yaml.yaml_dump_typed(config)) == config


@pytest.mark.parametrize("name", METHOD_NAMES)
def test_every_method_gives_a_finite_step(name):
    result = clik_step(MethodConfig(name=name), _random_input(0), None)
    assert np.all(np.isfinite(result.qdot))
    assert np.all(result.w >= 1.0)
    assert result.qdot.shape == (14,) and result.gain_scale.shape == (12,)
    assert result.vs_active.shape == (3,)


def test_clik_and_virtual_surface_match_the_core_functions():
    inp = _random_input(1)
    clik = clik_step(MethodConfig(name="clik"), inp, None)
    expected = clik_joint_velocity(inp.J, inp.x_dot_ref, inp.error, inp.gains, None, 0.05)
    np.testing.assert_allclose(clik.qdot, expected, rtol=1e-12)
    np.testing.assert_array_equal(clik.w, 1.0)
    vs = clik_step(MethodConfig(name="virtual_surface"), inp, None)
    pairs = VirtualSurfacePairs(
        inp.pair_distance, inp.pair_gradient, inp.pair_normal, inp.pair_targets
    )
    direct = virtual_surface_velocity(
        weighted_damped_pinv(inp.J, None, 0.05), inp.x_dot_ref, inp.error, inp.gains, pairs, 0.05
    )
    np.testing.assert_allclose(vs.qdot, direct.qdot, rtol=1e-12)
    np.testing.assert_array_equal(vs.vs_active, [True, True, False])


@pytest.mark.parametrize("name", ["virtual_surface", "hybrid"])
def test_no_approaching_normal_velocity_through_clik_step(name):
    for seed in range(10):
        inp = _random_input(seed, m=24, distances=(0.005, 0.012, 0.0))
        inp = inp._replace(x_dot_ref=5.0 * inp.x_dot_ref)
        result = clik_step(MethodConfig(name=name), inp, None)
        assert np.all(inp.pair_gradient @ result.qdot >= -1e-9)


def test_weighting_uses_eqs_21_to_23_and_the_influence_distance():
    inp = _random_input(2, distances=(0.02, 0.05, 0.5), num_checked=6)
    config = MethodConfig(name="weighting")
    config.weighting.use_joint_limits = False
    result = clik_step(config, inp, None)
    grads = [
        collision_gradient(d, g) for d, g in zip(inp.pair_distance, inp.pair_gradient, strict=True)
    ]
    w_col = (1.0 + np.abs(grads[0]) + 1.0 + np.abs(grads[1]) + 4.0) / 6.0  # 0.5 m: culled
    a = 1.0 / 7.0
    np.testing.assert_allclose(result.w, a * 1.0 + (1.0 - a) * w_col, rtol=1e-12)
    assert result.history.prev_abs_grad_H is None
    assert set(result.history.prev_abs_grad_P) == {"pair0", "pair1", "pair2"}


def test_pair_history_is_keyed_by_identity():
    config = MethodConfig(name="weighting")
    first = _random_input(3, distances=(0.03, 0.04), keys=("hand-torso", "hand-head"))
    r1 = clik_step(config, first, None)
    a = 1.0 / (first.num_checked_pairs + 1)
    # The same pairs moved apart: both "moving away", so every W_COL_j is the identity...
    apart = first._replace(pair_distance=np.array([0.035, 0.045]))
    r2 = clik_step(config, apart, r1.history)
    np.testing.assert_allclose(r2.w, a * _jl_weights(r1, apart) + (1 - a), rtol=1e-12)
    # ... also when they are listed in the other order.
    swapped = apart._replace(
        pair_keys=apart.pair_keys[::-1],
        pair_distance=apart.pair_distance[::-1],
        pair_gradient=apart.pair_gradient[::-1],
        pair_normal=apart.pair_normal[::-1],
        pair_targets=apart.pair_targets[::-1],
    )
    np.testing.assert_array_equal(clik_step(config, swapped, r1.history).w, r2.w)
    # A pair that disappears and reappears has no history: weighted again, even though
    # it is farther away (|grad P| smaller) than when last seen.
    gone = apart._replace(
        pair_keys=("hand-head",),
        pair_distance=np.array([0.05]),
        pair_gradient=apart.pair_gradient[1:],
        pair_normal=apart.pair_normal[1:],
        pair_targets=apart.pair_targets[1:],
    )
    r3 = clik_step(config, gone, r2.history)
    assert set(r3.history.prev_abs_grad_P) == {"hand-head"}
    back = apart._replace(pair_distance=np.array([0.04, 0.06]))
    r4 = clik_step(config, back, r3.history)
    grad_torso = collision_gradient(0.04, apart.pair_gradient[0])
    w_col = (1.0 + np.abs(grad_torso) + 1.0 + (apart.num_checked_pairs - 2)) / (
        apart.num_checked_pairs
    )  # hand-head keeps moving away: identity
    np.testing.assert_allclose(r4.w, a * _jl_weights(r3, back) + (1 - a) * w_col, rtol=1e-12)


def _jl_weights(prev_result, inp):
    """W_JL of ``inp`` given the previous step's history."""
    grad = joint_limit_gradient(inp.q, inp.q_min, inp.q_max)
    return joint_limit_weights(grad, prev_result.history.prev_abs_grad_H)


def _arm_input(q, p_ref, q_min, q_max, gain=5.0):
    p, J = planar_fk(q)
    return StepInput(
        q=q,
        q_min=q_min,
        q_max=q_max,
        J=J,
        x_dot_ref=np.zeros(2),
        error=p_ref - p,
        gains=np.full(2, gain),
        pair_keys=(),
        pair_distance=np.zeros(0),
        pair_gradient=np.zeros((0, 2)),
        pair_normal=np.zeros((0, 3)),
        pair_targets=[],
        num_checked_pairs=0,
        dt=0.01,
    )


def test_weighting_stops_a_joint_short_of_its_limit_while_tracking_beyond_it():
    q_min = np.array([-np.inf, -0.6])  # joint 1 continuous
    q_max = np.array([np.inf, 0.6])
    p_ref, _ = planar_fk(np.array([0.2, 1.2]))  # needs the elbow beyond its limit
    trajectories = {}
    for name in ("clik", "weighting"):
        q = np.array([0.0, 0.1])
        history = None
        elbow = []
        for _ in range(3000):
            result = clik_step(MethodConfig(name=name), _arm_input(q, p_ref, q_min, q_max), history)
            history = result.history
            q = q + 0.01 * result.qdot
            elbow.append(q[1])
        trajectories[name] = (np.array(elbow), q)
    elbow, q_final = trajectories["weighting"]
    assert elbow.max() < 0.6  # never reaches the limit
    assert elbow[-1] > 0.5  # but goes close to it, tracking the unreachable target
    p_final, _ = planar_fk(q_final)
    p_start, _ = planar_fk(np.array([0.0, 0.1]))
    assert np.linalg.norm(p_ref - p_final) < 0.5 * np.linalg.norm(p_ref - p_start)
    assert trajectories["clik"][0].max() > 1.1  # unconstrained CLIK goes through the limit


def test_non_finite_input_gives_zero_velocity_and_a_warning(caplog):
    inp = _random_input(4)
    J = inp.J.copy()
    J[0, 0] = np.nan
    history = StepHistory(prev_abs_grad_H=np.ones(14), prev_abs_grad_P={})
    with caplog.at_level(logging.WARNING, logger="cclik_drake.core.methods"):
        result = clik_step(MethodConfig(), inp._replace(J=J), history)
    np.testing.assert_array_equal(result.qdot, 0.0)
    assert result.history is history
    assert np.all(np.isfinite(result.x_dot_ref_used)) and np.isfinite(result.damping)
    assert "non-finite" in caplog.text


def test_rejects_inconsistent_inputs():
    inp = _random_input(5)
    with pytest.raises(ConfigError, match="num_checked_pairs"):
        clik_step(MethodConfig(), inp._replace(num_checked_pairs=2), None)
    with pytest.raises(ConfigError, match="unique"):
        clik_step(MethodConfig(), inp._replace(pair_keys=("a", "a", "b")), None)
    with pytest.raises(ConfigError, match="pair_gradient"):
        clik_step(MethodConfig(), inp._replace(pair_gradient=inp.pair_gradient[:, :3]), None)
    with pytest.raises(ConfigError, match=r"StepInput\.q "):
        clik_step(MethodConfig(), inp._replace(q=np.zeros(3)), None)
    assert dataclasses.is_dataclass(MethodConfig)

"""Tests of cclik_drake.core.virtual_surface (section V, eq 24)."""

import numpy as np
import pytest

from cclik_drake.core.pseudo_inverse import weighted_damped_pinv
from cclik_drake.core.virtual_surface import (
    VirtualSurfacePairs,
    descriptor_gain_scale,
    modified_reference_position,
    smoothstep_blend,
    virtual_surface_velocity,
)
from cclik_drake.exceptions import ConfigError

D_C = 0.05  # critical distance [m]
KAPPA = 10.0  # restoring rate [1/s]


def _instance(rng, m, n, k, *, with_targets=True, consistent=True, weighted=False, lam=0.0):
    """Random task, pseudo-inverse and k pairs.

    A consistent pair's gradient is that of a point moving with descriptor l (sign
    sigma), g = sigma n^T J_l, so redirecting l along sigma n really separates it.
    """
    J = rng.normal(size=(m, n))
    w = rng.uniform(1.0, 20.0, n) if weighted else None
    J_star = weighted_damped_pinv(J, w, lam)
    normals = rng.normal(size=(k, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    G = rng.normal(size=(k, n))
    targets = []
    for j in range(k):
        if not with_targets:
            targets.append([])
            continue
        l, sign = int(rng.integers(0, m // 3)), int(rng.choice([1, -1]))
        targets.append([(l, sign)])
        if consistent:
            G[j] = sign * normals[j] @ J[3 * l : 3 * l + 3] + 0.05 * rng.normal(size=n)
    x_dot_ref = rng.normal(size=m)
    error = 0.01 * rng.normal(size=m)
    gains = np.full(m, 20.0)
    return J, J_star, x_dot_ref, error, gains, G, normals, targets


def _run(J_star, x_dot_ref, error, gains, d, G, normals, targets, **kwargs):
    pairs = VirtualSurfacePairs(d=np.asarray(d, float), G=G, normals=normals, targets=targets)
    return virtual_surface_velocity(J_star, x_dot_ref, error, gains, pairs, D_C, **kwargs)


def test_blend_is_c1_and_spans_the_critical_zone():
    assert smoothstep_blend(D_C, D_C) == 0.0
    assert smoothstep_blend(2 * D_C, D_C) == 0.0
    assert smoothstep_blend(D_C / 2, D_C) == 1.0
    assert smoothstep_blend(-0.01, D_C) == 1.0
    d = np.linspace(0.0, 1.2 * D_C, 1000)
    s = smoothstep_blend(d, D_C)
    assert np.all(np.diff(s) <= 0.0)
    h = 1e-9
    for edge in (D_C / 2, D_C):  # zero slope at both ends (max slope 3 / d_c = 60 1/m)
        slope = (smoothstep_blend(edge + h, D_C) - smoothstep_blend(edge - h, D_C)) / (2 * h)
        assert abs(slope) < 1e-4


def test_identity_when_every_pair_is_beyond_the_critical_distance():
    rng = np.random.default_rng(0)
    J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 12, 14, 3)
    d = np.array([D_C, 0.08, 1.0])
    res = _run(J_star, x_dot_ref, error, gains, d, G, normals, targets)
    assert np.array_equal(res.qdot, J_star @ (x_dot_ref + gains * error))
    assert np.array_equal(res.x_dot_ref_modified, x_dot_ref)
    assert np.array_equal(res.gain_scale, np.ones(12))
    assert not res.active.any() and not res.used_fallback.any()
    assert np.array_equal(res.correction, np.zeros(3))
    empty = _run(J_star, x_dot_ref, error, gains, [], np.zeros((0, 14)), np.zeros((0, 3)), [])
    assert np.array_equal(empty.qdot, J_star @ (x_dot_ref + gains * error))


@pytest.mark.parametrize("edge", [D_C, D_C / 2])
def test_continuity_across_the_zone_edges(edge):
    rng = np.random.default_rng(1)
    for _ in range(20):
        J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 12, 14, 2)
        d_other = rng.uniform(0.0, D_C)
        below = _run(J_star, x_dot_ref, error, gains, [edge - 1e-9, d_other], G, normals, targets)
        above = _run(J_star, x_dot_ref, error, gains, [edge + 1e-9, d_other], G, normals, targets)
        np.testing.assert_allclose(below.qdot, above.qdot, atol=1e-6)
        np.testing.assert_allclose(below.x_dot_ref_modified, above.x_dot_ref_modified, atol=1e-6)


def test_continuity_along_a_sweep_of_distances():
    rng = np.random.default_rng(2)
    J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 12, 14, 1)
    (l, sign) = targets[0][0]
    x_dot_ref[3 * l : 3 * l + 3] -= 0.5 * sign * normals[0]  # approaching
    distances = np.linspace(-0.01, 1.2 * D_C, 4001)  # 15 um steps
    qdots = np.array(
        [_run(J_star, x_dot_ref, error, gains, [d], G, normals, targets).qdot for d in distances]
    )
    jumps = np.linalg.norm(np.diff(qdots, axis=0), axis=1)
    assert jumps.max() < 1e-2 * np.linalg.norm(qdots, axis=1).max()


@pytest.mark.parametrize("shape", [(12, 14), (24, 14)])  # under- and over-constrained
@pytest.mark.parametrize("with_targets", [True, False])
@pytest.mark.parametrize("weighted", [False, True])
def test_no_approaching_normal_velocity_inside_half_the_critical_distance(
    shape, with_targets, weighted
):
    rng = np.random.default_rng(3)
    m, n = shape
    for trial in range(40):
        k = int(rng.integers(1, 5))
        J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(
            rng,
            m,
            n,
            k,
            with_targets=with_targets,
            consistent=trial % 2 == 0,
            weighted=weighted,
            lam=0.05 * (trial % 3),
        )
        x_dot_ref *= 3.0  # fast reference motion
        d = rng.uniform(-0.01, D_C / 2, k)
        d[: k // 2] = rng.uniform(D_C / 2, 1.5 * D_C, k // 2)  # some pairs farther out
        res = _run(J_star, x_dot_ref, error, gains, d, G, normals, targets, restoring_rate=KAPPA)
        v_normal = G @ res.qdot
        inner = d <= D_C / 2
        assert np.all(v_normal[inner] >= -1e-9)
        assert np.all(v_normal[inner] >= KAPPA * (D_C / 2 - d[inner]) - 1e-9)
        assert np.all(np.isfinite(res.qdot))
        if not with_targets:
            np.testing.assert_array_equal(res.correction, 0.0)
            nominal = G @ (J_star @ (x_dot_ref + gains * error))
            needs_help = inner & (nominal < KAPPA * (D_C / 2 - d))
            assert res.used_fallback[needs_help].all()


def test_consistent_under_constrained_pair_is_served_by_redirection_alone():
    rng = np.random.default_rng(4)
    J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 12, 14, 1)
    (l, sign) = targets[0][0]
    G[0] = sign * normals[0] @ J[3 * l : 3 * l + 3]  # exactly a point of descriptor l
    x_dot_ref[3 * l : 3 * l + 3] = -0.5 * sign * normals[0]  # approaching at 0.5 m/s
    error[:] = 0.0
    res = _run(J_star, x_dot_ref, error, gains, [0.01], G, normals, targets)
    assert not res.used_fallback[0]
    assert res.correction[0] > 0.0
    assert G[0] @ res.qdot == pytest.approx(KAPPA * (D_C / 2 - 0.01), rel=1e-9)
    # Only the normal component of the descriptor's reference velocity changed.
    shift = res.x_dot_ref_modified - x_dot_ref
    np.testing.assert_allclose(shift[3 * l : 3 * l + 3], sign * res.correction[0] * normals[0])
    assert np.count_nonzero(shift) <= 3
    # K' = 0 for the redirected descriptor inside d_c / 2, untouched elsewhere.
    expected_scale = np.ones(12)
    expected_scale[3 * l : 3 * l + 3] = 0.0
    np.testing.assert_array_equal(res.gain_scale, expected_scale)


def test_capped_redirect_falls_back_and_keeps_the_property():
    rng = np.random.default_rng(5)
    J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 24, 14, 2)
    x_dot_ref *= 10.0
    d = np.array([0.0, 0.01])
    res = _run(J_star, x_dot_ref, error, gains, d, G, normals, targets, max_redirect_speed=1e-3)
    assert np.all(res.correction <= 1e-3)
    assert res.used_fallback.any()
    assert np.all(G @ res.qdot >= KAPPA * (D_C / 2 - d) - 1e-9)


def test_partial_reduction_between_half_and_full_critical_distance():
    rng = np.random.default_rng(6)
    J, J_star, x_dot_ref, error, gains, G, normals, targets = _instance(rng, 12, 14, 1)
    (l, sign) = targets[0][0]
    G[0] = sign * normals[0] @ J[3 * l : 3 * l + 3]
    x_dot_ref[:] = 0.0
    x_dot_ref[3 * l : 3 * l + 3] = -0.3 * sign * normals[0]
    error[:] = 0.0
    v_nominal = G[0] @ J_star @ x_dot_ref
    assert v_nominal < -0.1  # approaching
    previous = v_nominal
    for d in (0.049, 0.045, 0.0375, 0.03, 0.026):
        s = smoothstep_blend(d, D_C)
        res = _run(J_star, x_dot_ref, error, gains, [d], G, normals, targets)
        v_normal = G[0] @ res.qdot
        assert v_normal == pytest.approx((1.0 - s) * v_nominal, rel=1e-9)
        assert previous < v_normal < 0.0  # reduced, more so closer in, still approaching
        previous = v_normal
    # A separating pair in the zone is left alone.
    res = _run(J_star, -x_dot_ref, error, gains, [0.04], G, normals, targets)
    np.testing.assert_allclose(res.qdot, J_star @ -x_dot_ref, atol=1e-12)


def test_six_row_descriptors_redirect_their_position_rows():
    rng = np.random.default_rng(7)
    m, n = 12, 14
    J = rng.normal(size=(m, n))
    J_star = np.linalg.pinv(J)
    normal = np.array([[0.0, 0.0, 1.0]])
    G = normal @ J[9:12]  # position rows of descriptor 1
    x_dot_ref = np.zeros(m)
    x_dot_ref[9:12] = [0.0, 0.0, -0.2]
    pairs = VirtualSurfacePairs(np.array([0.01]), G, normal, [[(1, 1)]])
    res = virtual_surface_velocity(
        J_star, x_dot_ref, np.zeros(m), np.ones(m), pairs, D_C, rows_per_descriptor=6
    )
    shift = res.x_dot_ref_modified - x_dot_ref
    assert shift[11] > 0.0 and np.count_nonzero(shift) == 1
    assert G[0] @ res.qdot == pytest.approx(KAPPA * (D_C / 2 - 0.01))
    np.testing.assert_array_equal(res.gain_scale, [1.0] * 6 + [0.0] * 6)


def test_gain_scale_and_modified_reference_position():
    gamma = descriptor_gain_scale([0.25, 0.5, 0.0], [[(0, 1)], [(0, -1), (2, 1)], [(1, 1)]], 4)
    np.testing.assert_array_equal(gamma, [0.5, 1.0, 0.5, 1.0])
    p_ref = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    p = np.zeros((2, 3))
    np.testing.assert_allclose(
        modified_reference_position(p_ref, p, [0.5, 1.0]), [[0.5, 0, 0], [0, 2.0, 0]]
    )


def test_rejects_bad_inputs():
    rng = np.random.default_rng(8)
    J, J_star, x_dot_ref, error, gains, G, normals, _ = _instance(rng, 12, 14, 1)
    with pytest.raises(ConfigError, match="redirect targets"):
        _run(J_star, x_dot_ref, error, gains, [0.01], G, normals, [[(4, 1)]])
    with pytest.raises(ConfigError, match="redirect targets"):
        _run(J_star, x_dot_ref, error, gains, [0.01], G, normals, [[(0, 0)]])
    with pytest.raises(ConfigError, match="d_c"):
        virtual_surface_velocity(
            J_star, x_dot_ref, error, gains, VirtualSurfacePairs([0.01], G, normals, [[]]), 0.0
        )
    with pytest.raises(ConfigError, match="pairs"):
        _run(J_star, x_dot_ref, error, gains, [0.01, 0.02], G, normals, [[], []])


def test_single_pair_fallback_is_the_minimal_joint_correction():
    """No redirect target: delta = W^-1 g r / (g^T W^-1 g) (W = I: g r / |g|^2)."""
    rng = np.random.default_rng(9)
    J, J_star, x_dot_ref, error, gains, G, normals, _ = _instance(rng, 12, 14, 1)
    d = 0.01
    nominal = J_star @ (x_dot_ref + gains * error)
    r = KAPPA * (D_C / 2 - d) - G[0] @ nominal
    assert r > 0.0
    res = _run(J_star, x_dot_ref, error, gains, [d], G, normals, [[]])
    assert res.used_fallback[0]
    np.testing.assert_allclose(res.qdot, nominal + G[0] * r / (G[0] @ G[0]), rtol=1e-10)
    w = np.ones(14)
    w[0] = 1e8  # e.g. a joint at its limit in the hybrid
    res_w = _run(J_star, x_dot_ref, error, gains, [d], G, normals, [[]], joint_weights=w)
    g_w = G[0] / w
    np.testing.assert_allclose(res_w.qdot, nominal + g_w * r / (G[0] @ g_w), rtol=1e-10)
    assert abs(res_w.qdot[0] - nominal[0]) < 1e-6 * abs(res.qdot[0] - nominal[0])
    assert G[0] @ res_w.qdot == pytest.approx(KAPPA * (D_C / 2 - d), rel=1e-10)

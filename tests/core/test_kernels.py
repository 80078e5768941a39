"""The compiled kernels (core/_kernels.cpp) against their numpy references."""

import os

import numpy as np
import pytest

from cclik_drake.core import constrained_qp, kernels
from cclik_drake.core.constrained_qp import ConstrainedQpConfig, build_qp, build_qp_reference

pytestmark = pytest.mark.skipif(
    os.environ.get("CCLIK_DRAKE_PURE_PYTHON", "").strip() not in ("", "0"),
    reason="CCLIK_DRAKE_PURE_PYTHON is set: the kernels are off on purpose")


def test_kernels_are_built_by_the_install():
    assert kernels.available, (
        "cclik_drake.core._kernels is missing: `pip install` could not compile "
        "core/_kernels.cpp (is a C++ compiler installed?)")


def _problem(rng, n, m, k, **overrides):
    J = rng.normal(size=(m, n)) * 0.4
    J[:, rng.integers(n)] = 0.0  # a joint no task moves
    q = rng.uniform(-0.5, 0.5, n)
    q_min, q_max = np.full(n, -1.0), np.full(n, 1.0)
    q_min[0], q_max[0] = -np.inf, np.inf  # an unbounded joint
    inputs = dict(J=J, v=rng.normal(size=m), q=q, q_min=q_min, q_max=q_max,
                  q_nominal=q + rng.normal(size=n) * 0.1, qdot_prev=rng.normal(size=n),
                  qdot_max=np.full(n, 3.0), pair_distance=rng.uniform(-0.01, 0.09, k),
                  pair_gradient=rng.normal(size=(k, n)) * 0.3, dt=0.005)
    inputs.update(overrides)
    return inputs


@pytest.mark.parametrize("case", [
    dict(n=14, m=24, k=5), dict(n=14, m=12, k=0), dict(n=7, m=3, k=9),
    dict(n=14, m=24, k=3, qdot_max=None), dict(n=5, m=6, k=2, dt=0.0),
    dict(n=14, m=12, k=4, posture_weight=0.0), dict(n=14, m=12, k=4, damping=0.0),
    dict(n=14, m=24, k=6, collision_deceleration=20.0),
    dict(n=14, m=24, k=6, collision_deceleration=np.inf),
])
def test_build_qp_kernel_equals_the_numpy_reference(case):
    rng = np.random.default_rng(len(str(case)))
    config = ConstrainedQpConfig()
    for name in ("posture_weight", "damping", "collision_deceleration"):
        if name in case:
            setattr(config, name, case.pop(name))
    for _ in range(5):
        x = _problem(rng, **case)
        native = build_qp(config, **x)
        reference = build_qp_reference(config, **x)
        for name in native._fields:
            a, b = getattr(native, name), getattr(reference, name)
            assert a.shape == b.shape, name
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)


def test_build_qp_kernel_rejects_non_finite_kinematics():
    """NaN kinematics raise LinAlgError (the controller then commands zero velocity; the
    reference's LAPACK factorisation may instead pass the NaN on, with the same end)."""
    x = _problem(np.random.default_rng(1), n=6, m=9, k=1)
    x["J"][2, 3] = np.nan
    with pytest.raises(np.linalg.LinAlgError):
        build_qp(ConstrainedQpConfig(), **x)
    try:
        reference = build_qp_reference(ConstrainedQpConfig(), **x)
    except np.linalg.LinAlgError:
        return
    assert not np.isfinite(reference.H).all()


def test_kernel_checks_shapes():
    x = _problem(np.random.default_rng(2), n=6, m=9, k=2)
    with pytest.raises(ValueError, match="v"):
        constrained_qp.build_qp(ConstrainedQpConfig(), **{**x, "v": np.zeros(4)})

"""A toy method added through the README's "Adding a method" path alone: one Method
subclass, one register_method call; no other module edited."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.core.methods import (
    METHOD_NAMES,
    Method,
    MethodConfig,
    StepInput,
    StepResult,
    clik_step,
    method_names,
    register_method,
    unregister_method,
)
from cclik_drake.core.methods.base import EMPTY_HISTORY, unredirected
from cclik_drake.exceptions import ConfigError
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik
from cclik_drake.systems.controllers import make_controller
from tests.test_constrained_clik import _neutral_targets, _run_static


class JacobianTranspose(Method):
    """q̇ = α Jᵀ (ẋ_r + K e): the Jacobian-transpose CLIK, no constraint."""

    name = "toy_transpose"

    def __init__(self, alpha: float = 2.0) -> None:
        self.alpha = alpha

    def solve(self, config, x, inp, history) -> StepResult:
        v = x.x_dot_ref + x.gains * x.error
        return StepResult(qdot=self.alpha * x.J.T @ v, w=np.ones(x.J.shape[1]),
                          history=EMPTY_HISTORY, damping=0.0, **unredirected(x))


@pytest.fixture
def toy():
    method = register_method(JacobianTranspose())
    yield method
    unregister_method(method.name)


def _input(n=3, m=2) -> StepInput:
    J = np.arange(m * n, dtype=float).reshape(m, n) / 10
    return StepInput(q=np.zeros(n), q_min=-np.ones(n), q_max=np.ones(n), J=J,
                     x_dot_ref=np.array([0.1, 0.0]), error=np.array([0.0, 0.01]),
                     gains=np.full(m, 10.0), pair_keys=(), pair_distance=np.zeros(0),
                     pair_gradient=np.zeros((0, n)), pair_normal=np.zeros((0, 3)),
                     pair_targets=[], num_checked_pairs=0, dt=0.005,
                     qdot_max=np.full(n, 0.01))


def test_toy_method_runs_in_clik_step_with_the_default_velocity_limit(toy):
    assert toy.name in method_names() and toy.name not in METHOD_NAMES
    inp = _input()
    result = clik_step(MethodConfig(name=toy.name), inp)
    raw = 2.0 * inp.J.T @ (inp.x_dot_ref + inp.gains * inp.error)
    assert np.abs(raw).max() > 0.01  # the limit acts: saturation, then the re-solve
    assert np.all(np.abs(result.qdot) <= 0.01 + 1e-12)
    assert np.isfinite(result.qdot).all()


def test_unregistered_name_is_rejected():
    with pytest.raises(ConfigError, match="unknown method name 'toy_transpose'"):
        MethodConfig(name="toy_transpose").validate()


def test_toy_method_runs_in_the_controller(toy):
    config = ConstrainedClikConfig(num_tasks=4, method=MethodConfig(name=toy.name))
    clik = make_constrained_clik(config=config)
    assert type(make_controller(config=config)).__name__ == "ConstrainedClik"
    targets = _neutral_targets(clik)
    targets[0] += np.array([0.0, 0.0, -0.02])  # lower the waist 2 cm
    data, _ = _run_static(clik, targets, 0.5)
    first, last = (np.linalg.norm(data["task_error"][k].reshape(-1, 3), axis=1).max()
                   for k in (1, -1))  # row 0 precedes the first update
    assert first > 0.015 and last < 0.75 * first
    assert data["counters"][-1, 0] > 0  # steps taken

"""A toy method added through the README's "Adding a method" path alone: one config
dataclass and one Method subclass, one register_method call; no other module edited.

The toy's config has its own parameter (alpha); it is loaded from YAML by tag and by
name, set by ``--set`` and run by clik_step, the ConstrainedClik system and ``retarget``.
"""

# No ``from __future__ import annotations`` here: Drake's YAML loader reads the field
# types of the toy's config dataclass.

from dataclasses import dataclass

import numpy as np
import pytest

from cclik_drake.cli import main
from cclik_drake.core.methods import (
    METHOD_NAMES,
    Method,
    MethodConfig,
    MethodParams,
    StepInput,
    StepResult,
    clik_step,
    method_names,
    register_method,
    select_method,
    unregister_method,
)
from cclik_drake.core.methods.base import EMPTY_HISTORY, require, unredirected
from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.run_record import RunRecord
from cclik_drake.scenario import Scenario, apply_setting, load_scenario
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik
from cclik_drake.systems.controllers import make_controller
from tests.test_constrained_clik import _neutral_targets, _run_static


@dataclass
class ToyTransposeMethod(MethodParams):
    """The toy's own config: the step size of its Jacobian-transpose step."""

    alpha: float = 2.0

    def validate(self) -> None:
        """Raises ConfigError unless alpha > 0."""
        super().validate()
        require(self.alpha > 0, "toy alpha > 0", self.alpha)


class JacobianTranspose(Method):
    """q̇ = α Jᵀ (ẋ_r + K e): the Jacobian-transpose CLIK, no constraint."""

    name = "toy_transpose"
    config_class = ToyTransposeMethod

    def solve(self, config: ToyTransposeMethod, x, inp, history) -> StepResult:
        v = x.x_dot_ref + x.gains * x.error
        return StepResult(qdot=config.alpha * x.J.T @ v, w=np.ones(x.J.shape[1]),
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


def _scenario_file(tmp_path, method_yaml: str):
    path = tmp_path / "toy.yaml"
    path.write_text(f"clik:\n  num_tasks: 4\n  method: {method_yaml}\n")
    return path


def test_toy_method_runs_in_clik_step_with_the_default_velocity_limit(toy):
    assert toy.name in method_names() and toy.name not in METHOD_NAMES
    inp = _input()
    inp = inp._replace(qdot_max=None)
    raw = inp.J.T @ (inp.x_dot_ref + inp.gains * inp.error)
    # By name: the config's defaults (alpha = 2); its own config: its alpha.
    assert np.allclose(clik_step(MethodConfig(name=toy.name), inp).qdot, 2.0 * raw)
    assert np.allclose(clik_step(ToyTransposeMethod(alpha=0.5), inp).qdot, 0.5 * raw)
    limited = clik_step(ToyTransposeMethod(), _input())
    assert np.abs(2.0 * raw).max() > 0.01  # the limit acts: saturation, then the re-solve
    assert np.all(np.abs(limited.qdot) <= 0.01 + 1e-12)
    assert np.isfinite(limited.qdot).all()


def test_toy_config_is_validated(toy):
    with pytest.raises(ConfigError, match="toy alpha > 0"):
        ToyTransposeMethod(alpha=-1.0).validate()
    with pytest.raises(ConfigError, match="clik.damping"):
        ToyTransposeMethod(clik=type(ToyTransposeMethod().clik)(damping=-1.0)).validate()


def test_unregistered_name_and_tag_are_rejected(tmp_path):
    with pytest.raises(ConfigError, match="unknown method name 'toy_transpose'"):
        MethodConfig(name="toy_transpose").validate()
    with pytest.raises(ConfigError, match="belongs to no registered method"):
        _ = ToyTransposeMethod().name
    path = _scenario_file(tmp_path, "!ToyTransposeMethod {alpha: 3.0}")
    with pytest.raises(InputFileError, match=r"unknown tag !ToyTransposeMethod; expected one "
                                             r"of !ClikMethod, .*!HybridMethod"):
        load_scenario(path)


def test_toy_config_loads_from_yaml_by_tag(toy, tmp_path):
    path = _scenario_file(tmp_path, "!ToyTransposeMethod {alpha: 3.0, clik: {gains: 10}}")
    scenario = load_scenario(path)
    method = scenario.clik.method
    assert type(method) is ToyTransposeMethod and method.name == "toy_transpose"
    assert method.alpha == 3.0 and method.clik.gains == 10.0
    assert ToyTransposeMethod().alpha == 2.0  # defaults untouched
    bad = _scenario_file(tmp_path, "!ToyTransposeMethod {alpha: -3.0}")
    with pytest.raises(InputFileError, match="toy alpha > 0"):
        load_scenario(bad)
    typo = _scenario_file(tmp_path, "!ToyTransposeMethod {alpah: 3.0}")
    with pytest.raises(InputFileError, match="unknown key 'alpah'; close matches: alpha"):
        load_scenario(typo)


def test_toy_method_loads_by_name_with_its_defaults(toy, tmp_path):
    scenario = load_scenario(_scenario_file(tmp_path, "{name: toy_transpose}"))
    assert type(scenario.clik.method) is MethodConfig
    assert scenario.clik.method.resolve() == ToyTransposeMethod()


def test_toy_parameter_is_set_by_set(toy):
    scenario = Scenario()
    apply_setting(scenario, "clik.method.clik.gains=12")
    apply_setting(scenario, "clik.method.name=toy_transpose")
    assert type(scenario.clik.method) is ToyTransposeMethod  # the by-name form has no alpha
    assert scenario.clik.method.clik.gains == 12.0  # the shared parameters are kept
    apply_setting(scenario, "clik.method.alpha=1")
    assert scenario.clik.method.alpha == 1.0 and isinstance(scenario.clik.method.alpha, float)
    with pytest.raises(ConfigError, match="did you mean alpha"):
        apply_setting(scenario, "clik.method.alpah=1")
    # A toy named by code (the by-name form) takes --set of its own field too.
    scenario = Scenario()
    scenario.clik.method.name = "toy_transpose"
    apply_setting(scenario, "clik.method.alpha=0.5")
    assert scenario.clik.method == ToyTransposeMethod(alpha=0.5)
    # And back to a built-in method: its own config, with the shared clik kept.
    back = select_method(scenario.clik.method, "hybrid")
    assert back.name == "hybrid" and back.clik == scenario.clik.method.clik


def test_toy_method_runs_in_the_controller(toy):
    config = ConstrainedClikConfig(num_tasks=4, method=ToyTransposeMethod(alpha=2.0))
    clik = make_constrained_clik(config=config)
    assert type(make_controller(config=config)).__name__ == "ConstrainedClik"
    targets = _neutral_targets(clik)
    targets[0] += np.array([0.0, 0.0, -0.02])  # lower the waist 2 cm
    data, _ = _run_static(clik, targets, 0.5)
    first, last = (np.linalg.norm(data["task_error"][k].reshape(-1, 3), axis=1).max()
                   for k in (1, -1))  # row 0 precedes the first update
    assert first > 0.015 and last < 0.75 * first
    assert data["counters"][-1, 0] > 0  # steps taken


def test_toy_method_runs_through_retarget(toy, tmp_path):
    out = tmp_path / "run.npz"
    assert main(["retarget", "default", "--out", str(out), "--duration", "0.1",
                 "--no-progress", "--tasks", "4", "--method", "toy_transpose",
                 "--set", "clik.method.alpha=1.5"]) == 0
    params = RunRecord.load(out).params["clik"]["method"]
    assert params["name"] == "toy_transpose" and params["alpha"] == 1.5
    assert RunRecord.load(out).method == "toy_transpose"

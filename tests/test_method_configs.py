"""The two forms of ``clik.method``: a method's own config chosen by YAML tag, and the
by-name form MethodConfig; their translation, ``--set`` paths and errors."""

# No ``from __future__ import annotations`` here: a dataclass below is loaded by Drake.

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from cclik_drake.controller_config import (
    DRAKE_DIFFIK,
    ConstrainedClikConfig,
    DrakeDiffIkMethod,
    all_method_names,
)
from cclik_drake.core.methods import (
    METHOD_NAMES,
    ClikConfig,
    HybridMethod,
    Method,
    MethodConfig,
    MethodParams,
    WeightingMethod,
    method_config_class,
    method_config_classes,
    method_params,
    register_method,
    register_method_config,
    select_method,
    unregister_method,
)
from cclik_drake.exceptions import ConfigError, InputFileError
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario, apply_setting, load_scenario, scenario_to_dict

TAGS = {"clik": "ClikMethod", "weighting": "WeightingMethod",
        "gradient_projection": "GradientProjectionMethod",
        "virtual_surface": "VirtualSurfaceMethod", "hybrid": "HybridMethod",
        "constrained_qp": "ConstrainedQpMethod", "drake_diffik": "DrakeDiffIkMethod"}


def _load(tmp_path, method_yaml: str) -> Scenario:
    path = tmp_path / "s.yaml"
    path.write_text(f"clik:\n  method: {method_yaml}\n")
    return load_scenario(path)


def test_every_method_has_a_tag_named_after_its_config_class():
    assert all_method_names() == (*METHOD_NAMES, DRAKE_DIFFIK)
    assert {name: method_config_class(name).__name__ for name in all_method_names()} == TAGS
    assert method_config_classes()[-1] is DrakeDiffIkMethod
    field_type = ConstrainedClikConfig.__dataclass_fields__["method"].type
    assert MethodConfig in field_type.__args__ and HybridMethod in field_type.__args__


@pytest.mark.parametrize("name", list(TAGS))
def test_tag_form_loads_as_the_methods_own_config(tmp_path, name):
    scenario = _load(tmp_path, f"!{TAGS[name]} {{clik: {{gains: 7}}}}")
    method = scenario.clik.method
    assert type(method) is method_config_class(name) and method.name == name
    assert method.clik.gains == 7.0
    # The by-name form of the same method resolves to the same config.
    by_name = _load(tmp_path, f"{{name: {name}, clik: {{gains: 7}}}}").clik.method
    assert type(by_name) is MethodConfig and by_name.resolve() == method


def test_old_by_name_form_loads_unchanged_and_resolves(tmp_path):
    scenario = _load(tmp_path, "{name: hybrid, weighting: {rho: 0.5}, "
                               "hybrid_critical_distance: 0.02, "
                               "constrained_qp: {damping: 0.03}, "
                               "virtual_surface: {restoring_rate: 5.0}}")
    spec = scenario.clik.method
    assert type(spec) is MethodConfig and spec.name == "hybrid"
    assert spec.constrained_qp.damping == 0.03  # every built-in section kept
    own = method_params(spec)
    assert own == HybridMethod(weighting=dataclasses.replace(spec.weighting),
                               virtual_surface=dataclasses.replace(spec.virtual_surface),
                               hybrid_critical_distance=0.02)
    assert own.weighting is not spec.weighting  # a copy
    # The params of RUN.npz keep the by-name form's dict.
    assert scenario_to_dict(scenario)["clik"]["method"] == dataclasses.asdict(spec)


def test_tag_form_in_params_and_yaml_dump(tmp_path):
    scenario = _load(tmp_path, "!HybridMethod {weighting: {rho: 0.5}}")
    plain = scenario_to_dict(scenario)["clik"]["method"]
    assert plain["name"] == "hybrid" and plain["weighting"]["rho"] == 0.5
    assert "constrained_qp" not in plain
    text = yaml_dump_typed(scenario.clik)
    assert "!HybridMethod" in text
    assert yaml_load_typed(schema=ConstrainedClikConfig, data=text) == scenario.clik


def test_unknown_tag_and_name_name_the_valid_choices(tmp_path):
    with pytest.raises(InputFileError, match=r"unknown tag !Hybrid; expected one of "
                                             r"!ClikMethod, .*!DrakeDiffIkMethod, or no tag"):
        _load(tmp_path, "!Hybrid {}")
    with pytest.raises(InputFileError, match=r"unknown method name 'hybird'; expected one of "
                                             r"clik, .*, constrained_qp, drake_diffik"):
        _load(tmp_path, "{name: hybird}")
    with pytest.raises(InputFileError, match=r"unknown key 'constrained_qp'.*valid keys of "
                                             r"HybridMethod: clik, weighting"):
        _load(tmp_path, "!HybridMethod {constrained_qp: {damping: 0.1}}")
    with pytest.raises(InputFileError, match="hybrid_critical_distance > 0"):
        _load(tmp_path, "!HybridMethod {hybrid_critical_distance: -1}")


def test_set_paths_on_the_by_name_form_work_as_before():
    scenario = Scenario()
    assert type(scenario.clik.method) is MethodConfig
    apply_setting(scenario, "clik.method.constrained_qp.damping=0.02")
    apply_setting(scenario, "clik.method.weighting.rho=0.5")
    apply_setting(scenario, "clik.method.name=hybrid")
    apply_setting(scenario, "clik.method.hybrid_critical_distance=0.03")
    spec = scenario.clik.method
    assert type(spec) is MethodConfig and spec.name == "hybrid"
    assert (spec.constrained_qp.damping, spec.weighting.rho,
            spec.hybrid_critical_distance) == (0.02, 0.5, 0.03)
    apply_setting(scenario, "clik.method.name=drake_diffik")
    assert type(scenario.clik.method) is MethodConfig
    scenario.validate()
    # An unknown name waits for validate, as a YAML name does.
    apply_setting(scenario, "clik.method.name=nope")
    with pytest.raises(ConfigError, match="unknown method name 'nope'; expected one of"):
        scenario.validate()
    with pytest.raises(ConfigError, match="expected str"):
        apply_setting(scenario, "clik.method.name=3")


def test_set_paths_on_a_tagged_config(tmp_path):
    scenario = _load(tmp_path, "!HybridMethod {weighting: {rho: 0.5}, clik: {gains: 9}}")
    apply_setting(scenario, "clik.method.hybrid_critical_distance=0.03")
    apply_setting(scenario, "clik.method.weighting.alpha=40")
    apply_setting(scenario, "clik.method.name=weighting")
    spec = scenario.clik.method
    assert type(spec) is WeightingMethod
    assert (spec.weighting.rho, spec.weighting.alpha, spec.clik.gains) == (0.5, 40.0, 9.0)
    with pytest.raises(ConfigError, match="clik.method has no field 'constrained_qp'"):
        apply_setting(scenario, "clik.method.constrained_qp.damping=0.1")
    with pytest.raises(ConfigError, match="unknown method name 'nope'"):
        apply_setting(scenario, "clik.method.name=nope")
    with pytest.raises(ConfigError, match="expected str"):
        apply_setting(scenario, "clik.method.name=3")
    with pytest.raises(ConfigError, match="group of settings"):
        apply_setting(scenario, "clik.method=hybrid")
    with pytest.raises(ConfigError, match="cannot rename a !WeightingMethod config"):
        spec.name = "hybrid"


def test_select_method_keeps_what_it_can():
    by_name = MethodConfig(weighting=dataclasses.replace(MethodConfig().weighting, rho=0.1))
    switched = select_method(by_name, "weighting")
    assert type(switched) is MethodConfig and switched.name == "weighting"
    assert switched.weighting.rho == 0.1 and by_name.name == "constrained_qp"
    own = select_method(HybridMethod(clik=ClikConfig(gains=3.0)), "virtual_surface")
    assert own.name == "virtual_surface" and own.clik.gains == 3.0
    same = HybridMethod()
    assert select_method(same, "hybrid") is same


@pytest.mark.parametrize("name", ["hybrid", "constrained_qp"])
def test_tag_and_name_forms_run_identically(tmp_path, name):
    settings = {"hybrid": "weighting: {rho: 0.5}, hybrid_critical_distance: 0.03",
                "constrained_qp": "constrained_qp: {damping: 0.02}"}[name]
    runs = []
    for method in (f"{{name: {name}, {settings}}}", f"!{TAGS[name]} {{{settings}}}"):
        path = tmp_path / "s.yaml"
        path.write_text(f"duration: 0.3\nclik:\n  num_tasks: 8\n  method: {method}\n")
        runs.append(run_scenario(load_scenario(path)).record)
    by_name, tagged = runs
    for key in ("q", "x", "pair_distance", "w_diag", "clamp_count"):
        a, b = getattr(by_name, key), getattr(tagged, key)
        assert a is not None and np.array_equal(a, b), key


@dataclass
class _Other(MethodParams):
    """A config class for the registry checks."""


class _Dummy(Method):
    name = "dummy_for_registry"


def test_registry_rejects_taken_names_and_tags():
    with pytest.raises(ConfigError, match="cannot register a method named 'hybrid': taken"):
        register_method_config("hybrid", _Other)
    with pytest.raises(ConfigError, match="tag !HybridMethod.*taken by method 'hybrid'"):
        register_method_config("other", HybridMethod)
    with pytest.raises(ConfigError, match="must be a MethodParams dataclass"):
        register_method_config("other", ClikConfig)
    register_method(_Dummy())
    try:
        assert method_config_class("dummy_for_registry").__name__ == "DummyForRegistryMethod"
        assert type(select_method(Scenario().clik.method, "dummy_for_registry")) is MethodConfig
    finally:
        unregister_method("dummy_for_registry")
    assert "dummy_for_registry" not in all_method_names()


def test_bench_names_drake_diffik_as_the_config_does():
    from cclik_drake.bench import common

    assert common._DRAKE_DIFFIK == DRAKE_DIFFIK

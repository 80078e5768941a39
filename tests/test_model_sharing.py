"""A run loads its robot model once: the reference scaling, the settling controller, the
controller and the monitors share it; only the servo plant (a plant of the scenario
diagram) parses the model file again, from the description already loaded."""

from __future__ import annotations

import pytest

import cclik_drake.robot_builder as robot_builder
import cclik_drake.robot_description as robot_description
from cclik_drake.robot_builder import discover_pairs
from cclik_drake.runner import run_scenario
from cclik_drake.scenario import Scenario, resolve_robot_model


@pytest.mark.parametrize(("method", "servo", "parses"), [
    ("hybrid", False, 1), ("constrained_qp", True, 2), ("drake_diffik", False, 1),
    ("drake_diffik", True, 2)])
def test_a_run_parses_the_model_once_plus_the_servo_plant(monkeypatch, method, servo,
                                                          parses):
    scenario = Scenario()
    scenario.clik.method.name = method
    scenario.servo.enabled = servo
    scenario.duration = 0.05
    discover_pairs(robot_description.load_robot_description(resolve_robot_model(scenario)))
    parsed, read = [], []
    parse, load = robot_builder._parse, robot_description.load_robot_description
    monkeypatch.setattr(robot_builder, "_parse",
                        lambda *args: parsed.append(1) or parse(*args))
    monkeypatch.setattr(robot_description, "load_robot_description",
                        lambda *args, **kw: read.append(1) or load(*args, **kw))
    run_scenario(scenario)
    assert len(parsed) == parses
    assert len(read) == 1

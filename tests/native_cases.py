"""Random controller inputs for comparing the compiled steps with the numpy updates
(tests/test_native_qp_step.py, tests/test_native_hybrid_step.py)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from cclik_drake.core import kernels
from cclik_drake.core.methods import MethodConfig
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik

# Chest centre, a point the hands reach into (pairs at and inside the safety distance) [m].
CHEST = np.array([0.04, 0.0, 0.97])


def native_cases(clik, rng, count, *, near_lower: bool = True):
    """Random poses around neutral, references pulling the hands into the chest (pairs
    inside the critical distance and penetrating), poses on and beyond joint limits (with
    ``near_lower`` another joint just above its lower limit), and references with
    non-finite entries."""
    robot = clik.robot
    n, nt = robot.plant.num_positions(), len(clik.task_names)
    lower = np.where(np.isfinite(robot.q_lower), robot.q_lower, -1.0)
    upper = np.where(np.isfinite(robot.q_upper), robot.q_upper, 1.0)
    wrists = [i for i, name in enumerate(clik.task_names) if "wrist" in name]
    for case in range(count):
        q = np.clip(robot.q_neutral + rng.normal(size=n) * 0.4, lower, upper)
        if case % 4 == 1:  # at a joint limit, and near another one
            if near_lower:
                j, i = rng.choice(n, size=2, replace=False)
                q[i] = lower[i] + 1e-3 * (upper[i] - lower[i])
            else:
                j = rng.integers(n)
            q[j] = upper[j]
        context = clik.kinematics.robot_diagram.CreateDefaultContext()
        clik.kinematics.set_positions(context, q)
        x = clik.kinematics.task_positions(context)
        x_ref = x + rng.normal(size=x.shape) * 0.05
        if case % 2 == 0:
            x_ref[wrists] = CHEST + rng.normal(size=(len(wrists), 3)) * 0.03
        x_dot_ref = rng.normal(size=3 * nt) * 0.5
        x_ref = x_ref.reshape(-1)
        if case % 5 == 3:
            x_ref[3 * rng.integers(nt)] = np.nan  # a descriptor held
        if case % 5 == 4:
            x_dot_ref[3 * rng.integers(nt) + 1] = np.inf  # a feed-forward dropped
        yield q, rng.normal(size=n), x_ref, x_dot_ref


def compiled_and_numpy(monkeypatch, method: str, **config):
    """(compiled, numpy) controllers of the same method and config: the second built with
    the kernels off. The compiled one asks Drake for every pair, as the numpy update does,
    unless ``closed_form_distances`` says otherwise (the closed forms are compared with
    Drake's numbers in tests/test_closed_form_witnesses.py)."""
    config.setdefault("closed_form_distances", False)

    def make():
        return make_constrained_clik(config=ConstrainedClikConfig(
            method=MethodConfig(name=method), **config))
    compiled = make()
    monkeypatch.setattr(kernels, "native", None)
    reference = make()
    monkeypatch.undo()
    assert compiled._native_step is not None or compiled._native_paper_step is not None
    assert reference._native_step is None and reference._native_paper_step is None
    return compiled, reference


_DIAGRAMS: dict[int, object] = {}


def controller_simulator(clik):
    """A Simulator of a diagram holding ``clik`` alone (built once per controller), and
    the controller's context in it."""
    diagram = _DIAGRAMS.get(id(clik))
    if diagram is None:
        builder = DiagramBuilder()
        builder.AddSystem(clik)
        diagram = _DIAGRAMS[id(clik)] = builder.Build()
    simulator = Simulator(diagram)
    return simulator, clik.GetMyMutableContextFromRoot(simulator.get_mutable_context())

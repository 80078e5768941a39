"""The compiled update of the paper's methods (core/_kernels.cpp: PaperControllerStep)
against the numpy update it replaces (ConstrainedClik._update, clik_step), through the
system's ports, for hybrid (eq 24 with the W of eqs 9-23) and its sub-cases."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.core import kernels
from cclik_drake.core.methods import MethodConfig
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik
from tests.native_cases import CHEST, compiled_and_numpy, controller_simulator, native_cases

pytestmark = pytest.mark.skipif(not kernels.available,
                                reason="the compiled kernels are off or missing")

OUTPUTS = ("commanded_position", "commanded_velocity", "task_error", "pair_distance",
           "weights", "counters")


def _controllers(monkeypatch, method="hybrid", **config):
    """(compiled, numpy) controllers of the same config."""
    return compiled_and_numpy(monkeypatch, method, **config)


def _history(clik, context):
    return (context.get_discrete_state(clik._history_H_index).get_value().copy(),
            context.get_discrete_state(clik._history_P_index).get_value().copy())


def _step(clik, q, qdot_prev, x_ref, x_dot_ref, history):
    """One update through the ports of a built diagram: the controller's output values
    and its Δ-rule history after it."""
    simulator, context = controller_simulator(clik)
    clik.get_reference_position_input_port().FixValue(context, x_ref)
    clik.get_reference_velocity_input_port().FixValue(context, x_dot_ref)
    if clik.config.feedback_from_measured:  # closed on a measured q near the state's
        q_measured = np.clip(q + 1e-3, clik.robot.q_lower, clik.robot.q_upper)
        clik.get_measured_state_input_port().FixValue(
            context, np.concatenate([q_measured, np.zeros(q.size)]))
    clik.set_initial_positions(context, q)
    context.get_mutable_discrete_state(clik._qdot_index).SetFromVector(qdot_prev)
    context.get_mutable_discrete_state(clik._history_H_index).SetFromVector(history[0])
    context.get_mutable_discrete_state(clik._history_P_index).SetFromVector(history[1])
    simulator.AdvanceTo(0.5 * clik.period)  # the update at t = 0, only that one
    out = {name: clik.GetOutputPort(name).Eval(context).copy() for name in OUTPUTS}
    assert out["counters"][0] == 1
    return out, _history(clik, context)


def _previous_history(reference, q, x_ref, x_dot_ref, rng):
    """The history a numpy step leaves at a pose near q (so the Δ rules compare against
    a real previous step; a case with an even seed starts without history)."""
    n = q.size
    empty = (np.zeros(1 + n), np.zeros(reference._np * (1 + n)))
    if rng.integers(2) == 0:
        return empty
    q_before = q - rng.normal(size=n) * 0.01
    q_before = np.clip(q_before, reference.robot.q_lower, reference.robot.q_upper)
    _, history = _step(reference, q_before, np.zeros(n), x_ref, x_dot_ref, empty)
    return history


def _compare(a, b, history_a, history_b):
    """The outputs and histories of a compiled (a) and a numpy (b) step.

    The two differ only in summation order (BLAS, LAPACK and scipy's NNLS against plain
    loops and a Householder NNLS): ~1e-16 relative per operation, amplified by the
    conditioning of what is solved. Eq 8's Cholesky solves are well conditioned (λ = 0.05
    bounds them), as are the redirect speeds' small programs: q̇ (up to ~10 rad/s) to
    1e-9 rad/s. The virtual surface's joint-space fallback (counted in counters[2]) is not:
    it solves its least-distance program in x = R μ, R the Cholesky factor of
    M + diag(M_jj (1 − s_j)/s_j), whose entries span ~10 orders of magnitude for a pair
    just entering d_c, and numpy's own answer there carries ~1e-7 relative error
    (x = −r/r_n of the NNLS residual; seen 2.6e-7 rad/s in q̇): 1e-6 rad/s for those
    steps. q = q_prev + Δt q̇ (Δt = 5 ms) to Δt times that; the task error (one
    subtraction of the same forward kinematics) to 1e-12 m; W (1 to 1e10) and the history
    |∂H/∂q|, |∂P/∂q| (up to ~1e12), elementwise formulas of the same inputs, relatively to
    1e-12; the distances (Drake's, read the same way), the counters and the history's
    valid flags exactly.
    """
    qdot_atol = 1e-9
    for name, atol, rtol in (("commanded_position", 0.005 * qdot_atol, 0),
                             ("commanded_velocity", qdot_atol, 0),
                             ("task_error", 1e-12, 0), ("weights", 0, 1e-12)):
        np.testing.assert_allclose(a[name], b[name], rtol=rtol, atol=atol, err_msg=name)
    np.testing.assert_array_equal(a["pair_distance"], b["pair_distance"])
    np.testing.assert_array_equal(a["counters"][:3], b["counters"][:3])
    _compare_history(history_a, history_b, 1e-12)


@pytest.mark.parametrize(("method", "config"), [
    ("hybrid", {}), ("hybrid", {"num_tasks": 4}), ("hybrid", {"joint_velocity_limit_scale": 0.0}),
    ("hybrid", {"joint_velocity_limit_scale": 0.3, "num_tasks": 4}),
    ("hybrid", {"joint_velocity_limit_scale": 0.3}),
    ("hybrid", {"feedback_from_measured": True}),
    ("weighting", {"joint_velocity_limit_scale": 0.3}), ("virtual_surface", {}), ("clik", {}),
])
def test_compiled_update_equals_the_numpy_update(monkeypatch, method, config):
    compiled, reference = _controllers(monkeypatch, method, **config)
    rng = np.random.default_rng(11)
    inside = native_fallbacks = limited = native = 0
    cases = 24
    for q, qdot_prev, x_ref, x_dot_ref in native_cases(compiled, rng, cases):
        history = _previous_history(reference, q, x_ref, x_dot_ref, rng)
        deferred = compiled.native_deferrals
        a, history_a = _step(compiled, q, qdot_prev, x_ref, x_dot_ref, history)
        b, history_b = _step(reference, q, qdot_prev, x_ref, x_dot_ref, history)
        _compare(a, b, history_a, history_b)
        if compiled.native_deferrals == deferred:  # the kernel computed it
            native += 1
            native_fallbacks += int(a["counters"][2])
        inside += int((a["pair_distance"] < 0.025).sum())
        if compiled._qdot_max is not None:
            limited += bool(np.any(np.abs(a["commanded_velocity"])
                                   >= compiled._qdot_max * (1 - 1e-9)))
    assert inside > 10  # the cases do bring pairs inside the critical distance
    # The kernel computed most cases itself (it defers the badly scaled least-distance
    # programs of the joint-space fallback, where numpy's own answer depends on its
    # rounding), including some where the fallback acts.
    assert native >= cases // 3, native
    if method in ("hybrid", "virtual_surface"):
        assert native_fallbacks > 0
    if 0 < config.get("joint_velocity_limit_scale", 1.0) <= 0.3:
        assert limited > cases // 4, limited  # the speed limit binds in many

def test_interchangeable_step_by_step_along_a_trajectory(monkeypatch):
    """200 steps (1 s) of a reference that drives both hands through the chest (pairs
    inside d_c, penetrating, the fallback acting) and out again, with a velocity limit
    and a held descriptor now and then. The compiled controller runs on; before each
    step the numpy one is given the compiled one's whole discrete state (q, q̇, W, the
    Δ-rule history: one layout), and the two steps agree as in the single-step test.
    (Left to run on their own the two drift apart: the Δ rules of eqs 10 and 16 compare
    |∂H/∂q| and |∂P/∂q| with the previous step's, and where a joint is nearly at rest a
    rounding-level change flips the rule; the numpy update alone drifts as much when
    only its Jacobians' rounding changes.)"""
    compiled, reference = _controllers(monkeypatch, "hybrid", joint_velocity_limit_scale=0.5)
    nt = len(compiled.task_names)
    wrists = [i for i, name in enumerate(compiled.task_names) if "wrist" in name]
    context = compiled.kinematics.robot_diagram.CreateDefaultContext()
    compiled.kinematics.set_positions(context, compiled.robot.q_neutral)
    x0 = compiled.kinematics.task_positions(context)
    sim_a, ctx_a = controller_simulator(compiled)
    sim_b, ctx_b = controller_simulator(reference)
    inside = 0
    for step in range(200):
        t = step * compiled.period
        x_ref = x0.copy()
        phase = np.sin(np.pi * t)  # 0 → 1 → 0: into the chest and back out
        x_ref[wrists] = (1 - phase) * x0[wrists] + phase * (CHEST + [0.05, 0.0, 0.0])
        x_ref = x_ref.reshape(-1)
        if step % 37 == 5:
            x_ref[3 * (step % nt)] = np.nan
        x_dot_ref = np.zeros(3 * nt)
        sim_b.get_mutable_context().SetTime(sim_a.get_context().get_time())
        ctx_b.get_mutable_discrete_state().SetFrom(ctx_a.get_discrete_state())
        outs = []
        for clik, simulator, ctx in ((compiled, sim_a, ctx_a), (reference, sim_b, ctx_b)):
            clik.get_reference_position_input_port().FixValue(ctx, x_ref)
            clik.get_reference_velocity_input_port().FixValue(ctx, x_dot_ref)
            simulator.AdvanceTo(t + 0.5 * clik.period)
            outs.append(({name: clik.GetOutputPort(name).Eval(ctx).copy() for name in OUTPUTS},
                         _history(clik, ctx)))
        (a, history_a), (b, history_b) = outs
        assert a["counters"][0] == step + 1
        _compare(a, b, history_a, history_b)
        inside += int((a["pair_distance"] < 0.025).sum())
    assert inside > 50


def _compare_history(history_a, history_b, rtol):
    """The Δ-rule histories: the valid flags exactly; each row's |∂H/∂q| or |∂P_j/∂q|
    to ``rtol`` of the row's largest entry (an entry that is 0 up to rounding, e.g.
    1e-18 against 0 for a joint outside the pair's chains, is compared at that scale)."""
    n1 = history_a[0].size
    for x, y in zip(history_a, history_b, strict=True):
        x, y = x.reshape(-1, n1), y.reshape(-1, n1)
        np.testing.assert_array_equal(x[:, 0], y[:, 0])
        scale = np.abs(y[:, 1:]).max(axis=1, keepdims=True)
        assert np.all(np.abs(x[:, 1:] - y[:, 1:]) <= rtol * scale), (x, y)


def test_non_finite_kinematics_defer_to_numpy(monkeypatch):
    """A NaN joint position (Drake's SetPositions refuses one, so the kernel is called
    directly) is clik_step's non-finite input: the kernel defers the step to numpy, whose
    guard commands zero velocity."""
    compiled, _ = _controllers(monkeypatch)
    n, nt, np_ = compiled._n, len(compiled.task_names), compiled._np
    q = compiled.robot.q_neutral.copy()
    q[3] = np.nan
    empty = np.empty(0)
    flags, *rest = compiled._native_paper_step.step(
        q, np.zeros(3 * nt), np.zeros(3 * nt), empty, empty, empty, empty, empty,
        np.zeros(1 + n), np.zeros(np_ * (1 + n)))
    assert flags & kernels.native.DEFER and all(x is None for x in rest)
    assert kernels.native.PaperControllerStep.last_deferral() == "non-finite input"


def test_both_entry_points_agree(monkeypatch):
    """PaperControllerStep.step (the close pairs as arrays, any order) and step_query
    (Drake's query made in the kernel, as the controller calls it) compute the same
    update."""
    compiled, _ = _controllers(monkeypatch)
    kin, n, nt = compiled.kinematics, compiled._n, len(compiled.task_names)
    context = kin.robot_diagram.CreateDefaultContext()
    q = compiled.robot.q_neutral + 0.05
    kin.set_positions(context, q)
    x_ref = kin.task_positions(context).reshape(-1) + 0.02
    x_dot_ref = np.zeros(3 * nt)
    history = (np.zeros(1 + n), np.zeros(compiled._np * (1 + n)))
    distance = np.empty(compiled._np)
    a = [np.empty(n), np.empty(n), np.empty(3 * nt), np.empty(n), np.empty(1 + n),
         np.empty(compiled._np * (1 + n))]
    flags = compiled._native_paper_step.step_query(
        q, x_ref, x_dot_ref, kin.query_object(context), compiled._pair_queries, 0.15, 0.15,
        *history, *a[:3], distance, *a[3:])
    a = [flags, *a]
    _, active, swapped, p_ACa, nhat, close = compiled._pair_queries.query_at(
        q, kin.query_object(context), 0.15, 0.15)
    assert len(active) > 3
    b = compiled._native_paper_step.step(  # any order: step sorts by pair index
        q, x_ref, x_dot_ref, active[::-1], swapped[::-1], p_ACa[::-1], nhat[::-1],
        close[::-1], *history)
    assert a[0] == b[0] and not a[0] & kernels.native.DEFER, \
        kernels.native.PaperControllerStep.last_deferral()
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(distance, np.minimum(kin.all_distances(context), 0.15))


def test_pure_python_selects_the_numpy_update():
    """CCLIK_DRAKE_PURE_PYTHON=1 turns the kernels off: hybrid runs the numpy update."""
    import os
    import subprocess
    import sys

    code = ("from cclik_drake.core.methods import MethodConfig\n"
            "from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, "
            "make_constrained_clik\n"
            "c = make_constrained_clik(config=ConstrainedClikConfig("
            "method=MethodConfig(name='hybrid')))\n"
            "print(c._native_paper_step is None)\n")
    env = dict(os.environ, CCLIK_DRAKE_PURE_PYTHON="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "True"


@pytest.mark.parametrize("change", [
    {"delta_rule": "predicted_motion"}, {"max_damping": 0.1}, {"damping": 0.0},
])
def test_unsupported_configs_use_the_numpy_update(change):
    config = MethodConfig(name="hybrid")
    if "delta_rule" in change:
        config.weighting.delta_rule = change["delta_rule"]
    else:
        for key, value in change.items():
            setattr(config.clik, key, value)
    clik = make_constrained_clik(config=ConstrainedClikConfig(method=config))
    assert clik._native_paper_step is None


def test_compiled_least_distance_equals_the_numpy_program():
    """The kernel's least-distance program (NNLS, polish) against
    core/virtual_surface.py: _least_distance on random feasible and infeasible ones.
    The kernel answers None where numpy does (infeasible) and, to defer to numpy, where
    the program is badly scaled or a decision is within a factor 10 of its threshold."""
    from cclik_drake.core.virtual_surface import _least_distance

    rng = np.random.default_rng(5)
    solved = deferred = infeasible = 0
    for trial in range(300):
        p, n = int(rng.integers(1, 8)), int(rng.integers(1, 6))
        G = rng.normal(size=(p, n)) * 10.0 ** rng.uniform(-1, 1, size=(p, 1))
        h = rng.normal(size=p)
        if trial % 5 == 0 and p >= 2:  # two opposite rows that cannot both hold
            G[1] = -G[0]
            h[:2] = 1.0
        x = _least_distance(G, h)
        y = kernels.native.least_distance(G, h)
        if x is None:
            infeasible += 1
            assert y is None, trial
        elif y is None:
            deferred += 1
        else:
            solved += 1
            np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-12 * np.abs(x).max(),
                                       err_msg=str(trial))
    assert solved > 150 and infeasible > 30 and deferred < 15, (solved, infeasible, deferred)


def test_compiled_nnls_equals_scipy():
    """The kernel's Lawson-Hanson NNLS against scipy.optimize.nnls: the same residual
    E u − f (unique, the projection of f onto the cone of E's columns) and, where E has
    full column rank (u unique), the same u."""
    from scipy.optimize import nnls

    rng = np.random.default_rng(9)
    for _ in range(200):
        M, N = int(rng.integers(1, 9)), int(rng.integers(1, 9))
        E = rng.normal(size=(M, N)) * 10.0 ** rng.uniform(-2, 2, size=(1, N))
        f = rng.normal(size=M)
        u, _ = nnls(E, f)
        u_native = kernels.native.nnls(E, f)
        assert u_native is not None and (u_native >= 0).all()
        np.testing.assert_allclose(E @ u_native - f, E @ u - f, rtol=0, atol=1e-10)
        if N <= M:
            np.testing.assert_allclose(u_native, u, rtol=1e-8, atol=1e-12 * np.abs(u).max())

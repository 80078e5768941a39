"""The compiled constrained_qp update (core/_kernels.cpp: QpControllerStep) against the
numpy update it replaces (ConstrainedClik._update_qp), through the system's ports."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

from cclik_drake.core import kernels
from cclik_drake.core.methods import MethodConfig
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik
from tests.native_cases import compiled_and_numpy, controller_simulator, native_cases

pytestmark = pytest.mark.skipif(not kernels.available,
                                reason="the compiled kernels are off or missing")



def _controllers(monkeypatch, **config):
    """(compiled, numpy) controllers of the same config."""
    return compiled_and_numpy(monkeypatch, "constrained_qp", **config)


def _step(clik, q, qdot_prev, x_ref, x_dot_ref):
    """One update through the ports of a built diagram; the controller's output values."""
    simulator, context = controller_simulator(clik)
    clik.get_reference_position_input_port().FixValue(context, x_ref)
    clik.get_reference_velocity_input_port().FixValue(context, x_dot_ref)
    clik.set_initial_positions(context, q)
    context.get_mutable_discrete_state(clik._qdot_index).SetFromVector(qdot_prev)
    simulator.AdvanceTo(0.5 * clik.period)  # the update at t = 0, only that one
    out = {name: clik.GetOutputPort(name).Eval(context).copy()
           for name in ("commanded_position", "commanded_velocity", "task_error", "weights",
                        "pair_distance", "counters")}
    assert out["counters"][0] == 1
    return out


@pytest.mark.parametrize("config", [
    {}, {"num_tasks": 8}, {"joint_velocity_limit_scale": 0.0},
    {"joint_velocity_limit_scale": 0.3, "num_tasks": 8},
])
def test_compiled_update_equals_the_numpy_update(monkeypatch, config):
    compiled, reference = _controllers(monkeypatch, **config)
    rng = np.random.default_rng(7)
    close = clamped = 0
    for q, qdot_prev, x_ref, x_dot_ref in native_cases(compiled, rng, 16, near_lower=False):
        a = _step(compiled, q, qdot_prev, x_ref, x_dot_ref)
        b = _step(reference, q, qdot_prev, x_ref, x_dot_ref)
        # DAQP's own tolerances (primal 1e-6) leave the two builds' velocities on an
        # active bound apart by up to ~1e-9 rad/s; everything else agrees to rounding.
        for name, atol in (("commanded_position", 1e-10), ("commanded_velocity", 1e-8),
                           ("task_error", 1e-12)):
            np.testing.assert_allclose(a[name], b[name], rtol=0, atol=atol, err_msg=name)
        np.testing.assert_array_equal(a["pair_distance"], b["pair_distance"])
        np.testing.assert_array_equal(a["counters"][:3], b["counters"][:3])
        close += int((a["pair_distance"] < 0.06).sum())
        clamped += int(a["counters"][1])
    assert close > 10  # the cases do bring pairs within the influence distance
    if config.get("joint_velocity_limit_scale", 1.0) > 0:
        assert clamped == 0  # the QP's bounds hold the limits; nothing to clamp


def test_non_finite_kinematics_command_zero_velocity(monkeypatch):
    """A NaN joint position (Drake's SetPositions refuses one, so the kernel is called
    directly) commands q̇ = 0 and reports a failed, non-finite step, as the numpy update
    does after build_qp's LinAlgError."""
    compiled, _ = _controllers(monkeypatch)
    n, nt = compiled.robot.plant.num_positions(), len(compiled.task_names)
    q = compiled.robot.q_neutral.copy()
    q[3] = np.nan
    empty = np.empty(0)
    _, qdot, _, flags = compiled._native_step.step(
        q, np.zeros(n), np.zeros(3 * nt), np.zeros(3 * nt), empty, empty, empty, empty, empty)
    assert flags & kernels.native.FAILED and flags & kernels.native.NON_FINITE_STEP
    np.testing.assert_array_equal(qdot[np.arange(n) != 3], 0.0)


def test_vendored_daqp_equals_the_daqp_package():
    """core/_kernels.cpp links DAQP from third_party/daqp; it solves as the package does,
    hard and (for an infeasible problem) with soft rows."""
    rng = np.random.default_rng(3)
    for trial in range(40):
        n, k = 14, int(rng.integers(0, 6))
        J = rng.normal(size=(20, n))
        H = J.T @ J + 1e-4 * np.eye(n)
        f = rng.normal(size=n)
        A = rng.normal(size=(k, n))
        lower = np.concatenate([-np.full(n, 2.0), rng.uniform(-0.5, 0.5, k)])
        upper = np.concatenate([np.full(n, 2.0), np.full(k, np.inf)])
        if trial % 4 == 3 and k >= 2:  # two opposite rows that cannot both hold
            A[1] = -A[0]
            lower[n:n + 2] = 1.0
        for soft in (False, True):
            sense = np.zeros(n + k, dtype=np.intc)
            sense[n:] = 8 if soft else 0
            x, _, flag, _ = daqp.solve(H, f, A, upper, lower, sense)
            x_native, flag_native = kernels.native.solve_qp(H, f, A, upper, lower, soft)
            assert (flag >= 1) == (flag_native >= 1)
            if flag >= 1:
                np.testing.assert_allclose(x_native, x, rtol=0, atol=1e-9)


# -- the one-pair queries of the compiled step (QpControllerStep.step_query) ------------------

def test_segment_distance_equals_dense_sampling_and_hand_cases():
    segment_distance = kernels.native.segment_distance
    rng = np.random.default_rng(11)
    t = np.linspace(0.0, 1.0, 401)
    for trial in range(60):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        if trial % 5 == 1:
            p1 = p0.copy()  # a point
        if trial % 5 == 2:
            q1 = q0 + (p1 - p0) * 0.5  # parallel segments
        P = p0 + t[:, None] * (p1 - p0)
        Q = q0 + t[:, None] * (q1 - q0)
        sampled = np.linalg.norm(P[:, None] - Q[None], axis=2).min()
        d = segment_distance(p0, p1, q0, q1)
        assert d <= sampled + 1e-12
        assert d >= sampled - 0.01 * np.linalg.norm(np.concatenate([p1 - p0, q1 - q0]))
    x, y, z = np.eye(3)
    assert segment_distance(-x, x, -y + z, y + z) == pytest.approx(1.0)  # crossing, 1 apart
    assert segment_distance(-x, x, 2 * x + y, 3 * x + y) == pytest.approx(np.sqrt(2.0))
    assert segment_distance(-x, x, -x + 2 * y, x + 2 * y) == pytest.approx(2.0)  # parallel
    assert segment_distance(x, x, 2 * x, 2 * x) == pytest.approx(1.0)  # two points


def test_bounding_capsules_contain_their_shapes():
    from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, HalfSpace, Sphere

    from cclik_drake.systems.robot_kinematics import bounding_capsule

    rng = np.random.default_rng(5)
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cube = rng.uniform(-1.0, 1.0, size=(4000, 3))
    shapes = {
        "box": (Box(0.1, 0.4, 0.2), cube * [0.05, 0.2, 0.1]),
        "ellipsoid": (Ellipsoid(0.05, 0.3, 0.12), u * [0.05, 0.3, 0.12]),
        "cylinder": (Cylinder(0.04, 0.3), np.c_[u[:, :2] * 0.04 / np.linalg.norm(
            u[:, :2], axis=1, keepdims=True), cube[:, 2] * 0.15]),
        "capsule": (Capsule(0.04, 0.3), u * 0.04 + np.c_[0 * cube[:, :2], cube[:, 2] * 0.15]),
        "sphere": (Sphere(0.07), u * 0.07),
    }
    for name, (shape, points) in shapes.items():
        end_0, end_1, r = bounding_capsule(shape)
        for point in points:
            gap = kernels.native.segment_distance(end_0, end_1, point, point)
            assert gap <= r + 1e-12, name
    assert bounding_capsule(HalfSpace())[2] == np.inf


@pytest.mark.parametrize("name,model", [("asimo", None), ("unitree_h1", "unitree_h1"),
                                        ("unitree_g1", "unitree_g1")])
def test_pair_bounds_never_exceed_drakes_distances(name, model):
    """The capsule bound of every pair is below Drake's signed distance at random poses
    (a pair the bound skips is certainly beyond the query distance)."""
    from cclik_drake.paths import robots_dir

    if model is not None and not robots_dir().is_dir():
        pytest.skip(f"shared robots not found at {robots_dir()} (set CCLIK_ROBOTS_DIR)")
    clik = make_constrained_clik(model_path=model, config=ConstrainedClikConfig(
        method=MethodConfig(name="constrained_qp")))
    robot, kin = clik.robot, clik.kinematics
    lower = np.where(np.isfinite(robot.q_lower), robot.q_lower, -1.0)
    upper = np.where(np.isfinite(robot.q_upper), robot.q_upper, 1.0)
    context = kin.robot_diagram.CreateDefaultContext()
    rng = np.random.default_rng(2)
    slack, within = [], 0
    for _ in range(60 if name == "asimo" else 15):
        q = rng.uniform(lower, upper)
        kin.set_positions(context, q)
        exact = kin.all_distances(context)
        bound = clik._pair_queries.bounds(kernels.native.body_poses(q, *kin._tree))
        assert np.all(bound <= exact), (name, np.max(bound - exact))
        slack.append(exact - bound)
        within += int((bound < 0.06).sum())
    finite = np.concatenate(slack)
    assert within > 0 and np.isfinite(finite).mean() > 0.5  # the bounds are not all -inf


@pytest.mark.parametrize("method,config", [("constrained_qp", {}),
                                           ("constrained_qp", {"num_tasks": 8}),
                                           ("hybrid", {}), ("hybrid", {"num_tasks": 8})])
def test_one_pair_queries_equal_the_broad_phase_query(method, config):
    """The compiled steps' one-pair queries and Drake's broad-phase query give the same
    step (constrained_qp's QpControllerStep, hybrid's PaperControllerStep)."""
    one_by_one = make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name=method), **config))
    broad = make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name=method), **config))
    assert one_by_one._pair_queries is not None
    broad._pair_queries = broad.kinematics.pair_queries(-1)  # always the broad phase
    rng = np.random.default_rng(8)
    close = 0
    for q, qdot_prev, x_ref, x_dot_ref in native_cases(one_by_one, rng, 16, near_lower=False):
        a = _step(one_by_one, q, qdot_prev, x_ref, x_dot_ref)
        b = _step(broad, q, qdot_prev, x_ref, x_dot_ref)
        for key in a:
            if key != "counters":
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        np.testing.assert_array_equal(a["counters"][:3], b["counters"][:3])
        close += int((a["pair_distance"] < 0.06).sum())
        assert broad.native_deferrals == one_by_one.native_deferrals
    assert close > 10


@pytest.mark.parametrize("max_single", [16, -1])
def test_pair_queries_equal_the_python_reading_of_drakes_query(max_single):
    """PairQueries.query_at (one-pair queries, or the broad phase for max_single -1)
    gives what RobotKinematics.close_pairs reads from Drake's broad-phase query, when it
    asks Drake for every pair (closed_forms off)."""
    clik = make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name="constrained_qp")))
    kin = clik.kinematics
    queries = kin.pair_queries(max_single)
    assert queries.closed_forms
    queries.closed_forms = False
    context = kin.robot_diagram.CreateDefaultContext()
    rng = np.random.default_rng(9)
    found = 0
    for q, *_ in native_cases(clik, rng, 24, near_lower=False):
        kin.set_positions(context, q)
        for reach in (0.06, 0.15):
            d, active, swapped, p_ACa, nhat, close = queries.query_at(
                q, kin.query_object(context), reach, reach)
            expected = kin.close_pairs(context, jacobian_distance=reach, max_distance=reach)
            np.testing.assert_array_equal(d, np.minimum(expected[0], reach))
            order = np.argsort(active, kind="stable")
            np.testing.assert_array_equal(active[order], expected[1])
            np.testing.assert_array_equal(swapped[order].astype(bool), expected[2])
            np.testing.assert_array_equal(p_ACa[order], np.reshape(expected[3], (-1, 3)))
            np.testing.assert_array_equal(nhat[order], np.reshape(expected[4], (-1, 3)))
            np.testing.assert_array_equal(close[order], expected[5])
            found += len(active)
    assert found > 20

"""Smoothness and speed metrics of a run against hand computations on small q arrays."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.metrics import joint_speed_excess, velocity_chatter

DT = 0.01  # [s] 100 Hz


def _t(n: int) -> np.ndarray:
    return DT * np.arange(n)


def test_chatter_counts_sign_flips_above_the_threshold_on_both_sides():
    # Joint 0: q̇ = +1, -1, +1, 0 rad/s -> flips at joint-steps 0 and 1 (the last pair
    # ends at 0 rad/s). Joint 1: ±0.4 rad/s flips, but below 0.5 rad/s: not chatter.
    # Joint 2: +2, -0.3, +2: the middle speed is below the threshold on one side.
    q = np.array([[0.00, 0.000, 0.000],
                  [0.01, 0.004, 0.020],
                  [0.00, 0.000, 0.017],
                  [0.01, 0.004, 0.037],
                  [0.01, 0.000, 0.037]])
    flips, steps = velocity_chatter(_t(5), q)
    assert (flips, steps) == (2, 3 * 3)


def test_chatter_threshold_is_strict_and_configurable():
    q = np.array([[0.0], [0.005], [0.0]])  # q̇ = +0.5, -0.5 rad/s: exactly at 0.5
    assert velocity_chatter(_t(3), q) == (0, 1)
    assert velocity_chatter(_t(3), q, threshold=0.49) == (1, 1)


def test_chatter_of_a_smooth_sine_is_zero_and_short_runs_have_no_joint_steps():
    t = np.arange(0.0, 2.0, 0.005)
    q = np.sin(2 * np.pi * t)[:, None] * np.ones((1, 4))  # sign changes, but smooth
    assert velocity_chatter(t, q) == (0, 4 * (t.size - 2))
    assert velocity_chatter(t[:2], q[:2]) == (0, 0)


def test_joint_speed_excess_by_hand():
    q = np.array([[0.0, 0.0], [0.02, 0.001], [0.05, 0.002]])  # q̇ = (2, 0.1), (3, 0.1)
    assert joint_speed_excess(_t(3), q, np.array([2.5, 1.0])) == (1, pytest.approx(1.2))
    assert joint_speed_excess(_t(3), q, np.array([3.0, np.inf])) == (0, pytest.approx(1.0))


def _record(q: np.ndarray):
    from cclik_drake.run_record import RunRecord

    n = q.shape[0]
    return RunRecord(t=_t(n), q=q, joint_names=[f"j{i}" for i in range(q.shape[1])],
                     task_names=[], x_ref=np.zeros((n, 0, 3)), x=np.zeros((n, 0, 3)),
                     pair_names=[], pair_distance=np.zeros((n, 0)),
                     step_time_s=np.full(n, 1e-4), method="clik", model_path="m",
                     motion_path="synthetic:x", params={})


def test_rms_joint_acceleration_and_run_metrics_by_hand():
    from cclik_drake.metrics import rms_joint_acceleration, run_metrics

    # q̇ = +1, -1, +1 rad/s -> q̈ = -200, +200 rad/s² (joint 0); joint 1 at rest.
    q = np.array([[0.0, 0.3], [0.01, 0.3], [0.0, 0.3], [0.01, 0.3]])
    record = _record(q)
    assert rms_joint_acceleration(record) == pytest.approx(np.sqrt(200.0 ** 2 / 2))
    m = run_metrics(record, v_limit=np.array([0.8, 1.0]))
    assert (m["velocity_flips"], m["velocity_joint_steps"]) == (2, 4)
    assert m["velocity_chatter_per_1000"] == pytest.approx(500.0)
    assert m["joint_speed_violations"] == 3 and m["max_speed_ratio"] == pytest.approx(1.25)
    assert run_metrics(record)["joint_speed_violations"] is None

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

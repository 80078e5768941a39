"""Tests of the embedded synthetic default motion."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.clip import MotionClip
from cclik_drake.motion.default_motion import (
    DEFAULT_MOTION_NAME,
    JOINT_NAMES,
    PARENTS,
    _keyframe_states,
    _smooth_interpolate,
    default_motion_clip,
)

EXPECTED_NAMES = ("waist", "neck", "left_shoulder", "right_shoulder", "left_elbow",
                  "right_elbow", "left_wrist", "right_wrist")


@pytest.fixture(scope="module")
def clip() -> MotionClip:
    return default_motion_clip()


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distance of points p from segments a-b, all (N, 3)."""
    ab = b - a
    s = np.clip(np.einsum("ni,ni->n", p - a, ab) / np.einsum("ni,ni->n", ab, ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def test_structure(clip: MotionClip) -> None:
    assert DEFAULT_MOTION_NAME == "default"
    assert clip.joint_names == EXPECTED_NAMES == JOINT_NAMES
    assert clip.parents == PARENTS == (-1, 0, 1, 1, 2, 3, 4, 5)
    assert clip.source == "synthetic:default"
    assert clip.rig == "synthetic"
    assert clip.frame_time == pytest.approx(1.0 / 60.0)
    assert clip.positions.shape == (721, 8, 3)
    assert np.all(np.isfinite(clip.positions))


def test_duration_and_frame_rate() -> None:
    full = default_motion_clip()
    assert full.duration == pytest.approx(12.0)
    short = default_motion_clip(duration=2.5)
    assert short.num_frames == 151 and short.duration == pytest.approx(2.5)
    np.testing.assert_allclose(short.positions, full.positions[:151], atol=1e-12)
    slow = default_motion_clip(frame_rate=30.0)
    assert slow.num_frames == 361
    np.testing.assert_allclose(slow.positions, full.positions[::2], atol=1e-12)
    longer = default_motion_clip(duration=13.0)
    assert longer.num_frames == 781
    # After the end the final neutral pose is held.
    np.testing.assert_allclose(longer.positions[721:], longer.positions[720:721].repeat(60, 0))
    for bad in ({"frame_rate": 0.0}, {"frame_rate": float("nan")}, {"duration": -1.0},
                {"duration": float("inf")}):
        with pytest.raises(ConfigError):
            default_motion_clip(**bad)


def test_constant_segment_lengths(clip: MotionClip) -> None:
    lengths = clip.bone_lengths()
    assert np.ptp(lengths, axis=0).max() < 1e-9
    by_name = dict(zip(clip.joint_names, lengths[0], strict=True))
    assert by_name["neck"] == pytest.approx(0.50)
    assert by_name["left_elbow"] == pytest.approx(0.29)
    assert by_name["right_wrist"] == pytest.approx(0.26)
    assert by_name["left_shoulder"] == pytest.approx(by_name["right_shoulder"])


def test_human_proportions_and_axes(clip: MotionClip) -> None:
    p0 = clip.positions[0]
    names = clip.joint_names
    waist, neck = p0[names.index("waist")], p0[names.index("neck")]
    assert waist[2] == pytest.approx(1.0, abs=0.05)
    assert neck[2] > waist[2] + 0.4  # z up
    for left, right in (("left_shoulder", "right_shoulder"), ("left_elbow", "right_elbow"),
                        ("left_wrist", "right_wrist")):
        assert p0[names.index(left)][1] > 0.1 > -0.1 > p0[names.index(right)][1]
    # Facing +x: during the boxing phase the fists are in front of the chest.
    guard = clip.positions[int(0.9 * 60)]
    assert guard[names.index("left_wrist")][0] > guard[names.index("neck")][0] + 0.1
    jab = clip.positions[int(1.15 * 60)]
    assert jab[names.index("left_wrist")][0] > 0.5


def test_smooth(clip: MotionClip) -> None:
    p = clip.positions
    second = np.abs(np.diff(p, n=2, axis=0))
    # < 0.02 m per frame^2 at 60 Hz, i.e. accelerations below 72 m/s^2.
    assert second.max() < 0.02
    speed = np.linalg.norm(np.diff(p, axis=0), axis=2) / clip.frame_time
    assert speed.max() < 6.0  # [m/s]
    # No acceleration jumps: the frame-to-frame change of the second difference stays
    # well below the second difference itself (a C1-only curve would jump by about it).
    third = np.abs(np.diff(p, n=3, axis=0))
    assert third.max() < 0.5 * second.max()


def test_interpolation_is_c2_and_interpolates() -> None:
    times, states = _keyframe_states()
    np.testing.assert_allclose(_smooth_interpolate(times, states, times), states, atol=1e-12)
    # One-sided finite differences of value, velocity and acceleration agree at a knot.
    knot = times[5]
    h = 1e-4
    t = knot + h * np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])
    y = _smooth_interpolate(times, states, t)
    v_left, v_right = (y[3] - y[2]) / h, (y[4] - y[3]) / h
    np.testing.assert_allclose(v_left, v_right, atol=0.05)
    a_left = (y[3] - 2 * y[2] + y[1]) / h**2
    a_right = (y[5] - 2 * y[4] + y[3]) / h**2
    np.testing.assert_allclose(a_left, a_right, atol=1.0)
    # Holds stay holds: equal neighbouring keyframes give a constant segment.
    hold = _smooth_interpolate(times, states, np.linspace(times[0], times[1], 20))
    np.testing.assert_allclose(hold, np.repeat(states[:1], 20, axis=0), atol=1e-12)


def test_hands_come_close_to_torso_and_each_other(clip: MotionClip) -> None:
    p = clip.positions
    names = clip.joint_names
    waist, neck = p[:, names.index("waist")], p[:, names.index("neck")]
    lw, rw = p[:, names.index("left_wrist")], p[:, names.index("right_wrist")]
    to_axis = np.minimum(_segment_distance(lw, waist, neck), _segment_distance(rw, waist, neck))
    assert to_axis.min() < 0.10
    between = np.linalg.norm(lw - rw, axis=1)
    assert between.min() < 0.10
    # Close encounters happen in several phases, not in one accidental frame.
    close_times = clip.times[between < 0.10]
    assert np.ptp(close_times) > 5.0
    # ... but the wrists never pass through the performer's own spine.
    assert to_axis.min() > 0.05


def test_torso_twist_range(clip: MotionClip) -> None:
    p = clip.positions
    names = clip.joint_names
    across = p[:, names.index("left_shoulder")] - p[:, names.index("right_shoulder")]
    yaw = np.degrees(np.arctan2(-across[:, 0], across[:, 1]))  # 0 when facing +x
    assert yaw.max() > 60.0 and yaw.min() < -60.0
    assert np.all(np.abs(yaw) <= 90.0)

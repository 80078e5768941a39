"""Tests of cclik_drake.motion.scaling: per-segment scaling to the robot's link lengths."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.descriptors import DESCRIPTORS, SEGMENTS
from cclik_drake.motion.scaling import (
    RobotDimensions,
    heading_alignment,
    scale_to_robot,
    trunk_scale,
)

I = {name: i for i, name in enumerate(DESCRIPTORS)}

ROBOT = RobotDimensions({
    "waist": [0.0, 0.0, 0.75], "neck": [0.0, 0.0, 1.15],
    "left_shoulder": [0.0, 0.22, 1.10], "right_shoulder": [0.0, -0.22, 1.10],
    "left_elbow": [0.0, 0.24, 0.86], "right_elbow": [0.0, -0.24, 0.86],
    "left_wrist": [0.05, 0.25, 0.62], "right_wrist": [0.05, -0.25, 0.62],
})


def _human(num_frames: int = 50, seed: int = 3) -> np.ndarray:
    """A rigid human facing +y at frame 0 (left = -x), walking and waving [m]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0, num_frames)
    rest = {
        "waist": (0, 0, 1.0), "neck": (0, 0, 1.5),
        "left_shoulder": (-0.18, 0, 1.45), "right_shoulder": (0.18, 0, 1.45),
        "left_elbow": (-0.2, 0, 1.15), "right_elbow": (0.2, 0, 1.15),
        "left_wrist": (-0.2, 0.05, 0.9), "right_wrist": (0.2, 0.05, 0.9),
    }
    out = np.zeros((num_frames, len(DESCRIPTORS), 3))
    out[:, I["waist"]] = np.stack([0.1 * t, 0.5 * t, 1.0 + 0.02 * np.sin(6 * t)], axis=1)
    for parent, child in SEGMENTS:
        base = np.subtract(rest[child], rest[parent])
        wobble = 0.3 * np.sin(np.outer(t, rng.uniform(1, 3, 3)) + rng.uniform(0, 6, 3))
        direction = base / np.linalg.norm(base) + wobble
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        out[:, I[child]] = out[:, I[parent]] + np.linalg.norm(base) * direction
    return out


def test_robot_dimensions():
    assert ROBOT.trunk_length == pytest.approx(0.40)
    assert ROBOT.segment_length("neck", "left_shoulder") == pytest.approx(np.hypot(0.22, 0.05))
    assert set(ROBOT.segment_lengths) == set(SEGMENTS)
    np.testing.assert_allclose(ROBOT.forward, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        ROBOT.neutral_positions["waist"][0] = 1.0


@pytest.mark.parametrize("positions", [
    {d: [0.0, 0.0, 0.0] for d in DESCRIPTORS[:-1]},
    {**{d: [0.0, 0.0, float(i)] for i, d in enumerate(DESCRIPTORS)}, "head": [0, 0, 2]},
    {**{d: [0.0, 0.0, float(i)] for i, d in enumerate(DESCRIPTORS)}, "neck": [0, 0]},
    {**{d: [0.0, 0.0, float(i)] for i, d in enumerate(DESCRIPTORS)}, "neck": [0, 0, np.nan]},
    {d: [0.0, 0.0, 1.0] for d in DESCRIPTORS},  # waist == neck
])
def test_robot_dimensions_validation(positions):
    with pytest.raises(ConfigError):
        RobotDimensions(positions)


@pytest.mark.parametrize("align_heading", [True, False])
def test_segment_lengths_are_the_robots_in_every_frame(align_heading):
    out = scale_to_robot(_human(), ROBOT, align_heading=align_heading)
    for parent, child in SEGMENTS:
        lengths = np.linalg.norm(out[:, I[child]] - out[:, I[parent]], axis=1)
        np.testing.assert_allclose(lengths, ROBOT.segment_length(parent, child), rtol=1e-12)


def test_directions_follow_the_human():
    human = _human()
    out = scale_to_robot(human, ROBOT, align_heading=False)
    for parent, child in SEGMENTS:
        h = human[:, I[child]] - human[:, I[parent]]
        r = out[:, I[child]] - out[:, I[parent]]
        np.testing.assert_allclose(r / np.linalg.norm(r, axis=1, keepdims=True),
                                   h / np.linalg.norm(h, axis=1, keepdims=True), atol=1e-12)


def test_waist_starts_at_the_robot_and_moves_scaled():
    human = _human()
    s = trunk_scale(human, ROBOT)
    assert s == pytest.approx(0.40 / 0.50)
    out = scale_to_robot(human, ROBOT, align_heading=False)
    np.testing.assert_allclose(out[0, I["waist"]], ROBOT.neutral_positions["waist"])
    np.testing.assert_allclose(out[:, I["waist"]] - out[0, I["waist"]],
                               s * (human[:, I["waist"]] - human[0, I["waist"]]), atol=1e-12)


def test_heading_alignment_turns_the_human_to_face_forward():
    human = _human()  # faces about +y
    R = heading_alignment(human, ROBOT)
    facing = np.cross(human[0, I["left_shoulder"]] - human[0, I["right_shoulder"]], [0, 0, 1])
    facing[2] = 0.0
    assert facing[1] > 0.9 * np.linalg.norm(facing)
    np.testing.assert_allclose(R @ (facing / np.linalg.norm(facing)), [1.0, 0.0, 0.0],
                               atol=1e-12)
    np.testing.assert_allclose(R[2], [0.0, 0.0, 1.0])  # about the vertical only
    out = scale_to_robot(human, ROBOT)
    forward = np.cross(out[0, I["left_shoulder"]] - out[0, I["right_shoulder"]], [0, 0, 1])
    forward /= np.linalg.norm(forward)
    np.testing.assert_allclose(forward[:2] / np.linalg.norm(forward[:2]), [1.0, 0.0],
                               atol=1e-12)
    # The walk along human +y (and a bit of +x) becomes robot +x (and a bit of -y).
    displacement = out[-1, I["waist"]] - out[0, I["waist"]]
    expected = trunk_scale(human, ROBOT) * (R @ (human[-1, I["waist"]] - human[0, I["waist"]]))
    np.testing.assert_allclose(displacement, expected, atol=1e-12)
    assert displacement[0] > 0.3 and displacement[1] < 0


def test_degenerate_segments_never_produce_nan():
    human = _human(10)
    human[0, I["left_elbow"]] = human[0, I["left_shoulder"]]  # zero upper arm in frame 0
    human[4, I["right_wrist"]] = human[4, I["right_elbow"]]  # zero forearm in frame 4
    # (moving the elbow also moves nothing else: wrists keep their own positions)
    out = scale_to_robot(human, ROBOT, align_heading=False)
    assert np.all(np.isfinite(out))
    neutral = (ROBOT.neutral_positions["left_elbow"] - ROBOT.neutral_positions["left_shoulder"])
    np.testing.assert_allclose(out[0, I["left_elbow"]] - out[0, I["left_shoulder"]], neutral,
                               atol=1e-12)
    previous = out[3, I["right_wrist"]] - out[3, I["right_elbow"]]
    np.testing.assert_allclose(out[4, I["right_wrist"]] - out[4, I["right_elbow"]], previous,
                               atol=1e-12)


def test_single_frame():
    out = scale_to_robot(_human(1), ROBOT)
    assert out.shape == (1, 8, 3)
    np.testing.assert_allclose(out[0, I["waist"]], ROBOT.neutral_positions["waist"])


@pytest.mark.parametrize("human", [
    np.zeros((5, 7, 3)), np.zeros((0, 8, 3)), np.full((2, 8, 3), np.nan),
    np.zeros((3, 8, 3)),  # waist == neck: no trunk to scale by
])
def test_bad_human_input(human):
    with pytest.raises(ConfigError):
        scale_to_robot(human, ROBOT)

"""Tests of cclik_drake.motion.clip: the MotionClip container and the text-file helper."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError, InputFileError, JointMapError
from cclik_drake.motion.clip import MotionClip, close_matches_hint, read_text_file


def _clip(num_frames: int = 5, frame_time: float = 0.1) -> MotionClip:
    rng = np.random.default_rng(0)
    return MotionClip(
        joint_names=("Hips", "LeftShoulder", "LeftElbow"),
        parents=(-1, 0, 1),
        positions=rng.normal(size=(num_frames, 3, 3)),
        frame_time=frame_time,
        source="synthetic:test",
        rig="synthetic",
    )


def test_properties():
    clip = _clip(5, 0.1)
    assert clip.num_frames == 5
    assert clip.num_joints == 3
    assert clip.duration == pytest.approx(0.4)
    np.testing.assert_allclose(clip.times, [0.0, 0.1, 0.2, 0.3, 0.4])
    assert clip.joint_index("LeftElbow") == 2
    np.testing.assert_array_equal(clip.joint_positions("Hips"), clip.positions[:, 0])


def test_positions_are_read_only_copies():
    data = np.zeros((2, 1, 3))
    clip = MotionClip(("a",), (-1,), data, 0.1)
    data[0, 0, 0] = 5.0
    assert clip.positions[0, 0, 0] == 0.0
    with pytest.raises(ValueError):
        clip.positions[0, 0, 0] = 1.0


def test_bone_lengths():
    positions = np.array([[[0, 0, 0], [0, 0, 2], [0, 3, 2]]], dtype=float)
    clip = MotionClip(("a", "b", "c"), (-1, 0, 1), positions, 0.1)
    np.testing.assert_allclose(clip.bone_lengths(), [[0.0, 2.0, 3.0]])


def test_joint_index_suggests_close_matches():
    with pytest.raises(JointMapError, match="LeftElbow") as info:
        _clip().joint_index("LeftElbw")
    assert "close matches" in str(info.value)


def test_slice_time():
    clip = _clip(10, 0.1)
    part = clip.slice_time(0.2, 0.5)
    assert part.num_frames == 4
    np.testing.assert_array_equal(part.positions, clip.positions[2:6])
    assert part.times[0] == 0.0
    assert clip.slice_time(None, 0.05).num_frames == 1
    assert clip.slice_time(0.85, None).num_frames == 1
    assert clip.slice_time(None, None) is clip


@pytest.mark.parametrize("start, end", [(0.5, 0.2), (2.0, 3.0), (0.21, 0.29), (-1.0, -0.5)])
def test_slice_time_empty_or_reversed(start, end):
    with pytest.raises(ConfigError):
        _clip(10, 0.1).slice_time(start, end)


@pytest.mark.parametrize("kwargs", [
    {"positions": np.zeros((0, 3, 3))},
    {"positions": np.zeros((2, 3, 2))},
    {"positions": np.full((2, 3, 3), np.nan)},
    {"frame_time": 0.0},
    {"frame_time": -0.1},
    {"joint_names": ("a", "a", "b")},
    {"parents": (-1, 5, 0)},
    {"rig": "mystery"},
])
def test_validation(kwargs):
    base = {"joint_names": ("a", "b", "c"), "parents": (-1, 0, 1),
            "positions": np.zeros((2, 3, 3)), "frame_time": 0.1}
    base.update(kwargs)
    with pytest.raises(ConfigError):
        MotionClip(**base)


def test_close_matches_hint_lists_available_when_nothing_is_close():
    assert "available: alpha, beta" in close_matches_hint("zzzz", ["alpha", "beta"])
    assert "close matches: LeftHand" in close_matches_hint("lefthand", ["LeftHand", "Hips"])


def test_read_text_file_errors(tmp_path):
    with pytest.raises(InputFileError, match="no such file"):
        read_text_file(tmp_path / "missing.bvh", "BVH file")
    with pytest.raises(InputFileError, match="directory"):
        read_text_file(tmp_path, "BVH file")
    empty = tmp_path / "empty.bvh"
    empty.write_text("  \n")
    with pytest.raises(InputFileError, match="empty"):
        read_text_file(empty, "BVH file")
    garbage = tmp_path / "garbage.bvh"
    garbage.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputFileError, match="binary") as info:
        read_text_file(garbage, "BVH file")
    assert str(garbage) in str(info.value)
    latin = tmp_path / "latin.txt"
    latin.write_bytes("caf\xe9\n".encode("latin-1"))
    assert read_text_file(latin, "text") == "caf\xe9\n"
